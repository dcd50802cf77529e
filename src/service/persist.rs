//! The GCS link's state directory records in a running service: restored at start (persisted
//! values win over the configuration's), saved whenever the ground changes a parameter or the
//! mission, before the acknowledgement leaves (so an acknowledged change is never lost).

use std::sync::Arc;

use crate::state::records::{self, GroundParams};
use crate::state::{Loaded, StateDir, StateError, FENCE, MISSION, PARAMS};
use auvpilot_core::gcs::{Changes, Gcs};
use auvpilot_core::guidance::MissionItem;

/// The records of one service.
#[derive(Debug)]
pub struct Persistence {
    dir: StateDir,
    ground: GroundParams,
    pub write_errors: u64,
}

/// What a start brought back.
#[derive(Debug, Default)]
pub struct Restored {
    /// How many parameters the record set.
    pub params: usize,
    /// The stored mission (`Some(empty)`: the ground had cleared it).
    pub mission: Option<Arc<[MissionItem]>>,
}

impl Persistence {
    /// Reads the records into `gcs`; a record that is corrupt, foreign or no longer valid is
    /// moved aside (with a warning in the log) and the configuration's values stay.
    pub fn restore(dir: StateDir, gcs: &mut Gcs) -> Result<(Persistence, Restored), StateError> {
        let mut tunables = gcs.tunables().clone();
        let mut ground = GroundParams::new();
        if let Loaded::Found(payload) = dir.load(PARAMS)? {
            match records::apply_params(&payload, &mut tunables) {
                Ok((applied, skipped)) => {
                    for message in skipped {
                        tracing::warn!("state: {}: {message}", dir.record_path(PARAMS).display());
                    }
                    ground = applied;
                }
                Err(reason) => {
                    dir.set_aside(PARAMS, &reason);
                }
            }
        }
        let mut mission = None;
        if let Loaded::Found(payload) = dir.load(MISSION)? {
            match records::decode_mission(&payload, gcs.config().origin.as_ref()) {
                Ok(restored) => mission = Some(restored),
                Err(reason) => {
                    dir.set_aside(MISSION, &reason);
                }
            }
        }
        if let Loaded::Found(payload) = dir.load(FENCE)? {
            match records::decode_fence(&payload, gcs.config().origin.as_ref()) {
                Ok((items, shape)) => gcs.restore_fence(items, shape),
                Err(reason) => {
                    dir.set_aside(FENCE, &reason);
                }
            }
        }
        let restored = Restored {
            params: ground.len(),
            mission: mission.as_ref().map(|m| m.items.clone()),
        };
        tracing::info!(
            "state: {} parameter(s) and {} from {}",
            restored.params,
            match &mission {
                Some(m) => format!("a mission of {} item(s)", m.raw.len()),
                None => "no mission".to_string(),
            },
            dir.path().display()
        );
        gcs.restore(tunables, mission);
        Ok((
            Persistence {
                dir,
                ground,
                write_errors: 0,
            },
            restored,
        ))
    }

    /// Saves what `changes` says changed, as `gcs` now has it.
    pub fn save(&mut self, changes: &Changes, gcs: &Gcs) -> Result<(), StateError> {
        if !changes.params.is_empty() {
            for index in &changes.params {
                if let Some((name, value)) = records::param_entry(*index, gcs.tunables()) {
                    self.ground.insert(name, value);
                }
            }
            self.write(PARAMS, &records::encode_params(&self.ground))?;
        }
        if changes.mission {
            self.write(MISSION, &records::encode_mission(gcs.mission()))?;
        }
        if changes.fence {
            self.write(FENCE, &records::encode_items(gcs.fence_items()))?;
        }
        Ok(())
    }

    fn write(&mut self, name: &str, payload: &[u8]) -> Result<(), StateError> {
        self.dir.write(name, payload).inspect_err(|_| {
            self.write_errors += 1;
        })
    }

    pub fn dir(&self) -> &StateDir {
        &self.dir
    }
}
