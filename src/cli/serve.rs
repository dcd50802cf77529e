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
    /// MAVLink 2 signing of the vehicle link with the key in FILE (the simulator gets the same
    /// with `sim --signing-key-file`); overrides `[vehicle_link] signing_key_file`.
    #[arg(long, value_name = "FILE")]
    pub vehicle_signing_key_file: Option<PathBuf>,
}

pub fn run(args: ServeArgs) -> anyhow::Result<()> {
    let mut loaded = ServiceConfig::load(&args.config)?;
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
    let gcs = args.gcs.apply(loaded.config.gcs.clone());
    if let Some(gcs) = &gcs {
        gcs.validate()
            .map_err(|message| anyhow::anyhow!("GCS link: {message}"))?;
    }
    serve_with_gcs(&loaded, gcs)?;
    Ok(())
}
