//! The `auvpilot sitl` command as a user runs it: outputs, schema, and bad input.

mod common;

use std::process::Output;

use auvpilot_dialect::auvpilot::MavModeFlag;
use common::{auvpilot, paper_text, root};

/// Writes `text` as a scenario in a fresh directory and runs `sitl` on it.
fn sitl_on(text: &str, extra: &[&str]) -> (Output, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scenario.toml");
    std::fs::write(&path, text).unwrap();
    let output = auvpilot()
        .arg("sitl")
        .arg(&path)
        .args(extra)
        .output()
        .unwrap();
    (output, dir)
}

fn assert_fails_naming(text: &str, extra: &[&str], needles: &[&str]) {
    let (output, _dir) = sitl_on(text, extra);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success(),
        "expected failure; stderr: {stderr}"
    );
    for needle in needles {
        assert!(
            stderr.contains(needle),
            "stderr does not name {needle:?}: {stderr}"
        );
    }
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn out_writes_report_trace_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let output = auvpilot()
        .args(["sitl"])
        .arg(root().join("missions/paper_circle.toml"))
        .arg("--out")
        .arg(&out)
        .args(["--set", "run.trace_every=1000"])
        .output()
        .unwrap();
    common::assert_success(&output);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        stdout.contains("[34.8379]") && stdout.contains("real time"),
        "{stdout}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    for key in [
        "scenario",
        "controller",
        "dt_s",
        "duration_s",
        "metric_start_s",
        "metrics",
        "chattering_tv_per_s",
        "quiet_window",
        "max_abs_tau",
        "saturated_fraction",
        "wall_time_s",
        "realtime_factor",
    ] {
        assert!(report.get(key).is_some(), "report.json lacks {key}");
    }
    for axis in ["x", "y", "psi"] {
        for stat in ["norm", "mean", "max"] {
            assert!(
                report["metrics"][axis][stat].as_f64().unwrap() > 0.0,
                "{axis}.{stat}"
            );
        }
    }
    for stat in ["norm", "mean", "sigma_max"] {
        assert!(report["metrics"]["combined"][stat].as_f64().unwrap() > 0.0);
    }
    assert_eq!(report["chattering_tv_per_s"].as_array().unwrap().len(), 3);
    assert_eq!(
        report["quiet_window"]["mean_k"].as_array().unwrap().len(),
        3
    );
    assert_eq!(report["quiet_window"]["start_s"].as_f64(), Some(100.0));
    assert_eq!(report["scenario"].as_str(), Some("paper_circle"));
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let lines: Vec<&str> = trace.lines().collect();
    assert!(lines[0].starts_with("t_s,x_m,y_m,psi_rad"));
    // 600 s at 1 kHz, one row in 1000.
    assert_eq!(lines.len(), 1 + 600);
    for figure in [
        "fig3_path.png",
        "fig4_errors.png",
        "fig5_sliding_surfaces.png",
        "fig6_velocities.png",
        "fig7_gains.png",
        "fig8_control.png",
    ] {
        let bytes = std::fs::read(out.join(figure)).unwrap();
        assert!(
            bytes.len() > 10_000 && bytes.starts_with(b"\x89PNG"),
            "{figure}"
        );
    }
}

#[test]
fn controller_flag_and_set_override_the_scenario() {
    let output = auvpilot()
        .arg("sitl")
        .arg(root().join("missions/paper_circle.toml"))
        .args([
            "--controller",
            "fixed-smc",
            "--set",
            "run.duration_s=60",
            "--set",
            "run.dt_s=0.002",
            "--json",
        ])
        .output()
        .unwrap();
    common::assert_success(&output);
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(report["controller"].as_str(), Some("fixed-smc"));
    assert_eq!(report["dt_s"].as_f64(), Some(0.002));
    assert_eq!(report["steps"].as_u64(), Some(30_000));
}

#[test]
fn compare_prints_every_controller() {
    let output = auvpilot()
        .arg("sitl")
        .arg(root().join("missions/paper_circle.toml"))
        .args(["--compare", "--set", "run.duration_s=40"])
        .output()
        .unwrap();
    assert!(output.status.success());
    let stdout = String::from_utf8_lossy(&output.stdout);
    for name in ["dlasmc ", "dlasmc+", "ci-dlasmc", "fixed-smc", "pid"] {
        assert!(
            stdout.lines().any(|line| line.starts_with(name)),
            "{name} missing: {stdout}"
        );
    }
}

#[test]
fn unknown_key_is_named() {
    let text = paper_text().replace("gamma = 400.0", "gamma = 400.0\ngama = 3.0");
    assert_fails_naming(&text, &[], &["controller", "gama"]);
}

#[test]
fn unknown_key_from_set_is_named() {
    assert_fails_naming(
        &paper_text(),
        &["--set", "controller.gamm=3"],
        &["controller", "gamm"],
    );
}

#[test]
fn missing_required_field_is_named() {
    let text = paper_text().replace("radius_m = 100.0\n", "");
    assert_fails_naming(&text, &[], &["mission.items[0]", "radius_m"]);
}

