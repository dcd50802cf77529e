//! MAVLink 2 signing at a link's edge: the key file, the persisted timestamp, and SETUP_SIGNING.
//!
//! The protocol itself (signatures, replay protection) is the dialect crate's sans-IO
//! [`SigningState`]; this module adds what needs a disk:
//!
//! - **The key**: a file of 64 hex digits on one line (`auvpilot keygen FILE` writes one, mode
//!   0600). A key that SETUP_SIGNING sets is written back to the same file the same way.
//! - **Our timestamp survives a restart, ahead of use**: the stored value is always past every
//!   timestamp we have signed with or accepted. At start we take the stored value (or the wall
//!   clock, if later) and at once store it plus a lease of 30 s; whenever our timestamp comes
//!   within half a lease of the stored one, a new lease is stored before that timestamp is
//!   used. So even after a power cut, and on a vehicle whose clock restarts at 1970, the first
//!   frame after the restart is newer than the last one before it (ArduPilot, too, advances
//!   its stored timestamp at boot). It lives at `DIR/signing_timestamp` with `--state-dir DIR`,
//!   else `[gcs.signing] timestamp_file`, else next to the key file as `KEYFILE.timestamp`.
//! - **SETUP_SIGNING** is obeyed only when it arrived signed with the current key, addressed
//!   to us, while disarmed; an all-zero key (which would turn signing off) is refused.
//!
//! Refused frames never reach the GCS state machine, so they change nothing (not even the
//! peer table); they are counted by cause.

pub mod store;

use std::path::PathBuf;

use auvpilot_dialect::auvpilot::SETUP_SIGNING_DATA;
use auvpilot_dialect::codec::{parse_frame, split_frames, MavMessage};
use auvpilot_dialect::signing::{
    Accepted, SecretKey, SigningState, SigningStats, MSG_SETUP_SIGNING,
};

pub use auvpilot_core::gcs::signing::SigningSettings;

use store::{FileTimestampStore, KeyFileError, TimestampStore};

/// Our timestamp is stored this far ahead of use (30 s in 10 µs units).
pub const TIMESTAMP_LEASE: u64 = 30 * 100_000;

/// Why signing could not start.
#[derive(Debug, thiserror::Error)]
pub enum SigningSetupError {
    #[error(transparent)]
    Key(#[from] KeyFileError),
    #[error("signing timestamp {what}: {message}")]
    Timestamp { what: String, message: String },
}

/// What came of a SETUP_SIGNING.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SetupOutcome {
    Applied,
    Refused(String),
}

/// SETUP_SIGNING counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SetupStats {
    pub applied: u64,
    pub refused_unsigned: u64,
    pub refused_armed: u64,
    pub refused_other: u64,
}

/// The accepted part of one datagram.
#[derive(Debug, Default)]
pub struct Inbound {
    /// The accepted frames, back to back, as they came (signatures included).
    pub accepted: Vec<u8>,
    /// SETUP_SIGNING requests handled (never passed on).
    pub setup: Vec<SetupOutcome>,
}

/// Signing of one link, with its key file and persisted timestamp.
pub struct LinkSigning {
    state: SigningState,
    store: Box<dyn TimestampStore + Send>,
    key_file: PathBuf,
    system_id: u8,
    component_id: u8,
    /// The stored timestamp: every timestamp used so far is below it.
    stored: u64,
    store_errors: u64,
    setup: SetupStats,
}

impl std::fmt::Debug for LinkSigning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LinkSigning")
            .field("key_file", &self.key_file)
            .field("stored", &self.stored)
            .field("stats", &self.state.stats())
            .finish_non_exhaustive()
    }
}

impl LinkSigning {
    /// Reads the key and the stored timestamp (a file as the settings say), advances and
    /// stores it. `now`: the wall clock as a signing timestamp.
    pub fn open(
        settings: &SigningSettings,
        system_id: u8,
        component_id: u8,
        now: u64,
    ) -> Result<LinkSigning, SigningSetupError> {
        let store = FileTimestampStore::new(settings.timestamp_path());
        Self::with_store(settings, Box::new(store), system_id, component_id, now)
    }

    /// [`LinkSigning::open`] with any timestamp store.
    pub fn with_store(
        settings: &SigningSettings,
        mut store: Box<dyn TimestampStore + Send>,
        system_id: u8,
        component_id: u8,
        now: u64,
    ) -> Result<LinkSigning, SigningSetupError> {
        let key = store::read_key(&settings.key_file)?;
        let what = store.describe();
        let stored = store
            .load()
            .map_err(|message| SigningSetupError::Timestamp {
                what: what.clone(),
                message: format!("{message} (remove the file to start from the clock)"),
            })?
            .unwrap_or(0);
        let state = SigningState::new(key, settings.policy(), stored.max(now));
        let mut signing = LinkSigning {
            state,
            store,
            key_file: settings.key_file.clone(),
            system_id,
            component_id,
            stored,
            store_errors: 0,
            setup: SetupStats::default(),
        };
        signing
            .renew(true)
            .map_err(|message| SigningSetupError::Timestamp { what, message })?;
        tracing::info!(
            key_file = %settings.key_file.display(),
            timestamp = signing.state.timestamp(),
            "MAVLink 2 signing on"
        );
        Ok(signing)
    }

