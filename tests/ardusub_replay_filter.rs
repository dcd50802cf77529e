//! The real firmware's closed loop through the navigation filter: ArduSub 4.5.0 in SITL
//! (`tests/data/ardusub/circle_manual_gain1.tlog`, auvpilot flying a 10 m circle through it in
//! MANUAL) replayed into the filter the service flies ArduSub with (`config/bluerov2_ardusub.toml`:
//! its vehicle file, `[navigation]` and allocation). ArduSub's ATTITUDE and LOCAL_POSITION_NED
//! are the measurements; the MANUAL_CONTROL the pilot sent, mapped back through ArduSub's own
//! path (RC override, `norm_input`, the Vectored frame's mixing: `auvpilot::ardusub::mixing`),
//! are the thruster commands. ArduSub's simulator is its own vehicle model, not the file's: the
//! filter must absorb the difference, not refuse the stream.

mod common;

use std::path::Path;

use auvpilot::ardusub::mixing::{
    joystick_pwm_us, norm_input, vectored_motor_outputs, VectoredWiring,
};
use auvpilot::service::config::ServiceConfig;
use auvpilot::sitl::realistic::navigator_for;
use auvpilot_core::allocation::Allocation;
use auvpilot_core::nav::{NavConfig, NavCounters, Navigator};
use auvpilot_dialect::auvpilot::MavModeFlag;
use auvpilot_dialect::codec::{decode_datagram, MavMessage};

/// ArduSub's system id in the log, and the pilot's.
const ARDUSUB: u32 = 1;
const PILOT: u32 = 255;

/// What the replay gives.
struct Replay {
    navigator: Navigator,
    commands: u64,
    armed_commands: u64,
    gain: Option<f64>,
}

/// The filter of `config/bluerov2_ardusub.toml`, its `[navigation]` changed by `change`.
fn ardusub_navigator(change: impl Fn(&mut NavConfig)) -> (Navigator, VectoredWiring) {
    let path = common::root().join("config/bluerov2_ardusub.toml");
    let loaded = ServiceConfig::load(&path).unwrap();
    let vehicle = &loaded.scenario.vehicle;
    let allocation = Allocation::from_spec(&vehicle.actuator).unwrap();
    let wiring = VectoredWiring::for_vehicle(vehicle).unwrap();
    let mut config = loaded.scenario.autopilot.navigation;
    change(&mut config);
    let navigator = navigator_for(config, vehicle, allocation);
    (navigator, wiring)
}

/// The thruster commands ArduSub makes of MANUAL_CONTROL `(x, y, r)` at pilot gain `gain`.
fn thruster_commands(wiring: &VectoredWiring, inputs: [i16; 3], gain: f64) -> [f32; 4] {
    let [forward, lateral, yaw] = inputs.map(|axis| norm_input(joystick_pwm_us(axis, gain)));
    wiring.thruster_commands(&vectored_motor_outputs(forward, lateral, yaw))
}

/// Every frame of the log as (log time s, system id, message).
fn decoded(path: &Path) -> Vec<(f64, u32, MavMessage)> {
    let bytes = std::fs::read(path).unwrap();
    common::tlog_records(&bytes)
        .iter()
        .flat_map(|(stamp_us, frame)| {
            let outcome = decode_datagram(frame, None);
            let time_s = *stamp_us as f64 / 1e6;
            outcome
                .frames
                .into_iter()
                .map(move |(header, message)| (time_s, header.system_id, message))
        })
        .collect()
}

/// The log's clock against ArduSub's boot clock: the least (log time - time_boot_ms) over
/// ArduSub's ATTITUDE is the offset with the least delay. MANUAL_CONTROL carries no stamp; its
/// log time is its send time (the pilot and the bridge share a host).
fn boot_offset_s(decoded: &[(f64, u32, MavMessage)]) -> f64 {
    decoded
        .iter()
        .filter_map(|(time_s, system, message)| match message {
            MavMessage::ATTITUDE(data) if *system == ARDUSUB => {
                Some(time_s - f64::from(data.time_boot_ms) / 1000.0)
            }
            _ => None,
        })
        .fold(f64::INFINITY, f64::min)
}

