//! Unit tests of the whole GCS state machine, datagram in, datagrams out, no sockets.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use crate::clock::{Clock, ManualClock, MonoTime, WallClock};
use auvpilot_dialect::signing::{
    timestamp_from_unix_usec, RawFrame, SecretKey, SigningPolicy, SigningState,
};

use auvpilot_dialect::auvpilot::*;
use auvpilot_dialect::codec::{Encoder, MavMessage};
use mavlink_core::MessageData;

use super::mission::GeoOrigin;
use super::modes::FlightMode;
use super::params::{ParamKind, Tunables};
use super::wire::parse_frame;
use super::*;
use crate::guidance::{Direction, MissionItem};

#[derive(Default)]
struct MockVehicle {
    armed: bool,
    mode: FlightMode,
    failsafe: bool,
    mission: Option<Arc<[MissionItem]>>,
    started: Vec<u16>,
    tunables: Option<Tunables>,
}

impl VehicleControl for MockVehicle {
    fn set_armed(&mut self, armed: bool) -> Result<(), Refusal> {
        if armed && self.failsafe {
            return Err(Refusal::temporarily_rejected(
                "arming refused: failsafe active (no vehicle state)",
            ));
        }
        self.armed = armed;
        Ok(())
    }
    fn set_mode(&mut self, mode: FlightMode) -> Result<(), Refusal> {
        self.mode = mode;
        Ok(())
    }
    fn set_mission(&mut self, items: Arc<[MissionItem]>) {
        self.mission = Some(items);
    }
    fn start_mission(&mut self, seq: u16) -> Result<(), Refusal> {
        self.mode = FlightMode::Mission;
        self.started.push(seq);
        Ok(())
    }
    fn apply_tunables(&mut self, tunables: &Tunables) {
        self.tunables = Some(tunables.clone());
    }
}

fn addr(port: u16) -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], port))
}

struct Rig {
    gcs: Gcs,
    vehicle: MockVehicle,
    client: Encoder,
    now: MonoTime,
}

impl Rig {
    fn new() -> Self {
        Self::with_config(GcsConfig {
            targets: vec![addr(14550)],
            origin: Some(GeoOrigin {
                latitude_deg: 47.0,
                longitude_deg: 8.0,
            }),
            ..GcsConfig::default()
        })
    }

    fn with_config(config: GcsConfig) -> Self {
        let now = MonoTime::ZERO;
        Rig {
            gcs: Gcs::new(config, Tunables::default(), now),
            vehicle: MockVehicle::default(),
            client: Encoder::new(255, 190),
            now,
        }
    }

    fn send_from(&mut self, port: u16, msg: MavMessage) -> Vec<(SocketAddr, MavMessage)> {
        let bytes = self.client.encode_to_vec(&msg);
        self.send_bytes(port, &bytes)
    }

    fn send(&mut self, msg: MavMessage) -> Vec<MavMessage> {
        self.send_from(40000, msg)
            .into_iter()
            .map(|(_, m)| m)
            .collect()
    }

    fn send_bytes(&mut self, port: u16, bytes: &[u8]) -> Vec<(SocketAddr, MavMessage)> {
        let out = self
            .gcs
            .on_datagram(bytes, addr(port), self.now, &mut self.vehicle);
        decode_all(out)
    }

    fn tick(&mut self, dt: Duration) -> Vec<(SocketAddr, MavMessage)> {
        self.now = self.now + dt;
        let out = self.gcs.on_tick(self.now, &mut self.vehicle);
        decode_all(out)
    }

    fn command(&mut self, command: MavCmd, params: [f32; 7]) -> (MavResult, Vec<MavMessage>) {
        let replies = self.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: params[0],
            param2: params[1],
            param3: params[2],
            param4: params[3],
            param5: params[4],
            param6: params[5],
            param7: params[6],
            command,
            target_system: 1,
            target_component: 1,
            confirmation: 0,
        }));
        let ack = replies
            .iter()
            .find_map(|m| match m {
                MavMessage::COMMAND_ACK(a) => Some(a.clone()),
                _ => None,
            })
            .expect("every command is acknowledged");
        assert_eq!(ack.command, command);
        assert_eq!((ack.target_system, ack.target_component), (255, 190));
        (ack.result, replies)
    }

    /// MAV_CMD_REQUEST_MESSAGE for message `id`: the result and the replies.
    fn request_message(&mut self, id: u32) -> (MavResult, Vec<MavMessage>) {
        let params = [id as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        self.command(MavCmd::MAV_CMD_REQUEST_MESSAGE, params)
    }

    /// MISSION_COUNT: an upload of `count` items of `mission_type` begins.
    fn count(&mut self, count: u16, mission_type: MavMissionType) -> Vec<MavMessage> {
        self.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count,
            target_system: 1,
            target_component: 1,
            mission_type,
            opaque_id: 0,
        }))
    }

    /// Uploads `items` with the client's protocol; returns the final ACK result.
    fn upload(&mut self, items: &[MISSION_ITEM_INT_DATA]) -> MavMissionResult {
        let mut replies = self.count(items.len() as u16, MavMissionType::MAV_MISSION_TYPE_MISSION);
        loop {
            let Some(reply) = replies.pop() else {
                panic!("upload stalled")
            };
            match reply {
                MavMessage::MISSION_REQUEST_INT(r) => {
                    let item = items[r.seq as usize].clone();
                    replies = self.send(MavMessage::MISSION_ITEM_INT(item));
                }
                MavMessage::MISSION_ACK(a) => return a.mavtype,
                MavMessage::STATUSTEXT(_) => {}
                other => panic!("unexpected {other:?}"),
            }
        }
    }

    fn download(&mut self) -> Vec<MISSION_ITEM_INT_DATA> {
        let replies = self.send(MavMessage::MISSION_REQUEST_LIST(
            MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 0,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            },
        ));
        let Some(MavMessage::MISSION_COUNT(count)) = replies.first() else {
            panic!("no count: {replies:?}")
        };
        (0..count.count)
            .map(|seq| {
                let replies =
                    self.send(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                        seq,
                        target_system: 1,
                        target_component: 1,
                        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                    }));
                match replies.first() {
                    Some(MavMessage::MISSION_ITEM_INT(item)) => item.clone(),
                    other => panic!("no item: {other:?}"),
                }
            })
            .collect()
    }
}

fn decode_all(out: Datagrams) -> Vec<(SocketAddr, MavMessage)> {
    out.into_iter()
        .map(|(to, bytes)| (to, parse_frame(&bytes).expect("our frames parse")))
        .collect()
}

fn circle_mission() -> Vec<MISSION_ITEM_INT_DATA> {
    vec![
        MISSION_ITEM_INT_DATA {
            param1: 1.0,
            param2: 0.5,
            param3: -1.0,
            param4: f32::NAN,
            z: f32::NAN,
            seq: 0,
            command: MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_MISSION,
            current: 1,
            autocontinue: 1,
            ..Default::default()
        },
        MISSION_ITEM_INT_DATA {
            param1: 2.0,
            param3: -10.0,
            param4: f32::from_bits(0x7fc0_0bad),
            x: 200_000,
            y: -50_000,
            seq: 1,
            command: MavCmd::MAV_CMD_NAV_LOITER_TURNS,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_LOCAL_NED,
            autocontinue: 1,
            ..Default::default()
        },
    ]
}

fn same_bits(a: &MISSION_ITEM_INT_DATA, b: &MISSION_ITEM_INT_DATA) -> bool {
    let bits = |d: &MISSION_ITEM_INT_DATA| {
        (
            [d.param1, d.param2, d.param3, d.param4, d.z].map(f32::to_bits),
            d.x,
            d.y,
            d.seq,
            d.command as u16,
            d.frame as u8,
            d.current,
            d.autocontinue,
        )
    };
    bits(a) == bits(b)
}

