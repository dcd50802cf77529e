//! Sans-IO MAVLink codec shared by every link: an [`Encoder`] that appends MAVLink 2 frames to a
//! buffer, and [`decode_datagram`] that turns one received datagram into messages.
//!
//! Neither side does any I/O: the caller owns the sockets.
//!
//! ```
//! use auvpilot_dialect::codec::{decode_datagram, Encoder, MavMessage};
//! use auvpilot_dialect::auvpilot::AUV_WRENCH_SETPOINT_DATA;
//!
//! let mut encoder = Encoder::new(1, 1);
//! let mut datagram = Vec::new();
//! let msg = MavMessage::AUV_WRENCH_SETPOINT(AUV_WRENCH_SETPOINT_DATA {
//!     time_usec: 1_000,
//!     surge_force_n: 10.0,
//!     ..Default::default()
//! });
//! encoder.encode(&msg, &mut datagram);
//!
//! let outcome = decode_datagram(&datagram, None);
//! assert_eq!(outcome.frames.len(), 1);
//! assert_eq!(outcome.frames[0].1, msg);
//! assert_eq!(outcome.dropped(), 0);
//! ```

use std::sync::{Arc, Mutex, PoisonError};

use mavlink_core::consts::{self, v2};
use mavlink_core::error::ParserError;
use mavlink_core::{MAV_STX, MAV_STX_V2, MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavlinkReader};

pub use crate::auvpilot::MavMessage;
use crate::signing::{
    RawFrame, RejectCause, SecretKey, SigningPolicy, SigningState, SigningStats,
    timestamp_from_unix_usec,
};
/// The trait behind `message_id()`, `message_name()`, `target_system_id()` etc.
pub use mavlink_core::Message;
pub use mavlink_core::{MavHeader, MavlinkVersion};

/// MAVLink 2 signing of one link for the [`Encoder`] and [`decode_datagram`]: a
/// [`SigningState`] behind a mutex, shared (through an [`Arc`]) by the link's sending and
/// receiving side, on the system wall clock.
///
/// Links that need an injected clock or persisted timestamps drive a [`SigningState`]
/// directly (see [`crate::signing`]).
pub struct Signing {
    state: Mutex<SigningState>,
}

impl Signing {
    /// `secret_key`: the 32-byte shared secret (pymavlink's `setup_signing(secret_key, ...)`).
    /// `link_id`: our link id, written into each signature.
    /// `sign_outgoing`: sign every frame the encoder produces.
    /// `allow_unsigned`: accept unsigned MAVLink 2 and all MAVLink 1 frames on receive; signed
    /// frames are still verified. No allowlist (see [`Signing::with_policy`]).
    pub fn new(
        secret_key: [u8; 32],
        link_id: u8,
        sign_outgoing: bool,
        allow_unsigned: bool,
    ) -> Self {
        let policy = SigningPolicy {
            link_id,
            sign_outgoing,
            allow_unsigned,
            unsigned_allowlist: Vec::new(),
        };
        Self::with_policy(SecretKey::from_bytes(secret_key), policy, 0)
    }

