//! The realistic loop: navigation streams on their own schedules, latency, noise and thruster
//! lag, in lockstep in-process (deterministic) and against a separate plant process that sends
//! only common.xml over UDP, sped up. The figures asserted are the targets.

mod common;

use std::collections::{BTreeMap, HashSet};
use std::net::{SocketAddr, UdpSocket};
use std::process::Output;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use auvpilot_dialect::auvpilot::MavState;
use auvpilot_dialect::codec::{decode_datagram, MavMessage};
use auvpilot_dialect::mavlink_core::Message;

use common::child::Child;
use common::{auvpilot, root};

fn sitl_json(scenario: &str, extra: &[&str]) -> serde_json::Value {
    let output: Output = auvpilot()
        .arg("sitl")
        .arg(root().join(scenario))
        .arg("--json")
        .args(extra)
        .output()
        .unwrap();
    common::assert_success(&output);
    serde_json::from_slice(&output.stdout).unwrap()
}

fn figure(report: &serde_json::Value, key: &str) -> f64 {
    report["realistic_loop"][key]
        .as_f64()
        .unwrap_or_else(|| panic!("no realistic_loop.{key} in {report}"))
}

/// Radial rms and heading max after capture, with the thruster TV and the filter's error.
fn check_targets(report: &serde_json::Value, radial_rms_m: f64, heading_max_rad: f64) {
    let radial = figure(report, "radial_error_rms_m");
    let heading = figure(report, "heading_error_max_rad");
    assert!(
        radial <= radial_rms_m,
        "radial rms {radial} m > {radial_rms_m}"
    );
    assert!(
        heading <= heading_max_rad,
        "heading max {heading} rad > {heading_max_rad}"
    );
    // Smooth commands: well under one full-range swing per second on every thruster.
    for tv in report["realistic_loop"]["thruster_tv_per_s"]
        .as_array()
        .unwrap()
    {
        let tv = tv.as_f64().unwrap();
        assert!(tv > 0.0 && tv < 0.5, "thruster command TV {tv} /s");
    }
    let filter = figure(report, "filter_position_error_rms_m");
    assert!(
        filter > 0.0 && filter < 0.05,
        "filter position rms {filter} m"
    );
    assert!(figure(report, "filter_heading_error_max_rad") < 0.05);
    assert!(figure(report, "messages_fused") > 1000.0);
}

#[test]
fn bluerov2_at_ardusub_default_rates_meets_the_targets_deterministically() {
    let report = sitl_json("missions/bluerov2_realistic.toml", &[]);
    check_targets(&report, 0.10, 0.10);
    // Lockstep is deterministic: a second run gives the same figures, bit for bit.
    let again = sitl_json("missions/bluerov2_realistic.toml", &[]);
    for key in [
        "radial_error_rms_m",
        "heading_error_max_rad",
        "filter_position_error_rms_m",
    ] {
        assert_eq!(figure(&report, key), figure(&again, key), "{key}");
    }
    assert_eq!(report["metrics"], again["metrics"]);
}

#[test]
fn bluerov2_at_20_hz_and_50_ms_meets_the_tighter_targets() {
    let report = sitl_json(
        "missions/bluerov2_realistic.toml",
        &[
            "--set",
            "sensors.attitude.rate_hz=20",
            "--set",
            "sensors.local_position.rate_hz=20",
            "--set",
            "sensors.attitude.latency_s=0.05",
            "--set",
            "sensors.local_position.latency_s=0.05",
        ],
    );
    check_targets(&report, 0.02, 0.05);
}

#[test]
fn paper_auv_through_the_realistic_loop_meets_the_targets() {
    let report = sitl_json("missions/paper_realistic.toml", &[]);
    check_targets(&report, 0.10, 0.10);
}

/// Everything in the report but what depends on the transport and the wall clock.
fn without_timing(mut report: serde_json::Value) -> serde_json::Value {
    let object = report.as_object_mut().unwrap();
    for key in ["transport", "wall_time_s", "realtime_factor"] {
        object.remove(key);
    }
    report
}