#[test]
fn heartbeat_goes_to_targets_and_peers() {
    let mut rig = Rig::new();
    let out = rig.tick(Duration::from_millis(1));
    let heartbeats: Vec<_> = out
        .iter()
        .filter(|(_, m)| matches!(m, MavMessage::HEARTBEAT(_)))
        .collect();
    assert_eq!(heartbeats.len(), 1);
    assert_eq!(heartbeats[0].0, addr(14550));
    let MavMessage::HEARTBEAT(hb) = &heartbeats[0].1 else {
        unreachable!()
    };
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_SUBMARINE);
    assert_eq!(hb.base_mode, MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED);
    assert_eq!(hb.custom_mode, 19); // ArduSub's MANUAL

    // A client that sends first becomes a peer, and gets its replies at its address.
    let replies = rig.send_from(
        40001,
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            base_mode: MavModeFlag::empty(),
            ..Default::default()
        }),
    );
    assert!(replies.is_empty());
    let out = rig.tick(Duration::from_secs(1));
    let to: Vec<_> = out
        .iter()
        .filter(|(_, m)| matches!(m, MavMessage::HEARTBEAT(_)))
        .map(|(a, _)| *a)
        .collect();
    assert_eq!(to, vec![addr(14550), addr(40001)]);
    // Silent for 11 s: dropped; the configured target stays.
    rig.tick(Duration::from_secs(11));
    assert_eq!(
        rig.gcs.peers().addrs().collect::<Vec<_>>(),
        vec![addr(14550)]
    );
}

#[test]
fn telemetry_streams_at_their_rates() {
    let mut rig = Rig::new();
    let snapshot = VehicleSnapshot {
        state: Some(crate::pilot::StateSample {
            time_usec: 12_345_000,
            north_m: 1.5,
            east_m: -2.0,
            yaw_rad: 0.3,
            north_velocity_m_s: 0.1,
            east_velocity_m_s: 0.2,
            yaw_rate_rad_s: 0.01,
        }),
        ..VehicleSnapshot::default()
    };
    rig.gcs.on_vehicle_step(&snapshot);
    let mut counts = std::collections::HashMap::new();
    for _ in 0..199 {
        for (_, m) in rig.tick(Duration::from_millis(5)) {
            *counts.entry(m.message_name()).or_insert(0) += 1;
        }
    }
    assert_eq!(counts["HEARTBEAT"], 1);
    assert_eq!(counts["LOCAL_POSITION_NED"], 10);
    assert_eq!(counts["ATTITUDE"], 10);
    assert_eq!(counts["AUV_CONTROLLER_STATE"], 10);
    assert_eq!(counts["SYS_STATUS"], 10);
    assert_eq!(counts["MISSION_CURRENT"], 10);

    // SET_MESSAGE_INTERVAL changes the rate for the requester only.
    let (result, _) = rig.command(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [30.0, 20_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result, MavResult::MAV_RESULT_ACCEPTED);
    let mut to_client = 0;
    let mut to_target = 0;
    for _ in 0..199 {
        for (to, m) in rig.tick(Duration::from_millis(5)) {
            if matches!(m, MavMessage::ATTITUDE(_)) {
                if to == addr(40000) {
                    to_client += 1
                } else {
                    to_target += 1
                }
            }
        }
    }
    assert_eq!(to_client, 50);
    assert_eq!(to_target, 10);
    let (result, _) = rig.command(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [74.0, 20_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result, MavResult::MAV_RESULT_DENIED); // VFR_HUD: not a stream of ours
}

#[test]
fn request_message_answers() {
    let mut rig = Rig::new();
    let (result, replies) = rig.request_message(AUTOPILOT_VERSION_DATA::ID);
    assert_eq!(result, MavResult::MAV_RESULT_ACCEPTED);
    let version = replies
        .iter()
        .find_map(|m| match m {
            MavMessage::AUTOPILOT_VERSION(v) => Some(v.clone()),
            _ => None,
        })
        .expect("AUTOPILOT_VERSION follows the ACK");
    let caps = version.capabilities.bits();
    // MISSION_INT, MAVLINK2, COMMAND_INT, PARAM_ENCODE_C_CAST; no FTP (32), no BYTEWISE (16).
    assert_eq!(caps, 4 | 8192 | 8 | 131_072, "capabilities {caps}");
    let (result, replies) = rig.request_message(HOME_POSITION_DATA::ID);
    assert_eq!(result, MavResult::MAV_RESULT_ACCEPTED);
    assert!(replies.iter().any(|m| matches!(m,
        MavMessage::HOME_POSITION(h) if h.latitude == 470_000_000)));
    let (result, _) = rig.request_message(9999);
    assert_eq!(result, MavResult::MAV_RESULT_UNSUPPORTED);
}

#[test]
fn arming_modes_and_refusals() {
    let mut rig = Rig::new();
    rig.vehicle.failsafe = true;
    let (result, replies) = rig.command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
    assert!(replies.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(s)
        if s.text.to_str().unwrap_or("").contains("failsafe"))));
    assert!(!rig.vehicle.armed);
    rig.vehicle.failsafe = false;
    let (result, _) = rig.command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result, MavResult::MAV_RESULT_ACCEPTED);
    assert!(rig.vehicle.armed);

    // No mission: MISSION_START and DO_SET_MODE mission are refused, with a reason.
    let (result, replies) = rig.command(MavCmd::MAV_CMD_MISSION_START, [0.0; 7]);
    assert_eq!(result, MavResult::MAV_RESULT_DENIED);
    assert!(replies.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(s)
        if s.text.to_str().unwrap_or("").contains("no mission"))));
    let (result, _) = rig.command(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 4.0, 4.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result, MavResult::MAV_RESULT_DENIED);

    // DO_SET_MODE never disarms, whatever its p1 says.
    let (result, _) = rig.command(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(rig.vehicle.mode, FlightMode::Hold);
    assert!(rig.vehicle.armed);

    assert_eq!(
        rig.upload(&circle_mission()),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    let (result, _) = rig.command(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [129.0, 4.0, 4.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(rig.vehicle.started, vec![0]);
    let (result, _) = rig.command(
        MavCmd::MAV_CMD_MISSION_START,
        [1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(rig.vehicle.started, vec![0, 1]);

    // Unknown commands: UNSUPPORTED, same command id.
    let (result, _) = rig.command(MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0; 7]);
    assert_eq!(result, MavResult::MAV_RESULT_UNSUPPORTED);
}

#[test]
fn commands_for_another_system_are_ignored() {
    let mut rig = Rig::new();
    for (system, component) in [(2u8, 1u8), (1, 2), (7, 0)] {
        let replies = rig.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 1.0,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: system,
            target_component: component,
            ..Default::default()
        }));
        assert!(replies.is_empty(), "{system}/{component}: {replies:?}");
    }
    assert!(!rig.vehicle.armed);
    // Broadcast (0/0) is ours.
    let replies = rig.send(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 0,
        target_component: 0,
        ..Default::default()
    }));
    assert_eq!(replies.len(), 1);
    assert!(rig.vehicle.armed);
}

