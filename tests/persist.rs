//! Parameters and missions survive a restart and a crash: the real `serve` binary with a
//! temporary state directory, a raw UDP ground station speaking our dialect, and `kill -9` at
//! random instants during a storm of PARAM_SETs and mission uploads.
//!
//! After every restart each record must be exactly one complete version that was sent (never a
//! mix of two), and never older than the last one acknowledged.

mod common;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use auvpilot_dialect::auvpilot::*;
use auvpilot_dialect::codec::MavMessage;
use common::free_port;
use common::ground::GroundLink;
use rand::{Rng, SeedableRng};

/// A service configuration in `dir`: no plant behind it (the GCS link works regardless),
/// starting disarmed in MANUAL.
fn write_config(dir: &Path, gcs_port: u16) -> PathBuf {
    let scenario = common::root().join("missions/paper_circle.toml");
    let config = dir.join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "scenario = {:?}\n[vehicle_link]\nplant = \"127.0.0.1:{}\"\nstatus_interval_s = 0.0\n\
             [start]\narmed = false\nmode = \"manual\"\n[gcs]\nlisten = \"127.0.0.1:{gcs_port}\"\n",
            scenario.display().to_string(),
            free_port()
        ),
    )
    .unwrap();
    config
}

fn spawn(config: &Path, extra: &[&str], log: &Path) -> Child {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .unwrap();
    common::auvpilot()
        .args(["serve", "--config", config.to_str().unwrap()])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .expect("auvpilot serve starts")
}

/// The ground station of these tests: [`GroundLink`] and the parameter protocol.
struct Client(GroundLink);

impl std::ops::Deref for Client {
    type Target = GroundLink;
    fn deref(&self) -> &GroundLink {
        &self.0
    }
}

impl std::ops::DerefMut for Client {
    fn deref_mut(&mut self) -> &mut GroundLink {
        &mut self.0
    }
}

impl Client {
    fn new(to: SocketAddr) -> Self {
        Client(GroundLink::new(to, Duration::from_millis(20)))
    }

    fn connect(&mut self) {
        self.0.connect(250, Duration::from_millis(40));
    }

    fn param(&mut self, name: &str) -> f32 {
        let id = param_id(name);
        for _ in 0..20 {
            self.send(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: -1,
                target_system: 1,
                target_component: 1,
                param_id: id.into(),
            }));
            if let Some(MavMessage::PARAM_VALUE(v)) = self.wait(
                Duration::from_millis(200),
                |m| matches!(m, MavMessage::PARAM_VALUE(v) if <[u8; 16]>::from(v.param_id) == id),
            ) {
                return v.param_value;
            }
        }
        panic!("{name}: no PARAM_VALUE");
    }

    /// PARAM_SET; `true` once the new value was acknowledged.
    fn set_param(&mut self, name: &str, value: f32, timeout: Duration) -> bool {
        let id = param_id(name);
        self.send(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: id.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
        self.wait(timeout, |m| {
            matches!(m, MavMessage::PARAM_VALUE(v)
                if <[u8; 16]>::from(v.param_id) == id && v.param_value == value)
        })
        .is_some()
    }

    /// Uploads `items`; `true` once MISSION_ACK ACCEPTED came back.
    fn upload(&mut self, items: &[MISSION_ITEM_INT_DATA], timeout: Duration) -> bool {
        self.0.upload(items, timeout) == Some(MavMissionResult::MAV_MISSION_ACCEPTED)
    }

    fn download(&mut self) -> Vec<MISSION_ITEM_INT_DATA> {
        self.send(MavMessage::MISSION_REQUEST_LIST(
            MISSION_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            },
        ));
        let Some(MavMessage::MISSION_COUNT(count)) = self.wait(Duration::from_secs(2), |m| {
            matches!(m, MavMessage::MISSION_COUNT(_))
        }) else {
            panic!("no MISSION_COUNT");
        };
        let mut items = Vec::new();
        for seq in 0..count.count {
            self.send(MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: 1,
                target_component: 1,
                mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
            }));
            match self.wait(
                Duration::from_secs(2),
                |m| matches!(m, MavMessage::MISSION_ITEM_INT(i) if i.seq == seq),
            ) {
                Some(MavMessage::MISSION_ITEM_INT(item)) => items.push(item),
                _ => panic!("no item {seq}"),
            }
        }
        items
    }
}

