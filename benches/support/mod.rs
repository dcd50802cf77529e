//! What the benches that run the real `serve` share (and `tests/soak.rs`, which includes this
//! directory by path): where the binary is, free ports, the resident memory of a process, a
//! raw ground station (the tests' own, `tests/common/ground.rs`), and the soak itself ([`soak`]).
#![allow(dead_code)] // each user takes its own subset

#[path = "../../tests/common/ground.rs"]
pub mod ground;
pub mod soak;

pub use ground::{param_id, waypoint, GroundLink};

use std::net::UdpSocket;
use std::process::{Child, Command};

/// `AUVPILOT_BIN`, else the binary cargo built.
pub fn binary() -> String {
    std::env::var("AUVPILOT_BIN").unwrap_or_else(|_| env!("CARGO_BIN_EXE_auvpilot").to_string())
}

pub fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// SIGTERM, then reaps the process.
pub fn terminate(mut child: Child) {
    let _ = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status();
    let _ = child.wait();
}

/// Resident memory of process `pid` (KiB), from /proc.
pub fn rss_kib(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .find_map(|line| line.strip_prefix("VmRSS:"))
        .and_then(|rest| rest.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

/// The `q` quantile of `sorted` (not empty).
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}