#[test]
fn negative_dt_is_named() {
    let text = paper_text().replace("dt_s = 0.001", "dt_s = -0.001");
    assert_fails_naming(&text, &[], &["run.dt_s = -0.001"]);
}

#[test]
fn alpha_out_of_range_is_named() {
    let text = paper_text().replace("alpha = 0.99", "alpha = 1.3");
    assert_fails_naming(&text, &[], &["controller.alpha = 1.3", "(0, 1)"]);
}

#[test]
fn gain_given_as_a_string_is_named() {
    let text = paper_text().replace("gamma = 400.0", "gamma = \"fast\"");
    assert_fails_naming(&text, &[], &["controller.gamma", "\"fast\""]);
}

#[test]
fn zero_radius_mission_is_named() {
    let text = paper_text().replace("radius_m = 100.0", "radius_m = 0.0");
    assert_fails_naming(&text, &[], &["mission.items[0].radius_m = 0"]);
}

#[test]
fn unknown_controller_flag_is_named() {
    assert_fails_naming(&paper_text(), &["--controller", "lqr"], &["lqr", "dlasmc"]);
}

#[test]
fn diverging_controller_stops_with_time_and_axis() {
    // The paper's law at dt = 10 ms: the discrete gain layers run away (spec, "Discretisation").
    let (output, _dir) = sitl_on(&paper_text(), &["--set", "run.dt_s=0.01"]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains("diverged at t = ") && stderr.contains(" axis"),
        "{stderr}"
    );
    assert!(!stderr.to_lowercase().contains("nan"), "{stderr}");
}