fn replay(path: &Path, change: impl Fn(&mut NavConfig)) -> Replay {
    let decoded = decoded(path);
    let offset_s = boot_offset_s(&decoded);
    let (mut navigator, wiring) = ardusub_navigator(change);
    let mut replay = Replay {
        navigator: navigator.clone(),
        commands: 0,
        armed_commands: 0,
        gain: None,
    };
    let mut armed = false;
    for (time_s, system, message) in &decoded {
        match (message, *system) {
            (MavMessage::HEARTBEAT(data), ARDUSUB) => {
                armed = data
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            }
            (MavMessage::NAMED_VALUE_FLOAT(data), ARDUSUB)
                if data.name.to_str().is_ok_and(|name| name == "PilotGain") =>
            {
                replay.gain = Some(f64::from(data.value));
            }
            (MavMessage::MANUAL_CONTROL(data), PILOT) => {
                replay.commands += 1;
                let gain = replay.gain.expect("ArduSub reports its PilotGain first");
                // Disarmed, ArduSub's motors stay still whatever the pilot sends.
                let commands = if armed {
                    replay.armed_commands += 1;
                    thruster_commands(&wiring, [data.x, data.y, data.r], gain)
                } else {
                    [0.0; 4]
                };
                navigator.on_command(time_s - offset_s, &commands);
            }
            (MavMessage::ATTITUDE(_) | MavMessage::LOCAL_POSITION_NED(_), ARDUSUB) => {
                navigator.on_message(message);
            }
            _ => {}
        }
    }
    replay.navigator = navigator;
    replay
}

fn nis_line(counters: &NavCounters) -> String {
    let [heading, position] = counters.filter.nis;
    format!(
        "NIS mean: heading {:.2} over {} (2 if consistent), position {:.2} over {} (4)",
        heading.mean().unwrap_or(f64::NAN),
        heading.count,
        position.mean().unwrap_or(f64::NAN),
        position.count
    )
}

#[test]
fn ardusub_closed_loop_through_the_filter_refuses_at_most_one_percent() {
    let path = common::root().join("tests/data/ardusub/circle_manual_gain1.tlog");
    let replay = replay(&path, |_| {});
    let counters = replay.navigator.counters();
    let measurements = counters.attitude + counters.local_position;
    let refused = counters.rejected() as f64 / measurements as f64;
    let [north, east] = replay.navigator.current_estimate().unwrap();
    println!(
        "{measurements} measurements ({} ATTITUDE, {} LOCAL_POSITION_NED), {} refused ({:.2} %): \
         {} outliers, {} inflations, {} re-anchors; {}; current estimate [{north:.3}, {east:.3}] \
         m/s; {} MANUAL_CONTROL ({} armed) at pilot gain {:?}",
        counters.attitude,
        counters.local_position,
        counters.rejected(),
        100.0 * refused,
        counters.filter.outliers,
        counters.filter.inflations,
        counters.filter.resets,
        nis_line(&counters),
        replay.commands,
        replay.armed_commands,
        replay.gain,
    );
    // The log as tests/ardusub_stream.rs reads it, and the flight in it (3560 MANUAL_CONTROL).
    assert_eq!((counters.attitude, counters.local_position), (5701, 1895));
    assert_eq!(replay.commands, 3560);
    assert!(replay.armed_commands > 3000, "{}", replay.armed_commands);
    assert_eq!(replay.gain, Some(1.0));
    assert!(
        refused <= 0.01,
        "refused {:.2} %: {counters:?}",
        100.0 * refused
    );
    // Every stream kept flowing into the filter: nothing else refused.
    assert_eq!(
        counters.rejected(),
        counters.filter.outliers,
        "{counters:?}"
    );
}

#[test]
fn without_the_inflation_and_the_current_the_same_log_is_mostly_refused() {
    // The filter as it was before it learnt the current and widened its gate: a run of
    // refusals only re-anchored it, and ArduSub's own vehicle model kept the prediction off
    // (66 % refused, as on the service in the issue; with the current states but no inflation
    // 43 %, with the inflation but no current states 0.26 %).
    let path = common::root().join("tests/data/ardusub/circle_manual_gain1.tlog");
    let replay = replay(&path, |config| {
        config.inflation_factor = 1.0;
        config.current_initial_m_s = 0.0;
        config.current_noise = 0.0;
    });
    let counters = replay.navigator.counters();
    let measurements = counters.attitude + counters.local_position;
    let refused = counters.rejected() as f64 / measurements as f64;
    println!(
        "without: {} refused ({:.2} %), {} re-anchors; {}",
        counters.rejected(),
        100.0 * refused,
        counters.filter.resets,
        nis_line(&counters)
    );
    assert!(refused > 0.3, "refused {:.2} %", 100.0 * refused);
    assert!(counters.filter.resets > 100, "{counters:?}");
}
