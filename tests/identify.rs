//! `auvpilot identify` through the real binary: vehicles of known truth flown by the bundled
//! simulator as ArduSub would fly them (logs at ArduSub's rates, with noise, latency and
//! thruster lag), the real ArduSub firmware's identification flight, the closed loop on an
//! identified file, the excitation plan, and the logs it must refuse.

mod common;

use std::path::{Path, PathBuf};
use std::process::Output;

use auvpilot::identify::plan::{self, Plan, PlanLimits};
use auvpilot::identify::synthetic::{ardusub_log, Recording};
use auvpilot_core::vehicle::VehicleSpec;
use common::{auvpilot, root};
use rand::{Rng, SeedableRng};

fn vehicle_path(name: &str) -> PathBuf {
    root().join("sim/vehicles").join(name)
}

fn vehicle(name: &str) -> VehicleSpec {
    VehicleSpec::from_file(&vehicle_path(name)).unwrap()
}

/// The plan `identify --plan` makes for `base` (area 10 m, input 0.7, gain 0.5).
fn default_plan(base: &VehicleSpec) -> Plan {
    let limits = PlanLimits {
        max_input: 0.7,
        area_radius_m: 10.0,
        joystick_gain: 0.5,
    };
    plan::plan(base, &limits).unwrap()
}

/// `plant` flown through `plan`, logged in `dir`.
fn synthetic(dir: &Path, name: &str, plant: &VehicleSpec, plan: &Plan, seed: u64) -> PathBuf {
    let recording = Recording {
        seed,
        ..Recording::default()
    };
    let path = dir.join(name);
    std::fs::write(&path, ardusub_log(plant, plan, &recording).unwrap()).unwrap();
    path
}

fn identify(logs: &[&Path], base: &Path, out: &Path) -> Output {
    auvpilot()
        .arg("identify")
        .args(logs)
        .arg("--vehicle")
        .arg(base)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// The report's per-axis table: (speed covered, NRMSE fit, NRMSE held-out) of `axis`.
fn table_row(stdout: &str, axis: &str) -> (f64, f64, f64) {
    let line = stdout
        .lines()
        .filter(|line| line.starts_with(axis))
        .find(|line| line.contains('%'))
        .unwrap_or_else(|| panic!("no {axis} row in\n{stdout}"));
    let numbers: Vec<f64> = line
        .split_whitespace()
        .filter_map(|word| word.parse().ok())
        .collect();
    (numbers[0], numbers[1] / 100.0, numbers[2] / 100.0)
}

/// The damping force of `axis` of `spec` at `speed`.
fn damping_force(spec: &VehicleSpec, axis: usize, speed: f64) -> f64 {
    let h = &spec.hydrodynamics;
    let (linear, quadratic) = [(h.x_u, h.x_uu), (h.y_v, h.y_vv), (h.n_r, h.n_rr)][axis];
    -(linear + quadratic * speed) * speed
}

const AXES: [&str; 3] = ["surge", "sway", "yaw"];

/// Identifies `truth` from its synthetic log with `base` as the starting file, and checks
/// the inertias (10 %), the damping force at the speeds flown (15 %) and the held-out NRMSE
/// (10 %). Returns the identified vehicle file.
fn check_identifies(truth: &VehicleSpec, base: &str, seed: u64) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let plan = default_plan(&vehicle(base));
    let log = synthetic(dir.path(), "flight.tlog", truth, &plan, seed);
    let out = dir.path().join("identified.toml");
    let output = identify(&[&log], &vehicle_path(base), &out);
    common::assert_success(&output);
    let stdout = String::from_utf8_lossy(&output.stdout).to_string();
    let identified = VehicleSpec::from_file(&out).unwrap();
    eprintln!(
        "{} (true inertia {:?}):\n{stdout}",
        truth.name,
        truth.inertia_diag().as_slice()
    );
    let (want, got) = (truth.inertia_diag(), identified.inertia_diag());
    for axis in 0..3 {
        let ratio = got[axis] / want[axis];
        assert!(
            (ratio - 1.0).abs() <= 0.10,
            "{}: {} inertia {} vs true {}\n{stdout}",
            truth.name,
            AXES[axis],
            got[axis],
            want[axis]
        );
        let (covered, _, held_out) = table_row(&stdout, AXES[axis]);
        for speed in [0.5 * covered, covered] {
            let (want_n, got_n) = (
                damping_force(truth, axis, speed),
                damping_force(&identified, axis, speed),
            );
            assert!(
                (got_n / want_n - 1.0).abs() <= 0.15,
                "{}: {} damping at {speed:.3}: {got_n} vs true {want_n}\n{stdout}",
                truth.name,
                AXES[axis]
            );
        }
        assert!(
            held_out <= 0.10,
            "{}: {} held-out NRMSE {held_out}\n{stdout}",
            truth.name,
            AXES[axis]
        );
    }
    (dir, out)
}

#[test]
fn von_benzons_bluerov2_is_identified_from_a_synthetic_ardusub_log() {
    check_identifies(&vehicle("bluerov2_vonbenzon.toml"), "bluerov2_t200.toml", 1);
}

