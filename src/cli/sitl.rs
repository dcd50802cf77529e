//! `auvpilot sitl SCENARIO`: run, print the report, optionally write report.json, trace.csv and
//! figures.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

use super::gcs_flags::GcsFlags;
use auvpilot::config::{LoadedScenario, Scenario};
use auvpilot::output::table::{Align, Column, TextTable};
use auvpilot::sitl::paper::{render_beside_ours, PAPER_COLUMNS};
use auvpilot::sitl::report::write_trace;
use auvpilot::sitl::udp::{run_udp_with_links, UdpPacing};
use auvpilot::sitl::{figures, run_inprocess, RunOptions, RunOutcome};
use auvpilot_core::control::ControllerKind;
use auvpilot_core::validation;

#[derive(Debug, Args)]
pub struct SitlArgs {
    /// Scenario file (TOML), e.g. missions/paper_circle.toml.
    pub scenario: PathBuf,
    /// Write report.json, trace.csv and the figures into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Override the scenario's controller (dlasmc, dlasmc+, ci-dlasmc, fixed-smc, pid, fftc).
    #[arg(long)]
    pub controller: Option<String>,
    /// Run every controller on the scenario and print one table (with --json: one report
    /// per controller; with --out DIR: each controller's outputs in DIR/CONTROLLER/).
    #[arg(long)]
    pub compare: bool,
    /// Override a scenario value by its dotted TOML path (repeatable), e.g. controller.switching=sign.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Print the report as JSON on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Skip drawing figures with --out.
    #[arg(long)]
    pub no_figures: bool,
    /// How the simulator and the autopilot talk: in-process structs, or MAVLink over loopback
    /// UDP sockets (default inproc; udp with --realtime).
    #[arg(long, value_enum)]
    pub transport: Option<Transport>,
    /// Run the plant on the wall clock (over UDP) instead of in lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// With --realtime: this many times faster than the wall clock.
    #[arg(long, default_value_t = 1.0, requires = "realtime")]
    pub speedup: f64,
    /// With --realtime: the GCS link (the vehicle then starts disarmed in MANUAL and waits for
    /// a ground station to upload a mission, arm and start it).
    #[command(flatten)]
    pub gcs: GcsFlags,
    /// Over UDP: sign the vehicle link (simulator <-> service) with the key in FILE.
    #[arg(long, value_name = "FILE")]
    pub vehicle_signing_key_file: Option<PathBuf>,
    /// With the GCS link: parameters and missions set from the ground persist here.
    #[command(flatten)]
    pub state: super::serve::StateFlags,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Transport {
    Inproc,
    Udp,
}

/// The transport and pacing the flags ask for.
fn pacing(args: &SitlArgs) -> anyhow::Result<Option<UdpPacing>> {
    match (args.transport, args.realtime) {
        (Some(Transport::Inproc), true) => {
            anyhow::bail!("--realtime runs over UDP: drop --transport inproc")
        }
        (_, true) => {
            validation::positive("--speedup", args.speedup)?;
            Ok(Some(UdpPacing::Realtime {
                speedup: args.speedup,
            }))
        }
        (Some(Transport::Udp), false) => Ok(Some(UdpPacing::Lockstep)),
        (_, false) => Ok(None),
    }
}

fn load(args: &SitlArgs, controller: Option<&str>) -> anyhow::Result<LoadedScenario> {
    let mut overrides = args.overrides.clone();
    if let Some(name) = controller {
        if ControllerKind::from_name(name).is_none() {
            anyhow::bail!(
                "--controller {name}: unknown controller (known: {})",
                ControllerKind::names()
            );
        }
        overrides.push(format!("controller.kind=\"{name}\""));
    }
    Ok(Scenario::load(&args.scenario, &overrides)?)
}

fn run_with_progress(
    loaded: &LoadedScenario,
    pacing: Option<UdpPacing>,
    gcs: Option<&auvpilot_core::gcs::GcsConfig>,
    vehicle_signing: Option<&auvpilot_dialect::signing::SecretKey>,
    state: Option<auvpilot::state::StateDir>,
) -> anyhow::Result<RunOutcome> {
    let bar = if std::io::stderr().is_terminal() {
        // The planned steps from the first frame on (a bar of length 0 draws as 100 %).
        let scenario = &loaded.scenario;
        let planned_steps = (scenario.run.duration_s / scenario.plant.dt_s).round() as u64;
        let bar = ProgressBar::new(planned_steps.max(1));
        bar.set_style(
            ProgressStyle::with_template("{msg} [{bar:40}] {percent}% {elapsed_precise}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar.set_message(format!(
            "{} / {}",
            loaded.scenario.name,
            loaded.scenario.autopilot.controller.kind.name()
        ));
        Some(bar)
    } else {
        None
    };
    let mut update = |done: u64, total: u64| {
        if let Some(bar) = &bar {
            bar.set_length(total);
            bar.set_position(done);
        }
    };
    let options = RunOptions {
        progress: Some(&mut update),
    };
    let outcome = match pacing {
        None => run_inprocess(loaded, options).map(|outcome| (outcome, None)),
        Some(pacing) => run_udp_with_links(
            loaded,
            pacing,
            options,
            gcs.cloned(),
            vehicle_signing.cloned(),
            state,
        )
        .map(|outcome| (outcome.run.clone(), Some(outcome.link_summary()))),
    };
    if let Some(bar) = &bar {
        bar.finish_and_clear();
    }
    let (outcome, link_summary) = outcome?;
    if let Some(summary) = link_summary {
        // The link's own figures (latency, counters) go to stderr: stdout keeps the report.
        auvpilot::runtime::say(format_args!("{summary}"));
    }
    Ok(outcome)
}

pub fn run(args: SitlArgs) -> anyhow::Result<()> {
    if args.compare {
        return compare(&args);
    }
    let pacing = pacing(&args)?;
    let mut gcs = args.gcs.apply(None);
    if let Some(gcs) = &gcs {
        if !args.realtime {
            anyhow::bail!("--gcs-listen / --gcs-target / --gcs-origin need --realtime");
        }
        gcs.validate()
            .map_err(|message| anyhow::anyhow!("GCS link: {message}"))?;
    }
    if gcs.is_none() && (args.state.state_dir.is_some() || args.state.reset_state) {
        anyhow::bail!(
            "--state-dir / --reset-state need the GCS link (--gcs-listen or --gcs-target)"
        );
    }
    let state = args.state.open(None)?;
    super::serve::keep_signing_timestamp_in(state.as_ref(), gcs.as_mut());
    let loaded = load(&args, args.controller.as_deref())?;
    let vehicle_signing = match &args.vehicle_signing_key_file {
        Some(path) if pacing.is_some() => Some(auvpilot::signing::store::read_key(path)?),
        Some(_) => anyhow::bail!("--vehicle-signing-key-file needs --transport udp or --realtime"),
        None => None,
    };
    let outcome = run_with_progress(
        &loaded,
        pacing,
        gcs.as_ref(),
        vehicle_signing.as_ref(),
        state,
    )?;
    if args.json {
        auvpilot::runtime::announce(serde_json::to_string_pretty(&outcome.report)?)?;
    } else {
        auvpilot::runtime::print_out(outcome.report.render())?;
    }
    if let Some(dir) = &args.out {
        write_outputs(dir, &outcome, !args.no_figures)?;
    }
    Ok(())
}

fn write_outputs(dir: &Path, outcome: &RunOutcome, with_figures: bool) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let report_path = dir.join("report.json");
    std::fs::write(&report_path, serde_json::to_string_pretty(&outcome.report)?)
        .with_context(|| format!("writing {}", report_path.display()))?;
    let trace_path = dir.join("trace.csv");
    write_trace(&trace_path, &outcome.trace)
        .with_context(|| format!("writing {}", trace_path.display()))?;
    auvpilot::runtime::say(format_args!(
        "wrote {} and {}",
        report_path.display(),
        trace_path.display()
    ));
    if with_figures {
        let controller = ControllerKind::from_name(&outcome.report.controller);
        let written = figures::write_figures(dir, &outcome.trace, controller)
            .map_err(|message| anyhow::anyhow!("drawing figures: {message}"))?;
        for path in written {
            auvpilot::runtime::say(format_args!("wrote {}", path.display()));
        }
    }
    Ok(())
}

