//! The soak: the real `serve` against the bundled simulator (`sim --lockstep`, the paper
//! vehicle at 1 kHz of plant time: as fast as the two processes answer each other, about 30
//! times real time on a loaded 2-core machine), its state directory in a temporary directory,
//! armed in HOLD, and a ground station that polls a parameter every 50 ms and uploads a
//! 20-item mission every 2 s (each a durable write) for the whole run.
//!
//! What it measures: `serve`'s resident memory once a second (its growth after the warm-up);
//! from `serve`'s status line once a second, the plant time reached and whether the count of
//! states taken still equals the plant's clock (one state per millisecond: a step lost,
//! doubled, or a counter that wrapped shows as drift); the GCS telemetry's `time_boot_ms`
//! never going back; and per window of the run the parameter round trip's p50 / p99 at the
//! ground, the uploads acknowledged and the plant seconds per wall second. The HIL link is
//! lockstep (each AUV_STATE carries its own time): there is no time map to drift on it, the
//! state count against the plant clock is the drift check that applies.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, ChildStderr, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use auvpilot_dialect::auvpilot::*;
use auvpilot_dialect::codec::MavMessage;

use super::{binary, free_port, param_id, percentile, rss_kib, terminate, GroundLink};

/// The parameter the ground station polls.
const POLLED: &str = "CTL_PID_KD";
/// How long the soak runs and at which plant step.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Wall time at most.
    pub wall: Duration,
    /// Not measured at the start.
    pub warm_up: Duration,
    pub windows: usize,
    /// Plant time per state: the paper scenario's 0.001 s, or a real vehicle's 0.02 s (50 Hz:
    /// a simulated day is 4.3 million control steps instead of 86 million).
    pub plant_step_s: f64,
    /// Stop once the plant's clock has reached this (a day: 86 400 s).
    pub plant_s: Option<f64>,
    /// The scenario under missions/ both fly (the vehicle, its controller and its start).
    pub scenario: String,
}

/// One stretch of the run after the warm-up.
#[derive(Debug, Clone)]
pub struct Window {
    pub param_answers: usize,
    pub param_p50_ms: f64,
    pub param_p99_ms: f64,
    pub uploads_accepted: usize,
    /// Plant seconds per wall second.
    pub speedup: f64,
    /// `serve`'s resident memory at the window's end.
    pub rss_kib: u64,
}

#[derive(Debug, Clone)]
pub struct Figures {
    pub windows: Vec<Window>,
    pub rss_after_warm_up_kib: u64,
    /// The largest resident memory after the warm-up, less the one at its end.
    pub rss_growth_kib: i64,
    /// The plant time `serve` last reported.
    pub plant_time_s: f64,
    pub status_lines: usize,
    /// The largest |states taken - (plant time / step + 1)| over the status lines.
    pub state_count_drift: i64,
    /// Telemetry `time_boot_ms` that went back (a wrap, a restart).
    pub time_boot_backwards: u64,
    pub last_time_boot_ms: u32,
    /// `serve`'s "vehicle link stats" line at exit.
    pub link_stats: String,
}

/// What the ground station saw, stamped with when.
#[derive(Default)]
struct Seen {
    param_rtt: Vec<(Instant, f64)>,
    uploads: Vec<Instant>,
    time_boot_backwards: u64,
    last_time_boot_ms: u32,
}

/// What `serve` said: (when, plant time, states) of each status line, and the stats line.
#[derive(Default)]
struct Said {
    status: Vec<(Instant, f64, i64)>,
    link_stats: String,
}

/// Runs the soak of `plan` (the first `warm_up` not measured), split into `windows`.
pub fn run(plan: &Plan) -> Figures {
    let dir = tempfile::tempdir().expect("tempdir");
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let scenario = root.join("missions").join(&plan.scenario);
    let (sim, plant) = start_sim(&scenario, plan.plant_step_s);
    let gcs = SocketAddr::from(([127, 0, 0, 1], free_port()));
    let (mut serve, stderr) = start_serve(dir.path(), &scenario, plant, gcs);
    let said = Arc::new(Mutex::new(Said::default()));
    let reader = {
        let said = said.clone();
        std::thread::spawn(move || read_serve(stderr, &said))
    };
    let stop = Arc::new(AtomicBool::new(false));
    let seen = Arc::new(Mutex::new(Seen::default()));
    let ground = {
        let (stop, seen) = (stop.clone(), seen.clone());
        std::thread::spawn(move || ground_station(gcs, &stop, &seen))
    };
    let started = Instant::now();
    let mut rss = Vec::new();
    while started.elapsed() < plan.wall && !reached(&said, plan.plant_s) {
        std::thread::sleep(Duration::from_secs(1));
        rss.push((Instant::now(), rss_kib(serve.id())));
    }
    stop.store(true, Ordering::SeqCst);
    ground.join().unwrap();
    let _ = serve.stdout.take();
    terminate(serve);
    reader.join().unwrap();
    stop_sim(sim);
    let seen = std::mem::take(&mut *seen.lock().unwrap());
    let said = std::mem::take(&mut *said.lock().unwrap());
    figures(started + plan.warm_up, plan, &rss, &seen, &said)
}

