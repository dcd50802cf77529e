//! The estimator against known trajectories, and bad input per stream.

use super::*;
use crate::allocation::Allocation;
use crate::vehicle::ActuatorSpec;
use auvpilot_dialect::auvpilot::{ATTITUDE_DATA, LOCAL_POSITION_NED_DATA};

const MAX_FORCE: f64 = 50_000.0;

/// The paper's vehicle (M = diag(215, 265, 80), D = 70 + 100|u|, ...) with an ideal wrench
/// actuator, as the filter models it.
fn navigator(config: NavConfig) -> Navigator {
    let model = NavModel {
        inertia_diag: nalgebra::Vector3::new(215.0, 265.0, 80.0),
        linear_damping: nalgebra::Vector3::new(70.0, 100.0, 50.0),
        quadratic_damping: nalgebra::Vector3::new(100.0, 200.0, 100.0),
    };
    let allocation = Allocation::from_spec(&ActuatorSpec::Wrench {
        max_surge_force_n: MAX_FORCE,
        max_sway_force_n: MAX_FORCE,
        max_yaw_moment_nm: MAX_FORCE,
    })
    .unwrap();
    Navigator::new(
        config,
        model,
        ThrustModel {
            allocation,
            time_constant_s: config.thruster_time_constant_s,
            dead_band: 0.0,
            rate_limit_per_s: 0.0,
        },
    )
}

/// A trajectory the vehicle flies in steady state: surge `u`, yaw rate `r`, from the origin
/// heading north. Returns (north, east, yaw, v_north, v_east, yaw rate) at `t`.
fn truth(u: f64, r: f64, t: f64) -> [f64; 6] {
    let psi = r * t;
    let (north, east) = if r == 0.0 {
        (u * t, 0.0)
    } else {
        (u / r * psi.sin(), u / r * (1.0 - psi.cos()))
    };
    [north, east, psi, u * psi.cos(), u * psi.sin(), r]
}

/// The thrust that holds `u`, `r` steady (nu_dot = 0): tau = C(nu) nu + D(nu) nu with v = 0.
fn steady_commands(u: f64, r: f64) -> [f32; 3] {
    let surge = (70.0 + 100.0 * u.abs()) * u;
    let sway = 215.0 * u * r;
    let yaw = (50.0 + 100.0 * r.abs()) * r;
    [
        (surge / MAX_FORCE) as f32,
        (sway / MAX_FORCE) as f32,
        (yaw / MAX_FORCE) as f32,
    ]
}

fn attitude(t: f64, state: &[f64; 6]) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: (t * 1000.0).round() as u32,
        yaw: crate::maths::wrap_angle_rad(state[2]) as f32,
        yawspeed: state[5] as f32,
        ..Default::default()
    })
}

fn position(t: f64, state: &[f64; 6]) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: (t * 1000.0).round() as u32,
        x: state[0] as f32,
        y: state[1] as f32,
        vx: state[3] as f32,
        vy: state[4] as f32,
        ..Default::default()
    })
}

/// Flies `seconds` of the trajectory: ATTITUDE at 10 Hz and LOCAL_POSITION_NED at 3 Hz, each
/// arriving `latency(t)` after its sampling, the filter asked for the state at 50 Hz control
/// instants. Returns the largest position and heading errors after the first second.
fn fly(
    nav: &mut Navigator,
    u: f64,
    r: f64,
    seconds: f64,
    latency: impl Fn(f64) -> f64,
) -> (f64, f64) {
    let mut deliveries: Vec<(f64, MavMessage)> = Vec::new();
    for n in 0..=(seconds * 10.0) as u32 {
        let t = f64::from(n) * 0.1;
        deliveries.push((t + latency(t), attitude(t, &truth(u, r, t))));
    }
    for n in 0..=(seconds * 3.0) as u32 {
        let t = f64::from(n) / 3.0 + 0.05;
        deliveries.push((t + latency(t), position(t, &truth(u, r, t))));
    }
    let errors = replay(nav, deliveries, u, r, seconds);
    (errors.position_m, errors.heading_rad)
}

/// The largest estimate errors after the first second of a replay, and how many messages
/// were delivered.
struct ReplayErrors {
    position_m: f64,
    heading_rad: f64,
    velocity_m_s: f64,
    delivered: usize,
}

