//! What the service keeps across a restart or a crash: the parameters set from the ground, the
//! stored mission and the signing timestamp, each a record of its own in the state directory
//! (`--state-dir`).
//!
//! - [`record`]: a record's bytes (header, length, CRC-32), without I/O.
//! - [`dir`]: the directory on disk: atomic, durable replacement of a record; corrupt or
//!   foreign files moved aside.
//! - [`records`]: what the parameter and mission records hold, and how they come back at start
//!   (persisted values win over the configuration's).
//! - [`fs`]: the file-system seam every write goes through, and [`simfs`], a simulated disk
//!   that crashes between any two steps and keeps only what was synced (for the tests).
//!
//! Any part of the service that needs a record of its own opens the same [`StateDir`] and
//! picks a name: `StateDir::write(name, bytes)`, `StateDir::load(name)`.

pub mod dir;
pub mod fs;
pub mod record;
pub mod records;
pub mod simfs;

pub use dir::{Loaded, StateDir, StateError};

/// The record of the parameters set from the ground.
pub const PARAMS: &str = "params";
/// The record of the stored mission.
pub const MISSION: &str = "mission";
/// The record of the fence uploaded through the mission protocol.
pub const FENCE: &str = "fence";
/// The record of the signing timestamp.
pub const SIGNING_TIMESTAMP: &str = "signing_timestamp";

/// The records `--reset-state` moves aside: those that stand in for configuration values. (The
/// signing timestamp is not one: it must never go back.)
pub const FROM_CONFIG: [&str; 3] = [PARAMS, MISSION, FENCE];
