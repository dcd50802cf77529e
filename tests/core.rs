//! The control core against the equations of `docs/controller.md` and the paper's numbers.

use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use proptest::prelude::*;

use auvpilot::config::Scenario;
use auvpilot::sitl::{run_inprocess, RunOptions, RunOutcome};
use auvpilot_core::control::{TrackingError, VehicleState};
use auvpilot_core::guidance::Reference;
use auvpilot_core::maths::rotation;
use auvpilot_sim::model::rk4_step;
use auvpilot_sim::{Plant, PlantState, VehicleSpec};

fn paper_vehicle() -> VehicleSpec {
    VehicleSpec::from_file(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/sim/vehicles/paper_auv.toml"
    )))
    .unwrap()
}

fn run_scenario(file: &str, overrides: &[&str]) -> RunOutcome {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("missions")
        .join(file);
    let overrides: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
    let loaded = Scenario::load(&path, &overrides).unwrap();
    run_inprocess(&loaded, RunOptions::default()).unwrap()
}

fn paper(overrides: &[&str]) -> RunOutcome {
    run_scenario("paper_circle.toml", overrides)
}

/// The spec's C(nu) and D(nu), written out independently of the plant code.
fn coriolis_matrix(m: &Vector3<f64>, nu: &Vector3<f64>) -> Matrix3<f64> {
    let (u, v) = (nu[0], nu[1]);
    Matrix3::new(
        0.0,
        0.0,
        -m[1] * v,
        0.0,
        0.0,
        m[0] * u,
        m[1] * v,
        -m[0] * u,
        0.0,
    )
}

fn damping_matrix(nu: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(
        70.0 + 100.0 * nu[0].abs(),
        100.0 + 200.0 * nu[1].abs(),
        50.0 + 100.0 * nu[2].abs(),
    ))
}

fn rotation_rate(yaw: f64, yaw_rate: f64) -> Matrix3<f64> {
    let (s, c) = yaw.sin_cos();
    Matrix3::new(-s, -c, 0.0, c, -s, 0.0, 0.0, 0.0, 0.0) * yaw_rate
}

#[test]
fn paper_vehicle_matrices_are_the_papers() {
    let plant = Plant::from_spec(&paper_vehicle());
    assert_eq!(plant.inertia_diag, Vector3::new(215.0, 265.0, 80.0));
    let nu = Vector3::new(0.7, -0.3, 0.2);
    let damping = plant.damping_force(&nu);
    assert!((damping - damping_matrix(&nu) * nu).norm() < 1e-12);
    let coriolis = plant.coriolis_force(&nu);
    assert!((coriolis - coriolis_matrix(&plant.inertia_diag, &nu) * nu).norm() < 1e-12);
}

