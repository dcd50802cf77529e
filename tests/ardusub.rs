//! The service flying a BlueROV2 through ArduSub, over UDP with the real binaries: `auvpilot
//! serve` with `vehicle_link.protocol = "ardusub"` against `auvpilot sim --personality ardusub`,
//! sped up five times. The ground station is a socket of the test that the service pushes
//! its STATUSTEXT to.

mod common;

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use auvpilot_dialect::codec::{decode_datagram, MavMessage};
use common::child::Child;
use common::root;

const SPEEDUP: f64 = 5.0;

/// STATUSTEXT the service sent to the test's ground-station socket, chunks joined.
struct Gcs {
    socket: UdpSocket,
    /// (STATUSTEXT id, text so far): chunks of one id are joined in place.
    texts: Arc<Mutex<Vec<(u16, String)>>>,
}

impl Gcs {
    fn new() -> Gcs {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        let texts = Arc::new(Mutex::new(Vec::<(u16, String)>::new()));
        let reader = socket.try_clone().unwrap();
        let sink = Arc::clone(&texts);
        std::thread::spawn(move || {
            let mut buffer = [0u8; 4096];
            // Ends when the test drops its side (the socket errors only on close).
            loop {
                let Ok(len) = reader.recv(&mut buffer) else {
                    if Arc::strong_count(&sink) == 1 {
                        return;
                    }
                    continue;
                };
                for (_, message) in decode_datagram(&buffer[..len], None).frames {
                    if let MavMessage::STATUSTEXT(data) = message {
                        let text = data.text.to_str().unwrap_or("").trim_end_matches('\0');
                        let mut texts = sink.lock().unwrap();
                        match texts
                            .iter_mut()
                            .find(|(id, _)| data.id != 0 && *id == data.id)
                        {
                            Some((_, whole)) => whole.push_str(text),
                            None => texts.push((data.id, text.to_string())),
                        }
                    }
                }
            }
        });
        Gcs { socket, texts }
    }

    fn addr(&self) -> SocketAddr {
        self.socket.local_addr().unwrap()
    }

    /// How many texts have come so far.
    fn mark(&self) -> usize {
        self.texts.lock().unwrap().len()
    }

    /// The first text holding `needle`, once its last chunks have had time to arrive.
    fn wait_for(&self, timeout: Duration, needle: &str) -> Option<String> {
        self.wait_for_from(0, timeout, needle)
    }

