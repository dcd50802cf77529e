//! The flight log (`--tlog FILE`) in the `.tlog` format ground tools read (pymavlink's
//! `mavutil`, mavlogdump, MAVExplorer): every frame as it travelled, each after the unix time
//! it was sent or received, in microseconds, as 8 bytes big-endian.
//!
//! Writes are buffered and flushed about once a second and on drop; a failed write is counted
//! and logged once, never fatal (the vehicle flies on without its log).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use auvpilot_dialect::codec::split_frames;

/// Unix time now, in microseconds (the tlog's clock).
pub fn unix_time_usec() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
}

/// An open `.tlog`.
#[derive(Debug)]
pub struct Tlog {
    path: PathBuf,
    writer: BufWriter<File>,
    frames: u64,
    errors: u64,
}

impl Tlog {
    /// Creates (or truncates) `path`.
    pub fn create(path: &Path) -> std::io::Result<Tlog> {
        let file = File::create(path).map_err(|error| {
            std::io::Error::new(error.kind(), format!("tlog {}: {error}", path.display()))
        })?;
        Ok(Tlog {
            path: path.to_path_buf(),
            writer: BufWriter::with_capacity(64 * 1024, file),
            frames: 0,
            errors: 0,
        })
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

    pub fn flush(&mut self) {
        if let Err(error) = self.writer.flush() {
            self.failed(&error);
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
    fn drop(&mut self) {
        self.flush();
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
}
