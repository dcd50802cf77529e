//! A campaign on a real Slurm: the array job and the dependent merge job that
//! `deploy/slurm/submit.sh` queues, on a one-node cluster this test starts (tests/common/slurm.rs).
//! The merged table must equal the unsharded run's byte for byte, also after a task was killed
//! mid-run and its shard resubmitted alone.

mod common;
#[path = "common/slurm.rs"]
mod slurm;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use slurm::SlurmCluster;

const BINARY: &str = env!("CARGO_BIN_EXE_auvpilot");
const WAIT: Duration = Duration::from_secs(90);

/// 2 controllers x 2 noise levels x 2 loss rates x 4 seeds = 32 full-length (600 s) paper runs,
/// about 0.25 s each: a 4-way shard runs for 2 s, long enough to be killed mid-run.
fn write_campaign(dir: &Path) -> PathBuf {
    let text = format!(
        "name = \"slurm32\"\nscenario = {:?}\n\n[variations]\ncontroller = [\"dlasmc\", \"ci-dlasmc\"]\nnoise_level = [0.0, 1.0]\nsample_loss_rate = [0.0, 0.2]\nseed = [1, 2, 3, 4]\n",
        common::root().join("missions/paper_circle.toml")
    );
    let path = dir.join("slurm32.toml");
    std::fs::write(&path, text).expect("write the campaign");
    path
}

fn submit(cluster: &SlurmCluster, campaign: &Path, out: &Path, extra: &[&str]) -> (String, String) {
    let script = common::root().join("deploy/slurm/submit.sh");
    let stdout = cluster.run(
        cluster
            .command(script.to_str().expect("UTF-8 path"))
            .args(["--tasks", "4"])
            .args(extra)
            .arg(campaign)
            .arg(out)
            .env("AUVPILOT", BINARY),
    );
    let ids: Vec<&str> = stdout.split_whitespace().collect();
    assert_eq!(ids.len(), 2, "submit.sh prints the two job ids: {stdout}");
    (ids[0].to_string(), ids[1].to_string())
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|error| panic!("{}: {error}", path.display()))
}

fn assert_same_results(whole: &Path, merged: &Path) {
    for name in ["summary.csv", "summary.txt"] {
        assert!(
            read(&whole.join(name)) == read(&merged.join(name)),
            "{name}: the Slurm merge differs from the unsharded run"
        );
    }
    assert!(read(&merged.join("campaign.png")).starts_with(b"\x89PNG"));
}

fn assert_all(cluster: &SlurmCluster, job: &str, state: &str, count: usize) {
    let records = cluster.jobs(job);
    assert_eq!(records.len(), count, "job {job}: {records:?}");
    for record in &records {
        assert_eq!(record.state(), state, "job {}: {record:?}", record.name());
    }
}

#[test]
fn a_slurm_array_campaign_merges_into_the_unsharded_table_even_after_a_killed_task() {
    let cluster = SlurmCluster::start();
    let dir = tempfile::tempdir().expect("tempdir");
    let campaign = write_campaign(dir.path());
    let whole = dir.path().join("whole");
    let output = Command::new(BINARY)
        .arg("campaign")
        .arg(&campaign)
        .arg("--out")
        .arg(&whole)
        .output()
        .expect("run auvpilot");
    assert!(output.status.success(), "{output:?}");

    // The array of 4 tasks and the merge after it.
    let first = dir.path().join("first");
    let (array, merge) = submit(&cluster, &campaign, &first, &[]);
    cluster.wait_finished(&[&array, &merge], WAIT);
    assert_all(&cluster, &array, "COMPLETED", 4);
    assert_all(&cluster, &merge, "COMPLETED", 1);
    assert_same_results(&whole, &first);
    let log =
        String::from_utf8_lossy(&read(&first.join(format!("slurm-{array}_3.out")))).into_owned();
    assert!(
        log.contains("8 runs (shard 3/4 of 32 runs, from SLURM_ARRAY_TASK_ID=3, AUVPILOT_SHARD_COUNT=4) on 1 threads (SLURM_CPUS_PER_TASK=1)"),
        "the task took its shard and threads from Slurm:\n{log}"
    );

    // Again, but task 3 is killed while it runs: no part, the merge never runs.
    let second = dir.path().join("second");
    let (array, merge) = submit(&cluster, &campaign, &second, &[]);
    let task_log = second.join(format!("slurm-{array}_3.out"));
    cluster.wait_for("task 3 to start its runs", WAIT, || {
        std::fs::read_to_string(&task_log).is_ok_and(|text| text.contains("shard 3/4"))
    });
    cluster.run(cluster.command("scancel").arg(format!("{array}_3")));
    cluster.wait_finished(&[&array, &merge], WAIT);
    let states: Vec<(String, String)> = cluster
        .jobs(&array)
        .iter()
        .map(|record| (record.name(), record.state().to_string()))
        .collect();
    for task in 1..=4 {
        let expected = if task == 3 { "CANCELLED" } else { "COMPLETED" };
        assert!(
            states.contains(&(format!("{array}_{task}"), expected.to_string())),
            "task {task} should be {expected}: {states:?}"
        );
    }
    assert!(
        !second.join("part-3-of-4.json").exists(),
        "the killed task wrote no part"
    );
    let stray: Vec<_> = std::fs::read_dir(&second)
        .expect("the output directory")
        .flatten()
        .map(|entry| entry.file_name().to_string_lossy().into_owned())
        .filter(|name| name.starts_with('.'))
        .collect();
    assert!(stray.is_empty(), "no temporary files left: {stray:?}");
    let merge_record = &cluster.jobs(&merge)[0];
    assert_eq!(merge_record.state(), "CANCELLED", "{merge_record:?}");
    assert_eq!(merge_record.get("Reason"), "DependencyNeverSatisfied");
    assert!(!second.join("summary.csv").exists());

    // `merge DIR` says what is missing and how to rerun it.
    let partial = Command::new(BINARY)
        .args(["campaign", "merge"])
        .arg(&second)
        .arg("--out")
        .arg(&second)
        .output()
        .expect("run auvpilot");
    assert!(!partial.status.success());
    let stderr = String::from_utf8_lossy(&partial.stderr);
    assert!(
        stderr.contains("missing shard(s) 3/4 of campaign \"slurm32\"")
            && stderr.contains("--array 3"),
        "{stderr}"
    );

    // Shard 3 alone, resubmitted with its merge: the same table as the unsharded run.
    let (array, merge) = submit(&cluster, &campaign, &second, &["--array", "3"]);
    cluster.wait_finished(&[&array, &merge], WAIT);
    assert_all(&cluster, &array, "COMPLETED", 1);
    assert_all(&cluster, &merge, "COMPLETED", 1);
    assert_same_results(&whole, &second);
}