    /// A key, a policy and our starting timestamp (10 µs units since 2015).
    pub fn with_policy(key: SecretKey, policy: SigningPolicy, initial_timestamp: u64) -> Self {
        Signing {
            state: Mutex::new(SigningState::new(key, policy, initial_timestamp)),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, SigningState> {
        // The state stays consistent whatever panicked while holding it: every update is a
        // single assignment.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Link id written into outgoing signatures.
    pub fn link_id(&self) -> u8 {
        self.lock().policy().link_id
    }

    /// Whether the encoder signs outgoing frames.
    pub fn sign_outgoing(&self) -> bool {
        self.lock().policy().sign_outgoing
    }

    /// Whether unsigned (and MAVLink 1) frames are accepted on receive.
    pub fn allow_unsigned(&self) -> bool {
        self.lock().policy().allow_unsigned
    }

    /// The counters so far.
    pub fn stats(&self) -> SigningStats {
        self.lock().stats()
    }

    /// Our signing timestamp (for persisting it).
    pub fn timestamp(&self) -> u64 {
        self.lock().timestamp()
    }
}

impl Signing {
    /// Strict signing of a link between two programs of ours (the vehicle link): sign
    /// everything, accept only frames signed with `key`, no unsigned ids; our timestamp starts
    /// at the wall clock.
    pub fn strict(key: SecretKey) -> Self {
        let policy = SigningPolicy {
            unsigned_allowlist: Vec::new(),
            ..SigningPolicy::default()
        };
        Self::with_policy(key, policy, wall_clock_timestamp())
    }

    /// [`Signing::strict`] with the key in `path` (64 hex digits on one line); the message
    /// names the file.
    pub fn strict_from_key_file(path: &std::path::Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|error| format!("signing key file {}: {error}", path.display()))?;
        let key = SecretKey::parse_hex(&text)
            .map_err(|error| format!("signing key file {}: {error}", path.display()))?;
        Ok(Self::strict(key))
    }
}

/// The system wall clock as a signing timestamp.
pub fn wall_clock_timestamp() -> u64 {
    let unix_usec = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX));
    timestamp_from_unix_usec(unix_usec)
}

impl std::fmt::Debug for Signing {
    // Never prints the key (SecretKey's Debug does not either).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Signing")
            .field("policy", self.lock().policy())
            .finish_non_exhaustive()
    }
}

/// Encodes messages as MAVLink 2 frames from one (system id, component id), with a running
/// sequence number.
#[derive(Debug, Clone)]
pub struct Encoder {
    system_id: u8,
    component_id: u8,
    sequence: u8,
    signing: Option<Arc<Signing>>,
}

impl Encoder {
    /// An unsigned encoder; the first frame has sequence 0.
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Self {
            system_id,
            component_id,
            sequence: 0,
            signing: None,
        }
    }

    /// Sign outgoing frames with `signing` (when its `sign_outgoing` is set).
    pub fn with_signing(mut self, signing: Arc<Signing>) -> Self {
        self.signing = Some(signing);
        self
    }

    /// Replace (or remove, with `None`) the signing configuration.
    pub fn set_signing(&mut self, signing: Option<Arc<Signing>>) {
        self.signing = signing;
    }

    /// The signing configuration, if any.
    pub fn signing(&self) -> Option<&Arc<Signing>> {
        self.signing.as_ref()
    }

    pub fn system_id(&self) -> u8 {
        self.system_id
    }

    pub fn component_id(&self) -> u8 {
        self.component_id
    }

    /// Sequence number the next frame will carry.
    pub fn sequence(&self) -> u8 {
        self.sequence
    }

    /// Appends `msg` to `out` as one MAVLink 2 frame (signed when signing is configured with
    /// `sign_outgoing`), advances the sequence number (wrapping) and returns the number of bytes
    /// appended. Never panics: every message of the dialect fits a MAVLink 2 frame, and the
    /// system id is 8-bit.
    pub fn encode(&mut self, msg: &MavMessage, out: &mut Vec<u8>) -> usize {
        let header = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);

        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(header, msg);
        let bytes = raw.raw_bytes();
        match &self.signing {
            Some(signing) if signing.sign_outgoing() => {
                let mut frame = bytes.to_vec();
                signing.lock().sign(&mut frame, wall_clock_timestamp());
                out.extend_from_slice(&frame);
                frame.len()
            }
            _ => {
                out.extend_from_slice(bytes);
                bytes.len()
            }
        }
    }

    /// [`Encoder::encode`] into a new buffer.
    pub fn encode_to_vec(&mut self, msg: &MavMessage) -> Vec<u8> {
        let mut out = Vec::with_capacity(consts::MAX_FRAME_SIZE);
        self.encode(msg, &mut out);
        out
    }
}