    pub fn stats(&self) -> SigningStats {
        self.state.stats()
    }

    pub fn setup_stats(&self) -> SetupStats {
        self.setup
    }

    pub fn state(&self) -> &SigningState {
        &self.state
    }

    /// The stored timestamp (always past every timestamp used).
    pub fn stored_timestamp(&self) -> u64 {
        self.stored
    }

    /// Failed writes of the timestamp.
    pub fn store_errors(&self) -> u64 {
        self.store_errors
    }

    /// Stores a new lease when our timestamp is within half a lease of the stored one
    /// (`force`: always).
    fn renew(&mut self, force: bool) -> Result<(), String> {
        let timestamp = self.state.timestamp();
        if !force && timestamp.saturating_add(TIMESTAMP_LEASE / 2) < self.stored {
            return Ok(());
        }
        let lease = timestamp.saturating_add(TIMESTAMP_LEASE);
        self.store.store(lease)?;
        self.stored = lease;
        Ok(())
    }

    fn renew_or_log(&mut self) {
        if let Err(message) = self.renew(false) {
            self.store_errors += 1;
            tracing::error!(
                "storing the signing timestamp in {}: {message}",
                self.store.describe()
            );
        }
    }

    /// Verifies every frame of one datagram; `now` is the wall clock as a signing timestamp.
    /// SETUP_SIGNING is handled here (and never passed on); `armed` refuses it.
    pub fn inbound(&mut self, bytes: &[u8], now: u64, armed: bool) -> Inbound {
        let mut inbound = Inbound::default();
        for frame in split_frames(bytes).frames {
            let verdict = self.state.verify(&frame, now);
            if frame.message_id() == MSG_SETUP_SIGNING {
                if verdict.is_err() {
                    // Counted; no answer to a refused frame (it changes nothing, sends nothing).
                    self.setup.refused_unsigned += 1;
                } else {
                    let outcome = match parse_frame(&frame) {
                        Ok(MavMessage::SETUP_SIGNING(setup)) => {
                            self.setup_signing(&setup, verdict == Ok(Accepted::Signed), armed)
                        }
                        _ => self.refuse_setup("it does not decode", false),
                    };
                    inbound.setup.push(outcome);
                }
                continue;
            }
            if verdict.is_ok() {
                inbound.accepted.extend_from_slice(frame.bytes);
            }
        }
        self.renew_or_log();
        inbound
    }

    fn refuse_setup(&mut self, why: &str, armed: bool) -> SetupOutcome {
        if armed {
            self.setup.refused_armed += 1;
        } else {
            self.setup.refused_other += 1;
        }
        SetupOutcome::Refused(format!("SETUP_SIGNING refused: {why}"))
    }

    fn setup_signing(
        &mut self,
        setup: &SETUP_SIGNING_DATA,
        signed: bool,
        armed: bool,
    ) -> SetupOutcome {
        if !signed {
            self.setup.refused_unsigned += 1;
            return SetupOutcome::Refused(
                "SETUP_SIGNING refused: only accepted over a signed link".to_string(),
            );
        }
        if setup.target_system != self.system_id
            || (setup.target_component != 0 && setup.target_component != self.component_id)
        {
            return self.refuse_setup(
                &format!(
                    "addressed to {}/{}",
                    setup.target_system, setup.target_component
                ),
                false,
            );
        }
        if armed {
            return self.refuse_setup("vehicle is armed", true);
        }
        if setup.secret_key.iter().all(|&b| b == 0) {
            return self.refuse_setup(
                "an all-zero key would turn signing off (edit the key file instead)",
                false,
            );
        }
        let key = SecretKey::from_bytes(setup.secret_key);
        if let Err(error) = store::write_key(&self.key_file, &key) {
            // Nothing changed: the old key stays in the file and in use.
            return self.refuse_setup(&error.to_string(), false);
        }
        self.state.set_key(key);
        self.state.advance_to(setup.initial_timestamp);
        self.renew_or_log();
        self.setup.applied += 1;
        tracing::warn!(key_file = %self.key_file.display(), "signing key changed by SETUP_SIGNING");
        SetupOutcome::Applied
    }

    /// Signs one outgoing frame (an unsigned MAVLink 2 frame) in place.
    pub fn outbound(&mut self, frame: &mut Vec<u8>, now: u64) {
        self.state.advance_to(now);
        // The lease must cover the timestamp about to be used.
        self.renew_or_log();
        self.state.sign(frame, now);
    }

    /// Stores the timestamp as it is now plus a lease (at shutdown).
    pub fn flush(&mut self) {
        if let Err(message) = self.renew(true) {
            self.store_errors += 1;
            tracing::error!(
                "storing the signing timestamp in {}: {message}",
                self.store.describe()
            );
        }
    }
}

#[cfg(test)]
mod tests;
