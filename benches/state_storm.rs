//! State-to-setpoint latency over a real 50 Hz link, without and with a storm of durable state
//! writes beside it.
//!
//! The real `auvpilot serve` (the paper scenario, armed in HOLD, its state directory in a
//! temporary directory on TMPDIR's file system), this bench playing the plant over UDP: an
//! AUV_STATE every 20 ms, and the time until its HIL_ACTUATOR_CONTROLS comes back, measured at
//! the plant (so that a state waiting in the socket while the service's loop is busy counts).
//! The storm: 50 PARAM_SET/s from one ground station (each to the value the parameter has, so
//! the flight is not disturbed; each is a durable record write before its PARAM_VALUE) and
//! back-to-back 100-item mission uploads from another (each a durable write before its
//! MISSION_ACK), in a process of its own at the lowest priority. Prints p50 / p99 / max for
//! both runs and how many writes were acknowledged, with the service's loop at the normal
//! priority and then with `serve --realtime-priority 40` (SCHED_FIFO; needs root or
//! CAP_SYS_NICE), as an autopilot's loop runs on a companion computer.
//!
//! It also prints the service's resident memory after the warm-up and its growth by the end:
//! run long, it is the soak of the state path (a day: `STATE_STORM_SECONDS=86400`).
//!
//!     cargo bench --bench state_storm
//!     STATE_STORM_SECONDS=60 AUVPILOT_BIN=/path/to/auvpilot cargo bench --bench state_storm

use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

mod support;

use auvpilot_dialect::auvpilot::*;
use auvpilot_dialect::codec::{decode_datagram, Encoder, MavMessage};
use support::{binary, free_port, param_id, percentile, rss_kib, terminate, GroundLink};

/// The parameter of the storm: the sliding-mode law does not use the PID's gain.
const STORM_PARAM: &str = "CTL_PID_KD";
const PERIOD: Duration = Duration::from_millis(20);
const WARM_UP: Duration = Duration::from_secs(2);

/// The SCHED_FIFO priority of the runs with `serve --realtime-priority`.
const LOOP_PRIORITY: &str = "40";