#[test]
fn wus_bluerov2_is_identified_from_a_synthetic_ardusub_log() {
    check_identifies(&vehicle("bluerov2_t200.toml"), "bluerov2_vonbenzon.toml", 2);
}

/// A vehicle with every figure drawn between Wu's and von Benzon's (and the T200 thrusters
/// with their lag and dead band).
fn random_vehicle(seed: u64) -> VehicleSpec {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut spec = vehicle("bluerov2_vonbenzon.toml");
    spec.name = format!("random_{seed}");
    spec.mass_kg = rng.gen_range(11.5..13.5);
    let h = &mut spec.hydrodynamics;
    h.x_udot = rng.gen_range(-6.4..-5.5);
    h.y_vdot = rng.gen_range(-12.7..-7.1);
    h.n_rdot = rng.gen_range(-0.222..-0.12);
    h.x_u = rng.gen_range(-13.7..-4.0);
    h.y_v = rng.gen_range(-6.2..0.0);
    h.n_r = rng.gen_range(-0.07..0.0);
    h.x_uu = rng.gen_range(-141.0..-18.0);
    h.y_vv = rng.gen_range(-217.0..-21.0);
    h.n_rr = rng.gen_range(-1.55..-1.5);
    spec
}

#[test]
fn random_vehicles_in_the_published_range_are_identified() {
    for seed in [11, 12, 13] {
        check_identifies(&random_vehicle(seed), "bluerov2_t200.toml", seed);
    }
}

