//! A file system in memory that crashes the way a disk does, for testing durability the way
//! SQLite does (its `crash` VFS): every mutating operation is a numbered step; [`SimFs::crash_at`]
//! makes step `n` and everything after it fail as if the power went; [`SimFs::after_crash`] is
//! what a reboot finds.
//!
//! Files are inodes with their written and their synced contents; directories map names to
//! inodes, with their current and their synced entries. After a crash, with
//! [`Crash::DropUnsynced`] only what was synced is left (a file whose data was never synced is
//! empty; an entry whose directory was never synced is gone, or back where it was); with
//! [`Crash::TornUnsynced`] every directory change stays but a file's unsynced data is cut in
//! half (a rename that reached the disk before the data it names, as ext4 without
//! `auto_da_alloc` or XFS can leave it).

use std::collections::BTreeMap;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::{Condvar, Mutex};

use super::fs::{parent_of, StateFs};

/// What a crash leaves of what was not synced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Crash {
    DropUnsynced,
    TornUnsynced,
}

#[derive(Debug, Clone, Default)]
struct Inode {
    data: Vec<u8>,
    synced: Vec<u8>,
}

#[derive(Debug, Clone, Default)]
struct Dir {
    entries: BTreeMap<String, usize>,
    synced: BTreeMap<String, usize>,
}

#[derive(Debug, Clone, Default)]
struct Sim {
    inodes: Vec<Inode>,
    dirs: BTreeMap<PathBuf, Dir>,
    steps: u64,
    crash_at: Option<u64>,
    crashed: bool,
    /// Every mutating step fails with this OS error (a full or read-only disk), not a crash.
    failing: Option<i32>,
}

/// The simulated file system (see the module's comment).
#[derive(Debug, Default)]
pub struct SimFs {
    sim: Mutex<Sim>,
    /// While `true`, every mutating step waits (a disk that takes its time: a stuck fsync).
    gate: Mutex<bool>,
    gate_opened: Condvar,
    /// Steps waiting at the gate.
    waiting: std::sync::atomic::AtomicUsize,
}

fn crashed() -> io::Error {
    io::Error::other("simulated crash")
}

fn not_found(path: &Path) -> io::Error {
    io::Error::new(
        io::ErrorKind::NotFound,
        format!("{}: no such file", path.display()),
    )
}

fn split(path: &Path) -> io::Result<(PathBuf, String)> {
    let name = path.file_name().ok_or_else(|| not_found(path))?;
    Ok((
        parent_of(path).to_path_buf(),
        name.to_string_lossy().into_owned(),
    ))
}

impl Sim {
    /// Counts one mutating step; `Err` from the crash step on.
    fn step(&mut self) -> io::Result<()> {
        self.steps += 1;
        if self.crash_at.is_some_and(|at| self.steps >= at) {
            self.crashed = true;
        }
        if self.crashed {
            return Err(crashed());
        }
        match self.failing {
            Some(code) => Err(io::Error::from_raw_os_error(code)),
            None => Ok(()),
        }
    }

    fn dir(&mut self, dir: &Path) -> io::Result<&mut Dir> {
        self.dirs.get_mut(dir).ok_or_else(|| not_found(dir))
    }

    fn inode_of(&self, path: &Path) -> io::Result<usize> {
        let (dir, name) = split(path)?;
        self.dirs
            .get(&dir)
            .and_then(|d| d.entries.get(&name))
            .copied()
            .ok_or_else(|| not_found(path))
    }
}

impl SimFs {
    pub fn new() -> Self {
        SimFs::default()
    }

