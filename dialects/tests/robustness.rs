//! Robustness of decode_datagram: random bytes, truncated and bit-flipped valid frames.

mod common;

use auvpilot_dialect::auvpilot::*;
use auvpilot_dialect::codec::{Encoder, MavMessage, Message, decode_datagram};
use common::*;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, RngSeed};

fn config(cases: u32) -> Config {
    Config {
        cases,
        // Deterministic: a run that passed once passes always (CRC-16 collisions are possible
        // in principle for flips of the length or id bytes; a fixed seed keeps CI stable).
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(0x5EED_A0F1),
        failure_persistence: None,
        ..Config::default()
    }
}

fn f32s3() -> impl Strategy<Value = [f32; 3]> {
    prop::array::uniform3(any::<f32>())
}

fn arb_message() -> impl Strategy<Value = MavMessage> {
    prop_oneof![
        (
            any::<u32>(),
            0u8..6,
            f32s3(),
            f32s3(),
            f32s3(),
            f32s3(),
            f32s3(),
            f32s3()
        )
            .prop_map(|(t, c, s, k, r, ueq, w, e)| {
                MavMessage::AUV_CONTROLLER_STATE(AUV_CONTROLLER_STATE_DATA {
                    time_boot_ms: t,
                    controller: num_traits_from(c),
                    sliding_surface: s,
                    adaptive_gain: k,
                    adaptation_rate: r,
                    equivalent_control: ueq,
                    wrench: w,
                    tracking_error: e,
                })
            }),
        (
            any::<u64>(),
            any::<f32>(),
            any::<f32>(),
            any::<f32>(),
            0u8..2
        )
            .prop_map(|(t, x, y, n, s)| {
                MavMessage::AUV_WRENCH_SETPOINT(AUV_WRENCH_SETPOINT_DATA {
                    time_usec: t,
                    surge_force_n: x,
                    sway_force_n: y,
                    yaw_moment_nm: n,
                    saturated: s,
                })
            }),
        (any::<u32>(), prop::array::uniform6(any::<f32>())).prop_map(|(t, v)| {
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: t,
                x: v[0],
                y: v[1],
                z: v[2],
                vx: v[3],
                vy: v[4],
                vz: v[5],
            })
        }),
        (any::<u64>(), prop::array::uniform16(-1.0f32..=1.0)).prop_map(|(t, controls)| {
            MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
                time_usec: t,
                flags: HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
                controls,
                mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            })
        }),
        (any::<u32>(), any::<i32>(), any::<i32>(), any::<u16>()).prop_map(|(p, x, y, seq)| {
            let mut item = match mission_item() {
                MavMessage::MISSION_ITEM_INT(item) => item,
                _ => unreachable!(),
            };
            item.param1 = f32::from_bits(p);
            item.x = x;
            item.y = y;
            item.seq = seq;
            MavMessage::MISSION_ITEM_INT(item)
        }),
        Just(heartbeat()),
    ]
}

fn num_traits_from(c: u8) -> AuvControllerKind {
    match c {
        0 => AuvControllerKind::AUV_CONTROLLER_KIND_DLASMC,
        1 => AuvControllerKind::AUV_CONTROLLER_KIND_FIXED_SMC,
        2 => AuvControllerKind::AUV_CONTROLLER_KIND_PID,
        3 => AuvControllerKind::AUV_CONTROLLER_KIND_DLASMC_PLUS,
        4 => AuvControllerKind::AUV_CONTROLLER_KIND_CI_DLASMC,
        _ => AuvControllerKind::AUV_CONTROLLER_KIND_FFTC,
    }
}

fn encode(msg: &MavMessage, sys: u8, comp: u8) -> Vec<u8> {
    Encoder::new(sys, comp).encode_to_vec(msg)
}

