//! What the benches that run the real `serve` share (and `tests/soak.rs`, which includes this
//! directory by path): where the binary is, free ports, the resident memory of a process, a
//! raw ground station, and the soak itself ([`soak`]).
#![allow(dead_code)] // each user takes its own subset

pub mod soak;

use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command};
use std::time::Duration;

use auvpilot_dialect::auvpilot::{
    MavCmd, MavFrame, MavMissionType, MavType, HEARTBEAT_DATA, MISSION_ITEM_INT_DATA,
};
use auvpilot_dialect::codec::{decode_datagram, Encoder, MavMessage};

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

/// A raw ground station (system `system`, component 190) that said hello.
pub struct Ground {
    socket: UdpSocket,
    encoder: Encoder,
    to: SocketAddr,
}

impl Ground {
    pub fn new(to: SocketAddr, system: u8) -> Ground {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(5)))
            .unwrap();
        let mut ground = Ground {
            socket,
            encoder: Encoder::new(system, 190),
            to,
        };
        ground.hello();
        ground
    }

    /// A GCS HEARTBEAT.
    pub fn hello(&mut self) {
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            ..Default::default()
        }));
    }

    pub fn send(&mut self, msg: &MavMessage) {
        let _ = self
            .socket
            .send_to(&self.encoder.encode_to_vec(msg), self.to);
    }

    /// The messages of the next datagram (none after 5 ms).
    pub fn receive(&self) -> Vec<MavMessage> {
        let mut buffer = [0u8; 2048];
        match self.socket.recv_from(&mut buffer) {
            Ok((len, _)) => decode_datagram(&buffer[..len], None)
                .frames
                .into_iter()
                .map(|(_, m)| m)
                .collect(),
            Err(_) => Vec::new(),
        }
    }
}

/// Mission item `seq`: a waypoint at (`x`, `y`) in the local frame, for the uploads.
pub fn waypoint(seq: u16, x: i32, y: i32) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        param4: f32::NAN,
        x,
        y,
        seq,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 1,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_LOCAL_NED,
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        ..Default::default()
    }
}

/// A parameter name as PARAM_* carry it.
pub fn param_id(name: &str) -> [u8; 16] {
    let mut id = [0u8; 16];
    id[..name.len()].copy_from_slice(name.as_bytes());
    id
}

/// The `q` quantile of `sorted` (not empty).
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}
