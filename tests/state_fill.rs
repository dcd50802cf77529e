//! A state directory on a real small file system that fills up, then turns read-only: the real
//! `serve` with `--state-dir` on a 256 KiB tmpfs mounted for the test, this test playing the
//! plant over UDP ([`common::plant`]) and a raw ground station.
//!
//! With the file system full (a file takes every block), a PARAM_SET and a mission upload are
//! each refused with a STATUSTEXT naming the cause, the old value and mission stay (asked back,
//! and after a restart of `serve` on the still full disk), and the control steps go on. The same
//! after `mount -o remount,ro`; once the file system takes writes again, a change is kept.
//!
//! Mounting needs root (the suite runs as root on CI): without it the test fails, saying so.

mod common;

use std::io::Write;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use auvpilot_dialect::auvpilot::MavMissionResult;
use common::child::Child;
use common::ground::{waypoints, GroundLink};
use common::plant::Plant;

const PARAM: &str = "CTL_GAMMA";

/// A tmpfs of `size` mounted at `path` for the test; unmounted when dropped (after whatever
/// ran on it, which is dropped first: declare it before them).
struct SmallFs {
    path: PathBuf,
}

impl SmallFs {
    fn mount(path: &Path, size: &str) -> SmallFs {
        let uid = std::fs::read_to_string("/proc/self/status")
            .unwrap()
            .lines()
            .find_map(|line| line.strip_prefix("Uid:").map(str::to_string))
            .unwrap();
        assert_eq!(
            uid.split_whitespace().nth(1),
            Some("0"),
            "this test needs root: it mounts a small tmpfs as the state directory (Uid: {uid})"
        );
        std::fs::create_dir_all(path).unwrap();
        run(
            "mount",
            &["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"],
            path,
        );
        SmallFs {
            path: path.to_path_buf(),
        }
    }

    /// `mount -o remount,OPTION`.
    fn remount(&self, option: &str) {
        run("mount", &["-o", &format!("remount,{option}")], &self.path);
    }

    /// Writes a file until the file system has no room left.
    fn fill(&self) -> PathBuf {
        let filler = self.path.join("filler");
        let mut file = std::fs::File::create(&filler).unwrap();
        let block = vec![0xa5u8; 4096];
        let error = loop {
            if let Err(error) = file.write_all(&block) {
                break error;
            }
        };
        assert_eq!(error.raw_os_error(), Some(28), "filling: {error}");
        filler
    }
}

impl Drop for SmallFs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.path).status();
    }
}

/// `tool ARGS PATH`, which must succeed.
fn run(tool: &str, args: &[&str], path: &Path) {
    let output = Command::new(tool)
        .args(args)
        .arg(path)
        .output()
        .unwrap_or_else(|error| panic!("{tool}: {error}"));
    assert!(
        output.status.success(),
        "{tool} {args:?} {}: {}",
        path.display(),
        String::from_utf8_lossy(&output.stderr)
    );
}

/// `serve` armed in HOLD on the paper scenario, its plant at `plant`, its GCS link on
/// `gcs_port`, its state directory `state`.
fn write_config(dir: &Path, plant: SocketAddr, gcs_port: u16) -> PathBuf {
    let config = dir.join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "scenario = {:?}\n[vehicle_link]\nplant = \"{plant}\"\nbind = \"127.0.0.1:0\"\n\
             state_timeout_s = 60.0\nstatus_interval_s = 0.0\n[start]\narmed = true\n\
             mode = \"hold\"\n[gcs]\nlisten = \"127.0.0.1:{gcs_port}\"\n",
            common::root()
                .join("missions/paper_circle.toml")
                .display()
                .to_string()
        ),
    )
    .unwrap();
    config
}

/// A running `serve`, its plant and a ground station connected to it.
struct Flight {
    ground: GroundLink,
    plant: Plant,
    serve: Child,
}

impl Flight {
    fn start(config: &Path, state: &Path, plant: &UdpSocket, gcs: SocketAddr) -> Flight {
        let serve = Child::spawn(&[
            "serve",
            "--config",
            config.to_str().unwrap(),
            "--state-dir",
            state.to_str().unwrap(),
        ]);
        let plant = Plant::start(plant.try_clone().unwrap(), serve.bound_address());
        let mut ground = GroundLink::new(gcs, Duration::from_millis(20));
        ground.connect(100, Duration::from_millis(100));
        assert!(plant.steps_go_on(10) >= 10, "the plant is answered");
        Flight {
            ground,
            plant,
            serve,
        }
    }