/// The columns of `--compare`: mean and max |e|, TV of tau and max |tau| per axis.
const COMPARE_COLUMNS: [Column; 13] = [
    ("controller", Align::Left),
    ("mean e_x", Align::Right),
    ("mean e_y", Align::Right),
    ("mean e_p", Align::Right),
    ("max e_x", Align::Right),
    ("max e_y", Align::Right),
    ("max e_p", Align::Right),
    ("TV tau1", Align::Right),
    ("TV tau2", Align::Right),
    ("TV tau3", Align::Right),
    ("max|t1|", Align::Right),
    ("max|t2|", Align::Right),
    ("max|t3|", Align::Right),
];

/// Every controller on the scenario, one table row each (with --json one report each); the
/// controllers whose run failed are listed under the table with the reason. With --out, each
/// law's outputs (report, trace, figures) go to `DIR/<controller>/`. On the paper's scenario
/// the paper's own Table 1 figures follow, each beside our law of its class, labelled as the
/// paper's (in JSON under `paper`).
fn compare(args: &SitlArgs) -> anyhow::Result<()> {
    let pacing = pacing(args)?;
    let mut table = TextTable::new(&COMPARE_COLUMNS);
    let mut reports = Vec::new();
    let mut failures = Vec::new();
    for kind in ControllerKind::ALL {
        let loaded = load(args, Some(kind.name()))?;
        match run_with_progress(&loaded, pacing, None, None, None) {
            Ok(outcome) => {
                if let Some(dir) = &args.out {
                    write_outputs(&dir.join(kind.name()), &outcome, !args.no_figures)?;
                }
                table.row(compare_row(kind.name(), &outcome.report));
                reports.push(outcome.report);
            }
            Err(error) => failures.push((kind.name(), format!("{error:#}"))),
        }
    }
    let paper = reports.iter().any(|report| report.compare_with_paper);
    if args.json {
        let failed: Vec<_> = failures
            .iter()
            .map(|(name, error)| serde_json::json!({"controller": name, "error": error}))
            .collect();
        let paper: Vec<_> = match paper {
            true => PAPER_COLUMNS
                .iter()
                .map(|column| column.to_json())
                .collect(),
            false => Vec::new(),
        };
        let all = serde_json::json!({"reports": reports, "failed": failed, "paper": paper});
        auvpilot::runtime::announce(serde_json::to_string_pretty(&all)?)?;
    } else {
        let listed: String = failures
            .iter()
            .map(|(name, error)| format!("{name} failed: {error}\n"))
            .collect();
        auvpilot::runtime::print_out(format_args!("{}{listed}", table.render("")))?;
        if paper {
            auvpilot::runtime::print_out(render_beside_ours(&reports))?;
        }
    }
    Ok(())
}

fn compare_row(name: &str, report: &auvpilot::sitl::report::Report) -> Vec<String> {
    let m = &report.metrics;
    let mut cells = vec![name.to_string()];
    let fixed = |decimals: usize, values: &[f64]| -> Vec<String> {
        values.iter().map(|v| format!("{v:.decimals$}")).collect()
    };
    cells.extend(fixed(4, &[m.x.mean, m.y.mean, m.psi.mean]));
    cells.extend(fixed(4, &[m.x.max, m.y.max, m.psi.max]));
    cells.extend(fixed(1, &report.chattering_tv_per_s));
    cells.extend(fixed(0, &report.max_abs_tau));
    cells
}
