//! The CSV files are byte for byte what earlier releases wrote (header names, column order,
//! float text): tools that read them must not notice the writer changed. The reference files
//! in tests/data/output were written by the hand-written writers these replaced.

mod common;

use std::path::Path;

use common::root;

fn run(args: &[&str]) {
    let output = common::auvpilot()
        .args(args)
        .current_dir(root())
        .output()
        .expect("the binary runs");
    common::assert_success(&output);
}

fn assert_same_bytes(written: &Path, reference: &str) {
    let written_bytes = std::fs::read(written).expect("the file was written");
    let reference_bytes =
        std::fs::read(root().join("tests/data/output").join(reference)).expect("the reference");
    if written_bytes != reference_bytes {
        let written_text = String::from_utf8_lossy(&written_bytes);
        let reference_text = String::from_utf8_lossy(&reference_bytes);
        let first = written_text
            .lines()
            .zip(reference_text.lines())
            .position(|(a, b)| a != b);
        panic!(
            "{} differs from {reference} (first differing line {first:?}):\n{}",
            written.display(),
            written_text.lines().take(3).collect::<Vec<_>>().join("\n")
        );
    }
}

#[test]
fn the_trace_csv_is_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    run(&[
        "sitl",
        "missions/paper_circle.toml",
        "--set",
        "run.trace_every=6000",
        "--no-figures",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_same_bytes(&out.join("trace.csv"), "paper_trace_every_6000.csv");
}

#[test]
fn the_campaign_summary_csv_is_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    // At dt = 10 ms the paper's law diverges (a row of empty metrics and an error text);
    // CI-DL-ASMC and the PID finish.
    let campaign = dir.path().join("c.toml");
    std::fs::write(
        &campaign,
        format!(
            "name = \"div\"\nscenario = {:?}\nset = [\"guidance.join_time_s=20\", \"run.duration_s=60\", \"run.metric_start_s=30\", \"run.dt_s=0.01\"]\n\n[variations]\ncontroller = [\"dlasmc\", \"ci-dlasmc\", \"pid\"]\n",
            root().join("missions/paper_circle.toml").display().to_string()
        ),
    )
    .unwrap();
    let out = dir.path().join("out");
    run(&[
        "campaign",
        campaign.to_str().unwrap(),
        "--no-figure",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_same_bytes(
        &out.join("summary.csv"),
        "campaign_three_controllers_dt_10ms.csv",
    );
}