/// Whether `serve` has reported a plant time of at least `plant_s`.
fn reached(said: &Mutex<Said>, plant_s: Option<f64>) -> bool {
    let last = said.lock().unwrap().status.last().map(|status| status.1);
    matches!((last, plant_s), (Some(now), Some(end)) if now >= end)
}

fn figures(
    measured_from: Instant,
    plan: &Plan,
    rss: &[(Instant, u64)],
    seen: &Seen,
    said: &Said,
) -> Figures {
    let windows = plan.windows;
    let after: Vec<_> = rss.iter().filter(|(at, _)| *at >= measured_from).collect();
    assert!(!after.is_empty(), "the run is shorter than its warm-up");
    let rss_after_warm_up_kib = after[0].1;
    let rss_max = after.iter().map(|(_, kib)| *kib).max().unwrap();
    let end = after.last().unwrap().0;
    let span = (end - measured_from) / windows as u32;
    let windows = (0..windows as u32)
        .map(|k| {
            window(
                measured_from + span * k,
                measured_from + span * (k + 1),
                rss,
                seen,
                said,
            )
        })
        .collect();
    let drift = said
        .status
        .iter()
        .map(|(_, t, states)| (states - ((t / plan.plant_step_s).round() as i64 + 1)).abs())
        .max()
        .unwrap_or(i64::MAX);
    Figures {
        windows,
        rss_after_warm_up_kib,
        rss_growth_kib: rss_max as i64 - rss_after_warm_up_kib as i64,
        plant_time_s: said.status.last().map_or(0.0, |s| s.1),
        status_lines: said.status.len(),
        state_count_drift: drift,
        time_boot_backwards: seen.time_boot_backwards,
        last_time_boot_ms: seen.last_time_boot_ms,
        link_stats: said.link_stats.clone(),
    }
}

fn window(from: Instant, to: Instant, rss: &[(Instant, u64)], seen: &Seen, said: &Said) -> Window {
    let within = |at: &Instant| *at >= from && *at < to;
    let mut rtt: Vec<f64> = seen
        .param_rtt
        .iter()
        .filter(|(at, _)| within(at))
        .map(|(_, ms)| *ms)
        .collect();
    rtt.sort_by(f64::total_cmp);
    let status: Vec<_> = said.status.iter().filter(|(at, ..)| within(at)).collect();
    let speedup = match (status.first(), status.last()) {
        (Some(a), Some(b)) if b.0 > a.0 => (b.1 - a.1) / (b.0 - a.0).as_secs_f64(),
        _ => 0.0,
    };
    Window {
        param_answers: rtt.len(),
        param_p50_ms: if rtt.is_empty() {
            f64::NAN
        } else {
            percentile(&rtt, 0.5)
        },
        param_p99_ms: if rtt.is_empty() {
            f64::NAN
        } else {
            percentile(&rtt, 0.99)
        },
        uploads_accepted: seen.uploads.iter().filter(|at| within(at)).count(),
        speedup,
        rss_kib: rss.iter().rfind(|(at, _)| *at < to).map_or(0, |r| r.1),
    }
}

/// `sim --lockstep` on a free port at a step of `plant_step_s`: the process and its address.
fn start_sim(scenario: &std::path::Path, plant_step_s: f64) -> (Child, SocketAddr) {
    let mut sim = Command::new(binary())
        .args(["sim", "--vehicle", scenario.to_str().unwrap()])
        .args(["--listen", "127.0.0.1:0", "--lockstep"])
        .args(["--dt", &plant_step_s.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("auvpilot sim starts");
    let mut line = String::new();
    BufReader::new(sim.stdout.as_mut().unwrap())
        .read_line(&mut line)
        .expect("sim's stdout");
    let address = line
        .trim()
        .strip_prefix("listening on ")
        .and_then(|a| a.parse().ok())
        .unwrap_or_else(|| panic!("sim said {line:?}"));
    (sim, address)
}

/// SIGINT (the simulator's report follows on stdout, unread), then reaps it.
fn stop_sim(mut sim: Child) {
    let _ = Command::new("kill")
        .args(["-INT", &sim.id().to_string()])
        .status();
    drop(sim.stdout.take());
    let _ = sim.wait();
}

fn start_serve(
    dir: &std::path::Path,
    scenario: &std::path::Path,
    plant: SocketAddr,
    gcs: SocketAddr,
) -> (Child, ChildStderr) {
    let config = dir.join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "scenario = {:?}\n[vehicle_link]\nplant = \"{plant}\"\nbind = \"127.0.0.1:0\"\n\
             status_interval_s = 1.0\n[start]\narmed = true\nmode = \"hold\"\n\
             [gcs]\nlisten = \"{gcs}\"\n",
            scenario.display().to_string()
        ),
    )
    .expect("write the config");
    let state = dir.join("state");
    let mut serve = Command::new(binary())
        .args(["serve", "--config", config.to_str().unwrap()])
        .args(["--state-dir", state.to_str().unwrap()])
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("auvpilot serve starts");
    let stderr = serve.stderr.take().unwrap();
    (serve, stderr)
}

