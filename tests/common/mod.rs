//! Helpers shared by the integration tests that run the real `auvpilot` binary.
#![allow(dead_code)] // each test crate uses its own subset

use std::path::PathBuf;
use std::process::Command;

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn auvpilot() -> Command {
    Command::new(env!("CARGO_BIN_EXE_auvpilot"))
}

/// `text` of a scenario from `missions/` with its relative vehicle path made absolute, so the
/// scenario can be written anywhere (a temporary directory).
pub fn with_absolute_vehicle(text: &str) -> String {
    text.replace(
        "vehicle = \"../sim/vehicles/paper_auv.toml\"",
        &format!(
            "vehicle = {:?}",
            root()
                .join("sim/vehicles/paper_auv.toml")
                .display()
                .to_string()
        ),
    )
}

/// The paper scenario, ready to be written anywhere.
pub fn paper_text() -> String {
    with_absolute_vehicle(
        &std::fs::read_to_string(root().join("missions/paper_circle.toml")).unwrap(),
    )
}