#[test]
fn mission_round_trips_bit_exact() {
    let mut rig = Rig::new();
    let items = circle_mission();
    assert_eq!(rig.upload(&items), MavMissionResult::MAV_MISSION_ACCEPTED);
    let back = rig.download();
    assert_eq!(back.len(), 2);
    for (sent, got) in items.iter().zip(&back) {
        assert!(same_bits(sent, got), "{sent:?} vs {got:?}");
    }
    let mission = rig.vehicle.mission.clone().expect("vehicle told");
    assert_eq!(
        &mission[..],
        &[
            MissionItem::ChangeSpeed { speed_m_s: 0.5 },
            MissionItem::Circle {
                center_m: [20.0, -5.0],
                radius_m: 10.0,
                direction: Direction::CounterClockwise,
                start_phase_deg: None,
                turns: 2.0,
            }
        ]
    );
}

#[test]
fn global_frames_go_through_the_origin() {
    let mut rig = Rig::new();
    let items = vec![MISSION_ITEM_INT_DATA {
        param4: f32::NAN,
        x: 470_000_000 + 8983, // ~100 m north
        y: 80_000_000,
        z: 10.0,
        seq: 0,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 1,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        autocontinue: 1,
        ..Default::default()
    }];
    assert_eq!(rig.upload(&items), MavMissionResult::MAV_MISSION_ACCEPTED);
    let mission = rig.vehicle.mission.clone().unwrap();
    let MissionItem::Waypoint { north_m, east_m } = mission[0] else {
        panic!()
    };
    assert!(
        (north_m - 100.0).abs() < 0.1 && east_m.abs() < 1e-6,
        "{north_m} {east_m}"
    );
}

#[test]
fn bad_items_are_refused_and_the_stored_mission_stays() {
    let mut rig = Rig::new();
    let good = circle_mission();
    assert_eq!(rig.upload(&good), MavMissionResult::MAV_MISSION_ACCEPTED);
    // Item `seq` of the good mission with one field spoilt.
    let spoilt = |seq: usize, spoil: fn(&mut MISSION_ITEM_INT_DATA)| {
        let mut item = good[seq].clone();
        spoil(&mut item);
        item
    };
    let cases: Vec<(MISSION_ITEM_INT_DATA, MavMissionResult)> = vec![
        (
            spoilt(1, |i| i.command = MavCmd::MAV_CMD_NAV_TAKEOFF),
            MavMissionResult::MAV_MISSION_UNSUPPORTED,
        ),
        (
            spoilt(1, |i| i.frame = MavFrame::MAV_FRAME_BODY_NED),
            MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
        ),
        (
            spoilt(1, |i| i.param1 = f32::NAN),
            MavMissionResult::MAV_MISSION_INVALID_PARAM1,
        ),
        (
            spoilt(1, |i| i.param3 = 0.0),
            MavMissionResult::MAV_MISSION_INVALID_PARAM3,
        ),
        (
            spoilt(0, |i| i.param2 = f32::NAN),
            MavMissionResult::MAV_MISSION_INVALID_PARAM2,
        ),
    ];
    for (bad, expected) in cases {
        let index = bad.seq as usize;
        let mut items = good.clone();
        items[index] = bad;
        items.push(MISSION_ITEM_INT_DATA {
            seq: 2,
            ..good[1].clone()
        });
        assert_eq!(rig.upload(&items), expected);
        let back = rig.download();
        assert_eq!(back.len(), 2);
        assert!(same_bits(&back[1], &good[1]));
    }
}

#[test]
fn unknown_command_in_an_item_is_unsupported() {
    let mut rig = Rig::new();
    rig.count(1, MavMissionType::MAV_MISSION_TYPE_MISSION);
    let mut item = super::wire::RawMissionItem {
        command: 61_234,
        frame: 1,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    };
    item.params[0] = 1.0;
    // Hand-built frame: the dialect cannot carry command 61234.
    let frame = Wire::new(255, 190).mission_item_int(&item);
    let replies = rig.send_bytes(40000, &frame);
    assert!(replies
        .iter()
        .any(|(_, m)| matches!(m, MavMessage::MISSION_ACK(a)
        if a.mavtype == MavMissionResult::MAV_MISSION_UNSUPPORTED)));
}

#[test]
fn abandoned_upload_times_out_and_changes_nothing() {
    let mut rig = Rig::new();
    assert_eq!(
        rig.upload(&circle_mission()),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    rig.count(3, MavMissionType::MAV_MISSION_TYPE_MISSION);
    let replies = rig.send(MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
        seq: 0,
        ..circle_mission()[0].clone()
    }));
    assert!(matches!(&replies[0], MavMessage::MISSION_REQUEST_INT(r) if r.seq == 1));
    let mut requests = 0;
    let mut cancelled = false;
    for _ in 0..100 {
        for (_, m) in rig.tick(Duration::from_millis(100)) {
            match m {
                MavMessage::MISSION_REQUEST_INT(r) => {
                    assert_eq!(r.seq, 1);
                    requests += 1;
                }
                MavMessage::MISSION_ACK(a) => {
                    assert_eq!(a.mavtype, MavMissionResult::MAV_MISSION_OPERATION_CANCELLED);
                    cancelled = true;
                }
                _ => {}
            }
        }
    }
    assert_eq!(requests, 4, "5 tries in all");
    assert!(cancelled);
    let back = rig.download();
    assert_eq!(back.len(), 2);
}

#[test]
fn gaps_and_duplicates_are_re_requested() {
    let mut rig = Rig::new();
    let items = circle_mission();
    rig.count(2, MavMissionType::MAV_MISSION_TYPE_MISSION);
    let replies = rig.send(MavMessage::MISSION_ITEM_INT(items[1].clone()));
    assert!(matches!(&replies[0], MavMessage::MISSION_REQUEST_INT(r) if r.seq == 0));
    rig.send(MavMessage::MISSION_ITEM_INT(items[0].clone()));
    let replies = rig.send(MavMessage::MISSION_ITEM_INT(items[0].clone()));
    assert!(matches!(&replies[0], MavMessage::MISSION_REQUEST_INT(r) if r.seq == 1));
    let replies = rig.send(MavMessage::MISSION_ITEM_INT(items[1].clone()));
    assert!(replies
        .iter()
        .any(|m| matches!(m, MavMessage::MISSION_ACK(a)
        if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED)));
}

#[test]
fn legacy_mission_item_is_accepted() {
    let mut rig = Rig::new();
    rig.count(1, MavMissionType::MAV_MISSION_TYPE_MISSION);
    let replies = rig.send(MavMessage::MISSION_ITEM(MISSION_ITEM_DATA {
        param1: 1.0,
        param3: 5.0,
        x: 3.5,
        y: -1.25,
        seq: 0,
        command: MavCmd::MAV_CMD_NAV_LOITER_TURNS,
        target_system: 1,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_LOCAL_NED,
        ..Default::default()
    }));
    assert!(replies
        .iter()
        .any(|m| matches!(m, MavMessage::MISSION_ACK(a)
        if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED)));
    let back = rig.download();
    assert_eq!((back[0].x, back[0].y), (35_000, -12_500));
    let replies = rig.send(MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
        seq: 0,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    }));
    assert!(matches!(&replies[0], MavMessage::MISSION_ITEM(i) if i.x == 3.5 && i.y == -1.25));
}