/// Delivers each message at its arrival time (sorted here) and asks the filter for the state
/// at 50 Hz control instants for `seconds`, commanding the steady turn (u, r) throughout.
fn replay(
    nav: &mut Navigator,
    mut deliveries: Vec<(f64, MavMessage)>,
    u: f64,
    r: f64,
    seconds: f64,
) -> ReplayErrors {
    let commands = steady_commands(u, r);
    deliveries.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut next = 0;
    let mut errors = ReplayErrors {
        position_m: 0.0,
        heading_rad: 0.0,
        velocity_m_s: 0.0,
        delivered: 0,
    };
    for k in 0..=(seconds * 50.0) as u32 {
        let time_s = f64::from(k) * 0.02;
        while next < deliveries.len() && deliveries[next].0 <= time_s {
            nav.on_message(&deliveries[next].1);
            next += 1;
        }
        nav.on_command(time_s, &commands);
        if time_s < 1.0 {
            continue;
        }
        let estimate = nav.estimate(time_s).expect("started");
        let expected = truth(u, r, time_s);
        errors.position_m = errors
            .position_m
            .max((estimate.north_m - expected[0]).hypot(estimate.east_m - expected[1]));
        errors.heading_rad = errors
            .heading_rad
            .max(crate::maths::wrap_angle_rad(estimate.yaw_rad - expected[2]).abs());
        errors.velocity_m_s = errors.velocity_m_s.max(
            (estimate.north_velocity_m_s - expected[3])
                .hypot(estimate.east_velocity_m_s - expected[4]),
        );
    }
    errors.delivered = next;
    errors
}

#[test]
fn constant_velocity_is_predicted_through_the_latency() {
    let mut nav = navigator(NavConfig::default());
    let (position, heading) = fly(&mut nav, 1.0, 0.0, 30.0, |_| 0.1);
    // 100 ms late at 1 m/s would be 0.1 m behind without the prediction.
    assert!(position < 0.01, "position error {position} m");
    assert!(heading < 1e-3, "heading error {heading} rad");
    assert_eq!(nav.counters().filter.outliers, 0);
}

#[test]
fn steady_turn_is_predicted_through_the_latency() {
    let mut nav = navigator(NavConfig::default());
    let (position, heading) = fly(&mut nav, 1.0, 0.05, 60.0, |_| 0.1);
    assert!(position < 0.02, "position error {position} m");
    assert!(heading < 2e-3, "heading error {heading} rad");
}

#[test]
fn a_step_in_delay_reorders_the_streams_and_is_fused_in_sequence() {
    let mut nav = navigator(NavConfig::default());
    // Attitude and position both 50 ms late, then 300 ms from t = 10 s for position only, so
    // that position samples arrive after newer attitude ones (out of sequence).
    let (position, heading) = fly(&mut nav, 1.0, 0.05, 30.0, |t| {
        let position_sample = (t * 10.0).fract().abs() > 1e-6;
        if t > 10.0 && position_sample {
            0.3
        } else {
            0.05
        }
    });
    let counters = nav.counters();
    assert!(
        counters.filter.out_of_sequence > 20,
        "{:?}",
        counters.filter
    );
    assert!(position < 0.03, "position error {position} m");
    assert!(heading < 3e-3, "heading error {heading} rad");
}

#[test]
fn thruster_lag_is_in_the_prediction() {
    // The vehicle at rest is given full surge at t = 1 s; its thrust lags by 0.5 s. Without
    // measurements after t = 1 s, the prediction must follow the lagged thrust: at t = 1.5 s
    // the speed is what 63 % of the thrust builds up, not what the full thrust would.
    let config = NavConfig {
        thruster_time_constant_s: 0.5,
        ..NavConfig::default()
    };
    let mut lagged = navigator(config);
    let mut instant = navigator(NavConfig::default());
    for nav in [&mut lagged, &mut instant] {
        let rest = [0.0; 6];
        nav.on_message(&attitude(1.0, &rest));
        nav.on_message(&position(1.0, &rest));
        nav.on_command(1.0, &[0.01, 0.0, 0.0]);
    }
    let u_lagged = lagged.estimate(1.5).unwrap().north_velocity_m_s;
    let u_instant = instant.estimate(1.5).unwrap().north_velocity_m_s;
    // 500 N on 215 kg for 0.5 s is at most 1.16 m/s; lagged it is about a third of that.
    assert!(u_instant > 0.8 && u_instant < 1.17, "{u_instant}");
    assert!(
        u_lagged > 0.25 * u_instant && u_lagged < 0.5 * u_instant,
        "{u_lagged}"
    );
}