proptest! {
    /// eqs. (15)-(18): M_eta eta_ddot + C_eta eta_dot + D_eta eta_dot = tau + tau_E at random states.
    #[test]
    fn earth_frame_identity(
        yaw in -7.0f64..7.0, u in -2.0f64..2.0, v in -1.0f64..1.0, r in -0.5f64..0.5,
        tx in -500.0f64..500.0, ty in -500.0f64..500.0, tn in -100.0f64..100.0,
        ex in -150.0f64..150.0, ey in -150.0f64..150.0, en in -150.0f64..150.0,
    ) {
        let plant = Plant::from_spec(&paper_vehicle());
        let state = PlantState { eta_ned: Vector3::new(3.0, -4.0, yaw), nu_body: Vector3::new(u, v, r) };
        let tau = Vector3::new(tx, ty, tn);
        let tau_e = Vector3::new(ex, ey, en);
        let derivative = plant.derivative(&state, &tau, &tau_e, &[0.0, 0.0]);
        let j = rotation(yaw);
        let j_dot = rotation_rate(yaw, r);
        let j_inv = j.try_inverse().unwrap();
        let nu = state.nu_body;
        let eta_dot = j * nu;
        let eta_ddot = j_dot * nu + j * derivative.nu_body;
        let m = Matrix3::from_diagonal(&plant.inertia_diag);
        let m_eta = m * j_inv;
        let c_eta = (coriolis_matrix(&plant.inertia_diag, &nu) - m * j_inv * j_dot) * j_inv;
        let d_eta = damping_matrix(&nu) * j_inv;
        let lhs = m_eta * eta_ddot + c_eta * eta_dot + d_eta * eta_dot;
        prop_assert!((lhs - (tau + tau_e)).norm() < 1e-8 * (1.0 + (tau + tau_e).norm()), "{lhs} vs {}", tau + tau_e);
        prop_assert!((derivative.eta_ned - eta_dot).norm() < 1e-12);
    }

    /// eq. (22): s_dot = d + u_c, with d of eq. (23) and u_c = M_eta^-1 tau, by finite differences.
    #[test]
    fn sliding_surface_dynamics(
        yaw in -3.0f64..3.0, u in -1.5f64..1.5, v in -0.8f64..0.8, r in -0.3f64..0.3,
        tx in -300.0f64..300.0, ty in -300.0f64..300.0, tn in -60.0f64..60.0,
        t0 in 0.0f64..600.0,
    ) {
        let plant = Plant::from_spec(&paper_vehicle());
        let lambda = 2.0;
        let tau = Vector3::new(tx, ty, tn);
        let disturbance = |t: f64| Vector3::repeat(150.0 * (0.13 * t).sin());
        let reference = |t: f64| Reference {
            eta: Vector3::new(100.0 * (0.01 * t).sin(), 100.0 * (0.01 * t).cos(), -0.01 * t),
            eta_dot: Vector3::new((0.01 * t).cos(), -(0.01 * t).sin(), -0.01),
            eta_ddot: Vector3::new(-0.01 * (0.01 * t).sin(), -0.01 * (0.01 * t).cos(), 0.0),
        };
        let state = PlantState { eta_ned: Vector3::new(2.0, 95.0, yaw), nu_body: Vector3::new(u, v, r) };
        let surface = |t: f64, x: &PlantState| {
            let tracking = TrackingError::new(&VehicleState::new(x.eta_ned, x.nu_body), &reference(t));
            tracking.error_rate + tracking.error * lambda
        };
        let h = 1e-4;
        let step = |dt: f64| {
            rk4_step(&state, dt, |stage, x| {
                let t = match stage {
                    auvpilot_sim::model::RkStage::Start => t0,
                    auvpilot_sim::model::RkStage::Middle => t0 + dt / 2.0,
                    auvpilot_sim::model::RkStage::End => t0 + dt,
                };
                plant.derivative(x, &tau, &disturbance(t), &[0.0, 0.0])
            })
        };
        let ahead = step(h);
        let behind = step(-h);
        let s_dot = (surface(t0 + h, &ahead) - surface(t0 - h, &behind)) / (2.0 * h);
        let j = rotation(yaw);
        let m = Matrix3::from_diagonal(&plant.inertia_diag);
        let m_inv = m.try_inverse().unwrap();
        let nu = state.nu_body;
        let tracking = TrackingError::new(&VehicleState::new(state.eta_ned, nu), &reference(t0));
        let hydro = coriolis_matrix(&plant.inertia_diag, &nu) * nu + damping_matrix(&nu) * nu;
        let d = rotation_rate(yaw, r) * nu + j * m_inv * (disturbance(t0) - hydro)
            - reference(t0).eta_ddot + tracking.error_rate * lambda;
        let u_c = j * m_inv * tau;
        prop_assert!((s_dot - (d + u_c)).norm() < 1e-5, "{s_dot} vs {}", d + u_c);
    }
}

#[test]
fn steady_turn_is_an_equilibrium() {
    // With v = 0 the turn needs tau = C(nu) nu + D(nu) nu; the vehicle then circles at
    // radius u / r without changing speed.
    let plant = Plant::from_spec(&paper_vehicle());
    let nu = Vector3::new(1.0, 0.0, 0.05);
    let tau = coriolis_matrix(&plant.inertia_diag, &nu) * nu + damping_matrix(&nu) * nu;
    assert!(
        (tau - Vector3::new(170.0, 215.0 * 0.05, 50.0 * 0.05 + 100.0 * 0.05 * 0.05)).norm() < 1e-12
    );
    let mut state = PlantState {
        eta_ned: Vector3::zeros(),
        nu_body: nu,
    };
    let dt = 0.01;
    let mut max_radius_error: f64 = 0.0;
    for _ in 0..10_000 {
        state = rk4_step(&state, dt, |_, x| {
            plant.derivative(x, &tau, &Vector3::zeros(), &[0.0, 0.0])
        });
        // Circle centre: 20 m to starboard of the start, at (0, 20).
        let radius = state.eta_ned[0].hypot(state.eta_ned[1] - 20.0);
        max_radius_error = max_radius_error.max((radius - 20.0).abs());
    }
    assert!((state.nu_body - nu).norm() < 1e-9, "{}", state.nu_body);
    assert!(max_radius_error < 1e-6, "{max_radius_error}");
}