#[test]
fn parameters_list_get_set() {
    let mut rig = Rig::new();
    let replies = rig.send(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 1,
    }));
    let count = params::count() as usize;
    assert_eq!(replies.len(), count);
    for (i, m) in replies.iter().enumerate() {
        let MavMessage::PARAM_VALUE(v) = m else {
            panic!()
        };
        assert_eq!((v.param_index as usize, v.param_count as usize), (i, count));
    }
    let mut id = [0u8; 16];
    id[..9].copy_from_slice(b"CTL_ALPHA");
    let replies = rig.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 1.5,
        target_system: 1,
        target_component: 1,
        param_id: id.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    }));
    assert!(replies
        .iter()
        .any(|m| matches!(m, MavMessage::PARAM_VALUE(v) if v.param_value == 0.99)));
    assert!(replies.iter().any(|m| matches!(m, MavMessage::STATUSTEXT(s)
        if s.text.to_str().unwrap_or("").contains("CTL_ALPHA"))));
    assert!(rig.vehicle.tunables.is_none());

    let replies = rig.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 0.9,
        target_system: 1,
        target_component: 1,
        param_id: id.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    }));
    assert!(replies
        .iter()
        .any(|m| matches!(m, MavMessage::PARAM_VALUE(v) if v.param_value == 0.9)));
    assert_eq!(
        rig.vehicle.tunables.as_ref().map(|t| t.controller.alpha),
        Some(f64::from(0.9f32))
    );

    let mut id = [0u8; 16];
    id[..8].copy_from_slice(b"CTL_KIND");
    rig.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: ParamKind::Integer.encode(1.0),
        target_system: 1,
        target_component: 1,
        param_id: id.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    }));
    let replies = rig.send(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 1,
        param_id: id.into(),
    }));
    let MavMessage::PARAM_VALUE(v) = &replies[0] else {
        panic!()
    };
    assert_eq!(v.param_value, 1.0);
    assert_eq!(v.param_type, MavParamType::MAV_PARAM_TYPE_REAL32);
    let replies = rig.send(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: 0,
        target_system: 1,
        target_component: 1,
        param_id: [0u8; 16].into(),
    }));
    assert!(matches!(&replies[0], MavMessage::PARAM_VALUE(v) if v.param_index == 0));
}

#[test]
fn progress_is_reported() {
    let mut rig = Rig::new();
    assert_eq!(
        rig.upload(&circle_mission()),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    let mut snapshot = VehicleSnapshot {
        mode: FlightMode::Mission,
        armed: true,
        ..VehicleSnapshot::default()
    };
    snapshot.mission = telemetry::MissionProgress {
        run: 1,
        start_seq: 0,
        current_seq: 1,
        finished: false,
    };
    rig.gcs.on_vehicle_step(&snapshot);
    let reached: Vec<u16> = rig
        .tick(Duration::from_millis(5))
        .into_iter()
        .filter_map(|(to, m)| match m {
            MavMessage::MISSION_ITEM_REACHED(r) if to == addr(14550) => Some(r.seq),
            _ => None,
        })
        .collect();
    assert_eq!(reached, vec![0]);
    snapshot.mission.finished = true;
    rig.gcs.on_vehicle_step(&snapshot);
    let out = rig.tick(Duration::from_millis(100));
    let reached: Vec<u16> = out
        .iter()
        .filter_map(|(to, m)| match m {
            MavMessage::MISSION_ITEM_REACHED(r) if *to == addr(14550) => Some(r.seq),
            _ => None,
        })
        .collect();
    assert_eq!(reached, vec![1]);
    assert!(out
        .iter()
        .any(|(_, m)| matches!(m, MavMessage::MISSION_CURRENT(c)
        if c.mission_state == MissionState::MISSION_STATE_COMPLETE && c.total == 2)));
}

#[test]
fn junk_never_panics_and_changes_nothing() {
    let mut rig = Rig::with_config(GcsConfig::default());
    let mut seed = 0x9e37_79b9u32;
    let mut next = || {
        seed ^= seed << 13;
        seed ^= seed >> 17;
        seed ^= seed << 5;
        seed
    };
    let valid =
        Encoder::new(255, 190).encode_to_vec(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 1.0,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }));
    for round in 0..5000 {
        let bytes: Vec<u8> = match round % 3 {
            0 => (0..(next() % 300)).map(|_| next() as u8).collect(),
            1 => valid[..(next() as usize % valid.len())].to_vec(),
            _ => {
                let mut v = valid.clone();
                let i = next() as usize % v.len();
                v[i] ^= 1 << (next() % 8);
                v
            }
        };
        let out = rig
            .gcs
            .on_datagram(&bytes, addr(50000), rig.now, &mut rig.vehicle);
        assert!(out.is_empty(), "round {round}");
    }
    assert!(!rig.vehicle.armed);
    assert!(rig.gcs.peers().is_empty(), "junk made a peer");
}

/// The snapshot the vehicle side would give of the mock (at `position`, if any).
fn sync(rig: &mut Rig, position: Option<[f64; 2]>) {
    let snapshot = VehicleSnapshot {
        armed: rig.vehicle.armed,
        mode: rig.vehicle.mode,
        state: position.map(|[north_m, east_m]| crate::pilot::StateSample {
            time_usec: 1_000_000,
            north_m,
            east_m,
            yaw_rad: 0.0,
            north_velocity_m_s: 0.0,
            east_velocity_m_s: 0.0,
            yaw_rate_rad_s: 0.0,
        }),
        ..VehicleSnapshot::default()
    };
    rig.gcs.on_vehicle_step(&snapshot);
}

/// The STATUSTEXTs the client (port 40000) got, chunks joined.
fn texts(out: &[(SocketAddr, MavMessage)]) -> Vec<String> {
    let mut texts: Vec<(u16, String)> = Vec::new();
    for (to, msg) in out {
        let MavMessage::STATUSTEXT(t) = msg else {
            continue;
        };
        if *to != addr(40000) {
            continue;
        }
        let text = String::from_utf8_lossy(&t.text.to_vec())
            .trim_end_matches('\0')
            .to_string();
        match texts.last_mut() {
            Some((id, last)) if t.id != 0 && *id == t.id => last.push_str(&text),
            _ => texts.push((t.id, text)),
        }
    }
    texts.into_iter().map(|(_, text)| text).collect()
}

fn heartbeat_of(mavtype: MavType) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype,
        base_mode: MavModeFlag::empty(),
        ..Default::default()
    })
}

fn set_param(rig: &mut Rig, name: &str, value: f32, kind: ParamKind) {
    let mut id = [0u8; 16];
    id[..name.len()].copy_from_slice(name.as_bytes());
    let replies = rig.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: kind.encode(f64::from(value)),
        target_system: 1,
        target_component: 1,
        param_id: id.into(),
        param_type: kind.wire_type(),
    }));
    assert!(
        replies
            .iter()
            .any(|m| matches!(m, MavMessage::PARAM_VALUE(_))),
        "{name}: {replies:?}"
    );
}

#[test]
fn gcs_link_loss_holds_then_stays_held_until_commanded() {
    let mut rig = Rig::new();
    rig.vehicle.armed = true;
    rig.vehicle.mode = FlightMode::Manual;
    // A companion computer's heartbeat is not a ground station's.
    rig.send(heartbeat_of(MavType::MAV_TYPE_ONBOARD_CONTROLLER));
    sync(&mut rig, None);
    assert!(texts(&rig.tick(Duration::from_secs(30))).is_empty());
    rig.send(heartbeat_of(MavType::MAV_TYPE_GCS));
    sync(&mut rig, None);
    assert!(texts(&rig.tick(Duration::from_millis(4990))).is_empty());
    assert_eq!(rig.vehicle.mode, FlightMode::Manual);
    sync(&mut rig, None);
    let out = rig.tick(Duration::from_millis(20));
    assert_eq!(texts(&out), ["GCS link lost for 5.0 s: failsafe, holding"]);
    assert_eq!(rig.vehicle.mode, FlightMode::Hold);
    assert!(rig.vehicle.armed);
    // The HEARTBEAT says CRITICAL while it lasts.
    sync(&mut rig, None);
    let Some(MavMessage::HEARTBEAT(hb)) = rig.gcs.stream_message(telemetry::Stream::Heartbeat)
    else {
        panic!()
    };
    assert_eq!(hb.system_status, MavState::MAV_STATE_CRITICAL);
    assert!(texts(&rig.tick(Duration::from_secs(10))).is_empty(), "once");
    let out = rig.send_from(40000, heartbeat_of(MavType::MAV_TYPE_GCS));
    assert_eq!(
        texts(&out),
        ["GCS link back after 15.0 s: failsafe cleared"]
    );
    sync(&mut rig, None);
    rig.tick(Duration::from_secs(1));
    assert_eq!(rig.vehicle.mode, FlightMode::Hold, "held until commanded");
}