/// The streams over two real loopback sockets in lockstep (the plant stops at each control
/// instant, sends the messages due by then and AUV_LOCKSTEP_TICK, and waits for the setpoint)
/// give the in-process run's report, loop figures and trace, bit for bit.
fn udp_lockstep_is_bit_identical_to_inproc(scenario: &str) {
    let dir = tempfile::tempdir().unwrap();
    let inproc_dir = dir.path().join("inproc");
    let udp_dir = dir.path().join("udp");
    let inproc = sitl_json(
        scenario,
        &["--out", inproc_dir.to_str().unwrap(), "--no-figures"],
    );
    let udp = sitl_json(
        scenario,
        &[
            "--transport",
            "udp",
            "--out",
            udp_dir.to_str().unwrap(),
            "--no-figures",
        ],
    );
    assert_eq!(inproc["transport"], "inproc");
    assert_eq!(udp["transport"], "udp");
    assert_eq!(udp["steps"], 600_000);
    // serde_json keeps every f64 bit (float_roundtrip): equal text is equal bits.
    assert_eq!(
        serde_json::to_string(&inproc["realistic_loop"]).unwrap(),
        serde_json::to_string(&udp["realistic_loop"]).unwrap()
    );
    assert!(figure(&udp, "messages_fused") > 1000.0);
    assert_eq!(without_timing(inproc), without_timing(udp));
    let inproc_trace = std::fs::read(inproc_dir.join("trace.csv")).unwrap();
    let udp_trace = std::fs::read(udp_dir.join("trace.csv")).unwrap();
    assert!(inproc_trace == udp_trace, "trace.csv differs");
}

#[test]
fn bluerov2_realistic_udp_lockstep_is_bit_identical_to_inproc() {
    udp_lockstep_is_bit_identical_to_inproc("missions/bluerov2_realistic.toml");
}

#[test]
fn paper_realistic_udp_lockstep_is_bit_identical_to_inproc() {
    udp_lockstep_is_bit_identical_to_inproc("missions/paper_realistic.toml");
}

/// One ODOMETRY stream (10 Hz, 100 ms late, noisy) instead of the ATTITUDE / LOCAL_POSITION_NED
/// pair: the filter fuses each message as heading and position on its microsecond stamp; the
/// targets of ArduSub's default rates hold, and UDP lockstep gives the same bits.
#[test]
fn bluerov2_on_odometry_alone_meets_the_targets_over_both_transports() {
    let report = sitl_json("missions/bluerov2_odometry.toml", &[]);
    check_targets(&report, 0.10, 0.10);
    // Heading and position from each message: two fusions per ODOMETRY at 10 Hz for 600 s.
    let fused = figure(&report, "messages_fused");
    assert!((11_900.0..=12_002.0).contains(&fused), "{fused}");
    assert_eq!(figure(&report, "rejected"), 0.0);
    udp_lockstep_is_bit_identical_to_inproc("missions/bluerov2_odometry.toml");
}

#[test]
fn the_ideal_loop_reports_no_loop_figures() {
    let report = sitl_json("missions/paper_circle.toml", &[]);
    assert!(report.get("realistic_loop").is_none(), "{report}");
}

/// The message ids `dialects/common.xml` defines, with the files it includes
/// (`standard.xml`, `minimal.xml`): what a plant that "speaks only common.xml" may send.
fn common_xml_ids() -> HashSet<u32> {
    let mut ids = HashSet::new();
    for file in ["common.xml", "standard.xml", "minimal.xml"] {
        let text = std::fs::read_to_string(root().join("dialects").join(file)).unwrap();
        for chunk in text.split("<message id=\"").skip(1) {
            let id: String = chunk.chars().take_while(char::is_ascii_digit).collect();
            ids.insert(id.parse().unwrap());
        }
    }
    assert!(ids.contains(&0) && ids.contains(&30) && !ids.contains(&31002));
    ids
}

