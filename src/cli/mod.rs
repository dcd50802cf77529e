//! Argument parsing and the subcommands' glue. `anyhow` lives here only.

mod campaign;
mod gcs_flags;
mod identify;
mod keygen;
mod serve;
mod sim;
mod sitl;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "auvpilot",
    version,
    about = "MAVLink autopilot for AUVs: dual-layer adaptive sliding-mode trajectory tracking"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Headless run of a scenario (simulator and autopilot in lockstep) with a report.
    Sitl(sitl::SitlArgs),
    /// Robustness campaign: a scenario under every combination of variations, in parallel.
    Campaign(campaign::CampaignArgs),
    /// The service: fly the plant at the configured address over the MAVLink vehicle link.
    Serve(serve::ServeArgs),
    /// The simulator endpoint: the plant on a MAVLink UDP socket (lockstep or real time).
    Sim(sim::SimArgs),
    /// Write a new MAVLink 2 signing key (64 hex digits, mode 0600) for --signing-key-file.
    Keygen(keygen::KeygenArgs),
    /// A vehicle file from flight logs (system identification), or an excitation plan.
    Identify(identify::IdentifyArgs),
}

pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    // Colour codes only for a terminal: a log file or a pipe gets plain text.
    let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    // A log line that cannot be written (stderr closed: `serve 2>&1 | head -3`) is dropped:
    // the subscriber's default reports it with `eprintln!`, which panics on a closed stderr
    // and would take the service down before its zero-thrust shutdown.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(terminal)
        .log_internal_errors(false)
        .try_init();
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Sitl(args) => sitl::run(args),
        Command::Campaign(args) => campaign::run(args),
        Command::Serve(args) => serve::run(args),
        Command::Sim(args) => sim::run(args),
        Command::Keygen(args) => keygen::run(args),
        Command::Identify(args) => identify::run(args),
    }
}
