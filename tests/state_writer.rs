//! The state directory's writer off the control loop, and a disk that refuses writes: the
//! service's own event loop (`run_service`, in a thread of the test) with its state directory
//! on the simulated disk of `auvpilot::state::simfs`, real UDP sockets on loopback, this test
//! playing the plant (AUV_STATE in, HIL_ACTUATOR_CONTROLS out, one control step each) and a
//! ground station.
//!
//! - A disk that does not answer (every write held at the simulated disk's gate): the control
//!   steps go on, counted, while no acknowledgement of the held changes leaves; once the disk
//!   answers, each acknowledgement leaves, and a crash at the instant it arrives keeps the
//!   record.
//! - A full disk, then a read-only one: PARAM_SET and mission upload are refused, naming the
//!   cause, the old value and mission stay (in memory as on disk), the control steps go on.

mod common;

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use auvpilot::service::config::ServiceConfig;
use auvpilot::service::{
    run_service, vehicle_side_for, GcsLink, GcsStart, RuntimeOptions, StepObserver, StepRecord,
};
use auvpilot::state::simfs::{Crash, SimFs};
use auvpilot::state::{Loaded, StateDir, MISSION, PARAMS};
use auvpilot_core::clock::{Clock, SystemClock};
use auvpilot_dialect::auvpilot::*;
use auvpilot_dialect::codec::{decode_datagram, Encoder, MavMessage};
use common::ground::GroundLink;

const STATE_DIR: &str = "/vehicle/state";
const ENOSPC: i32 = 28;
const EROFS: i32 = 30;

/// Counts the service's control steps.
struct Steps(Arc<AtomicU64>);

impl StepObserver for Steps {
    fn on_step(&mut self, _record: &StepRecord) {
        self.0.fetch_add(1, Ordering::SeqCst);
    }
}

/// The service in a thread of its own, and the plant this test plays.
struct Service {
    fs: Arc<SimFs>,
    gcs: SocketAddr,
    steps: Arc<AtomicU64>,
    stop: Option<tokio::sync::watch::Sender<bool>>,
    service: Option<JoinHandle<()>>,
    plant_stop: Arc<AtomicBool>,
    plant: Option<JoinHandle<u64>>,
}

impl Service {
    /// `serve`'s loop on the paper scenario, armed in HOLD, its state directory on `fs`.
    fn start(fs: Arc<SimFs>) -> Service {
        let disk = fs.clone();
        let dir = tempfile::tempdir().unwrap();
        let plant = UdpSocket::bind("127.0.0.1:0").unwrap();
        let config = dir.path().join("serve.toml");
        std::fs::write(
            &config,
            format!(
                "scenario = {:?}\n[vehicle_link]\nplant = \"{}\"\nbind = \"127.0.0.1:0\"\n\
                 state_timeout_s = 60.0\nstatus_interval_s = 0.0\n[start]\narmed = true\n\
                 mode = \"hold\"\n[gcs]\nlisten = \"127.0.0.1:0\"\n",
                common::root()
                    .join("missions/paper_circle.toml")
                    .display()
                    .to_string(),
                plant.local_addr().unwrap()
            ),
        )
        .unwrap();
        let loaded = ServiceConfig::load(&config).unwrap();
        let steps = Arc::new(AtomicU64::new(0));
        let (stop, shutdown) = tokio::sync::watch::channel(false);
        let (addresses, ready) = std::sync::mpsc::channel();
        let counter = steps.clone();
        let service = std::thread::spawn(move || {
            let runtime = auvpilot::runtime::current_thread().unwrap();
            runtime.block_on(async move {
                let mut shutdown = shutdown;
                let socket = tokio::net::UdpSocket::bind(loaded.link.bind).await.unwrap();
                let clock = SystemClock::new();
                let mut side = vehicle_side_for(&loaded, clock.now()).unwrap();
                let state = StateDir::open_on(fs, STATE_DIR).unwrap();
                let start = GcsStart {
                    autopilot: &loaded.scenario.autopilot,
                    link: &loaded.link,
                    failsafe: &loaded.config.failsafe,
                    fence: None,
                    state: Some(state),
                };
                let gcs_config = loaded.config.gcs.clone().unwrap();
                let mut gcs = GcsLink::open(gcs_config, start, &mut side, clock.now())
                    .await
                    .unwrap();
                addresses
                    .send((socket.local_addr().unwrap(), gcs.local_addr().unwrap()))
                    .unwrap();
                let mut observer = Steps(counter);
                run_service(
                    &socket,
                    &mut side,
                    &clock,
                    &mut observer,
                    &mut shutdown,
                    &RuntimeOptions::default(),
                    Some(&mut gcs),
                    None,
                )
                .await;
            });
        });
        let (vehicle, gcs) = ready.recv_timeout(Duration::from_secs(30)).unwrap();
        let plant_stop = Arc::new(AtomicBool::new(false));
        let plant = {
            let stop = plant_stop.clone();
            std::thread::spawn(move || play_plant(&plant, vehicle, &stop))
        };
        drop(dir);
        Service {
            fs: disk,
            gcs,
            steps,
            stop: Some(stop),
            service: Some(service),
            plant_stop,
            plant: Some(plant),
        }
    }