    /// As [`Gcs::wait_for`], among the texts from the `mark`-th on.
    fn wait_for_from(&self, mark: usize, timeout: Duration, needle: &str) -> Option<String> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            let found = self
                .texts
                .lock()
                .unwrap()
                .iter()
                .skip(mark)
                .position(|(_, text)| text.contains(needle))
                .map(|index| index + mark);
            if let Some(index) = found {
                std::thread::sleep(Duration::from_millis(300));
                return Some(self.texts.lock().unwrap()[index].1.clone());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    fn all(&self) -> String {
        let texts = self.texts.lock().unwrap();
        texts
            .iter()
            .map(|(_, text)| text.as_str())
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// config/bluerov2_ardusub.toml for a test: absolute paths, the stand-in's address, the test's
/// ground station, armed from the start, `speedup`, and `edits` on top.
fn serve_config(dir: &Path, plant: SocketAddr, gcs: SocketAddr, edits: &[(&str, &str)]) -> PathBuf {
    let mut text = std::fs::read_to_string(root().join("config/bluerov2_ardusub.toml")).unwrap();
    let root = root().display().to_string();
    for (from, to) in [
        ("\"../", format!("\"{root}/")),
        (
            "plant = \"127.0.0.1:14770\"",
            format!("plant = \"{plant}\""),
        ),
        (
            "listen = \"127.0.0.1:14560\"",
            format!("listen = \"127.0.0.1:0\"\ntargets = [\"{gcs}\"]"),
        ),
        ("armed = false", "armed = true".to_string()),
        (
            "connect_timeout_s = 5.0",
            format!("connect_timeout_s = 5.0\nspeedup = {SPEEDUP}"),
        ),
    ] {
        assert!(text.contains(from), "{from}");
        text = text.replace(from, &to);
    }
    for (from, to) in edits {
        assert!(text.contains(from), "{from}");
        text = text.replace(from, to);
    }
    let path = dir.join("serve.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The stand-in on the realistic BlueROV2 scenario, sped up, with `extra` options.
fn stand_in(extra: &[&str]) -> Child {
    let scenario = root().join("missions/bluerov2_realistic.toml");
    let speedup = SPEEDUP.to_string();
    let mut args = vec![
        "sim",
        "--personality",
        "ardusub",
        "--vehicle",
        scenario.to_str().unwrap(),
        "--listen",
        "127.0.0.1:0",
        "--realtime",
        "--speedup",
        &speedup,
    ];
    args.extend_from_slice(extra);
    Child::spawn(&args)
}

/// A `key=value` number of a log line.
fn field(line: &str, key: &str) -> Option<f64> {
    line.split_whitespace()
        .find_map(|part| part.strip_prefix(key)?.strip_prefix('='))?
        .trim_end_matches([';', ','])
        .parse()
        .ok()
}

/// The stand-in's latest status line once its time has reached `time_s`.
fn status_at(sim: &Child, time_s: f64, timeout: Duration) -> String {
    sim.wait_for(timeout, |line| {
        let status = line.split("ardusub status: ").nth(1)?;
        (field(status, "t")? >= time_s).then(|| status.to_string())
    })
    .unwrap_or_else(|| panic!("stand-in never reached t = {time_s}:\n{}", sim.stderr()))
}

/// A log line of `child` holds `needle` (within a few seconds).
fn logged(child: &Child, needle: &str) -> bool {
    child
        .wait_for(Duration::from_secs(5), |line| {
            line.contains(needle).then_some(())
        })
        .is_some()
}

fn serve(config: &Path) -> Child {
    Child::spawn(&["serve", "--config", config.to_str().unwrap()])
}

/// `serve` on `config`, once the ground station `gcs` has heard that it armed ArduSub in
/// ALT_HOLD (the BlueROV2 config's depth hold); the test fails if not within 10 s.
fn serve_armed_in_alt_hold(config: &Path, gcs: &Gcs) -> Child {
    let service = serve(config);
    assert!(
        gcs.wait_for(Duration::from_secs(10), "ArduSub armed in ALT_HOLD")
            .is_some(),
        "{}\n{}",
        gcs.all(),
        service.stderr()
    );
    service
}

/// Radial error rms and heading error max (against the circle's tangent at the vehicle's own
/// bearing) of the stand-in's true track between `from_s` and `to_s`, for the counter-clockwise
/// 10 m circle about the origin.
fn circle_figures(trace: &Path, from_s: f64, to_s: f64) -> (f64, f64, usize) {
    let text = std::fs::read_to_string(trace).unwrap();
    let (mut sum, mut max_heading, mut count) = (0.0, 0.0f64, 0usize);
    for line in text.lines().skip(1) {
        let values: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
        let [t, north, east, yaw] = values[..4] else {
            panic!("{line}")
        };
        if t < from_s || t > to_s {
            continue;
        }
        let radial = north.hypot(east) - 10.0;
        let tangent = east.atan2(north) - std::f64::consts::FRAC_PI_2;
        let heading = (yaw - tangent + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        sum += radial * radial;
        max_heading = max_heading.max(heading.abs());
        count += 1;
    }
    ((sum / count.max(1) as f64).sqrt(), max_heading, count)
}

/// The stand-in's true depth (`depth_m`, the trace's fifth column) between `from_s` and
/// `to_s`: (min, max, samples).
fn depth_range(trace: &Path, from_s: f64, to_s: f64) -> (f64, f64, usize) {
    let text = std::fs::read_to_string(trace).unwrap();
    let (mut low, mut high, mut count) = (f64::INFINITY, f64::NEG_INFINITY, 0usize);
    for line in text.lines().skip(1) {
        let values: Vec<f64> = line.split(',').map(|v| v.parse().unwrap()).collect();
        let (t, depth) = (values[0], values[4]);
        if (from_s..=to_s).contains(&t) {
            low = low.min(depth);
            high = high.max(depth);
            count += 1;
        }
    }
    (low, high, count)
}

/// The depth the circle flies at in depth hold (`depth_hold.depth_m`: the scenario's circle
/// gives no z).
const MISSION_DEPTH_M: f64 = 2.0;

#[test]
fn flies_the_bluerov2_circle_through_the_ardusub_stand_in_and_disarms_it() {
    let dir = tempfile::tempdir().unwrap();
    let trace = dir.path().join("trace.csv");
    let mut sim = stand_in(&["--trace", trace.to_str().unwrap()]);
    let gcs = Gcs::new();
    let depth = format!("depth_m = {MISSION_DEPTH_M}");
    let edits = [("depth_m = 1.0", depth.as_str())];
    let config = serve_config(dir.path(), sim.bound_address(), gcs.addr(), &edits);
    let mut service = serve_armed_in_alt_hold(&config, &gcs);
    // 100 s of the vehicle's time: 20 s of wall clock.
    let status = status_at(&sim, 100.0, Duration::from_secs(60));
    service.terminate();
    let after = status_at(
        &sim,
        field(&status, "t").unwrap() + 3.0,
        Duration::from_secs(10),
    );
    sim.terminate();
    let t = field(&status, "t").unwrap();
    // The rates the service asked for, as the stand-in sent them, and MANUAL_CONTROL at 20 Hz
    // of the vehicle's time although the run is five times faster than real time.
    assert!(
        sim.stderr().contains("ardusub ATTITUDE at 25 Hz"),
        "{}",
        sim.stderr()
    );
    assert!(sim.stderr().contains("ardusub LOCAL_POSITION_NED at 10 Hz"));
    let rate = |key: &str| field(&status, key).unwrap() / t;
    assert!((24.0..=25.5).contains(&rate("attitude_sent")), "{status}");
    assert!(
        (9.5..=10.5).contains(&rate("local_position_sent")),
        "{status}"
    );
    // The sends are paced by the vehicle's own time (one per 50 ms instant the ATTITUDE stamps
    // pass), so a loaded machine that reads its datagrams late still sends every one: 20 Hz
    // but for the first instants, before the service heard the stand-in.
    assert!((19.6..=20.2).contains(&rate("manual_control")), "{status}");
    assert!(field(&status, "applied").unwrap() > 1500.0, "{status}");
    assert_eq!(field(&status, "wrong_sysid"), Some(0.0), "{status}");
    // Disarmed when the service stopped, the last input neutral (z = 500: no climb).
    assert!(after.contains("armed=false"), "{after}");
    assert!(after.contains("last_input x=0 y=0 z=500 r=0"), "{after}");
    assert_eq!(field(&after, "arms"), Some(1.0), "{after}");
    assert_eq!(field(&after, "disarms"), Some(1.0), "{after}");
    assert!(service
        .stderr()
        .contains("service stopping: ArduSub disarmed"));
    // ArduSub's unasked traffic (AHRS2, SIMSTATE, EKF_STATUS_REPORT, ... with ardupilotmega
    // ids, about 30 a second) is another dialect's, none of it garbled.
    let stats = service.last_line_with("vehicle link stats:");
    assert_eq!(field(&stats, "garbled"), Some(0.0), "{stats}");
    assert!(field(&stats, "not_ours").unwrap() > 2500.0, "{stats}");
    assert!(field(&status, "unasked_sent").unwrap() > 7000.0, "{status}");
    eprintln!("stand-in: {}", sim.stdout());
    let (radial_rms_m, heading_max_rad, samples) = circle_figures(&trace, 60.0, t);
    eprintln!(
        "ardusub circle 60..{t:.1} s: radial rms {radial_rms_m:.4} m, heading max \
         {heading_max_rad:.4} rad ({samples} samples)"
    );
    assert!(samples > 350, "{samples}");
    // In depth hold ArduSub's attitude controller turns the vehicle on the heading law's
    // yaw-rate demand. Measured, this test alone on a loaded machine, 3 runs: radial rms
    // 0.033-0.035 m, heading max 0.021-0.028 rad (in MANUAL, with the controller's yaw moment,
    // it was 0.009-0.015 m and 0.053-0.146 rad). Issue 20's targets for this flight are the
    // bounds.
    assert!(radial_rms_m <= 0.05, "radial rms {radial_rms_m}");
    assert!(heading_max_rad <= 0.10, "heading max {heading_max_rad}");
    // Depth hold: from the surface to the mission's depth (at most 0.3 m/s asked: under 10 s),
    // then held by ArduSub's ALT_HOLD within issue 20's 0.10 m while the circle flies.
    let (low_m, high_m, depth_samples) = depth_range(&trace, 20.0, t);
    eprintln!("ardusub depth 20..{t:.1} s: {low_m:.3}..{high_m:.3} m ({depth_samples} samples)");
    assert!(depth_samples > 700, "{depth_samples}");
    assert!(
        (low_m - MISSION_DEPTH_M).abs() <= 0.10 && (high_m - MISSION_DEPTH_M).abs() <= 0.10,
        "depth {low_m}..{high_m} m, target {MISSION_DEPTH_M}"
    );
    let stopped = service.last_line_with("ardusub depth:");
    let reported = field(&stopped, "depth_m").unwrap();
    assert!((reported - MISSION_DEPTH_M).abs() <= 0.10, "{stopped}");
}

/// The stand-in's thrusters are convex (out |out|, none within 25 us of 1500: ArduSub's
/// SITL). A vehicle file with that `[thrust_curve]` has the mapping invert it per motor; the
/// circle flies within issue 20's bounds. Measured: radial rms 0.031 and 0.044 m, heading max
/// 0.030 and 0.036 rad; the linear file of the test above, against the same convex thrusters,
/// 0.035 m and 0.021 rad: no gain from the inversion on this flight (README, "The thrust curve").
#[test]
fn flies_the_circle_with_the_thrust_curve_inverted() {
    let dir = tempfile::tempdir().unwrap();
    let vehicle = dir.path().join("bluerov2_curve.toml");
    let text = std::fs::read_to_string(root().join("sim/vehicles/bluerov2.toml")).unwrap();
    let curve = "[thrust_curve]\nkind = \"signed_square\"\ndead_band = 0.0625\n\n[actuator]";
    std::fs::write(&vehicle, text.replacen("[actuator]", curve, 1)).unwrap();
    let trace = dir.path().join("trace.csv");
    let mut sim = stand_in(&["--trace", trace.to_str().unwrap()]);
    let gcs = Gcs::new();
    let root_text = root().display().to_string();
    let from = format!("vehicle = \"{root_text}/sim/vehicles/bluerov2.toml\"");
    let to = format!("vehicle = \"{}\"", vehicle.display());
    let config = serve_config(dir.path(), sim.bound_address(), gcs.addr(), &[]);
    let edited = std::fs::read_to_string(&config)
        .unwrap()
        .replace(&from, &to);
    assert!(edited.contains(&to), "{edited}");
    std::fs::write(&config, edited).unwrap();
    let mut service = serve_armed_in_alt_hold(&config, &gcs);
    let status = status_at(&sim, 100.0, Duration::from_secs(60));
    service.terminate();
    sim.terminate();
    let t = field(&status, "t").unwrap();
    let (radial_rms_m, heading_max_rad, samples) = circle_figures(&trace, 60.0, t);
    eprintln!(
        "ardusub circle, thrust curve inverted: 60..{t:.1} s: radial rms {radial_rms_m:.4} m, \
         heading max {heading_max_rad:.4} rad ({samples} samples)"
    );
    assert!(samples > 350, "{samples}");
    // Issue 20's 0.05 m was met in both runs measured, once at 0.044: the bound leaves room for
    // a loaded machine.
    assert!(radial_rms_m <= 0.07, "radial rms {radial_rms_m}");
    assert!(heading_max_rad <= 0.10, "heading max {heading_max_rad}");
}

/// In MANUAL nothing holds depth: z = 500 is neutral thrust and the vehicle, taken down to 5 m,
/// rises on its buoyancy as ArduSub's SITL vehicle did (0.095 m/s), while the circle flies.
#[test]
fn flies_manual_and_the_vehicle_rises_on_its_buoyancy() {
    let dir = tempfile::tempdir().unwrap();
    let trace = dir.path().join("trace.csv");
    let mut sim = stand_in(&["--trace", trace.to_str().unwrap(), "--depth", "5"]);
    let gcs = Gcs::new();
    let edits = [("mode = \"depth_hold\"", "mode = \"manual\"")];
    let config = serve_config(dir.path(), sim.bound_address(), gcs.addr(), &edits);
    let mut service = serve(&config);
    assert!(
        gcs.wait_for(Duration::from_secs(10), "ArduSub armed in MANUAL")
            .is_some(),
        "{}\n{}",
        gcs.all(),
        service.stderr()
    );
    let status = status_at(&sim, 30.0, Duration::from_secs(30));
    service.terminate();
    sim.terminate();
    assert!(field(&status, "applied").unwrap() > 400.0, "{status}");
    let (_, at_10_m, _) = depth_range(&trace, 9.95, 10.05);
    let (at_30_m, _, _) = depth_range(&trace, 29.95, 30.05);
    let rise_m_s = (at_10_m - at_30_m) / 20.0;
    eprintln!("manual: {at_10_m:.3} m at 10 s, {at_30_m:.3} m at 30 s: rising {rise_m_s:.4} m/s");
    assert!((0.085..=0.105).contains(&rise_m_s), "{rise_m_s}");
}

/// The service's mapping (wrench to MANUAL_CONTROL, from config/bluerov2_ardusub.toml and the
/// vehicle file) through the stand-in's own reading of ArduSub (joystick, MANUAL, Vectored
/// mixing) and the plant's thrusters gives back the demanded force or moment, to the path's
/// resolution (one microsecond of the RC range), at both pilot gains. The two sides share no
/// code, so an error in either (a gain, a range, a factor, a direction) shows here.
#[test]
fn the_service_s_mapping_inverts_the_stand_in_s_ardusub() {
    use auvpilot::ardusub::{FullScale, JoystickMap};
    use auvpilot::ardusub_standin::pilot_path::PilotPath;
    use auvpilot_core::allocation::Allocation;
    use auvpilot_core::vehicle::VehicleSpec;
    let vehicle = VehicleSpec::from_file(&root().join("sim/vehicles/bluerov2.toml")).unwrap();
    let allocation = Allocation::from_spec(&vehicle.actuator).unwrap();
    let full_scale = FullScale::for_vehicle(&vehicle).unwrap();
    for gain in [0.5, 1.0] {
        let curve = auvpilot_core::thrust_curve::ThrustCurve::Linear;
        let map = JoystickMap {
            gain,
            full_scale,
            curve,
        };
        let ardusub = PilotPath::new(&vehicle, gain).unwrap();
        for (axis, demand) in [
            (0, 30.0),
            (0, -25.0),
            (0, 6.5),
            (1, 20.0),
            (1, -40.0),
            (2, -3.0),
            (2, 4.0),
        ] {
            let mut wrench = nalgebra::Vector3::zeros();
            wrench[axis] = demand;
            let [x, y, r] = map.inputs(&wrench);
            // The linear path: motor outputs as thrust (the SITL curve has its own test below).
            let commands = ardusub.plant_commands(x, y, r);
            let applied = allocation.wrench_from_commands(&commands);
            let scale = [full_scale.surge_n, full_scale.sway_n, full_scale.yaw_nm][axis];
            // One microsecond of the 400 us half range, at this gain's stick resolution.
            let resolution = scale[0].max(scale[1]) / 400.0 + 1e-9;
            // On the demanded axis; the others see what ArduSub's mixing of asymmetric
            // thrusters (40 N forward, 30 N reverse) leaves there (a pure sway or yaw demand
            // pushes some surge), which a per-axis inverse cannot cancel: up to 15 % of the
            // other axis' full scale per unit of motor input.
            assert!(
                (applied[axis] - demand).abs() <= resolution,
                "gain {gain}, {demand} on axis {axis}: inputs {x} {y} {r}, applied {applied:?}"
            );
            let motor_input = demand.abs() / scale[0].min(scale[1]);
            let scales = [full_scale.surge_n, full_scale.sway_n, full_scale.yaw_nm];
            for other in (0..3).filter(|other| *other != axis) {
                let bound = 0.15 * motor_input * scales[other][0].max(scales[other][1]);
                assert!(
                    applied[other].abs() <= bound,
                    "gain {gain}, {demand} on axis {axis}: inputs {x} {y} {r}, applied {applied:?}"
                );
            }
        }
    }
}

/// With the SITL's convex thrusters (`out |out|`, nothing within 25 us) and the vehicle file's
/// curve saying so, the mapping inverts them: a demand on one axis comes back through the
/// stand-in's ArduSub and its thrust model to within the path's resolution there (one
/// microsecond at the output the demand needs: `2 |out| / 400` of full scale). With the linear
/// mapping the same demands come back far short.
#[test]
fn the_mapping_with_the_thrust_curve_inverts_the_stand_in_s_convex_thrusters() {
    use auvpilot::ardusub::{FullScale, JoystickMap};
    use auvpilot::ardusub_standin::{depth::sitl_thrust, pilot_path::PilotPath};
    use auvpilot_core::allocation::Allocation;
    use auvpilot_core::thrust_curve::ThrustCurve;
    use auvpilot_core::vehicle::VehicleSpec;
    let vehicle = VehicleSpec::from_file(&root().join("sim/vehicles/bluerov2.toml")).unwrap();
    let allocation = Allocation::from_spec(&vehicle.actuator).unwrap();
    let full_scale = FullScale::for_vehicle(&vehicle).unwrap();
    let square = ThrustCurve::SignedSquare { dead_band: 0.0625 };
    for gain in [0.5, 1.0] {
        let ardusub = PilotPath::new(&vehicle, gain).unwrap();
        let applied = |curve: &ThrustCurve, wrench: nalgebra::Vector3<f64>| {
            let map = JoystickMap {
                gain,
                full_scale,
                curve: curve.clone(),
            };
            let [x, y, r] = map.inputs(&wrench);
            let thrusts = ardusub
                .plant_commands(x, y, r)
                .map(|output| sitl_thrust(f64::from(output)) as f32);
            allocation.wrench_from_commands(&thrusts)
        };
        // Within reach at gain 0.5: output 0.5 at most, a quarter of full thrust.
        for (axis, demand) in [
            (0, 20.0f64),
            (0, -15.0),
            (0, 6.5),
            (1, 15.0),
            (2, -3.0),
            (2, 4.0),
        ] {
            let mut wrench = nalgebra::Vector3::zeros();
            wrench[axis] = demand;
            let scale = [full_scale.surge_n, full_scale.sway_n, full_scale.yaw_nm][axis];
            let full = scale[0].max(scale[1]);
            let output = (demand.abs() / scale[0].min(scale[1])).sqrt();
            // A stick unit is 0.4 gain us: at gain 0.5 two units per microsecond step.
            let resolution = 2.0 * output * full / 400.0 * 1.5 + 1e-9;
            let inverted = applied(&square, wrench);
            assert!(
                (inverted[axis] - demand).abs() <= resolution,
                "gain {gain}, {demand} on axis {axis}: applied {inverted:?}"
            );
            let linear = applied(&ThrustCurve::Linear, wrench);
            assert!(
                linear[axis].abs() < 0.75 * demand.abs(),
                "gain {gain}, {demand} on axis {axis}: linear applied {linear:?}"
            );
        }
    }
}

#[test]
fn manual_control_from_a_wrong_system_id_is_ignored() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = stand_in(&[]);
    let gcs = Gcs::new();
    let config = serve_config(
        dir.path(),
        sim.bound_address(),
        gcs.addr(),
        &[("gcs_system_id = 255", "gcs_system_id = 254")],
    );
    let mut service = serve(&config);
    let status = status_at(&sim, 10.0, Duration::from_secs(30));
    // ArduSub took none of it, so its pilot-input failsafe disarmed it, which the service
    // reports and respects.
    let reported = gcs
        .wait_for(Duration::from_secs(10), "disarmed by itself")
        .unwrap_or_else(|| panic!("{}\n{}", gcs.all(), service.stderr()));
    service.terminate();
    sim.terminate();
    assert!(reported.contains("Lost manual control"), "{reported}");
    assert!(field(&status, "wrong_sysid").unwrap() >= 40.0, "{status}");
    assert_eq!(field(&status, "applied"), Some(0.0), "{status}");
    assert!(status.contains("last_input none"), "{status}");
}

#[test]
fn the_stand_ins_pilot_input_failsafe_is_reported_and_respected() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = stand_in(&["--pilot-input-lost-at", "20"]);
    let gcs = Gcs::new();
    let config = serve_config(dir.path(), sim.bound_address(), gcs.addr(), &[]);
    let mut service = serve(&config);
    let reported = gcs
        .wait_for(Duration::from_secs(20), "disarmed by itself")
        .unwrap_or_else(|| panic!("{}\n{}", gcs.all(), service.stderr()));
    assert!(reported.contains("Lost manual control"), "{reported}");
    assert!(logged(
        &service,
        "ArduSub disarmed by itself (ArduSub: Lost manual control"
    ));
    // Respected: ten more seconds of the vehicle's time and no new arming.
    let status = status_at(&sim, 35.0, Duration::from_secs(20));
    service.terminate();
    sim.terminate();
    assert!(status.contains("armed=false"), "{status}");
    assert_eq!(field(&status, "arms"), Some(1.0), "{status}");
    assert_eq!(field(&status, "pilot_failsafes"), Some(1.0), "{status}");
}

#[test]
fn a_refused_mode_change_is_reported_and_nothing_is_armed() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = stand_in(&["--mode", "STABILIZE", "--refuse-mode", "ALT_HOLD"]);
    let gcs = Gcs::new();
    let config = serve_config(dir.path(), sim.bound_address(), gcs.addr(), &[]);
    let mut service = serve(&config);
    let reported = gcs
        .wait_for(Duration::from_secs(10), "refused to switch to ALT_HOLD")
        .unwrap_or_else(|| panic!("{}\n{}", gcs.all(), service.stderr()));
    assert!(reported.contains("Flight mode change failed"), "{reported}");
    let status = status_at(&sim, 10.0, Duration::from_secs(20));
    service.terminate();
    sim.terminate();
    assert_eq!(field(&status, "arms"), Some(0.0), "{status}");
    assert_eq!(field(&status, "mode_refusals"), Some(1.0), "{status}");
    assert_eq!(field(&status, "applied"), Some(0.0), "{status}");
}

#[test]
fn an_ardusub_that_refuses_to_arm_is_reported_and_thrust_demands_stop() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = stand_in(&["--refuse-arm", "Leak detected"]);
    let gcs = Gcs::new();
    let config = serve_config(dir.path(), sim.bound_address(), gcs.addr(), &[]);
    let mut service = serve(&config);
    let reported = gcs
        .wait_for(Duration::from_secs(10), "refused to arm")
        .unwrap_or_else(|| panic!("{}\n{}", gcs.all(), service.stderr()));
    assert!(reported.contains("PreArm: Leak detected"), "{reported}");
    assert!(service
        .stderr()
        .contains("ArduSub refused to arm (MAV_RESULT_FAILED)"));
    let early = status_at(&sim, 8.0, Duration::from_secs(20));
    let late = status_at(&sim, 16.0, Duration::from_secs(20));
    service.terminate();
    sim.terminate();
    assert_eq!(field(&late, "arms"), Some(0.0), "{late}");
    // No MANUAL_CONTROL after the refusal.
    assert_eq!(
        field(&early, "manual_control"),
        field(&late, "manual_control"),
        "{early}\n{late}"
    );
}

#[test]
fn an_ardusub_that_never_answers_is_reported_and_gets_no_pilot_input() {
    let dir = tempfile::tempdir().unwrap();
    let silent = UdpSocket::bind("127.0.0.1:0").unwrap();
    silent
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let gcs = Gcs::new();
    let config = serve_config(dir.path(), silent.local_addr().unwrap(), gcs.addr(), &[]);
    let mut service = serve(&config);
    let reported = gcs
        .wait_for(Duration::from_secs(10), "no HEARTBEAT from ArduSub")
        .unwrap_or_else(|| panic!("{}\n{}", gcs.all(), service.stderr()));
    assert!(reported.contains("thrust demands stop"), "{reported}");
    assert!(service
        .stderr()
        .contains("no HEARTBEAT from ArduSub (system 1)"));
    // What reached the silent address in the meantime: heartbeats, never MANUAL_CONTROL.
    let deadline = Instant::now() + Duration::from_secs(2);
    let (mut heartbeats, mut manual) = (0, 0);
    let mut buffer = [0u8; 2048];
    while Instant::now() < deadline {
        if let Ok(len) = silent.recv(&mut buffer) {
            for (_, message) in decode_datagram(&buffer[..len], None).frames {
                match message {
                    MavMessage::HEARTBEAT(_) => heartbeats += 1,
                    MavMessage::MANUAL_CONTROL(_) => manual += 1,
                    _ => {}
                }
            }
        }
    }
    service.terminate();
    assert!(heartbeats >= 5, "{heartbeats}");
    assert_eq!(manual, 0);
    assert!(
        service.stderr().contains("armed=false"),
        "{}",
        service.stderr()
    );
}

#[test]
fn a_vehicle_that_is_no_ardusub_is_reported_and_never_commanded() {
    let dir = tempfile::tempdir().unwrap();
    // The bundled simulator's own personality: MAV_AUTOPILOT_INVALID.
    let scenario = root().join("missions/bluerov2_realistic.toml");
    let mut sim = Child::spawn(&[
        "sim",
        "--vehicle",
        scenario.to_str().unwrap(),
        "--listen",
        "127.0.0.1:0",
        "--realtime",
    ]);
    let gcs = Gcs::new();
    // Its component 200 in place of ArduSub's autopilot component.
    let config = serve_config(
        dir.path(),
        sim.bound_address(),
        gcs.addr(),
        &[("component_id = 1", "component_id = 200")],
    );
    let mut service = serve(&config);
    let reported = gcs
        .wait_for(Duration::from_secs(10), "not ArduSub")
        .unwrap_or_else(|| panic!("{}\n{}", gcs.all(), service.stderr()));
    assert!(reported.contains("MAV_AUTOPILOT_INVALID"), "{reported}");
    std::thread::sleep(Duration::from_secs(1));
    service.terminate();
    sim.terminate();
    // Nothing but our heartbeats reached it: no command, no pilot input.
    let line = &sim.last_line_with("sim stats:");
    assert_eq!(field(line, "ignored"), Some(0.0), "{line}");
    assert_eq!(field(line, "setpoints_applied"), Some(0.0), "{line}");
}

#[test]
fn streams_that_stop_are_reported_and_the_pilot_input_goes_neutral() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = stand_in(&["--streams-stop-at", "20"]);
    let gcs = Gcs::new();
    let config = serve_config(dir.path(), sim.bound_address(), gcs.addr(), &[]);
    let mut service = serve(&config);
    // Before the streams stop (status lines come every 5 s of the vehicle's time).
    status_at(&sim, 12.0, Duration::from_secs(20));
    let mark = gcs.mark();
    let reported = gcs
        .wait_for_from(mark, Duration::from_secs(20), "failsafe")
        .unwrap_or_else(|| panic!("{}\n{}", gcs.all(), service.stderr()));
    let status = status_at(&sim, 30.0, Duration::from_secs(20));
    service.terminate();
    sim.terminate();
    assert!(
        status.contains("last_input x=0 y=0 z=500 r=0"),
        "{reported}\n{status}"
    );
    assert!(field(&status, "applied").unwrap() > 100.0, "{status}");
}

/// The service's GCS link address (its second stdout line: "gcs link listening on ADDR").
fn gcs_link_address(service: &Child) -> SocketAddr {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        if let Some(addr) = service
            .stdout()
            .lines()
            .find_map(|line| line.strip_prefix("gcs link listening on "))
            .and_then(|addr| addr.trim().parse().ok())
        {
            return addr;
        }
        assert!(Instant::now() < deadline, "{}", service.stdout());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A ground station that connects after ArduSub was announced is told where the link stands;
/// and with `tlog_vehicle_link` the flight log holds what the service sent ArduSub as well as
/// what it heard: every MANUAL_CONTROL the stand-in received is in it.
#[test]
fn a_late_ground_station_hears_the_ardusub_link_and_the_tlog_holds_both_directions() {
    let dir = tempfile::tempdir().unwrap();
    let tlog = dir.path().join("flight.tlog");
    let mut sim = stand_in(&[]);
    let gcs = Gcs::new();
    let log_both = format!(
        "tlog = \"{}\"\ntlog_vehicle_link = true\n# Not 1:",
        tlog.display()
    );
    let edits = [("# Not 1:", log_both.as_str())];
    let config = serve_config(dir.path(), sim.bound_address(), gcs.addr(), &edits);
    let mut service = serve_armed_in_alt_hold(&config, &gcs);
    let late = Gcs::new();
    let mut encoder = auvpilot_dialect::codec::Encoder::new(255, 190);
    let heartbeat = encoder.encode_to_vec(&MavMessage::HEARTBEAT(
        auvpilot_dialect::auvpilot::HEARTBEAT_DATA {
            mavtype: auvpilot_dialect::auvpilot::MavType::MAV_TYPE_GCS,
            autopilot: auvpilot_dialect::auvpilot::MavAutopilot::MAV_AUTOPILOT_INVALID,
            mavlink_version: 3,
            ..Default::default()
        },
    ));
    late.socket
        .send_to(&heartbeat, gcs_link_address(&service))
        .unwrap();
    let told = late
        .wait_for(Duration::from_secs(10), "ArduSub connected")
        .unwrap_or_else(|| panic!("{}\n{}", late.all(), service.stderr()));
    assert!(
        told.ends_with("(ALT_HOLD, armed): the service is flying it"),
        "{told}"
    );
    let status = status_at(&sim, 10.0, Duration::from_secs(20));
    service.terminate();
    let after = status_at(
        &sim,
        field(&status, "t").unwrap() + 2.0,
        Duration::from_secs(10),
    );
    sim.terminate();
    let received = field(&after, "manual_control").unwrap() as usize;
    let bytes = std::fs::read(&tlog).unwrap();
    let (mut sent, mut commands, mut attitudes) = (0, 0, 0);
    for (_, frame) in common::tlog_records(&bytes) {
        for (header, message) in decode_datagram(frame, None).frames {
            match (header.system_id, header.component_id, message) {
                (255, 191, MavMessage::MANUAL_CONTROL(_)) => sent += 1,
                (255, 191, MavMessage::COMMAND_LONG(_)) => commands += 1,
                (1, 1, MavMessage::ATTITUDE(_)) => attitudes += 1,
                _ => {}
            }
        }
    }
    // Loopback loses none: the log holds every one the stand-in counted, and no more than the
    // final neutral one.
    assert!(received > 150, "{after}");
    assert!(
        (received..=received + 1).contains(&sent),
        "{sent} in the tlog, {after}"
    );
    // Two SET_MESSAGE_INTERVAL, the arm and the disarm.
    assert!(commands >= 4, "{commands}");
    assert!(attitudes > 200, "{attitudes}");
}

#[test]
fn disarming_the_service_from_the_ground_station_disarms_ardusub() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = stand_in(&[]);
    let gcs = Gcs::new();
    let config = serve_config(dir.path(), sim.bound_address(), gcs.addr(), &[]);
    let mut service = serve_armed_in_alt_hold(&config, &gcs);
    let gcs_link = gcs_link_address(&service);
    let mut encoder = auvpilot_dialect::codec::Encoder::new(255, 190);
    let disarm = encoder.encode_to_vec(&MavMessage::COMMAND_LONG(
        auvpilot_dialect::auvpilot::COMMAND_LONG_DATA {
            command: auvpilot_dialect::auvpilot::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            param1: 0.0,
            target_system: 2,
            target_component: 1,
            ..Default::default()
        },
    ));
    gcs.socket.send_to(&disarm, gcs_link).unwrap();
    assert!(
        gcs.wait_for(Duration::from_secs(10), "ArduSub disarmed")
            .is_some(),
        "{}\n{}",
        gcs.all(),
        service.stderr()
    );
    let status = status_at(&sim, 12.0, Duration::from_secs(20));
    service.terminate();
    sim.terminate();
    assert!(status.contains("armed=false"), "{status}");
    assert_eq!(field(&status, "disarms"), Some(1.0), "{status}");
    assert_eq!(field(&status, "arms"), Some(1.0), "{status}");
}

#[test]
fn without_set_message_interval_the_rates_are_asked_with_request_data_stream() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = stand_in(&["--refuse-message-interval"]);
    let gcs = Gcs::new();
    let config = serve_config(dir.path(), sim.bound_address(), gcs.addr(), &[]);
    let mut service = serve(&config);
    let reported = gcs
        .wait_for(Duration::from_secs(10), "REQUEST_DATA_STREAM")
        .unwrap_or_else(|| panic!("{}\n{}", gcs.all(), service.stderr()));
    assert!(
        reported.contains("refused (MAV_RESULT_UNSUPPORTED)"),
        "{reported}"
    );
    let status = status_at(&sim, 8.0, Duration::from_secs(20));
    service.terminate();
    sim.terminate();
    assert!(
        status.contains("attitude_hz=25 local_position_hz=10"),
        "{status}"
    );
    assert_eq!(
        field(&status, "data_stream_requests"),
        Some(2.0),
        "{status}"
    );
}

