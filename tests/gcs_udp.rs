//! The GCS link over real UDP sockets: the real binary (`sitl --realtime` with the GCS link on
//! an ephemeral port), a raw socket speaking our dialect's codec.

use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use auvpilot_dialect::auvpilot::*;
use auvpilot_dialect::codec::{decode_datagram, Encoder, MavMessage};

struct Stack {
    child: Child,
    gcs: SocketAddr,
}

impl Drop for Stack {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn start() -> Stack {
    let port = free_port();
    let root = env!("CARGO_MANIFEST_DIR");
    let child = Command::new(env!("CARGO_BIN_EXE_auvpilot"))
        .args([
            "sitl",
            &format!("{root}/missions/paper_circle.toml"),
            "--realtime",
            "--speedup",
            "10",
            "--gcs-listen",
            &format!("127.0.0.1:{port}"),
            "--set",
            "run.duration_s=100000",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("auvpilot starts");
    Stack {
        child,
        gcs: SocketAddr::from(([127, 0, 0, 1], port)),
    }
}

struct Client {
    socket: UdpSocket,
    encoder: Encoder,
    to: SocketAddr,
}

impl Client {
    fn new(to: SocketAddr) -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        Client {
            socket,
            encoder: Encoder::new(255, 190),
            to,
        }
    }

    fn send(&mut self, msg: MavMessage) {
        let bytes = self.encoder.encode_to_vec(&msg);
        self.socket.send_to(&bytes, self.to).unwrap();
    }

    /// Messages until `want` matches one (returned) or `timeout`.
    fn wait(&self, timeout: Duration, want: impl Fn(&MavMessage) -> bool) -> Option<MavMessage> {
        let deadline = Instant::now() + timeout;
        let mut buf = [0u8; 2048];
        while Instant::now() < deadline {
            if let Ok((len, _)) = self.socket.recv_from(&mut buf) {
                for (_, msg) in decode_datagram(&buf[..len], None).frames {
                    if want(&msg) {
                        return Some(msg);
                    }
                }
            }
        }
        None
    }

    /// Keeps saying hello until the autopilot answers (it may still be starting).
    fn connect(&mut self) -> HEARTBEAT_DATA {
        for _ in 0..100 {
            self.send(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                mavtype: MavType::MAV_TYPE_GCS,
                base_mode: MavModeFlag::empty(),
                ..Default::default()
            }));
            if let Some(MavMessage::HEARTBEAT(hb)) = self.wait(Duration::from_millis(200), |m| {
                matches!(m, MavMessage::HEARTBEAT(_))
            }) {
                return hb;
            }
        }
        panic!("no heartbeat from the autopilot");
    }
}

fn item(seq: u16, command: MavCmd, frame: MavFrame, p: [f32; 4]) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        x: 12_345,
        y: -67_890,
        // DO_CHANGE_SPEED ignores z (MAVSDK sends NaN); a navigation item's must be a number.
        z: if command == MavCmd::MAV_CMD_DO_CHANGE_SPEED {
            f32::NAN
        } else {
            0.0
        },
        seq,
        command,
        target_system: 1,
        target_component: 1,
        frame,
        current: 0,
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    }
}

fn upload(client: &mut Client, items: &[MISSION_ITEM_INT_DATA]) -> MavMissionResult {
    client.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: items.len() as u16,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    }));
    loop {
        match client.wait(Duration::from_secs(3), |m| {
            matches!(
                m,
                MavMessage::MISSION_REQUEST_INT(_) | MavMessage::MISSION_ACK(_)
            )
        }) {
            Some(MavMessage::MISSION_REQUEST_INT(r)) => {
                client.send(MavMessage::MISSION_ITEM_INT(items[r.seq as usize].clone()))
            }
            Some(MavMessage::MISSION_ACK(a)) => return a.mavtype,
            _ => panic!("upload stalled"),
        }
    }
}

#[test]
fn heartbeat_params_missions_and_junk_over_udp() {
    let stack = start();
    let mut client = Client::new(stack.gcs);
    let hb = client.connect();
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_SUBMARINE);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_GENERIC);
    assert_eq!(hb.base_mode, MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED);
    assert_eq!(hb.custom_mode, 19); // ArduSub's MANUAL

    // Parameters: the whole list, counted and indexed.
    client.send(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 0,
    }));
    let mut seen = std::collections::BTreeSet::new();
    let mut count = 0;
    while let Some(MavMessage::PARAM_VALUE(v)) = client.wait(Duration::from_millis(500), |m| {
        matches!(m, MavMessage::PARAM_VALUE(_))
    }) {
        count = v.param_count;
        seen.insert(v.param_index);
        if seen.len() == usize::from(count) {
            break;
        }
    }
    assert!(count > 20);
    assert_eq!(seen.len(), usize::from(count));

    // A mission, bit-exact back (NaN z), and a refused one that changes nothing.
    let good = vec![
        item(
            0,
            MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            MavFrame::MAV_FRAME_MISSION,
            [1.0, 0.5, -1.0, 0.0],
        ),
        item(
            1,
            MavCmd::MAV_CMD_NAV_LOITER_TURNS,
            MavFrame::MAV_FRAME_LOCAL_NED,
            [1.0, 0.0, 10.0, f32::NAN],
        ),
    ];
    assert_eq!(
        upload(&mut client, &good),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    let mut bad = good.clone();
    bad[1].param3 = 0.0;
    assert_eq!(
        upload(&mut client, &bad),
        MavMissionResult::MAV_MISSION_INVALID_PARAM3
    );
    client.send(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq: 1,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    }));
    let Some(MavMessage::MISSION_ITEM_INT(back)) = client.wait(Duration::from_secs(2), |m| {
        matches!(m, MavMessage::MISSION_ITEM_INT(_))
    }) else {
        panic!("no item")
    };
    assert_eq!(back.param3, 10.0);
    assert_eq!(back.param4.to_bits(), f32::NAN.to_bits());
    assert_eq!(back.z.to_bits(), 0.0f32.to_bits());
    assert_eq!((back.x, back.y), (12_345, -67_890));

    // Junk and truncated frames from another socket: no answer, no crash.
    let junk = UdpSocket::bind("127.0.0.1:0").unwrap();
    let frame = Encoder::new(9, 9).encode_to_vec(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    }));
    let mut seed = 7u32;
    for i in 0..2000usize {
        seed ^= seed << 13;
        seed ^= seed >> 17;
        seed ^= seed << 5;
        let bytes: Vec<u8> = if i % 2 == 0 {
            frame[..(seed as usize % frame.len())].to_vec()
        } else {
            (0..(seed % 300))
                .map(|k| (seed >> (k % 24)) as u8)
                .collect()
        };
        junk.send_to(&bytes, stack.gcs).unwrap();
    }
    // Addressed to another system: ignored.
    client.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 2,
        target_component: 1,
        ..Default::default()
    }));
    assert!(client
        .wait(Duration::from_millis(500), |m| matches!(
            m,
            MavMessage::COMMAND_ACK(_)
        ))
        .is_none());
    let Some(MavMessage::HEARTBEAT(hb)) = client.wait(Duration::from_secs(3), |m| {
        matches!(m, MavMessage::HEARTBEAT(_))
    }) else {
        panic!("the autopilot went quiet")
    };
    assert_eq!(hb.base_mode, MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED);
}