#[test]
fn coriolis_sign_shows_in_the_quiet_window() {
    let report = paper(&[]).report;
    let mean_sway = report.quiet_window.mean_tau[1];
    // Theory m11 u r = -2.15 N; a flipped C gives about +2.4 N.
    assert!(
        (-2.6..=-1.7).contains(&mean_sway),
        "quiet-window mean tau_2 = {mean_sway}"
    );
}

#[test]
fn paper_table_one_is_reproduced_within_20_percent() {
    let report = paper(&[]).report;
    let m = &report.metrics;
    let ours = [
        ("x norm", m.x.norm, 34.8379),
        ("x mean", m.x.mean, 0.0377),
        ("x max", m.x.max, 0.1198),
        ("y norm", m.y.norm, 36.0943),
        ("y mean", m.y.mean, 0.0447),
        ("y max", m.y.max, 0.1101),
        ("psi norm", m.psi.norm, 47.2898),
        ("psi mean", m.psi.mean, 0.0336),
        ("psi max", m.psi.max, 0.1546),
    ];
    for (name, value, paper_value) in ours {
        let relative = (value - paper_value).abs() / paper_value;
        assert!(
            relative < 0.20,
            "{name}: {value} vs paper {paper_value} ({:.1}% off)",
            100.0 * relative
        );
    }
    assert_eq!(report.controller, "dlasmc");
    assert_eq!(report.steps, 600_000);
}

#[test]
fn literal_sign_law_tracks_tightly_and_chatters() {
    let report = paper(&["controller.switching=sign"]).report;
    let m = &report.metrics;
    for (axis, max) in [("x", m.x.max), ("y", m.y.max), ("psi", m.psi.max)] {
        assert!(max < 2e-3, "sign law max |e_{axis}| = {max}");
    }
    assert!(
        report.chattering_tv_per_s[0] > 1e5,
        "TV tau_1 = {}",
        report.chattering_tv_per_s[0]
    );
}

#[test]
fn runs_are_deterministic() {
    let first = paper(&[
        "run.duration_s=120",
        "environment.noise.position_m=0.01",
        "environment.current.variation_sigma_m_s=0.05",
    ]);
    let second = paper(&[
        "run.duration_s=120",
        "environment.noise.position_m=0.01",
        "environment.current.variation_sigma_m_s=0.05",
    ]);
    let as_bits = |outcome: &RunOutcome| serde_json::to_string(&outcome.report.metrics).unwrap();
    assert_eq!(as_bits(&first), as_bits(&second));
    assert_eq!(first.trace, second.trace);
    // A different seed gives a different run: the seed is really used.
    let other = paper(&[
        "run.duration_s=120",
        "environment.noise.position_m=0.01",
        "environment.seed=7",
    ]);
    assert_ne!(as_bits(&first), as_bits(&other));
}

fn assert_tracks_after_60_s(overrides: &[&str]) {
    let mut all = vec!["run.metric_start_s=60"];
    all.extend_from_slice(overrides);
    let report = paper(&all).report;
    let m = &report.metrics;
    assert!(
        m.x.max < 0.5 && m.y.max < 0.5,
        "{overrides:?}: max |e_x| = {}, max |e_y| = {}",
        m.x.max,
        m.y.max
    );
}

#[test]
fn adaptive_smc_tolerates_30_percent_inertia_error() {
    assert_tracks_after_60_s(&["controller.nominal_inertia_factor=1.3"]);
}

#[test]
fn adaptive_smc_tolerates_a_constant_current() {
    assert_tracks_after_60_s(&[
        "environment.current.speed_m_s=0.3",
        "environment.current.direction_deg=30",
    ]);
}

#[test]
fn bluerov2_follows_a_small_circle_with_saturation_reported() {
    let outcome = run_scenario("bluerov2_circle.toml", &[]);
    let report = &outcome.report;
    assert_eq!(report.vehicle, "bluerov2");
    let m = &report.metrics;
    assert!(
        m.x.max < 0.3 && m.y.max < 0.3,
        "max |e| = {}, {}",
        m.x.max,
        m.y.max
    );
    assert!(
        m.x.mean < 0.05 && m.y.mean < 0.05,
        "mean |e| = {}, {}",
        m.x.mean,
        m.y.mean
    );
    // The thrusters cannot give what the start-up asks: that shows in the report.
    assert!(
        report.saturated_fraction > 0.0,
        "saturation hidden: {}",
        report.saturated_fraction
    );
    assert!(
        report.saturated_fraction < 0.2,
        "saturated most of the run: {}",
        report.saturated_fraction
    );
    let saturated_rows = outcome.trace.iter().filter(|row| row.saturated).count();
    assert!(saturated_rows > 0);
}
