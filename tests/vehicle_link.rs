//! The vehicle link end to end: the real `auvpilot` binary (`sitl --transport udp`, `sim`,
//! `serve`) over real UDP sockets on ephemeral loopback ports. Every process a test starts is
//! killed by its guard when the test ends, pass or fail.

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::Output;
use std::time::{Duration, Instant};

mod common;

use common::child::Child;
use common::{auvpilot, free_port};

use auvpilot_dialect::auvpilot::{
    MavModeFlag, ATTITUDE_DATA, AUV_STATE_DATA, HEARTBEAT_DATA, HIL_ACTUATOR_CONTROLS_DATA,
    LOCAL_POSITION_NED_DATA,
};
use auvpilot_dialect::codec::{decode_datagram, Encoder, MavMessage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The paper scenario with its vehicle path made absolute and `edits` applied to its text.
fn paper_scenario(dir: &Path, name: &str, edits: &[(&str, &str)]) -> PathBuf {
    let mut text = common::paper_text();
    for (from, to) in edits {
        assert!(text.contains(from), "scenario lacks {from:?}");
        text = text.replace(from, to);
    }
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn socket() -> UdpSocket {
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    socket
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    socket
}

fn frames(encoder: &mut Encoder, messages: &[MavMessage]) -> Vec<u8> {
    let mut out = Vec::new();
    for msg in messages {
        encoder.encode(msg, &mut out);
    }
    out
}

/// Every message in the datagrams waiting on `socket`, without blocking for long.
fn drain(socket: &UdpSocket) -> Vec<(SocketAddr, MavMessage)> {
    socket.set_nonblocking(true).unwrap();
    let mut buffer = [0u8; 2048];
    let mut messages = Vec::new();
    while let Ok((len, from)) = socket.recv_from(&mut buffer) {
        for (_, msg) in decode_datagram(&buffer[..len], None).frames {
            messages.push((from, msg));
        }
    }
    socket.set_nonblocking(false).unwrap();
    messages
}

/// Waits for a message matching `pick` on `socket`.
fn expect<T>(
    socket: &UdpSocket,
    timeout: Duration,
    mut pick: impl FnMut(SocketAddr, &MavMessage) -> Option<T>,
) -> Option<T> {
    let deadline = Instant::now() + timeout;
    let mut buffer = [0u8; 2048];
    while Instant::now() < deadline {
        if let Ok((len, from)) = socket.recv_from(&mut buffer) {
            for (_, msg) in decode_datagram(&buffer[..len], None).frames {
                if let Some(found) = pick(from, &msg) {
                    return Some(found);
                }
            }
        }
    }
    None
}

fn run_sitl(scenario: &Path, extra: &[&str]) -> (serde_json::Value, Output) {
    let output = auvpilot()
        .arg("sitl")
        .arg(scenario)
        .args(["--json"])
        .args(extra)
        .env("NO_COLOR", "1")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "sitl {extra:?} failed: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    let report = serde_json::from_slice(&output.stdout).unwrap();
    (report, output)
}

/// Everything in the report but what depends on the transport and the wall clock.
fn without_timing(mut report: serde_json::Value) -> serde_json::Value {
    let object = report.as_object_mut().unwrap();
    for key in ["transport", "wall_time_s", "realtime_factor"] {
        object.remove(key);
    }
    report
}

#[test]
fn udp_lockstep_metrics_are_bit_identical_to_inproc_on_the_paper_scenario() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = paper_scenario(dir.path(), "paper.toml", &[]);
    let inproc_dir = dir.path().join("inproc");
    let udp_dir = dir.path().join("udp");
    let inproc_out = inproc_dir.to_str().unwrap();
    let udp_out = udp_dir.to_str().unwrap();
    let (inproc, _) = run_sitl(&scenario, &["--out", inproc_out, "--no-figures"]);
    let (udp, output) = run_sitl(
        &scenario,
        &["--transport", "udp", "--out", udp_out, "--no-figures"],
    );
    assert_eq!(inproc["transport"], "inproc");
    assert_eq!(udp["transport"], "udp");
    assert_eq!(udp["steps"], 600_000);
    // serde_json keeps every f64 bit (float_roundtrip): equal text is equal bits.
    assert_eq!(
        serde_json::to_string(&inproc["metrics"]).unwrap(),
        serde_json::to_string(&udp["metrics"]).unwrap()
    );
    assert_eq!(without_timing(inproc), without_timing(udp));
    let inproc_trace = std::fs::read(inproc_dir.join("trace.csv")).unwrap();
    let udp_trace = std::fs::read(udp_dir.join("trace.csv")).unwrap();
    assert!(inproc_trace == udp_trace, "trace.csv differs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("600000 control steps"), "{stderr}");
    assert!(stderr.contains("state-to-setpoint latency"), "{stderr}");
}

#[test]
fn udp_lockstep_is_bit_identical_with_noise_and_lost_samples() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = paper_scenario(
        dir.path(),
        "noisy.toml",
        &[
            ("duration_s = 600.0", "duration_s = 40.0"),
            ("quiet_window_s = [100.0, 200.0]", "quiet_window_s = [10.0, 20.0]"),
            (
                "[environment]\nseed = 1\n",
                "[environment]\nseed = 7\n\n[environment.noise]\nposition_m = 0.01\nheading_rad = 0.001\nvelocity_m_s = 0.01\nyaw_rate_rad_s = 0.001\nsample_loss_rate = 0.05\n",
            ),
            ("start_s = 200.0", "start_s = 5.0"),
        ],
    );
    let (inproc, _) = run_sitl(&scenario, &[]);
    let (udp, output) = run_sitl(&scenario, &["--transport", "udp"]);
    assert_eq!(without_timing(inproc), without_timing(udp));
    let stderr = String::from_utf8_lossy(&output.stderr);
    let lost: u64 = stderr
        .split("samples_lost=")
        .nth(1)
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no samples_lost in {stderr}"));
    assert!(
        lost > 1000,
        "expected ~5% of 40000 samples lost, got {lost}"
    );
}

#[test]
fn realtime_at_speedup_10_tracks_the_circle() {
    let dir = tempfile::tempdir().unwrap();
    // 50 s of simulation: 5 s of wall clock at 10x; the metrics count from 20 s, after the
    // transient from 10 m outside the circle.
    let scenario = paper_scenario(
        dir.path(),
        "realtime.toml",
        &[
            ("duration_s = 600.0", "duration_s = 50.0"),
            ("metric_start_s = 30.0", "metric_start_s = 20.0"),
            (
                "quiet_window_s = [100.0, 200.0]",
                "quiet_window_s = [20.0, 50.0]",
            ),
        ],
    );
    let started = Instant::now();
    let (report, output) = run_sitl(&scenario, &["--realtime", "--speedup", "10"]);
    let wall = started.elapsed().as_secs_f64();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(report["transport"], "udp-realtime");
    assert!(
        (4.8..9.0).contains(&wall),
        "a 50 s run at 10x took {wall} s of wall clock"
    );
    let wall_time = report["wall_time_s"].as_f64().unwrap();
    assert!((4.8..9.0).contains(&wall_time), "{wall_time}");
    let max_x = report["metrics"]["x"]["max"].as_f64().unwrap();
    let max_y = report["metrics"]["y"]["max"].as_f64().unwrap();
    assert!(
        max_x < 0.5 && max_y < 0.5,
        "max |e_x| = {max_x}, max |e_y| = {max_y}; {stderr}"
    );
    assert!(stderr.contains("control steps"), "{stderr}");
}

/// The status line's `t=` and errors.
fn status_of(line: &str) -> Option<(f64, f64, f64)> {
    let status = line.split("status: ").nth(1)?;
    let field = |name: &str| -> Option<f64> {
        status
            .split_whitespace()
            .find_map(|part| part.strip_prefix(name))?
            .parse()
            .ok()
    };
    Some((field("t=")?, field("e_x=")?, field("e_y=")?))
}

fn tracking(line: &str) -> bool {
    matches!(status_of(line), Some((t, e_x, e_y)) if t > 1.0 && e_x.abs() < 0.5 && e_y.abs() < 0.5)
}

#[test]
fn killing_the_simulator_trips_the_failsafe_and_a_restart_resumes_tracking() {
    let dir = tempfile::tempdir().unwrap();
    // Start on the circle, at speed: tracking from the first second.
    let scenario = paper_scenario(
        dir.path(),
        "on_circle.toml",
        &[
            ("eta = [0.0, 110.0, 0.0]", "eta = [0.0, 100.0, 0.0]"),
            ("nu = [0.0, 0.0, 0.0]", "nu = [1.0, 0.0, 0.0]"),
        ],
    );
    let port = free_port();
    let plant = format!("127.0.0.1:{port}");
    let timeout_s = 0.3;
    let config = dir.path().join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "scenario = {:?}\n[vehicle_link]\nplant = \"{plant}\"\nstate_timeout_s = {timeout_s}\nstatus_interval_s = 0.2\n",
            scenario.display().to_string()
        ),
    )
    .unwrap();
    let sim_args = [
        "sim",
        "--vehicle",
        scenario.to_str().unwrap(),
        "--listen",
        &plant,
        "--realtime",
        "--speedup",
        "2",
    ];
    let mut sim = Child::spawn(&sim_args);
    assert_eq!(sim.bound_address().port(), port);
    let mut serve = Child::spawn(&["serve", "--config", config.to_str().unwrap()]);
    serve.bound_address();
    let start = Instant::now();
    serve
        .wait_line(start, Duration::from_secs(20), tracking)
        .unwrap_or_else(|| panic!("not tracking; serve stderr:\n{}", serve.stderr()));

    sim.kill();
    let killed_at = Instant::now();
    let (seen_at, line) = serve
        .wait_line(killed_at, Duration::from_secs(5), |line| {
            line.contains("failsafe: no state for")
        })
        .unwrap_or_else(|| panic!("no failsafe; serve stderr:\n{}", serve.stderr()));
    let delay = seen_at.duration_since(killed_at).as_secs_f64();
    assert!(
        delay < 2.0 * timeout_s,
        "failsafe after {delay} s (timeout {timeout_s} s): {line}"
    );
    // In failsafe, no tracking is reported as good.
    let failsafe_status = serve
        .wait_line(seen_at, Duration::from_secs(2), |line| {
            line.contains("status:")
        })
        .unwrap();
    assert!(
        failsafe_status.1.contains("failsafe=true"),
        "{failsafe_status:?}"
    );

    // Same port, a fresh plant whose clock starts at zero again.
    let sim = Child::spawn(&sim_args);
    assert_eq!(sim.bound_address().port(), port);
    let restarted_at = Instant::now();
    let (cleared_at, _) = serve
        .wait_line(restarted_at, Duration::from_secs(10), |line| {
            line.contains("failsafe cleared")
        })
        .unwrap_or_else(|| panic!("failsafe not cleared; serve stderr:\n{}", serve.stderr()));
    serve
        .wait_line(cleared_at, Duration::from_secs(20), |line| {
            tracking(line) && line.contains("failsafe=false")
        })
        .unwrap_or_else(|| panic!("not tracking again; serve stderr:\n{}", serve.stderr()));
    drop(sim);
    serve.stop_with("TERM");
    assert!(
        serve.stderr().contains("vehicle link stats"),
        "{}",
        serve.stderr()
    );
}

