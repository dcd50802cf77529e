//! The plant's own vehicle in a scenario (`[plant]`), the sea scenarios and the sea campaign,
//! through the real binary (and the library for what the simulator was built with).

mod common;

use std::path::Path;
use std::process::Output;
use std::time::Duration;

use auvpilot::config::Scenario;
use auvpilot::sitl::RunSetup;
use auvpilot_sim::VehicleSpec;
use common::{auvpilot, root};

/// A short realistic BlueROV2 run: 40 s, the loop's figures from 10 s.
const SHORT: [&str; 8] = [
    "--set",
    "run.duration_s=40",
    "--set",
    "run.capture_s=10",
    "--set",
    "run.metric_start_s=5",
    "--set",
    "run.quiet_window_s=[5.0, 10.0]",
];

const VON_BENZON: &str = "plant.vehicle=\"../sim/vehicles/bluerov2_vonbenzon.toml\"";

fn sitl(scenario: &str, extra: &[&str]) -> Output {
    auvpilot()
        .arg("sitl")
        .arg(root().join(scenario))
        .args(SHORT)
        .args(extra)
        .output()
        .unwrap()
}

fn sitl_json(scenario: &str, extra: &[&str]) -> serde_json::Value {
    let output = sitl(scenario, &[extra, &["--json"]].concat());
    common::assert_success(&output);
    serde_json::from_slice(&output.stdout).unwrap()
}

fn radial_rms(report: &serde_json::Value) -> f64 {
    report["realistic_loop"]["radial_error_rms_m"]
        .as_f64()
        .unwrap()
}

#[test]
fn a_plant_vehicle_is_what_the_simulator_flies_and_the_report_names_both() {
    let same = sitl_json("missions/bluerov2_realistic.toml", &[]);
    assert_eq!(same["vehicle"], "bluerov2_t200");
    assert!(same.get("plant_vehicle").is_none(), "{same}");
    // The same file named as the plant: the very same run.
    let explicit = sitl_json(
        "missions/bluerov2_realistic.toml",
        &[
            "--set",
            "plant.vehicle=\"../sim/vehicles/bluerov2_t200.toml\"",
        ],
    );
    assert_eq!(explicit["metrics"], same["metrics"]);
    assert_eq!(explicit["realistic_loop"], same["realistic_loop"]);
    // Another plant behind the same autopilot: another truth, both named.
    let other = sitl_json("missions/bluerov2_realistic.toml", &["--set", VON_BENZON]);
    assert_eq!(other["vehicle"], "bluerov2_t200");
    assert_eq!(other["plant_vehicle"], "bluerov2_vonbenzon");
    assert_ne!(other["metrics"], same["metrics"]);
    assert!(
        (radial_rms(&other) - radial_rms(&same)).abs() > 1e-4,
        "{} vs {}",
        radial_rms(&other),
        radial_rms(&same)
    );
    let heavier = sitl_json(
        "missions/bluerov2_realistic.toml",
        &["--set", "plant.inertia_factor=1.3"],
    );
    assert_eq!(heavier["plant_vehicle"], "bluerov2_t200 M x1.3");
    assert_ne!(heavier["metrics"], same["metrics"]);
    // The text report's header names both.
    let output = sitl("missions/bluerov2_mismatch.toml", &[]);
    common::assert_success(&output);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        stdout.contains("| vehicle bluerov2_t200 | plant bluerov2_vonbenzon |"),
        "{stdout}"
    );
}

#[test]
fn the_simulator_is_built_from_the_plant_file_and_the_pilot_from_the_autopilots() {
    let path = root().join("missions/bluerov2_mismatch.toml");
    let loaded = Scenario::load(&path, &["plant.inertia_factor=1.3".to_string()]).unwrap();
    let wu = VehicleSpec::from_file(&root().join("sim/vehicles/bluerov2_t200.toml")).unwrap();
    let von_benzon =
        VehicleSpec::from_file(&root().join("sim/vehicles/bluerov2_vonbenzon.toml")).unwrap();
    let setup = RunSetup::new(&loaded).unwrap();
    let plant = &setup.simulator.plant;
    let expected = von_benzon.inertia_diag() * 1.3;
    assert!(
        (plant.inertia_diag - expected).abs().max() < 1e-12,
        "{} vs {expected}",
        plant.inertia_diag
    );
    // von Benzon et al.'s damping (Table A1), not Wu's.
    assert_eq!(plant.quadratic_damping[1], 217.0);
    assert_eq!(plant.linear_damping[0], 13.7);
    assert_eq!(loaded.vehicle, wu);
    assert_eq!(setup.pilot.allocation.channels, 4);
}

