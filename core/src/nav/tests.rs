//! The estimator against known trajectories, and bad input per stream.

use super::*;
use crate::allocation::Allocation;
use crate::vehicle::ActuatorSpec;
use auvpilot_dialect::auvpilot::{ATTITUDE_DATA, LOCAL_POSITION_NED_DATA};

const MAX_FORCE: f64 = 50_000.0;

/// The paper's vehicle (M = diag(215, 265, 80), D = 70 + 100|u|, ...) with an ideal wrench
/// actuator, as the filter models it.
fn navigator(config: NavConfig) -> Navigator {
    navigator_on(config, paper_model(1.0, 1.0))
}

/// A filter on `model` with an ideal wrench actuator.
fn navigator_on(config: NavConfig, model: NavModel) -> Navigator {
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

/// The paper vehicle's figures, scaled: `inertia` times its inertia, `damping` times its
/// damping (a plant that is not the filter's model when either is not 1).
fn paper_model(inertia: f64, damping: f64) -> NavModel {
    NavModel {
        inertia_diag: nalgebra::Vector3::new(215.0, 265.0, 80.0) * inertia,
        linear_damping: nalgebra::Vector3::new(70.0, 100.0, 50.0) * damping,
        quadratic_damping: nalgebra::Vector3::new(100.0, 200.0, 100.0) * damping,
    }
}

/// A plant for the filter to follow, with its own model and water current: the simulator's
/// equations (`M nu_dot = tau - C(nu_r) nu_r - D(nu_r) nu_r` with `nu_r = nu - J^T c`, and
/// `eta_dot = J nu`) integrated by RK4 at 1 ms.
struct Water {
    model: NavModel,
    current_ned: [f64; 2],
    /// `[N, E, psi, u, v, r]`, velocity over ground in the body frame.
    state: [f64; 6],
    time_s: f64,
}

impl Water {
    fn derivative(&self, x: &[f64; 6], tau: &[f64; 3]) -> [f64; 6] {
        let (sin, cos) = x[2].sin_cos();
        let [c_north, c_east] = self.current_ned;
        let (ur, vr, r) = (
            x[3] - (cos * c_north + sin * c_east),
            x[4] - (-sin * c_north + cos * c_east),
            x[5],
        );
        let m = &self.model.inertia_diag;
        let (dl, dq) = (&self.model.linear_damping, &self.model.quadratic_damping);
        let coriolis = [-m[1] * vr * r, m[0] * ur * r, (m[1] - m[0]) * ur * vr];
        let nu_r = [ur, vr, r];
        let mut d = [
            cos * x[3] - sin * x[4],
            sin * x[3] + cos * x[4],
            x[5],
            0.0,
            0.0,
            0.0,
        ];
        for axis in 0..3 {
            let damping = (dl[axis] + dq[axis] * nu_r[axis].abs()) * nu_r[axis];
            d[3 + axis] = (tau[axis] - coriolis[axis] - damping) / m[axis];
        }
        d
    }

    /// Advances to `to_s` under the normalised wrench commands `commands`.
    fn run_to(&mut self, to_s: f64, commands: &[f32; 3]) {
        let tau = commands.map(|c| f64::from(c) * MAX_FORCE);
        let step = |x: &[f64; 6], k: &[f64; 6], h: f64| std::array::from_fn(|i| x[i] + k[i] * h);
        while self.time_s < to_s - 1e-12 {
            let h = (to_s - self.time_s).min(0.001);
            let x = self.state;
            let k1 = self.derivative(&x, &tau);
            let k2 = self.derivative(&step(&x, &k1, h / 2.0), &tau);
            let k3 = self.derivative(&step(&x, &k2, h / 2.0), &tau);
            let k4 = self.derivative(&step(&x, &k3, h), &tau);
            self.state =
                std::array::from_fn(|i| x[i] + h / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]));
            self.time_s += h;
        }
    }

    /// `[N, E, psi, v_N, v_E, r]` as the streams report it.
    fn measured(&self) -> [f64; 6] {
        let x = &self.state;
        let (sin, cos) = x[2].sin_cos();
        [
            x[0],
            x[1],
            x[2],
            cos * x[3] - sin * x[4],
            sin * x[3] + cos * x[4],
            x[5],
        ]
    }
}

/// What a flight through [`Water`] did to the filter.
#[derive(Debug, Default)]
struct Flight {
    /// Largest position error of the estimate at the control instants after `settle_s`.
    position_error_m: f64,
    /// Largest error of the current estimate after `settle_s`.
    current_error_m_s: f64,
    measurements: u64,
}

