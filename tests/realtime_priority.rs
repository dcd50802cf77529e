//! `serve --realtime-priority N`: the control loop runs under SCHED_FIFO at N, and the threads
//! that write to disk (the state writer, the tlog's sync thread) run at the normal priority, so
//! that a durable write never competes with a control step. Read from the kernel's own view of
//! each thread (`/proc/PID/task/TID/stat`) of the real binary. Setting a real-time policy needs
//! root or CAP_SYS_NICE, as the suite has (tests/state_fill.rs mounts file systems too).

mod common;

use std::time::Duration;

use common::child::Child;

const SCHED_OTHER: u32 = 0;
const SCHED_FIFO: u32 = 1;

/// A thread's name, scheduling policy and real-time priority, from its stat line (fields 40
/// and 41 of proc(5); the name in parentheses may hold spaces, so count after the last ')').
fn thread_policy(pid: u32, tid: &str) -> (String, u32, u32) {
    let task = format!("/proc/{pid}/task/{tid}");
    let name = std::fs::read_to_string(format!("{task}/comm")).unwrap();
    let stat = std::fs::read_to_string(format!("{task}/stat")).unwrap();
    let after_name = &stat[stat.rfind(')').unwrap() + 2..];
    let fields: Vec<&str> = after_name.split_whitespace().collect();
    let field = |number: usize| fields[number - 3].parse::<u32>().unwrap();
    (name.trim().to_string(), field(41), field(40))
}

fn threads(pid: u32) -> Vec<(String, u32, u32)> {
    let mut tids: Vec<String> = std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .map(|entry| entry.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    tids.sort();
    tids.iter().map(|tid| thread_policy(pid, tid)).collect()
}

/// The real `serve` on the bundled config with a state directory in `dir`, and `extra`.
fn serve_with(dir: &std::path::Path, extra: &[&str]) -> Child {
    let config = common::root().join("config/serve.toml");
    let state = dir.join("state");
    let mut args = vec![
        "serve",
        "--config",
        config.to_str().unwrap(),
        "--plant",
        "127.0.0.1:9",
        "--state-dir",
        state.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let serve = Child::spawn(&args);
    serve.bound_address();
    serve
}

#[test]
fn the_control_loop_runs_at_the_realtime_priority_and_the_writers_do_not() {
    let dir = tempfile::tempdir().unwrap();
    let tlog = dir.path().join("gcs.tlog");
    let mut serve = serve_with(
        dir.path(),
        &[
            "--gcs-listen",
            "127.0.0.1:0",
            "--tlog",
            tlog.to_str().unwrap(),
            "--realtime-priority",
            "7",
        ],
    );
    serve
        .wait_stdout(Duration::from_secs(20), |line| {
            line.contains("gcs link listening").then_some(())
        })
        .unwrap_or_else(|| panic!("no GCS link; stderr:\n{}", serve.stderr()));
    let pid = serve.id();
    let all = threads(pid);
    let main = all.iter().find(|(name, ..)| name == "auvpilot");
    assert_eq!(
        main,
        Some(&("auvpilot".to_string(), SCHED_FIFO, 7)),
        "{all:?}"
    );
    for writer in ["state-writer", "tlog-sync"] {
        let thread = all.iter().find(|(name, ..)| name == writer);
        assert_eq!(
            thread,
            Some(&(writer.to_string(), SCHED_OTHER, 0)),
            "{writer}: {all:?}"
        );
    }
    serve.terminate();
}

#[test]
fn without_the_flag_every_thread_runs_at_the_normal_priority() {
    let dir = tempfile::tempdir().unwrap();
    let mut serve = serve_with(dir.path(), &[]);
    let all = threads(serve.id());
    assert!(!all.is_empty());
    assert!(
        all.iter().all(|(_, policy, _)| *policy == SCHED_OTHER),
        "{all:?}"
    );
    serve.terminate();
}

#[test]
fn a_priority_outside_1_to_99_is_refused_naming_the_flag() {
    for bad in ["0", "100", "high"] {
        let output = common::auvpilot()
            .args([
                "serve",
                "--config",
                "config/serve.toml",
                "--realtime-priority",
                bad,
            ])
            .output()
            .unwrap();
        assert_eq!(output.status.code(), Some(2), "{bad}");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            stderr.contains("--realtime-priority") && stderr.contains(bad),
            "{bad}: {stderr}"
        );
    }
}