/// Collects `serve`'s status lines (`status: t=T ... states=N`) and its stats line.
fn read_serve(stderr: ChildStderr, said: &Mutex<Said>) {
    for line in BufReader::new(stderr).lines() {
        let Ok(line) = line else { break };
        let mut said = said.lock().unwrap();
        if line.contains("vehicle link stats") {
            said.link_stats = line;
        } else if let Some(status) = status_of(&line) {
            said.status.push((Instant::now(), status.0, status.1));
        }
    }
}

/// (plant time, states) of a status line with a state time.
fn status_of(line: &str) -> Option<(f64, i64)> {
    let field = |name: &str| {
        line.split(&format!(" {name}="))
            .nth(1)?
            .split(' ')
            .next()
            .map(str::to_string)
    };
    let time = field("t")?.parse().ok()?;
    let states = field("states")?.parse().ok()?;
    line.contains("status:").then_some((time, states))
}

/// The ground station, until `stop`: hello each second, PARAM_REQUEST_READ every 50 ms (one
/// at a time, its round trip timed), a 20-item upload every 2 s; telemetry's time_boot_ms
/// followed.
fn ground_station(gcs: SocketAddr, stop: &AtomicBool, seen: &Mutex<Seen>) {
    let mut ground = GroundLink::from_system(gcs, 255, Duration::from_millis(5));
    ground.hello();
    let (mut next_hello, mut next_poll, mut next_upload) =
        (Instant::now(), Instant::now(), Instant::now());
    let mut asked: Option<Instant> = None;
    let mut version = 0;
    while !stop.load(Ordering::SeqCst) {
        let now = Instant::now();
        if now >= next_hello {
            ground.hello();
            next_hello = now + Duration::from_secs(1);
        }
        if now >= next_poll && asked.is_none_or(|at| now - at > Duration::from_secs(1)) {
            ground.send(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: 1,
                target_component: 1,
                param_id: param_id(POLLED).into(),
            }));
            asked = Some(now);
            next_poll = now + Duration::from_millis(50);
        }
        if now >= next_upload {
            version += 1;
            ground.send(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: 20,
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
                opaque_id: 0,
            }));
            next_upload = now + Duration::from_secs(2);
        }
        for msg in ground.receive() {
            answer(&mut ground, msg, version, &mut asked, seen);
        }
    }
}

/// The ground station's part of one message from `serve`.
fn answer(
    ground: &mut GroundLink,
    msg: MavMessage,
    version: i32,
    asked: &mut Option<Instant>,
    seen: &Mutex<Seen>,
) {
    let mut seen = seen.lock().unwrap();
    match msg {
        MavMessage::PARAM_VALUE(v) if <[u8; 16]>::from(v.param_id) == param_id(POLLED) => {
            if let Some(at) = asked.take() {
                seen.param_rtt
                    .push((Instant::now(), at.elapsed().as_secs_f64() * 1e3));
            }
        }
        MavMessage::MISSION_REQUEST_INT(r) => {
            ground.send(MavMessage::MISSION_ITEM_INT(item(r.seq, version)));
        }
        MavMessage::MISSION_ACK(a) if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED => {
            seen.uploads.push(Instant::now());
        }
        MavMessage::ATTITUDE(a) => {
            if a.time_boot_ms < seen.last_time_boot_ms {
                seen.time_boot_backwards += 1;
            }
            seen.last_time_boot_ms = a.time_boot_ms;
        }
        _ => {}
    }
}

/// Item `seq` of mission `version`: waypoints in the local frame near the start.
fn item(seq: u16, version: i32) -> MISSION_ITEM_INT_DATA {
    super::waypoint(seq, i32::from(seq), version)
}

impl std::fmt::Display for Figures {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "plant time reached {:.0} s ({:.2} h) in {} status lines; state count drift {} steps; \
             telemetry time_boot_ms back {} times (last {} ms)",
            self.plant_time_s,
            self.plant_time_s / 3600.0,
            self.status_lines,
            self.state_count_drift,
            self.time_boot_backwards,
            self.last_time_boot_ms
        )?;
        writeln!(
            f,
            "resident memory {} KiB after the warm-up, largest growth after it {:+} KiB",
            self.rss_after_warm_up_kib, self.rss_growth_kib
        )?;
        for (k, w) in self.windows.iter().enumerate() {
            writeln!(
                f,
                "window {k}: {:.1}x real time, {} parameter answers (round trip p50 {:.2} ms, \
                 p99 {:.2} ms), {} uploads acknowledged, resident {} KiB",
                w.speedup,
                w.param_answers,
                w.param_p50_ms,
                w.param_p99_ms,
                w.uploads_accepted,
                w.rss_kib
            )?;
        }
        write!(f, "serve: {}", self.link_stats)
    }
}
