//! The GCS link over real UDP sockets: the real binary (`sitl --realtime` with the GCS link on
//! an ephemeral port), a raw socket speaking our dialect's codec.

mod common;

use std::net::UdpSocket;
use std::time::Duration;

use auvpilot_dialect::auvpilot::*;
use auvpilot_dialect::codec::{Encoder, MavMessage};
use common::ground::GroundLink as Client;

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
    client
        .upload(items, Duration::from_secs(3))
        .expect("upload stalled")
}

#[test]
fn heartbeat_params_missions_and_junk_over_udp() {
    let (_stack, gcs) = common::realtime_sitl_with_gcs("10");
    let mut client = Client::new(gcs, Duration::from_millis(50));
    let hb = client.connect(100, Duration::from_millis(200));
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
        junk.send_to(&bytes, gcs).unwrap();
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
