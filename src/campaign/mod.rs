//! Robustness campaigns (`auvpilot campaign CAMPAIGN.toml`): one scenario run under every
//! combination of the listed variations (controller, nominal inertia, current, disturbance,
//! noise, sample loss, seed), the runs spread over all cores with rayon. Each run is the same
//! in-process SITL run as `auvpilot sitl`, so a campaign row and a `sitl` report of the same
//! settings agree to the last digit.
//!
//! Runs are independent and deterministic, so a campaign splits into shards (`--shard I/N`, run
//! index `r` belongs to shard `r % N + 1`) whose JSON parts `merge` joins into exactly the table
//! an unsharded run writes. A batch engine spreads the shards: a Slurm job array or a
//! Kubernetes Indexed Job runs one task per shard, and each task finds its shard and its CPUs
//! in the engine's environment ([`engine`]); there is no scheduler here.

pub mod config;
pub mod engine;
pub mod figure;
pub mod parts;
pub mod summary;

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, LoadedScenario};
use crate::sitl::{run_inprocess, RunOptions, SitlError};
pub use config::{CampaignFile, CampaignPlan, NoiseProfile, RunCase, RunSpec, Variations};
pub use parts::{find_parts, merge_paths, write_atomic};
pub use summary::{
    merge_parts, read_part, render_table, write_csv, CampaignPart, Interrupted, PartSource,
};

/// Why a campaign could not run or be merged. Every message is complete on its own (the
/// underlying error is part of it, not a separate `source`), so it prints once.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    #[error("cannot read {path}: {error}")]
    Io { path: String, error: std::io::Error },
    #[error("cannot write {path}: {error}")]
    Write { path: String, error: std::io::Error },
    #[error("{path}: {message}")]
    Syntax { path: String, message: String },
    #[error("{path}: {message}")]
    Invalid { path: String, message: String },
    /// A `deny_unknown_fields` or type error, with the dotted key.
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{campaign}: base scenario with the campaign's `set`: {error}")]
    Scenario {
        campaign: String,
        error: ConfigError,
    },
    #[error("run {index} ({case}): {error}")]
    RunConfig {
        index: usize,
        case: String,
        error: ConfigError,
    },
    #[error("--shard {given}: {message}")]
    Shard { given: String, message: String },
    /// A batch engine's variable (or `--shard-count`) that does not make a shard, named.
    #[error("{0}")]
    Engine(String),
    #[error("{path}: {message}")]
    Part { path: String, message: String },
    #[error("merge: {0}")]
    Merge(String),
    #[error("drawing {path}: {message}")]
    Figure { path: String, message: String },
    #[error("thread pool: {0}")]
    ThreadPool(String),
}

/// `I/N`: the I-th (1-based) of N shards.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// The whole campaign.
    pub const ALL: Shard = Shard { index: 1, count: 1 };

    /// Round-robin, so that every shard gets a mix of controllers and cases (they differ in
    /// cost: a diverging run stops early) and the shards finish at about the same time.
    pub fn contains(&self, run_index: usize) -> bool {
        run_index % self.count == self.index - 1
    }
}

