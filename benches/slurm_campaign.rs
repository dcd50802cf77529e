//! A 1,024-run campaign on this machine, unsharded and as a 4-task Slurm array plus its merge
//! job on the real one-node cluster the tests use (tests/common/slurm.rs): wall times, the sum of
//! the parts, and the engine's overhead per task. Prints figures; asserts only that the merged
//! table equals the unsharded one.
//!
//!   cargo bench --bench slurm_campaign            # 60 s runs (about 30 ms each)
//!   cargo bench --bench slurm_campaign -- --full  # the paper's 600 s runs (about 0.25 s each)

#[path = "../tests/common/slurm.rs"]
mod slurm;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use slurm::{SlurmCluster, NODE_CPUS};

const BINARY: &str = env!("CARGO_BIN_EXE_auvpilot");
const TASKS: usize = 4;

/// 2 controllers x 2 noise levels x 2 loss rates x 128 seeds = 1,024 runs.
fn write_campaign(dir: &Path, full: bool) -> PathBuf {
    let scenario = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/paper_circle.toml");
    let set = if full {
        "[\"guidance.join_time_s=20\"]"
    } else {
        "[\"guidance.join_time_s=20\", \"run.duration_s=60\", \"run.metric_start_s=30\"]"
    };
    let seeds: Vec<String> = (1..=128).map(|seed| seed.to_string()).collect();
    let text = format!(
        "name = \"bench1024\"\nscenario = {:?}\nset = {set}\n\n[variations]\ncontroller = [\"dlasmc\", \"ci-dlasmc\"]\nnoise_level = [0.0, 1.0]\nsample_loss_rate = [0.0, 0.2]\nseed = [{}]\n",
        scenario.display().to_string(),
        seeds.join(", ")
    );
    let path = dir.join("bench1024.toml");
    std::fs::write(&path, text).expect("write the campaign");
    path
}

/// `(wall s, run time s)` from the line `N runs in X s wall time (Y s of run time)`.
fn times(log: &str) -> (f64, f64) {
    let line = log
        .lines()
        .find(|line| line.contains(" s wall time ("))
        .unwrap_or_else(|| panic!("no timing line in\n{log}"));
    let number = |after: &str| -> f64 {
        let rest = &line[line.find(after).expect("the marker") + after.len()..];
        rest.split_whitespace()
            .next()
            .and_then(|word| word.parse().ok())
            .expect("a number")
    };
    (number(" runs in "), number(" wall time ("))
}

fn run(command: &mut Command) -> String {
    let output = command.output().expect("run");
    assert!(output.status.success(), "{command:?}: {output:?}");
    String::from_utf8_lossy(&output.stderr).into_owned()
}

fn main() {
    let full = std::env::args().any(|arg| arg == "--full");
    let cluster = SlurmCluster::start();
    let dir = tempfile::tempdir().expect("tempdir");
    let campaign = write_campaign(dir.path(), full);

    let whole = dir.path().join("whole");
    let started = Instant::now();
    let log = run(Command::new(BINARY)
        .arg("campaign")
        .arg(&campaign)
        .args(["--jobs", &NODE_CPUS.to_string(), "--no-figure", "--out"])
        .arg(&whole));
    let whole_wall_s = started.elapsed().as_secs_f64();
    let (_, whole_run_s) = times(&log);

    let sharded = dir.path().join("sharded");
    let submit = Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/slurm/submit.sh");
    let started = Instant::now();
    let ids = cluster.run(
        cluster
            .command(submit.to_str().expect("UTF-8 path"))
            .args(["--tasks", &TASKS.to_string(), "--cpus-per-task", "1"])
            .arg(&campaign)
            .arg(&sharded)
            .env("AUVPILOT", BINARY),
    );
    let ids: Vec<&str> = ids.split_whitespace().collect();
    cluster.wait_finished(&ids, Duration::from_secs(1800));
    let slurm_wall_s = started.elapsed().as_secs_f64();
    for id in &ids {
        for record in cluster.jobs(id) {
            assert_eq!(record.state(), "COMPLETED", "{}", record.name());
        }
    }
    assert!(
        std::fs::read(whole.join("summary.csv")).unwrap()
            == std::fs::read(sharded.join("summary.csv")).unwrap(),
        "the merged summary.csv differs from the unsharded one"
    );

    let mut parts_wall_s = 0.0;
    let mut task_lines = Vec::new();
    for task in 1..=TASKS {
        let log = std::fs::read_to_string(sharded.join(format!("slurm-{}_{task}.out", ids[0])))
            .expect("the task's log");
        let (wall_s, run_s) = times(&log);
        parts_wall_s += wall_s;
        task_lines.push(format!(
            "    task {task}: {wall_s:6.2} s wall in auvpilot ({run_s:.2} s of run time)"
        ));
    }
    // The merge on its own, outside Slurm, on the same parts.
    let started = Instant::now();
    run(Command::new(BINARY)
        .args(["campaign", "merge"])
        .arg(&sharded)
        .arg("--out")
        .arg(dir.path().join("merge-alone")));
    let merge_s = started.elapsed().as_secs_f64();
    // With one CPU per task, NODE_CPUS tasks run at once: the parts could at best take
    // parts_wall_s / NODE_CPUS.
    let ideal_s = parts_wall_s / NODE_CPUS as f64;
    let overhead_s = slurm_wall_s - ideal_s - merge_s;

    println!(
        "1024-run campaign ({} s runs) on {NODE_CPUS} CPUs",
        if full { 600 } else { 60 }
    );
    println!(
        "  unsharded, --jobs {NODE_CPUS}:           {whole_wall_s:7.2} s wall ({whole_run_s:.2} s of run time)"
    );
    println!(
        "  Slurm, {TASKS} tasks x 1 CPU + merge:  {slurm_wall_s:7.2} s from sbatch to merged table"
    );
    for line in task_lines {
        println!("{line}");
    }
    println!(
        "    sum of the parts: {parts_wall_s:.2} s; {NODE_CPUS} at a time: {ideal_s:.2} s; the merge alone (with figure): {merge_s:.2} s"
    );
    println!(
        "  engine overhead: {overhead_s:.2} s in all, {:.2} s per task (scheduling, the dependency, process starts)",
        overhead_s / TASKS as f64
    );
}