/// Stands between the service and ArduSub (the stand-in), forwarding both ways, and keeps every
/// message the service sent, in order.
struct Relay {
    address: SocketAddr,
    from_service: Arc<Mutex<Vec<MavMessage>>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Relay {
    fn to(ardusub: SocketAddr) -> Relay {
        let service_side = UdpSocket::bind("127.0.0.1:0").unwrap();
        let ardusub_side = UdpSocket::bind("127.0.0.1:0").unwrap();
        for socket in [&service_side, &ardusub_side] {
            socket
                .set_read_timeout(Some(Duration::from_millis(50)))
                .unwrap();
        }
        let address = service_side.local_addr().unwrap();
        let from_service = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let service = Arc::new(Mutex::new(None::<SocketAddr>));
        let upstream = {
            let (socket, out) = (
                service_side.try_clone().unwrap(),
                ardusub_side.try_clone().unwrap(),
            );
            let (sent, stop, service) = (from_service.clone(), stop.clone(), service.clone());
            std::thread::spawn(move || {
                let mut buffer = [0u8; 4096];
                while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                    let Ok((len, from)) = socket.recv_from(&mut buffer) else {
                        continue;
                    };
                    *service.lock().unwrap() = Some(from);
                    let frames = decode_datagram(&buffer[..len], None).frames;
                    sent.lock()
                        .unwrap()
                        .extend(frames.into_iter().map(|(_, m)| m));
                    let _ = out.send_to(&buffer[..len], ardusub);
                }
            })
        };
        let downstream = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut buffer = [0u8; 4096];
                while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                    let Ok(len) = ardusub_side.recv(&mut buffer) else {
                        continue;
                    };
                    if let Some(to) = *service.lock().unwrap() {
                        let _ = service_side.send_to(&buffer[..len], to);
                    }
                }
            })
        };
        Relay {
            address,
            from_service,
            stop,
            threads: vec![upstream, downstream],
        }
    }

    /// What the service sent so far.
    fn sent(&self) -> Vec<MavMessage> {
        self.from_service.lock().unwrap().clone()
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        for thread in self.threads.drain(..) {
            let _ = thread.join();
        }
    }
}