#[test]
fn missing_scenario_file_is_named() {
    let output = auvpilot()
        .args(["sitl", "missions/does_not_exist.toml"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(stderr.contains("does_not_exist.toml"), "{stderr}");
}

#[test]
fn readme_scenario_example_is_valid() {
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let block = readme
        .split("```toml\n")
        .nth(1)
        .and_then(|rest| rest.split("```").next())
        .expect("README has a toml block");
    let text = common::with_absolute_vehicle(block);
    let (output, _dir) = sitl_on(&text, &["--set", "run.duration_s=40", "--json"]);
    common::assert_success(&output);
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(report["controller"].as_str(), Some("ci-dlasmc"));
}

/// The README's sample report is what the binary prints for the paper's scenario (bar the
/// wall-time line, which depends on the machine). On a mismatch the message carries the
/// binary's output to paste into the README.
#[test]
fn readme_sample_report_is_the_binarys_output() {
    let output = auvpilot()
        .args(["sitl", "missions/paper_circle.toml"])
        .current_dir(root())
        .output()
        .unwrap();
    assert!(output.status.success());
    let printed = String::from_utf8(output.stdout).unwrap();
    let expected: String = printed
        .lines()
        .map(|line| {
            if line.starts_with("Wall time") {
                "Wall time ... s for 600000 steps: ...x real time".to_string()
            } else {
                line.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let sample = readme
        .split("<!-- sample report: `auvpilot sitl missions/paper_circle.toml` -->\n```\n")
        .nth(1)
        .and_then(|rest| rest.split("\n```").next())
        .expect("README has the marked sample report");
    assert_eq!(
        sample, expected,
        "README sample differs; the binary prints:\n{expected}"
    );
}

#[test]
fn short_runs_and_other_scenarios_say_what_they_do_not_have() {
    // Shorter than the quiet window: said, not zero means.
    let (output, _dir) = sitl_on(&paper_text(), &["--set", "run.duration_s=40"]);
    assert!(output.status.success());
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(
        text.contains("Quiet window 100-200 s: not reached (the run ended first)"),
        "{text}"
    );
    assert!(!text.contains("mean tau [0.000"), "{text}");
    // Not the paper's scenario (no `compare_with_paper`): no paper values in brackets.
    let (output, _dir) = sitl_on(
        &paper_text(),
        &[
            "--set",
            "run.duration_s=40",
            "--set",
            "run.compare_with_paper=false",
        ],
    );
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(!text.contains("[34.8379]"), "{text}");
    assert!(!text.contains("in brackets"), "{text}");
    let (output, _dir) = sitl_on(&paper_text(), &["--set", "run.duration_s=40"]);
    let text = String::from_utf8_lossy(&output.stdout);
    assert!(
        text.contains("[34.8379]") && text.contains("in brackets"),
        "{text}"
    );
}

#[test]
fn logs_to_a_pipe_carry_no_colour_codes() {
    let output = auvpilot()
        .args([
            "sitl",
            "missions/paper_circle.toml",
            "--set",
            "run.duration_s=5",
        ])
        .args(["--set", "controller.kind=\"nope\""])
        .current_dir(root())
        .env("RUST_LOG", "debug")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !stderr.contains('\u{1b}'),
        "ANSI escape in piped log: {stderr:?}"
    );
}

#[test]
fn serve_config_copied_elsewhere_names_the_resolved_scenario_once() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("serve.toml");
    let original = std::fs::read_to_string(root().join("config/serve.toml")).unwrap();
    std::fs::write(&config, &original).unwrap();
    let output = auvpilot()
        .args(["serve", "--config"])
        .arg(&config)
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    let resolved = dir.path().join("../missions/paper_circle.toml");
    assert!(stderr.contains(&resolved.display().to_string()), "{stderr}");
    assert_eq!(stderr.matches("os error 2").count(), 1, "{stderr}");
    assert!(
        stderr.contains("relative to this file's directory"),
        "{stderr}"
    );
}

#[test]
fn serve_scenario_flag_replaces_the_configs() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("serve.toml");
    let original = std::fs::read_to_string(root().join("config/serve.toml")).unwrap();
    std::fs::write(&config, &original).unwrap();
    let scenario = root().join("missions/paper_circle.toml");
    let mut serve = common::child::Child::spawn(&[
        "serve",
        "--gcs-listen",
        "127.0.0.1:0",
        "--config",
        config.to_str().unwrap(),
        "--state-dir",
        dir.path().join("state").to_str().unwrap(),
        "--scenario",
        scenario.to_str().unwrap(),
    ]);
    // Loaded (the copied config alone fails at once) and serving the given scenario: its GCS
    // link answers with the configuration's start (armed, flying the mission).
    let gcs: std::net::SocketAddr = serve
        .wait_stdout(std::time::Duration::from_secs(20), |line| {
            line.strip_prefix("gcs link listening on ")
                .map(|address| address.trim().parse().unwrap())
        })
        .unwrap_or_else(|| panic!("no gcs address; stderr:\n{}", serve.stderr()));
    let mut ground = common::ground::GroundLink::new(gcs, std::time::Duration::from_millis(200));
    let heartbeat = ground.connect(20, std::time::Duration::from_millis(500));
    serve.terminate();
    let stderr = serve.stderr();
    assert!(
        heartbeat
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
        "{heartbeat:?}\n{stderr}"
    );
    assert!(stderr.contains("serving scenario=paper_circle"), "{stderr}");
}

#[test]
fn realtime_run_stopped_by_sigterm_reports_the_flight_so_far() {
    let dir = tempfile::tempdir().unwrap();
    let child = auvpilot()
        .args([
            "sitl",
            "missions/paper_circle.toml",
            "--realtime",
            "--speedup",
            "40",
        ])
        .args(["--no-figures", "--out"])
        .arg(dir.path())
        .current_dir(root())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // 3 s at 40x: about 120 s flown, less the start-up, which a loaded machine stretches to a
    // second or more (at 20x and 2 s a loaded run once stopped short of the 30 s metric
    // start); far from the 600 s end either way.
    std::thread::sleep(std::time::Duration::from_secs(3));
    let killed = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let output = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains("CUT SHORT by SIGTERM after"), "{stdout}");
    assert!(stdout.contains("Tracking errors after 30 s"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).unwrap())
            .unwrap();
    let flown = report["cut_short"]["flown_s"].as_f64().unwrap();
    assert!(flown > 30.0 && flown < 600.0, "{flown}");
    assert_eq!(report["cut_short"]["by"].as_str(), Some("SIGTERM"));
    // The steps are those flown (1 ms each), not the 600000 planned; the text says the same.
    let steps = report["steps"].as_u64().unwrap();
    assert_eq!(steps, (flown / 0.001).round() as u64, "{report}");
    assert!(stdout.contains(&format!(" for {steps} steps")), "{stdout}");
}

/// On a terminal the run shows a progress bar over the planned steps: its first frame reads 0 %
/// (it once read 100 %, a bar of length 0 until the first update) and it only ever grows. The
/// terminal is a pseudo-terminal from util-linux's `script`.
#[test]
fn the_progress_bar_starts_at_zero_and_only_grows() {
    let binary = env!("CARGO_BIN_EXE_auvpilot");
    let scenario = root().join("missions/paper_circle.toml");
    let command = format!(
        "{binary} sitl {} --set run.duration_s=60",
        scenario.display()
    );
    let output = std::process::Command::new("script")
        .args(["-qfec", &command, "/dev/null"])
        .output()
        .expect("`script` (util-linux) runs the test on a pseudo-terminal: install util-linux");
    assert!(output.status.success(), "{output:?}");
    let terminal = String::from_utf8_lossy(&output.stdout);
    // Each frame: "paper_circle / dlasmc [#####    ] 12% 00:00:00".
    // A frame's percentage is the one followed by the elapsed time ("% 00:00:00"); the
    // report's own percentages are not.
    let percents: Vec<u32> = terminal
        .match_indices("% ")
        .filter(|(at, _)| terminal.as_bytes().get(at + 4) == Some(&b':'))
        .filter_map(|(at, _)| {
            let digits = terminal[..at]
                .rsplit(|c: char| !c.is_ascii_digit())
                .next()?;
            digits.parse().ok()
        })
        .collect();
    assert!(percents.len() >= 2, "no progress frames in {terminal:?}");
    assert_eq!(percents[0], 0, "{percents:?}");
    assert!(
        percents.windows(2).all(|pair| pair[0] <= pair[1]),
        "{percents:?}"
    );
    // The report follows the cleared bar.
    assert!(terminal.contains("Wall time"), "{terminal}");
}
