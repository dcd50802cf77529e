//! The flight log (`--tlog FILE`) in the `.tlog` format ground tools read (pymavlink's
//! `mavutil`, mavlogdump, MAVExplorer): every frame as it travelled, each after the unix time
//! it was sent or received, in microseconds, as 8 bytes big-endian.
//!
//! Writes are buffered; the owner calls [`Tlog::flush`] when [`Tlog::flush_due`] says so (at
//! most [`FLUSH_INTERVAL`] after the first frame not flushed yet), so a `kill -9` loses at most
//! the last second: what was flushed is in the kernel's page cache, which outlives the process.
//! Each flush also asks a thread of the log's own to `fdatasync` the file, so a power cut loses
//! about the same; that wait for the disk is never the event loop's. A failed write is counted
//! and logged once, never fatal (the vehicle flies on without its log).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use auvpilot_core::clock::MonoTime;

use auvpilot_dialect::codec::split_frames;

/// Unix time now, in microseconds (the tlog's clock).
pub fn unix_time_usec() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
}

/// The longest a recorded frame waits in the buffer.
pub const FLUSH_INTERVAL: Duration = Duration::from_secs(1);

/// An open `.tlog`.
#[derive(Debug)]
pub struct Tlog {
    path: PathBuf,
    writer: BufWriter<File>,
    frames: u64,
    errors: u64,
    /// When the last flush was (`None`: never): the next is due [`FLUSH_INTERVAL`] later.
    flushed_at: Option<MonoTime>,
    /// Asks the sync thread to `fdatasync` (dropped: it syncs a last time and ends).
    sync_requests: Option<mpsc::SyncSender<()>>,
    syncer: Option<std::thread::JoinHandle<()>>,
}

/// The sync thread: one `fdatasync` per request, coalesced, and one when the log closes.
fn spawn_syncer(
    file: File,
    path: &Path,
) -> std::io::Result<(mpsc::SyncSender<()>, std::thread::JoinHandle<()>)> {
    let (requests, pending) = mpsc::sync_channel::<()>(1);
    let shown = path.display().to_string();
    let handle = std::thread::Builder::new()
        .name("tlog-sync".to_string())
        .spawn(move || {
            crate::runtime::background_priority();
            let mut failed = false;
            while pending.recv().is_ok() {
                if let Err(error) = file.sync_data() {
                    if !failed {
                        tracing::error!("tlog {shown}: fdatasync: {error}");
                    }
                    failed = true;
                }
            }
            let _ = file.sync_data();
        })?;
    Ok((requests, handle))
}

impl Tlog {
    /// Creates (or truncates) `path`.
    pub fn create(path: &Path) -> std::io::Result<Tlog> {
        let file = File::create(path).map_err(|error| {
            std::io::Error::new(error.kind(), format!("tlog {}: {error}", path.display()))
        })?;
        let (sync_requests, syncer) = spawn_syncer(file.try_clone()?, path)?;
        Ok(Tlog {
            path: path.to_path_buf(),
            writer: BufWriter::with_capacity(64 * 1024, file),
            frames: 0,
            errors: 0,
            flushed_at: None,
            sync_requests: Some(sync_requests),
            syncer: Some(syncer),
        })
    }

    /// When [`Tlog::flush`] is due: `None` while nothing waits in the buffer.
    pub fn flush_due(&self) -> Option<MonoTime> {
        if self.writer.buffer().is_empty() {
            return None;
        }
        Some(
            self.flushed_at
                .map_or(MonoTime::ZERO, |at| at + FLUSH_INTERVAL),
        )
    }

    /// Flushes when due at `now` (see [`Tlog::flush_due`]).
    pub fn flush_if_due(&mut self, now: MonoTime) {
        if self.flush_due().is_some_and(|due| now >= due) {
            self.flush();
            self.flushed_at = Some(now);
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Failed writes so far.
    pub fn errors(&self) -> u64 {
        self.errors
    }

    /// One frame at `unix_usec`.
    pub fn record(&mut self, unix_usec: u64, frame: &[u8]) {
        let written = self
            .writer
            .write_all(&unix_usec.to_be_bytes())
            .and_then(|()| self.writer.write_all(frame));
        match written {
            Ok(()) => self.frames += 1,
            Err(error) => self.failed(&error),
        }
    }

    /// Every CRC-valid frame of a datagram (garbage is not logged), all at `unix_usec`.
    pub fn record_datagram(&mut self, unix_usec: u64, bytes: &[u8]) {
        for frame in split_frames(bytes).frames {
            self.record(unix_usec, frame.bytes);
        }
    }

    /// Hands the buffer to the kernel, and asks the sync thread for an `fdatasync`.
    pub fn flush(&mut self) {
        if let Err(error) = self.writer.flush() {
            self.failed(&error);
        }
        if let Some(requests) = &self.sync_requests {
            // Full: a sync is already asked for, and it will include this flush.
            let _ = requests.try_send(());
        }
    }

    fn failed(&mut self, error: &std::io::Error) {
        if self.errors == 0 {
            tracing::error!(
                "tlog {}: {error} (logging goes on trying)",
                self.path.display()
            );
        }
        self.errors += 1;
    }
}

impl Drop for Tlog {
    /// Flushed, synced once more, and the sync thread ended.
    fn drop(&mut self) {
        self.flush();
        self.sync_requests = None;
        if let Some(syncer) = self.syncer.take() {
            let _ = syncer.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use auvpilot_dialect::auvpilot::HEARTBEAT_DATA;
    use auvpilot_dialect::codec::{Encoder, MavMessage};

    #[test]
    fn records_are_time_then_frame() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("flight.tlog");
        let frame =
            Encoder::new(1, 1).encode_to_vec(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        {
            let mut tlog = Tlog::create(&path).unwrap();
            let mut datagram = vec![0x55, 0x12];
            datagram.extend_from_slice(&frame);
            datagram.extend_from_slice(&frame);
            tlog.record_datagram(1_700_000_000_000_001, &datagram);
            assert_eq!(tlog.frames(), 2);
        }
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes.len(), 2 * (8 + frame.len()));
        assert_eq!(bytes[..8], 1_700_000_000_000_001u64.to_be_bytes());
        assert_eq!(&bytes[8..8 + frame.len()], frame.as_slice());
    }

    #[test]
    fn a_recorded_frame_reaches_the_file_within_the_flush_interval() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("flight.tlog");
        let frame =
            Encoder::new(1, 1).encode_to_vec(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        let on_disk = || std::fs::metadata(&path).unwrap().len() as usize;
        let mut tlog = Tlog::create(&path).unwrap();
        assert_eq!(tlog.flush_due(), None, "nothing waits");
        let start = MonoTime::from_duration(Duration::from_secs(100));
        tlog.record(1, &frame);
        assert_eq!(
            tlog.flush_due(),
            Some(MonoTime::ZERO),
            "the first frame at once"
        );
        tlog.flush_if_due(start);
        assert_eq!(on_disk(), 8 + frame.len());
        assert_eq!(tlog.flush_due(), None);
        tlog.record(2, &frame);
        assert_eq!(tlog.flush_due(), Some(start + FLUSH_INTERVAL));
        tlog.flush_if_due(start + FLUSH_INTERVAL / 2);
        assert_eq!(
            on_disk(),
            8 + frame.len(),
            "buffered until the interval is over"
        );
        tlog.flush_if_due(start + FLUSH_INTERVAL);
        assert_eq!(on_disk(), 2 * (8 + frame.len()));
    }
}