/// `serve` with its plant at `plant`, its GCS link on `gcs_port` and its loop at `priority`
/// (`None`: the normal one); the vehicle link's address.
fn serve(
    dir: &std::path::Path,
    plant: SocketAddr,
    gcs_port: u16,
    priority: Option<&str>,
) -> (Child, SocketAddr) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = dir.join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "scenario = {:?}\n[vehicle_link]\nplant = \"{plant}\"\nbind = \"127.0.0.1:0\"\n\
             state_timeout_s = 60.0\nstatus_interval_s = 0.0\n[start]\narmed = true\n\
             mode = \"hold\"\n[gcs]\nlisten = \"127.0.0.1:{gcs_port}\"\n",
            root.join("missions/paper_circle.toml")
                .display()
                .to_string()
        ),
    )
    .expect("write the config");
    let state = dir.join("state");
    let mut child = Command::new(binary())
        .args(["serve", "--config", config.to_str().unwrap()])
        .args(["--state-dir", state.to_str().unwrap()])
        .args(
            priority
                .map(|p| ["--realtime-priority", p])
                .into_iter()
                .flatten(),
        )
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("auvpilot serve starts");
    let stdout = BufReader::new(child.stdout.take().unwrap());
    for line in stdout.lines() {
        let line = line.expect("serve's stdout");
        if let Some(rest) = line.strip_prefix("vehicle link listening on ") {
            let address = rest.split(',').next().unwrap().parse().unwrap();
            return (child, address);
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    panic!("serve said nowhere where it listens");
}

/// The plant: one state per period for `duration`; the latencies (us) after the warm-up, and
/// the service's resident memory (KiB) at the end of the warm-up.
fn plant(socket: &UdpSocket, service: SocketAddr, duration: Duration, pid: u32) -> (Vec<f64>, u64) {
    let mut rss_after_warm_up = 0;
    socket
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut encoder = Encoder::new(1, 200);
    let mut buffer = [0u8; 2048];
    let mut latencies = Vec::new();
    let started = Instant::now();
    let mut next = started;
    for k in 1u64.. {
        let now = Instant::now();
        if now.duration_since(started) > duration {
            break;
        }
        if next > now {
            std::thread::sleep(next - now);
        }
        next += PERIOD;
        let time_usec = k * 20_000;
        let state = MavMessage::AUV_STATE(AUV_STATE_DATA {
            time_usec,
            ..Default::default()
        });
        let sent = Instant::now();
        socket
            .send_to(&encoder.encode_to_vec(&state), service)
            .unwrap();
        while let Ok((len, _)) = socket.recv_from(&mut buffer) {
            let answered = decode_datagram(&buffer[..len], None).frames.iter().any(
                |(_, m)| matches!(m, MavMessage::HIL_ACTUATOR_CONTROLS(c) if c.time_usec == time_usec),
            );
            if answered {
                if sent.duration_since(started) > WARM_UP {
                    latencies.push(sent.elapsed().as_secs_f64() * 1e6);
                    if rss_after_warm_up == 0 {
                        rss_after_warm_up = rss_kib(pid);
                    }
                }
                break;
            }
        }
    }
    (latencies, rss_after_warm_up)
}

/// 50 PARAM_SET/s, each to the value the parameter has, until `stop`; counts PARAM_VALUEs.
fn param_storm(gcs: SocketAddr, stop: &AtomicBool, acked: &AtomicU64) {
    let mut ground = GroundLink::from_system(gcs, 201, Duration::from_millis(5));
    ground.hello();
    let mut value = None;
    while value.is_none() && !stop.load(Ordering::SeqCst) {
        ground.send(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: param_id(STORM_PARAM).into(),
        }));
        value = ground.receive().into_iter().find_map(|m| match m {
            MavMessage::PARAM_VALUE(v) if <[u8; 16]>::from(v.param_id) == param_id(STORM_PARAM) => {
                Some(v.param_value)
            }
            _ => None,
        });
    }
    let mut next = Instant::now();
    while !stop.load(Ordering::SeqCst) {
        ground.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value.unwrap_or_default(),
            target_system: 1,
            target_component: 1,
            param_id: param_id(STORM_PARAM).into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
        next += PERIOD;
        while Instant::now() < next {
            let answers = ground.receive();
            let values = answers
                .iter()
                .filter(|m| matches!(m, MavMessage::PARAM_VALUE(_)))
                .count();
            acked.fetch_add(values as u64, Ordering::SeqCst);
        }
    }
}

/// Item `seq` of a 100-item mission of version `version` (waypoints in the local frame).
fn item(seq: u16, version: i32) -> MISSION_ITEM_INT_DATA {
    support::waypoint(seq, 10 * i32::from(seq), version)
}

/// 100-item uploads back to back until `stop`; counts the accepted ones.
fn upload_storm(gcs: SocketAddr, stop: &AtomicBool, acked: &AtomicU64) {
    let mut ground = GroundLink::from_system(gcs, 202, Duration::from_millis(5));
    ground.hello();
    for version in 1.. {
        if stop.load(Ordering::SeqCst) {
            return;
        }
        ground.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: 100,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            opaque_id: 0,
        }));
        let deadline = Instant::now() + Duration::from_secs(2);
        'upload: while Instant::now() < deadline && !stop.load(Ordering::SeqCst) {
            for msg in ground.receive() {
                match msg {
                    MavMessage::MISSION_REQUEST_INT(r) => {
                        ground.send(MavMessage::MISSION_ITEM_INT(item(r.seq, version)))
                    }
                    MavMessage::MISSION_ACK(a) => {
                        if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED {
                            acked.fetch_add(1, Ordering::SeqCst);
                        }
                        break 'upload;
                    }
                    _ => {}
                }
            }
        }
    }
}

/// The plant stands in for hardware, which answers on time whatever the computer's load: its
/// thread runs above the service's loop (SCHED_FIFO 50), so that what the bench measures is the
/// service's delay, not the plant's wait for a core. Without the right to, it says so once.
fn plant_priority() {
    if let Err(error) = auvpilot::runtime::realtime_priority(50) {
        static SAID: std::sync::Once = std::sync::Once::new();
        SAID.call_once(|| println!("plant at the normal priority: {error}"));
    }
}