/// What crossed a [`Relay`] in one direction: message ids, and bytes that were no known frame.
#[derive(Debug, Default)]
struct Traffic {
    ids: BTreeMap<u32, u64>,
    garbled: u64,
}

/// A UDP relay between the service and the plant that records every message each way. The
/// service is pointed at `for_service`; the plant hears from `for_plant`'s socket.
struct Relay {
    for_service: SocketAddr,
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
    from_plant: Arc<Mutex<Traffic>>,
    from_service: Arc<Mutex<Traffic>>,
}

impl Relay {
    fn new(plant: SocketAddr) -> Relay {
        let service_side = UdpSocket::bind("127.0.0.1:0").unwrap();
        let plant_side = UdpSocket::bind("127.0.0.1:0").unwrap();
        for socket in [&service_side, &plant_side] {
            socket
                .set_read_timeout(Some(Duration::from_millis(20)))
                .unwrap();
        }
        let for_service = service_side.local_addr().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let service_address: Arc<Mutex<Option<SocketAddr>>> = Arc::default();
        let from_plant: Arc<Mutex<Traffic>> = Arc::default();
        let from_service: Arc<Mutex<Traffic>> = Arc::default();
        let record = |traffic: &Mutex<Traffic>, bytes: &[u8]| {
            let outcome = decode_datagram(bytes, None);
            let mut traffic = traffic.lock().unwrap();
            traffic.garbled += (outcome.garbled + outcome.rejected.len()) as u64;
            for (_, message) in &outcome.frames {
                *traffic.ids.entry(message.message_id()).or_default() += 1;
            }
        };
        let mut threads = Vec::new();
        {
            // Service -> plant.
            let (inbound, outbound) = (
                service_side.try_clone().unwrap(),
                plant_side.try_clone().unwrap(),
            );
            let (stop, address, traffic) =
                (stop.clone(), service_address.clone(), from_service.clone());
            threads.push(std::thread::spawn(move || {
                let mut buffer = [0u8; 65_536];
                while !stop.load(Ordering::Relaxed) {
                    if let Ok((len, source)) = inbound.recv_from(&mut buffer) {
                        *address.lock().unwrap() = Some(source);
                        record(&traffic, &buffer[..len]);
                        let _ = outbound.send_to(&buffer[..len], plant);
                    }
                }
            }));
        }
        {
            // Plant -> service.
            let (stop, address, traffic) = (stop.clone(), service_address, from_plant.clone());
            threads.push(std::thread::spawn(move || {
                let mut buffer = [0u8; 65_536];
                while !stop.load(Ordering::Relaxed) {
                    if let Ok((len, _)) = plant_side.recv_from(&mut buffer) {
                        record(&traffic, &buffer[..len]);
                        if let Some(to) = *address.lock().unwrap() {
                            let _ = service_side.send_to(&buffer[..len], to);
                        }
                    }
                }
            }));
        }
        Relay {
            for_service,
            stop,
            threads,
            from_plant,
            from_service,
        }
    }

    /// Stops the relay; returns (plant -> service, service -> plant).
    fn finish(mut self) -> (Traffic, Traffic) {
        self.stop.store(true, Ordering::Relaxed);
        for thread in self.threads.drain(..) {
            thread.join().unwrap();
        }
        let take = |traffic: &Mutex<Traffic>| std::mem::take(&mut *traffic.lock().unwrap());
        (take(&self.from_plant), take(&self.from_service))
    }
}

