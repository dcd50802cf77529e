//! Failsafes over real UDP: the real binary (`sitl --realtime` with the GCS link on an ephemeral
//! port, the plant flying), a raw ground station that stops its heartbeats, and a mission that
//! runs to its end.

mod common;

use std::time::{Duration, Instant};

use auvpilot_dialect::auvpilot::*;
use auvpilot_dialect::codec::MavMessage;
use common::child::Child;
use common::ground::GroundLink;

const HOLD: u32 = 16; // ArduSub-numbered custom modes: POSHOLD
const MISSION: u32 = 3; // AUTO

fn start(speedup: &str) -> (Child, std::net::SocketAddr) {
    common::realtime_sitl_with_gcs(speedup)
}

struct Ground {
    link: GroundLink,
    texts: Vec<String>,
    heartbeat: Option<HEARTBEAT_DATA>,
    position: Option<[f32; 2]>,
}

impl Ground {
    fn new(to: std::net::SocketAddr) -> Self {
        Ground {
            link: GroundLink::new(to, Duration::from_millis(20)),
            texts: Vec::new(),
            heartbeat: None,
            position: None,
        }
    }

    fn send(&mut self, msg: MavMessage) {
        self.link.send(msg);
    }

    fn hello(&mut self) {
        self.link.hello();
    }

    /// Listens for `seconds` (saying hello when `alive`), keeping the latest
    /// HEARTBEAT and position and every STATUSTEXT; stops early when `until` holds.
    fn listen(&mut self, seconds: f64, alive: bool, until: impl Fn(&Ground) -> bool) -> bool {
        let deadline = Instant::now() + Duration::from_secs_f64(seconds);
        let mut next_hello = Instant::now();
        while Instant::now() < deadline {
            if alive && Instant::now() >= next_hello {
                self.hello();
                // Four times the usual rate, so jitter never makes a gap of a timeout.
                next_hello += Duration::from_millis(250);
            }
            for msg in self.link.receive() {
                match msg {
                    MavMessage::HEARTBEAT(hb) => self.heartbeat = Some(hb),
                    MavMessage::STATUSTEXT(t) => self.texts.push(
                        String::from_utf8_lossy(&t.text.to_vec())
                            .trim_end_matches('\0')
                            .to_string(),
                    ),
                    MavMessage::LOCAL_POSITION_NED(p) => self.position = Some([p.x, p.y]),
                    _ => {}
                }
            }
            if until(self) {
                return true;
            }
        }
        false
    }

    fn said(&self, needle: &str) -> bool {
        self.texts.iter().any(|t| t.contains(needle))
    }

    fn armed(&self) -> bool {
        self.heartbeat.as_ref().is_some_and(|hb| {
            hb.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
        })
    }

    fn mode(&self) -> Option<u32> {
        self.heartbeat.as_ref().map(|hb| hb.custom_mode)
    }

    fn command(&mut self, command: MavCmd, param1: f32) -> MavResult {
        self.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1,
            command,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }));
        match self.link.wait(
            Duration::from_secs(2),
            |m| matches!(m, MavMessage::COMMAND_ACK(ack) if ack.command == command),
        ) {
            Some(MavMessage::COMMAND_ACK(ack)) => ack.result,
            _ => panic!("no COMMAND_ACK for {command:?}"),
        }
    }

    fn set_param(&mut self, name: &str, value: f32, param_type: MavParamType) {
        let mut id = [0u8; 16];
        id[..name.len()].copy_from_slice(name.as_bytes());
        self.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: id.into(),
            param_type,
        }));
    }

    /// Arms (retrying while the plant's first states are on their way).
    fn arm(&mut self) {
        for _ in 0..50 {
            if self.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
                == MavResult::MAV_RESULT_ACCEPTED
            {
                return;
            }
            self.listen(0.1, true, |_| false);
        }
        panic!("arming refused");
    }
}

/// FS_GCS_ACT's `value` in PARAM_SET's float field, whichever way the service carries INT32
/// parameters (bytewise or cast): told apart by reading its current value back.
fn int_param(ground: &mut Ground, name: &str, value: i32) -> f32 {
    let mut id = [0u8; 16];
    id[..name.len()].copy_from_slice(name.as_bytes());
    ground.send(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 1,
        param_id: id.into(),
    }));
    let Some(MavMessage::PARAM_VALUE(v)) = ground.link.wait(
        Duration::from_secs(2),
        |m| matches!(m, MavMessage::PARAM_VALUE(v) if <[u8; 16]>::from(v.param_id) == id),
    ) else {
        panic!("{name}: no PARAM_VALUE");
    };
    // Its value now is 1 (hold): bytewise that is the bits 1, cast 1.0.
    assert!(v.param_value.to_bits() == 1 || v.param_value == 1.0);
    if v.param_value.to_bits() == 1 {
        f32::from_bits(value as u32)
    } else {
        value as f32
    }
}

