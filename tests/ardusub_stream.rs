//! The real ArduSub firmware's stream (`tests/data/ardusub/`, a SITL flight of ArduSub 4.5.0)
//! through the vehicle link's one decode: not one valid frame is counted as garbled; ArduPilot's
//! own messages (SIMSTATE, AHRS2, ...) are counted as another dialect's, and the state streams
//! come through.

mod common;

use std::collections::BTreeMap;
use std::net::SocketAddr;

use auvpilot_core::vehicle_link::PlantLink;
use auvpilot_dialect::codec::{foreign_message, Message, Rejection};

#[test]
fn ardusub_sitl_stream_has_no_garbled_frame_and_its_own_messages_are_not_ours() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/ardusub/circle_manual_gain1.tlog"
    );
    let bytes = std::fs::read(path).unwrap();
    let ardusub: SocketAddr = "127.0.0.1:14550".parse().unwrap();
    let mut link = PlantLink::new(ardusub);
    let mut not_ours: BTreeMap<&str, u64> = BTreeMap::new();
    let mut decoded: BTreeMap<&str, u64> = BTreeMap::new();
    // Each frame as its own datagram, as ArduSub sends them (only system 1's: the pilot's and
    // the bridge's frames are in the log too).
    let frames = common::tlog_records(&bytes)
        .into_iter()
        .map(|(_, frame)| frame);
    for frame in frames.filter(|frame| {
        let system_at = if frame[0] == 0xfd { 5 } else { 3 };
        frame[system_at] == 1
    }) {
        let inbound = link.handle(frame, ardusub).unwrap();
        for (_, message) in &inbound.frames {
            *decoded.entry(message.message_name()).or_default() += 1;
        }
        for rejection in &inbound.rejected {
            let Rejection::Parse { message_id, .. } = rejection else {
                panic!("refused: {rejection}");
            };
            let (_, name) = foreign_message(*message_id)
                .unwrap_or_else(|| panic!("{rejection} is no ArduPilot message"));
            *not_ours.entry(name).or_default() += 1;
        }
    }
    let counters = *link.counters();
    assert_eq!(counters.garbled, 0, "{counters}");
    // The counts pymavlink 2.4.50 (with its ardupilotmega dialect) reads from the same log.
    let expected_not_ours = BTreeMap::from([
        ("AHRS", 687),
        ("AHRS2", 2268),
        ("EKF_STATUS_REPORT", 684),
        ("MEMINFO", 458),
        ("RANGEFINDER", 687),
        ("SIMSTATE", 2289),
    ]);
    assert_eq!(not_ours, expected_not_ours);
    assert_eq!(counters.not_ours, expected_not_ours.values().sum::<u64>());
    assert_eq!(decoded["ATTITUDE"], 5701);
    assert_eq!(decoded["LOCAL_POSITION_NED"], 1895);
    assert_eq!(decoded["HEARTBEAT"], 231);
    assert_eq!(decoded["VFR_HUD"], 2289);
    // Nothing of it is a refusal a healthy link never produces.
    assert_eq!(counters.suspicious(), 0, "{counters}");
}
