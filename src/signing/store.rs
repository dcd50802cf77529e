//! Files the signing keeps: the key (64 hex digits on one line) and our signing timestamp,
//! each written atomically with mode 0600 through the state directory's file-system seam
//! ([`crate::state::fs::replace_atomically`]: temp file in the same directory, fsync, rename,
//! fsync of the directory): a crash leaves the old file or the new one, never a mix.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::state::fs::{replace_atomically, OsFs, StateFs};
use auvpilot_dialect::signing::SecretKey;

/// Writes `bytes` to `path` atomically, the file readable by its owner only (0600).
pub fn write_atomic_private(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    replace_atomically(&OsFs, path, bytes, 0o600)
}

/// Why a key file cannot be used; the message names the file and says why, once (the cause is
/// in the message, not a `source` too, so an error chain does not repeat it).
#[derive(Debug, thiserror::Error)]
pub enum KeyFileError {
    #[error("signing key file {path}: {error}")]
    Io { path: String, error: std::io::Error },
    #[error("signing key file {path}: {error}")]
    Parse {
        path: String,
        error: auvpilot_dialect::signing::KeyError,
    },
    #[error("signing key file {path} already exists: not overwritten")]
    Exists { path: String },
}

/// Reads a key file (64 hex digits on one line).
pub fn read_key(path: &Path) -> Result<SecretKey, KeyFileError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|error| KeyFileError::Io {
        path: shown.clone(),
        error,
    })?;
    SecretKey::parse_hex(&text).map_err(|error| KeyFileError::Parse { path: shown, error })
}

/// Writes `key` to `path` atomically (0600).
pub fn write_key(path: &Path, key: &SecretKey) -> Result<(), KeyFileError> {
    write_atomic_private(path, format!("{}\n", key.to_hex()).as_bytes()).map_err(|error| {
        KeyFileError::Io {
            path: path.display().to_string(),
            error,
        }
    })
}

/// `auvpilot keygen FILE`: a new random key from the operating system's generator, written
/// to a file that must not exist yet.
pub fn keygen(path: &Path) -> Result<SecretKey, KeyFileError> {
    if path.exists() {
        return Err(KeyFileError::Exists {
            path: path.display().to_string(),
        });
    }
    let mut bytes = [0u8; 32];
    rand::RngCore::fill_bytes(&mut rand::rngs::OsRng, &mut bytes);
    let key = SecretKey::from_bytes(bytes);
    write_key(path, &key)?;
    Ok(key)
}

/// Where our signing timestamp lives between runs. The service reads it once at start and
/// writes it ahead of use (see [`super::LinkSigning`]).
pub trait TimestampStore {
    /// The stored timestamp; `Ok(None)` when nothing was stored yet.
    fn load(&mut self) -> Result<Option<u64>, String>;
    fn store(&mut self, timestamp: u64) -> Result<(), String>;
    /// For messages.
    fn describe(&self) -> String;
}

/// The timestamp in a file of its own: `auvpilot-signing-timestamp 1 <decimal> <check>`, the
/// check being the first 16 hex digits of the SHA-256 of the text before it, so a torn or
/// foreign file is recognised.
#[derive(Debug, Clone)]
pub struct FileTimestampStore {
    path: PathBuf,
    fs: Arc<dyn StateFs>,
}

const TIMESTAMP_MAGIC: &str = "auvpilot-signing-timestamp 1";

fn check_of(text: &str) -> String {
    use sha2::Digest;
    let digest = sha2::Sha256::digest(text.as_bytes());
    digest[..8].iter().map(|b| format!("{b:02x}")).collect()
}

impl FileTimestampStore {
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self::on(Arc::new(OsFs), path)
    }

    /// The store at `path` on file system `fs`.
    pub fn on(fs: Arc<dyn StateFs>, path: impl Into<PathBuf>) -> Self {
        FileTimestampStore {
            path: path.into(),
            fs,
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn encode(timestamp: u64) -> String {
        let body = format!("{TIMESTAMP_MAGIC} {timestamp}");
        format!("{body} {}\n", check_of(&body))
    }

    fn decode(text: &str) -> Result<u64, String> {
        let text = text.trim_end();
        let (body, check) = text
            .rsplit_once(' ')
            .ok_or_else(|| "not a signing timestamp record".to_string())?;
        let value = body
            .strip_prefix(TIMESTAMP_MAGIC)
            .and_then(|rest| rest.strip_prefix(' '))
            .ok_or_else(|| "not a signing timestamp record".to_string())?;
        if check != check_of(body) {
            return Err(format!("checksum {check:?} does not match its contents"));
        }
        value
            .parse::<u64>()
            .map_err(|error| format!("timestamp {value:?}: {error}"))
    }
}

impl TimestampStore for FileTimestampStore {
    fn load(&mut self) -> Result<Option<u64>, String> {
        match self.fs.read(&self.path) {
            Ok(bytes) => Self::decode(&String::from_utf8_lossy(&bytes)).map(Some),
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(error) => Err(error.to_string()),
        }
    }

    fn store(&mut self, timestamp: u64) -> Result<(), String> {
        replace_atomically(
            &*self.fs,
            &self.path,
            Self::encode(timestamp).as_bytes(),
            0o600,
        )
        .map_err(|error| error.to_string())
    }

    fn describe(&self) -> String {
        self.path.display().to_string()
    }
}

/// A store in memory (tests; links that persist nothing).
#[derive(Debug, Clone, Default)]
pub struct MemoryTimestampStore {
    pub stored: Option<u64>,
    pub writes: u64,
}

impl TimestampStore for MemoryTimestampStore {
    fn load(&mut self) -> Result<Option<u64>, String> {
        Ok(self.stored)
    }

    fn store(&mut self, timestamp: u64) -> Result<(), String> {
        self.stored = Some(timestamp);
        self.writes += 1;
        Ok(())
    }

    fn describe(&self) -> String {
        "memory".to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn key_file_round_trip_is_private() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("gcs.key");
        let key = keygen(&path).unwrap();
        assert_eq!(read_key(&path).unwrap(), key);
        let mode = std::fs::metadata(&path).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        assert!(matches!(keygen(&path), Err(KeyFileError::Exists { .. })));
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.len(), 65);
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no temp file left"
        );
    }

    #[test]
    fn bad_key_file_names_file_and_problem() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.key");
        std::fs::write(&path, "00112233\n").unwrap();
        let message = read_key(&path).unwrap_err().to_string();
        assert!(message.contains("bad.key"), "{message}");
        assert!(message.contains("64 hex digits"), "{message}");
    }

    #[test]
    fn timestamp_record_round_trip_and_corruption() {
        let dir = tempfile::tempdir().unwrap();
        let mut store = FileTimestampStore::new(dir.path().join("signing_timestamp"));
        assert_eq!(store.load(), Ok(None));
        store.store(123_456_789).unwrap();
        assert_eq!(store.load(), Ok(Some(123_456_789)));
        let text = std::fs::read_to_string(store.path()).unwrap();
        std::fs::write(store.path(), text.replace("123456789", "923456789")).unwrap();
        let error = store.load().unwrap_err();
        assert!(error.contains("checksum"), "{error}");
        std::fs::write(store.path(), "something else\n").unwrap();
        assert!(store.load().is_err());
    }
}