/// The identification flight of the real ArduSub 4.5.0 (SITL), from ArduSub's own estimate:
/// every third 20 s block held out, predicted within 15 %.
#[test]
fn the_real_ardusub_flight_predicts_its_held_out_part() {
    let dir = tempfile::tempdir().unwrap();
    let log = root().join("tests/data/identify/excite_manual.tlog");
    let out = dir.path().join("report");
    let output = identify(&[&log], &vehicle_path("bluerov2_t200.toml"), &out);
    common::assert_success(&output);
    let stdout = String::from_utf8_lossy(&output.stdout).to_string();
    for axis in AXES {
        let (_, fit, held_out) = table_row(&stdout, axis);
        assert!(
            held_out <= 0.15,
            "{axis}: held-out NRMSE {held_out}\n{stdout}"
        );
        assert!(fit <= 0.15, "{axis}: fit NRMSE {fit}\n{stdout}");
    }
    let identified = VehicleSpec::from_file(&out.join("vehicle.toml")).unwrap();
    assert_eq!(identified.name, "bluerov2_t200_identified");
    let text = std::fs::read_to_string(out.join("vehicle.toml")).unwrap();
    assert!(
        text.starts_with("# Identified by `auvpilot identify` at "),
        "{text}"
    );
    assert!(text.contains("excite_manual.tlog"), "{text}");
    // ArduSub's SITL thrusters go as c |c|: the file says so for the ArduSub link to invert.
    assert!(
        matches!(
            identified.thrust_curve,
            Some(auvpilot_core::thrust_curve::ThrustCurve::SignedSquare { .. })
        ),
        "{text}"
    );
    let png = std::fs::read(out.join("identify_1.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    assert!(out.join("report.txt").exists());
}

/// The BlueROV2 circle at ArduSub's rates (missions/bluerov2_realistic.toml) on von Benzon's
/// plant: the autopilot with a file identified from a log of that plant against the same
/// autopilot with the true file.
#[test]
fn an_identified_file_flies_the_circle_within_1_5x_of_the_true_file() {
    let truth = vehicle("bluerov2_vonbenzon.toml");
    let (_dir, identified) = check_identifies(&truth, "bluerov2_t200.toml", 3);
    let plant = format!(
        "plant.vehicle=\"{}\"",
        vehicle_path("bluerov2_vonbenzon.toml").display()
    );
    let radial_rms = |file: &Path| {
        let output = auvpilot()
            .arg("sitl")
            .arg(root().join("missions/bluerov2_realistic.toml"))
            .args([
                "--set",
                "run.duration_s=200",
                "--set",
                &plant,
                "--json",
                "--set",
            ])
            .arg(format!("vehicle=\"{}\"", file.display()))
            .output()
            .unwrap();
        common::assert_success(&output);
        let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
        report["realistic_loop"]["radial_error_rms_m"]
            .as_f64()
            .unwrap()
    };
    let with_truth = radial_rms(&vehicle_path("bluerov2_vonbenzon.toml"));
    let with_identified = radial_rms(&identified);
    eprintln!(
        "circle radial RMS: identified file {with_identified:.4} m, true file {with_truth:.4} m"
    );
    assert!(
        with_identified <= 1.5 * with_truth,
        "identified {with_identified} m vs true {with_truth} m"
    );
}

#[test]
fn the_plan_keeps_to_its_input_and_area_limits_when_flown() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("plan.toml");
    let output = auvpilot()
        .args([
            "identify",
            "--plan",
            "--max-input",
            "0.5",
            "--area-m",
            "5",
            "--vehicle",
        ])
        .arg(vehicle_path("bluerov2_vonbenzon.toml"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    common::assert_success(&output);
    let plan: Plan = toml::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let largest = plan
        .segment
        .iter()
        .flat_map(|s| [s.x, s.y, s.r])
        .map(i16::unsigned_abs)
        .max()
        .unwrap();
    assert_eq!(largest, 500, "full use of the 0.5 limit, no more");
    // Every axis is stepped both ways.
    for pick in [
        |s: &plan::Segment| s.x,
        |s: &plan::Segment| s.y,
        |s: &plan::Segment| s.r,
    ] {
        assert!(plan.segment.iter().any(|s| pick(s) > 0));
        assert!(plan.segment.iter().any(|s| pick(s) < 0));
    }
    // Flown on the vehicle it was planned for: within 5 m of the start throughout.
    let log = ardusub_log(
        &vehicle("bluerov2_vonbenzon.toml"),
        &plan,
        &Recording::default(),
    )
    .unwrap();
    let positions = local_positions(&log);
    let farthest = positions
        .into_iter()
        .map(|(north, east)| north.hypot(east))
        .fold(0.0f64, f64::max);
    assert!(farthest <= 5.0, "{farthest} m from the start");
    assert!(
        farthest >= 1.0,
        "{farthest} m: the plan hardly moves the vehicle"
    );
}

/// LOCAL_POSITION_NED (north, east) of a tlog.
fn local_positions(log: &[u8]) -> Vec<(f64, f64)> {
    common::tlog_records(log)
        .into_iter()
        .flat_map(|(_, frame)| auvpilot_dialect::codec::decode_datagram(frame, None).frames)
        .filter_map(|(_, message)| match message {
            auvpilot_dialect::codec::MavMessage::LOCAL_POSITION_NED(data) => {
                Some((f64::from(data.x), f64::from(data.y)))
            }
            _ => None,
        })
        .collect()
}

/// The message id of a MAVLink 2 frame.
fn message_id(frame: &[u8]) -> u32 {
    u32::from_le_bytes([frame[7], frame[8], frame[9], 0])
}

/// Von Benzon's vehicle flown through `plan`, its log rewritten record by record by `edit`
/// (given the record's time from boot; `None` drops it), then identified: must fail (exit 1)
/// with `expected` in the message and leave no file.
fn refused(plan: &Plan, edit: impl Fn(f64, u32) -> Option<f64>, expected: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let recording = Recording::default();
    let log = ardusub_log(&vehicle("bluerov2_vonbenzon.toml"), plan, &recording).unwrap();
    let mut edited = Vec::new();
    for (stamp_us, frame) in common::tlog_records(&log) {
        let time_s = stamp_us as f64 / 1e6 - recording.boot_unix_s;
        if let Some(new_time_s) = edit(time_s, message_id(frame)) {
            let stamp = ((new_time_s + recording.boot_unix_s) * 1e6).round() as u64;
            edited.extend_from_slice(&stamp.to_be_bytes());
            edited.extend_from_slice(frame);
        }
    }
    let path = dir.path().join("bad.tlog");
    std::fs::write(&path, edited).unwrap();
    let out = dir.path().join("identified.toml");
    let output = identify(&[&path], &vehicle_path("bluerov2_t200.toml"), &out);
    assert_eq!(output.status.code(), Some(1), "{output:?}");
    let stderr = String::from_utf8_lossy(&output.stderr);
    for part in expected {
        assert!(stderr.contains(part), "{part:?} not in: {stderr}");
    }
    assert!(!out.exists(), "a vehicle file was written");
}

const LOCAL_POSITION_NED: u32 = 32;
const ATTITUDE: u32 = 30;

#[test]
fn a_log_without_local_position_is_refused() {
    let plan = default_plan(&vehicle("bluerov2_t200.toml"));
    refused(
        &plan,
        |t, id| (id != LOCAL_POSITION_NED).then_some(t),
        &["the log lacks LOCAL_POSITION_NED from the vehicle (system 1, component 1)"],
    );
}

#[test]
fn an_axis_never_flown_is_named_with_what_to_fly() {
    let mut plan = default_plan(&vehicle("bluerov2_t200.toml"));
    for segment in &mut plan.segment {
        segment.y = 0;
    }
    refused(
        &plan,
        |t, _| Some(t),
        &[
            "too little excitation on sway",
            "fly steps on that axis",
            "identify --plan",
        ],
    );
}

#[test]
fn a_gap_in_a_stream_is_refused() {
    let plan = default_plan(&vehicle("bluerov2_t200.toml"));
    refused(
        &plan,
        |t, id| (!(id == ATTITUDE && (60.0..63.0).contains(&t))).then_some(t),
        &["ATTITUDE falls silent for 3.0", "from vehicle time 5"],
    );
}

#[test]
fn a_jumping_time_base_is_refused() {
    let plan = default_plan(&vehicle("bluerov2_t200.toml"));
    // The log clock jumps 5 s ahead at t = 100 s: ArduSub's stamps no longer match it.
    refused(
        &plan,
        |t, _| Some(if t >= 100.0 { t + 5.0 } else { t }),
        &["the time base of", "jumps", "moved 5.0"],
    );
}