/// The service flies the BlueROV2 circle within the targets against a plant process that sends
/// only common.xml: HEARTBEAT, ATTITUDE at 10 Hz and LOCAL_POSITION_NED at 3 Hz on their own
/// schedules and stamps, 100 ms late, noisy, and reads only HIL_ACTUATOR_CONTROLS, in real time
/// sped up 10x. The plant is our `auvpilot sim` endpoint (thrusters with a 0.1 s lag and a 3 %
/// dead band), so the test captures its outgoing traffic through a relay and asserts that every
/// message id it sent is a common.xml one (no AUV_STATE, no AUV_LOCKSTEP_TICK, nothing of our
/// dialect, nothing undecodable), and that the service sent it HIL_ACTUATOR_CONTROLS.
#[test]
fn serve_flies_the_bluerov2_circle_on_a_plant_that_sends_only_common_xml() {
    // 150 s of plant time at 10x real time. The plant prints the truth's errors when it finishes.
    let vehicle = root().join("missions/bluerov2_realistic.toml");
    let sim = Child::spawn(&[
        "sim",
        "--vehicle",
        vehicle.to_str().unwrap(),
        "--listen",
        "127.0.0.1:0",
        "--realtime",
        "--speedup",
        "10",
        "--duration",
        "150",
    ]);
    let relay = Relay::new(sim.bound_address());
    let plant = relay.for_service.to_string();
    let config = root().join("config/bluerov2.toml");
    // Its own state directory: the default (config/state/) would read and write the
    // repository's, and a leftover there would win over the configuration.
    let state = tempfile::tempdir().unwrap();
    let mut serve = Child::spawn(&[
        "serve",
        "--config",
        config.to_str().unwrap(),
        "--state-dir",
        state.path().to_str().unwrap(),
        "--plant",
        &plant,
        "--gcs-listen",
        "127.0.0.1:0",
    ]);
    let truth = sim
        .wait_stdout(Duration::from_secs(60), |line| {
            line.starts_with("truth after").then(|| line.to_string())
        })
        .unwrap_or_else(|| panic!("the plant did not finish; stdout:\n{}", sim.stdout()));
    serve.terminate();
    // Control at 50 Hz of the vehicle's time on the streams, over the plant's 150 s: every step
    // counted, each with its latency (serve once printed "0 control steps" on this path).
    let stderr = serve.stderr();
    let stats = common::link_stats(&stderr);
    let (steps, _) = common::link_control_steps(stats);
    eprintln!("{stats}");
    // At most 150 s x 50 Hz, plus the dead reckoning (3 s) before the failsafe stops control:
    // 7412 on a quiet machine. The steps between samples run on the service's timer, and a
    // timer that fires late skips the instants it missed rather than bursting them, so a loaded
    // machine counts fewer (the bound is about the "0 control steps" bug, not the load).
    assert!((3000..=7700).contains(&steps), "{stats}");
    assert!(
        stats.contains(&format!("latency over {steps} steps")),
        "{stats}"
    );
    let numbers: Vec<f64> = truth
        .split(|c: char| c.is_whitespace() || c == ';')
        .filter_map(|word| word.parse().ok())
        .collect();
    // "truth after 60 s: radial error rms R m max R m; heading error rms H rad max H rad"
    assert_eq!(numbers.len(), 5, "{truth:?}");
    let (radial_rms, heading_max) = (numbers[1], numbers[4]);
    assert!(radial_rms <= 0.10, "{truth}");
    assert!(heading_max <= 0.10, "{truth}");
    assert!(radial_rms > 0.0, "{truth}");
    drop(sim);
    let (from_plant, from_service) = relay.finish();
    let common = common_xml_ids();
    assert_eq!(from_plant.garbled, 0, "{from_plant:?}");
    for id in from_plant.ids.keys() {
        assert!(
            common.contains(id),
            "the plant sent message id {id}: {from_plant:?}"
        );
    }
    // HEARTBEAT, ATTITUDE (10 Hz) and LOCAL_POSITION_NED (3 Hz) over 150 s of plant time.
    let count = |id: u32| from_plant.ids.get(&id).copied().unwrap_or(0);
    assert!(count(0) >= 10, "{from_plant:?}");
    assert!((1400..=1510).contains(&count(30)), "{from_plant:?}");
    assert!((420..=460).contains(&count(32)), "{from_plant:?}");
    assert!(
        from_service.ids.get(&93).copied().unwrap_or(0) > 5000,
        "{from_service:?}"
    );
}

