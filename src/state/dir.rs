//! The state directory on disk: one file per record, each replaced atomically.
//!
//! A write goes through [`super::fs::replace_atomically`]: a temporary file in the same
//! directory, flushed to the disk (`fsync`), renamed over the record, and the directory itself
//! flushed, so that after a crash or a power cut at any instant the record is either the old
//! complete version or the new complete one (rename is atomic on POSIX file systems; the
//! directory flush makes the rename itself durable before the caller acknowledges anything). A
//! record that does not decode (torn by a file system without those guarantees, edited by
//! hand, or not ours) is moved aside under a name that says so, and the caller starts from its
//! configuration. Every operation goes through the [`StateFs`] seam, so that tests can crash a
//! simulated disk between any two steps ([`super::simfs`]).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::fs::{self, OsFs, StateFs};
use super::record;

#[derive(Debug, thiserror::Error)]
pub enum StateError {
    // `error`, not `source`: the OS error is in the message once (`{error:#}` prints a
    // source's text again).
    #[error("state directory {path}: {error}")]
    Io { path: String, error: std::io::Error },
    #[error("state record name {0:?}: use lowercase letters, digits and '_'")]
    Name(String),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> StateError + '_ {
    move |error| StateError::Io {
        path: path.display().to_string(),
        error,
    }
}

/// What [`StateDir::load`] found.
#[derive(Debug, PartialEq)]
pub enum Loaded {
    /// No such record: start from the configuration.
    Missing,
    /// The record's payload, checked.
    Found(Vec<u8>),
    /// The file was not a valid record: it was moved to `moved_to` (or could not be moved,
    /// `None`), and the configuration is to be used.
    SetAside {
        reason: String,
        moved_to: Option<PathBuf>,
    },
}

/// A state directory (`--state-dir`).
#[derive(Debug, Clone)]
pub struct StateDir {
    path: PathBuf,
    fs: Arc<dyn StateFs>,
}

/// Record files are created as any file (0666 less the umask): nothing in them is secret.
const RECORD_MODE: u32 = 0o666;

impl StateDir {
    /// Opens (creating it when needed) the directory at `path` on the real disk.
    pub fn open(path: impl Into<PathBuf>) -> Result<StateDir, StateError> {
        Self::open_on(Arc::new(OsFs), path)
    }

    /// Opens the directory at `path` on `fs`, and removes temporary files a crash left behind
    /// (they were never renamed, so they were never acknowledged).
    pub fn open_on(fs: Arc<dyn StateFs>, path: impl Into<PathBuf>) -> Result<StateDir, StateError> {
        let path = path.into();
        fs.create_dir_all(&path).map_err(io(&path))?;
        for name in fs.list(&path).map_err(io(&path))? {
            if fs::is_temporary(&name) {
                let _ = fs.remove(&path.join(name));
            }
        }
        Ok(StateDir { path, fs })
    }