    fn steps(&self) -> u64 {
        self.steps.load(Ordering::SeqCst)
    }

    /// Waits (at most 30 s) for `more` control steps after now; how many came.
    fn steps_go_on(&self, more: u64) -> u64 {
        let from = self.steps();
        let deadline = Instant::now() + Duration::from_secs(30);
        while self.steps() < from + more && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(10));
        }
        self.steps() - from
    }
}

impl Drop for Service {
    fn drop(&mut self) {
        // A loop stuck on the disk (a broken build) must not keep the test from ending.
        self.fs.release();
        self.fs.fail_with(None);
        self.plant_stop.store(true, Ordering::SeqCst);
        if let Some(plant) = self.plant.take() {
            let _ = plant.join();
        }
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(true);
        }
        if let Some(service) = self.service.take() {
            let _ = service.join();
        }
    }
}

/// The plant: an AUV_STATE at rest every 5 ms (vehicle time 20 ms apart), each waited for its
/// setpoint (at most 200 ms); until `stop`. Returns how many were answered.
fn play_plant(socket: &UdpSocket, service: SocketAddr, stop: &AtomicBool) -> u64 {
    socket
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut encoder = Encoder::new(1, 200);
    let mut answered = 0;
    let mut buffer = [0u8; 2048];
    for k in 1u64.. {
        if stop.load(Ordering::SeqCst) {
            break;
        }
        let time_usec = 20_000 * k;
        let state = MavMessage::AUV_STATE(AUV_STATE_DATA {
            time_usec,
            x: 0.0,
            y: 0.0,
            yaw: 0.0,
            vx: 0.0,
            vy: 0.0,
            yawspeed: 0.0,
        });
        let _ = socket.send_to(&encoder.encode_to_vec(&state), service);
        let deadline = Instant::now() + Duration::from_millis(200);
        while Instant::now() < deadline {
            let Ok((len, _)) = socket.recv_from(&mut buffer) else {
                break;
            };
            let answer = decode_datagram(&buffer[..len], None).frames.iter().any(
                |(_, m)| matches!(m, MavMessage::HIL_ACTUATOR_CONTROLS(c) if c.time_usec == time_usec),
            );
            if answer {
                answered += 1;
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    answered
}

fn param_id(name: &str) -> [u8; 16] {
    let mut id = [0u8; 16];
    id[..name.len()].copy_from_slice(name.as_bytes());
    id
}

fn param_set(ground: &mut GroundLink, name: &str, value: f32) {
    ground.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: 1,
        target_component: 1,
        param_id: param_id(name).into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    }));
}

/// The value PARAM_VALUE says `name` has (asked with PARAM_REQUEST_READ).
fn param(ground: &mut GroundLink, name: &str) -> f32 {
    for _ in 0..20 {
        ground.send(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 1,
            param_id: param_id(name).into(),
        }));
        if let Some(value) = param_value_of(ground, name, Duration::from_millis(500)) {
            return value;
        }
    }
    panic!("{name}: no PARAM_VALUE");
}

