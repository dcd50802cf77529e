//! `auvpilot campaign`, through the real binary on small campaigns written to a temporary
//! directory: determinism, shards and merge, divergence as a row, and bad input named.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BINARY: &str = env!("CARGO_BIN_EXE_auvpilot");

fn paper_scenario() -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("missions/paper_circle.toml")
        .display()
        .to_string()
}

/// A campaign on the paper scenario, shortened to 60 s (metrics from 30 s) so the suite stays
/// fast; `set` and `variations` are TOML lines.
fn write_campaign(dir: &Path, file: &str, set: &[&str], variations: &str) -> PathBuf {
    let mut all_set = vec![
        "guidance.join_time_s=20",
        "run.duration_s=60",
        "run.metric_start_s=30",
    ];
    all_set.extend_from_slice(set);
    let set_list = all_set
        .iter()
        .map(|s| format!("{s:?}"))
        .collect::<Vec<_>>()
        .join(", ");
    let text = format!(
        "name = \"small\"\nscenario = {:?}\nset = [{set_list}]\n\n[variations]\n{variations}\n",
        paper_scenario()
    );
    let path = dir.join(file);
    std::fs::write(&path, text).expect("write the campaign");
    path
}

/// 2 controllers x 2 noise levels x 2 loss rates x 2 seeds = 16 runs.
const SIXTEEN: &str = "controller = [\"dlasmc\", \"ci-dlasmc\"]\nnoise_level = [0.0, 1.0]\nsample_loss_rate = [0.0, 0.2]\nseed = [1, 2]\n";

fn campaign(args: &[&str]) -> Output {
    Command::new(BINARY)
        .arg("campaign")
        .args(args)
        .output()
        .expect("run auvpilot")
}

fn ok(output: Output) -> Output {
    assert!(
        output.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    );
    output
}

fn text(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|error| panic!("{}: {error}", path.display()))
}

fn s(path: &Path) -> &str {
    path.to_str().expect("temporary paths are UTF-8")
}

#[test]
fn the_same_campaign_twice_gives_identical_tables() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = write_campaign(dir.path(), "c.toml", &[], SIXTEEN);
    let (first, second) = (dir.path().join("first"), dir.path().join("second"));
    let out_first = ok(campaign(&[s(&file), "--out", s(&first)]));
    // One thread the second time: the thread count must not change a digit.
    let out_second = ok(campaign(&[s(&file), "--out", s(&second), "--jobs", "1"]));
    assert_eq!(out_first.stdout, out_second.stdout, "printed tables differ");
    for name in ["summary.csv", "summary.txt"] {
        assert_eq!(
            text(&first.join(name)),
            text(&second.join(name)),
            "{name} differs"
        );
    }
    let csv = text(&first.join("summary.csv"));
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 17, "header + 16 rows:\n{csv}");
    assert!(lines[0].starts_with("index,controller,"), "{}", lines[0]);
    for (index, line) in lines[1..].iter().enumerate() {
        assert!(line.starts_with(&format!("{index},")), "row order: {line}");
        assert!(line.contains(",ok,false,"), "every run finishes: {line}");
    }
    // The variations reached the runs: noise makes the wrench chatter, so its TV differs
    // between CI-DL-ASMC's noise-free run (8) and its noisy one (12).
    let tv = |line: &str| -> f64 {
        line.split(',')
            .nth(19)
            .expect("tv column")
            .parse()
            .expect("a number")
    };
    assert!(
        tv(lines[9]) < 100.0 && tv(lines[13]) > 1000.0,
        "{}\n{}",
        lines[9],
        lines[13]
    );
    let png = std::fs::read(first.join("campaign.png")).expect("the figure");
    assert!(png.starts_with(b"\x89PNG"), "campaign.png is a PNG");
    let stdout = String::from_utf8_lossy(&out_first.stdout);
    assert!(
        stdout.contains("campaign small: 16 runs, 0 diverged"),
        "{stdout}"
    );
}

