//! `auvpilot campaign CAMPAIGN.toml [--out DIR] [--shard I/N | --shard-count N] [--jobs N]
//! [--set KEY=VALUE]` and `auvpilot campaign merge (DIR | PART...) --out DIR`.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use anyhow::Context;
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use auvpilot::campaign::engine::{self, CpuFacts, EngineEnv};
use auvpilot::campaign::{
    self, merge_paths, part_file_name, render_table, CampaignPart, CampaignPlan, Interrupted,
    RunRow, Shard,
};

#[derive(Debug, Args)]
// `campaign FILE` and `campaign merge ...` share one command: a first word `merge` is the
// sub-command, anything else the campaign file (so a campaign file cannot be named `merge`).
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct CampaignArgs {
    #[command(subcommand)]
    pub command: Option<CampaignCommand>,
    /// Campaign file (TOML), e.g. missions/campaign_robustness.toml.
    #[arg(required = true)]
    pub campaign: Option<PathBuf>,
    /// Output directory (default: campaign_results/NAME).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Run only the I-th of N shards (1-based) and write its part-I-of-N.json, for `merge`.
    /// Default: the shard of a Slurm array task (SLURM_ARRAY_TASK_ID) or of a Kubernetes
    /// Indexed Job pod (JOB_COMPLETION_INDEX), else the whole campaign.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// The number of shards, for an engine's task index: a Kubernetes Job's completions, or a
    /// Slurm array whose task ids are the shard numbers (default: AUVPILOT_SHARD_COUNT).
    #[arg(long, value_name = "N")]
    pub shard_count: Option<usize>,
    /// Worker threads (default: the CPUs granted: SLURM_CPUS_PER_TASK, the cgroup CPU quota,
    /// the CPU affinity; else one per core).
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// Override a value of every run's scenario (after the campaign's own `set`), repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Skip drawing campaign.png.
    #[arg(long)]
    pub no_figure: bool,
    /// Only check the campaign (every run's scenario) and print its size; run nothing. The
    /// engines' submit scripts do this before queueing.
    #[arg(long)]
    pub check: bool,
}

#[derive(Debug, Subcommand)]
pub enum CampaignCommand {
    /// Join the parts that `--shard` runs wrote into one table, CSV and figure.
    Merge(MergeArgs),
}

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// A directory holding the part-I-of-N.json files (every part found is merged), or the
    /// part files themselves, one per shard, in any order.
    #[arg(required = true, value_name = "DIR|PART")]
    pub parts: Vec<PathBuf>,
    /// Output directory.
    #[arg(long, required = true)]
    pub out: PathBuf,
    /// Skip drawing campaign.png.
    #[arg(long)]
    pub no_figure: bool,
}

pub fn run(args: CampaignArgs) -> anyhow::Result<()> {
    match args.command {
        Some(CampaignCommand::Merge(merge)) => run_merge(merge),
        None => run_campaign(args),
    }
}

fn progress_bar(runs: usize, name: &str) -> Option<ProgressBar> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let bar = ProgressBar::new(runs as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg} [{bar:40}] {pos}/{len} runs {elapsed_precise} (eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message(format!("campaign {name}"));
    Some(bar)
}

fn run_campaign(args: CampaignArgs) -> anyhow::Result<()> {
    let path = args
        .campaign
        .context("a campaign file is required (or `merge`)")?;
    let env = EngineEnv::from_process();
    let choice = engine::choose_shard(args.shard.as_deref(), args.shard_count, &env)?;
    let shard = choice.shard;
    let (jobs, jobs_origin) = worker_threads(args.jobs, &env)?;
    let plan = CampaignPlan::load(&path, &args.overrides)?;
    if args.check {
        return check_only(&plan);
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("campaign_results").join(&plan.name));
    let selected = plan
        .runs
        .iter()
        .filter(|run| shard.contains(run.index))
        .count();
    let pool = campaign::thread_pool(jobs)?;
    // Before anything runs: a bad --out fails now, and a signal from now on is seen.
    campaign::prepare_out_dir(&out)?;
    let stopped_by = stop_on_signals()?;
    let sharded = match shard == Shard::ALL {
        true => String::new(),
        false => format!(
            " (shard {shard} of {} runs, from {})",
            plan.runs.len(),
            choice.origin
        ),
    };
    auvpilot::runtime::say(format_args!(
        "campaign {}: {selected} runs{sharded} on {} threads ({jobs_origin})",
        plan.name,
        pool.current_num_threads()
    ));
    let bar = progress_bar(selected, &plan.name);
    let on_done = |_row: &RunRow| {
        if let Some(bar) = &bar {
            bar.inc(1);
        }
    };
    let started = std::time::Instant::now();
    let stop = || stopped_by.get().is_some();
    let rows = campaign::run_campaign_until(&plan, shard, &pool, &on_done, &stop);
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let mut part = CampaignPart::new(&plan, shard, rows?);
    part.interrupted = stopped_by.get().map(|by| Interrupted {
        by: by.to_string(),
        finished_runs: part.rows.len(),
        selected_runs: selected,
    });
    // The results are written even when the table could not be shown.
    let shown = report_run(&part, started.elapsed().as_secs_f64());
    report_written(&write_part_or_results(&out, &part, !args.no_figure)?);
    shown?;
    match &part.interrupted {
        Some(stop) => anyhow::bail!("{stop}: wrote the finished runs to {}", out.display()),
        None => Ok(()),
    }
}

