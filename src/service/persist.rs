//! The GCS link's state directory records in a running service: restored at start (persisted
//! values win over the configuration's), saved whenever the ground changes a parameter or the
//! mission, by the writer thread ([`super::writer`]), before the acknowledgement leaves (so an
//! acknowledged change is never lost, and the control loop never waits on the disk). A change
//! the disk refuses (full, read-only) is undone and refused to the ground.

use std::collections::VecDeque;
use std::sync::Arc;

use tokio::sync::Notify;

use super::writer::{Job, StateWriter, WriteError};

use crate::state::records::{self, GroundParams};
use crate::state::{Loaded, StateDir, StateError, FENCE, MISSION, PARAMS};
use auvpilot_core::gcs::kept::Kept;
use auvpilot_core::gcs::{Changes, Gcs};
use auvpilot_core::guidance::MissionItem;

/// The records of one service: what the disk holds, and the changes on their way to it.
#[derive(Debug)]
pub struct Persistence {
    dir: StateDir,
    /// The parameters set from the ground, with the changes handed to the writer.
    ground: GroundParams,
    writer: StateWriter,
    next_ticket: u64,
    /// Handed to the writer, not yet reported, in ticket order.
    pending: VecDeque<Pending>,
    /// What the disk holds (as of the last durable job).
    durable: (Kept, GroundParams),
    /// Reports of tickets below this are of jobs refused already.
    refused_below: u64,
    pub write_errors: u64,
}

#[derive(Debug)]
struct Pending {
    ticket: u64,
    changes: Changes,
    /// What the disk holds once this job is durable.
    after: (Kept, GroundParams),
}

/// What became of the changes handed to the writer.
#[derive(Debug)]
pub enum Settled {
    /// The change of this ticket is on the disk: its acknowledgements may leave.
    Durable(u64),
    /// These changes (a failed job and every one after it) could not be kept because of
    /// `cause`: go back to `kept` and refuse them.
    Refused {
        refused: Vec<(u64, Changes)>,
        kept: Box<Kept>,
        cause: String,
    },
}

/// The OS's words for why a job failed ("No space left on device"), without the error number.
fn cause_of(error: &WriteError) -> String {
    match error {
        WriteError::State(StateError::Io { error, .. }) => {
            let text = error.to_string();
            match text.find(" (os error") {
                Some(end) => text[..end].to_string(),
                None => text,
            }
        }
        other => other.to_string(),
    }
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
        let writer = StateWriter::start(dir.clone()).map_err(|error| StateError::Io {
            path: dir.path().display().to_string(),
            error,
        })?;
        let durable = (gcs.kept(), ground.clone());
        Ok((
            Persistence {
                dir,
                ground,
                writer,
                next_ticket: 0,
                pending: VecDeque::new(),
                durable,
                refused_below: 0,
                write_errors: 0,
            },
            restored,
        ))
    }

    /// Hands what `changes` says changed, as `gcs` now has it, to the writer: the ticket the
    /// writer's report will carry ([`Persistence::settle`]).
    pub fn submit(&mut self, changes: Changes, gcs: &Gcs) -> u64 {
        let mut records = Vec::new();
        if !changes.params.is_empty() {
            for index in &changes.params {
                if let Some((name, value)) = records::param_entry(*index, gcs.tunables()) {
                    self.ground.insert(name, value);
                }
            }
            records.push((PARAMS, records::encode_params(&self.ground)));
        }
        if changes.mission {
            records.push((MISSION, records::encode_mission(gcs.mission())));
        }
        if changes.fence {
            records.push((FENCE, records::encode_items(gcs.fence_items())));
        }
        let ticket = self.next_ticket;
        self.next_ticket += 1;
        self.writer.submit(Job { ticket, records });
        self.pending.push_back(Pending {
            ticket,
            changes,
            after: (gcs.kept(), self.ground.clone()),
        });
        ticket
    }

    /// What the writer reported since the last call.
    pub fn settle(&mut self) -> Vec<Settled> {
        let mut settled = Vec::new();
        for report in self.writer.take_reports() {
            if report.ticket < self.refused_below {
                continue; // refused already, with the failure before it
            }
            let Some(pending) = self.pending.pop_front() else {
                continue;
            };
            debug_assert_eq!(pending.ticket, report.ticket, "the writer keeps the order");
            match report.result {
                Ok(()) => {
                    self.durable = pending.after;
                    settled.push(Settled::Durable(pending.ticket));
                }
                Err(error) => settled.push(self.refuse_from(pending, &error)),
            }
        }
        settled
    }

    /// Job `failed` and every one after it are refused; back to what the disk holds.
    fn refuse_from(&mut self, failed: Pending, error: &WriteError) -> Settled {
        self.write_errors += 1;
        tracing::error!("state not saved: {error}");
        let refused = std::iter::once(failed)
            .chain(self.pending.drain(..))
            .map(|pending| (pending.ticket, pending.changes))
            .collect();
        self.ground = self.durable.1.clone();
        self.refused_below = self.next_ticket;
        self.writer.resume();
        Settled::Refused {
            refused,
            kept: Box::new(self.durable.0.clone()),
            cause: cause_of(error),
        }
    }

    /// Notified whenever the writer has a report.
    pub fn waker(&self) -> Arc<Notify> {
        self.writer.waker()
    }

    pub fn dir(&self) -> &StateDir {
        &self.dir
    }
}
