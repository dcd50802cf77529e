//! A 1,024-run campaign on this machine, unsharded and as a 4-task Slurm array plus its merge
//! job on the real one-node cluster the tests use (tests/common/slurm.rs): wall times, the sum of
//! the parts, and the engine's overhead per task. Prints figures; asserts only that the merged
//! table equals the unsharded one.
//!
//!   cargo bench --bench slurm_campaign                  # 3 rounds of 60 s runs (~30 ms each)
//!   cargo bench --bench slurm_campaign -- --rounds=5 --full  # the paper's 600 s runs (~0.25 s)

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

/// The figures of one round.
struct Round {
    whole_wall_s: f64,
    whole_run_s: f64,
    slurm_wall_s: f64,
    task_wall_s: Vec<f64>,
    merge_s: f64,
}

impl Round {
    fn parts_wall_s(&self) -> f64 {
        self.task_wall_s.iter().sum()
    }
    /// With one CPU per task, NODE_CPUS tasks run at once: the parts take at best this long.
    fn ideal_s(&self) -> f64 {
        self.parts_wall_s() / NODE_CPUS as f64
    }
    fn overhead_s(&self) -> f64 {
        self.slurm_wall_s - self.ideal_s() - self.merge_s
    }
}

/// The unsharded campaign, then the same as a Slurm array and merge, then the merge alone.
fn round(cluster: &SlurmCluster, campaign: &Path, dir: &Path) -> Round {
    let whole = dir.join("whole");
    let started = Instant::now();
    let log = run(Command::new(BINARY)
        .arg("campaign")
        .arg(campaign)
        .args(["--jobs", &NODE_CPUS.to_string(), "--no-figure", "--out"])
        .arg(&whole));
    let whole_wall_s = started.elapsed().as_secs_f64();
    let (_, whole_run_s) = times(&log);

    let sharded = dir.join("sharded");
    let submit = Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/slurm/submit.sh");
    let started = Instant::now();
    let ids = cluster.run(
        cluster
            .command(submit.to_str().expect("UTF-8 path"))
            .args(["--tasks", &TASKS.to_string(), "--cpus-per-task", "1"])
            .arg(campaign)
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
    let task_wall_s = (1..=TASKS)
        .map(|task| {
            let log = std::fs::read_to_string(sharded.join(format!("slurm-{}_{task}.out", ids[0])))
                .expect("the task's log");
            times(&log).0
        })
        .collect();
    // The merge on its own, outside Slurm, on the same parts (with the figure, as the job).
    let started = Instant::now();
    run(Command::new(BINARY)
        .args(["campaign", "merge"])
        .arg(&sharded)
        .arg("--out")
        .arg(dir.join("merge-alone")));
    let merge_s = started.elapsed().as_secs_f64();
    Round {
        whole_wall_s,
        whole_run_s,
        slurm_wall_s,
        task_wall_s,
        merge_s,
    }
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn main() {
    let full = std::env::args().any(|arg| arg == "--full");
    // Rounds alternate the two ways, so that a neighbour's load falls on both alike.
    let rounds: usize = std::env::args()
        .find_map(|arg| arg.strip_prefix("--rounds=")?.parse().ok())
        .unwrap_or(3);
    let cluster = SlurmCluster::start();
    let dir = tempfile::tempdir().expect("tempdir");
    let campaign = write_campaign(dir.path(), full);
    println!(
        "1024-run campaign ({} s runs) on {NODE_CPUS} CPUs; {TASKS} Slurm tasks x 1 CPU + the merge job",
        if full { 600 } else { 60 }
    );
    println!("round  unsharded wall (run time)  Slurm sbatch->merged  tasks' walls                   sum    /{NODE_CPUS}  merge  overhead (per task)");
    let mut all = Vec::new();
    for index in 1..=rounds {
        let work = dir.path().join(format!("round-{index}"));
        let r = round(&cluster, &campaign, &work);
        let tasks: Vec<String> = r.task_wall_s.iter().map(|s| format!("{s:5.2}")).collect();
        println!(
            "{index:5}  {:8.2} s ({:6.2} s)      {:8.2} s          {}  {:6.2} {:6.2} {:6.2}  {:5.2} s ({:.2} s)",
            r.whole_wall_s,
            r.whole_run_s,
            r.slurm_wall_s,
            tasks.join(" "),
            r.parts_wall_s(),
            r.ideal_s(),
            r.merge_s,
            r.overhead_s(),
            r.overhead_s() / TASKS as f64
        );
        all.push(r);
    }
    let pick = |f: &dyn Fn(&Round) -> f64| median(all.iter().map(f).collect());
    println!(
        "median: unsharded {:.2} s wall; Slurm {:.2} s from sbatch to the merged table; sum of the parts {:.2} s ({:.2} s {NODE_CPUS} at a time); merge alone {:.2} s; engine overhead {:.2} s in all, {:.2} s per task",
        pick(&|r| r.whole_wall_s),
        pick(&|r| r.slurm_wall_s),
        pick(&|r| r.parts_wall_s()),
        pick(&|r| r.ideal_s()),
        pick(&|r| r.merge_s),
        pick(&|r| r.overhead_s()),
        pick(&|r| r.overhead_s()) / TASKS as f64,
    );
}