fn setpoint_frame(encoder: &mut Encoder, time_usec: u64, first: f32) -> Vec<u8> {
    let mut controls = [0.0f32; 16];
    controls[0] = first;
    controls[1] = -first;
    frames(
        encoder,
        &[MavMessage::HIL_ACTUATOR_CONTROLS(
            HIL_ACTUATOR_CONTROLS_DATA {
                time_usec,
                controls,
                mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
                ..Default::default()
            },
        )],
    )
}

fn heartbeat_frame(encoder: &mut Encoder) -> Vec<u8> {
    frames(
        encoder,
        &[MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            ..Default::default()
        })],
    )
}

/// Random junk made from `valid`: random bytes, a truncation, or 1-3 distinct flipped bits
/// (which the frame CRC always catches).
fn mangle(rng: &mut ChaCha8Rng, valid: &[u8]) -> Vec<u8> {
    match rng.gen_range(0..3) {
        0 => {
            let len = rng.gen_range(0..300);
            (0..len).map(|_| rng.gen()).collect()
        }
        1 => valid[..rng.gen_range(0..valid.len())].to_vec(),
        _ => {
            // Distinct bits: flipping one bit twice would give the valid frame back.
            let mut flipped = valid.to_vec();
            let count = rng.gen_range(1..=3);
            for bit in rand::seq::index::sample(rng, flipped.len() * 8, count) {
                flipped[bit / 8] ^= 1 << (bit % 8);
            }
            flipped
        }
    }
}