impl FromStr for Shard {
    type Err = CampaignError;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let fail = |message: &str| CampaignError::Shard {
            given: text.to_string(),
            message: message.to_string(),
        };
        let (index, count) = text
            .split_once('/')
            .ok_or_else(|| fail("expected I/N, e.g. 1/4"))?;
        let index: usize = index
            .trim()
            .parse()
            .map_err(|_| fail("I is not a whole number"))?;
        let count: usize = count
            .trim()
            .parse()
            .map_err(|_| fail("N is not a whole number"))?;
        if count == 0 {
            return Err(fail("N must be >= 1"));
        }
        if index == 0 || index > count {
            return Err(fail("I must be in 1..=N"));
        }
        Ok(Shard { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// The numbers of one finished run (Table-1 semantics: errors after `run.metric_start_s`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunMetrics {
    /// Mean |e| per axis: m, m, rad.
    pub mean_error: [f64; 3],
    /// Max |e| per axis: m, m, rad.
    pub max_error: [f64; 3],
    /// Total variation of tau per second: N/s, N/s, N m/s.
    pub tv_tau_per_s: [f64; 3],
    /// Max |tau| over the whole run: N, N, N m.
    pub max_abs_tau: [f64; 3],
    /// Fraction of steps with a thruster clipped.
    pub saturated_fraction: f64,
    /// The realistic loop's figures (absent for the ideal loop).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub realistic_loop: Option<LoopMetrics>,
}

/// What a campaign keeps of a realistic-loop run's figures (the report's `realistic_loop`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoopMetrics {
    /// True radial error on the circle after capture, rms (m).
    pub radial_error_rms_m: f64,
    /// True heading error against the circle's tangent after capture, max (rad).
    pub heading_error_max_rad: f64,
    /// Measurements the navigation filter refused, over those it fused or refused.
    pub refused_fraction: f64,
    /// The largest thruster's command total variation per second (normalised command).
    pub thruster_tv_per_s: f64,
}

impl LoopMetrics {
    pub fn of(figures: &crate::sitl::realistic::LoopFigures) -> Self {
        let seen = figures.messages_fused + figures.rejected;
        LoopMetrics {
            radial_error_rms_m: figures.radial_error_rms_m,
            heading_error_max_rad: figures.heading_error_max_rad,
            refused_fraction: if seen == 0 {
                0.0
            } else {
                figures.rejected as f64 / seen as f64
            },
            thruster_tv_per_s: figures
                .thruster_tv_per_s
                .iter()
                .copied()
                .fold(0.0, f64::max),
        }
    }
}

/// One row of the campaign table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRow {
    /// Position in the full product (the row order).
    pub index: usize,
    pub case: RunCase,
    /// The controller stopped on a diverging or non-finite state.
    pub diverged: bool,
    /// Why the run stopped early (`None` for a run that finished).
    pub error: Option<String>,
    /// `None` when the run stopped early.
    pub metrics: Option<RunMetrics>,
    /// The only field that differs between two runs of the same campaign: it is kept out of the
    /// table and the CSV, which are deterministic.
    pub wall_time_s: f64,
}

impl RunRow {
    pub fn status(&self) -> &'static str {
        match (&self.error, self.diverged) {
            (None, _) => "ok",
            (Some(_), true) => "diverged",
            (Some(_), false) => "failed",
        }
    }
}

/// Runs one scenario; a controller that diverges makes a row, not an error.
fn run_one(run: &RunSpec, loaded: &LoadedScenario) -> RunRow {
    let started = Instant::now();
    let result = run_inprocess(loaded, RunOptions::default());
    let wall_time_s = started.elapsed().as_secs_f64();
    let (diverged, error, metrics) = match result {
        Ok(outcome) => {
            let report = &outcome.report;
            let m = &report.metrics;
            let metrics = RunMetrics {
                mean_error: [m.x.mean, m.y.mean, m.psi.mean],
                max_error: [m.x.max, m.y.max, m.psi.max],
                tv_tau_per_s: report.chattering_tv_per_s,
                max_abs_tau: report.max_abs_tau,
                saturated_fraction: report.saturated_fraction,
                realistic_loop: report.realistic_loop.as_ref().map(LoopMetrics::of),
            };
            (false, None, Some(metrics))
        }
        Err(SitlError::Control(error)) => (true, Some(error.to_string()), None),
        // Not the controller's doing (the vehicle, the transport): recorded, so that one bad run
        // does not throw away the others, but not counted as divergence.
        Err(error) => (false, Some(error.to_string()), None),
    };
    RunRow {
        index: run.index,
        case: run.case.clone(),
        diverged,
        error,
        metrics,
        wall_time_s,
    }
}

/// Runs the runs of `shard` on `pool`, calling `on_done` after each (from the worker threads).
/// Every run's scenario, in every shard, is checked before the first run starts, so a bad
/// variation fails the campaign at once and fails every shard alike. Rows come back in run
/// order, whatever order the threads finished in.
pub fn run_campaign(
    plan: &CampaignPlan,
    shard: Shard,
    pool: &rayon::ThreadPool,
    on_done: &(dyn Fn(&RunRow) + Sync),
) -> Result<Vec<RunRow>, CampaignError> {
    run_campaign_until(plan, shard, pool, on_done, &|| false)
}

/// [`run_campaign`] that starts no more runs once `stop` says so (the runs in progress
/// finish): the rows are then those of the runs that finished, in run order.
pub fn run_campaign_until(
    plan: &CampaignPlan,
    shard: Shard,
    pool: &rayon::ThreadPool,
    on_done: &(dyn Fn(&RunRow) + Sync),
    stop: &(dyn Fn() -> bool + Sync),
) -> Result<Vec<RunRow>, CampaignError> {
    let mut selected: Vec<(&RunSpec, LoadedScenario)> = Vec::new();
    for run in &plan.runs {
        let loaded = plan.load_run(run)?;
        if shard.contains(run.index) {
            selected.push((run, loaded));
        }
    }
    let rows: Vec<Option<RunRow>> = pool.install(|| {
        selected
            .par_iter()
            // One run per task: runs take 0.1-1 s, so splitting finer buys nothing and coarser
            // batches would leave a core idle at the end.
            .with_max_len(1)
            .map(|(run, loaded)| {
                if stop() {
                    return None;
                }
                let row = run_one(run, loaded);
                on_done(&row);
                Some(row)
            })
            .collect()
    });
    Ok(rows.into_iter().flatten().collect())
}