#[test]
fn gcs_link_loss_actions_are_parameters() {
    let mut rig = Rig::new();
    rig.vehicle.armed = true;
    rig.vehicle.mode = FlightMode::Mission;
    rig.send(heartbeat_of(MavType::MAV_TYPE_GCS));
    // MISSION: continue by default.
    sync(&mut rig, None);
    let out = rig.tick(Duration::from_secs(5));
    assert_eq!(
        texts(&out),
        ["GCS link lost for 5.0 s: failsafe, continuing"]
    );
    assert_eq!(
        (rig.vehicle.armed, rig.vehicle.mode),
        (true, FlightMode::Mission)
    );
    rig.send(heartbeat_of(MavType::MAV_TYPE_GCS));
    set_param(&mut rig, "FS_GCS_ACT_MIS", 2.0, ParamKind::Integer);
    set_param(&mut rig, "FS_GCS_TMO", 1.5, ParamKind::Real32);
    assert_eq!(rig.gcs.tunables().failsafe.link.gcs_timeout_s, 1.5);
    sync(&mut rig, None);
    assert!(texts(&rig.tick(Duration::from_millis(1400))).is_empty());
    sync(&mut rig, None);
    let out = rig.tick(Duration::from_millis(100));
    assert!(texts(&out)[0].ends_with("disarming"), "{:?}", texts(&out));
    assert!(!rig.vehicle.armed);
    rig.send(heartbeat_of(MavType::MAV_TYPE_GCS));
    sync(&mut rig, None);
    rig.tick(Duration::from_secs(1));
    assert!(!rig.vehicle.armed, "disarmed until commanded");
    // Out of range: refused with the choices.
    let mut id = [0u8; 16];
    id[..10].copy_from_slice(b"FS_GCS_ACT");
    let out = rig.send_from(
        40000,
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: ParamKind::Integer.encode(7.0),
            target_system: 1,
            target_component: 1,
            param_id: id.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
    );
    let text = texts(&out).join("");
    assert!(text.contains("failsafe.gcs_action = 7"), "{text}");
}

#[test]
fn a_fence_breach_holds_once_and_reports_the_return() {
    let mut rig = Rig::new();
    let fence: fence::FenceConfig = toml::from_str(
        "circle = { center = { latitude_deg = 47.0, longitude_deg = 8.0 }, radius_m = 50.0 }",
    )
    .unwrap();
    let origin = rig.gcs.config().origin;
    rig.gcs
        .set_fence(Some(fence.resolve(origin.as_ref()).unwrap()));
    rig.send(heartbeat_of(MavType::MAV_TYPE_GCS));
    rig.vehicle.armed = true;
    rig.vehicle.mode = FlightMode::Mission;
    sync(&mut rig, Some([30.0, 30.0]));
    assert!(texts(&rig.tick(Duration::from_millis(20))).is_empty());
    sync(&mut rig, Some([40.0, 35.0]));
    let out = rig.tick(Duration::from_millis(20));
    assert_eq!(texts(&out), ["fence breached at N 40.0 E 35.0 m: holding"]);
    assert_eq!(rig.vehicle.mode, FlightMode::Hold);
    sync(&mut rig, Some([41.0, 35.0]));
    assert!(texts(&rig.tick(Duration::from_millis(20))).is_empty());
    sync(&mut rig, Some([10.0, 0.0]));
    let out = rig.tick(Duration::from_millis(20));
    assert_eq!(texts(&out), ["back inside the fence at N 10.0 E 0.0 m"]);
}

/// Uploads `items` as a fence (mission type FENCE); returns the final ACK result.
fn upload_fence(rig: &mut Rig, items: &[MISSION_ITEM_INT_DATA]) -> MavMissionResult {
    let mut replies = rig.count(items.len() as u16, MavMissionType::MAV_MISSION_TYPE_FENCE);
    loop {
        match replies.pop() {
            Some(MavMessage::MISSION_REQUEST_INT(r)) => {
                assert_eq!(r.mission_type, MavMissionType::MAV_MISSION_TYPE_FENCE);
                replies = rig.send(MavMessage::MISSION_ITEM_INT(items[r.seq as usize].clone()));
            }
            Some(MavMessage::MISSION_ACK(a)) => {
                assert_eq!(a.mission_type, MavMissionType::MAV_MISSION_TYPE_FENCE);
                return a.mavtype;
            }
            Some(_) => {}
            None => panic!("fence upload stalled"),
        }
    }
}

fn fence_item(seq: u16, command: u16, p1: f32, lat_lon_e7: [i32; 2]) -> MISSION_ITEM_INT_DATA {
    // The dialect's enum has the fence commands; build through the raw wire for any number.
    let command = match command {
        5001 => MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        5003 => MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
        _ => MavCmd::MAV_CMD_NAV_FENCE_RETURN_POINT,
    };
    MISSION_ITEM_INT_DATA {
        param1: p1,
        x: lat_lon_e7[0],
        y: lat_lon_e7[1],
        z: f32::NAN,
        seq,
        command,
        target_system: 1,
        target_component: 1,
        frame: MavFrame::MAV_FRAME_GLOBAL_INT,
        mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
        ..Default::default()
    }
}

#[test]
fn a_fence_uploaded_through_the_mission_protocol_is_watched() {
    let mut rig = Rig::new();
    rig.send(heartbeat_of(MavType::MAV_TYPE_GCS));
    // An inclusion circle of 50 m about the origin (47.0, 8.0).
    let circle = [fence_item(0, 5003, 50.0, [470_000_000, 80_000_000])];
    assert_eq!(
        upload_fence(&mut rig, &circle),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    // The mission is untouched; the fence comes back bit-exact.
    assert!(rig.gcs.mission().is_empty());
    let replies = rig.send(MavMessage::MISSION_REQUEST_LIST(
        MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
        },
    ));
    assert!(
        matches!(replies.first(), Some(MavMessage::MISSION_COUNT(c)) if c.count == 1),
        "{replies:?}"
    );
    let replies = rig.send(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq: 0,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
    }));
    let Some(MavMessage::MISSION_ITEM_INT(back)) = replies.first() else {
        panic!("{replies:?}")
    };
    assert_eq!(
        (back.param1, back.x, back.y),
        (50.0, 470_000_000, 80_000_000)
    );
    assert!(back.z.is_nan());

    rig.vehicle.armed = true;
    rig.vehicle.mode = FlightMode::Mission;
    sync(&mut rig, Some([60.0, 0.0]));
    let out = rig.tick(Duration::from_millis(20));
    assert_eq!(texts(&out), ["fence breached at N 60.0 E 0.0 m: holding"]);
    assert_eq!(rig.vehicle.mode, FlightMode::Hold);

    // A polygon whose vertex counts disagree is refused; the circle stays.
    let bad = [
        fence_item(0, 5001, 4.0, [470_000_000, 80_000_000]),
        fence_item(1, 5001, 4.0, [470_010_000, 80_000_000]),
        fence_item(2, 5001, 4.0, [470_010_000, 80_010_000]),
    ];
    assert_eq!(
        upload_fence(&mut rig, &bad),
        MavMissionResult::MAV_MISSION_INVALID
    );
    let unsupported = [fence_item(0, 5000, 0.0, [470_000_000, 80_000_000])];
    assert_eq!(
        upload_fence(&mut rig, &unsupported),
        MavMissionResult::MAV_MISSION_UNSUPPORTED
    );
    assert!(rig.gcs.failsafe_active(), "the circle is still watched");
    // A triangle replaces it; the vehicle at (60, 0) is inside it.
    let triangle = [
        fence_item(0, 5001, 3.0, [469_990_000, 79_990_000]),
        fence_item(1, 5001, 3.0, [470_020_000, 80_000_000]),
        fence_item(2, 5001, 3.0, [469_990_000, 80_010_000]),
    ];
    assert_eq!(
        upload_fence(&mut rig, &triangle),
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    sync(&mut rig, Some([60.0, 0.0]));
    assert!(texts(&rig.tick(Duration::from_millis(20))).is_empty());
    assert!(!rig.gcs.failsafe_active());
    // Clearing the fence type leaves the mission alone.
    let replies = rig.send(MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_FENCE,
    }));
    assert!(replies
        .iter()
        .any(|m| matches!(m, MavMessage::MISSION_ACK(a) if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED)));
    sync(&mut rig, Some([600.0, 0.0]));
    assert!(
        texts(&rig.tick(Duration::from_millis(20))).is_empty(),
        "no fence"
    );
}