fn param_id(name: &str) -> [u8; 16] {
    let mut id = [0u8; 16];
    id[..name.len()].copy_from_slice(name.as_bytes());
    id
}

/// Mission version `m`: 1 to 4 waypoints, each saying which version and item it is.
fn mission(m: u32) -> Vec<MISSION_ITEM_INT_DATA> {
    let n = 1 + (m % 4) as u16;
    (0..n)
        .map(|seq| MISSION_ITEM_INT_DATA {
            param1: 0.0,
            param2: 0.0,
            param3: 0.0,
            param4: f32::NAN,
            x: (m * 100 + u32::from(seq)) as i32,
            y: m as i32,
            z: 0.0,
            seq,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_LOCAL_NED,
            current: 0,
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        })
        .collect()
}

/// Which mission version `items` is, if it is exactly one.
fn mission_version(items: &[MISSION_ITEM_INT_DATA]) -> Option<u32> {
    if items.is_empty() {
        return Some(0);
    }
    let m = items[0].y as u32;
    let expected = mission(m);
    (items.len() == expected.len()
        && items
            .iter()
            .zip(&expected)
            .all(|(a, b)| a.x == b.x && a.y == b.y && a.param4.is_nan()))
    .then_some(m)
}

/// Parameter step `k` (k >= 1): odd steps set CTL_GAMMA, even ones CTL_R0, each to a value
/// that names its step.
fn step(k: u32) -> (&'static str, f32) {
    let name = if k % 2 == 1 { "CTL_GAMMA" } else { "CTL_R0" };
    (name, 0.5 + k as f32 * 1e-3)
}

/// (CTL_GAMMA, CTL_R0) after parameter step `j`, from the configuration's `initial`.
fn params_after(j: u32, initial: (f32, f32)) -> (f32, f32) {
    let mut values = initial;
    for k in 1..=j {
        match step(k) {
            ("CTL_GAMMA", v) => values.0 = v,
            (_, v) => values.1 = v,
        }
    }
    values
}

#[test]
fn records_survive_kill_9_at_random_instants() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let config = write_config(dir.path(), port);
    let state = dir.path().join("state");
    let log = dir.path().join("serve.log");
    let args = ["--state-dir", state.to_str().unwrap()];
    let to = SocketAddr::from(([127, 0, 0, 1], port));
    let seed = 0x5eed_0011_u64;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);

    let mut initial = None;
    let (mut param_sent, mut param_acked) = (0u32, 0u32);
    let (mut mission_sent, mut mission_acked) = (0u32, 0u32);
    let mut kills_during_writes = 0;
    let rounds = 24;
    let started = Instant::now();
    for round in 0..=rounds {
        let child = Arc::new(Mutex::new(spawn(&config, &args, &log)));
        let mut client = Client::new(to);
        client.connect();

        // What came back is one whole version, no older than the last acknowledged.
        let now = (client.param("CTL_GAMMA"), client.param("CTL_R0"));
        let initial = *initial.get_or_insert(now);
        let matching: Vec<u32> = (param_acked..=param_sent)
            .filter(|j| params_after(*j, initial) == now)
            .collect();
        assert!(
            !matching.is_empty(),
            "round {round} (seed {seed:#x}): params {now:?} are no version in {param_acked}..={param_sent}"
        );
        let items = client.download();
        let version = mission_version(&items).unwrap_or_else(|| {
            panic!("round {round}: the mission is a mix: {items:?}");
        });
        assert!(
            (mission_acked..=mission_sent).contains(&version),
            "round {round}: mission version {version}, acknowledged {mission_acked}, sent {mission_sent}"
        );
        // Continue from what the service holds.
        param_sent = matching[matching.len() - 1];
        param_acked = param_sent;
        mission_sent = version.max(mission_sent);
        mission_acked = version;
        if round == rounds {
            let mut child = child.lock().unwrap();
            let _ = child.kill();
            let _ = child.wait();
            break;
        }

        // The storm, and kill -9 at a random instant in it.
        let kill_after = Duration::from_millis(rng.gen_range(5..250));
        let killed = Arc::new(AtomicBool::new(false));
        let killer = {
            let child = Arc::clone(&child);
            let killed = Arc::clone(&killed);
            std::thread::spawn(move || {
                std::thread::sleep(kill_after);
                let mut child = child.lock().unwrap();
                let _ = child.kill(); // SIGKILL
                let _ = child.wait();
                killed.store(true, Ordering::SeqCst);
            })
        };
        while !killed.load(Ordering::SeqCst) {
            if rng.gen_bool(0.7) {
                let k = param_sent + 1;
                let (name, value) = step(k);
                param_sent = k;
                if client.set_param(name, value, Duration::from_millis(300)) {
                    param_acked = k;
                } else {
                    kills_during_writes += 1;
                }
            } else {
                let m = mission_sent + 1;
                mission_sent = m;
                if client.upload(&mission(m), Duration::from_millis(300)) {
                    mission_acked = m;
                } else {
                    kills_during_writes += 1;
                }
            }
        }
        killer.join().unwrap();
    }
    let elapsed = started.elapsed();
    eprintln!(
        "{rounds} kills in {:.1} s: {param_acked} parameter sets and {mission_acked} missions acknowledged in the end, {kills_during_writes} exchanges cut by a kill",
        elapsed.as_secs_f64()
    );
    // Each kill lands while the storm runs, so it cuts the exchange in flight (the client then
    // waits for an answer that never comes). Far fewer cuts than kills would mean the kills
    // landed between storms and the rounds above checked nothing a crash could break.
    assert!(
        kills_during_writes >= rounds / 2,
        "only {kills_during_writes} of {rounds} kills cut an exchange"
    );
    assert!(
        param_acked > rounds as u32,
        "the storm set too few parameters"
    );
    assert!(mission_acked > 2, "the storm uploaded too few missions");
    // Nothing but the records (and what never was a record) in the directory.
    let leftovers: Vec<_> = std::fs::read_dir(&state)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|name| name != "params" && name != "mission")
        .collect();
    assert!(
        leftovers.iter().all(|name| name.ends_with(".tmp")),
        "{leftovers:?}"
    );
}

