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
    /// The plant's address (host:port), instead of the config's `vehicle_link.plant`.
    #[arg(long, value_name = "ADDR")]
    pub plant: Option<String>,
    #[command(flatten)]
    pub gcs: GcsFlags,
}

pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let mut loaded = ServiceConfig::load(&args.config)?;
    if let Some(plant) = &args.plant {
        let mut link = loaded.config.vehicle_link.clone();
        link.plant = plant.clone();
        loaded.link = link
            .resolve()
            .map_err(|message| anyhow::anyhow!("--plant: {message}"))?;
        loaded.config.vehicle_link = link;
    }
    let gcs = args.gcs.apply(loaded.config.gcs.clone());
    if let Some(gcs) = &gcs {
        gcs.validate()
            .map_err(|message| anyhow::anyhow!("GCS link: {message}"))?;
    }
    serve_with_gcs(&loaded, gcs)?;
    Ok(())
}