/// Why a CRC-valid frame was refused by [`decode_datagram`].
#[derive(Debug, thiserror::Error)]
pub enum Rejection {
    /// The payload does not decode: unknown message id, invalid enum value, oversized payload.
    #[error("message {message_id} from {}/{}: {error}", header.system_id, header.component_id)]
    Parse {
        header: MavHeader,
        message_id: u32,
        #[source]
        error: ParserError,
    },
    /// An unsigned MAVLink 2 frame, or a MAVLink 1 frame, while signing is required.
    #[error("unsigned message {message_id} from {}/{} refused: signing required", header.system_id, header.component_id)]
    Unsigned { header: MavHeader, message_id: u32 },
    /// A signed frame whose signature does not verify (wrong key, altered frame).
    #[error("message {message_id} from {}/{} refused: bad signature", header.system_id, header.component_id)]
    BadSignature { header: MavHeader, message_id: u32 },
    /// Signed with the key, but not newer than its stream's last frame.
    #[error("message {message_id} from {}/{} refused: replayed timestamp", header.system_id, header.component_id)]
    Replay { header: MavHeader, message_id: u32 },
    /// Signed with the key, a new stream more than 60 s older than our timestamp.
    #[error("message {message_id} from {}/{} refused: stale new stream", header.system_id, header.component_id)]
    StaleStream { header: MavHeader, message_id: u32 },
}

impl Rejection {
    fn from_cause(cause: RejectCause, header: MavHeader, message_id: u32) -> Self {
        match cause {
            RejectCause::Unsigned => Rejection::Unsigned { header, message_id },
            RejectCause::BadSignature => Rejection::BadSignature { header, message_id },
            RejectCause::Replay => Rejection::Replay { header, message_id },
            RejectCause::StaleStream => Rejection::StaleStream { header, message_id },
        }
    }
}

/// Everything [`decode_datagram`] found in one datagram.
#[derive(Debug, Default)]
pub struct DecodeOutcome {
    /// Accepted frames, in datagram order.
    pub frames: Vec<(MavHeader, MavMessage)>,
    /// CRC-valid frames that were refused (parse error, signature policy), in datagram order.
    pub rejected: Vec<Rejection>,
    /// Number of stretches of bytes that belong to no CRC-valid frame: noise, truncated or
    /// corrupted frames, frames of messages this dialect does not know. Each maximal stretch
    /// (before, between or after frames) counts once.
    pub garbled: usize,
    /// Total length of those stretches, in bytes.
    pub garbage_bytes: usize,
}

impl DecodeOutcome {
    /// Rejected frames plus garbled stretches.
    pub fn dropped(&self) -> usize {
        self.rejected.len() + self.garbled
    }

    /// Nothing was dropped (every byte belonged to an accepted frame).
    pub fn is_clean(&self) -> bool {
        self.rejected.is_empty() && self.garbled == 0
    }
}

/// The frame scan's dialect: ours, and the CRC extras of the ArduPilot dialect's other messages
/// ([`crate::foreign`]), so that their frames are found as frames (and then refused as not
/// ours by [`parse_frame`]: `UnknownMessage`), not taken for garbage.
struct ScanDialect;

impl mavlink_core::Dialect for ScanDialect {
    type Message = MavMessage;
    type EncodeError = std::convert::Infallible;

    fn message_id(&self, message: &MavMessage) -> u32 {
        message.message_id()
    }

    fn extra_crc(&self, message_id: u32) -> Option<u8> {
        Some(
            foreign_message(message_id)
                .map_or_else(|| MavMessage::extra_crc(message_id), |(crc, _)| crc),
        )
    }

    fn decode(
        &self,
        version: MavlinkVersion,
        message_id: u32,
        payload: &[u8],
    ) -> Result<MavMessage, ParserError> {
        MavMessage::parse(version, message_id, payload)
    }

    fn encode(
        &self,
        version: MavlinkVersion,
        message: &MavMessage,
        payload: &mut [u8],
    ) -> Result<usize, Self::EncodeError> {
        Ok(message.ser(version, payload))
    }
}

