//! Frames in and out of the GCS link.
//!
//! Most messages go through the generated dialect. Four do not: COMMAND_LONG, COMMAND_INT,
//! MISSION_ITEM_INT and MISSION_ITEM carry a command id (and a frame) as an enum, and the
//! generated parser refuses a frame whose enum value it does not know. A ground station that
//! sends a command or a mission item we do not know must still get a COMMAND_ACK or a
//! MISSION_ACK saying so, so those four are decoded here with their enums as plain numbers,
//! and COMMAND_ACK / MISSION_ITEM_INT are encoded here the same way.

use auvpilot_dialect::auvpilot::{
    COMMAND_ACK_DATA, COMMAND_INT_DATA, COMMAND_LONG_DATA, MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA,
};
use auvpilot_dialect::codec::{decode_datagram, MavHeader, MavMessage, Message};
use mavlink_core::{
    MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavlinkReader, MavlinkVersion, MessageData,
};

// The messages decoded and encoded raw (their command and frame fields may hold values the
// dialect's enums cannot carry).
pub const MSG_MISSION_ITEM: u32 = MISSION_ITEM_DATA::ID;
pub const MSG_MISSION_ITEM_INT: u32 = MISSION_ITEM_INT_DATA::ID;
pub const MSG_COMMAND_INT: u32 = COMMAND_INT_DATA::ID;
pub const MSG_COMMAND_LONG: u32 = COMMAND_LONG_DATA::ID;
pub const MSG_COMMAND_ACK: u32 = COMMAND_ACK_DATA::ID;

const RAW_IDS: [u32; 4] = [
    MSG_MISSION_ITEM,
    MSG_MISSION_ITEM_INT,
    MSG_COMMAND_INT,
    MSG_COMMAND_LONG,
];

/// MISSION_ITEM_INT as it travels, with the command, frame and mission type as numbers. The
/// floats are copied, never computed on, so their bits (NaN payloads included) stay as sent.
#[derive(Debug, Clone, Copy, Default)]
pub struct RawMissionItem {
    pub params: [f32; 4],
    pub x: i32,
    pub y: i32,
    pub z: f32,
    pub seq: u16,
    pub command: u16,
    pub target_system: u8,
    pub target_component: u8,
    pub frame: u8,
    pub current: u8,
    pub autocontinue: u8,
    pub mission_type: u8,
}

impl RawMissionItem {
    /// Field-by-field equality with floats compared by their bits (so NaN equals the same NaN).
    pub fn bits_eq(&self, other: &RawMissionItem) -> bool {
        self.params.map(f32::to_bits) == other.params.map(f32::to_bits)
            && self.z.to_bits() == other.z.to_bits()
            && (self.x, self.y, self.seq, self.command, self.frame)
                == (other.x, other.y, other.seq, other.command, other.frame)
            && (self.current, self.autocontinue, self.mission_type)
                == (other.current, other.autocontinue, other.mission_type)
    }

    /// Wire payload of MISSION_ITEM_INT (id 73), before trailing-zero truncation.
    pub fn payload(&self) -> [u8; 38] {
        let mut p = [0u8; 38];
        for (i, param) in self.params.iter().enumerate() {
            p[i * 4..i * 4 + 4].copy_from_slice(&param.to_le_bytes());
        }
        p[16..20].copy_from_slice(&self.x.to_le_bytes());
        p[20..24].copy_from_slice(&self.y.to_le_bytes());
        p[24..28].copy_from_slice(&self.z.to_le_bytes());
        p[28..30].copy_from_slice(&self.seq.to_le_bytes());
        p[30..32].copy_from_slice(&self.command.to_le_bytes());
        p[32] = self.target_system;
        p[33] = self.target_component;
        p[34] = self.frame;
        p[35] = self.current;
        p[36] = self.autocontinue;
        p[37] = self.mission_type;
        p
    }
}

