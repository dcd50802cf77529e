//! The improvements of `docs/controller.md` ("Beyond the paper"), held to its reference figures: DL-ASMC+ and CI-DL-ASMC on
//! the paper scenario with the join on, stability at dt = 10 ms where the paper's law diverges,
//! the stress case, and seeded measurement noise and state-sample loss.

use std::path::PathBuf;

use auvpilot::config::{LoadedScenario, Scenario};
use auvpilot::sitl::report::Report;
use auvpilot::sitl::{run_inprocess, RunOptions, SitlError};
use auvpilot_core::control::ControlError;
use auvpilot_sim::environment::NoiseConfig;
use auvpilot_sim::{EnvironmentConfig, PlantState, Simulator, VehicleSpec};
use nalgebra::Vector3;

fn paper_scenario() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("missions/paper_circle.toml")
}

/// The paper scenario with the join on (it ships with the join off, as the paper) and `extra`.
fn load(controller: &str, extra: &[&str]) -> LoadedScenario {
    let mut overrides = vec![
        format!("controller.kind=\"{controller}\""),
        "guidance.join_time_s=20".to_string(),
    ];
    overrides.extend(extra.iter().map(|s| s.to_string()));
    Scenario::load(&paper_scenario(), &overrides).expect("the paper scenario loads")
}

fn run(controller: &str, extra: &[&str]) -> Result<Report, SitlError> {
    run_inprocess(&load(controller, extra), RunOptions::default()).map(|outcome| outcome.report)
}

fn max_errors(report: &Report) -> [f64; 3] {
    let m = &report.metrics;
    [m.x.max, m.y.max, m.psi.max]
}

fn mean_errors(report: &Report) -> [f64; 3] {
    let m = &report.metrics;
    [m.x.mean, m.y.mean, m.psi.mean]
}

const AXES: [&str; 3] = ["x", "y", "psi"];

fn assert_at_most(what: &str, values: [f64; 3], limits: [f64; 3]) {
    for axis in 0..3 {
        assert!(
            values[axis].is_finite() && values[axis] <= limits[axis],
            "{what} on {}: {} > {} (all: {values:?})",
            AXES[axis],
            values[axis],
            limits[axis]
        );
    }
}

fn assert_within_2_percent(what: &str, values: [f64; 3], targets: [f64; 3]) {
    for axis in 0..3 {
        let relative = (values[axis] - targets[axis]).abs() / targets[axis];
        assert!(
            relative <= 0.02,
            "{what} on {}: {} is {:.1}% from the reference figure {}",
            AXES[axis],
            values[axis],
            100.0 * relative,
            targets[axis]
        );
    }
}

/// Max |tau| over the whole run, surge N / sway N / yaw N m, for both improved laws.
const MAX_TAU: [f64; 3] = [400.0, 400.0, 200.0];
/// The wrench's total variation per second, every axis: the physical floor is about 4.7.
const MAX_TV: [f64; 3] = [6.0; 3];

#[test]
fn dlasmc_plus_holds_its_regression_figures_with_smooth_bounded_effort() {
    let report = run("dlasmc+", &[]).expect("dlasmc+ finishes");
    // docs/controller.md, "Reference figures", dlasmc+: figures this code gave when the law was
    // written (a regression check; the independent oracle is tests/python/test_paper_oracle.py,
    // for the paper's law).
    assert_within_2_percent("mean |e|", mean_errors(&report), [0.0398, 0.0472, 0.0320]);
    assert_within_2_percent("max |e|", max_errors(&report), [0.1117, 0.1035, 0.1312]);
    assert_at_most("TV of tau", report.chattering_tv_per_s, MAX_TV);
    assert_at_most("max |tau|", report.max_abs_tau, MAX_TAU);
}

#[test]
fn ci_dlasmc_tracks_tightly_with_smooth_bounded_effort() {
    let report = run("ci-dlasmc", &[]).expect("ci-dlasmc finishes");
    assert_at_most("max |e|", max_errors(&report), [0.030, 0.020, 0.045]);
    assert_at_most("TV of tau", report.chattering_tv_per_s, MAX_TV);
    assert_at_most("max |tau|", report.max_abs_tau, MAX_TAU);
}