proptest! {
    #![proptest_config(config(2000))]

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..1200)) {
        let outcome = decode_datagram(&bytes, None);
        prop_assert!(outcome.garbage_bytes <= bytes.len());
    }

    #[test]
    fn round_trip_any(msg in arb_message(), sys in any::<u8>(), comp in any::<u8>()) {
        let frame = encode(&msg, sys, comp);
        let outcome = decode_datagram(&frame, None);
        prop_assert!(outcome.is_clean());
        prop_assert_eq!(outcome.frames.len(), 1);
        prop_assert!(same(&outcome.frames[0].1, &msg));
        prop_assert_eq!(outcome.frames[0].0.system_id, u32::from(sys));
        prop_assert_eq!(outcome.frames[0].0.component_id, comp);
    }

    #[test]
    fn truncated_frames_decode_to_nothing_valid(
        msgs in prop::collection::vec(arb_message(), 1..4),
        cut in any::<prop::sample::Index>(),
    ) {
        let mut datagram = Vec::new();
        let mut encoder = Encoder::new(1, 1);
        let mut ends = Vec::new();
        for msg in &msgs {
            encoder.encode(msg, &mut datagram);
            ends.push(datagram.len());
        }
        let cut = cut.index(datagram.len());
        let outcome = decode_datagram(&datagram[..cut], None);
        // Exactly the frames that are complete within the cut survive, in order.
        let complete = ends.iter().filter(|&&e| e <= cut).count();
        prop_assert_eq!(outcome.frames.len(), complete, "{:?}", outcome);
        for ((_, got), want) in outcome.frames.iter().zip(&msgs) {
            prop_assert!(same(got, want));
        }
        prop_assert!(outcome.rejected.is_empty());
    }

    #[test]
    fn bit_flip_never_yields_a_different_message(
        msg in arb_message(),
        bit in any::<prop::sample::Index>(),
        with_neighbours in any::<bool>(),
    ) {
        let frame = encode(&msg, 1, 1);
        let mut datagram = Vec::new();
        let offset = if with_neighbours {
            datagram.extend(encode(&heartbeat(), 1, 1));
            datagram.len()
        } else {
            0
        };
        datagram.extend_from_slice(&frame);
        if with_neighbours {
            datagram.extend(encode(&wrench_setpoint(), 1, 1));
        }
        let bit = bit.index(frame.len() * 8);
        datagram[offset + bit / 8] ^= 1 << (bit % 8);
        let outcome = decode_datagram(&datagram, None);
        for (_, got) in &outcome.frames {
            // Only the untouched neighbours may decode; the flipped frame must not.
            prop_assert!(
                same(got, &heartbeat()) || same(got, &wrench_setpoint()),
                "flipped bit {} of {:?} decoded as {:?}", bit, msg, got
            );
        }
        prop_assert!(outcome.dropped() >= 1);
    }
}

proptest! {
    #![proptest_config(config(400))]

    // Many markers make many candidate frames, each CRC-checked: slow in debug builds, so fewer
    // cases (about 7 ms each unoptimised, 0.2 ms optimised).
    #[test]
    fn marker_heavy_bytes_never_panic(
        bytes in prop::collection::vec(prop_oneof![Just(0xFDu8), Just(0xFEu8), any::<u8>()], 0..1200)
    ) {
        let outcome = decode_datagram(&bytes, None);
        prop_assert!(outcome.garbage_bytes <= bytes.len());
    }
}

/// Exhaustive: every single bit of every sample frame, flipped one at a time.
#[test]
fn every_single_bit_flip_is_detected() {
    for msg in samples() {
        let frame = encode(&msg, 1, 1);
        for bit in 0..frame.len() * 8 {
            let mut bad = frame.clone();
            bad[bit / 8] ^= 1 << (bit % 8);
            let outcome = decode_datagram(&bad, None);
            assert!(
                outcome.frames.is_empty(),
                "{}: bit {bit} flipped still decoded: {:?}",
                msg.message_name(),
                outcome.frames
            );
        }
    }
}

/// Big inputs stay fast: a datagram-sized run of markers (worst case for resynchronisation).
#[test]
fn worst_case_datagram_is_bounded() {
    let started = std::time::Instant::now();
    for fill in [0xFDu8, 0xFE] {
        let bytes = vec![fill; 65_507];
        let outcome = decode_datagram(&bytes, None);
        assert!(outcome.frames.is_empty());
        assert_eq!(outcome.garbage_bytes, bytes.len());
    }
    let mut mixed = Vec::new();
    for i in 0..65_507u32 {
        mixed.push(if i % 3 == 0 { 0xFD } else { (i % 251) as u8 });
    }
    let _ = decode_datagram(&mixed, None);
    assert!(
        started.elapsed() < std::time::Duration::from_secs(20),
        "{:?}",
        started.elapsed()
    );
}