    fn sim(&self) -> std::sync::MutexGuard<'_, Sim> {
        self.sim
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The state of a mutating step, once the gate lets it through.
    fn mutating(&self) -> std::sync::MutexGuard<'_, Sim> {
        let mut held = self
            .gate
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if *held {
            self.waiting
                .fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            while *held {
                held = self
                    .gate_opened
                    .wait(held)
                    .unwrap_or_else(std::sync::PoisonError::into_inner);
            }
            self.waiting
                .fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
        }
        drop(held);
        self.sim()
    }

    /// From now on every mutating step waits until [`SimFs::release`] (reads go on).
    pub fn hold(&self) {
        *self
            .gate
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner) = true;
    }

    /// How many steps wait at the gate now.
    pub fn waiting(&self) -> usize {
        self.waiting.load(std::sync::atomic::Ordering::SeqCst)
    }

    /// Lets the waiting steps, and all later ones, through.
    pub fn release(&self) {
        *self
            .gate
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner) = false;
        self.gate_opened.notify_all();
    }

    /// From now on every mutating step fails with OS error `code` (28, ENOSPC: a full disk;
    /// 30, EROFS: a read-only one), or succeeds again (`None`).
    pub fn fail_with(&self, code: Option<i32>) {
        self.sim().failing = code;
    }

    /// Mutating steps so far.
    pub fn steps(&self) -> u64 {
        self.sim().steps
    }

    /// Step `step` (counted from 1, from now on as [`SimFs::steps`] counts) and every later one
    /// fail: the power went before it.
    pub fn crash_at(&self, step: u64) {
        self.sim().crash_at = Some(step);
    }

    pub fn has_crashed(&self) -> bool {
        self.sim().crashed
    }

    /// What a reboot finds (a file system of its own, that has not crashed).
    pub fn after_crash(&self, crash: Crash) -> SimFs {
        let sim = self.sim();
        let mut inodes = sim.inodes.clone();
        for inode in &mut inodes {
            if crash == Crash::TornUnsynced && inode.data != inode.synced {
                inode.synced = inode.data[..inode.data.len() / 2].to_vec();
            }
            inode.data = inode.synced.clone();
        }
        let dirs = sim
            .dirs
            .iter()
            .map(|(path, dir)| {
                let entries = match crash {
                    Crash::DropUnsynced => dir.synced.clone(),
                    Crash::TornUnsynced => dir.entries.clone(),
                };
                let dir = Dir {
                    synced: entries.clone(),
                    entries,
                };
                (path.clone(), dir)
            })
            .collect();
        SimFs {
            sim: Mutex::new(Sim {
                inodes,
                dirs,
                ..Sim::default()
            }),
            ..SimFs::default()
        }
    }
}

impl StateFs for SimFs {
    /// Directories are made durable at once (they are made once, at start).
    fn create_dir_all(&self, dir: &Path) -> io::Result<()> {
        let mut sim = self.sim();
        if sim.crashed {
            return Err(crashed());
        }
        sim.dirs.entry(dir.to_path_buf()).or_default();
        Ok(())
    }

    fn list(&self, dir: &Path) -> io::Result<Vec<String>> {
        let mut sim = self.sim();
        Ok(sim.dir(dir)?.entries.keys().cloned().collect())
    }

    fn read(&self, path: &Path) -> io::Result<Vec<u8>> {
        let sim = self.sim();
        let inode = sim.inode_of(path)?;
        Ok(sim.inodes[inode].data.clone())
    }

    fn exists(&self, path: &Path) -> bool {
        self.sim().inode_of(path).is_ok()
    }

    fn write(&self, path: &Path, bytes: &[u8], _mode: u32) -> io::Result<()> {
        let mut sim = self.mutating();
        sim.step()?;
        if let Ok(inode) = sim.inode_of(path) {
            sim.inodes[inode].data = bytes.to_vec();
            return Ok(());
        }
        let (dir, name) = split(path)?;
        let inode = sim.inodes.len();
        sim.dir(&dir)?.entries.insert(name, inode);
        sim.inodes.push(Inode {
            data: bytes.to_vec(),
            synced: Vec::new(),
        });
        Ok(())
    }

    fn sync_file(&self, path: &Path) -> io::Result<()> {
        let mut sim = self.mutating();
        sim.step()?;
        let inode = sim.inode_of(path)?;
        let inode = &mut sim.inodes[inode];
        inode.synced = inode.data.clone();
        Ok(())
    }

