//! The command line as a newcomer meets it: errors that name the right thing once, `--set`
//! blamed for its own mistakes, flags that do what they say (`sitl --compare --json / --out`,
//! `sim --trace`, a campaign stopped by Ctrl-C), and a service that outlives a closed terminal
//! (`serve ... 2>&1 | head -3`). The real `auvpilot` binary, real loopback sockets; every
//! process started here is stopped here.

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

#[test]
fn a_state_dir_that_cannot_be_made_names_the_path_and_the_os_error_once() {
    let dir = tempfile::tempdir().unwrap();
    // A file where the state directory's parent should be: the folder cannot be created.
    let file = dir.path().join("a-file");
    std::fs::write(&file, b"not a folder").unwrap();
    let state = file.join("state");
    let plant = SocketAddr::from(([127, 0, 0, 1], free_port()));
    let config = serve_config(dir.path(), plant, "");
    let output = auvpilot()
        .args(["serve", "--config", config.to_str().unwrap()])
        .args(["--gcs-listen", "127.0.0.1:0", "--state-dir"])
        .arg(&state)
        .output()
        .unwrap();
    let stderr = fails_saying_once(&output, "Not a directory (os error 20)");
    assert!(
        stderr.contains(&format!("state directory {}: ", state.display())),
        "{stderr}"
    );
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

/// `sitl missions/paper_circle.toml --compare ARGS`, 40 s runs (metrics from 30 s).
fn compare(args: &[&str]) -> Output {
    let output = auvpilot()
        .arg("sitl")
        .arg(root().join("missions/paper_circle.toml"))
        .arg("--compare")
        .args([
            "--set",
            "run.duration_s=40",
            "--set",
            "run.metric_start_s=30",
        ])
        .args(args)
        .output()
        .unwrap();
    common::assert_success(&output);
    output
}

const LAWS: [&str; 6] = ["dlasmc", "dlasmc+", "ci-dlasmc", "fixed-smc", "pid", "fftc"];

#[test]
fn compare_with_json_prints_one_report_per_law_and_with_out_writes_each() {
    let output = compare(&["--json"]);
    let all: serde_json::Value = serde_json::from_slice(&output.stdout)
        .unwrap_or_else(|error| panic!("{error}: {}", String::from_utf8_lossy(&output.stdout)));
    let reports = all["reports"].as_array().expect("reports");
    let laws: Vec<&str> = reports
        .iter()
        .map(|report| report["controller"].as_str().unwrap())
        .collect();
    assert_eq!(laws, LAWS, "{all}");
    for report in reports {
        assert_eq!(report["steps"], 40_000, "{report}");
        assert!(
            report["metrics"]["x"]["max"].as_f64().unwrap() > 0.0,
            "{report}"
        );
    }
    assert_eq!(all["failed"], serde_json::json!([]));
    // The paper's own figures ride along, labelled, beside the law of their class.
    let paper = all["paper"].as_array().expect("paper");
    let fftc = paper
        .iter()
        .find(|column| column["law"] == "FFTC")
        .expect("the paper's FFTC column");
    assert_eq!(fftc["beside"], "fftc");
    assert!(fftc["source"]
        .as_str()
        .unwrap()
        .contains("not a run of ours"));
    assert_eq!(fftc["x"]["norm"], 507.87);
    assert_eq!(fftc["x"]["mean"], 0.601);
    assert_eq!(fftc["y"]["norm"], 559.41);
    assert_eq!(fftc["psi"]["max"], 0.103);
    assert_eq!(fftc["combined"]["norm"], 756.26);
    assert_eq!(fftc["combined"]["mean"], 0.4372);

    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("compare");
    compare(&["--out", out.to_str().unwrap(), "--no-figures"]);
    for (law, printed) in LAWS.iter().zip(reports) {
        let text = std::fs::read_to_string(out.join(law).join("report.json"))
            .unwrap_or_else(|error| panic!("{law}: {error}"));
        let mut written: serde_json::Value = serde_json::from_str(&text).unwrap();
        let mut printed = printed.clone();
        for report in [&mut written, &mut printed] {
            let object = report.as_object_mut().unwrap();
            object.remove("wall_time_s");
            object.remove("realtime_factor");
        }
        assert_eq!(written, printed, "{law}");
        let trace = std::fs::read_to_string(out.join(law).join("trace.csv")).unwrap();
        assert!(trace.lines().count() > 10, "{law}: {trace}");
    }
}

/// The paper's figures 9-12 (path, errors, velocities, control efforts of its comparator) are
/// drawn for every law: `--compare --out DIR` writes each law's six figures in `DIR/LAW/`.
#[test]
fn compare_with_out_draws_every_laws_figures() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("compare");
    compare(&[
        "--out",
        out.to_str().unwrap(),
        "--set",
        "run.trace_every=200",
    ]);
    for law in LAWS {
        for figure in [
            "fig3_path.png",
            "fig4_errors.png",
            "fig5_sliding_surfaces.png",
            "fig6_velocities.png",
            "fig7_gains.png",
            "fig8_control.png",
        ] {
            let path = out.join(law).join(figure);
            let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(
                bytes.len() > 10_000 && bytes.starts_with(b"\x89PNG"),
                "{}: {} bytes",
                path.display(),
                bytes.len()
            );
        }
    }
}

