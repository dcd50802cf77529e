//! A child `auvpilot` process for the integration tests: killed (and reaped) when dropped, its
//! stderr lines collected as they come, its first stdout line (the address it bound) at hand.

use std::io::{BufRead, BufReader, Read};
use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

/// `line` without ANSI colour codes.
pub fn strip_ansi(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

pub struct Child {
    child: std::process::Child,
    lines: Arc<Mutex<Vec<String>>>,
    stdout_lines: Arc<Mutex<Vec<String>>>,
    first: mpsc::Receiver<String>,
}

impl Child {
    pub fn spawn(args: &[&str]) -> Child {
        let mut child = Command::new(env!("CARGO_BIN_EXE_auvpilot"))
            .args(args)
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let lines = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&lines);
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                sink.lock().unwrap().push(strip_ansi(&line));
            }
        });
        let stdout_lines = Arc::new(Mutex::new(Vec::new()));
        let out_sink = Arc::clone(&stdout_lines);
        let stdout = child.stdout.take().unwrap();
        let (sender, first) = mpsc::channel();
        std::thread::spawn(move || {
            let mut reader = BufReader::new(stdout);
            let mut line = String::new();
            let mut sent = false;
            while reader.read_line(&mut line).unwrap_or(0) > 0 {
                if !sent {
                    let _ = sender.send(line.trim().to_string());
                    sent = true;
                }
                out_sink.lock().unwrap().push(line.trim().to_string());
                line.clear();
            }
            let _ = reader.read_to_end(&mut Vec::new());
        });
        Child {
            child,
            lines,
            stdout_lines,
            first,
        }
    }

    /// The address in the first stdout line (`... on ADDR[, ...]`).
    pub fn bound_address(&self) -> SocketAddr {
        let line = self
            .first
            .recv_timeout(Duration::from_secs(20))
            .unwrap_or_else(|_| panic!("no address on stdout; stderr:\n{}", self.stderr()));
        let after_on = line
            .split(" on ")
            .nth(1)
            .unwrap_or_else(|| panic!("unexpected first line {line:?}"));
        after_on
            .split([',', ' '])
            .next()
            .unwrap()
            .parse()
            .unwrap_or_else(|error| panic!("{line:?}: {error}"))
    }

    pub fn stderr(&self) -> String {
        self.lines.lock().unwrap().join("\n")
    }

    pub fn stdout(&self) -> String {
        self.stdout_lines.lock().unwrap().join("\n")
    }

    /// Waits up to `timeout` for a stderr line for which `test` gives a value.
    pub fn wait_for<T>(&self, timeout: Duration, test: impl Fn(&str) -> Option<T>) -> Option<T> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(found) = self.lines.lock().unwrap().iter().find_map(|l| test(l)) {
                return Some(found);
            }
            if Instant::now() > deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Sends SIGTERM and waits for a clean exit.
    pub fn terminate(&mut self) {
        let status = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                std::thread::sleep(Duration::from_millis(100));
                assert!(
                    status.success(),
                    "exit {status} after SIGTERM; stderr:\n{}",
                    self.stderr()
                );
                return;
            }
            assert!(
                Instant::now() < deadline,
                "no exit after SIGTERM; stderr:\n{}",
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