/// The paper's own law (`dlasmc`, the SITL scenario's) in `serve`, through the paper AUV's
/// realistic loop (ATTITUDE and LOCAL_POSITION_NED at 20 Hz, 50 ms late, noisy, 0.1 s thrust
/// lag), in real time sped up: the law diverges, and the service ends in the failsafe (zero
/// thrust until disarmed, HEARTBEAT CRITICAL) with a STATUSTEXT that names the axis and the
/// quantity, never a spinning vehicle: the true heading error stays far from pi. The service's
/// link counters report what the navigation filter refused.
#[test]
fn the_paper_law_in_serve_over_a_realistic_loop_ends_in_the_failsafe_not_a_spin() {
    let dir = tempfile::tempdir().unwrap();
    // The plant: paper_realistic's loop for 40 s, the truth's errors counted from t = 0.
    let absolute = |relative: &str| format!("{:?}", root().join(relative).display().to_string());
    let scenario = std::fs::read_to_string(root().join("missions/paper_realistic.toml"))
        .unwrap()
        .replace(
            "\"../sim/vehicles/paper_auv_lagged.toml\"",
            &absolute("sim/vehicles/paper_auv_lagged.toml"),
        )
        .replace("capture_s = 100.0", "capture_s = 0.0");
    let plant_file = dir.path().join("plant.toml");
    std::fs::write(&plant_file, scenario).unwrap();
    // The service: config/serve.toml's link and filter, with the paper scenario's own law.
    let config = format!(
        "scenario = {}\n\n[navigation]\nlatency_s = 0.05\nthruster_time_constant_s = 0.1\n\
         acceleration_noise = [0.01, 0.01, 0.02]\ndisturbance_noise = [0.3, 0.3, 3.0]\n\
         max_heading_error_rad = 0.5\nmax_yaw_rate_error_rad_s = 0.5\n\n\
         [vehicle_link]\nbind = \"127.0.0.1:0\"\nstate_timeout_s = 0.5\ncontrol_rate_hz = 50.0\n\n\
         [start]\narmed = true\nmode = \"mission\"\n",
        absolute("missions/paper_circle.toml")
    );
    let config_file = dir.path().join("serve.toml");
    std::fs::write(&config_file, config).unwrap();
    let plant_port = common::free_port().to_string();
    let plant_address = format!("127.0.0.1:{plant_port}");
    let mut serve = Child::spawn(&[
        "serve",
        "--config",
        config_file.to_str().unwrap(),
        "--plant",
        &plant_address,
        "--gcs-listen",
        "127.0.0.1:0",
    ]);
    let gcs: SocketAddr = serve
        .wait_stdout(Duration::from_secs(20), |line| {
            line.strip_prefix("gcs link listening on ")
                .map(|address| address.trim().parse().unwrap())
        })
        .unwrap_or_else(|| panic!("no gcs address; stderr:\n{}", serve.stderr()));
    let mut ground = common::ground::GroundLink::new(gcs, Duration::from_millis(50));
    ground.connect(20, Duration::from_millis(500));
    // The ground station is listening before the plant starts: it hears everything.
    let sim = Child::spawn(&[
        "sim",
        "--vehicle",
        plant_file.to_str().unwrap(),
        "--listen",
        &plant_address,
        "--realtime",
        "--speedup",
        "10",
        "--duration",
        "40",
    ]);
    let mut texts = String::new();
    let mut critical = false;
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while !texts.contains("until disarmed") && std::time::Instant::now() < deadline {
        ground.hello();
        for message in ground.receive() {
            match message {
                MavMessage::STATUSTEXT(data) => {
                    let end = data.text.iter().position(|b| *b == 0).unwrap_or(50);
                    texts.push_str(&String::from_utf8_lossy(&data.text[..end]));
                }
                MavMessage::HEARTBEAT(data) if texts.contains("diverged") => {
                    critical |= data.system_status == MavState::MAV_STATE_CRITICAL;
                }
                _ => {}
            }
        }
    }
    assert!(texts.contains("controller diverged"), "{texts}");
    // The axis and the quantity, e.g. "on the y axis: tau = 1.2e7".
    assert!(
        ["x axis", "y axis", "psi axis"]
            .iter()
            .any(|axis| texts.contains(axis)),
        "{texts}"
    );
    let quantity = texts
        .split("axis: ")
        .nth(1)
        .and_then(|rest| rest.split(" = ").next())
        .unwrap_or_else(|| panic!("no quantity in {texts}"));
    assert!(!quantity.is_empty() && quantity.len() < 30, "{texts}");
    // "controller diverged at t = 0.840 s ...": the law trips after about 0.8 s
    // (docs/navigation.md; measured 0.70-0.84 s on the vehicle's time, the low end on a loaded
    // machine).
    let tripped_s: f64 = texts
        .split("diverged at t = ")
        .nth(1)
        .and_then(|rest| rest.split(" s").next())
        .and_then(|value| value.parse().ok())
        .unwrap_or_else(|| panic!("no trip time in {texts}"));
    eprintln!("tripped at t = {tripped_s} s: {texts}");
    assert!((0.5..=1.2).contains(&tripped_s), "{texts}");
    // The failsafe holds: HEARTBEAT says CRITICAL from then on.
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    while !critical && std::time::Instant::now() < deadline {
        if let Some(MavMessage::HEARTBEAT(data)) = ground.wait(Duration::from_millis(500), |m| {
            matches!(m, MavMessage::HEARTBEAT(_))
        }) {
            critical = data.system_status == MavState::MAV_STATE_CRITICAL;
        }
    }
    assert!(
        critical,
        "no CRITICAL heartbeat after the divergence; {texts}"
    );
    let truth = sim
        .wait_stdout(Duration::from_secs(30), |line| {
            line.starts_with("truth after").then(|| line.to_string())
        })
        .unwrap_or_else(|| panic!("the plant did not finish; stdout:\n{}", sim.stdout()));
    let numbers: Vec<f64> = truth
        .split(|c: char| c.is_whitespace() || c == ';')
        .filter_map(|word| word.parse().ok())
        .collect();
    assert_eq!(numbers.len(), 5, "{truth:?}");
    // From t = 0: the heading never ran away (a spinning vehicle reaches pi). The failsafe trips
    // on the yaw-rate or the heading error, and where the vehicle coasts to depends on when the
    // trip lands in the real-time run: 0.67 rad on a loaded machine (a yaw-rate trip at 0.94 s),
    // 1.0-1.6 rad on a quiet one. Below 0.3 rad the law never moved the vehicle at all.
    let heading_max = numbers[4];
    eprintln!("{truth}");
    assert!((0.3..=1.8).contains(&heading_max), "{truth} {texts}");
    serve.terminate();
    let stderr = serve.stderr();
    let link = stderr
        .lines()
        .rev()
        .find(|line| line.contains("vehicle link stats"))
        .unwrap_or_else(|| panic!("no link stats in {stderr}"));
    let counter = |name: &str| -> u64 {
        link.split(&format!(" {name}="))
            .nth(1)
            .and_then(|rest| rest.split([' ', ';']).next())
            .and_then(|value| value.parse().ok())
            .unwrap_or_else(|| panic!("no {name} in {link}"))
    };
    // The filter's refusals are the link's, counted in the same line as the link's own: on
    // loopback every one is a gate outlier (none late, duplicate or malformed), and only a few
    // (the spin-up before the failsafe throws some measurements outside the gate; measured 5).
    eprintln!("{link}");
    assert_eq!(counter("nav_rejected"), counter("nav_outliers"), "{link}");
    assert!(counter("nav_outliers") <= 50, "{link}");
    assert_eq!(counter("garbled"), 0, "{link}");
    drop(sim);
}