/// The counter `name=N` in `line`.
fn counter(line: &str, name: &str) -> u64 {
    line.split_whitespace()
        .find_map(|part| part.strip_prefix(&format!("{name}=")))
        .and_then(|value| value.trim_end_matches(';').parse().ok())
        .unwrap_or_else(|| panic!("no {name} in {line}"))
}

fn nan_state(encoder: &mut Encoder, time_usec: u64, which: usize) -> Vec<u8> {
    let mut state = AUV_STATE_DATA {
        time_usec,
        x: 0.0,
        y: 100.0,
        yaw: 0.0,
        vx: 1.0,
        vy: 0.0,
        yawspeed: 0.0,
    };
    match which % 6 {
        0 => state.x = f64::NAN,
        1 => state.y = f64::INFINITY,
        2 => state.yaw = f64::NAN,
        3 => state.vx = f64::NEG_INFINITY,
        4 => state.vy = f64::NAN,
        _ => state.yawspeed = f64::NAN,
    }
    frames(encoder, &[MavMessage::AUV_STATE(state)])
}

fn nan_pair(encoder: &mut Encoder, time_boot_ms: u32) -> Vec<u8> {
    frames(
        encoder,
        &[
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms,
                yaw: 0.1,
                ..Default::default()
            }),
            MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms,
                x: f32::NAN,
                y: 100.0,
                vx: 1.0,
                ..Default::default()
            }),
        ],
    )
}