/// One run; prints its line.
fn run(storm: bool, priority: Option<&str>, duration: Duration) {
    let dir = tempfile::tempdir().expect("tempdir");
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    let gcs_port = free_port();
    let (child, service) = serve(dir.path(), socket.local_addr().unwrap(), gcs_port, priority);
    let gcs: SocketAddr = format!("127.0.0.1:{gcs_port}").parse().unwrap();
    let storm_child = storm.then(|| storm_process(gcs));
    let pid = child.id();
    let (mut latencies, rss_start_kib) = std::thread::scope(|scope| {
        scope
            .spawn(|| {
                plant_priority();
                plant(&socket, service, duration, pid)
            })
            .join()
            .expect("the plant thread")
    });
    let rss_end_kib = rss_kib(pid);
    let (params, uploads) = storm_child.map_or((0, 0), end_storm);
    terminate(child);
    latencies.sort_by(f64::total_cmp);
    assert!(!latencies.is_empty(), "the service never answered");
    println!(
        "{}, {}: {} states at 50 Hz, state-to-setpoint p50 {:.0} us, p99 {:.0} us, max {:.0} us \
         ({} PARAM_VALUE answers to PARAM_SET, {} 100-item uploads acknowledged); \
         resident memory {} KiB after the warm-up, {:+} KiB at the end",
        match priority {
            Some(_) => "loop at SCHED_FIFO",
            None => "loop at normal   ",
        },
        if storm {
            "with the storm   "
        } else {
            "without the storm"
        },
        latencies.len(),
        percentile(&latencies, 0.5),
        percentile(&latencies, 0.99),
        latencies[latencies.len() - 1],
        params,
        uploads,
        rss_start_kib,
        rss_end_kib as i64 - rss_start_kib as i64,
    );
}

/// The storm in a process of its own at the lowest priority (`nice -n 19`): it stands in for
/// ground stations, which run on other computers, and must load the GCS link and the disk
/// without taking the CPU the service has to itself on a vehicle (as benches/gcs_latency.py).
fn storm_process(gcs: SocketAddr) -> Child {
    let me = std::env::current_exe().expect("the bench's own path");
    Command::new("nice")
        .args(["-n", "19"])
        .arg(me)
        .args(["--storm-only", &gcs.to_string()])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("nice starts the storm")
}

/// Ends the storm (its stdin closes) and reads what it counted.
fn end_storm(mut child: Child) -> (u64, u64) {
    drop(child.stdin.take());
    let output = child.wait_with_output().expect("the storm ends");
    let text = String::from_utf8_lossy(&output.stdout);
    let mut counts = text.split_whitespace().map(|n| n.parse().unwrap_or(0));
    (counts.next().unwrap_or(0), counts.next().unwrap_or(0))
}

/// `--storm-only ADDR`: the storm against the GCS link at ADDR until stdin closes; prints the
/// PARAM_VALUE and upload acknowledgement counts.
fn storm_only(gcs: SocketAddr) {
    let stop = Arc::new(AtomicBool::new(false));
    let counts = Arc::new([AtomicU64::new(0), AtomicU64::new(0)]);
    let storms: Vec<_> = (0..2)
        .map(|which| {
            let (stop, counts) = (stop.clone(), counts.clone());
            std::thread::spawn(move || match which {
                0 => param_storm(gcs, &stop, &counts[0]),
                _ => upload_storm(gcs, &stop, &counts[1]),
            })
        })
        .collect();
    let _ = std::io::Read::read_to_end(&mut std::io::stdin(), &mut Vec::new());
    stop.store(true, Ordering::SeqCst);
    for thread in storms {
        thread.join().unwrap();
    }
    println!(
        "{} {}",
        counts[0].load(Ordering::SeqCst),
        counts[1].load(Ordering::SeqCst)
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(at) = args.iter().position(|a| a == "--storm-only") {
        storm_only(args[at + 1].parse().expect("--storm-only ADDR"));
        return;
    }
    let seconds: f64 = std::env::var("STATE_STORM_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30.0);
    let duration = Duration::from_secs_f64(seconds);
    println!("{} for {seconds} s per run", binary());
    for priority in [None, Some(LOOP_PRIORITY)] {
        run(false, priority, duration);
        run(true, priority, duration);
    }
}
