//! Helpers shared by the integration tests that run the real `auvpilot` binary.
#![allow(dead_code)] // each test crate uses its own subset

pub mod child;
pub mod ground;
pub mod plant;

use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::Command;

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn auvpilot() -> Command {
    Command::new(env!("CARGO_BIN_EXE_auvpilot"))
}

/// `text` of a scenario from `missions/` with its relative vehicle path made absolute, so the
/// scenario can be written anywhere (a temporary directory).
pub fn with_absolute_vehicle(text: &str) -> String {
    text.replace(
        "vehicle = \"../sim/vehicles/paper_auv.toml\"",
        &format!(
            "vehicle = {:?}",
            root()
                .join("sim/vehicles/paper_auv.toml")
                .display()
                .to_string()
        ),
    )
}

/// The paper scenario, ready to be written anywhere.
pub fn paper_text() -> String {
    with_absolute_vehicle(
        &std::fs::read_to_string(root().join("missions/paper_circle.toml")).unwrap(),
    )
}

/// A campaign named `name` on the paper scenario (at `scenario`, default the one in missions/),
/// shortened to 60 s (metrics from 30 s) so that runs take milliseconds; `variations` are TOML
/// lines of its `[variations]` table.
pub fn write_short_campaign(
    dir: &std::path::Path,
    name: &str,
    scenario: Option<&std::path::Path>,
    variations: &str,
) -> PathBuf {
    let scenario =
        scenario.map_or_else(|| root().join("missions/paper_circle.toml"), PathBuf::from);
    let text = format!(
        "name = {name:?}\nscenario = {:?}\nset = [\"guidance.join_time_s=20\", \"run.duration_s=60\", \"run.metric_start_s=30\"]\n\n[variations]\n{variations}\n",
        scenario.display().to_string()
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).expect("write the campaign");
    path
}

/// `auvpilot campaign ARGS` with none of the batch engines' variables of the calling
/// environment (a test may itself run inside a Slurm job).
pub fn campaign_command() -> Command {
    let mut command = auvpilot();
    command.arg("campaign");
    for name in [
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_COUNT",
        "SLURM_ARRAY_TASK_MIN",
        "SLURM_ARRAY_TASK_MAX",
        "SLURM_ARRAY_TASK_STEP",
        "SLURM_CPUS_PER_TASK",
        "JOB_COMPLETION_INDEX",
        "AUVPILOT_SHARD_COUNT",
    ] {
        command.env_remove(name);
    }
    command
}

/// A loopback port that was free a moment ago.
pub fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `sitl --realtime` of the paper scenario at `speedup`, flying (almost) forever, with its GCS
/// link on a free loopback port: the process and that port's address.
pub fn realtime_sitl_with_gcs(speedup: &str) -> (child::Child, SocketAddr) {
    let port = free_port();
    let scenario = root().join("missions/paper_circle.toml");
    let listen = format!("127.0.0.1:{port}");
    let child = child::Child::spawn(&[
        "sitl",
        scenario.to_str().unwrap(),
        "--realtime",
        "--speedup",
        speedup,
        "--gcs-listen",
        &listen,
        "--set",
        "run.duration_s=100000",
    ]);
    (child, SocketAddr::from(([127, 0, 0, 1], port)))
}

/// The command succeeded; else the failure shows its stderr.
pub fn assert_success(output: &std::process::Output) {
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// The last "vehicle link stats" line `serve` wrote to `stderr` (its figures at exit).
pub fn link_stats(stderr: &str) -> &str {
    stderr
        .lines()
        .rev()
        .find(|line| line.contains("vehicle link stats"))
        .unwrap_or_else(|| panic!("no link stats in {stderr}"))
}

/// The counter `name=N` in a link stats line.
pub fn link_counter(line: &str, name: &str) -> u64 {
    line.split(&format!(" {name}="))
        .nth(1)
        .and_then(|rest| rest.split([' ', ';']).next())
        .and_then(|value| value.parse().ok())
        .unwrap_or_else(|| panic!("no {name} in {line}"))
}

/// "N control steps; state-to-setpoint latency over M steps: ...": (N, M).
pub fn link_control_steps(line: &str) -> (u64, u64) {
    let steps = line
        .split(" control steps;")
        .next()
        .and_then(|head| head.rsplit(' ').next())
        .and_then(|value| value.parse().ok())
        .unwrap_or_else(|| panic!("no control steps in {line}"));
    let latency = line
        .split("latency over ")
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|value| value.parse().ok())
        .unwrap_or_else(|| panic!("no latency count in {line}"));
    (steps, latency)
}

/// The records of a `.tlog`: each is an 8-byte big-endian unix time in microseconds, then one
/// MAVLink 1 or 2 frame (its length from its own header).
pub fn tlog_records(bytes: &[u8]) -> Vec<(u64, &[u8])> {
    let mut records = Vec::new();
    let mut at = 0;
    while at + 8 < bytes.len() {
        let stamp = u64::from_be_bytes(bytes[at..at + 8].try_into().unwrap());
        let frame = &bytes[at + 8..];
        let length = match frame[0] {
            // STX, len, incompat flags (0x01: signed, 13 more bytes), ...
            0xfd => 12 + usize::from(frame[1]) + if frame[2] & 1 != 0 { 13 } else { 0 },
            0xfe => 8 + usize::from(frame[1]),
            other => panic!("byte {at}: no frame after the timestamp ({other:#x})"),
        };
        records.push((stamp, &frame[..length]));
        at += 8 + length;
    }
    assert_eq!(at, bytes.len(), "a truncated record at the end");
    records
}