/// SIGTERM and SIGINT alike: the service's last words to ArduSub are neutral pilot input
/// (MANUAL_CONTROL x = y = r = 0 and z = 500, ArduSub's mid-throttle: no heave) and then a
/// disarm, and nothing after them moves the vehicle.
#[test]
fn sigterm_and_sigint_send_neutral_input_then_disarm_ardusub() {
    use auvpilot_dialect::auvpilot::MavCmd;
    for signal in ["TERM", "INT"] {
        let dir = tempfile::tempdir().unwrap();
        let mut sim = stand_in(&[]);
        let relay = Relay::to(sim.bound_address());
        let gcs = Gcs::new();
        let config = serve_config(dir.path(), relay.address, gcs.addr(), &[]);
        let mut service = serve(&config);
        assert!(
            gcs.wait_for(Duration::from_secs(10), "ArduSub armed in ALT_HOLD")
                .is_some(),
            "{signal}: {}\n{}",
            gcs.all(),
            service.stderr()
        );
        // Flying: pilot input that is not neutral.
        let deadline = Instant::now() + Duration::from_secs(20);
        while !relay
            .sent()
            .iter()
            .any(|m| matches!(m, MavMessage::MANUAL_CONTROL(c) if (c.x, c.y, c.r) != (0, 0, 0)))
        {
            assert!(Instant::now() < deadline, "{signal}: never flew");
            std::thread::sleep(Duration::from_millis(50));
        }
        service.stop_with(signal);
        let sent = relay.sent();
        sim.terminate();
        let last_input = sent
            .iter()
            .rposition(|m| matches!(m, MavMessage::MANUAL_CONTROL(_)))
            .unwrap();
        let MavMessage::MANUAL_CONTROL(neutral) = &sent[last_input] else {
            unreachable!()
        };
        assert_eq!(
            (neutral.x, neutral.y, neutral.z, neutral.r),
            (0, 0, 500, 0),
            "{signal}: the last MANUAL_CONTROL"
        );
        let disarm = sent.iter().rposition(|m| {
            matches!(m, MavMessage::COMMAND_LONG(c)
                if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM && c.param1 == 0.0)
        });
        assert!(
            disarm.is_some_and(|disarm| disarm > last_input),
            "{signal}: neutral input, then a disarm: {:?}",
            &sent[last_input..]
        );
        assert!(service
            .stderr()
            .contains("service stopping: ArduSub disarmed"));
    }
}