/// The CRC extra and the name of an ArduPilot message our dialect does not define.
pub fn foreign_message(message_id: u32) -> Option<(u8, &'static str)> {
    let table = crate::foreign::FOREIGN_MESSAGES;
    let at = table
        .binary_search_by_key(&message_id, |(id, _, _)| *id)
        .ok()?;
    let (_, crc, name) = table[at];
    Some((crc, name))
}

/// The CRC-valid frames of one datagram, and what lies between them.
#[derive(Debug, Default)]
pub struct FrameScan<'a> {
    /// CRC-valid frames (of message ids this dialect knows, or of the ArduPilot dialect's other
    /// ids: see [`foreign_message`]), in datagram order.
    pub frames: Vec<RawFrame<'a>>,
    /// Maximal stretches of bytes that belong to no CRC-valid frame.
    pub garbled: usize,
    /// Total length of those stretches, in bytes.
    pub garbage_bytes: usize,
}

/// Finds every CRC-valid MAVLink 1 and MAVLink 2 frame in `bytes` (one UDP datagram).
///
/// Several frames per datagram are handled, and garbage before, between or after them is
/// skipped: a marker byte whose frame does not check is retried from the next byte, and a
/// candidate frame running past the end of the datagram does not hide the frames inside it.
/// Never panics; the work is bounded (linear in `bytes.len()` times the maximum frame size).
pub fn split_frames(bytes: &[u8]) -> FrameScan<'_> {
    let mut scan = FrameScan::default();
    // End of the last CRC-valid frame: everything between it and the next one is garbage.
    let mut cursor = 0usize;
    // Where the current reader started (a reader is restarted past a stuck candidate).
    let mut scan_from = 0usize;

    while scan_from < bytes.len() {
        let slice = &bytes[scan_from..];
        let mut reader = MavlinkReader::with_capacity(slice.len(), slice);
        // Raw reads never skip a CRC-valid frame, so we can locate and count ourselves.
        while let Ok(raw) = reader.read_any_raw_message_with_dialect(&ScanDialect) {
            let frame = raw_frame_bytes(&raw);
            let Some(start) = find_frame(bytes, scan_from.max(cursor), frame) else {
                // Cannot happen (the frame was read from `bytes`); stay safe regardless.
                break;
            };
            if start > cursor {
                scan.garbled += 1;
                scan.garbage_bytes += start - cursor;
            }
            cursor = start + frame.len();
            scan.frames.push(RawFrame {
                bytes: &bytes[start..cursor],
            });
        }
        // End of data. A candidate frame that claimed more bytes than were left stops the
        // reader; restart just past its marker so that frames inside it are still found.
        match stuck_candidate(bytes, cursor.max(scan_from)) {
            Some(marker) => scan_from = marker + 1,
            None => break,
        }
    }

    if bytes.len() > cursor {
        scan.garbled += 1;
        scan.garbage_bytes += bytes.len() - cursor;
    }
    scan
}

/// Decodes every MAVLink 1 and MAVLink 2 frame in `bytes` (one UDP datagram), framed as
/// [`split_frames`] does.
///
/// With `signing`, signed MAVLink 2 frames must verify (key, replay state); unsigned ones and
/// MAVLink 1 are accepted only as its policy allows. With `None`, signatures are not checked
/// (signed frames are accepted as they are).
///
/// Never panics; the work is bounded (linear in `bytes.len()` times the maximum frame size).
pub fn decode_datagram(bytes: &[u8], signing: Option<&Signing>) -> DecodeOutcome {
    let scan = split_frames(bytes);
    let mut outcome = DecodeOutcome {
        garbled: scan.garbled,
        garbage_bytes: scan.garbage_bytes,
        ..DecodeOutcome::default()
    };
    let now = signing.map(|_| wall_clock_timestamp());
    for frame in &scan.frames {
        let header = frame_header(frame);
        let message_id = frame.message_id();
        let verdict = match (signing, now) {
            (Some(signing), Some(now)) => signing.lock().verify(frame, now).map(|_| ()),
            _ => Ok(()),
        };
        if let Err(cause) = verdict {
            outcome
                .rejected
                .push(Rejection::from_cause(cause, header, message_id));
            continue;
        }
        match parse_frame(frame) {
            Ok(msg) => outcome.frames.push((header, msg)),
            Err(error) => outcome.rejected.push(Rejection::Parse {
                header,
                message_id,
                error,
            }),
        }
    }
    outcome
}

