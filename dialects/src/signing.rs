//! MAVLink 2 message signing as a sans-IO state machine: frames and the current time in,
//! verdicts and signed frames out.
//!
//! A signed frame carries 13 more bytes after its CRC: the sender's link id, a 48-bit timestamp
//! (10 µs units since 2015-01-01 00:00 UTC) and the first 6 bytes of
//! `SHA-256(secret key ‖ frame up to and including the CRC ‖ link id ‖ timestamp)`.
//!
//! [`SigningState`] holds what replay protection needs:
//! - one timestamp per (link id, system id, component id) stream, whoever sends it (it is not
//!   per socket address: a frame replayed from another address is still a replay), moved only
//!   by a frame whose signature verified, so a forged frame with a future timestamp cannot lock
//!   the real key out;
//! - our own timestamp: never behind the wall clock, never behind a verified frame, +1 per
//!   frame we sign. A *new* stream more than 60 s older than it is refused.
//!
//! Signatures are compared in constant time (`subtle`).

use std::collections::HashMap;

use mavlink_core::consts::{self, v2};
use mavlink_core::{MAV_STX_V2, Message};
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use crate::auvpilot::MavMessage;

/// Link id + timestamp + signature.
pub const SIGNATURE_BLOCK_LEN: usize = v2::SIGNATURE_SIZE;
/// Seconds from the unix epoch to 2015-01-01 00:00 UTC, the signing epoch.
pub const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;
/// A new stream more than this much older than our timestamp is refused (60 s in 10 µs units).
pub const NEW_STREAM_MAX_AGE: u64 = 60 * 100_000;
/// Timestamps are 48 bits.
pub const TIMESTAMP_MAX: u64 = (1 << 48) - 1;
/// RADIO_STATUS: sent unsigned by radios that do not know the key; accepted unsigned by default.
pub const MSG_RADIO_STATUS: u32 = 109;
/// SETUP_SIGNING (id 256).
pub const MSG_SETUP_SIGNING: u32 = 256;

/// A signing timestamp (10 µs units since 2015-01-01) from unix time in microseconds.
pub fn timestamp_from_unix_usec(unix_usec: u64) -> u64 {
    (unix_usec.saturating_sub(SIGNING_EPOCH_UNIX_S * 1_000_000) / 10).min(TIMESTAMP_MAX)
}

/// The 32-byte shared secret. Its `Debug` never prints it.
#[derive(Clone, PartialEq, Eq)]
pub struct SecretKey([u8; 32]);

/// Why a key text does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    #[error("expected 64 hex digits on one line, found {0} characters")]
    Length(usize),
    #[error("character {position} ({character:?}) is not a hex digit")]
    NotHex { position: usize, character: char },
}

impl SecretKey {
    pub fn from_bytes(bytes: [u8; 32]) -> Self {
        SecretKey(bytes)
    }

    pub fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// 64 hex digits (either case), surrounding whitespace (a trailing newline) ignored.
    pub fn parse_hex(text: &str) -> Result<Self, KeyError> {
        let text = text.trim();
        let chars: Vec<char> = text.chars().collect();
        if chars.len() != 64 {
            return Err(KeyError::Length(chars.len()));
        }
        let mut key = [0u8; 32];
        for (position, &character) in chars.iter().enumerate() {
            let digit = character.to_digit(16).ok_or(KeyError::NotHex {
                position: position + 1,
                character,
            })?;
            key[position / 2] |= (digit as u8) << if position % 2 == 0 { 4 } else { 0 };
        }
        Ok(SecretKey(key))
    }

    /// 64 lowercase hex digits.
    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }
}

impl std::fmt::Debug for SecretKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SecretKey(..)")
    }
}

/// What a link accepts and how it signs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SigningPolicy {
    /// Our link id, written into every signature we make.
    pub link_id: u8,
    /// Sign every outgoing frame.
    pub sign_outgoing: bool,
    /// Accept every unsigned frame (MAVLink 1 included). Signed frames are verified regardless.
    pub allow_unsigned: bool,
    /// Message ids accepted unsigned even when `allow_unsigned` is off.
    pub unsigned_allowlist: Vec<u32>,
}

impl Default for SigningPolicy {
    fn default() -> Self {
        SigningPolicy {
            link_id: 0,
            sign_outgoing: true,
            allow_unsigned: false,
            unsigned_allowlist: vec![MSG_RADIO_STATUS],
        }
    }
}

/// Why a CRC-valid frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RejectCause {
    /// Unsigned (or MAVLink 1) and not on the allowlist.
    Unsigned,
    /// The signature does not verify with our key.
    BadSignature,
    /// Signed with our key, but its timestamp is not after its stream's last one.
    Replay,
    /// A stream we have not seen, more than 60 s older than our timestamp.
    StaleStream,
}

impl RejectCause {
    pub fn name(self) -> &'static str {
        match self {
            RejectCause::Unsigned => "unsigned",
            RejectCause::BadSignature => "bad_signature",
            RejectCause::Replay => "replay",
            RejectCause::StaleStream => "stale_stream",
        }
    }
}

