//! `auvpilot serve --config FILE`: the service (vehicle link, and the GCS link with `[gcs]` or `--gcs-*`).

use std::path::PathBuf;

use clap::Args;

use super::gcs_flags::GcsFlags;
use auvpilot::service::config::ServiceConfig;
use auvpilot::service::serve_with_gcs;

#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Service configuration (TOML), e.g. config/serve.toml.
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Fly this scenario (relative to the working directory) instead of the config's
    /// `scenario`.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    #[command(flatten)]
    pub gcs: GcsFlags,
}

pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let loaded = ServiceConfig::load_with_scenario(&args.config, args.scenario.as_deref())?;
    let gcs = args.gcs.apply(loaded.config.gcs.clone());
    if let Some(gcs) = &gcs {
        gcs.validate()
            .map_err(|message| anyhow::anyhow!("GCS link: {message}"))?;
    }
    serve_with_gcs(&loaded, gcs)?;
    Ok(())
}
