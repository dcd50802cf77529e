//! A child `auvpilot` process for the integration tests: killed (and reaped) when dropped, its
//! stderr lines collected with the instant each was read, its stdout lines collected too (the
//! first one is the address it bound).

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

type Lines = Arc<Mutex<Vec<(Instant, String)>>>;

pub struct Child {
    child: std::process::Child,
    lines: Lines,
    stdout_lines: Lines,
    first: mpsc::Receiver<String>,
}

impl Child {
    pub fn spawn(args: &[&str]) -> Child {
        let mut child = super::auvpilot()
            .args(args)
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let lines = Lines::default();
        let sink = Arc::clone(&lines);
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                sink.lock()
                    .unwrap()
                    .push((Instant::now(), strip_ansi(&line)));
            }
        });
        let stdout_lines = Lines::default();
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
                out_sink
                    .lock()
                    .unwrap()
                    .push((Instant::now(), line.trim().to_string()));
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
        joined(&self.lines)
    }

    pub fn stdout(&self) -> String {
        joined(&self.stdout_lines)
    }

    /// The last stderr line containing `text` (a stats line); the test fails if there is none
    /// or if the child panicked.
    pub fn last_line_with(&self, text: &str) -> String {
        let stderr = self.stderr();
        assert!(!stderr.contains("panicked"), "{stderr}");
        let line = stderr.lines().rfind(|line| line.contains(text));
        line.unwrap_or_else(|| panic!("no {text:?} line: {stderr}"))
            .to_string()
    }

    /// Waits up to `timeout` for a stderr line for which `test` gives a value.
    pub fn wait_for<T>(&self, timeout: Duration, test: impl Fn(&str) -> Option<T>) -> Option<T> {
        wait_in(&self.lines, timeout, |_, line| test(line))
    }

    /// Waits up to `timeout` for a stdout line for which `test` gives a value.
    pub fn wait_stdout<T>(&self, timeout: Duration, test: impl Fn(&str) -> Option<T>) -> Option<T> {
        wait_in(&self.stdout_lines, timeout, |_, line| test(line))
    }

    /// Waits for a stderr line read after `after` for which `test` holds; returns when it was
    /// read and the line.
    pub fn wait_line(
        &self,
        after: Instant,
        timeout: Duration,
        test: impl Fn(&str) -> bool,
    ) -> Option<(Instant, String)> {
        wait_in(&self.lines, timeout, |at, line| {
            (at >= after && test(line)).then(|| (at, line.to_string()))
        })
    }

    /// The process id.
    #[allow(dead_code)]
    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// Sends the signal `name` (`TERM`, `INT`, ...).
    pub fn signal(&self, name: &str) {
        let status = Command::new("kill")
            .args([format!("-{name}"), self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
    }

    /// Sends `signal` and waits for a clean exit.
    pub fn stop_with(&mut self, signal: &str) {
        self.signal(signal);
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                // Let the reader threads take the last lines.
                std::thread::sleep(Duration::from_millis(100));
                assert!(
                    status.success(),
                    "exit {status} after SIG{signal}; stderr:\n{}",
                    self.stderr()
                );
                return;
            }
            assert!(
                Instant::now() < deadline,
                "no exit after SIG{signal}; stderr:\n{}",
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Sends SIGTERM and waits for a clean exit.
    pub fn terminate(&mut self) {
        self.stop_with("TERM");
    }

    /// Kills the process (SIGKILL) and reaps it.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        self.kill();
    }
}

fn joined(lines: &Lines) -> String {
    lines
        .lock()
        .unwrap()
        .iter()
        .map(|(_, line)| line.as_str())
        .collect::<Vec<_>>()
        .join("\n")
}

/// Polls `lines` every 5 ms until `test` gives a value for one of them or `timeout` passes.
fn wait_in<T>(
    lines: &Lines,
    timeout: Duration,
    test: impl Fn(Instant, &str) -> Option<T>,
) -> Option<T> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(found) = lines
            .lock()
            .unwrap()
            .iter()
            .find_map(|(at, line)| test(*at, line))
        {
            return Some(found);
        }
        if Instant::now() > deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}