fn assert_fails_naming(output: &Output, needles: &[&str]) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "expected failure: {stderr}");
    for needle in needles {
        assert!(stderr.contains(needle), "no {needle:?} in: {stderr}");
    }
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn a_bad_plant_vehicle_is_named_with_its_key_and_value() {
    let scenario = "missions/bluerov2_realistic.toml";
    let missing = sitl(
        scenario,
        &["--set", "plant.vehicle=\"no_such_vehicle.toml\""],
    );
    assert_fails_naming(
        &missing,
        &["plant.vehicle", "no_such_vehicle.toml", "cannot read"],
    );
    // A file that is not a vehicle (a scenario).
    let not_a_vehicle = sitl(scenario, &["--set", "plant.vehicle=\"paper_circle.toml\""]);
    assert_fails_naming(&not_a_vehicle, &["plant.vehicle", "paper_circle.toml"]);
    // The paper's AUV has 3 wrench channels, the autopilot's BlueROV2 4 thrusters.
    let other_channels = sitl(
        scenario,
        &["--set", "plant.vehicle=\"../sim/vehicles/paper_auv.toml\""],
    );
    assert_fails_naming(
        &other_channels,
        &["plant.vehicle", "paper_auv.toml", "3 actuator"],
    );
    let factor = sitl(scenario, &["--set", "plant.inertia_factor=-1"]);
    assert_fails_naming(&factor, &["plant.inertia_factor", "-1"]);
    let unknown = sitl(scenario, &["--set", "plant.vehicel=\"x.toml\""]);
    assert_fails_naming(&unknown, &["plant.vehicel", "did you mean `vehicle`"]);
    // In a scenario file, relative to the file.
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root().join("missions/bluerov2_mismatch.toml"))
        .unwrap()
        .replace("../sim/vehicles/bluerov2_vonbenzon.toml", "gone.toml")
        .replace(
            "\"../sim/vehicles/bluerov2_t200.toml\"",
            &format!("{:?}", root().join("sim/vehicles/bluerov2_t200.toml")),
        );
    let path = dir.path().join("mismatch.toml");
    std::fs::write(&path, text).unwrap();
    let output = auvpilot().arg("sitl").arg(&path).output().unwrap();
    let resolved = dir.path().join("gone.toml").display().to_string();
    assert_fails_naming(&output, &["plant.vehicle", "\"gone.toml\"", &resolved]);
}

#[test]
fn sim_with_a_scenario_flies_the_plants_vehicle() {
    let scenario = root().join("missions/bluerov2_mismatch.toml");
    let mut sim = common::child::Child::spawn(&[
        "sim",
        "--vehicle",
        scenario.to_str().unwrap(),
        "--listen",
        "127.0.0.1:0",
    ]);
    let ready = sim
        .wait_for(Duration::from_secs(20), |line| {
            line.contains("simulator endpoint ready")
                .then(|| line.to_string())
        })
        .unwrap_or_else(|| panic!("no ready line: {}", sim.stderr()));
    sim.terminate();
    assert!(ready.contains("plant=bluerov2_mismatch"), "{ready}");
    assert!(ready.contains("vehicle=bluerov2_vonbenzon"), "{ready}");
}

#[test]
fn a_plant_vehicle_over_udp_gives_the_in_process_figures() {
    let inproc = sitl_json(
        "missions/bluerov2_mismatch.toml",
        &["--set", "run.duration_s=20"],
    );
    let udp = sitl_json(
        "missions/bluerov2_mismatch.toml",
        &["--set", "run.duration_s=20", "--transport", "udp"],
    );
    assert_eq!(udp["plant_vehicle"], "bluerov2_vonbenzon");
    assert_eq!(udp["metrics"], inproc["metrics"]);
    assert_eq!(
        udp["realistic_loop"]["radial_error_rms_m"],
        inproc["realistic_loop"]["radial_error_rms_m"]
    );
}