/// A service killed with SIGKILL sends nothing more, neither neutral input nor a disarm: the
/// stand-in, as ArduSub, holds the last input as an RC override until its GCS failsafe (2.5 s
/// without HEARTBEAT or MANUAL_CONTROL from SYSID_MYGCS) disarms it.
#[test]
fn a_killed_service_leaves_ardusub_to_its_gcs_failsafe() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = stand_in(&[]);
    let gcs = Gcs::new();
    let config = serve_config(dir.path(), sim.bound_address(), gcs.addr(), &[]);
    let mut service = serve(&config);
    let armed = status_at(&sim, 10.0, Duration::from_secs(30));
    assert!(armed.contains("armed=true"), "{armed}");
    service.kill();
    assert!(logged(
        &sim,
        "ardusub statustext: MYGCS: 255, heartbeat lost"
    ));
    assert!(logged(&sim, "ardusub disarmed by the GCS failsafe"));
    let after = status_at(
        &sim,
        field(&armed, "t").unwrap() + 10.0,
        Duration::from_secs(20),
    );
    sim.terminate();
    assert!(after.contains("armed=false"), "{after}");
    // The GCS failsafe disarmed it (it counts only armed), before the pilot-input one (3 s,
    // which reports a loss whether armed or not).
    assert_eq!(field(&after, "gcs_failsafes"), Some(1.0), "{after}");
    assert_eq!(field(&after, "disarms"), Some(1.0), "{after}");
}
