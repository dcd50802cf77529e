//! `auvpilot keygen FILE`: a new MAVLink 2 signing key (64 hex digits, mode 0600).

use std::path::PathBuf;

use clap::Args;

#[derive(Debug, Args)]
pub struct KeygenArgs {
    /// Where to write the key; must not exist yet.
    pub file: PathBuf,
}

pub fn run(args: KeygenArgs) -> anyhow::Result<()> {
    auvpilot::signing::store::keygen(&args.file)?;
    // The key itself is never printed: give the file to the ground station.
    auvpilot::runtime::announce(format_args!(
        "wrote a new signing key to {} (mode 0600)",
        args.file.display()
    ))?;
    Ok(())
}