/// The header of a CRC-valid frame.
pub fn frame_header(frame: &RawFrame<'_>) -> MavHeader {
    let sequence_at = if frame.is_v2() { 4 } else { 2 };
    MavHeader {
        system_id: u32::from(frame.system_id()),
        component_id: frame.component_id(),
        sequence: frame.bytes.get(sequence_at).copied().unwrap_or(0),
    }
}

/// The message of a CRC-valid frame (its signature is not looked at).
pub fn parse_frame(frame: &RawFrame<'_>) -> Result<MavMessage, ParserError> {
    let version = if frame.is_v2() {
        MavlinkVersion::V2
    } else {
        MavlinkVersion::V1
    };
    MavMessage::parse(version, frame.message_id(), frame.payload())
}

fn raw_frame_bytes(raw: &MAVLinkMessageRaw) -> &[u8] {
    match raw {
        MAVLinkMessageRaw::V1(raw) => raw.raw_bytes(),
        MAVLinkMessageRaw::V2(raw) => raw.raw_bytes(),
    }
}

/// First position at or after `from` where `frame` occurs in `bytes`. The reader returns the
/// first CRC-valid candidate after its position, so the first identical byte run is that frame.
fn find_frame(bytes: &[u8], from: usize, frame: &[u8]) -> Option<usize> {
    let first = *frame.first()?;
    let haystack = bytes.get(from..)?;
    haystack
        .iter()
        .enumerate()
        .filter(|&(_, &b)| b == first)
        .map(|(i, _)| i)
        .find(|&i| haystack[i..].starts_with(frame))
        .map(|i| from + i)
}

/// The marker at which a reader starting at `from` (with no valid frame left) waits for more
/// data: the first marker whose candidate frame runs past the end of `bytes`. Mirrors the
/// framing rules of mavlink-core's decoder: complete candidates before it were all refused.
fn stuck_candidate(bytes: &[u8], from: usize) -> Option<usize> {
    let mut i = from;
    while i < bytes.len() {
        let marker = bytes[i];
        if marker != MAV_STX && marker != MAV_STX_V2 {
            i += 1;
            continue;
        }
        let rest = &bytes[i..];
        let is_v2 = marker == MAV_STX_V2;
        let prefix = if is_v2 { 3 } else { 2 };
        if rest.len() < prefix {
            return Some(i);
        }
        let payload_len = usize::from(rest[consts::PAYLOAD_LEN_OFFSET]);
        let frame_len = if is_v2 {
            let iflags = rest[v2::INCOMPAT_FLAGS_OFFSET];
            if iflags & !v2::SUPPORTED_IFLAGS != 0 {
                // Refused before its length is looked at.
                i += 1;
                continue;
            }
            let header = if iflags & v2::IFLAG_SYSID32 != 0 {
                v2::MIN_HEADER_SIZE + v2::SYSID32_EXTRA_HEADER_SIZE
            } else {
                v2::MIN_HEADER_SIZE
            };
            let signature = if iflags & v2::IFLAG_SIGNED != 0 {
                v2::SIGNATURE_SIZE
            } else {
                0
            };
            consts::STX_SIZE + header + payload_len + consts::CHECKSUM_SIZE + signature
        } else {
            consts::STX_SIZE + consts::v1::HEADER_SIZE + payload_len + consts::CHECKSUM_SIZE
        };
        if rest.len() < frame_len {
            return Some(i);
        }
        i += 1;
    }
    None
}
