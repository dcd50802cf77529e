mod common;

use std::sync::Arc;

use auvpilot_dialect::auvpilot::{AUV_CONTROLLER_STATE_DATA, AUV_WRENCH_SETPOINT_DATA};
use auvpilot_dialect::codec::{
    Encoder, MavHeader, MavMessage, MavlinkVersion, Rejection, Signing, decode_datagram,
};
use auvpilot_dialect::mavlink_core::{MAVLinkV1MessageRaw, Message, MessageData, calculate_crc};
use common::*;

const KEY: [u8; 32] = [7u8; 32];

#[test]
fn message_ids_and_names() {
    assert_eq!(AUV_CONTROLLER_STATE_DATA::ID, 31000);
    assert_eq!(AUV_WRENCH_SETPOINT_DATA::ID, 31001);
    assert_eq!(controller_state().message_name(), "AUV_CONTROLLER_STATE");
    assert_eq!(
        MavMessage::message_id_from_name("AUV_WRENCH_SETPOINT"),
        Some(31001)
    );
}

#[test]
fn round_trip_each_sample() {
    let mut encoder = Encoder::new(1, 1);
    for (i, msg) in samples().iter().enumerate() {
        let datagram = encoder.encode_to_vec(msg);
        assert_eq!(datagram[0], 0xFD, "always MAVLink 2");
        let outcome = decode_datagram(&datagram, None);
        assert!(outcome.is_clean(), "{}: {outcome:?}", msg.message_name());
        assert_eq!(outcome.frames.len(), 1);
        let (header, decoded) = &outcome.frames[0];
        assert_eq!(
            *header,
            MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: i as u8
            }
        );
        assert!(same(decoded, msg), "{decoded:?} != {msg:?}");
    }
    assert_eq!(encoder.sequence(), samples().len() as u8);
}