/// A rayon pool of `threads` workers (0 = one per core, or `RAYON_NUM_THREADS`).
pub fn thread_pool(threads: usize) -> Result<rayon::ThreadPool, CampaignError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|index| format!("campaign-{index}"))
        .build()
        .map_err(|error| CampaignError::ThreadPool(error.to_string()))
}

/// The files a finished (or merged) campaign writes into its output directory.
pub const TABLE_FILE: &str = "summary.txt";
pub const CSV_FILE: &str = "summary.csv";
pub const RUNS_FILE: &str = "runs.json";
pub const FIGURE_FILE: &str = "campaign.png";

/// The file name of a shard's part.
pub fn part_file_name(shard: Shard) -> String {
    format!("part-{}-of-{}.json", shard.index, shard.count)
}

/// Every result file is replaced atomically: a merge or a reader never sees half of one.
fn write_file(path: &Path, contents: &[u8]) -> Result<(), CampaignError> {
    write_atomic(path, contents)
}

pub fn create_dir(dir: &Path) -> Result<(), CampaignError> {
    std::fs::create_dir_all(dir).map_err(|error| CampaignError::Write {
        path: dir.display().to_string(),
        error,
    })
}

/// Writes a part (the rows of one shard, or of a whole campaign as shard 1/1) as JSON.
pub fn write_part(path: &Path, part: &CampaignPart) -> Result<(), CampaignError> {
    let text = serde_json::to_string_pretty(part).map_err(|error| CampaignError::Part {
        path: path.display().to_string(),
        message: error.to_string(),
    })?;
    write_file(path, text.as_bytes())
}

/// `--out DIR` before a campaign runs: created if missing, refused if it is a file, so that a
/// long campaign does not end in an error about where to write.
pub fn prepare_out_dir(dir: &Path) -> Result<(), CampaignError> {
    if dir.exists() && !dir.is_dir() {
        return Err(CampaignError::Write {
            path: dir.display().to_string(),
            error: std::io::Error::new(
                std::io::ErrorKind::AlreadyExists,
                "exists and is not a directory (--out names the output directory)",
            ),
        });
    }
    create_dir(dir)
}

/// Writes the table, the CSV, all rows as JSON and (optionally) the figure into `dir`; returns
/// the paths written. The table starts with the part's `interrupted` line, when it has one.
pub fn write_results(
    dir: &Path,
    part: &CampaignPart,
    with_figure: bool,
) -> Result<Vec<PathBuf>, CampaignError> {
    create_dir(dir)?;
    let mut written = Vec::new();
    let table = dir.join(TABLE_FILE);
    let note = part
        .interrupted
        .as_ref()
        .map_or(String::new(), |stop| format!("{stop}\n"));
    let text = note + &render_table(&part.campaign, &part.rows);
    write_file(&table, text.as_bytes())?;
    written.push(table);
    let csv = dir.join(CSV_FILE);
    let mut text = Vec::new();
    write_csv(&mut text, &part.rows).map_err(|error| CampaignError::Write {
        path: csv.display().to_string(),
        error,
    })?;
    write_file(&csv, &text)?;
    written.push(csv);
    let runs = dir.join(RUNS_FILE);
    write_part(&runs, part)?;
    written.push(runs);
    if with_figure {
        let figure = dir.join(FIGURE_FILE);
        figure::write_figure(&figure, &part.campaign, &part.rows).map_err(|message| {
            CampaignError::Figure {
                path: figure.display().to_string(),
                message,
            }
        })?;
        written.push(figure);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_partition() {
        let shard: Shard = "2/3".parse().unwrap();
        assert_eq!(shard, Shard { index: 2, count: 3 });
        assert!(shard.contains(1) && shard.contains(4) && !shard.contains(0));
        for bad in ["0/2", "3/2", "1/0", "1", "a/b"] {
            let error = bad.parse::<Shard>().unwrap_err().to_string();
            assert!(error.contains(bad), "{error}");
        }
        let covered: Vec<usize> = (0..10)
            .filter(|run| (1..=3).any(|i| Shard { index: i, count: 3 }.contains(*run)))
            .collect();
        assert_eq!(covered.len(), 10);
    }
}