/// On the paper's scenario the table of `--compare` is followed by Table 1 for every law,
/// the paper's own figures for its DL-ASMC and its FFTC each in the row under ours, labelled.
#[test]
fn compare_shows_our_fftc_beside_the_papers_labelled_fftc() {
    let output = compare(&[]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    let header = lines
        .iter()
        .position(|line| line.starts_with("Table 1 after 30 s"))
        .unwrap_or_else(|| panic!("no Table 1: {stdout}"));
    assert!(
        lines[header].contains("the paper's figures for its own implementations, not runs of ours"),
        "{stdout}"
    );
    let table = &lines[header..];
    let ours = table
        .iter()
        .position(|line| line.trim_start().starts_with("fftc "))
        .unwrap_or_else(|| panic!("no fftc row: {stdout}"));
    assert_eq!(
        table[ours + 1].split_whitespace().collect::<Vec<_>>(),
        [
            "[paper]", "FFTC", "507.87", "/", "0.601", "/", "1.039", "559.41", "/", "0.688", "/",
            "1.000", "32.57", "/", "0.0230", "/", "0.103", "756.26", "/", "0.4372"
        ],
        "{stdout}"
    );
    // Our row carries our own numbers (the 40 s run's), not the paper's.
    assert!(!table[ours].contains("507.87"), "{stdout}");
    let dlasmc = table
        .iter()
        .position(|line| line.trim_start().starts_with("dlasmc "))
        .unwrap();
    assert!(
        table[dlasmc + 1].contains("[paper] DL-ASMC")
            && table[dlasmc + 1].contains("34.8379 / 0.0377 / 0.1198"),
        "{stdout}"
    );
    // The first table has our fftc row too.
    assert!(
        lines[..header].iter().any(|line| line.starts_with("fftc ")),
        "{stdout}"
    );
}

#[test]
fn sim_trace_is_written_by_the_hil_personality_too() {
    let dir = tempfile::tempdir().unwrap();
    let trace = dir.path().join("track.csv");
    let scenario = root().join("missions/paper_circle.toml");
    let mut sim = common::child::Child::spawn(&[
        "sim",
        "--vehicle",
        scenario.to_str().unwrap(),
        "--listen",
        "127.0.0.1:0",
        "--realtime",
        "--speedup",
        "20",
        "--duration",
        "2",
        "--trace",
        trace.to_str().unwrap(),
    ]);
    let plant = sim.bound_address();
    // Any frame makes us its peer and starts the clock; no setpoint: the thrusters stay at zero.
    let autopilot = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut encoder = Encoder::new(1, 1);
    let mut hello = Vec::new();
    encoder.encode(
        &MavMessage::HEARTBEAT(auvpilot_dialect::auvpilot::HEARTBEAT_DATA::default()),
        &mut hello,
    );
    autopilot.send_to(&hello, plant).unwrap();
    let ended = sim.wait_for(Duration::from_secs(20), |line| {
        line.contains("sim stats:").then_some(())
    });
    assert!(ended.is_some(), "{}", sim.stderr());
    sim.terminate();
    let text = std::fs::read_to_string(&trace).unwrap_or_else(|error| panic!("{error}"));
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t_s,north_m,east_m,yaw_rad"));
    let rows: Vec<Vec<f64>> = lines
        .map(|line| line.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    // 10 Hz of plant time over 2 s, from the scenario's initial pose (0, 110, 0), at rest.
    assert!(
        (19..=21).contains(&rows.len()),
        "{} rows: {text}",
        rows.len()
    );
    assert_eq!(rows[0], [0.0, 0.0, 110.0, 0.0], "{text}");
    assert!((rows[10][0] - 1.0).abs() < 1e-6, "{text}");
}

/// A plant that never stepped (no autopilot ever spoke to it) says so when stopped, instead of
/// printing zero errors as if it had flown perfectly.
#[test]
fn a_sim_that_never_ran_says_so_instead_of_printing_zeros() {
    let scenario = root().join("missions/bluerov2_realistic.toml");
    let mut sim = common::child::Child::spawn(&[
        "sim",
        "--vehicle",
        scenario.to_str().unwrap(),
        "--listen",
        "127.0.0.1:0",
        "--realtime",
    ]);
    let _ = sim.bound_address();
    std::thread::sleep(Duration::from_millis(300));
    sim.terminate();
    let stdout = sim.stdout();
    assert!(
        stdout.contains("truth: no figures, the plant never stepped"),
        "{stdout}"
    );
    assert!(!stdout.contains("radial error rms 0.0000"), "{stdout}");
}

/// A campaign of `runs` full-length paper runs (600 s each: a fraction of a second apiece).
fn long_campaign(dir: &Path, runs: usize) -> PathBuf {
    let seeds: Vec<String> = (1..=runs).map(|seed| seed.to_string()).collect();
    let text = format!(
        "name = \"stoppable\"\nscenario = {:?}\n\n[variations]\nseed = [{}]\n",
        root()
            .join("missions/paper_circle.toml")
            .display()
            .to_string(),
        seeds.join(", ")
    );
    let path = dir.join("stoppable.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_campaign_stopped_by_sigint_writes_the_runs_that_finished_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let campaign = long_campaign(dir.path(), 64);
    let out = dir.path().join("out");
    let run = common::child::Child::spawn(&[
        "campaign",
        campaign.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--jobs",
        "1",
        "--no-figure",
    ]);
    let started = run.wait_for(Duration::from_secs(20), |line| {
        line.contains("campaign stoppable: 64 runs").then_some(())
    });
    assert!(started.is_some(), "{}", run.stderr());
    // 64 runs on one thread take several seconds: stop it well before the end.
    std::thread::sleep(Duration::from_millis(1500));
    run.signal("INT");
    let said = run.wait_for(Duration::from_secs(30), |line| {
        let rest = line.split("INTERRUPTED by SIGINT: ").nth(1)?;
        rest.split(' ').next()?.parse::<usize>().ok()
    });
    let finished = said.unwrap_or_else(|| panic!("{}", run.stderr()));
    assert!(finished < 64, "{}", run.stderr());
    let summary = std::fs::read_to_string(out.join("summary.txt")).unwrap();
    assert!(
        summary.starts_with(&format!(
            "INTERRUPTED by SIGINT: {finished} of 64 runs finished; the others did not run\n"
        )),
        "{summary}"
    );
    let csv = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    assert_eq!(csv.lines().count(), finished + 1, "{csv}");
    let runs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("runs.json")).unwrap()).unwrap();
    assert_eq!(runs["interrupted"]["finished_runs"], finished);
    assert_eq!(runs["rows"].as_array().unwrap().len(), finished);
    let stderr = run.stderr();
    assert!(
        stderr.contains("error: INTERRUPTED by SIGINT")
            && stderr.contains("wrote the finished runs"),
        "{stderr}"
    );
}

#[test]
fn a_campaign_whose_out_is_a_file_is_refused_before_it_runs() {
    let dir = tempfile::tempdir().unwrap();
    let campaign = long_campaign(dir.path(), 64);
    let out = dir.path().join("results.txt");
    std::fs::write(&out, "keep me").unwrap();
    let output = common::campaign_command()
        .arg(&campaign)
        .args(["--out", out.to_str().unwrap(), "--jobs", "1"])
        .output()
        .unwrap();
    let stderr = fails_saying_once(&output, "exists and is not a directory");
    assert!(stderr.contains(&out.display().to_string()), "{stderr}");
    // Refused before the runs: not even the start line.
    assert!(!stderr.contains("64 runs"), "{stderr}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "keep me");
}

/// `sitl ... | head -1`: a reader that goes away before the report is written ends the output
/// quietly, exit 0, no panic (`print!` panicked on the broken pipe).
#[test]
fn a_closed_stdout_ends_the_report_quietly() {
    for extra in [&[][..], &["--json"][..], &["--compare"][..]] {
        let mut child = auvpilot()
            .arg("sitl")
            .arg(root().join("missions/paper_circle.toml"))
            .args(["--set", "run.duration_s=40"])
            .args(extra)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Closed before the run (tens of milliseconds) can have written anything.
        drop(child.stdout.take());
        let output = child.wait_with_output().unwrap();
        let stderr = stderr_of(&output);
        assert!(output.status.success(), "{extra:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{extra:?}: {stderr}");
    }
}