#[test]
fn nan_param_survives_bit_exact() {
    let mut encoder = Encoder::new(1, 1);
    let outcome = decode_datagram(&encoder.encode_to_vec(&mission_item()), None);
    match &outcome.frames[0].1 {
        MavMessage::MISSION_ITEM_INT(item) => {
            assert_eq!(item.param4.to_bits(), f32::NAN.to_bits());
            assert_eq!(item.x, 100_000);
        }
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn encode_appends_and_reports_length() {
    let mut encoder = Encoder::new(3, 200);
    let mut out = vec![0xAA];
    let n = encoder.encode(&heartbeat(), &mut out);
    assert_eq!(out.len(), 1 + n);
    // HEARTBEAT payload is 9 bytes, no trailing zeros here: 10 header + 9 + 2 crc.
    assert_eq!(n, 21);
}

#[test]
fn sequence_wraps() {
    let mut encoder = Encoder::new(1, 1);
    let mut last = None;
    for _ in 0..300 {
        let outcome = decode_datagram(&encoder.encode_to_vec(&heartbeat()), None);
        let seq = outcome.frames[0].0.sequence;
        if let Some(prev) = last {
            assert_eq!(seq, u8::wrapping_add(prev, 1));
        }
        last = Some(seq);
    }
}

#[test]
fn default_messages_encode_without_panic() {
    // Every message of the dialect (default values) encodes and decodes back.
    let mut encoder = Encoder::new(255, 255);
    let mut count = 0;
    for id in 0..=u16::MAX as u32 {
        if let Some(msg) = MavMessage::default_message_from_id(id) {
            let datagram = encoder.encode_to_vec(&msg);
            let outcome = decode_datagram(&datagram, None);
            assert!(outcome.is_clean(), "{}: {outcome:?}", msg.message_name());
            assert!(same(&outcome.frames[0].1, &msg), "{}", msg.message_name());
            count += 1;
        }
    }
    assert!(count > 200, "only {count} messages");
}

#[test]
fn two_frames_in_one_datagram() {
    let mut encoder = Encoder::new(1, 1);
    let mut datagram = Vec::new();
    encoder.encode(&actuator_controls(), &mut datagram);
    encoder.encode(&wrench_setpoint(), &mut datagram);
    let outcome = decode_datagram(&datagram, None);
    assert!(outcome.is_clean(), "{outcome:?}");
    assert_eq!(outcome.frames.len(), 2);
    assert!(same(&outcome.frames[0].1, &actuator_controls()));
    assert!(same(&outcome.frames[1].1, &wrench_setpoint()));
    assert_eq!(outcome.frames[0].0.sequence, 0);
    assert_eq!(outcome.frames[1].0.sequence, 1);
}

#[test]
fn all_samples_in_one_datagram() {
    let mut encoder = Encoder::new(1, 1);
    let mut datagram = Vec::new();
    for msg in samples() {
        encoder.encode(&msg, &mut datagram);
    }
    let outcome = decode_datagram(&datagram, None);
    assert!(outcome.is_clean());
    assert_eq!(outcome.frames.len(), samples().len());
}

#[test]
fn garbage_before_between_and_after_is_skipped_and_counted() {
    let mut encoder = Encoder::new(1, 1);
    let mut datagram = b"hello".to_vec();
    encoder.encode(&local_position(), &mut datagram);
    datagram.extend_from_slice(&[0x00, 0xFE, 0x01, 0xFD, 0x02, 0x03]); // fake markers too
    encoder.encode(&controller_state(), &mut datagram);
    datagram.extend_from_slice(&[0x55; 3]);
    let outcome = decode_datagram(&datagram, None);
    assert_eq!(outcome.frames.len(), 2, "{outcome:?}");
    assert!(same(&outcome.frames[0].1, &local_position()));
    assert!(same(&outcome.frames[1].1, &controller_state()));
    assert_eq!(outcome.garbled, 3);
    assert_eq!(outcome.garbage_bytes, 5 + 6 + 3);
    assert!(outcome.rejected.is_empty());
    assert_eq!(outcome.dropped(), 3);
}

#[test]
fn truncated_candidate_does_not_hide_later_frames() {
    // A fake MAVLink 2 header claiming a 255-byte payload, then two real frames that fit inside
    // the claimed length and end the datagram.
    let mut encoder = Encoder::new(1, 1);
    let mut datagram = vec![0xFD, 0xFF, 0x00, 0x00];
    encoder.encode(&heartbeat(), &mut datagram);
    encoder.encode(&wrench_setpoint(), &mut datagram);
    // And a truncated frame at the end.
    let tail = encoder.encode_to_vec(&controller_state());
    datagram.extend_from_slice(&tail[..tail.len() - 4]);
    let outcome = decode_datagram(&datagram, None);
    assert_eq!(outcome.frames.len(), 2, "{outcome:?}");
    assert!(same(&outcome.frames[0].1, &heartbeat()));
    assert!(same(&outcome.frames[1].1, &wrench_setpoint()));
    assert_eq!(outcome.garbled, 2);
    assert_eq!(outcome.garbage_bytes, 4 + tail.len() - 4);
}

#[test]
fn corrupted_frame_between_good_ones() {
    let mut encoder = Encoder::new(1, 1);
    let mut datagram = Vec::new();
    encoder.encode(&heartbeat(), &mut datagram);
    let start = datagram.len();
    encoder.encode(&mission_item(), &mut datagram);
    let end = datagram.len();
    datagram[start + 15] ^= 0x10; // payload bit
    encoder.encode(&heartbeat(), &mut datagram);
    let outcome = decode_datagram(&datagram, None);
    assert_eq!(outcome.frames.len(), 2, "{outcome:?}");
    assert_eq!(outcome.garbled, 1);
    assert_eq!(outcome.garbage_bytes, end - start);
}

#[test]
fn mavlink1_frames_decode() {
    let header = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: 9,
    };
    let mut raw = MAVLinkV1MessageRaw::new();
    raw.serialize_message(header, &heartbeat());
    let mut datagram = raw.raw_bytes().to_vec();
    let mut raw = MAVLinkV1MessageRaw::new();
    raw.serialize_message(header, &local_position());
    datagram.extend_from_slice(raw.raw_bytes());
    // mixed with a MAVLink 2 frame
    Encoder::new(1, 1).encode(&wrench_setpoint(), &mut datagram);

    let outcome = decode_datagram(&datagram, None);
    assert!(outcome.is_clean(), "{outcome:?}");
    assert_eq!(outcome.frames.len(), 3);
    assert_eq!(outcome.frames[0].0, header);
    assert!(same(&outcome.frames[0].1, &heartbeat()));
    assert!(same(&outcome.frames[1].1, &local_position()));
    assert!(same(&outcome.frames[2].1, &wrench_setpoint()));
}

/// Re-checksums a MAVLink 2 frame (unsigned, 8-bit system id) after its bytes were edited.
fn fix_crc(frame: &mut [u8], extra_crc: u8) {
    let n = frame.len();
    let crc = calculate_crc(&frame[1..n - 2], extra_crc);
    frame[n - 2..].copy_from_slice(&crc.to_le_bytes());
}

#[test]
fn invalid_enum_is_rejected_as_parse_error() {
    let mut frame = Encoder::new(1, 1).encode_to_vec(&controller_state());
    // controller is the last payload byte (after 4 + 18 * 4 bytes); CI_DLASMC = 4 keeps it.
    assert_eq!(frame[10 + 76], 4);
    frame[10 + 76] = 9;
    fix_crc(&mut frame, AUV_CONTROLLER_STATE_DATA::EXTRA_CRC);
    let outcome = decode_datagram(&frame, None);
    assert!(outcome.frames.is_empty());
    assert_eq!(outcome.garbled, 0);
    assert!(
        matches!(
            outcome.rejected.as_slice(),
            [Rejection::Parse {
                message_id: 31000,
                ..
            }]
        ),
        "{outcome:?}"
    );
    assert_eq!(outcome.dropped(), 1);
    // Display works
    let _ = outcome.rejected[0].to_string();
}

#[test]
fn unknown_message_id_is_dropped() {
    // A frame with an id this dialect lacks (the generated extra_crc for unknown ids is 0).
    let mut frame = Encoder::new(1, 1).encode_to_vec(&heartbeat());
    frame[7..10].copy_from_slice(&[0x39, 0x30, 0x00]); // 12345
    fix_crc(&mut frame, 0);
    let outcome = decode_datagram(&frame, None);
    assert!(outcome.frames.is_empty());
    assert_eq!(outcome.dropped(), 1, "{outcome:?}");
    // With a checksum made for some other extra CRC, it is just garbage.
    fix_crc(&mut frame, 77);
    let outcome = decode_datagram(&frame, None);
    assert!(outcome.frames.is_empty());
    assert_eq!((outcome.garbled, outcome.garbage_bytes), (1, frame.len()));
}

#[test]
fn empty_datagram() {
    let outcome = decode_datagram(&[], None);
    assert!(outcome.frames.is_empty());
    assert!(outcome.is_clean());
    assert_eq!(outcome.garbage_bytes, 0);
}

#[test]
fn signed_round_trip() {
    let tx = Arc::new(Signing::new(KEY, 3, true, false));
    let rx = Signing::new(KEY, 0, false, false);
    let mut encoder = Encoder::new(1, 1).with_signing(tx);
    let mut datagram = Vec::new();
    for msg in samples() {
        encoder.encode(&msg, &mut datagram);
    }
    assert_eq!(datagram[2] & 0x01, 0x01, "signed flag set");
    let outcome = decode_datagram(&datagram, Some(&rx));
    assert!(outcome.is_clean(), "{outcome:?}");
    assert_eq!(outcome.frames.len(), samples().len());
    for ((_, got), want) in outcome.frames.iter().zip(samples()) {
        assert!(same(got, &want));
    }
    // A receiver without a key still reads signed frames.
    let outcome = decode_datagram(&datagram, None);
    assert_eq!(outcome.frames.len(), samples().len());
}

#[test]
fn wrong_key_is_rejected() {
    let tx = Arc::new(Signing::new(KEY, 0, true, false));
    let rx = Signing::new([8u8; 32], 0, false, true); // even with unsigned allowed
    let mut encoder = Encoder::new(1, 1).with_signing(tx);
    let datagram = encoder.encode_to_vec(&wrench_setpoint());
    let outcome = decode_datagram(&datagram, Some(&rx));
    assert!(outcome.frames.is_empty());
    assert!(
        matches!(
            outcome.rejected.as_slice(),
            [Rejection::BadSignature {
                message_id: 31001,
                ..
            }]
        ),
        "{outcome:?}"
    );
    assert_eq!(outcome.garbled, 0);
}

#[test]
fn replay_is_rejected() {
    let tx = Arc::new(Signing::new(KEY, 0, true, false));
    let rx = Signing::new(KEY, 0, false, false);
    let mut encoder = Encoder::new(1, 1).with_signing(tx);
    let datagram = encoder.encode_to_vec(&heartbeat());
    assert_eq!(decode_datagram(&datagram, Some(&rx)).frames.len(), 1);
    let again = decode_datagram(&datagram, Some(&rx));
    assert!(again.frames.is_empty());
    assert!(matches!(
        again.rejected.as_slice(),
        [Rejection::Replay { .. }]
    ));
    assert_eq!(rx.stats().replay, 1);
    // The next (newer) frame passes.
    let next = encoder.encode_to_vec(&heartbeat());
    assert_eq!(decode_datagram(&next, Some(&rx)).frames.len(), 1);
}

#[test]
fn unsigned_policy() {
    let strict = Signing::new(KEY, 0, false, false);
    let lenient = Signing::new(KEY, 0, false, true);
    let v2 = Encoder::new(1, 1).encode_to_vec(&heartbeat());
    let mut raw = MAVLinkV1MessageRaw::new();
    raw.serialize_message(
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        },
        &heartbeat(),
    );
    let v1 = raw.raw_bytes().to_vec();
    for datagram in [&v2, &v1] {
        let outcome = decode_datagram(datagram, Some(&strict));
        assert!(outcome.frames.is_empty());
        assert!(matches!(
            outcome.rejected.as_slice(),
            [Rejection::Unsigned { .. }]
        ));
        assert_eq!(decode_datagram(datagram, Some(&lenient)).frames.len(), 1);
    }
    // An encoder whose signing does not sign outgoing frames sends unsigned ones.
    let mut encoder = Encoder::new(1, 1).with_signing(Arc::new(strict));
    assert_eq!(encoder.encode_to_vec(&heartbeat())[2] & 0x01, 0);
}

#[test]
fn frame_versions() {
    // Sanity on the re-exports.
    let _ = MavlinkVersion::V2;
    let d = Encoder::new(1, 1).encode_to_vec(&heartbeat());
    assert_eq!(d[0], 0xFD);
}

#[test]
fn types_are_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<Signing>();
    check::<Encoder>();
    check::<MavMessage>();
}
