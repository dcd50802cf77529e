//! What a newcomer sees when something is wrong: errors that name the right thing once, `--set`
//! blamed for its own mistakes, and a service that outlives a closed terminal (`serve ... 2>&1 |
//! head -3`). The real `auvpilot` binary, real loopback sockets; every process started here is
//! stopped here.

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

mod common;

use auvpilot_dialect::auvpilot::AUV_STATE_DATA;
use auvpilot_dialect::codec::{decode_datagram, Encoder, MavMessage};
use common::{auvpilot, free_port, root};

/// A service configuration in `dir` flying the paper scenario against `plant`, with `extra`
/// lines in its `[vehicle_link]`.
fn serve_config(dir: &Path, plant: SocketAddr, extra: &str) -> PathBuf {
    let scenario = dir.join("paper.toml");
    std::fs::write(&scenario, common::paper_text()).unwrap();
    let config = dir.join("serve.toml");
    std::fs::write(
        &config,
        format!(
            "scenario = {:?}\n[vehicle_link]\nplant = \"{plant}\"\nstate_timeout_s = 60.0\n{extra}",
            scenario.display().to_string()
        ),
    )
    .unwrap();
    config
}

fn stderr_of(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// The command failed, without a panic, and its stderr says `text` exactly once.
fn fails_saying_once(output: &Output, text: &str) -> String {
    let stderr = stderr_of(output);
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert_eq!(
        stderr.matches(text).count(),
        1,
        "{text:?} once in: {stderr}"
    );
    stderr
}

#[test]
fn a_busy_gcs_port_names_the_gcs_socket_and_its_address_with_the_os_error_once() {
    let dir = tempfile::tempdir().unwrap();
    let busy = UdpSocket::bind("127.0.0.1:0").unwrap();
    let busy_address = busy.local_addr().unwrap();
    let plant = SocketAddr::from(([127, 0, 0, 1], free_port()));
    let config = serve_config(dir.path(), plant, "");
    let output = auvpilot()
        .args(["serve", "--config", config.to_str().unwrap()])
        .args(["--gcs-listen", &busy_address.to_string()])
        .output()
        .unwrap();
    let stderr = fails_saying_once(&output, "Address already in use");
    assert!(
        stderr.contains(&format!(
            "error: GCS link socket {busy_address}: Address already in use (os error 98)"
        )),
        "{stderr}"
    );
    assert!(!stderr.contains("vehicle link"), "{stderr}");
}

#[test]
fn a_busy_vehicle_link_port_names_that_socket_and_its_address() {
    let dir = tempfile::tempdir().unwrap();
    let busy = UdpSocket::bind("127.0.0.1:0").unwrap();
    let busy_address = busy.local_addr().unwrap();
    let plant = SocketAddr::from(([127, 0, 0, 1], free_port()));
    let config = serve_config(dir.path(), plant, &format!("bind = \"{busy_address}\"\n"));
    let output = auvpilot()
        .args(["serve", "--config", config.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = fails_saying_once(&output, "Address already in use");
    assert!(
        stderr.contains(&format!("error: vehicle link socket {busy_address}: ")),
        "{stderr}"
    );
}

#[test]
fn keygen_into_a_missing_folder_names_the_path_and_the_os_error_once() {
    let dir = tempfile::tempdir().unwrap();
    let key = dir.path().join("no-such-folder/gcs.key");
    let output = auvpilot().arg("keygen").arg(&key).output().unwrap();
    let stderr = fails_saying_once(&output, "No such file or directory (os error 2)");
    assert!(
        stderr.contains(&format!("signing key file {}: ", key.display())),
        "{stderr}"
    );
    assert!(!key.exists());
}

/// `sitl missions/paper_circle.toml` with `sets` as `--set` flags, run for 1 s.
fn sitl_with_sets(sets: &[&str]) -> Output {
    let mut command = auvpilot();
    command
        .arg("sitl")
        .arg(root().join("missions/paper_circle.toml"))
        .args([
            "--json",
            "--set",
            "run.duration_s=1",
            "--set",
            "run.metric_start_s=0",
        ]);
    for set in sets {
        command.args(["--set", set]);
    }
    command.output().unwrap()
}

#[test]
fn an_unknown_set_key_is_blamed_on_the_flag_with_a_suggestion() {
    let output = sitl_with_sets(&["controler.kind=pid"]);
    let stderr = fails_saying_once(&output, "unknown key");
    assert!(
        stderr.contains(
            "error: --set controler.kind=pid: unknown key `controler` (did you mean `controller`?)"
        ),
        "{stderr}"
    );
    assert!(!stderr.contains("paper_circle.toml"), "{stderr}");
    // Deeper down, with the table's known keys to choose from.
    let output = sitl_with_sets(&["controller.gama=2"]);
    let stderr = stderr_of(&output);
    assert!(
        stderr.contains(
            "--set controller.gama=2: unknown key `controller.gama` (did you mean `gamma`?)"
        ),
        "{stderr}"
    );
    // A bad value, too, is the flag's.
    let output = sitl_with_sets(&["run.dt_s=fast"]);
    let stderr = stderr_of(&output);
    assert!(
        stderr.contains("--set run.dt_s=fast: run.dt_s: "),
        "{stderr}"
    );
}

#[test]
fn mission_items_are_set_by_index_in_both_spellings() {
    for key in ["mission.items[0].radius_m", "mission.items.0.radius_m"] {
        // A value the item's check refuses proves that the override reached the item.
        let output = sitl_with_sets(&[&format!("{key}=-5")]);
        let stderr = stderr_of(&output);
        assert!(!output.status.success(), "{key}: {stderr}");
        assert!(
            stderr.contains("mission.items[0].radius_m"),
            "{key}: {stderr}"
        );
        assert!(stderr.contains("-5"), "{key}: {stderr}");
    }
    let output = sitl_with_sets(&["mission.items[0].radius_m=50"]);
    common::assert_success(&output);
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(report["steps"], 1000, "{report}");
    let output = sitl_with_sets(&["mission.items[3].radius_m=50"]);
    let stderr = fails_saying_once(&output, "has 1 element(s)");
    assert!(
        stderr.contains("no `mission.items[3]`: `mission.items` has 1 element(s), indices 0 to 0"),
        "{stderr}"
    );
}

/// A child whose stdout and stderr are a pipe nobody reads (its reader closed before the
/// start, as `| head` is after its lines): killed when dropped.
struct Deaf(std::process::Child);

impl Deaf {
    fn spawn(args: &[&str]) -> Deaf {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let child = auvpilot()
            .args(args)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(writer.try_clone().unwrap())
            .stderr(writer)
            .spawn()
            .unwrap();
        Deaf(child)
    }

    /// SIGTERM, then the exit status (within 10 s).
    fn terminate(&mut self) -> std::process::ExitStatus {
        let status = Command::new("kill")
            .args(["-TERM", &self.0.id().to_string()])
            .status()
            .unwrap();
        assert!(status.success());
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(status) = self.0.try_wait().unwrap() {
                return status;
            }
            assert!(Instant::now() < deadline, "no exit after SIGTERM");
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Deaf {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn state_frame(encoder: &mut Encoder, time_usec: u64) -> Vec<u8> {
    let mut out = Vec::new();
    let state = AUV_STATE_DATA {
        time_usec,
        x: 0.0,
        y: 100.0,
        vx: 1.0,
        ..Default::default()
    };
    encoder.encode(&MavMessage::AUV_STATE(state), &mut out);
    out
}

/// Every (state time, thruster commands) the service sent to `plant` within `timeout`, until
/// `enough` holds for the last one.
fn setpoints_until(
    plant: &UdpSocket,
    timeout: Duration,
    enough: impl Fn(&(u64, [f32; 16])) -> bool,
) -> Vec<(u64, [f32; 16])> {
    let deadline = Instant::now() + timeout;
    let mut buffer = [0u8; 2048];
    let mut seen = Vec::new();
    while Instant::now() < deadline {
        let Ok((len, _)) = plant.recv_from(&mut buffer) else {
            continue;
        };
        for (_, msg) in decode_datagram(&buffer[..len], None).frames {
            if let MavMessage::HIL_ACTUATOR_CONTROLS(data) = msg {
                seen.push((data.time_usec, data.controls));
                if enough(seen.last().unwrap()) {
                    return seen;
                }
            }
        }
    }
    seen
}

#[test]
fn serve_with_its_output_closed_keeps_flying_and_still_sends_zero_thrust_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let plant = UdpSocket::bind("127.0.0.1:0").unwrap();
    plant
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    // A status line every 0.1 s: the log keeps writing into the closed pipe.
    let config = serve_config(
        dir.path(),
        plant.local_addr().unwrap(),
        "status_interval_s = 0.1\n",
    );
    let gcs = format!("127.0.0.1:{}", free_port());
    let mut serve = Deaf::spawn(&[
        "serve",
        "--config",
        config.to_str().unwrap(),
        "--gcs-listen",
        &gcs,
    ]);
    // The service's heartbeat says where it is (its stdout line goes nowhere).
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut buffer = [0u8; 2048];
    let service = loop {
        assert!(
            Instant::now() < deadline,
            "no heartbeat from the service; exit: {:?}",
            serve.0.try_wait()
        );
        if let Ok((_, from)) = plant.recv_from(&mut buffer) {
            break from;
        }
    };
    let mut encoder = Encoder::new(1, 200);
    for time_usec in [0, 10_000] {
        plant
            .send_to(&state_frame(&mut encoder, time_usec), service)
            .unwrap();
    }
    let flying = setpoints_until(&plant, Duration::from_secs(5), |(time, _)| *time == 10_000);
    let (_, commands) = flying.last().copied().expect("a setpoint for the state");
    assert!(commands.iter().any(|c| *c != 0.0), "{commands:?}");
    // Status lines and the GCS link's "first vehicle state" go to the closed pipe meanwhile.
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(serve.0.try_wait().unwrap(), None, "the service died");
    let status = serve.terminate();
    assert_eq!(status.code(), Some(0), "{status}");
    let last = setpoints_until(&plant, Duration::from_millis(500), |_| false)
        .last()
        .copied();
    assert_eq!(
        last,
        Some((10_000, [0.0; 16])),
        "zero thrust on the way out"
    );
}