/// A mission item as received: MISSION_ITEM_INT, or the legacy MISSION_ITEM with float x / y.
#[derive(Debug, Clone, Copy)]
pub struct ReceivedItem {
    /// With `x` / `y` zero when `legacy_xy` is set (they are scaled once the frame is checked).
    pub item: RawMissionItem,
    pub legacy_xy: Option<[f32; 2]>,
}

/// COMMAND_LONG or COMMAND_INT with the command as a number.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RawCommand {
    pub command: u16,
    pub params: [f32; 7],
    /// COMMAND_INT's x / y (params 5 and 6 as integers); `None` for COMMAND_LONG.
    pub int_xy: Option<[i32; 2]>,
    pub target_system: u8,
    pub target_component: u8,
}

/// One decoded frame. (Short-lived, one per frame: not worth a box.)
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Incoming {
    Message(MavMessage),
    MissionItem(ReceivedItem),
    Command(RawCommand),
}

/// Little-endian field reader over a payload zero-extended to its full length (MAVLink 2
/// truncates trailing zeros).
struct Payload<const N: usize>([u8; N]);

impl<const N: usize> Payload<N> {
    fn new(bytes: &[u8]) -> Self {
        let mut full = [0u8; N];
        let n = bytes.len().min(N);
        full[..n].copy_from_slice(&bytes[..n]);
        Payload(full)
    }
    fn f32(&self, at: usize) -> f32 {
        f32::from_le_bytes([self.0[at], self.0[at + 1], self.0[at + 2], self.0[at + 3]])
    }
    fn i32(&self, at: usize) -> i32 {
        i32::from_le_bytes([self.0[at], self.0[at + 1], self.0[at + 2], self.0[at + 3]])
    }
    fn u16(&self, at: usize) -> u16 {
        u16::from_le_bytes([self.0[at], self.0[at + 1]])
    }
    fn u8(&self, at: usize) -> u8 {
        self.0[at]
    }
}

fn raw_mission_item(payload: &[u8]) -> RawMissionItem {
    let p = Payload::<38>::new(payload);
    RawMissionItem {
        params: [p.f32(0), p.f32(4), p.f32(8), p.f32(12)],
        x: p.i32(16),
        y: p.i32(20),
        z: p.f32(24),
        seq: p.u16(28),
        command: p.u16(30),
        target_system: p.u8(32),
        target_component: p.u8(33),
        frame: p.u8(34),
        current: p.u8(35),
        autocontinue: p.u8(36),
        mission_type: p.u8(37),
    }
}

fn decode_raw(message_id: u32, payload: &[u8]) -> Option<Incoming> {
    match message_id {
        MSG_MISSION_ITEM_INT => Some(Incoming::MissionItem(ReceivedItem {
            item: raw_mission_item(payload),
            legacy_xy: None,
        })),
        MSG_MISSION_ITEM => {
            // Same layout, x / y as floats.
            let mut item = raw_mission_item(payload);
            let p = Payload::<38>::new(payload);
            item.x = 0;
            item.y = 0;
            Some(Incoming::MissionItem(ReceivedItem {
                item,
                legacy_xy: Some([p.f32(16), p.f32(20)]),
            }))
        }
        MSG_COMMAND_LONG => {
            let p = Payload::<33>::new(payload);
            Some(Incoming::Command(RawCommand {
                command: p.u16(28),
                params: std::array::from_fn(|i| p.f32(i * 4)),
                int_xy: None,
                target_system: p.u8(30),
                target_component: p.u8(31),
            }))
        }
        MSG_COMMAND_INT => {
            let p = Payload::<35>::new(payload);
            let (x, y) = (p.i32(16), p.i32(20));
            Some(Incoming::Command(RawCommand {
                command: p.u16(28),
                params: [
                    p.f32(0),
                    p.f32(4),
                    p.f32(8),
                    p.f32(12),
                    x as f32,
                    y as f32,
                    p.f32(24),
                ],
                int_xy: Some([x, y]),
                target_system: p.u8(30),
                target_component: p.u8(31),
            }))
        }
        _ => None,
    }
}

