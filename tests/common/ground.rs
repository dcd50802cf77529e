//! A raw ground station for the GCS-link tests (and the benches, which include this file by
//! path): one UDP socket on an ephemeral loopback port speaking our dialect's codec to the
//! autopilot at `to`.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use auvpilot_dialect::auvpilot::{
    MavCmd, MavFrame, MavMissionResult, MavMissionType, MavModeFlag, MavParamType, MavType,
    HEARTBEAT_DATA, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA, MISSION_REQUEST_LIST_DATA,
    PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
};
use auvpilot_dialect::codec::{decode_datagram, Encoder, MavMessage};

pub struct GroundLink {
    socket: UdpSocket,
    encoder: Encoder,
    to: SocketAddr,
}

impl GroundLink {
    /// A ground station (system 255, component 190) whose reads give up after `read_timeout`.
    pub fn new(to: SocketAddr, read_timeout: Duration) -> Self {
        Self::from_system(to, 255, read_timeout)
    }

    /// A ground station of system `system` (component 190): several of them share one link.
    pub fn from_system(to: SocketAddr, system: u8, read_timeout: Duration) -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket.set_read_timeout(Some(read_timeout)).unwrap();
        GroundLink {
            socket,
            encoder: Encoder::new(system, 190),
            to,
        }
    }

    /// Sends `msg`. A send error is not the test's verdict: an autopilot that was killed on
    /// purpose may refuse datagrams, and the answers the test waits for decide.
    pub fn send(&mut self, msg: MavMessage) {
        let bytes = self.encoder.encode_to_vec(&msg);
        let _ = self.socket.send_to(&bytes, self.to);
    }

    /// A GCS HEARTBEAT.
    pub fn hello(&mut self) {
        self.send(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            base_mode: MavModeFlag::empty(),
            ..Default::default()
        }));
    }

    /// The messages of the next datagram, none when the read timed out.
    pub fn receive(&self) -> Vec<MavMessage> {
        let mut buf = [0u8; 2048];
        match self.socket.recv_from(&mut buf) {
            Ok((len, _)) => decode_datagram(&buf[..len], None)
                .frames
                .into_iter()
                .map(|(_, msg)| msg)
                .collect(),
            Err(_) => Vec::new(),
        }
    }

    /// Messages until `want` matches one (returned) or `timeout`.
    pub fn wait(
        &self,
        timeout: Duration,
        want: impl Fn(&MavMessage) -> bool,
    ) -> Option<MavMessage> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(msg) = self.receive().into_iter().find(&want) {
                return Some(msg);
            }
        }
        None
    }

    /// Says hello up to `attempts` times, waiting `each` for a HEARTBEAT after each (the
    /// autopilot may still be starting); panics when none came.
    pub fn connect(&mut self, attempts: u32, each: Duration) -> HEARTBEAT_DATA {
        for _ in 0..attempts {
            self.hello();
            if let Some(MavMessage::HEARTBEAT(hb)) =
                self.wait(each, |m| matches!(m, MavMessage::HEARTBEAT(_)))
            {
                return hb;
            }
        }
        panic!("no heartbeat from the autopilot");
    }

    /// Uploads `items` to the mission protocol, answering each MISSION_REQUEST_INT: the
    /// MISSION_ACK's result, or `None` when an answer took longer than `timeout` or asked for
    /// an item there is not.
    pub fn upload(
        &mut self,
        items: &[MISSION_ITEM_INT_DATA],
        timeout: Duration,
    ) -> Option<MavMissionResult> {
        self.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: items.len() as u16,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        }));
        loop {
            match self.wait(timeout, |m| {
                matches!(
                    m,
                    MavMessage::MISSION_REQUEST_INT(_) | MavMessage::MISSION_ACK(_)
                )
            })? {
                MavMessage::MISSION_REQUEST_INT(r) => {
                    let item = items.get(usize::from(r.seq))?;
                    self.send(MavMessage::MISSION_ITEM_INT(item.clone()));
                }
                MavMessage::MISSION_ACK(a) => return Some(a.mavtype),
                _ => return None,
            }
        }
    }
}

/// The parameter and mission questions of the state tests.
impl GroundLink {
    /// PARAM_SET of `name` to `value` (REAL32), without waiting for the answer.
    pub fn param_set(&mut self, name: &str, value: f32) {
        self.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: param_id(name).into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
    }

    /// The value PARAM_VALUE says `name` has (asked with PARAM_REQUEST_READ, up to 20 times).
    pub fn param(&mut self, name: &str) -> f32 {
        for _ in 0..20 {
            self.send(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: 1,
                target_component: 1,
                param_id: param_id(name).into(),
            }));
            if let Some(value) = self.param_value_of(name, Duration::from_millis(500)) {
                return value;
            }
        }
        panic!("{name}: no PARAM_VALUE");
    }

    /// The next PARAM_VALUE of `name` within `timeout`.
    pub fn param_value_of(&self, name: &str, timeout: Duration) -> Option<f32> {
        let id = param_id(name);
        match self.wait(
            timeout,
            |m| matches!(m, MavMessage::PARAM_VALUE(v) if <[u8; 16]>::from(v.param_id) == id),
        ) {
            Some(MavMessage::PARAM_VALUE(v)) => Some(v.param_value),
            _ => None,
        }
    }

    /// How many items MISSION_COUNT says the stored mission has.
    pub fn mission_count(&mut self) -> u16 {
        self.send(MavMessage::MISSION_REQUEST_LIST(
            MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            },
        ));
        match self.wait(Duration::from_secs(5), |m| {
            matches!(m, MavMessage::MISSION_COUNT(_))
        }) {
            Some(MavMessage::MISSION_COUNT(count)) => count.count,
            _ => panic!("no MISSION_COUNT"),
        }
    }

    /// Every STATUSTEXT within `timeout`, joined (chunks as they came).
    pub fn statustexts(&self, timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        let mut text = String::new();
        while Instant::now() < deadline {
            for msg in self.receive() {
                if let MavMessage::STATUSTEXT(s) = msg {
                    let bytes = <[u8; 50]>::from(s.text);
                    let end = bytes.iter().position(|b| *b == 0).unwrap_or(50);
                    text.push_str(&String::from_utf8_lossy(&bytes[..end]));
                }
            }
        }
        text
    }
}

/// A parameter name as PARAM_* carry it (16 bytes, zero-padded).
pub fn param_id(name: &str) -> [u8; 16] {
    let mut id = [0u8; 16];
    id[..name.len()].copy_from_slice(name.as_bytes());
    id
}

/// Mission `version`: `n` waypoints in the local frame, their x saying which version.
pub fn waypoints(version: i32, n: u16) -> Vec<MISSION_ITEM_INT_DATA> {
    (0..n)
        .map(|seq| waypoint(seq, version * 100 + i32::from(seq), 0))
        .collect()
}

/// Mission item `seq`: a waypoint at (`x`, `y`) in the local frame.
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