#[test]
fn an_exact_full_state_at_the_instant_passes_through_unchanged() {
    let mut nav = navigator(NavConfig::default());
    let sample = StateSample {
        time_usec: 2_000_000,
        north_m: 1.234_567_890_123,
        east_m: -9.87,
        yaw_rad: 0.3,
        north_velocity_m_s: 0.5,
        east_velocity_m_s: 0.25,
        yaw_rate_rad_s: 0.01,
    };
    nav.on_full_state(&sample);
    assert_eq!(nav.estimate(2.0), Some(sample));
    assert_ne!(nav.estimate(2.02), Some(sample));
}

#[test]
fn bad_input_per_stream_is_counted_and_never_reaches_the_estimate() {
    let mut nav = navigator(NavConfig {
        max_time_jump_s: 2.0,
        ..NavConfig::default()
    });
    let rest = [0.0; 6];
    nav.on_message(&attitude(1.0, &rest));
    nav.on_message(&position(1.0, &rest));
    // NaN on each stream.
    let mut bad = rest;
    bad[2] = f64::NAN;
    nav.on_message(&attitude(1.1, &bad));
    let mut bad = rest;
    bad[0] = f64::NAN;
    nav.on_message(&position(1.1, &bad));
    assert_eq!(nav.counters().nonfinite, 2);
    // A duplicate, and a sample from before the history.
    nav.on_message(&attitude(1.0, &rest));
    assert_eq!(nav.counters().filter.duplicate, 1);
    for n in 0..30 {
        let t = 1.2 + f64::from(n) * 0.1;
        nav.on_message(&attitude(t, &rest));
        nav.on_message(&position(t, &rest));
    }
    nav.on_message(&attitude(2.5, &rest));
    assert_eq!(nav.counters().filter.too_late, 1);
    // A wild value (an outlier) on each stream.
    let mut wild = rest;
    wild[0] = 50.0;
    nav.on_message(&position(4.25, &wild));
    let mut wild = rest;
    wild[2] = 2.0;
    nav.on_message(&attitude(4.25, &wild));
    assert_eq!(nav.counters().filter.outliers, 2);
    let estimate = nav.estimate(4.3).unwrap();
    assert!(estimate.north_m.abs() < 0.01 && estimate.yaw_rad.abs() < 0.01);
    // A clock that jumps forwards once: refused; three times in a row: the plant rebooted.
    nav.on_message(&attitude(100.0, &rest));
    assert_eq!(nav.counters().clock_jumps, 1);
    assert_eq!(nav.counters().restarts, 0);
    let mut moved = rest;
    moved[0] = 7.0;
    nav.on_message(&attitude(0.1, &moved));
    nav.on_message(&attitude(0.2, &moved));
    nav.on_message(&position(0.2, &moved));
    assert_eq!(nav.counters().restarts, 1);
    nav.on_message(&attitude(0.3, &moved));
    nav.on_message(&position(0.4, &moved));
    let estimate = nav.estimate(0.4).unwrap();
    assert!((estimate.north_m - 7.0).abs() < 0.01, "{estimate:?}");
}

#[test]
fn stale_heading_fails_safe_and_stale_position_dead_reckons_first() {
    let config = NavConfig::default();
    let mut nav = navigator(config);
    assert_eq!(nav.health(0.0), Health::NoState);
    let rest = [0.0; 6];
    nav.on_message(&attitude(1.0, &rest));
    nav.on_message(&position(1.0, &rest));
    assert_eq!(nav.health(1.1), Health::Good);
    // Heading goes on at 10 Hz; position stops.
    for n in 1..=40 {
        nav.on_message(&attitude(1.0 + f64::from(n) * 0.1, &rest));
    }
    assert!(matches!(nav.health(2.5), Health::DeadReckoning { .. }));
    assert!(nav.health(2.5).is_flyable());
    assert!(matches!(nav.health(4.5), Health::PositionLost { .. }));
    assert!(!nav.health(4.5).is_flyable());
    // Heading at 1 Hz is too slow for the 0.5 s timeout.
    let mut slow = navigator(config);
    slow.on_message(&attitude(1.0, &rest));
    slow.on_message(&position(1.0, &rest));
    slow.on_message(&position(1.5, &rest));
    assert!(matches!(slow.health(1.6), Health::HeadingStale { .. }));
    assert!(slow.health(1.6).to_string().contains("heading stale"));
}