/// MISSION_ITEM_INT and the legacy MISSION_ITEM share every field but x / y: `$x`, `$y`.
macro_rules! raw_item_from {
    ($d:expr, $x:expr, $y:expr) => {
        RawMissionItem {
            params: [$d.param1, $d.param2, $d.param3, $d.param4],
            x: $x,
            y: $y,
            z: $d.z,
            seq: $d.seq,
            command: $d.command as u16,
            target_system: $d.target_system,
            target_component: $d.target_component,
            frame: $d.frame as u8,
            current: $d.current,
            autocontinue: $d.autocontinue,
            mission_type: $d.mission_type as u8,
        }
    };
}

fn from_mission_item_int(d: &MISSION_ITEM_INT_DATA) -> RawMissionItem {
    raw_item_from!(d, d.x, d.y)
}

fn from_mission_item(d: &MISSION_ITEM_DATA) -> ReceivedItem {
    ReceivedItem {
        item: raw_item_from!(d, 0, 0),
        legacy_xy: Some([d.x, d.y]),
    }
}

fn from_command_long(d: &COMMAND_LONG_DATA) -> RawCommand {
    RawCommand {
        command: d.command as u16,
        params: [
            d.param1, d.param2, d.param3, d.param4, d.param5, d.param6, d.param7,
        ],
        int_xy: None,
        target_system: d.target_system,
        target_component: d.target_component,
    }
}

fn from_command_int(d: &COMMAND_INT_DATA) -> RawCommand {
    RawCommand {
        command: d.command as u16,
        params: [
            d.param1, d.param2, d.param3, d.param4, d.x as f32, d.y as f32, d.z,
        ],
        int_xy: Some([d.x, d.y]),
        target_system: d.target_system,
        target_component: d.target_component,
    }
}

/// Everything usable in one datagram. Garbage, truncated frames and CRC failures are dropped
/// (counted in `dropped`); never panics.
#[derive(Debug, Default)]
pub struct Decoded {
    pub frames: Vec<(MavHeader, Incoming)>,
    pub dropped: usize,
}

pub fn decode(bytes: &[u8]) -> Decoded {
    let outcome = decode_datagram(bytes, None);
    let mut decoded = Decoded {
        frames: Vec::with_capacity(outcome.frames.len()),
        dropped: outcome.garbled,
    };
    for (header, msg) in outcome.frames {
        let incoming = match &msg {
            MavMessage::MISSION_ITEM_INT(d) => Incoming::MissionItem(ReceivedItem {
                item: from_mission_item_int(d),
                legacy_xy: None,
            }),
            MavMessage::MISSION_ITEM(d) => Incoming::MissionItem(from_mission_item(d)),
            MavMessage::COMMAND_LONG(d) => Incoming::Command(from_command_long(d)),
            MavMessage::COMMAND_INT(d) => Incoming::Command(from_command_int(d)),
            _ => Incoming::Message(msg),
        };
        decoded.frames.push((header, incoming));
    }
    let needs_raw = outcome.rejected.iter().any(|rejection| {
        matches!(rejection, auvpilot_dialect::codec::Rejection::Parse { message_id, .. }
            if RAW_IDS.contains(message_id))
    });
    decoded.dropped += outcome.rejected.len();
    if needs_raw {
        // Rare: a command or item the dialect does not know. Find those frames again, raw.
        let mut reader = MavlinkReader::new(bytes);
        while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
            let id = raw.message_id();
            if !RAW_IDS.contains(&id) {
                continue;
            }
            if MavMessage::parse(raw.version(), id, raw.payload()).is_ok() {
                continue; // already decoded above
            }
            if let Some(incoming) = decode_raw(id, raw.payload()) {
                decoded.dropped = decoded.dropped.saturating_sub(1);
                let header = MavHeader {
                    system_id: raw.system_id(),
                    component_id: raw.component_id(),
                    sequence: raw.sequence(),
                };
                decoded.frames.push((header, incoming));
            }
        }
    }
    decoded
}