/// The next PARAM_VALUE of `name` within `timeout`.
fn param_value_of(ground: &GroundLink, name: &str, timeout: Duration) -> Option<f32> {
    let id = param_id(name);
    match ground.wait(
        timeout,
        |m| matches!(m, MavMessage::PARAM_VALUE(v) if <[u8; 16]>::from(v.param_id) == id),
    ) {
        Some(MavMessage::PARAM_VALUE(v)) => Some(v.param_value),
        _ => None,
    }
}

/// What a reboot after a crash right now finds in record `name` (as text).
fn record_after_crash(fs: &SimFs, name: &str) -> String {
    let rebooted = Arc::new(fs.after_crash(Crash::DropUnsynced));
    let dir = StateDir::open_on(rebooted, STATE_DIR).unwrap();
    match dir.load(name).unwrap() {
        Loaded::Found(payload) => String::from_utf8(payload).unwrap(),
        other => panic!("{name}: {other:?}"),
    }
}

/// The value the parameter record keeps for `name` after a crash right now (`None`: not set
/// from the ground, or no record).
fn param_after_crash(fs: &SimFs, name: &str) -> Option<f32> {
    let rebooted = Arc::new(fs.after_crash(Crash::DropUnsynced));
    let dir = StateDir::open_on(rebooted, STATE_DIR).unwrap();
    let Loaded::Found(payload) = dir.load(PARAMS).unwrap() else {
        return None;
    };
    let record: std::collections::BTreeMap<String, f64> = serde_json::from_slice(&payload).unwrap();
    record.get(name).map(|value| *value as f32)
}

/// Mission `version`: `n` waypoints in the local frame, their x saying which version.
fn mission(version: i32, n: u16) -> Vec<MISSION_ITEM_INT_DATA> {
    (0..n)
        .map(|seq| MISSION_ITEM_INT_DATA {
            param4: f32::NAN,
            x: version * 100 + i32::from(seq),
            y: 0,
            seq,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_LOCAL_NED,
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            ..Default::default()
        })
        .collect()
}

/// How many items MISSION_COUNT says the stored mission has.
fn mission_count(ground: &mut GroundLink) -> u16 {
    ground.send(MavMessage::MISSION_REQUEST_LIST(
        MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        },
    ));
    match ground.wait(Duration::from_secs(5), |m| {
        matches!(m, MavMessage::MISSION_COUNT(_))
    }) {
        Some(MavMessage::MISSION_COUNT(count)) => count.count,
        _ => panic!("no MISSION_COUNT"),
    }
}

/// Every STATUSTEXT within `timeout`, joined (chunks as they came).
fn statustexts(ground: &GroundLink, timeout: Duration) -> String {
    let deadline = Instant::now() + timeout;
    let mut text = String::new();
    while Instant::now() < deadline {
        for msg in ground.receive() {
            if let MavMessage::STATUSTEXT(s) = msg {
                let bytes = <[u8; 50]>::from(s.text);
                let end = bytes.iter().position(|b| *b == 0).unwrap_or(50);
                text.push_str(&String::from_utf8_lossy(&bytes[..end]));
            }
        }
    }
    text
}

fn connected(service: &Service) -> GroundLink {
    let mut ground = GroundLink::new(service.gcs, Duration::from_millis(20));
    ground.connect(100, Duration::from_millis(100));
    ground
}

