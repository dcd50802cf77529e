//! The file-system seam of the state directory and the signing files: the few operations an
//! atomic, durable replacement needs, each a step of its own, so that a simulated file system
//! ([`super::simfs`]) can crash between any two of them and keep only what was synced.
//!
//! [`replace_atomically`] is the one way a record reaches the disk: a temporary file in the same
//! directory, written, synced, renamed over the record, and the directory synced (the rename is
//! an entry of the directory). After a crash at any instant the record is the old complete
//! version or the new complete one; once it returns `Ok`, the new one.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;

/// What the state directory does to the disk.
pub trait StateFs: std::fmt::Debug + Send + Sync {
    fn create_dir_all(&self, dir: &Path) -> io::Result<()>;
    /// The names in `dir`.
    fn list(&self, dir: &Path) -> io::Result<Vec<String>>;
    /// The whole file (`ErrorKind::NotFound` when there is none).
    fn read(&self, path: &Path) -> io::Result<Vec<u8>>;
    fn exists(&self, path: &Path) -> bool;
    /// Creates (permissions `mode`) or truncates `path` and writes `bytes`, not synced.
    fn write(&self, path: &Path, bytes: &[u8], mode: u32) -> io::Result<()>;
    /// `fsync` of the file's data and metadata.
    fn sync_file(&self, path: &Path) -> io::Result<()>;
    fn rename(&self, from: &Path, to: &Path) -> io::Result<()>;
    /// `fsync` of a directory: its entries (created, renamed, removed files) are durable.
    fn sync_dir(&self, dir: &Path) -> io::Result<()>;
    fn remove(&self, path: &Path) -> io::Result<()>;
}

/// The operating system's file system.
#[derive(Debug, Clone, Copy, Default)]
pub struct OsFs;

impl StateFs for OsFs {
    fn create_dir_all(&self, dir: &Path) -> io::Result<()> {
        fs::create_dir_all(dir)
    }

    fn list(&self, dir: &Path) -> io::Result<Vec<String>> {
        fs::read_dir(dir)?
            .map(|entry| Ok(entry?.file_name().to_string_lossy().into_owned()))
            .collect()
    }

    fn read(&self, path: &Path) -> io::Result<Vec<u8>> {
        fs::read(path)
    }

    fn exists(&self, path: &Path) -> bool {
        path.exists()
    }

    fn write(&self, path: &Path, bytes: &[u8], mode: u32) -> io::Result<()> {
        OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .mode(mode)
            .open(path)?
            .write_all(bytes)
    }

    fn sync_file(&self, path: &Path) -> io::Result<()> {
        // fsync through any descriptor of the file flushes its dirty pages.
        File::open(path)?.sync_all()
    }

    fn rename(&self, from: &Path, to: &Path) -> io::Result<()> {
        fs::rename(from, to)
    }

    fn sync_dir(&self, dir: &Path) -> io::Result<()> {
        File::open(dir)?.sync_all()
    }

    fn remove(&self, path: &Path) -> io::Result<()> {
        fs::remove_file(path)
    }
}

/// The directory of `path` (`.` for a bare file name).
pub fn parent_of(path: &Path) -> &Path {
    match path.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir,
        _ => Path::new("."),
    }
}

/// Whether `name` is a temporary file of [`replace_atomically`] (a crash may leave one; it was
/// never renamed, so never acknowledged).
pub fn is_temporary(name: &str) -> bool {
    name.starts_with('.') && name.ends_with(".tmp")
}

/// Replaces `path` with `bytes` atomically and durably (see the module's comment); a new file
/// gets permissions `mode`.
pub fn replace_atomically(
    fs: &dyn StateFs,
    path: &Path,
    bytes: &[u8],
    mode: u32,
) -> io::Result<()> {
    let dir = parent_of(path);
    let name = path.file_name().ok_or_else(|| {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{}: not a file name", path.display()),
        )
    })?;
    let temporary = dir.join(format!(
        ".{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        fs.write(&temporary, bytes, mode)?;
        fs.sync_file(&temporary)?;
        fs.rename(&temporary, path)?;
        fs.sync_dir(dir)
    })();
    if result.is_err() {
        let _ = fs.remove(&temporary);
    }
    result
}