#[test]
fn paper_law_diverges_at_10_ms_with_a_clear_error() {
    let error = run("dlasmc", &["run.dt_s=0.01"]).expect_err("the paper's law diverges at 10 ms");
    let message = error.to_string();
    match error {
        SitlError::Control(ControlError::Diverged {
            time_s,
            axis,
            quantity,
            value,
        }) => {
            assert!(
                time_s.is_finite() && time_s > 0.0 && time_s < 600.0,
                "{message}"
            );
            assert!(AXES.contains(&axis), "{message}");
            assert!(!quantity.is_empty(), "{message}");
            // The limit catches the run-away before it turns into NaN.
            assert!(!value.is_nan(), "{message}");
            assert!(message.contains(&format!("t = {time_s:.3} s")), "{message}");
            assert!(message.contains(&format!("{axis} axis")), "{message}");
        }
        other => panic!("expected Diverged, got {other:?}"),
    }
    assert!(!message.to_lowercase().contains("nan"), "{message}");
}

#[test]
fn improved_laws_stay_stable_at_10_ms() {
    for (controller, limits) in [
        // About the 1 ms numbers: the implicit first layer has no stability condition on rho dt.
        ("dlasmc+", [0.13, 0.12, 0.15]),
        ("ci-dlasmc", [0.035, 0.025, 0.05]),
    ] {
        let report = run(controller, &["run.dt_s=0.01"])
            .unwrap_or_else(|error| panic!("{controller} at 10 ms: {error}"));
        assert_eq!(report.steps, 60_000);
        assert_at_most(
            &format!("{controller} max |e| at 10 ms"),
            max_errors(&report),
            limits,
        );
        assert_at_most(
            &format!("{controller} TV at 10 ms"),
            report.chattering_tv_per_s,
            MAX_TV,
        );
        assert_at_most(
            &format!("{controller} max |tau| at 10 ms"),
            report.max_abs_tau,
            MAX_TAU,
        );
    }
}

#[test]
fn ci_dlasmc_holds_under_inertia_error_and_current() {
    // The first stress case of docs/controller.md: the controller's inertia 1.3 M, 0.5 m/s current north.
    let report = run(
        "ci-dlasmc",
        &[
            "controller.nominal_inertia_factor=1.3",
            "environment.current.speed_m_s=0.5",
            "environment.current.direction_deg=0.0",
        ],
    )
    .expect("ci-dlasmc finishes the stress case");
    assert_at_most("max |e|", max_errors(&report), [0.025, 0.020, 0.040]);
}

const NOISY: [&str; 5] = [
    "environment.noise.position_m=0.01",
    "environment.noise.heading_rad=0.001",
    "environment.noise.velocity_m_s=0.005",
    "environment.noise.yaw_rate_rad_s=0.0005",
    "environment.noise.sample_loss_rate=0.2",
];

/// The report without its wall-clock fields.
fn deterministic_part(report: &Report) -> Report {
    Report {
        wall_time_s: 0.0,
        realtime_factor: 0.0,
        ..report.clone()
    }
}

#[test]
fn noise_and_sample_loss_are_seeded_and_ci_dlasmc_still_tracks() {
    let with_seed = |seed: u64| {
        let mut extra: Vec<String> = NOISY.iter().map(|s| s.to_string()).collect();
        extra.push(format!("environment.seed={seed}"));
        let extra: Vec<&str> = extra.iter().map(String::as_str).collect();
        run("ci-dlasmc", &extra).expect("ci-dlasmc finishes with noise and loss")
    };
    let first = with_seed(7);
    let again = with_seed(7);
    let other = with_seed(8);
    assert_eq!(deterministic_part(&first), deterministic_part(&again));
    assert_ne!(first.metrics, other.metrics, "the seed drives the noise");

    // One sample in five lost and centimetre noise: still within a few centimetres. (Noise-free,
    // loss-free: 0.0245 / 0.0173 / 0.0397.)
    assert_at_most("max |e|", max_errors(&first), [0.030, 0.025, 0.045]);
    assert_at_most("mean |e|", mean_errors(&first), [0.002, 0.002, 0.002]);
    // White noise at 1 kHz goes straight into the wrench: TV grows by orders of magnitude
    // but the effort stays bounded.
    assert_at_most("max |tau|", first.max_abs_tau, [600.0, 600.0, 250.0]);

    let clean = run("ci-dlasmc", &["environment.seed=7"]).expect("ci-dlasmc finishes");
    assert_ne!(
        first.metrics, clean.metrics,
        "noise and loss change the run"
    );
}