#[test]
fn control_steps_go_on_while_the_disk_is_stuck_and_acks_wait_for_the_disk() {
    let fs = Arc::new(SimFs::new());
    let service = Service::start(fs.clone());
    let mut ground = connected(&service);
    assert!(service.steps_go_on(10) >= 10, "the plant is answered");
    let gamma = param(&mut ground, "CTL_GAMMA");

    // The disk stops answering: a storm of PARAM_SETs, each a write that waits.
    fs.hold();
    let values: Vec<f32> = (1..=20).map(|k| gamma + k as f32).collect();
    for value in &values {
        param_set(&mut ground, "CTL_GAMMA", *value);
    }
    let during = service.steps_go_on(100);
    assert!(
        during >= 100,
        "control steps while the disk is stuck: {during} of 100 (the loop waits on the disk)"
    );
    let early = param_value_of(&ground, "CTL_GAMMA", Duration::from_millis(300));
    assert_eq!(
        early, None,
        "a PARAM_VALUE left before its record was on the disk"
    );

    // The disk answers: each acknowledgement leaves after its record is durable; a crash at
    // the instant the last one arrives keeps it.
    fs.release();
    let last = *values.last().unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut acked = Vec::new();
    while acked.last() != Some(&last) && Instant::now() < deadline {
        if let Some(value) = param_value_of(&ground, "CTL_GAMMA", Duration::from_millis(100)) {
            acked.push(value);
        }
    }
    assert_eq!(acked.last(), Some(&last), "acknowledged: {acked:?}");
    assert_eq!(
        param_after_crash(&fs, "CTL_GAMMA"),
        Some(last),
        "the acknowledged CTL_GAMMA after a crash"
    );
    assert_eq!(acked, values, "one acknowledgement per PARAM_SET, in order");

    // A mission upload: its MISSION_ACK waits for the disk the same way.
    fs.hold();
    let items = mission(7, 5);
    let uploader = {
        let mut ground = GroundLink::new(service.gcs, Duration::from_millis(20));
        std::thread::spawn(move || ground.upload(&items, Duration::from_secs(20)))
    };
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        !uploader.is_finished(),
        "MISSION_ACK before the mission was on the disk"
    );
    assert!(service.steps_go_on(50) >= 50);
    fs.release();
    let result = uploader.join().unwrap();
    assert_eq!(result, Some(MavMissionResult::MAV_MISSION_ACCEPTED));
    let record = record_after_crash(&fs, MISSION);
    assert!(
        record.contains("\"x\":704"),
        "the acknowledged mission: {record}"
    );
}

#[test]
fn a_full_or_read_only_disk_refuses_the_change_naming_the_cause_and_flight_goes_on() {
    let fs = Arc::new(SimFs::new());
    let service = Service::start(fs.clone());
    let mut ground = connected(&service);
    assert_eq!(
        GroundLink::upload(&mut ground, &mission(1, 3), Duration::from_secs(5)),
        Some(MavMissionResult::MAV_MISSION_ACCEPTED)
    );
    let gamma = param(&mut ground, "CTL_GAMMA");

    for (code, cause) in [
        (ENOSPC, "No space left on device"),
        (EROFS, "Read-only file system"),
    ] {
        fs.fail_with(Some(code));
        param_set(&mut ground, "CTL_GAMMA", gamma + 1.0);
        let answer = param_value_of(&ground, "CTL_GAMMA", Duration::from_secs(5));
        assert_eq!(
            answer,
            Some(gamma),
            "{cause}: the refusal carries the old value"
        );
        let text = statustexts(&ground, Duration::from_millis(500));
        assert!(
            text.contains(&format!("state dir: {cause}; CTL_GAMMA not saved")),
            "{text}"
        );
        assert_eq!(param(&mut ground, "CTL_GAMMA"), gamma, "{cause}: old value");

        let upload = GroundLink::upload(&mut ground, &mission(2, 4), Duration::from_secs(5));
        assert_eq!(upload, Some(MavMissionResult::MAV_MISSION_ERROR), "{cause}");
        let text = statustexts(&ground, Duration::from_millis(500));
        assert!(
            text.contains(&format!("state dir: {cause}; mission not saved")),
            "{text}"
        );
        assert_eq!(
            mission_count(&mut ground),
            3,
            "{cause}: the old mission stays"
        );
        assert!(service.steps_go_on(50) >= 50, "{cause}: flight goes on");
        assert!(record_after_crash(&fs, MISSION).contains("\"x\":102"));
        assert_eq!(param_after_crash(&fs, "CTL_GAMMA"), None, "{cause}");
    }

    // The disk has room again: the change is taken and kept.
    fs.fail_with(None);
    param_set(&mut ground, "CTL_GAMMA", gamma + 2.0);
    assert_eq!(
        param_value_of(&ground, "CTL_GAMMA", Duration::from_secs(5)),
        Some(gamma + 2.0)
    );
    assert_eq!(param_after_crash(&fs, "CTL_GAMMA"), Some(gamma + 2.0));
}