    fn rename(&self, from: &Path, to: &Path) -> io::Result<()> {
        let mut sim = self.mutating();
        sim.step()?;
        let inode = sim.inode_of(from)?;
        let ((from_dir, from_name), (to_dir, to_name)) = (split(from)?, split(to)?);
        sim.dir(&to_dir)?;
        sim.dir(&from_dir)?.entries.remove(&from_name);
        sim.dir(&to_dir)?.entries.insert(to_name, inode);
        Ok(())
    }

    fn sync_dir(&self, dir: &Path) -> io::Result<()> {
        let mut sim = self.mutating();
        sim.step()?;
        let dir = sim.dir(dir)?;
        dir.synced = dir.entries.clone();
        Ok(())
    }

    fn remove(&self, path: &Path) -> io::Result<()> {
        let mut sim = self.mutating();
        sim.step()?;
        let (dir, name) = split(path)?;
        sim.dir(&dir)?
            .entries
            .remove(&name)
            .map(drop)
            .ok_or_else(|| not_found(path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::fs::replace_atomically;

    #[test]
    fn a_crash_keeps_only_what_was_synced() {
        let fs = SimFs::new();
        let dir = Path::new("/state");
        fs.create_dir_all(dir).unwrap();
        let record = dir.join("params");
        replace_atomically(&fs, &record, b"version one", 0o666).unwrap();
        assert_eq!(fs.steps(), 4, "write, sync, rename, sync of the directory");
        fs.write(&record, b"not synced", 0o666).unwrap();
        fs.write(&dir.join("new"), b"never synced", 0o666).unwrap();
        let dropped = fs.after_crash(Crash::DropUnsynced);
        assert_eq!(dropped.read(&record).unwrap(), b"version one");
        assert!(!dropped.exists(&dir.join("new")));
        let torn = fs.after_crash(Crash::TornUnsynced);
        assert_eq!(torn.read(&record).unwrap(), b"not s");
        assert_eq!(torn.read(&dir.join("new")).unwrap(), b"never ");

        fs.crash_at(fs.steps() + 2);
        fs.write(&record, b"one more", 0o666).unwrap();
        assert!(fs.sync_file(&record).is_err() && fs.has_crashed());
        assert!(
            fs.rename(&record, &dir.join("x")).is_err(),
            "and everything after"
        );
    }

    #[test]
    fn a_full_disk_refuses_every_write_and_keeps_what_it_had() {
        let fs = SimFs::new();
        let dir = Path::new("/state");
        fs.create_dir_all(dir).unwrap();
        let record = dir.join("params");
        replace_atomically(&fs, &record, b"kept", 0o666).unwrap();
        fs.fail_with(Some(28));
        let error = replace_atomically(&fs, &record, b"new", 0o666).unwrap_err();
        assert_eq!(error.raw_os_error(), Some(28), "{error}");
        assert!(!fs.has_crashed());
        assert_eq!(fs.read(&record).unwrap(), b"kept");
        assert_eq!(fs.list(dir).unwrap(), ["params"], "no temporary file left");
        fs.fail_with(None);
        replace_atomically(&fs, &record, b"new", 0o666).unwrap();
        assert_eq!(fs.read(&record).unwrap(), b"new");
    }

    #[test]
    fn a_held_disk_makes_writes_wait_until_released() {
        let fs = std::sync::Arc::new(SimFs::new());
        let dir = Path::new("/state");
        fs.create_dir_all(dir).unwrap();
        fs.hold();
        let writer = {
            let fs = fs.clone();
            std::thread::spawn(move || replace_atomically(&*fs, &dir.join("params"), b"v", 0o666))
        };
        std::thread::sleep(std::time::Duration::from_millis(50));
        assert_eq!(fs.steps(), 0, "the write waits at the gate");
        assert!(!writer.is_finished());
        fs.release();
        writer.join().unwrap().unwrap();
        assert_eq!(fs.steps(), 4);
    }
}