#[test]
fn heavy_sample_loss_alone_keeps_tracking() {
    // Half the samples lost: the thrusters hold the last setpoint and the controller's states
    // step over the gap, so the loop runs at 500 Hz on average, with gaps of several ms.
    let report = run("ci-dlasmc", &["environment.noise.sample_loss_rate=0.5"])
        .expect("ci-dlasmc finishes with 50% loss");
    assert_at_most("max |e|", max_errors(&report), [0.035, 0.03, 0.05]);
    assert_at_most("TV of tau", report.chattering_tv_per_s, [8.0; 3]);
}

fn simulator(noise: NoiseConfig, seed: u64) -> Simulator {
    let vehicle = VehicleSpec::from_file(
        &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("sim/vehicles/paper_auv.toml"),
    )
    .expect("the paper's vehicle loads");
    let environment = EnvironmentConfig {
        seed,
        noise,
        ..EnvironmentConfig::default()
    };
    let initial = PlantState {
        eta_ned: Vector3::new(1.0, 2.0, 0.3),
        nu_body: Vector3::new(0.5, 0.0, 0.0),
    };
    Simulator::new(&vehicle, environment, initial, 0.001).expect("the simulator builds")
}

#[test]
fn the_simulator_loses_samples_at_the_configured_rate_reproducibly() {
    let noise = NoiseConfig {
        sample_loss_rate: 0.2,
        ..NoiseConfig::default()
    };
    let draws = |seed: u64| {
        let mut sim = simulator(noise.clone(), seed);
        (0..100_000)
            .map(|_| sim.environment.sample_lost())
            .collect::<Vec<bool>>()
    };
    let lost = draws(3);
    assert_eq!(lost, draws(3));
    assert_ne!(lost, draws(4));
    let rate = lost.iter().filter(|l| **l).count() as f64 / lost.len() as f64;
    // Binomial standard deviation at n = 1e5, p = 0.2: 0.0013.
    assert!((rate - 0.2).abs() < 0.006, "lost fraction {rate}");
    let mut none = simulator(NoiseConfig::default(), 3);
    assert!((0..10_000).all(|_| !none.environment.sample_lost()));
}

#[test]
fn the_simulator_adds_seeded_gaussian_noise_of_the_configured_size() {
    let noise = NoiseConfig {
        position_m: 0.05,
        heading_rad: 0.01,
        velocity_m_s: 0.02,
        yaw_rate_rad_s: 0.001,
        sample_loss_rate: 0.0,
    };
    let mut noisy = simulator(noise.clone(), 11);
    let mut twin = simulator(noise, 11);
    let truth = simulator(NoiseConfig::default(), 11).measure();
    let samples = 20_000;
    let mut sum_squares = [0.0f64; 4];
    for _ in 0..samples {
        let m = noisy.measure();
        assert_eq!(m, twin.measure(), "the same seed gives the same noise");
        let errors = [
            m.north_m - truth.north_m,
            m.yaw_rad - truth.yaw_rad,
            m.north_velocity_m_s - truth.north_velocity_m_s,
            m.yaw_rate_rad_s - truth.yaw_rate_rad_s,
        ];
        for (sum, error) in sum_squares.iter_mut().zip(errors) {
            *sum += error * error;
        }
    }
    for (sum, sigma) in sum_squares.iter().zip([0.05, 0.01, 0.02, 0.001]) {
        let measured = (sum / samples as f64).sqrt();
        assert!(
            (measured / sigma - 1.0).abs() < 0.05,
            "noise deviation {measured}, configured {sigma}"
        );
    }
}