/// The table on stdout, the times on stderr.
fn report_run(part: &CampaignPart, wall_time_s: f64) -> std::io::Result<()> {
    let run_time_s: f64 = part.rows.iter().map(|row| row.wall_time_s).sum();
    auvpilot::runtime::say(format_args!(
        "{} runs in {wall_time_s:.2} s wall time ({run_time_s:.2} s of run time)",
        part.rows.len()
    ));
    auvpilot::runtime::print_out(render_table(&part.campaign, &part.rows))
}

/// The whole campaign's results, or a shard's part. A shard stopped early writes its rows as
/// `interrupted-part-I-of-N.json`, which `merge` does not take: the shard must run again.
fn write_part_or_results(
    out: &Path,
    part: &CampaignPart,
    with_figure: bool,
) -> anyhow::Result<Vec<PathBuf>> {
    if part.shard == Shard::ALL {
        return Ok(campaign::write_results(out, part, with_figure)?);
    }
    let name = part_file_name(part.shard);
    let part_path = match part.interrupted {
        Some(_) => out.join(format!("interrupted-{name}")),
        None => out.join(name),
    };
    campaign::write_part(&part_path, part)?;
    Ok(vec![part_path])
}

/// The first SIGINT or SIGTERM is kept (by name) for the campaign to see: the runs in progress
/// finish, no other starts, and what finished is written. A second one ends the process at
/// once (exit 130).
fn stop_on_signals() -> anyhow::Result<Arc<OnceLock<&'static str>>> {
    let stopped_by = Arc::new(OnceLock::new());
    let runtime = auvpilot::runtime::current_thread()?;
    // Registered now, before the first run, so that an early signal is not lost.
    let first = {
        let _context = runtime.enter();
        auvpilot::runtime::shutdown_signal()?
    };
    let seen = Arc::clone(&stopped_by);
    std::thread::spawn(move || {
        runtime.block_on(async move {
            let name = first.await;
            let _ = seen.set(name);
            auvpilot::runtime::say(format_args!(
                "{name}: finishing the runs in progress, then writing what finished (again to stop at once)"
            ));
            if let Ok(second) = auvpilot::runtime::shutdown_signal() {
                second.await;
                std::process::exit(130);
            }
        })
    });
    Ok(stopped_by)
}

/// `--jobs`, else the CPUs the engine granted; with where the number came from.
fn worker_threads(cli: Option<usize>, env: &EngineEnv) -> anyhow::Result<(usize, String)> {
    if let Some(jobs) = cli {
        return Ok((jobs, "--jobs".to_string()));
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let grant = engine::granted_cpus(env, &CpuFacts::read(), cores)?;
    Ok((grant.cpus, grant.origin))
}

/// `--check`: every run's scenario loads; nothing runs, nothing is written.
fn check_only(plan: &CampaignPlan) -> anyhow::Result<()> {
    for run in &plan.runs {
        plan.load_run(run)?;
    }
    auvpilot::runtime::say(format_args!(
        "campaign {}: {} runs, checked (fingerprint {})",
        plan.name,
        plan.runs.len(),
        plan.fingerprint
    ));
    Ok(())
}

fn run_merge(args: MergeArgs) -> anyhow::Result<()> {
    let merged = merge_paths(&args.parts)?;
    auvpilot::runtime::print_out(render_table(&merged.campaign, &merged.rows))?;
    report_written(&campaign::write_results(
        &args.out,
        &merged,
        !args.no_figure,
    )?);
    Ok(())
}

fn report_written(paths: &[PathBuf]) {
    for path in paths {
        auvpilot::runtime::say(format_args!("wrote {}", path.display()));
    }
}
