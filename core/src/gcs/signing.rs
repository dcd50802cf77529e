//! `[gcs.signing]`: the GCS link's MAVLink 2 signing settings. The signing itself happens at
//! the link's edge (the service's `signing` module), around this state machine, which never
//! sees a refused frame.

use std::path::{Path, PathBuf};

use auvpilot_dialect::signing::{SigningPolicy, MSG_RADIO_STATUS, MSG_SETUP_SIGNING};
use serde::{Deserialize, Serialize};

/// `[gcs.signing]` (and `--signing-key-file`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SigningSettings {
    /// The key: 64 hex digits on one line. Relative paths are relative to the config file.
    pub key_file: PathBuf,
    /// Message ids accepted unsigned (default: RADIO_STATUS, which radios send on their own).
    pub unsigned_ids: Vec<u32>,
    /// Our link id in outgoing signatures.
    pub link_id: u8,
    /// Where our signing timestamp is kept (default: next to the key file, `KEYFILE.timestamp`;
    /// with `--state-dir DIR`: `DIR/signing_timestamp`).
    pub timestamp_file: Option<PathBuf>,
}

impl Default for SigningSettings {
    fn default() -> Self {
        SigningSettings {
            key_file: PathBuf::new(),
            unsigned_ids: vec![MSG_RADIO_STATUS],
            link_id: 0,
            timestamp_file: None,
        }
    }
}

impl SigningSettings {
    pub fn with_key_file(key_file: impl Into<PathBuf>) -> Self {
        SigningSettings {
            key_file: key_file.into(),
            ..SigningSettings::default()
        }
    }

    pub fn validate(&self, table: &str) -> Result<(), String> {
        if self.key_file.as_os_str().is_empty() {
            return Err(format!("{table}.key_file: missing (a file of 64 hex digits; `auvpilot keygen FILE` makes one)"));
        }
        if let Some(id) = self.unsigned_ids.iter().find(|&&id| id > 0xFF_FFFF) {
            return Err(format!(
                "{table}.unsigned_ids: {id} is not a message id (24 bits)"
            ));
        }
        if self.unsigned_ids.contains(&MSG_SETUP_SIGNING) {
            return Err(format!(
                "{table}.unsigned_ids: {MSG_SETUP_SIGNING} (SETUP_SIGNING) is never accepted unsigned"
            ));
        }
        Ok(())
    }

    /// Relative paths are relative to `base` (the config file's directory).
    pub fn resolve_paths(&mut self, base: &Path) {
        self.key_file = base.join(&self.key_file);
        if let Some(file) = &mut self.timestamp_file {
            *file = base.join(&*file);
        }
    }

    /// Keep the timestamp in the state directory (`--state-dir DIR`): `DIR/signing_timestamp`.
    pub fn use_state_dir(&mut self, dir: &Path) {
        self.timestamp_file = Some(dir.join("signing_timestamp"));
    }

    /// Where the timestamp is kept.
    pub fn timestamp_path(&self) -> PathBuf {
        self.timestamp_file.clone().unwrap_or_else(|| {
            let mut name = self.key_file.clone().into_os_string();
            name.push(".timestamp");
            PathBuf::from(name)
        })
    }

    /// The policy these settings give a GCS link: sign everything, accept signed frames and
    /// the allowlisted ids.
    pub fn policy(&self) -> SigningPolicy {
        SigningPolicy {
            link_id: self.link_id,
            sign_outgoing: true,
            allow_unsigned: false,
            unsigned_allowlist: self.unsigned_ids.clone(),
        }
    }
}