    /// The file system the directory is on.
    pub fn fs(&self) -> &Arc<dyn StateFs> {
        &self.fs
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Where record `name` lives.
    pub fn record_path(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    fn check_name(name: &str) -> Result<(), StateError> {
        if record::valid_name(name) {
            Ok(())
        } else {
            Err(StateError::Name(name.to_string()))
        }
    }

    /// Replaces record `name` with `payload`, atomically and durably: when this returns `Ok`,
    /// the new version survives a crash; until it returns, a crash leaves the old one.
    pub fn write(&self, name: &str, payload: &[u8]) -> Result<(), StateError> {
        Self::check_name(name)?;
        let target = self.record_path(name);
        let bytes = record::encode(name, payload);
        fs::replace_atomically(&*self.fs, &target, &bytes, RECORD_MODE).map_err(io(&target))
    }

    /// Reads record `name`. A file that is not a valid record is moved aside (and said so in
    /// the log by the caller, with [`Loaded::SetAside`]'s reason).
    pub fn load(&self, name: &str) -> Result<Loaded, StateError> {
        Self::check_name(name)?;
        let path = self.record_path(name);
        let bytes = match self.fs.read(&path) {
            Ok(bytes) => bytes,
            Err(error) if error.kind() == std::io::ErrorKind::NotFound => {
                return Ok(Loaded::Missing)
            }
            Err(error) => return Err(io(&path)(error)),
        };
        match record::decode(name, &bytes) {
            Ok(payload) => Ok(Loaded::Found(payload.to_vec())),
            Err(error) => Ok(self.set_aside(name, &error)),
        }
    }

    /// Moves record `name` aside as `NAME.corrupt-N` because of `reason` (also for a record
    /// whose checksum is right but whose contents the caller cannot use).
    pub fn set_aside(&self, name: &str, reason: &dyn std::fmt::Display) -> Loaded {
        let moved_to = self.move_aside(name, "corrupt").ok();
        let reason = format!("{}: {reason}", self.record_path(name).display());
        match &moved_to {
            Some(to) => tracing::warn!(
                "state: {reason}; moved to {}; using the configuration's values",
                to.display()
            ),
            None => tracing::warn!(
                "state: {reason}; could not move it aside; using the configuration's values"
            ),
        }
        Loaded::SetAside { reason, moved_to }
    }

    /// `--reset-state`: moves records `names` aside (`NAME.reset-N`), so the next start uses
    /// the configuration; returns where each went.
    pub fn reset(&self, names: &[&str]) -> Result<Vec<PathBuf>, StateError> {
        let mut moved = Vec::new();
        for name in names {
            Self::check_name(name)?;
            if self.fs.exists(&self.record_path(name)) {
                let to = self
                    .move_aside(name, "reset")
                    .map_err(io(&self.record_path(name)))?;
                tracing::info!("state: {} moved to {}", name, to.display());
                moved.push(to);
            }
        }
        Ok(moved)
    }

    fn move_aside(&self, name: &str, why: &str) -> std::io::Result<PathBuf> {
        let from = self.record_path(name);
        let to = (1..10_000)
            .map(|n| self.path.join(format!("{name}.{why}-{n}")))
            .find(|candidate| !self.fs.exists(candidate))
            .ok_or_else(|| std::io::Error::other("too many set-aside copies"))?;
        self.fs.rename(&from, &to)?;
        self.fs.sync_dir(&self.path)?;
        Ok(to)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;

    #[test]
    fn writes_replace_and_survive_reopening() {
        let dir = tempfile::tempdir().unwrap();
        let state = StateDir::open(dir.path().join("state")).unwrap();
        assert_eq!(state.load("params").unwrap(), Loaded::Missing);
        state.write("params", b"one").unwrap();
        state.write("params", b"two").unwrap();
        state.write("mission", b"m").unwrap();
        let reopened = StateDir::open(state.path()).unwrap();
        assert_eq!(
            reopened.load("params").unwrap(),
            Loaded::Found(b"two".to_vec())
        );
        assert_eq!(
            reopened.load("mission").unwrap(),
            Loaded::Found(b"m".to_vec())
        );
        // Nothing but the records is left behind.
        let mut names: Vec<_> = fs::read_dir(state.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names, ["mission", "params"]);
        assert!(matches!(
            state.write("../escape", b""),
            Err(StateError::Name(_))
        ));
    }

    #[test]
    fn corrupt_and_foreign_files_are_set_aside() {
        let dir = tempfile::tempdir().unwrap();
        let state = StateDir::open(dir.path()).unwrap();
        state.write("params", b"{\"CTL_GAMMA\":0.35}").unwrap();
        let path = state.record_path("params");
        let mut bytes = fs::read(&path).unwrap();
        let last = bytes.len() - 2;
        bytes[last] ^= 0x01;
        fs::write(&path, &bytes).unwrap();
        let Loaded::SetAside { reason, moved_to } = state.load("params").unwrap() else {
            panic!("a flipped bit must be caught");
        };
        assert!(reason.contains("checksum mismatch"), "{reason}");
        let moved_to = moved_to.unwrap();
        assert_eq!(moved_to, dir.path().join("params.corrupt-1"));
        assert_eq!(fs::read(&moved_to).unwrap(), bytes, "kept as it was");
        assert_eq!(state.load("params").unwrap(), Loaded::Missing);

        fs::write(state.record_path("mission"), "hello\n").unwrap();
        let Loaded::SetAside { reason, .. } = state.load("mission").unwrap() else {
            panic!("foreign");
        };
        assert!(reason.contains("not an auvpilot state record"), "{reason}");
        assert!(dir.path().join("mission.corrupt-1").exists());
    }

    #[test]
    fn leftover_temporary_files_are_removed_and_reset_moves_records_aside() {
        let dir = tempfile::tempdir().unwrap();
        fs::write(dir.path().join(".params.123.tmp"), "half").unwrap();
        let state = StateDir::open(dir.path()).unwrap();
        assert!(!dir.path().join(".params.123.tmp").exists());
        state.write("params", b"p").unwrap();
        state.write("signing_timestamp", b"t").unwrap();
        let moved = state.reset(&["params", "mission"]).unwrap();
        assert_eq!(moved, [dir.path().join("params.reset-1")]);
        assert_eq!(state.load("params").unwrap(), Loaded::Missing);
        assert_eq!(
            state.load("signing_timestamp").unwrap(),
            Loaded::Found(b"t".to_vec())
        );
    }
}