#[test]
fn px4_mode_numbers_reach_heartbeat_current_mode_and_available_modes() {
    let mut rig = Rig::with_config(GcsConfig {
        targets: vec![addr(14550)],
        mode_numbers: super::modes::ModeNumbers::Px4,
        ..GcsConfig::default()
    });
    let heartbeat = |out: &[(SocketAddr, MavMessage)]| {
        out.iter().find_map(|(_, m)| match m {
            MavMessage::HEARTBEAT(hb) => Some(hb.custom_mode),
            _ => None,
        })
    };
    assert_eq!(
        heartbeat(&rig.tick(Duration::from_millis(1))),
        Some(0x0001_0000)
    );
    let (result, replies) = rig.request_message(AVAILABLE_MODES_DATA::ID);
    assert_eq!(result, MavResult::MAV_RESULT_ACCEPTED);
    let modes: Vec<(u32, String)> = replies
        .iter()
        .filter_map(|m| match m {
            MavMessage::AVAILABLE_MODES(a) => Some((
                a.custom_mode,
                a.mode_name.to_str().unwrap_or("").to_string(),
            )),
            _ => None,
        })
        .collect();
    let expected = [
        (0x0001_0000, "MANUAL"),
        (0x0304_0000, "HOLD"),
        (0x0404_0000, "MISSION"),
    ];
    let expected: Vec<(u32, String)> = expected.iter().map(|(c, n)| (*c, n.to_string())).collect();
    assert_eq!(modes, expected);
    rig.command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    // SET_MODE with the announced HOLD: accepted, and every peer hears of it at once.
    let out = rig.send_from(
        40000,
        MavMessage::SET_MODE(auvpilot_dialect::auvpilot::SET_MODE_DATA {
            custom_mode: 0x0304_0000,
            target_system: 1,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        }),
    );
    assert_eq!(rig.vehicle.mode, FlightMode::Hold);
    assert_eq!(heartbeat(&out), Some(0x0304_0000));
    assert!(out
        .iter()
        .any(|(_, m)| matches!(m, MavMessage::CURRENT_MODE(c)
        if c.custom_mode == 0x0304_0000 && c.intended_custom_mode == 0x0304_0000)));
    // PX4's MANUAL pair; ArduSub's MANUAL number is refused, the mode kept.
    let (result, _) = rig.command(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result, MavResult::MAV_RESULT_ACCEPTED);
    assert_eq!(rig.vehicle.mode, FlightMode::Manual);
    let (result, replies) = rig.command(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result, MavResult::MAV_RESULT_ACCEPTED);
    assert!(texts_of(&replies).is_empty());
    let (result, replies) = rig.command(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 19.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    assert_eq!(result, MavResult::MAV_RESULT_DENIED);
    assert!(texts_of(&replies)
        .concat()
        .contains("not a mode of ours (PX4 numbering"));
    assert_eq!(rig.vehicle.mode, FlightMode::Hold);
}

fn texts_of(replies: &[MavMessage]) -> Vec<String> {
    replies
        .iter()
        .filter_map(|m| match m {
            MavMessage::STATUSTEXT(s) => Some(s.text.to_str().unwrap_or("").to_string()),
            _ => None,
        })
        .collect()
}

use super::modes::ModeNumbers;

/// Where the rig's MAVSDK (system 245, component 190) sends from.
const MAVSDK_PORT: u16 = 41000;

/// A frame from `system_id` at `port` (the rig's own client is 255, as QGC and MAVProxy).
fn send_as(rig: &mut Rig, system_id: u8, port: u16, msg: MavMessage) -> Datagrams {
    let bytes = Encoder::new(system_id, 190).encode_to_vec(&msg);
    rig.gcs
        .on_datagram(&bytes, addr(port), rig.now, &mut rig.vehicle)
}

fn long_command(command: MavCmd, p: [f32; 3]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        command,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
}

fn set_mode_message(custom_mode: u32) -> MavMessage {
    MavMessage::SET_MODE(SET_MODE_DATA {
        custom_mode,
        target_system: 1,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    })
}

/// The COMMAND_ACK result in `out`, and the STATUSTEXTs (to anyone).
fn ack_and_texts(out: Datagrams) -> (Option<MavResult>, String) {
    let out = decode_all(out);
    let ack = out.iter().find_map(|(_, m)| match m {
        MavMessage::COMMAND_ACK(a) => Some(a.result),
        _ => None,
    });
    let text = out
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap_or("").to_string()),
            _ => None,
        })
        .collect();
    (ack, text)
}

/// Each destination's HEARTBEAT and CURRENT_MODE `custom_mode` in `out`.
fn mode_numbers_to(out: &[(SocketAddr, MavMessage)], port: u16) -> (Option<u32>, Option<u32>) {
    let of = |want_heartbeat: bool| {
        out.iter().find_map(|(to, m)| match m {
            MavMessage::HEARTBEAT(hb) if *to == addr(port) && want_heartbeat => {
                Some(hb.custom_mode)
            }
            MavMessage::CURRENT_MODE(c) if *to == addr(port) && !want_heartbeat => {
                assert_eq!(c.custom_mode, c.intended_custom_mode);
                Some(c.custom_mode)
            }
            _ => None,
        })
    };
    (of(true), of(false))
}

fn available_modes_of(out: Datagrams) -> Vec<(u32, String)> {
    decode_all(out)
        .iter()
        .filter_map(|(_, m)| match m {
            MavMessage::AVAILABLE_MODES(a) => Some((
                a.custom_mode,
                a.mode_name.to_str().unwrap_or("").to_string(),
            )),
            _ => None,
        })
        .collect()
}

fn named(modes: &[(u32, &str)]) -> Vec<(u32, String)> {
    modes.iter().map(|(c, n)| (*c, n.to_string())).collect()
}