const FUZZ_TIME: Duration = Duration::from_secs(3);

#[test]
fn sim_endpoint_survives_fuzz_and_junk_never_moves_the_plant() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = paper_scenario(dir.path(), "paper.toml", &[]);
    let mut sim = Child::spawn(&[
        "sim",
        "--vehicle",
        scenario.to_str().unwrap(),
        "--listen",
        "127.0.0.1:0",
    ]);
    let plant = sim.bound_address();
    let peer = socket();
    let stranger = socket();
    let mut encoder = Encoder::new(1, 1);
    peer.send_to(&heartbeat_frame(&mut encoder), plant).unwrap();
    let first = expect(&peer, Duration::from_secs(5), |_, msg| match msg {
        MavMessage::AUV_STATE(state) => Some(state.time_usec),
        _ => None,
    });
    assert_eq!(first, Some(0));

    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let valid = setpoint_frame(&mut encoder, 0, 0.5);
    let started = Instant::now();
    let mut sent = 0u64;
    let mut states_seen = 0u64;
    while started.elapsed() < FUZZ_TIME {
        let junk = match sent % 6 {
            0 | 1 => mangle(&mut rng, &valid),
            2 => setpoint_frame(&mut encoder, 0, f32::NAN),
            3 => setpoint_frame(&mut encoder, 0, 1.5),
            4 => setpoint_frame(&mut encoder, rng.gen_range(1..10) * 1000, 0.5),
            _ => nan_state(&mut encoder, 1000, sent as usize),
        };
        peer.send_to(&junk, plant).unwrap();
        // A valid setpoint for the current state, but from a stranger.
        if sent.is_multiple_of(10) {
            stranger
                .send_to(&setpoint_frame(&mut encoder, 0, 0.5), plant)
                .unwrap();
            stranger.send_to(&mangle(&mut rng, &valid), plant).unwrap();
        }
        sent += 1;
        if sent.is_multiple_of(50) {
            for (_, msg) in drain(&peer) {
                if let MavMessage::AUV_STATE(state) = msg {
                    assert_eq!(state.time_usec, 0, "the plant moved on junk");
                    states_seen += 1;
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    assert!(sent > 1000, "only {sent} datagrams sent");
    // The lockstep plant kept re-sending its state at t = 0.
    assert!(states_seen > 10, "{states_seen}");
    assert!(drain(&stranger)
        .iter()
        .all(|(_, msg)| !matches!(msg, MavMessage::AUV_STATE(_))));
    // Still alive, still at t = 0: the real setpoint moves it one step. Sent again until the
    // step shows: behind the flood the plant's receive buffer may still be full, and the
    // kernel drops what does not fit (a copy that arrives after the step is stale, not a step).
    let mut next = None;
    for _ in 0..25 {
        peer.send_to(&valid, plant).unwrap();
        next = expect(&peer, Duration::from_millis(200), |_, msg| match msg {
            MavMessage::AUV_STATE(state) if state.time_usec > 0 => Some(state.time_usec),
            _ => None,
        });
        if next.is_some() {
            break;
        }
    }
    assert_eq!(next, Some(1000));

    sim.stop_with("INT");
    let stats = &sim.last_line_with("sim stats:");
    assert_eq!(counter(stats, "steps"), 1, "{stats}");
    assert_eq!(counter(stats, "setpoints_applied"), 1, "{stats}");
    for name in [
        "garbled",
        "wrong_source",
        "stale_setpoints",
        "nonfinite_setpoints",
        "out_of_range_setpoints",
        "state_resends",
    ] {
        assert!(counter(stats, name) > 0, "{name}: {stats}");
    }
}

fn state_frame(encoder: &mut Encoder, time_usec: u64) -> Vec<u8> {
    frames(
        encoder,
        &[MavMessage::AUV_STATE(AUV_STATE_DATA {
            time_usec,
            x: 0.0,
            y: 100.0,
            yaw: 0.0,
            vx: 1.0,
            vy: 0.0,
            yawspeed: 0.0,
        })],
    )
}

fn setpoint_of(msg: &MavMessage) -> Option<(u64, [f32; 16])> {
    match msg {
        MavMessage::HIL_ACTUATOR_CONTROLS(data) => Some((data.time_usec, data.controls)),
        _ => None,
    }
}

#[test]
fn service_survives_fuzz_and_junk_never_changes_its_state() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = paper_scenario(dir.path(), "paper.toml", &[]);
    // This test plays the plant.
    let plant = socket();
    let plant_address = plant.local_addr().unwrap();
    let config = dir.path().join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "scenario = {:?}\n[vehicle_link]\nplant = \"{plant_address}\"\nstate_timeout_s = 60.0\nstatus_interval_s = 0.0\n",
            scenario.display().to_string()
        ),
    )
    .unwrap();
    let mut serve = Child::spawn(&["serve", "--config", config.to_str().unwrap()]);
    let service = serve.bound_address();
    let hello = expect(&plant, Duration::from_secs(5), |from, msg| {
        matches!(msg, MavMessage::HEARTBEAT(_)).then_some(from)
    });
    assert_eq!(hello, Some(service));

    let mut encoder = Encoder::new(1, 200);
    plant
        .send_to(&state_frame(&mut encoder, 0), service)
        .unwrap();
    plant
        .send_to(&state_frame(&mut encoder, 10_000), service)
        .unwrap();
    let answer = expect(&plant, Duration::from_secs(5), |_, msg| {
        setpoint_of(msg).filter(|(time, _)| *time == 10_000)
    })
    .unwrap();
    assert!(answer.1.iter().any(|c| *c != 0.0));

    let stranger = socket();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let valid = state_frame(&mut encoder, 11_000);
    let started = Instant::now();
    let mut sent = 0u64;
    let mut replies = 0u64;
    while started.elapsed() < FUZZ_TIME {
        let junk = match sent % 7 {
            0 | 1 => mangle(&mut rng, &valid),
            2 => nan_state(&mut encoder, 11_000 + sent, sent as usize),
            3 => nan_pair(&mut encoder, 11 + (sent % 1000) as u32),
            4 => {
                // Out of range: far away, or too fast.
                let mut bytes = state_frame(&mut encoder, 11_000);
                let state = if sent.is_multiple_of(2) {
                    AUV_STATE_DATA {
                        time_usec: 11_000,
                        x: 1e9,
                        ..Default::default()
                    }
                } else {
                    AUV_STATE_DATA {
                        time_usec: 11_000,
                        vx: 500.0,
                        ..Default::default()
                    }
                };
                bytes.clear();
                bytes.extend(frames(&mut encoder, &[MavMessage::AUV_STATE(state)]));
                bytes
            }
            // Older than the last good state; and the last good state again (a duplicate is
            // answered with the setpoint already computed for it).
            5 => state_frame(&mut encoder, 5_000),
            _ => state_frame(&mut encoder, 10_000),
        };
        plant.send_to(&junk, service).unwrap();
        if sent.is_multiple_of(10) {
            stranger
                .send_to(&state_frame(&mut encoder, 20_000), service)
                .unwrap();
            stranger
                .send_to(&mangle(&mut rng, &valid), service)
                .unwrap();
        }
        sent += 1;
        if sent.is_multiple_of(50) {
            for (_, msg) in drain(&plant) {
                if let Some(setpoint) = setpoint_of(&msg) {
                    assert_eq!(setpoint, answer, "a setpoint for junk");
                    replies += 1;
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    assert!(sent > 1000, "only {sent} datagrams sent");
    assert!(replies > 10, "duplicates were answered {replies} times");
    assert!(
        drain(&stranger).is_empty(),
        "the service answered a stranger"
    );
    // The next good state is taken as usual.
    plant.send_to(&valid, service).unwrap();
    let next = expect(&plant, Duration::from_secs(5), |_, msg| {
        setpoint_of(msg).filter(|(time, _)| *time != 10_000)
    });
    assert_eq!(next.map(|(time, _)| time), Some(11_000));

    serve.stop_with("TERM");
    // Thrusters to zero on the way out, stamped with the last good state.
    let last = drain(&plant)
        .into_iter()
        .filter_map(|(_, msg)| setpoint_of(&msg))
        .next_back();
    assert_eq!(last, Some((11_000, [0.0; 16])));
    let stats = &serve.last_line_with("vehicle link stats:");
    let stderr = serve.stderr();
    assert_eq!(counter(stats, "states"), 3, "{stats}");
    for name in [
        "duplicate",
        "out_of_order",
        "nonfinite",
        "out_of_range",
        "wrong_source",
        "garbled",
    ] {
        assert!(counter(stats, name) > 0, "{name}: {stats}");
    }
    assert!(
        stderr.contains("vehicle link refused input"),
        "rejects are logged while they happen: {stderr}"
    );
}

#[test]
fn serve_rejects_a_bad_config_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = paper_scenario(dir.path(), "paper.toml", &[]);
    let config = dir.path().join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "scenario = {:?}\n[vehicle_link]\nstate_timeout_s = 0.0\n",
            scenario.display().to_string()
        ),
    )
    .unwrap();
    let output = auvpilot()
        .args(["serve", "--config", config.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains("vehicle_link.state_timeout_s = 0"),
        "{stderr}"
    );
}

/// SIGINT as SIGTERM (the previous test): the service's last setpoint to the plant is zero
/// thrust, stamped with the last good state, after it had been flying.
#[test]
fn sigint_sends_zero_thrust_to_the_plant_before_exiting() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = paper_scenario(dir.path(), "paper.toml", &[]);
    let plant = socket();
    let config = dir.path().join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "scenario = {:?}\n[vehicle_link]\nplant = \"{}\"\nstate_timeout_s = 60.0\nstatus_interval_s = 0.0\n",
            scenario.display().to_string(),
            plant.local_addr().unwrap()
        ),
    )
    .unwrap();
    let mut serve = Child::spawn(&["serve", "--config", config.to_str().unwrap()]);
    let service = serve.bound_address();
    let mut encoder = Encoder::new(1, 200);
    for time_usec in [0, 10_000, 20_000] {
        plant
            .send_to(&state_frame(&mut encoder, time_usec), service)
            .unwrap();
    }
    let flying = expect(&plant, Duration::from_secs(5), |_, msg| {
        setpoint_of(msg).filter(|(time, _)| *time == 20_000)
    })
    .unwrap();
    assert!(flying.1.iter().any(|c| *c != 0.0), "{flying:?}");
    serve.stop_with("INT");
    let last = drain(&plant)
        .into_iter()
        .filter_map(|(_, msg)| setpoint_of(&msg))
        .next_back();
    assert_eq!(last, Some((20_000, [0.0; 16])));
}