/// MAVLink 2 encoder of the GCS link: one running sequence for typed and raw frames.
#[derive(Debug, Clone)]
pub struct Wire {
    system_id: u8,
    component_id: u8,
    sequence: u8,
}

impl Wire {
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Wire {
            system_id,
            component_id,
            sequence: 0,
        }
    }

    pub fn system_id(&self) -> u8 {
        self.system_id
    }

    fn next_header(&mut self) -> MavHeader {
        let header = MavHeader {
            system_id: u32::from(self.system_id),
            component_id: self.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        header
    }

    /// One MAVLink 2 frame of `msg`.
    pub fn encode(&mut self, msg: &MavMessage) -> Vec<u8> {
        let header = self.next_header();
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(header, msg);
        raw.raw_bytes().to_vec()
    }

    /// One MAVLink 2 frame of message `message_id` with `payload` (full length; trailing zeros
    /// are truncated as MAVLink 2 requires).
    pub fn encode_raw(&mut self, message_id: u32, payload: &[u8]) -> Vec<u8> {
        let header = self.next_header();
        let mut len = payload.len().min(255);
        while len > 1 && payload[len - 1] == 0 {
            len -= 1;
        }
        let id = message_id.to_le_bytes();
        let mut frame = Vec::with_capacity(12 + len);
        frame.extend_from_slice(&[
            0xFD,
            len as u8,
            0,
            0,
            header.sequence,
            self.system_id,
            self.component_id,
            id[0],
            id[1],
            id[2],
        ]);
        frame.extend_from_slice(&payload[..len]);
        let crc = mavlink_core::calculate_crc(&frame[1..], MavMessage::extra_crc(message_id));
        frame.extend_from_slice(&crc.to_le_bytes());
        frame
    }

    /// COMMAND_ACK for any command id, addressed to the requester.
    pub fn command_ack(
        &mut self,
        command: u16,
        result: u8,
        target_system: u8,
        target_component: u8,
    ) -> Vec<u8> {
        let mut p = [0u8; 10];
        p[0..2].copy_from_slice(&command.to_le_bytes());
        p[2] = result;
        p[8] = target_system;
        p[9] = target_component;
        self.encode_raw(MSG_COMMAND_ACK, &p)
    }

    /// MISSION_ITEM_INT from stored fields, bit for bit.
    pub fn mission_item_int(&mut self, item: &RawMissionItem) -> Vec<u8> {
        self.encode_raw(MSG_MISSION_ITEM_INT, &item.payload())
    }

    /// Legacy MISSION_ITEM (float x / y) from stored fields.
    pub fn mission_item_float(&mut self, item: &RawMissionItem, xy: [f32; 2]) -> Vec<u8> {
        let mut p = item.payload();
        p[16..20].copy_from_slice(&xy[0].to_le_bytes());
        p[20..24].copy_from_slice(&xy[1].to_le_bytes());
        self.encode_raw(MSG_MISSION_ITEM, &p)
    }
}