#[test]
fn corrupt_records_are_set_aside_and_reset_starts_from_the_config() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let config = write_config(dir.path(), port);
    // serve's default state directory: state/ next to its configuration.
    let state = dir.path().join("state");
    let log = dir.path().join("serve.log");
    let to = SocketAddr::from(([127, 0, 0, 1], port));
    let run = |extra: &[&str], check: &mut dyn FnMut(&mut Client)| {
        let mut child = spawn(&config, extra, &log);
        let mut client = Client::new(to);
        client.connect();
        check(&mut client);
        let _ = child.kill();
        let _ = child.wait();
    };
    let mut defaults = (0.0, 0.0);
    run(&[], &mut |c| {
        defaults = (c.param("CTL_GAMMA"), c.param("CTL_R0"));
        assert!(c.set_param("CTL_GAMMA", 0.75, Duration::from_secs(2)));
        assert!(c.upload(&mission(3), Duration::from_secs(2)));
    });
    assert!(state.join("params").exists() && state.join("mission").exists());
    run(&[], &mut |c| {
        assert_eq!(c.param("CTL_GAMMA"), 0.75, "persisted wins over the config");
        assert_eq!(mission_version(&c.download()), Some(3));
    });
    // A torn params record and a foreign mission file.
    let params = std::fs::read(state.join("params")).unwrap();
    std::fs::write(state.join("params"), &params[..params.len() - 3]).unwrap();
    std::fs::write(state.join("mission"), "[mission]\nitems = []\n").unwrap();
    run(&[], &mut |c| {
        assert_eq!(c.param("CTL_GAMMA"), defaults.0, "the config's value");
        assert!(c.download().is_empty());
    });
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        text.contains("truncated or padded") && text.contains("params.corrupt-1"),
        "{text}"
    );
    assert!(
        text.contains("not an auvpilot state record") && text.contains("mission.corrupt-1"),
        "{text}"
    );
    assert!(state.join("params.corrupt-1").exists());
    // --reset-state: back to the config, the old records kept aside.
    run(&[], &mut |c| {
        assert!(c.set_param("CTL_R0", 0.625, Duration::from_secs(2)));
    });
    run(&["--reset-state"], &mut |c| {
        assert_eq!(c.param("CTL_R0"), defaults.1);
    });
    assert!(state.join("params.reset-1").exists());
}