/// Flies `plant` for `seconds` under `commands(t)` (held over each 20 ms control period):
/// ATTITUDE at 10 Hz and LOCAL_POSITION_NED at 3 Hz, sampled from the plant, 100 ms late, each
/// sample passed through `tamper(t, &mut sample)` first (`t` negated for an attitude sample).
fn fly_water(
    nav: &mut Navigator,
    plant: &mut Water,
    seconds: f64,
    settle_s: f64,
    commands: impl Fn(f64) -> [f32; 3],
    tamper: impl Fn(f64, &mut [f64; 6]),
) -> Flight {
    let latency_s = 0.1;
    let mut in_flight: Vec<(f64, MavMessage)> = Vec::new();
    let mut flight = Flight::default();
    let (mut next_attitude, mut next_position) = (0.0f64, 0.05f64);
    for k in 0..=(seconds * 50.0) as u32 {
        let time_s = f64::from(k) * 0.02;
        // Samples due in this period, taken from the plant at their own time.
        let command = commands(time_s);
        let end_s = time_s + 0.02;
        loop {
            let due = next_attitude.min(next_position);
            if due >= end_s - 1e-9 {
                break;
            }
            plant.run_to(due, &command);
            let mut sample = plant.measured();
            if due == next_attitude {
                tamper(-due, &mut sample);
                in_flight.push((due + latency_s, attitude(due, &sample)));
                next_attitude += 0.1;
            } else {
                tamper(due, &mut sample);
                in_flight.push((due + latency_s, position(due, &sample)));
                next_position += 1.0 / 3.0;
            }
        }
        in_flight.sort_by(|a, b| a.0.total_cmp(&b.0));
        while in_flight
            .first()
            .is_some_and(|(arrival, _)| *arrival <= time_s + 1e-9)
        {
            let (_, message) = in_flight.remove(0);
            nav.on_message(&message);
            flight.measurements += 1;
        }
        nav.on_command(time_s, &command);
        plant.run_to(time_s, &command);
        if time_s >= settle_s {
            let estimate = nav.estimate(time_s).expect("started");
            let truth = plant.measured();
            flight.position_error_m = flight
                .position_error_m
                .max((estimate.north_m - truth[0]).hypot(estimate.east_m - truth[1]));
            let [c_north, c_east] = nav.current_estimate().expect("started");
            let [true_north, true_east] = plant.current_ned;
            flight.current_error_m_s = flight
                .current_error_m_s
                .max((c_north - true_north).hypot(c_east - true_east));
        }
        plant.run_to(end_s, &command);
    }
    flight
}

fn at_rest(model: NavModel, current_ned: [f64; 2]) -> Water {
    Water {
        model,
        current_ned,
        state: [0.0; 6],
        time_s: 0.0,
    }
}

#[test]
fn the_jacobian_is_the_derivative_of_the_model() {
    let nav = navigator(NavConfig::default());
    let ekf = nav.ekf();
    let mut x = ekf::State::zeros();
    x.copy_from_slice(&[
        1.0, -2.0, 0.7, 0.6, -0.2, 0.1, 0.01, -0.02, 0.003, 0.25, -0.15,
    ]);
    let tau = nalgebra::Vector3::new(120.0, -40.0, 15.0);
    let a = ekf.jacobian(&x);
    for column in 0..ekf::STATES {
        let step = 1e-6;
        let (mut up, mut down) = (x, x);
        up[column] += step;
        down[column] -= step;
        let numeric = (ekf.derivative(&up, &tau) - ekf.derivative(&down, &tau)) / (2.0 * step);
        for row in 0..ekf::STATES {
            let (analytic, numeric) = (a[(row, column)], numeric[row]);
            assert!(
                (analytic - numeric).abs() < 1e-5 * (1.0 + numeric.abs()),
                "A[{row}][{column}] = {analytic}, numerically {numeric}"
            );
        }
    }
}

#[test]
fn a_constant_current_is_estimated_within_0_02_m_s_over_one_lap() {
    // 0.25 m/s towards 30 degrees; the vehicle turns a lap of 126 s through the water. The
    // filter's prior says 0.3 m/s (the default, 0.1, suits a light vehicle that learns the
    // current quickly through its damping; the paper's 215 kg one takes longer).
    let current = [
        0.25 * 30f64.to_radians().cos(),
        0.25 * 30f64.to_radians().sin(),
    ];
    let mut plant = at_rest(paper_model(1.0, 1.0), current);
    let config = NavConfig {
        current_initial_m_s: 0.3,
        ..NavConfig::default()
    };
    let mut nav = navigator(config);
    let flight = fly_water(
        &mut nav,
        &mut plant,
        200.0,
        130.0,
        |_| steady_commands(0.5, 0.05),
        |_, _| {},
    );
    let counters = nav.counters();
    assert!(flight.measurements > 2500, "{flight:?}");
    assert_eq!(counters.rejected(), 0, "{counters:?}");
    assert!(
        flight.current_error_m_s < 0.02,
        "{flight:?} {:?}",
        nav.current_estimate()
    );
    assert!(flight.position_error_m < 0.05, "{flight:?}");
}