#[test]
fn the_sea_campaign_checks_and_holds_every_axis() {
    let path = root().join("missions/campaign_sea.toml");
    let output = common::campaign_command()
        .arg(&path)
        .arg("--check")
        .output()
        .unwrap();
    common::assert_success(&output);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("campaign sea: 192 runs, checked"),
        "{stderr}"
    );
    let plan = auvpilot::campaign::CampaignPlan::load(&path, &[]).unwrap();
    let labels: std::collections::BTreeSet<String> = plan
        .runs
        .iter()
        .map(|run| {
            let plant = run.case.plant.as_ref().expect("a plant model").label();
            let streams = run.case.streams.expect("streams").label();
            format!("{plant} / {streams}")
        })
        .collect();
    for plant in [
        "bluerov2_t200",
        "bluerov2_vonbenzon",
        "bluerov2_t200 M x0.7",
        "bluerov2_t200 M x1.3",
    ] {
        for streams in ["10/3 Hz 100 ms", "20/20 Hz 50 ms"] {
            assert!(
                labels.contains(&format!("{plant} / {streams}")),
                "{labels:?}"
            );
        }
    }
    let run = plan
        .runs
        .iter()
        .find(|run| {
            run.case
                .plant
                .as_ref()
                .is_some_and(|p| p.inertia_factor == 0.7)
        })
        .unwrap();
    let loaded = plan.load_run(run).unwrap();
    let wu = VehicleSpec::from_file(&root().join("sim/vehicles/bluerov2_t200.toml")).unwrap();
    assert!(
        (loaded.plant_vehicle.inertia_diag() - wu.inertia_diag() * 0.7)
            .abs()
            .max()
            < 1e-12
    );
    assert_eq!(loaded.vehicle, wu);
    // The streams' rates and latency land in the plant's sensors.
    let fast = plan
        .runs
        .iter()
        .find(|run| run.case.streams.is_some_and(|s| s.attitude_hz == 20.0))
        .unwrap();
    let sensors = plan.load_run(fast).unwrap().scenario.plant.sensors;
    let (attitude, position) = (sensors.attitude.unwrap(), sensors.local_position.unwrap());
    assert_eq!((attitude.rate_hz, attitude.latency_s), (20.0, 0.05));
    assert_eq!((position.rate_hz, position.latency_s), (20.0, 0.05));
}

/// A campaign on the short realistic BlueROV2 loop: 2 currents x 2 plants.
fn write_small_sea_campaign(dir: &Path, plant_file: &str) -> std::path::PathBuf {
    let text = format!(
        "name = \"small_sea\"\nscenario = {:?}\n\
         set = [\"run.duration_s=40\", \"run.capture_s=10\", \"run.metric_start_s=5\", \"run.quiet_window_s=[5.0, 10.0]\"]\n\n\
         [variations]\ncurrent_speed_m_s = [0.0, 0.3]\n\
         plant = [{{ vehicle = \"../sim/vehicles/bluerov2_t200.toml\" }}, {{ vehicle = {plant_file:?} }}]\n",
        root().join("missions/bluerov2_realistic.toml").display().to_string()
    );
    let path = dir.join("small_sea.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_missing_plant_file_in_a_campaign_is_named_before_anything_runs() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_small_sea_campaign(dir.path(), "../sim/vehicles/nowhere.toml");
    let output = common::campaign_command()
        .arg(&path)
        .arg("--check")
        .output()
        .unwrap();
    assert_fails_naming(&output, &["variations.plant[1].vehicle", "nowhere.toml"]);
}

/// The numbers of one column of `summary.csv`, by its header name (`None`: an empty cell).
fn csv_column(csv: &str, name: &str) -> Vec<Option<f64>> {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let at = header.iter().position(|field| *field == name).unwrap();
    lines
        .map(|line| line.split(',').nth(at).unwrap().parse().ok())
        .collect()
}

#[test]
fn the_sea_summary_names_the_worst_run_of_each_figure() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_small_sea_campaign(dir.path(), "../sim/vehicles/bluerov2_vonbenzon.toml");
    let out = dir.path().join("out");
    let output = common::campaign_command()
        .arg(&path)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    common::assert_success(&output);
    let csv = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    let summary = std::fs::read_to_string(out.join("summary.txt")).unwrap();
    assert!(
        summary.contains("small_sea: 4 runs, 0 diverged"),
        "{summary}"
    );
    for (column, figure, scale) in [
        ("radial_error_rms_m", "radial error rms", 1.0),
        ("heading_error_max_rad", "heading error max", 1.0),
        ("refused_fraction", "refused", 100.0),
        ("thruster_tv_per_s", "thruster command TV", 1.0),
    ] {
        let values: Vec<f64> = csv_column(&csv, column)
            .into_iter()
            .map(|value| value.expect("every run has the loop's figures") * scale)
            .collect();
        assert_eq!(values.len(), 4, "{csv}");
        let (worst, largest) =
            values
                .iter()
                .enumerate()
                .fold((0, f64::MIN), |(at, max), (index, value)| {
                    if *value > max {
                        (index, *value)
                    } else {
                        (at, max)
                    }
                });
        let line = summary
            .lines()
            .find(|line| line.trim_start().starts_with(&format!("{figure} ")))
            .unwrap_or_else(|| panic!("no worst {figure} line: {summary}"));
        assert!(
            line.contains(&format!(": run {worst} (")),
            "{figure}: the largest is run {worst} ({largest}): {line}"
        );
        let shown: f64 = line
            .trim_start()
            .strip_prefix(figure)
            .and_then(|rest| rest.split_whitespace().next())
            .and_then(|value| value.parse().ok())
            .unwrap_or_else(|| panic!("no value in {line}"));
        assert!(
            (shown - largest).abs() <= 1e-3 * largest.abs().max(1e-9),
            "{figure}: {shown} shown, {largest} in the table"
        );
    }
    // The plant is an axis: the von Benzon rows name it.
    let plants: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|line| line.split(',').rev().nth(7).unwrap())
        .collect();
    assert_eq!(
        plants,
        [
            "bluerov2_t200",
            "bluerov2_t200",
            "bluerov2_vonbenzon",
            "bluerov2_vonbenzon"
        ]
    );
}

