//! A raw ground station for the GCS-link tests: one UDP socket on an ephemeral loopback port
//! speaking our dialect's codec to the autopilot at `to`.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use auvpilot_dialect::auvpilot::{
    MavMissionResult, MavMissionType, MavModeFlag, MavType, HEARTBEAT_DATA, MISSION_COUNT_DATA,
    MISSION_ITEM_INT_DATA,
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
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket.set_read_timeout(Some(read_timeout)).unwrap();
        GroundLink {
            socket,
            encoder: Encoder::new(255, 190),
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