#[test]
fn sys_status_bits_say_which_stream_is_healthy() {
    use auvpilot_dialect::auvpilot::MavSysStatusSensor as S;
    let none = sys_status_sensors(None);
    assert!(none.present.is_empty());
    let good = sys_status_sensors(Some(Health::Good));
    assert_eq!(
        good.present,
        S::MAV_SYS_STATUS_AHRS | S::MAV_SYS_STATUS_SENSOR_VISION_POSITION
    );
    assert_eq!(good.healthy, good.present);
    let reckoning = sys_status_sensors(Some(Health::DeadReckoning {
        position_age_s: 1.5,
    }));
    assert_eq!(reckoning.healthy, S::MAV_SYS_STATUS_AHRS);
    let stale = sys_status_sensors(Some(Health::HeadingStale { age_s: 0.6 }));
    assert_eq!(stale.healthy, S::MAV_SYS_STATUS_SENSOR_VISION_POSITION);
}

/// ODOMETRY of the trajectory at `t`: NED position, heading as a quaternion, the velocity in the
/// body frame (MAV_FRAME_BODY_FRD), stamped in microseconds.
fn odometry(t: f64, state: &[f64; 6]) -> MavMessage {
    let (sin, cos) = state[2].sin_cos();
    let (half_sin, half_cos) = (0.5 * state[2]).sin_cos();
    MavMessage::ODOMETRY(auvpilot_dialect::auvpilot::ODOMETRY_DATA {
        time_usec: (t * 1e6).round() as u64,
        x: state[0] as f32,
        y: state[1] as f32,
        q: [half_cos as f32, 0.0, 0.0, half_sin as f32],
        vx: (cos * state[3] + sin * state[4]) as f32,
        vy: (-sin * state[3] + cos * state[4]) as f32,
        yawspeed: state[5] as f32,
        frame_id: auvpilot_dialect::auvpilot::MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: auvpilot_dialect::auvpilot::MavFrame::MAV_FRAME_BODY_FRD,
        ..Default::default()
    })
}

#[test]
fn odometry_alone_is_fused_on_its_own_stamp_through_a_steady_turn() {
    let mut nav = navigator(NavConfig::default());
    let (u, r) = (1.0, 0.05);
    // ODOMETRY at 20 Hz (stamps off the millisecond grid: 50 ms + 0.3 ms), 100 ms late.
    let deliveries: Vec<(f64, MavMessage)> = (0..=1200u32)
        .map(|n| {
            let t = f64::from(n) * 0.05 + 0.0003;
            (t + 0.1, odometry(t, &truth(u, r, t)))
        })
        .collect();
    let errors = replay(&mut nav, deliveries, u, r, 60.0);
    let (position_error, heading_error, velocity_error, next) = (
        errors.position_m,
        errors.heading_rad,
        errors.velocity_m_s,
        errors.delivered,
    );
    let counters = nav.counters();
    assert_eq!(counters.odometry, next as u64);
    assert!(next > 1190, "{next}");
    assert_eq!(counters.rejected(), 0, "{counters:?}");
    assert_eq!(
        nav.stream_health().heading_s,
        nav.stream_health().position_s
    );
    assert!(position_error < 0.02, "position error {position_error} m");
    assert!(heading_error < 2e-3, "heading error {heading_error} rad");
    // The body velocities rotated into NED: a wrong rotation would be off by ~2 u sin(psi).
    assert!(velocity_error < 0.02, "velocity error {velocity_error} m/s");
    assert_eq!(nav.health(59.0), Health::Good);
}

#[test]
fn odometry_in_a_foreign_frame_or_with_a_bad_quaternion_is_counted_and_not_fused() {
    let mut nav = navigator(NavConfig::default());
    let state = truth(1.0, 0.0, 1.0);
    let MavMessage::ODOMETRY(good) = odometry(1.0, &state) else {
        unreachable!()
    };
    let mut foreign = good.clone();
    foreign.frame_id = auvpilot_dialect::auvpilot::MavFrame::MAV_FRAME_BODY_FRD;
    let mut zero_q = good.clone();
    zero_q.q = [0.0; 4];
    let mut nan = good.clone();
    nan.vx = f32::NAN;
    for bad in [foreign, zero_q, nan] {
        assert_eq!(nav.on_message(&MavMessage::ODOMETRY(bad)), None);
    }
    let counters = nav.counters();
    assert_eq!((counters.malformed, counters.nonfinite), (2, 1));
    assert_eq!(nav.stream_health().heading_s, None);
    assert!(nav.on_message(&MavMessage::ODOMETRY(good)).is_some());
    assert_eq!(nav.stream_health().position_s, Some(1.0));
}