#[test]
fn per_peer_numbering_numbers_each_ground_station_its_own_way() {
    // Default config: per_peer. A push target (not heard from), MAVSDK (245) and QGC (255).
    let mut rig = Rig::new();
    assert_eq!(rig.gcs.config().mode_numbers, ModeNumbers::PerPeer);
    let hello = heartbeat_of(MavType::MAV_TYPE_GCS);
    send_as(&mut rig, 245, MAVSDK_PORT, hello.clone());
    send_as(&mut rig, 255, 40000, hello);
    let out = rig.tick(Duration::from_secs(2));
    assert_eq!(
        mode_numbers_to(&out, MAVSDK_PORT),
        (Some(0x0001_0000), Some(0x0001_0000))
    );
    assert_eq!(mode_numbers_to(&out, 40000), (Some(19), Some(19)));
    assert_eq!(mode_numbers_to(&out, 14550), (Some(19), Some(19)));

    // AVAILABLE_MODES in the requester's numbering, names included.
    let request = long_command(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [AVAILABLE_MODES_DATA::ID as f32, 0.0, 0.0],
    );
    let px4 = send_as(&mut rig, 245, MAVSDK_PORT, request.clone());
    assert_eq!(
        available_modes_of(px4),
        named(&[
            (0x0001_0000, "MANUAL"),
            (0x0304_0000, "HOLD"),
            (0x0404_0000, "MISSION")
        ])
    );
    let ardusub = send_as(&mut rig, 255, 40000, request);
    assert_eq!(
        available_modes_of(ardusub),
        named(&[(19, "MANUAL"), (16, "POSHOLD"), (3, "AUTO")])
    );
    // A HEARTBEAT asked for is in the requester's numbering too.
    let request = long_command(
        MavCmd::MAV_CMD_REQUEST_MESSAGE,
        [HEARTBEAT_DATA::ID as f32, 0.0, 0.0],
    );
    let out = decode_all(send_as(&mut rig, 245, MAVSDK_PORT, request));
    assert_eq!(mode_numbers_to(&out, MAVSDK_PORT).0, Some(0x0001_0000));

    // MAVSDK's hold (a PX4 pair): every peer hears of it at once, each in its own numbers,
    // encoded once per numbering (the two ArduSub peers get the very same frame).
    rig.command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    let raw = send_as(
        &mut rig,
        245,
        MAVSDK_PORT,
        long_command(MavCmd::MAV_CMD_DO_SET_MODE, [129.0, 4.0, 3.0]),
    );
    let heartbeat_frames: Vec<&(SocketAddr, Vec<u8>)> = raw
        .iter()
        .filter(|(_, bytes)| matches!(parse_frame(bytes), Some(MavMessage::HEARTBEAT(_))))
        .collect();
    assert_eq!(heartbeat_frames.len(), 3);
    let frame_to = |port| {
        let found = heartbeat_frames.iter().find(|(to, _)| *to == addr(port));
        found.map(|(_, bytes)| bytes.clone())
    };
    assert_eq!(frame_to(40000), frame_to(14550));
    assert_ne!(frame_to(40000), frame_to(MAVSDK_PORT));
    let out = decode_all(raw);
    assert_eq!(rig.vehicle.mode, FlightMode::Hold);
    assert_eq!(
        mode_numbers_to(&out, MAVSDK_PORT),
        (Some(0x0304_0000), Some(0x0304_0000))
    );
    assert_eq!(mode_numbers_to(&out, 40000), (Some(16), Some(16)));
    assert_eq!(mode_numbers_to(&out, 14550), (Some(16), Some(16)));
}

