//! MAVLink 2 signing (`auvpilot_dialect::signing`) through its public interface: keys, signing
//! and verifying a frame, replay, forged and stale streams. Here rather than as unit tests in
//! the crate, so that the test build does not compile the generated dialect a second time with
//! `cfg(test)` (the crate's `[lib] test = false`).

use auvpilot_dialect::auvpilot::{HEARTBEAT_DATA, MavMessage};
use auvpilot_dialect::codec::{Encoder, split_frames};
use auvpilot_dialect::signing::*;

const KEY: [u8; 32] = [7; 32];

fn frame(system_id: u8) -> Vec<u8> {
    Encoder::new(system_id, 1).encode_to_vec(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()))
}

fn state() -> SigningState {
    SigningState::new(SecretKey::from_bytes(KEY), SigningPolicy::default(), 0)
}

#[test]
fn hex_round_trip_and_errors() {
    let key = SecretKey::from_bytes(std::array::from_fn(|i| i as u8 * 7));
    assert_eq!(
        SecretKey::parse_hex(&format!("{}\n", key.to_hex())),
        Ok(key.clone())
    );
    assert_eq!(
        SecretKey::parse_hex(&key.to_hex().to_uppercase()),
        Ok(key.clone())
    );
    assert_eq!(SecretKey::parse_hex("abc"), Err(KeyError::Length(3)));
    let mut bad = key.to_hex();
    bad.replace_range(9..10, "g");
    assert_eq!(
        SecretKey::parse_hex(&bad),
        Err(KeyError::NotHex {
            position: 10,
            character: 'g'
        })
    );
    assert_eq!(format!("{key:?}"), "SecretKey(..)");
}

#[test]
fn signed_frame_verifies_once() {
    let mut tx = state();
    let mut rx = state();
    let mut bytes = frame(255);
    assert!(tx.sign(&mut bytes, 1000));
    let scan = split_frames(&bytes);
    assert_eq!(scan.frames.len(), 1, "signed frame must still pass its CRC");
    let raw = scan.frames[0];
    assert_eq!(rx.verify(&raw, 1000), Ok(Accepted::Signed));
    assert_eq!(rx.verify(&raw, 1000), Err(RejectCause::Replay));
    assert_eq!(rx.stream_timestamp(0, 255, 1), Some(1000));
    assert_eq!(rx.stats().replay, 1);
}

#[test]
fn wrong_key_and_forged_future_do_not_move_the_stream() {
    let mut real = state();
    let mut forger = SigningState::new(SecretKey::from_bytes([9; 32]), SigningPolicy::default(), 0);
    let mut rx = state();
    let mut first = frame(255);
    real.sign(&mut first, 5_000);
    let mut forged = frame(255);
    forger.sign(&mut forged, TIMESTAMP_MAX - 10);
    let mut next = frame(255);
    real.sign(&mut next, 6_000);
    let verify = |rx: &mut SigningState, bytes: &[u8]| {
        let scan = split_frames(bytes);
        rx.verify(&scan.frames[0], 5_000)
    };
    assert_eq!(verify(&mut rx, &first), Ok(Accepted::Signed));
    assert_eq!(verify(&mut rx, &forged), Err(RejectCause::BadSignature));
    assert_eq!(rx.stream_timestamp(0, 255, 1), Some(5_000));
    assert_eq!(verify(&mut rx, &next), Ok(Accepted::Signed));
}

#[test]
fn new_stream_more_than_a_minute_old_is_refused() {
    let mut tx = state();
    let mut rx = state();
    let now = 100 * NEW_STREAM_MAX_AGE;
    let mut old = frame(200);
    tx.sign(&mut old, now - NEW_STREAM_MAX_AGE - 1);
    let scan = split_frames(&old);
    assert_eq!(
        rx.verify(&scan.frames[0], now),
        Err(RejectCause::StaleStream)
    );
    let mut recent = SigningState::new(SecretKey::from_bytes(KEY), SigningPolicy::default(), 0);
    let mut ok = frame(201);
    recent.sign(&mut ok, now - NEW_STREAM_MAX_AGE + 1);
    let scan = split_frames(&ok);
    assert_eq!(rx.verify(&scan.frames[0], now), Ok(Accepted::Signed));
}

#[test]
fn unsigned_only_on_the_allowlist() {
    let mut rx = state();
    let heartbeat = frame(255);
    let scan = split_frames(&heartbeat);
    assert_eq!(rx.verify(&scan.frames[0], 0), Err(RejectCause::Unsigned));
    let radio = Encoder::new(255, 1).encode_to_vec(&MavMessage::RADIO_STATUS(
        auvpilot_dialect::auvpilot::RADIO_STATUS_DATA::default(),
    ));
    let scan = split_frames(&radio);
    assert_eq!(rx.verify(&scan.frames[0], 0), Ok(Accepted::Unsigned));
}

#[test]
fn own_timestamp_is_strictly_increasing() {
    let mut tx = state();
    let mut a = frame(1);
    let mut b = frame(1);
    tx.sign(&mut a, 50);
    tx.sign(&mut b, 10); // the wall clock stepped back
    let ts = |f: &[u8]| split_frames(f).frames[0].signature_block().map(|s| s.1);
    assert_eq!(ts(&a), Some(50));
    assert_eq!(ts(&b), Some(51));
    assert!(
        !tx.sign(&mut a, 60),
        "an already signed frame is not signed again"
    );
}