/// How an accepted frame got in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Accepted {
    /// Signed with our key, fresh.
    Signed,
    /// Unsigned, allowed by the policy (allowlist or `allow_unsigned`).
    Unsigned,
}

/// Counters of a link's signing, by outcome.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SigningStats {
    pub accepted_signed: u64,
    pub accepted_unsigned: u64,
    pub signed_out: u64,
    pub unsigned: u64,
    pub bad_signature: u64,
    pub replay: u64,
    pub stale_stream: u64,
}

impl SigningStats {
    pub fn rejected(&self) -> u64 {
        self.unsigned + self.bad_signature + self.replay + self.stale_stream
    }

    fn count(&mut self, cause: RejectCause) {
        let counter = match cause {
            RejectCause::Unsigned => &mut self.unsigned,
            RejectCause::BadSignature => &mut self.bad_signature,
            RejectCause::Replay => &mut self.replay,
            RejectCause::StaleStream => &mut self.stale_stream,
        };
        *counter += 1;
    }
}

impl std::fmt::Display for SigningStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "accepted_signed={} accepted_unsigned={} rejected: unsigned={} bad_signature={} replay={} stale_stream={}; signed_out={}",
            self.accepted_signed,
            self.accepted_unsigned,
            self.unsigned,
            self.bad_signature,
            self.replay,
            self.stale_stream,
            self.signed_out
        )
    }
}

/// One CRC-valid frame as it sits in a datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawFrame<'a> {
    /// The whole frame, signature included.
    pub bytes: &'a [u8],
}

impl<'a> RawFrame<'a> {
    pub fn is_v2(&self) -> bool {
        self.bytes.first() == Some(&MAV_STX_V2)
    }

    fn header_len(&self) -> usize {
        if self.is_v2() {
            consts::STX_SIZE + v2::MIN_HEADER_SIZE
        } else {
            consts::STX_SIZE + consts::v1::HEADER_SIZE
        }
    }

    pub fn payload_len(&self) -> usize {
        self.bytes
            .get(consts::PAYLOAD_LEN_OFFSET)
            .map_or(0, |&n| usize::from(n))
    }

    pub fn is_signed(&self) -> bool {
        self.is_v2()
            && self
                .bytes
                .get(v2::INCOMPAT_FLAGS_OFFSET)
                .is_some_and(|flags| flags & v2::IFLAG_SIGNED != 0)
    }

    /// Sender's system id (MAVLink 1 and 2 keep it at different offsets).
    pub fn system_id(&self) -> u8 {
        let at = if self.is_v2() { 5 } else { 3 };
        self.bytes.get(at).copied().unwrap_or(0)
    }

    pub fn component_id(&self) -> u8 {
        let at = if self.is_v2() { 6 } else { 4 };
        self.bytes.get(at).copied().unwrap_or(0)
    }

    pub fn message_id(&self) -> u32 {
        if self.is_v2() {
            match self.bytes.get(7..10) {
                Some(id) => u32::from_le_bytes([id[0], id[1], id[2], 0]),
                None => 0,
            }
        } else {
            self.bytes.get(5).map_or(0, |&id| u32::from(id))
        }
    }

    pub fn payload(&self) -> &'a [u8] {
        let start = self.header_len();
        self.bytes
            .get(start..start + self.payload_len())
            .unwrap_or(&[])
    }

    /// (link id, timestamp, signature) of a signed frame.
    pub fn signature_block(&self) -> Option<(u8, u64, &'a [u8])> {
        if !self.is_signed() {
            return None;
        }
        let start = self.bytes.len().checked_sub(SIGNATURE_BLOCK_LEN)?;
        let block = &self.bytes[start..];
        let mut timestamp = [0u8; 8];
        timestamp[..6].copy_from_slice(&block[1..7]);
        Some((block[0], u64::from_le_bytes(timestamp), &block[7..]))
    }

    /// The signed bytes: everything before the 6 signature bytes.
    fn signed_part(&self) -> &'a [u8] {
        &self.bytes[..self.bytes.len().saturating_sub(v2::SIGNATURE_VALUE_SIZE)]
    }
}

/// `SHA-256(key ‖ signed_part)[..6]`.
fn signature(key: &SecretKey, signed_part: &[u8]) -> [u8; 6] {
    let mut hasher = Sha256::new();
    hasher.update(key.as_bytes());
    hasher.update(signed_part);
    let digest = hasher.finalize();
    let mut out = [0u8; 6];
    out.copy_from_slice(&digest[..6]);
    out
}

/// The signing state of one link: key, policy, our timestamp and the stream timestamps.
#[derive(Debug, Clone)]
pub struct SigningState {
    key: SecretKey,
    policy: SigningPolicy,
    /// Our timestamp: the next frame we sign carries at least this.
    timestamp: u64,
    streams: HashMap<(u8, u8, u8), u64>,
    stats: SigningStats,
}