/// `scenario` over its first 210 s with `extra`: in `missions/bluerov2_current.toml`, without
/// the feed-forward, the heading is lost between 140 and 200 s (towards 90 and 0 deg; the first
/// lap, while the filter is still learning the current, holds).
fn first_210_s(scenario: &str, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "run.duration_s=210",
        "run.capture_s=30",
        "run.quiet_window_s=[30.0, 60.0]",
    ];
    args.extend_from_slice(extra);
    let sets: Vec<&str> = args.iter().flat_map(|set| ["--set", set]).collect();
    sitl_json(scenario, &sets)
}

fn heading_max(report: &serde_json::Value) -> f64 {
    report["realistic_loop"]["heading_error_max_rad"]
        .as_f64()
        .unwrap()
}

/// The largest thruster command total variation (1/s).
fn largest_tv(report: &serde_json::Value) -> f64 {
    report["realistic_loop"]["thruster_tv_per_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|tv| tv.as_f64().unwrap())
        .fold(0.0, f64::max)
}

/// The model feed-forward at the filter's current is what holds the heading where the
/// vehicle heads into a 0.3 m/s current: without it (the same narrower boundary layer) the
/// Munk moment of the water-relative velocity swings the heading by more than a radian. And it
/// is the velocity through the water that it needs: at the velocity over ground (the current
/// left out) the commands vary twice as much, 3-3.7x the still-water run's.
#[test]
fn the_model_feed_forward_holds_the_heading_in_a_current() {
    let still_tv = largest_tv(&first_210_s("missions/bluerov2_realistic.toml", &[]));
    for direction_deg in [0, 90] {
        let direction = format!("environment.current.direction_deg={direction_deg}");
        let current = "missions/bluerov2_current.toml";
        let shipped = first_210_s(current, &[&direction]);
        let heading = heading_max(&shipped);
        assert!(
            heading <= 0.10,
            "towards {direction_deg} deg: {heading} rad"
        );
        assert!(radial_rms(&shipped) <= 0.05, "{shipped}");
        let tv = largest_tv(&shipped);
        assert!(
            tv <= 2.5 * still_tv,
            "towards {direction_deg} deg: command TV {tv} /s against {still_tv} /s in still water"
        );
        let without = first_210_s(current, &[&direction, "controller.model_feedforward=0"]);
        let heading_without = heading_max(&without);
        assert!(
            heading_without > 0.5,
            "towards {direction_deg} deg without the feed-forward: {heading_without} rad"
        );
    }
}
