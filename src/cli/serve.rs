//! `auvpilot serve --config FILE`: the service (vehicle link, and the GCS link with `[gcs]` or `--gcs-*`).

use std::path::PathBuf;

use clap::Args;

use super::gcs_flags::GcsFlags;
use auvpilot::service::config::ServiceConfig;
use auvpilot::service::serve_with_gcs;
use auvpilot::state::StateDir;
use auvpilot_core::gcs::GcsConfig;

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Service configuration (TOML), e.g. config/serve.toml.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// The plant's address (host:port), instead of the config's `vehicle_link.plant`.
    #[arg(long, value_name = "ADDR")]
    pub plant: Option<String>,
    /// Fly this scenario (relative to the working directory) instead of the config's
    /// `scenario`.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    #[command(flatten)]
    pub gcs: GcsFlags,
    /// MAVLink 2 signing of the vehicle link with the key in FILE (the simulator gets the same
    /// with `sim --signing-key-file`); overrides `[vehicle_link] signing_key_file`.
    #[arg(long, value_name = "FILE")]
    pub vehicle_signing_key_file: Option<PathBuf>,
    #[command(flatten)]
    pub state: StateFlags,
    /// Run the control loop under SCHED_FIFO at this priority (1-99), as an autopilot's main
    /// loop runs on Linux; the state writer and the log threads stay at the normal priority.
    /// Needs root or CAP_SYS_NICE.
    #[arg(long, value_name = "PRIORITY", value_parser = clap::value_parser!(i32).range(1..=99))]
    pub realtime_priority: Option<i32>,
}

/// Where parameters and missions set from the ground are kept (`serve`, `sitl --realtime`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct StateFlags {
    /// Keep parameters set from the ground, the stored mission and the signing timestamp in
    /// this directory (created if needed); at start they win over the configuration's.
    /// `serve`: default `state/` next to the configuration file; `sitl`: none.
    #[arg(long, value_name = "DIR")]
    pub state_dir: Option<PathBuf>,
    /// Start from the configuration: move the persisted parameters and mission aside first
    /// (as NAME.reset-N in the state directory).
    #[arg(long)]
    pub reset_state: bool,
}

/// With a state directory the signing timestamp is one of its records
/// (`DIR/signing_timestamp`), unless the configuration names its own `timestamp_file`.
pub fn keep_signing_timestamp_in(state: Option<&StateDir>, gcs: Option<&mut GcsConfig>) {
    let (Some(dir), Some(gcs)) = (state, gcs) else {
        return;
    };
    if let Some(signing) = gcs.signing.as_mut() {
        if signing.timestamp_file.is_none() {
            signing.use_state_dir(dir.path());
        }
    }
}

impl StateFlags {
    /// Opens the state directory (`default` when no --state-dir), after --reset-state.
    pub fn open(&self, default: Option<PathBuf>) -> anyhow::Result<Option<StateDir>> {
        let Some(path) = self.state_dir.clone().or(default) else {
            if self.reset_state {
                anyhow::bail!("--reset-state needs --state-dir");
            }
            return Ok(None);
        };
        let dir = StateDir::open(path)?;
        if self.reset_state {
            for moved in dir.reset(&auvpilot::state::FROM_CONFIG)? {
                auvpilot::runtime::say(format_args!("--reset-state: moved {}", moved.display()));
            }
        }
        Ok(Some(dir))
    }
}

pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let mut loaded = ServiceConfig::load_with_scenario(&args.config, args.scenario.as_deref())?;
    if let Some(plant) = &args.plant {
        // Checked as the config's key is; only the plant address changes.
        let mut link = loaded.config.vehicle_link.clone();
        link.plant = plant.clone();
        let resolved = link
            .resolve()
            .map_err(|message| anyhow::anyhow!("--plant: {message}"))?;
        loaded.link.plant = resolved.plant;
        loaded.config.vehicle_link = link;
    }
    if let Some(path) = &args.vehicle_signing_key_file {
        loaded.link.signing_key_file = Some(path.clone());
    }
    let mut gcs = args.gcs.apply(loaded.config.gcs.clone());
    if let Some(gcs) = &gcs {
        gcs.validate()
            .map_err(|message| anyhow::anyhow!("GCS link: {message}"))?;
    }
    let default_dir = args
        .config
        .parent()
        .map(|parent| parent.join("state"))
        .unwrap_or_else(|| PathBuf::from("state"));
    let state = args.state.open(Some(default_dir))?;
    keep_signing_timestamp_in(state.as_ref(), gcs.as_mut());
    if let Some(priority) = args.realtime_priority {
        auvpilot::runtime::realtime_priority(priority)
            .map_err(|error| anyhow::anyhow!("--realtime-priority: {error}"))?;
    }
    serve_with_gcs(&loaded, gcs, state)?;
    Ok(())
}