impl SigningState {
    /// `initial_timestamp`: where our timestamp starts (the persisted one, advanced; it still
    /// moves up to the wall clock on the first call).
    pub fn new(key: SecretKey, policy: SigningPolicy, initial_timestamp: u64) -> Self {
        SigningState {
            key,
            policy,
            timestamp: initial_timestamp.min(TIMESTAMP_MAX),
            streams: HashMap::new(),
            stats: SigningStats::default(),
        }
    }

    pub fn policy(&self) -> &SigningPolicy {
        &self.policy
    }

    pub fn stats(&self) -> SigningStats {
        self.stats
    }

    /// Our timestamp (the least the next signed frame carries).
    pub fn timestamp(&self) -> u64 {
        self.timestamp
    }

    /// Moves our timestamp up to `timestamp` (never down).
    pub fn advance_to(&mut self, timestamp: u64) {
        self.timestamp = self.timestamp.max(timestamp.min(TIMESTAMP_MAX));
    }

    /// A new key (SETUP_SIGNING). The stream timestamps stay: they only ever move forward.
    pub fn set_key(&mut self, key: SecretKey) {
        self.key = key;
    }

    pub fn key(&self) -> &SecretKey {
        &self.key
    }

    /// The last timestamp accepted on a stream (tests, diagnostics).
    pub fn stream_timestamp(&self, link_id: u8, system_id: u8, component_id: u8) -> Option<u64> {
        self.streams
            .get(&(link_id, system_id, component_id))
            .copied()
    }

    /// Checks one received frame. `now` is the current signing timestamp (wall clock). Only an
    /// accepted signed frame changes the stream timestamps; every refusal is counted.
    pub fn verify(&mut self, frame: &RawFrame<'_>, now: u64) -> Result<Accepted, RejectCause> {
        self.advance_to(now);
        let verdict = self.check(frame);
        match verdict {
            Ok(Accepted::Signed) => self.stats.accepted_signed += 1,
            Ok(Accepted::Unsigned) => self.stats.accepted_unsigned += 1,
            Err(cause) => self.stats.count(cause),
        }
        verdict
    }

    fn check(&mut self, frame: &RawFrame<'_>) -> Result<Accepted, RejectCause> {
        let Some((link_id, timestamp, value)) = frame.signature_block() else {
            let allowed = self.policy.allow_unsigned
                || self.policy.unsigned_allowlist.contains(&frame.message_id());
            return if allowed {
                Ok(Accepted::Unsigned)
            } else {
                Err(RejectCause::Unsigned)
            };
        };
        let expected = signature(&self.key, frame.signed_part());
        if !bool::from(expected.ct_eq(value)) {
            return Err(RejectCause::BadSignature);
        }
        let stream = (link_id, frame.system_id(), frame.component_id());
        match self.streams.get(&stream) {
            Some(&last) if timestamp <= last => return Err(RejectCause::Replay),
            None if timestamp.saturating_add(NEW_STREAM_MAX_AGE) < self.timestamp => {
                return Err(RejectCause::StaleStream);
            }
            _ => {}
        }
        self.streams.insert(stream, timestamp);
        self.advance_to(timestamp);
        Ok(Accepted::Signed)
    }

    /// Signs one unsigned MAVLink 2 frame in place: sets the signed flag, recomputes the CRC,
    /// appends link id, timestamp and signature. `now` is the current signing timestamp. A frame
    /// that is not a complete unsigned MAVLink 2 frame is left as it is (returns false).
    pub fn sign(&mut self, frame: &mut Vec<u8>, now: u64) -> bool {
        let header_len = consts::STX_SIZE + v2::MIN_HEADER_SIZE;
        let Some(&len) = frame.get(consts::PAYLOAD_LEN_OFFSET) else {
            return false;
        };
        let crc_at = header_len + usize::from(len);
        let unsigned_v2 = frame[0] == MAV_STX_V2
            && frame.len() == crc_at + consts::CHECKSUM_SIZE
            && frame[v2::INCOMPAT_FLAGS_OFFSET] & !v2::SUPPORTED_IFLAGS == 0
            && frame[v2::INCOMPAT_FLAGS_OFFSET] & (v2::IFLAG_SIGNED | v2::IFLAG_SYSID32) == 0;
        if !unsigned_v2 {
            return false;
        }
        self.advance_to(now);
        let message_id = RawFrame { bytes: frame }.message_id();
        frame[v2::INCOMPAT_FLAGS_OFFSET] |= v2::IFLAG_SIGNED;
        let crc = mavlink_core::calculate_crc(
            &frame[consts::STX_SIZE..crc_at],
            MavMessage::extra_crc(message_id),
        );
        frame[crc_at..].copy_from_slice(&crc.to_le_bytes());
        frame.push(self.policy.link_id);
        frame.extend_from_slice(&self.timestamp.to_le_bytes()[..6]);
        let value = signature(&self.key, frame);
        frame.extend_from_slice(&value);
        self.timestamp = (self.timestamp + 1).min(TIMESTAMP_MAX);
        self.stats.signed_out += 1;
        true
    }
}