#[test]
fn gcs_link_loss_holds_then_disarms_and_each_stays_until_commanded() {
    let (_stack, gcs) = start("10");
    let mut ground = Ground::new(gcs);
    assert!(
        ground.listen(10.0, true, |g| g.heartbeat.is_some()),
        "no heartbeat"
    );
    ground.set_param("FS_GCS_TMO", 1.5, MavParamType::MAV_PARAM_TYPE_REAL32);
    ground.listen(0.3, true, |_| false);
    ground.arm();
    assert!(ground.listen(2.0, true, |g| g.armed()));
    assert_eq!(ground.mode(), Some(19), "MANUAL");

    // Silence: after 1.5 s, HOLD (the default outside MISSION), and CRITICAL.
    ground.hello();
    let silent = Instant::now();
    assert!(
        ground.listen(6.0, false, |g| g.mode() == Some(HOLD)),
        "no hold: {:?}",
        ground.texts
    );
    let took = silent.elapsed().as_secs_f64();
    assert!((1.45..5.0).contains(&took), "tripped after {took} s");
    assert!(ground.said("GCS link lost"), "{:?}", ground.texts);
    assert!(ground.armed());
    assert_eq!(
        ground.heartbeat.as_ref().unwrap().system_status,
        MavState::MAV_STATE_CRITICAL
    );

    // Back: cleared, and still HOLD.
    assert!(ground.listen(3.0, true, |g| g.said("GCS link back")));
    ground.listen(1.5, true, |_| false);
    assert_eq!(ground.mode(), Some(HOLD), "held until commanded");
    assert_ne!(
        ground.heartbeat.as_ref().unwrap().system_status,
        MavState::MAV_STATE_CRITICAL,
        "{:?}",
        ground.texts
    );

    // FS_GCS_ACT = 2: silence disarms, and it stays disarmed.
    let disarm = int_param(&mut ground, "FS_GCS_ACT", 2);
    // Integer-valued parameters are REAL32 with integral values (read the same by every client).
    ground.set_param("FS_GCS_ACT", disarm, MavParamType::MAV_PARAM_TYPE_REAL32);
    ground.listen(0.3, true, |_| false);
    assert!(ground.armed());
    assert!(
        ground.listen(6.0, false, |g| !g.armed()),
        "not disarmed: {:?}",
        ground.texts
    );
    assert!(ground.said("disarming"), "{:?}", ground.texts);
    ground.listen(1.5, true, |_| false);
    assert!(!ground.armed(), "disarmed until commanded");
}

#[test]
fn a_mission_ends_in_hold_at_its_last_point() {
    let (_stack, gcs) = start("20");
    let mut ground = Ground::new(gcs);
    assert!(ground.listen(10.0, true, |g| g.position.is_some()));
    let [north, east] = ground.position.unwrap();
    // One waypoint 5 m north of the vehicle.
    let target = [north + 5.0, east];
    let item = MISSION_ITEM_INT_DATA {
        param4: f32::NAN,
        x: (target[0] * 1e4).round() as i32,
        y: (target[1] * 1e4).round() as i32,
        z: 0.0,
        seq: 0,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 1,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_LOCAL_NED,
        autocontinue: 1,
        ..Default::default()
    };
    ground.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 1,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    }));
    ground.listen(0.3, true, |_| false);
    ground.send(MavMessage::MISSION_ITEM_INT(item));
    assert!(ground.listen(2.0, true, |g| g.said("mission stored: 1")));
    ground.arm();
    assert_eq!(
        ground.command(MavCmd::MAV_CMD_MISSION_START, 0.0),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert!(ground.listen(2.0, true, |g| g.mode() == Some(MISSION)));
    assert!(
        ground.listen(60.0, true, |g| g.mode() == Some(HOLD)),
        "no HOLD at the end: {:?}",
        ground.texts
    );
    assert!(
        ground.said("mission complete, holding"),
        "{:?}",
        ground.texts
    );
    // It holds the mission's last point (not wherever it was at the switch): it settles
    // there and stays.
    let near = |g: &Ground| {
        g.position
            .is_some_and(|[n, e]| (n - target[0]).hypot(e - target[1]) < 0.3)
    };
    assert!(
        ground.listen(20.0, true, near),
        "never settled at the last point {target:?}: {:?}",
        ground.position
    );
    let settled = Instant::now();
    while settled.elapsed() < Duration::from_secs(2) {
        ground.listen(0.1, true, |_| false);
        let [n, e] = ground.position.unwrap();
        let off = (n - target[0]).hypot(e - target[1]);
        assert!(off < 0.5, "{off} m from the last point ({n}, {e})");
    }
    assert_eq!(ground.mode(), Some(HOLD));
}