/// Surge, sway and yaw steps that change every 8 s (a vehicle being flown, not cruising).
fn manoeuvres(t: f64) -> [f32; 3] {
    const STEPS: [[f64; 3]; 6] = [
        [150.0, 0.0, 10.0],
        [-80.0, 60.0, 0.0],
        [200.0, -50.0, -20.0],
        [0.0, 0.0, 30.0],
        [100.0, 120.0, 5.0],
        [-150.0, -30.0, -15.0],
    ];
    let step = STEPS[(t / 8.0) as usize % STEPS.len()];
    step.map(|force| (force / MAX_FORCE) as f32)
}

/// The BlueROV2 as Wu (2018) has it (the shipped vehicle files): M = diag(17, 24.2, 0.28),
/// linear damping 4.03 / 6.22 / 0.07, quadratic 18.18 / 21.66 / 1.55.
fn bluerov2_wu() -> NavModel {
    NavModel {
        inertia_diag: nalgebra::Vector3::new(17.0, 24.2, 0.28),
        linear_damping: nalgebra::Vector3::new(4.03, 6.22, 0.07),
        quadratic_damping: nalgebra::Vector3::new(18.18, 21.66, 1.55),
    }
}

/// The BlueROV2 as von Benzon et al. (2022, Table A1) have it: mass 13.5 kg, added mass 6.36 /
/// 7.12 / 0.222, linear damping 13.7 / 0 / 0, quadratic 141 / 217 / 1.5 (yaw inertia as Wu's).
fn bluerov2_von_benzon() -> NavModel {
    NavModel {
        inertia_diag: nalgebra::Vector3::new(19.86, 20.62, 0.382),
        linear_damping: nalgebra::Vector3::new(13.7, 0.0, 0.0),
        quadratic_damping: nalgebra::Vector3::new(141.0, 217.0, 1.5),
    }
}

/// BlueROV2-sized manoeuvres: surge, sway and yaw steps changing every 6 s.
fn bluerov2_manoeuvres(t: f64) -> [f32; 3] {
    const STEPS: [[f64; 3]; 6] = [
        [30.0, 0.0, 0.5],
        [-15.0, 12.0, 0.0],
        [40.0, -10.0, -1.0],
        [0.0, 0.0, 1.5],
        [20.0, 25.0, 0.3],
        [-30.0, -6.0, -0.8],
    ];
    let step = STEPS[(t / 6.0) as usize % STEPS.len()];
    step.map(|force| (force / MAX_FORCE) as f32)
}

/// The BlueROV2 of von Benzon et al. in a 0.3 m/s current behind a filter on Wu's figures:
/// the prediction is wrong all the time (damping 3-10 times, by a force that changes with every
/// manoeuvre). Returns the fraction refused, the flight and the counters.
fn fly_the_wrong_bluerov2(config: NavConfig) -> (f64, Flight, NavCounters) {
    let mut plant = at_rest(bluerov2_von_benzon(), [0.0, -0.3]);
    let mut nav = navigator_on(config, bluerov2_wu());
    let flight = fly_water(
        &mut nav,
        &mut plant,
        240.0,
        60.0,
        bluerov2_manoeuvres,
        |_, _| {},
    );
    let counters = nav.counters();
    let refused = counters.rejected() as f64 / flight.measurements as f64;
    (refused, flight, counters)
}

#[test]
fn a_plant_that_is_not_its_model_never_locks_the_gate() {
    let (refused, flight, counters) = fly_the_wrong_bluerov2(NavConfig::default());
    eprintln!("refused {refused}: {flight:?} {counters:?}");
    assert!(refused <= 0.01, "refused {refused}: {counters:?}");
    assert!(counters.filter.inflations > 0, "{counters:?}");
    // After the first minute, within a metre (0.79 m at worst, just after a 40 N step that
    // the filter's model turns into three times the speed the plant reaches).
    assert!(flight.position_error_m < 1.0, "{flight:?}");
    // Without the inflation the same flight is mostly refused and re-anchored, metres off: the
    // lock-out this filter is built against.
    let no_inflation = NavConfig {
        inflation_factor: 1.0,
        ..NavConfig::default()
    };
    let (refused, flight, counters) = fly_the_wrong_bluerov2(no_inflation);
    eprintln!("without inflation, refused {refused}: {flight:?} {counters:?}");
    assert!(refused > 0.1 && counters.filter.resets > 50, "{counters:?}");
    assert!(flight.position_error_m > 1.0, "{flight:?}");
}