    fn stop(mut self) {
        drop(self.plant);
        self.serve.terminate();
    }

    /// PARAM_SET and upload are refused naming `cause`, the old value (`kept`) and the
    /// mission of `items` items stay, and the control steps go on.
    fn refuses(&mut self, cause: &str, kept: f32, items: u16) {
        let ground = &mut self.ground;
        ground.param_set(PARAM, kept + 1.0);
        let answer = ground.param_value_of(PARAM, Duration::from_secs(5));
        assert_eq!(
            answer,
            Some(kept),
            "{cause}: the refusal carries the old value"
        );
        let text = ground.statustexts(Duration::from_millis(500));
        assert!(
            text.contains(&format!("state dir: {cause}; {PARAM} not saved")),
            "{cause}: {text:?}; serve's log:\n{}",
            self.serve.stderr()
        );
        assert_eq!(ground.param(PARAM), kept, "{cause}: the old value");

        let upload = ground.upload(&waypoints(9, items + 2), Duration::from_secs(5));
        assert_eq!(upload, Some(MavMissionResult::MAV_MISSION_ERROR), "{cause}");
        let text = ground.statustexts(Duration::from_millis(500));
        assert!(
            text.contains(&format!("state dir: {cause}; mission not saved")),
            "{cause}: {text:?}"
        );
        assert_eq!(ground.mission_count(), items, "{cause}: the old mission");
        assert!(
            self.plant.steps_go_on(50) >= 50,
            "{cause}: the control steps go on"
        );
    }

    /// What PARAM and the mission are now.
    fn kept(&mut self) -> (f32, u16) {
        (self.ground.param(PARAM), self.ground.mission_count())
    }
}

#[test]
fn a_full_then_read_only_tmpfs_refuses_changes_naming_the_cause_keeps_the_old_and_flies_on() {
    let dir = tempfile::tempdir().unwrap();
    let small = SmallFs::mount(&dir.path().join("small"), "256k");
    let state = small.path.join("state");
    let plant = UdpSocket::bind("127.0.0.1:0").unwrap();
    let gcs_port = common::free_port();
    let gcs = SocketAddr::from(([127, 0, 0, 1], gcs_port));
    let config = write_config(dir.path(), plant.local_addr().unwrap(), gcs_port);

    // Room on the disk: a value and a mission are kept.
    let mut flight = Flight::start(&config, &state, &plant, gcs);
    let kept = flight.ground.param(PARAM) + 0.25;
    flight.ground.param_set(PARAM, kept);
    let answer = flight.ground.param_value_of(PARAM, Duration::from_secs(5));
    assert_eq!(
        answer,
        Some(kept),
        "with room on the disk the value is taken"
    );
    let upload = flight
        .ground
        .upload(&waypoints(1, 3), Duration::from_secs(5));
    assert_eq!(upload, Some(MavMissionResult::MAV_MISSION_ACCEPTED));

    // Full: refused, and after a restart on the still full disk the old ones are there.
    let filler = small.fill();
    flight.refuses("No space left on device", kept, 3);
    flight.stop();
    let mut flight = Flight::start(&config, &state, &plant, gcs);
    assert_eq!(flight.kept(), (kept, 3), "after a restart on the full disk");
    flight.refuses("No space left on device", kept, 3);

    // Room again, but read-only.
    std::fs::remove_file(filler).unwrap();
    small.remount("ro");
    flight.refuses("Read-only file system", kept, 3);

    // Writable again: the next change is taken and kept across a restart.
    small.remount("rw");
    flight.ground.param_set(PARAM, kept + 2.0);
    let answer = flight.ground.param_value_of(PARAM, Duration::from_secs(5));
    assert_eq!(answer, Some(kept + 2.0), "the disk takes writes again");
    flight.stop();
    let mut flight = Flight::start(&config, &state, &plant, gcs);
    assert_eq!(flight.kept(), (kept + 2.0, 3));
    flight.stop();
}
