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
use std::sync::atomic::{AtomicU64, Ordering};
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
use common::ground::{waypoints, GroundLink};
use common::plant::Plant;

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
    plant: Option<Plant>,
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
        let plant = Plant::start(plant, vehicle);
        drop(dir);
        Service {
            fs: disk,
            gcs,
            steps,
            stop: Some(stop),
            service: Some(service),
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
        drop(self.plant.take());
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(true);
        }
        if let Some(service) = self.service.take() {
            let _ = service.join();
        }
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
    let gamma = ground.param("CTL_GAMMA");

    // The disk stops answering: a storm of PARAM_SETs, each a write that waits.
    fs.hold();
    let values: Vec<f32> = (1..=20).map(|k| gamma + k as f32).collect();
    for value in &values {
        ground.param_set("CTL_GAMMA", *value);
    }
    let during = service.steps_go_on(100);
    assert!(
        during >= 100,
        "control steps while the disk is stuck: {during} of 100 (the loop waits on the disk)"
    );
    let early = ground.param_value_of("CTL_GAMMA", Duration::from_millis(300));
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
        if let Some(value) = ground.param_value_of("CTL_GAMMA", Duration::from_millis(100)) {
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
    let items = waypoints(7, 5);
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
        GroundLink::upload(&mut ground, &waypoints(1, 3), Duration::from_secs(5)),
        Some(MavMissionResult::MAV_MISSION_ACCEPTED)
    );
    let gamma = ground.param("CTL_GAMMA");

    for (code, cause) in [
        (ENOSPC, "No space left on device"),
        (EROFS, "Read-only file system"),
    ] {
        fs.fail_with(Some(code));
        ground.param_set("CTL_GAMMA", gamma + 1.0);
        let answer = ground.param_value_of("CTL_GAMMA", Duration::from_secs(5));
        assert_eq!(
            answer,
            Some(gamma),
            "{cause}: the refusal carries the old value"
        );
        let text = ground.statustexts(Duration::from_millis(500));
        assert!(
            text.contains(&format!("state dir: {cause}; CTL_GAMMA not saved")),
            "{text}"
        );
        assert_eq!(ground.param("CTL_GAMMA"), gamma, "{cause}: old value");

        let upload = GroundLink::upload(&mut ground, &waypoints(2, 4), Duration::from_secs(5));
        assert_eq!(upload, Some(MavMissionResult::MAV_MISSION_ERROR), "{cause}");
        let text = ground.statustexts(Duration::from_millis(500));
        assert!(
            text.contains(&format!("state dir: {cause}; mission not saved")),
            "{text}"
        );
        assert_eq!(ground.mission_count(), 3, "{cause}: the old mission stays");
        assert!(service.steps_go_on(50) >= 50, "{cause}: flight goes on");
        assert!(record_after_crash(&fs, MISSION).contains("\"x\":102"));
        assert_eq!(param_after_crash(&fs, "CTL_GAMMA"), None, "{cause}");
    }

    // The disk has room again: the change is taken and kept.
    fs.fail_with(None);
    ground.param_set("CTL_GAMMA", gamma + 2.0);
    assert_eq!(
        ground.param_value_of("CTL_GAMMA", Duration::from_secs(5)),
        Some(gamma + 2.0)
    );
    assert_eq!(param_after_crash(&fs, "CTL_GAMMA"), Some(gamma + 2.0));
}