#[test]
fn shards_merge_into_the_unsharded_table() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = write_campaign(dir.path(), "c.toml", &[], SIXTEEN);
    let whole = dir.path().join("whole");
    let parts = dir.path().join("parts");
    let merged = dir.path().join("merged");
    ok(campaign(&[s(&file), "--out", s(&whole)]));
    ok(campaign(&[s(&file), "--out", s(&parts), "--shard", "2/2"]));
    ok(campaign(&[s(&file), "--out", s(&parts), "--shard", "1/2"]));
    let (part1, part2) = (
        parts.join("part-1-of-2.json"),
        parts.join("part-2-of-2.json"),
    );
    ok(campaign(&[
        "merge",
        s(&part2),
        s(&part1),
        "--out",
        s(&merged),
    ]));
    for name in ["summary.csv", "summary.txt"] {
        assert_eq!(
            text(&whole.join(name)),
            text(&merged.join(name)),
            "{name}: merged shards differ from the unsharded run"
        );
    }
    assert!(merged.join("campaign.png").exists());

    // A shard missing, or given twice, is named.
    let missing = campaign(&["merge", s(&part1), "--out", s(&dir.path().join("m2"))]);
    assert!(!missing.status.success());
    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert!(stderr.contains("missing shard(s) 2/2"), "{stderr}");
    let twice = campaign(&[
        "merge",
        s(&part1),
        s(&part1),
        "--out",
        s(&dir.path().join("m3")),
    ]);
    assert!(!twice.status.success());
    let stderr = String::from_utf8_lossy(&twice.stderr);
    assert!(stderr.contains("shard 1/2 given twice"), "{stderr}");
    // Parts of another campaign do not mix.
    let other = write_campaign(dir.path(), "other.toml", &[], "seed = [1, 2]");
    let other_parts = dir.path().join("other_parts");
    ok(campaign(&[
        s(&other),
        "--out",
        s(&other_parts),
        "--shard",
        "2/2",
    ]));
    let mixed = campaign(&[
        "merge",
        s(&part1),
        s(&other_parts.join("part-2-of-2.json")),
        "--out",
        s(&dir.path().join("m4")),
    ]);
    assert!(!mixed.status.success());
    let stderr = String::from_utf8_lossy(&mixed.stderr);
    assert!(stderr.contains("fingerprint"), "{stderr}");
}

#[test]
fn a_diverging_run_is_a_row_not_a_failed_campaign() {
    let dir = tempfile::tempdir().expect("tempdir");
    // At dt = 10 ms the paper's law diverges (at about 5.7 s); CI-DL-ASMC does not.
    let file = write_campaign(
        dir.path(),
        "c.toml",
        &["run.dt_s=0.01"],
        "controller = [\"dlasmc\", \"ci-dlasmc\"]",
    );
    let out = dir.path().join("out");
    let output = ok(campaign(&[s(&file), "--out", s(&out)]));
    let csv = text(&out.join("summary.csv"));
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 3, "{csv}");
    assert!(lines[1].starts_with("0,dlasmc,"), "{}", lines[1]);
    assert!(lines[1].contains(",diverged,true,"), "{}", lines[1]);
    assert!(
        lines[1].contains("controller diverged at t = ") && lines[1].contains(" axis"),
        "{}",
        lines[1]
    );
    assert!(lines[2].contains(",ok,false,"), "{}", lines[2]);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("1 diverged"), "{stdout}");
}

fn assert_fails_naming(variations: &str, expected: &[&str]) {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = write_campaign(dir.path(), "bad.toml", &[], variations);
    let output = campaign(&[s(&file), "--out", s(&dir.path().join("out"))]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success(),
        "{variations}: should fail\n{stderr}"
    );
    for needle in expected {
        assert!(
            stderr.contains(needle),
            "{variations}: {needle:?} not in\n{stderr}"
        );
    }
    assert!(
        !dir.path().join("out").exists(),
        "nothing is written for a bad campaign"
    );
}

#[test]
fn an_unknown_controller_is_named() {
    assert_fails_naming(
        "controller = [\"dlasmc\", \"lqr\"]",
        &["variations.controller[1] = \"lqr\"", "unknown controller"],
    );
}

#[test]
fn an_empty_variation_list_is_named() {
    assert_fails_naming(
        "controller = [\"dlasmc\"]\nseed = []",
        &["variations.seed = []", "at least one value"],
    );
}

#[test]
fn a_negative_loss_rate_is_named() {
    assert_fails_naming(
        "sample_loss_rate = [0.0, -0.1]",
        &["variations.sample_loss_rate[1] = -0.1", "[0, 1)"],
    );
}

#[test]
fn an_unknown_key_and_a_bad_shard_are_named() {
    assert_fails_naming("sead = [1, 2]", &["sead"]);
    let dir = tempfile::tempdir().expect("tempdir");
    let file = write_campaign(dir.path(), "c.toml", &[], "seed = [1]");
    let output = campaign(&[s(&file), "--shard", "3/2"]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("--shard 3/2"), "{stderr}");
}

#[test]
fn the_example_campaign_covers_the_spec_stress_cases() {
    // Parsed and expanded only (running it takes half a minute): the stress cases of docs/controller.md
    // are among its runs, for the four controllers.
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("missions/campaign_robustness.toml");
    let plan = auvpilot::campaign::CampaignPlan::load(&path, &[]).expect("the example loads");
    for controller in ["dlasmc", "dlasmc+", "ci-dlasmc", "fixed-smc"] {
        let has = |inertia: f64, speed: f64, amplitude: f64| {
            plan.runs.iter().any(|run| {
                let c = &run.case;
                c.controller.name() == controller
                    && c.nominal_inertia_factor == inertia
                    && c.current_speed_m_s == speed
                    && c.current_direction_deg == 0.0
                    && c.disturbance_amplitude == [amplitude; 3]
            })
        };
        assert!(
            has(1.3, 0.5, 150.0),
            "{controller}: inertia 1.3 M + 0.5 m/s north"
        );
        assert!(has(1.0, 0.0, 450.0), "{controller}: disturbance tripled");
    }
    for run in &plan.runs {
        plan.load_run(run).expect("every run's scenario is valid");
    }
}