/// Parses one of our own frames back (tests and tools).
pub fn parse_frame(frame: &[u8]) -> Option<MavMessage> {
    let mut reader = MavlinkReader::new(frame);
    let raw = reader.read_any_raw_message::<MavMessage>().ok()?;
    let version = match &raw {
        MAVLinkMessageRaw::V1(_) => MavlinkVersion::V1,
        MAVLinkMessageRaw::V2(_) => MavlinkVersion::V2,
    };
    MavMessage::parse(version, raw.message_id(), raw.payload()).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use auvpilot_dialect::auvpilot::{MavCmd, MavFrame, MavMissionType, MavResult};
    use auvpilot_dialect::codec::Encoder;

    #[test]
    fn raw_mission_item_matches_the_generated_layout() {
        let typed = MISSION_ITEM_INT_DATA {
            param1: 1.5,
            param2: f32::NAN,
            param3: -10.0,
            param4: 4.0,
            x: 123_456,
            y: -654_321,
            z: f32::from_bits(0x7fc0_1234),
            seq: 7,
            command: MavCmd::MAV_CMD_NAV_LOITER_TURNS,
            target_system: 1,
            target_component: 1,
            frame: MavFrame::MAV_FRAME_LOCAL_NED,
            current: 0,
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        };
        let frame = Encoder::new(255, 190).encode_to_vec(&MavMessage::MISSION_ITEM_INT(typed));
        let decoded = decode(&frame);
        let Incoming::MissionItem(received) = &decoded.frames[0].1 else {
            panic!("not an item")
        };
        let item = received.item;
        assert_eq!(item.command, 18);
        assert_eq!(item.frame, 1);
        assert_eq!(item.z.to_bits(), 0x7fc0_1234);
        // And back out through the raw encoder, through the generated parser.
        let out = Wire::new(1, 1).mission_item_int(&item);
        let Some(MavMessage::MISSION_ITEM_INT(back)) = parse_frame(&out) else {
            panic!("raw encoding does not parse")
        };
        assert_eq!(from_mission_item_int(&back).payload(), item.payload());
    }

    #[test]
    fn unknown_command_ids_still_decode_and_ack() {
        let typed = COMMAND_LONG_DATA {
            param1: 1.0,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        };
        let mut frame = Encoder::new(255, 190).encode_to_vec(&MavMessage::COMMAND_LONG(typed));
        // Patch the command id (payload offset 28) to an id no dialect defines, fix the CRC.
        let payload_start = 10;
        let len = frame[1] as usize;
        frame[payload_start + 28..payload_start + 30].copy_from_slice(&60_001u16.to_le_bytes());
        let crc = mavlink_core::calculate_crc(
            &frame[1..payload_start + len],
            MavMessage::extra_crc(MSG_COMMAND_LONG),
        );
        frame[payload_start + len..payload_start + len + 2].copy_from_slice(&crc.to_le_bytes());
        let decoded = decode(&frame);
        assert_eq!(decoded.frames.len(), 1);
        let Incoming::Command(command) = decoded.frames[0].1 else {
            panic!("not a command")
        };
        assert_eq!(command.command, 60_001);
        assert_eq!(command.params[0], 1.0);

        let ack = Wire::new(1, 1).command_ack(400, 0, 255, 190);
        let Some(MavMessage::COMMAND_ACK(ack)) = parse_frame(&ack) else {
            panic!("ack does not parse")
        };
        assert_eq!(ack.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
        assert_eq!(ack.result, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!((ack.target_system, ack.target_component), (255, 190));
    }

    #[test]
    fn command_int_layout() {
        let typed = COMMAND_INT_DATA {
            param1: 2.0,
            x: 77,
            y: -3,
            z: 9.0,
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            target_system: 1,
            target_component: 0,
            ..Default::default()
        };
        let frame = Encoder::new(255, 190).encode_to_vec(&MavMessage::COMMAND_INT(typed));
        let Incoming::Command(c) = decode(&frame).frames[0].1 else {
            panic!()
        };
        assert_eq!(c.command, 176);
        assert_eq!(c.int_xy, Some([77, -3]));
        assert_eq!(c.params[6], 9.0);
        let raw = decode_raw(MSG_COMMAND_INT, &frame[10..10 + frame[1] as usize]);
        let Some(Incoming::Command(r)) = raw else {
            panic!()
        };
        assert_eq!(r, c);
    }

    #[test]
    fn garbage_never_panics() {
        let mut seed = 0x1234_5678u32;
        for len in 0..600 {
            let bytes: Vec<u8> = (0..len)
                .map(|_| {
                    seed ^= seed << 13;
                    seed ^= seed >> 17;
                    seed ^= seed << 5;
                    if seed.is_multiple_of(7) {
                        0xFD
                    } else {
                        seed as u8
                    }
                })
                .collect();
            let _ = decode(&bytes);
        }
    }
}