#[test]
fn a_jump_of_the_position_fix_is_re_anchored_on_and_counted() {
    // From t = 60 s the position stream reports 8 m further north (a new fix after drifting):
    // the filter refuses it, widens its gate, and after `outliers_to_reset` refusals takes the
    // new position; the stream is never locked out.
    let mut plant = at_rest(paper_model(1.0, 1.0), [0.1, 0.0]);
    let mut nav = navigator(NavConfig::default());
    let shift = |t: f64, sample: &mut [f64; 6]| {
        if t >= 60.0 {
            sample[0] += 8.0;
        }
    };
    let flight = fly_water(
        &mut nav,
        &mut plant,
        120.0,
        200.0,
        |_| steady_commands(0.5, 0.05),
        shift,
    );
    let counters = nav.counters();
    eprintln!("{flight:?} {counters:?}");
    let reset_after = NavConfig::default().outliers_to_reset;
    assert_eq!(counters.filter.resets, 1, "{counters:?}");
    assert_eq!(
        counters.filter.outliers,
        u64::from(reset_after),
        "{counters:?}"
    );
    assert_eq!(counters.filter.inflations, u64::from(reset_after - 1));
    let estimate = nav.estimate(120.0).unwrap();
    let truth = plant.measured();
    assert!(
        (estimate.north_m - truth[0] - 8.0).abs() < 0.1,
        "{estimate:?} {truth:?}"
    );
}

#[test]
fn a_single_wild_position_is_refused_and_changes_nothing() {
    // One sample 3 m off at t = 50.05 s (a multipath fix), against the same flight without it.
    let wild = |t: f64, sample: &mut [f64; 6]| {
        if (t - 50.05).abs() < 1e-6 {
            sample[1] += 3.0;
        }
    };
    let fly = |tamper: &dyn Fn(f64, &mut [f64; 6])| {
        let mut plant = at_rest(paper_model(1.0, 1.0), [0.1, 0.05]);
        let mut nav = navigator(NavConfig::default());
        let commands = |_| steady_commands(0.5, 0.05);
        let flight = fly_water(&mut nav, &mut plant, 80.0, 20.0, commands, tamper);
        (flight, nav.counters(), nav.current_estimate().unwrap())
    };
    let (flight, counters, current) = fly(&wild);
    let (clean, clean_counters, clean_current) = fly(&|_, _| {});
    assert_eq!(
        (
            counters.filter.outliers,
            counters.filter.inflations,
            counters.filter.resets
        ),
        (1, 1, 0),
        "{counters:?}"
    );
    assert_eq!(clean_counters.rejected(), 0);
    assert!(flight.position_error_m < 0.05, "{flight:?}");
    assert!(
        flight.position_error_m < clean.position_error_m + 0.005,
        "{flight:?} {clean:?}"
    );
    let moved = (current[0] - clean_current[0]).hypot(current[1] - clean_current[1]);
    assert!(
        moved < 0.005,
        "the current moved by {moved} m/s: {current:?} {clean_current:?}"
    );
}

/// Gaussian noise of standard deviation 1, deterministic (xorshift64* and Box-Muller).
struct Noise(u64);

impl Noise {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn gaussian(&mut self) -> f64 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

#[test]
fn the_normalised_innovation_is_about_its_dimension_when_the_model_is_right() {
    // The plant is the filter's model and the streams carry the noise the filter assumes: the
    // mean NIS is at most the dimension of each measurement, 2 (heading, yaw rate) and 4
    // (position, velocity), and below it by the process noise's share (the plant has none;
    // 1.04 and 2.78 here). Above the dimension the filter would be overconfident.
    let config = NavConfig::default();
    let mut plant = at_rest(paper_model(1.0, 1.0), [0.1, 0.0]);
    let mut nav = navigator(config);
    let noise = std::cell::RefCell::new(Noise(0x5eed));
    let noisy = |t: f64, sample: &mut [f64; 6]| {
        let mut noise = noise.borrow_mut();
        let sigmas = if t < 0.0 {
            [
                0.0,
                0.0,
                config.heading_rad,
                0.0,
                0.0,
                config.yaw_rate_rad_s,
            ]
        } else {
            let (p, v) = (config.position_m, config.velocity_m_s);
            [p, p, 0.0, v, v, 0.0]
        };
        for (value, sigma) in sample.iter_mut().zip(sigmas) {
            *value += sigma * noise.gaussian();
        }
    };
    fly_water(&mut nav, &mut plant, 300.0, 1.0, manoeuvres, noisy);
    let counters = nav.counters();
    let nis = counters.filter.nis;
    eprintln!("{nis:?} {counters:?}");
    let heading = nis[0].mean().unwrap();
    let position = nis[1].mean().unwrap();
    assert!((0.8..=2.0).contains(&heading), "{nis:?}");
    assert!((2.0..=4.0).contains(&position), "{nis:?}");
    assert_eq!(nis[0].count, counters.attitude - 1);
    assert_eq!(counters.rejected(), 0, "{counters:?}");
}
