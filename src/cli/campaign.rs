//! `auvpilot campaign CAMPAIGN.toml [--out DIR] [--shard I/N] [--jobs N] [--set KEY=VALUE]`
//! and `auvpilot campaign merge PART... --out DIR`.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use auvpilot::campaign::{
    self, merge_parts, part_file_name, read_part, render_table, CampaignPart, CampaignPlan, RunRow,
    Shard,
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
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// Worker threads (default: one per core).
    #[arg(long, value_name = "N")]
    pub jobs: Option<usize>,
    /// Override a value of every run's scenario (after the campaign's own `set`), repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Skip drawing campaign.png.
    #[arg(long)]
    pub no_figure: bool,
}

#[derive(Debug, Subcommand)]
pub enum CampaignCommand {
    /// Join the parts that `--shard` runs wrote into one table, CSV and figure.
    Merge(MergeArgs),
}

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The part-I-of-N.json files, one per shard, in any order.
    #[arg(required = true)]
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
    let shard = match &args.shard {
        Some(text) => text.parse::<Shard>()?,
        None => Shard::ALL,
    };
    let plan = CampaignPlan::load(&path, &args.overrides)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| Path::new("campaign_results").join(&plan.name));
    let selected = plan
        .runs
        .iter()
        .filter(|run| shard.contains(run.index))
        .count();
    let pool = campaign::thread_pool(args.jobs.unwrap_or(0))?;
    eprintln!(
        "campaign {}: {} runs{} on {} threads",
        plan.name,
        selected,
        if shard == Shard::ALL {
            String::new()
        } else {
            format!(" (shard {shard} of {} runs)", plan.runs.len())
        },
        pool.current_num_threads()
    );
    let bar = progress_bar(selected, &plan.name);
    let on_done = |_row: &RunRow| {
        if let Some(bar) = &bar {
            bar.inc(1);
        }
    };
    let started = std::time::Instant::now();
    let rows = campaign::run_campaign(&plan, shard, &pool, &on_done);
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let rows = rows?;
    let wall_time_s = started.elapsed().as_secs_f64();
    let run_time_s: f64 = rows.iter().map(|row| row.wall_time_s).sum();
    let part = CampaignPart::new(&plan, shard, rows);
    print!("{}", render_table(&part.campaign, &part.rows));
    eprintln!(
        "{} runs in {wall_time_s:.2} s wall time ({run_time_s:.2} s of run time)",
        part.rows.len()
    );
    if shard == Shard::ALL {
        report_written(&campaign::write_results(&out, &part, !args.no_figure)?);
    } else {
        campaign::create_dir(&out)?;
        let part_path = out.join(part_file_name(shard));
        campaign::write_part(&part_path, &part)?;
        report_written(&[part_path]);
    }
    Ok(())
}

fn run_merge(args: MergeArgs) -> anyhow::Result<()> {
    let parts = args
        .parts
        .iter()
        .map(|path| Ok((path.clone(), read_part(path)?)))
        .collect::<Result<Vec<_>, campaign::CampaignError>>()?;
    let merged = merge_parts(parts)?;
    print!("{}", render_table(&merged.campaign, &merged.rows));
    report_written(&campaign::write_results(
        &args.out,
        &merged,
        !args.no_figure,
    )?);
    Ok(())
}

fn report_written(paths: &[PathBuf]) {
    for path in paths {
        eprintln!("wrote {}", path.display());
    }
}