/// The service's vehicle side (sans-IO, on a manual clock) fed standard state streams.
mod streams_into_the_service {
    use std::net::SocketAddr;
    use std::time::Duration;

    use auvpilot::service::config::ServiceConfig;
    use auvpilot::service::{vehicle_side_for, VehicleEvent, VehicleSide};
    use auvpilot_core::clock::{Clock, ManualClock};
    use auvpilot_dialect::auvpilot::{
        MavFrame, ATTITUDE_DATA, LOCAL_POSITION_NED_DATA, ODOMETRY_DATA,
    };
    use auvpilot_dialect::codec::{decode_datagram, Encoder, MavMessage};

    use super::root;

    fn plant() -> SocketAddr {
        "127.0.0.1:4560".parse().unwrap()
    }

    fn side(clock: &ManualClock) -> VehicleSide {
        let loaded = ServiceConfig::load(&root().join("config/bluerov2.toml")).unwrap();
        vehicle_side_for(&loaded, clock.now()).unwrap()
    }

    fn attitude(ms: u32, yaw: f32) -> MavMessage {
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: ms,
            yaw,
            ..Default::default()
        })
    }

    fn position(ms: u32, north: f32) -> MavMessage {
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms: ms,
            x: north,
            y: 12.0,
            ..Default::default()
        })
    }

    fn send(side: &mut VehicleSide, clock: &ManualClock, messages: &[MavMessage]) {
        let mut encoder = Encoder::new(1, 200);
        let mut bytes = Vec::new();
        for message in messages {
            encoder.encode(message, &mut bytes);
        }
        let handled = side.handle_datagram(&bytes, plant(), clock.now());
        assert!(
            !handled.reply,
            "streams are not answered message by message"
        );
    }

    /// ODOMETRY at rest at (0, 12) m, heading north, in the frames the filter fuses.
    fn odometry(ms: u32) -> MavMessage {
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: u64::from(ms) * 1000,
            y: 12.0,
            q: [1.0, 0.0, 0.0, 0.0],
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            ..Default::default()
        })
    }

    /// A plant that sends nothing but ODOMETRY (no tick, no AUV_STATE): the link's table routes
    /// it to the filter and control runs on the timer, as for ATTITUDE + LOCAL_POSITION_NED.
    #[test]
    fn odometry_alone_reaches_the_filter_and_control_runs_on_the_timer() {
        let clock = ManualClock::new();
        let mut side = side(&clock);
        side.set_mode(auvpilot::service::vehicle_side::Mode::Hold);
        for n in 0..30u32 {
            let ms = n * 100;
            clock.set(auvpilot_core::clock::MonoTime::from_duration(
                Duration::from_millis(u64::from(ms) + 100),
            ));
            send(&mut side, &clock, &[odometry(ms)]);
            let until = clock.now().since_origin() + Duration::from_millis(99);
            run_until(&mut side, &clock, until);
        }
        let counters = side.counters();
        assert_eq!(counters.nav_messages, 30, "{counters}");
        assert_eq!((counters.ignored, counters.states), (0, 0), "{counters}");
        assert!(!side.failsafe_active());
        let instant = side.last_instant().unwrap();
        assert!(
            instant.stepped && instant.time_usec > 2_800_000,
            "{instant:?}"
        );
    }

    /// Polls until `until` (plant time = service time here), collecting every command sent.
    fn run_until(side: &mut VehicleSide, clock: &ManualClock, until: Duration) -> Vec<[f32; 16]> {
        let mut commands = Vec::new();
        while clock.now().since_origin() < until {
            let next = side.next_deadline().since_origin().min(until);
            clock.set(auvpilot_core::clock::MonoTime::from_duration(
                next.max(clock.now().since_origin() + Duration::from_micros(100)),
            ));
            if side.poll(clock.now()).reply {
                for (_, message) in decode_datagram(side.reply(), None).frames {
                    if let MavMessage::HIL_ACTUATOR_CONTROLS(data) = message {
                        commands.push(data.controls);
                    }
                }
            }
        }
        commands
    }

    #[test]
    fn control_runs_at_its_own_rate_and_bad_input_per_stream_never_makes_a_nan_force() {
        let clock = ManualClock::new();
        let mut side = side(&clock);
        // Armed, holding the pose it starts at (the fake plant here does not move).
        side.set_mode(auvpilot::service::vehicle_side::Mode::Hold);
        let mut events = Vec::new();
        // 3 s of ATTITUDE at 10 Hz and LOCAL_POSITION_NED at 3 Hz with the usual defects: a
        // NaN on each stream, a duplicate, a burst of reordered samples, a stamp from the past.
        for n in 0..30u32 {
            let ms = n * 100;
            clock.set(auvpilot_core::clock::MonoTime::from_duration(
                Duration::from_millis(u64::from(ms) + 100),
            ));
            let mut messages = vec![attitude(ms, 0.0)];
            if n % 3 == 0 {
                messages.push(position(ms + 50, 0.0));
            }
            match n {
                10 => messages.push(attitude(ms + 10, f32::NAN)),
                11 => messages.push(position(ms + 20, f32::NAN)),
                12 => messages.push(attitude(ms, 0.0)),
                13 => messages.extend([attitude(ms + 60, 0.0), attitude(ms + 30, 0.0)]),
                14 => messages.push(attitude(ms.saturating_sub(5000), 0.0)),
                _ => {}
            }
            send(&mut side, &clock, &messages);
            let until = clock.now().since_origin() + Duration::from_millis(99);
            for controls in run_until(&mut side, &clock, until) {
                assert!(controls.iter().all(|c| c.is_finite()), "{controls:?}");
            }
            events.extend(side.take_events());
        }
        let nav = side.navigation().unwrap().navigator.counters();
        assert_eq!(nav.nonfinite, 2, "{nav:?}");
        assert!(nav.filter.duplicate >= 1, "{nav:?}");
        assert!(nav.filter.out_of_sequence >= 1, "{nav:?}");
        assert!(!side.failsafe_active());
        // Control ran at 50 Hz of the plant's time, not once per message.
        let steps = side.latest_step().map(|s| s.sample.time_usec).unwrap();
        assert!(steps > 2_800_000, "{steps}");
        // Flown on the estimate `lead_s` ahead, the step's setpoint answers the instant itself,
        // in the record as on the wire.
        let (instant, step) = (side.last_instant().unwrap(), side.latest_step().unwrap());
        assert!(instant.stepped);
        assert!(step.sample.time_usec > instant.time_usec, "{step:?}");
        assert_eq!(step.output.setpoint.time_usec, instant.time_usec);
        // The heading stream stops (position goes on): failsafe within the heading timeout,
        // thrusters to zero, and a message that says so.
        for n in 30..40u32 {
            let ms = n * 100;
            clock.set(auvpilot_core::clock::MonoTime::from_duration(
                Duration::from_millis(u64::from(ms) + 100),
            ));
            if n % 3 == 0 {
                send(&mut side, &clock, &[position(ms + 50, 0.0)]);
            }
            let until = clock.now().since_origin() + Duration::from_millis(99);
            let commands = run_until(&mut side, &clock, until);
            if n >= 36 {
                assert!(commands.iter().all(|c| c.iter().all(|v| *v == 0.0)));
            }
            events.extend(side.take_events());
        }
        assert!(side.failsafe_active());
        let text: Vec<String> = events.iter().map(ToString::to_string).collect();
        assert!(
            events.iter().any(|e| matches!(
                e,
                VehicleEvent::Navigation { failsafe: true, message, .. } if message.contains("heading stale")
            )),
            "{text:?}"
        );
    }
}

#[test]
fn environment_noise_is_the_old_spelling_of_sensors_state() {
    let old = sitl_json(
        "missions/bluerov2_circle.toml",
        &[
            "--set",
            "environment.noise.position_m=0.01",
            "--set",
            "environment.noise.sample_loss_rate=0.1",
        ],
    );
    let new = sitl_json(
        "missions/bluerov2_circle.toml",
        &[
            "--set",
            "sensors.state.position_m=0.01",
            "--set",
            "sensors.state.sample_loss_rate=0.1",
        ],
    );
    assert_eq!(old["metrics"], new["metrics"]);
    assert_ne!(
        old["metrics"],
        sitl_json("missions/bluerov2_circle.toml", &[])["metrics"]
    );
}