#[test]
fn per_peer_numbering_reads_each_request_in_its_senders_numbers() {
    let mut rig = Rig::new();
    rig.command(
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    );
    let do_set_mode = |p: [f32; 3]| long_command(MavCmd::MAV_CMD_DO_SET_MODE, p);
    // The same SET_MODE number means HOLD from 255 and nothing from 245 (and the other way
    // round): refused with the numbering named, the mode kept.
    let (ack, _) = ack_and_texts(send_as(&mut rig, 255, 40000, set_mode_message(16)));
    assert_eq!(ack, Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(rig.vehicle.mode, FlightMode::Hold);
    let (ack, text) = ack_and_texts(send_as(&mut rig, 245, MAVSDK_PORT, set_mode_message(19)));
    assert_eq!(ack, Some(MavResult::MAV_RESULT_DENIED));
    assert!(
        text.contains("SET_MODE 1 19: not a mode of ours (PX4 numbering"),
        "{text}"
    );
    assert_eq!(rig.vehicle.mode, FlightMode::Hold);
    let (ack, text) = ack_and_texts(send_as(&mut rig, 255, 40000, set_mode_message(0x0001_0000)));
    assert_eq!(ack, Some(MavResult::MAV_RESULT_DENIED));
    assert!(text.contains("(ArduSub numbering"), "{text}");
    assert_eq!(rig.vehicle.mode, FlightMode::Hold);
    let (ack, _) = ack_and_texts(send_as(
        &mut rig,
        245,
        MAVSDK_PORT,
        set_mode_message(0x0001_0000),
    ));
    assert_eq!(ack, Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(rig.vehicle.mode, FlightMode::Manual);
    // DO_SET_MODE (1, 0): PX4's MANUAL from 245, ArduSub's ACRO (not ours) from 255.
    let (ack, _) = ack_and_texts(send_as(
        &mut rig,
        245,
        MAVSDK_PORT,
        do_set_mode([1.0, 4.0, 3.0]),
    ));
    assert_eq!(ack, Some(MavResult::MAV_RESULT_ACCEPTED));
    let (ack, text) = ack_and_texts(send_as(&mut rig, 255, 40000, do_set_mode([1.0, 1.0, 0.0])));
    assert_eq!(ack, Some(MavResult::MAV_RESULT_DENIED));
    assert!(text.contains("(ArduSub numbering"), "{text}");
    assert_eq!(rig.vehicle.mode, FlightMode::Hold);
    let (ack, _) = ack_and_texts(send_as(
        &mut rig,
        245,
        MAVSDK_PORT,
        do_set_mode([1.0, 1.0, 0.0]),
    ));
    assert_eq!(ack, Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(rig.vehicle.mode, FlightMode::Manual);
    // The PX4 AUTO pairs (MAVSDK's hold) are read from anyone, and leave the sender's
    // numbering as it was.
    let (ack, _) = ack_and_texts(send_as(&mut rig, 255, 40000, do_set_mode([1.0, 4.0, 3.0])));
    assert_eq!(ack, Some(MavResult::MAV_RESULT_ACCEPTED));
    assert_eq!(rig.vehicle.mode, FlightMode::Hold);
    let out = rig.tick(Duration::from_secs(2));
    assert_eq!(mode_numbers_to(&out, 40000), (Some(16), Some(16)));
    assert_eq!(
        mode_numbers_to(&out, MAVSDK_PORT),
        (Some(0x0304_0000), Some(0x0304_0000))
    );
}

#[test]
fn forced_numberings_force_every_peer_and_the_system_ids_are_configurable() {
    for (numbers, expected) in [(ModeNumbers::Ardusub, 19), (ModeNumbers::Px4, 0x0001_0000)] {
        let mut rig = Rig::with_config(GcsConfig {
            targets: vec![addr(14550)],
            mode_numbers: numbers,
            ..GcsConfig::default()
        });
        let hello = heartbeat_of(MavType::MAV_TYPE_GCS);
        send_as(&mut rig, 245, MAVSDK_PORT, hello.clone());
        send_as(&mut rig, 255, 40000, hello);
        let out = rig.tick(Duration::from_secs(2));
        for port in [14550, 40000, MAVSDK_PORT] {
            let both = (Some(expected), Some(expected));
            assert_eq!(mode_numbers_to(&out, port), both, "{numbers:?} {port}");
        }
    }
    // A MAVSDK configured with another system id is named in px4_mode_system_ids.
    let mut rig = Rig::with_config(GcsConfig {
        px4_mode_system_ids: vec![200],
        ..GcsConfig::default()
    });
    let hello = heartbeat_of(MavType::MAV_TYPE_GCS);
    send_as(&mut rig, 200, 40200, hello.clone());
    send_as(&mut rig, 245, MAVSDK_PORT, hello);
    let out = rig.tick(Duration::from_secs(2));
    assert_eq!(mode_numbers_to(&out, 40200).0, Some(0x0001_0000));
    assert_eq!(mode_numbers_to(&out, MAVSDK_PORT).0, Some(19));
}

#[test]
fn px4_mode_system_ids_are_validated() {
    assert_eq!(GcsConfig::default().px4_mode_system_ids, vec![245]);
    assert_eq!(GcsConfig::default().validate(), Ok(()));
    let with = |ids: Vec<u8>| GcsConfig {
        px4_mode_system_ids: ids,
        ..GcsConfig::default()
    };
    assert_eq!(
        with(vec![245, 0]).validate(),
        Err("gcs.px4_mode_system_ids = [245, 0]: 0 is no system id (1..=255)".to_string())
    );
    assert_eq!(
        with(vec![1]).validate(),
        Err("gcs.px4_mode_system_ids = [1]: 1 is our own gcs.system_id".to_string())
    );
    assert_eq!(with(Vec::new()).validate(), Ok(()));
}

/// The vehicle end of a signed GCS link whose wall clock steps, wired as the service wires it:
/// the GCS state machine (and its link-loss failsafe) on the monotonic part of a
/// [`ManualClock`], MAVLink 2 signing on its wall part. The ground station's clock stays right.
struct SteppingLink {
    rig: Rig,
    clock: ManualClock,
    ground_clock: ManualClock,
    vehicle_signing: SigningState,
    ground_signing: SigningState,
    /// The signing timestamp of every frame the vehicle sent, in order.
    sent_timestamps: Vec<u64>,
}

impl SteppingLink {
    /// 2026-12-21 00:00 UTC, in Unix microseconds.
    const WALL_START_USEC: u64 = 1_766_275_200_000_000;

    fn new() -> Self {
        let key = SecretKey::from_bytes([7; 32]);
        let clock = ManualClock::with_wall(Self::WALL_START_USEC);
        let strict = SigningPolicy {
            sign_outgoing: true,
            allow_unsigned: false,
            unsigned_allowlist: Vec::new(),
            link_id: 0,
        };
        let mut rig = Rig::new();
        rig.vehicle.armed = true;
        rig.vehicle.mode = FlightMode::Manual;
        SteppingLink {
            rig,
            vehicle_signing: SigningState::new(key.clone(), strict.clone(), 0),
            ground_signing: SigningState::new(key, strict, 0),
            ground_clock: ManualClock::with_wall(Self::WALL_START_USEC),
            clock,
            sent_timestamps: Vec::new(),
        }
    }

    fn vehicle_now(&self) -> u64 {
        timestamp_from_unix_usec(self.clock.unix_usec())
    }

    fn ground_now(&self) -> u64 {
        timestamp_from_unix_usec(self.ground_clock.unix_usec())
    }

    /// The vehicle's datagrams signed, checked by the ground station (each must pass), decoded.
    fn deliver(&mut self, out: Datagrams) -> Vec<(SocketAddr, MavMessage)> {
        let mut delivered = Vec::new();
        for (to, mut frame) in out {
            let now = self.vehicle_now();
            assert!(self.vehicle_signing.sign(&mut frame, now));
            // The signature's last 13 bytes: link id, 48-bit timestamp (little-endian), value.
            let at = frame.len() - 12;
            let mut stamp = [0u8; 8];
            stamp[..6].copy_from_slice(&frame[at..at + 6]);
            self.sent_timestamps.push(u64::from_le_bytes(stamp));
            let raw = RawFrame { bytes: &frame };
            let verdict = self.ground_signing.verify(&raw, self.ground_now());
            assert!(verdict.is_ok(), "the ground refused our frame: {verdict:?}");
            delivered.push((to, parse_frame(&frame).expect("our frames parse")));
        }
        delivered
    }

    /// A signed GCS HEARTBEAT from the ground, which the vehicle must accept; the STATUSTEXTs.
    fn heartbeat(&mut self) -> Vec<String> {
        let mut frame = self
            .rig
            .client
            .encode_to_vec(&heartbeat_of(MavType::MAV_TYPE_GCS));
        let now = self.ground_now();
        assert!(self.ground_signing.sign(&mut frame, now));
        let verdict = self
            .vehicle_signing
            .verify(&RawFrame { bytes: &frame }, self.vehicle_now());
        assert!(
            verdict.is_ok(),
            "the vehicle refused the ground: {verdict:?}"
        );
        let mono = self.clock.now();
        let out = self
            .rig
            .gcs
            .on_datagram(&frame, addr(40000), mono, &mut self.rig.vehicle);
        texts(&self.deliver(out))
    }

    /// Both clocks `dt` later, then the GCS link's timers; the STATUSTEXTs.
    fn advance(&mut self, dt: Duration) -> Vec<String> {
        self.clock.advance(dt);
        self.ground_clock.advance(dt);
        sync(&mut self.rig, None);
        let mono = self.clock.now();
        let out = self.rig.gcs.on_tick(mono, &mut self.rig.vehicle);
        texts(&self.deliver(out))
    }

    /// Silence from the ground: the wall clock steps by `step_usec` after 2 s; nothing trips
    /// before 5 s (the timeout) and the failsafe trips at 5 s. Then the ground is back.
    fn silence_trips_at_the_timeout_despite(&mut self, step_usec: i64) {
        for tenth in 1..=49 {
            if tenth == 20 {
                self.clock.step_wall(step_usec);
            }
            let texts = self.advance(Duration::from_millis(100));
            assert!(
                texts.is_empty() && !self.rig.gcs.failsafe_active(),
                "step {step_usec} us: {texts:?} after {tenth}/10 s of silence"
            );
        }
        let texts = self.advance(Duration::from_millis(200));
        assert_eq!(
            texts,
            ["GCS link lost for 5.1 s: failsafe, holding"],
            "step {step_usec} us"
        );
        assert!(self.rig.gcs.failsafe_active());
        assert_eq!(
            self.heartbeat(),
            ["GCS link back after 5.1 s: failsafe cleared"]
        );
        self.rig.vehicle.mode = FlightMode::Manual;
    }
}

#[test]
fn wall_clock_steps_of_an_hour_neither_trip_nor_mask_the_gcs_failsafe_nor_break_signing() {
    const HOUR_USEC: i64 = 3_600_000_000;
    let mut link = SteppingLink::new();
    link.heartbeat();
    // Heartbeats every second while the wall clock steps an hour ahead, then two back.
    for second in 1..=30 {
        match second {
            10 => link.clock.step_wall(HOUR_USEC),
            20 => link.clock.step_wall(-2 * HOUR_USEC),
            _ => {}
        }
        let mut texts = link.advance(Duration::from_secs(1));
        texts.extend(link.heartbeat());
        assert!(
            texts.is_empty() && !link.rig.gcs.failsafe_active(),
            "second {second}: {texts:?}"
        );
    }
    assert_eq!(link.rig.vehicle.mode, FlightMode::Manual);
    // Silence: an hour's step either way neither trips it early nor keeps it from tripping.
    link.silence_trips_at_the_timeout_despite(HOUR_USEC);
    link.silence_trips_at_the_timeout_despite(-HOUR_USEC);
    // Our signing timestamp never went back with the wall clock (the ground checked each
    // frame: a repeated or older one is a replay).
    assert!(
        link.sent_timestamps.len() > 60,
        "{}",
        link.sent_timestamps.len()
    );
    assert!(
        link.sent_timestamps
            .windows(2)
            .all(|pair| pair[0] < pair[1]),
        "our signing timestamps went back"
    );
}
