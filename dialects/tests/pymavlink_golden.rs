//! Frames produced by pymavlink 2.4.50 from auvpilot.xml (mavgen --lang=Python3
//! --wire-protocol=2.0, MAVLINK20=1), and frames our Encoder produced that pymavlink decoded
//! correctly (checked by hand with the same generated module). Guards wire compatibility
//! (field order, CRC_EXTRA, ids) without needing Python in CI.

mod common;

use auvpilot_dialect::auvpilot::*;
use auvpilot_dialect::codec::{Encoder, MavMessage, decode_datagram};
use common::*;

fn unhex(h: &str) -> Vec<u8> {
    (0..h.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&h[i..i + 2], 16).unwrap())
        .collect()
}

#[test]
fn crc_extra_matches_pymavlink() {
    use auvpilot_dialect::mavlink_core::MessageData;
    assert_eq!(AUV_CONTROLLER_STATE_DATA::EXTRA_CRC, 176);
    assert_eq!(AUV_WRENCH_SETPOINT_DATA::EXTRA_CRC, 132);
}

#[test]
fn decodes_pymavlink_controller_state() {
    let outcome = decode_datagram(
        &unhex(
            "fd4d000000ffbe187900e80300000000803f0000004000004040000080400000a0400000c0400000e0400000004100001041000020410000304100004041000050410000604100007041cdcccc3dcdcc4c3e9a99993e0224c8",
        ),
        None,
    );
    assert!(outcome.is_clean(), "{outcome:?}");
    let (header, msg) = &outcome.frames[0];
    assert_eq!((header.system_id, header.component_id), (255, 190));
    let expected = MavMessage::AUV_CONTROLLER_STATE(AUV_CONTROLLER_STATE_DATA {
        time_boot_ms: 1000,
        controller: AuvControllerKind::AUV_CONTROLLER_KIND_PID,
        sliding_surface: [1.0, 2.0, 3.0],
        adaptive_gain: [4.0, 5.0, 6.0],
        adaptation_rate: [7.0, 8.0, 9.0],
        equivalent_control: [10.0, 11.0, 12.0],
        wrench: [13.0, 14.0, 15.0],
        tracking_error: [0.1, 0.2, 0.3],
    });
    assert_eq!(*msg, expected);
}

#[test]
fn decodes_pymavlink_wrench_setpoint() {
    let outcome = decode_datagram(
        &unhex("fd15000000ffbe19790015cd5b07000000000000c03f000020c000006040019732"),
        None,
    );
    assert!(outcome.is_clean(), "{outcome:?}");
    let expected = MavMessage::AUV_WRENCH_SETPOINT(AUV_WRENCH_SETPOINT_DATA {
        time_usec: 123_456_789,
        surge_force_n: 1.5,
        sway_force_n: -2.5,
        yaw_moment_nm: 3.5,
        saturated: 1,
    });
    assert_eq!(outcome.frames[0].1, expected);
}

#[test]
fn decodes_pymavlink_heartbeat_and_mission_item_in_one_datagram() {
    let outcome = decode_datagram(
        &unhex(
            "fd09000000ffbe0000000000000006080000035c2bfd25000000ffbe4900000000000000000000000000000000c07f10270000204e0000000000000000100001000100016434",
        ),
        None,
    );
    assert!(outcome.is_clean(), "{outcome:?}");
    assert_eq!(outcome.frames.len(), 2);
    assert!(matches!(outcome.frames[0].1, MavMessage::HEARTBEAT(_)));
    match &outcome.frames[1].1 {
        MavMessage::MISSION_ITEM_INT(item) => {
            assert!(item.param4.is_nan());
            assert_eq!((item.x, item.y), (10_000, 20_000));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn decodes_pymavlink_mavlink1_heartbeat() {
    let outcome = decode_datagram(&unhex("fe0900ffbe000000000006080000032842"), None);
    assert!(outcome.is_clean(), "{outcome:?}");
    assert!(matches!(outcome.frames[0].1, MavMessage::HEARTBEAT(_)));
}

#[test]
fn encoder_output_is_stable() {
    // These exact bytes were decoded by pymavlink into the sample messages.
    let mut encoder = Encoder::new(7, 1);
    assert_eq!(
        encoder.encode_to_vec(&controller_state()),
        unhex(
            "fd4d000000070118790040e20100cdcccc3dcdcc4cbe9a99993e000048410000584100008840000080bf00000040000080000000c842000048c20000f0400000f042000020c2000010410000003f000080be0ad7233c041668"
        )
    );
    assert_eq!(
        encoder.encode_to_vec(&wrench_setpoint()),
        unhex("fd150000010701197900ea16b04c0200000000005e42000044c1000040400107dc")
    );
}
