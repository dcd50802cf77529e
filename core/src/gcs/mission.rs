//! The mission protocol: upload and download state machines, validation of each item into its
//! specific MAV_MISSION_RESULT, bit-exact storage of the items as received, and their
//! conversion into guidance [`MissionItem`]s (local NED, or the global frames through a
//! configured origin).
//!
//! Uploads ask with MISSION_REQUEST_INT only (MAVSDK answers the legacy MISSION_REQUEST with
//! UNSUPPORTED) and accept MISSION_ITEM_INT and the legacy MISSION_ITEM. A new mission replaces
//! the stored one only when the whole upload arrived and every item validated; anything else
//! (a refused item, an abandoned upload) leaves the stored mission as it was.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use crate::clock::MonoTime;

use auvpilot_dialect::auvpilot::{
    MavCmd, MavFrame, MavMissionResult, MavMissionType, MISSION_ACK_DATA, MISSION_COUNT_DATA,
    MISSION_REQUEST_INT_DATA,
};
use auvpilot_dialect::codec::MavMessage;
use serde::{Deserialize, Serialize};

use crate::guidance::{Direction, MissionItem};

use super::wire::{RawMissionItem, ReceivedItem};
use super::Outbox;

// Raw numbers as the item frames carry them: items whose command or frame the dialect's enums do
// not know must still be refused with the right MAV_MISSION_RESULT, so matching is on the number.
pub const CMD_NAV_WAYPOINT: u16 = MavCmd::MAV_CMD_NAV_WAYPOINT as u16;
pub const CMD_NAV_LOITER_TURNS: u16 = MavCmd::MAV_CMD_NAV_LOITER_TURNS as u16;
pub const CMD_DO_CHANGE_SPEED: u16 = MavCmd::MAV_CMD_DO_CHANGE_SPEED as u16;

pub const FRAME_GLOBAL: u8 = MavFrame::MAV_FRAME_GLOBAL as u8;
pub const FRAME_LOCAL_NED: u8 = MavFrame::MAV_FRAME_LOCAL_NED as u8;
pub const FRAME_MISSION: u8 = MavFrame::MAV_FRAME_MISSION as u8;
pub const FRAME_GLOBAL_RELATIVE_ALT: u8 = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT as u8;
pub const FRAME_GLOBAL_INT: u8 = MavFrame::MAV_FRAME_GLOBAL_INT as u8;
pub const FRAME_GLOBAL_RELATIVE_ALT_INT: u8 = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT as u8;

pub const TYPE_MISSION: u8 = MavMissionType::MAV_MISSION_TYPE_MISSION as u8;
pub const TYPE_ALL: u8 = MavMissionType::MAV_MISSION_TYPE_ALL as u8;

/// Most items a mission may have.
pub const MAX_ITEMS: u16 = 1000;

/// Mean earth radius used by the flat-earth conversion (WGS-84 equatorial), m.
const EARTH_RADIUS_M: f64 = 6_378_137.0;

/// Where local NED (0, 0) is on the globe, for the global frames.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeoOrigin {
    pub latitude_deg: f64,
    pub longitude_deg: f64,
}

impl GeoOrigin {
    pub fn validate(&self, key: &str) -> Result<(), String> {
        if !(self.latitude_deg.is_finite() && self.latitude_deg.abs() < 89.0) {
            return Err(format!(
                "{key}.latitude_deg = {}: must be in (-89, 89)",
                self.latitude_deg
            ));
        }
        if !(self.longitude_deg.is_finite() && self.longitude_deg.abs() <= 180.0) {
            return Err(format!(
                "{key}.longitude_deg = {}: must be in [-180, 180]",
                self.longitude_deg
            ));
        }
        Ok(())
    }

    /// Flat-earth (equirectangular) projection about the origin: (north m, east m).
    pub fn to_local(&self, latitude_deg: f64, longitude_deg: f64) -> [f64; 2] {
        let mut d_lon = longitude_deg - self.longitude_deg;
        if d_lon > 180.0 {
            d_lon -= 360.0;
        } else if d_lon < -180.0 {
            d_lon += 360.0;
        }
        [
            (latitude_deg - self.latitude_deg).to_radians() * EARTH_RADIUS_M,
            d_lon.to_radians() * EARTH_RADIUS_M * self.latitude_deg.to_radians().cos(),
        ]
    }

    /// The inverse of [`GeoOrigin::to_local`].
    pub fn to_global(&self, north_m: f64, east_m: f64) -> [f64; 2] {
        [
            self.latitude_deg + (north_m / EARTH_RADIUS_M).to_degrees(),
            self.longitude_deg
                + (east_m / (EARTH_RADIUS_M * self.latitude_deg.to_radians().cos())).to_degrees(),
        ]
    }
}

/// One item as stored: the fields as they came (x / y scaled to MISSION_ITEM_INT units when they
/// came as legacy floats, which are kept as well for a legacy download).
#[derive(Debug, Clone, Copy)]
pub struct StoredItem {
    pub raw: RawMissionItem,
    pub legacy_xy: Option<[f32; 2]>,
}

/// The stored mission: raw items and what they mean.
#[derive(Debug, Clone, Default)]
pub struct Mission {
    pub raw: Vec<StoredItem>,
    /// One guidance item per raw item, same index.
    pub items: Arc<[MissionItem]>,
}

impl Mission {
    pub fn len(&self) -> u16 {
        self.raw.len() as u16
    }

    pub fn is_empty(&self) -> bool {
        self.raw.is_empty()
    }
}

/// Why an item was refused.
#[derive(Debug, Clone, PartialEq)]
pub struct ItemRefusal {
    pub result: MavMissionResult,
    pub reason: String,
}

fn refuse(result: MavMissionResult, reason: String) -> ItemRefusal {
    ItemRefusal { result, reason }
}

fn is_global(frame: u8) -> bool {
    matches!(
        frame,
        FRAME_GLOBAL | FRAME_GLOBAL_RELATIVE_ALT | FRAME_GLOBAL_INT | FRAME_GLOBAL_RELATIVE_ALT_INT
    )
}

/// Checks one received item and turns it into a stored item and a guidance item.
pub fn convert(
    received: &ReceivedItem,
    origin: Option<&GeoOrigin>,
) -> Result<(StoredItem, MissionItem), ItemRefusal> {
    use MavMissionResult::*;
    let mut raw = received.item;
    let seq = raw.seq;
    let [p1, p2, p3, _p4] = raw.params;
    let nav = matches!(raw.command, CMD_NAV_WAYPOINT | CMD_NAV_LOITER_TURNS);
    if !nav && raw.command != CMD_DO_CHANGE_SPEED {
        return Err(refuse(
            MAV_MISSION_UNSUPPORTED,
            format!(
                "item {seq}: command {} not supported (16 waypoint, 18 loiter turns, 178 change speed)",
                raw.command
            ),
        ));
    }
    let item = if nav {
        let global = is_global(raw.frame);
        if raw.frame != FRAME_LOCAL_NED && !global {
            return Err(refuse(
                MAV_MISSION_UNSUPPORTED_FRAME,
                format!(
                    "item {seq}: frame {} not supported (1 local NED, 0/3/5/6 global)",
                    raw.frame
                ),
            ));
        }
        // Position in the frame's own units.
        let (x, y) = match received.legacy_xy {
            Some([x, y]) => (f64::from(x), f64::from(y)),
            None if global => (f64::from(raw.x) * 1e-7, f64::from(raw.y) * 1e-7),
            None => (f64::from(raw.x) * 1e-4, f64::from(raw.y) * 1e-4),
        };
        if !x.is_finite() {
            return Err(refuse(
                MAV_MISSION_INVALID_PARAM5_X,
                format!("item {seq}: x = {x}: must be a number"),
            ));
        }
        if !y.is_finite() {
            return Err(refuse(
                MAV_MISSION_INVALID_PARAM6_Y,
                format!("item {seq}: y = {y}: must be a number"),
            ));
        }
        let [north_m, east_m] = if global {
            let Some(origin) = origin else {
                return Err(refuse(
                    MAV_MISSION_UNSUPPORTED_FRAME,
                    format!(
                        "item {seq}: global frame {} but no origin is configured ([gcs.origin])",
                        raw.frame
                    ),
                ));
            };
            if x.abs() > 90.0 {
                return Err(refuse(
                    MAV_MISSION_INVALID_PARAM5_X,
                    format!("item {seq}: latitude {x}: must be in [-90, 90]"),
                ));
            }
            if y.abs() > 180.0 {
                return Err(refuse(
                    MAV_MISSION_INVALID_PARAM6_Y,
                    format!("item {seq}: longitude {y}: must be in [-180, 180]"),
                ));
            }
            origin.to_local(x, y)
        } else {
            [x, y]
        };
        if let Some([x, y]) = received.legacy_xy {
            let scale = if global { 1e7 } else { 1e4 };
            let to_int = |v: f32| {
                (f64::from(v) * scale)
                    .round()
                    .clamp(i32::MIN as f64, i32::MAX as f64) as i32
            };
            raw.x = to_int(x);
            raw.y = to_int(y);
        }
        if raw.command == CMD_NAV_WAYPOINT {
            MissionItem::Waypoint { north_m, east_m }
        } else {
            let turns = f64::from(p1);
            if !(turns.is_finite() && turns > 0.0) {
                return Err(refuse(
                    MAV_MISSION_INVALID_PARAM1,
                    format!("item {seq}: loiter turns = {turns}: must be a number > 0"),
                ));
            }
            let radius = f64::from(p3);
            if !(radius.is_finite() && radius != 0.0) {
                return Err(refuse(
                    MAV_MISSION_INVALID_PARAM3,
                    format!("item {seq}: loiter radius = {radius}: must be a non-zero number (m, > 0 clockwise)"),
                ));
            }
            MissionItem::Circle {
                center_m: [north_m, east_m],
                radius_m: radius.abs(),
                direction: if radius > 0.0 {
                    Direction::Clockwise
                } else {
                    Direction::CounterClockwise
                },
                start_phase_deg: None,
                turns,
            }
        }
    } else {
        let speed = f64::from(p2);
        if !(speed.is_finite() && speed > 0.0) {
            return Err(refuse(
                MAV_MISSION_INVALID_PARAM2,
                format!("item {seq}: speed = {speed}: must be a number > 0 (m/s)"),
            ));
        }
        if let Some([x, y]) = received.legacy_xy {
            // Not a position: keep the bits as they are.
            raw.x = x.to_bits() as i32;
            raw.y = y.to_bits() as i32;
        }
        MissionItem::ChangeSpeed { speed_m_s: speed }
    };
    item.validate(&format!("item {seq}"))
        .map_err(|reason| refuse(MAV_MISSION_INVALID, reason))?;
    Ok((
        StoredItem {
            raw,
            legacy_xy: received.legacy_xy,
        },
        item,
    ))
}

/// Timing of uploads.
#[derive(Debug, Clone, Copy)]
pub struct RetryPolicy {
    pub interval: Duration,
    pub tries: u32,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        RetryPolicy {
            interval: Duration::from_millis(1500),
            tries: 5,
        }
    }
}

#[derive(Debug, Clone)]
struct Upload {
    peer: SocketAddr,
    target: (u8, u8),
    mission_type: u8,
    count: u16,
    received: Vec<StoredItem>,
    items: Vec<MissionItem>,
    last_request: MonoTime,
    tries: u32,
}

/// What the GCS should tell the vehicle side after a mission message.
#[derive(Debug, Clone, PartialEq)]
pub enum MissionEvent {
    /// A new mission replaced the stored one (empty: cleared).
    Replaced(Arc<[MissionItem]>),
    /// MISSION_SET_CURRENT to a valid item.
    SetCurrent(u16),
    /// Something worth a STATUSTEXT (severity warning).
    Warning(String),
}

fn mission_type_enum(value: u8) -> MavMissionType {
    match value {
        1 => MavMissionType::MAV_MISSION_TYPE_FENCE,
        2 => MavMissionType::MAV_MISSION_TYPE_RALLY,
        TYPE_ALL => MavMissionType::MAV_MISSION_TYPE_ALL,
        _ => MavMissionType::MAV_MISSION_TYPE_MISSION,
    }
}

#[derive(Debug, Clone)]
pub struct MissionProtocol {
    mission: Mission,
    upload: Option<Upload>,
    retry: RetryPolicy,
    origin: Option<GeoOrigin>,
    /// The last completed upload (peer, count), to re-acknowledge a repeated last item.
    last_done: Option<(SocketAddr, u16)>,
}

impl MissionProtocol {
    pub fn new(origin: Option<GeoOrigin>, retry: RetryPolicy) -> Self {
        MissionProtocol {
            mission: Mission::default(),
            upload: None,
            retry,
            origin,
            last_done: None,
        }
    }

    pub fn mission(&self) -> &Mission {
        &self.mission
    }

    pub fn origin(&self) -> Option<&GeoOrigin> {
        self.origin.as_ref()
    }

    pub fn upload_in_progress(&self) -> bool {
        self.upload.is_some()
    }

    fn ack(
        out: &mut Outbox,
        to: SocketAddr,
        target: (u8, u8),
        result: MavMissionResult,
        mission_type: u8,
    ) {
        out.send(
            to,
            &MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                target_system: target.0,
                target_component: target.1,
                mavtype: result,
                mission_type: mission_type_enum(mission_type),
                opaque_id: 0,
            }),
        );
    }

    fn request(out: &mut Outbox, upload: &Upload) {
        out.send(
            upload.peer,
            &MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq: upload.received.len() as u16,
                target_system: upload.target.0,
                target_component: upload.target.1,
                mission_type: mission_type_enum(upload.mission_type),
            }),
        );
    }

    /// MISSION_COUNT: start an upload.
    pub fn on_count(
        &mut self,
        from: SocketAddr,
        target: (u8, u8),
        count: u16,
        mission_type: u8,
        now: MonoTime,
        out: &mut Outbox,
    ) -> Option<MissionEvent> {
        use MavMissionResult::*;
        if let Some(upload) = &self.upload {
            if upload.peer != from {
                Self::ack(out, from, target, MAV_MISSION_DENIED, mission_type);
                return Some(MissionEvent::Warning(
                    "mission upload refused: another upload is in progress".to_string(),
                ));
            }
        }
        self.upload = None;
        if mission_type != TYPE_MISSION {
            Self::ack(out, from, target, MAV_MISSION_UNSUPPORTED, mission_type);
            return None;
        }
        if count > MAX_ITEMS {
            Self::ack(out, from, target, MAV_MISSION_NO_SPACE, mission_type);
            return Some(MissionEvent::Warning(format!(
                "mission upload refused: {count} items, at most {MAX_ITEMS}"
            )));
        }
        if count == 0 {
            self.mission = Mission::default();
            self.last_done = None;
            Self::ack(out, from, target, MAV_MISSION_ACCEPTED, mission_type);
            return Some(MissionEvent::Replaced(self.mission.items.clone()));
        }
        let upload = Upload {
            peer: from,
            target,
            mission_type,
            count,
            received: Vec::with_capacity(usize::from(count)),
            items: Vec::with_capacity(usize::from(count)),
            last_request: now,
            tries: 1,
        };
        Self::request(out, &upload);
        self.upload = Some(upload);
        None
    }

    /// MISSION_ITEM_INT or MISSION_ITEM.
    pub fn on_item(
        &mut self,
        from: SocketAddr,
        target: (u8, u8),
        received: &ReceivedItem,
        now: MonoTime,
        out: &mut Outbox,
    ) -> Option<MissionEvent> {
        let seq = received.item.seq;
        let Some(upload) = self.upload.as_mut().filter(|u| u.peer == from) else {
            // Not uploading: the ground station may have missed our final ACK.
            if self.last_done == Some((from, seq.wrapping_add(1))) {
                Self::ack(
                    out,
                    from,
                    target,
                    MavMissionResult::MAV_MISSION_ACCEPTED,
                    TYPE_MISSION,
                );
            }
            return None;
        };
        if received.item.mission_type != upload.mission_type {
            let mission_type = upload.mission_type;
            self.upload = None;
            Self::ack(
                out,
                from,
                target,
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                mission_type,
            );
            return Some(MissionEvent::Warning(format!(
                "mission upload cancelled: item {seq} has mission type {}",
                received.item.mission_type
            )));
        }
        let expected = upload.received.len() as u16;
        if seq != expected {
            // A gap or a duplicate: ask again for the one we need.
            upload.last_request = now;
            Self::request(out, upload);
            return None;
        }
        match convert(received, self.origin.as_ref()) {
            Err(refusal) => {
                let mission_type = upload.mission_type;
                self.upload = None;
                Self::ack(out, from, target, refusal.result, mission_type);
                Some(MissionEvent::Warning(format!(
                    "mission refused, stored mission unchanged: {}",
                    refusal.reason
                )))
            }
            Ok((stored, item)) => {
                upload.received.push(stored);
                upload.items.push(item);
                upload.tries = 1;
                upload.last_request = now;
                if upload.received.len() < usize::from(upload.count) {
                    Self::request(out, upload);
                    return None;
                }
                let done = self.upload.take()?;
                self.mission = Mission {
                    raw: done.received,
                    items: done.items.into(),
                };
                self.last_done = Some((from, done.count));
                Self::ack(
                    out,
                    from,
                    target,
                    MavMissionResult::MAV_MISSION_ACCEPTED,
                    done.mission_type,
                );
                Some(MissionEvent::Replaced(self.mission.items.clone()))
            }
        }
    }

    /// Retries and time-outs of an upload.
    pub fn on_tick(&mut self, now: MonoTime, out: &mut Outbox) -> Option<MissionEvent> {
        let upload = self.upload.as_mut()?;
        if now.saturating_since(upload.last_request) < self.retry.interval {
            return None;
        }
        if upload.tries >= self.retry.tries {
            let upload = self.upload.take()?;
            Self::ack(
                out,
                upload.peer,
                upload.target,
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                upload.mission_type,
            );
            return Some(MissionEvent::Warning(format!(
                "mission upload timed out at item {} of {}, stored mission unchanged",
                upload.received.len(),
                upload.count
            )));
        }
        upload.tries += 1;
        upload.last_request = now;
        Self::request(out, upload);
        None
    }

    /// MISSION_REQUEST_LIST: the count (a type we do not keep has none).
    pub fn on_request_list(
        &mut self,
        from: SocketAddr,
        target: (u8, u8),
        mission_type: u8,
        out: &mut Outbox,
    ) {
        let count = if mission_type == TYPE_MISSION {
            self.mission.len()
        } else {
            0
        };
        out.send(
            from,
            &MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count,
                target_system: target.0,
                target_component: target.1,
                mission_type: mission_type_enum(mission_type),
                opaque_id: 0,
            }),
        );
    }

    /// MISSION_REQUEST_INT (`int`) or the legacy MISSION_REQUEST: one stored item, bit-exact.
    pub fn on_request(
        &mut self,
        from: SocketAddr,
        target: (u8, u8),
        seq: u16,
        mission_type: u8,
        int: bool,
        out: &mut Outbox,
    ) {
        let stored = (mission_type == TYPE_MISSION)
            .then(|| self.mission.raw.get(usize::from(seq)))
            .flatten();
        let Some(stored) = stored else {
            Self::ack(
                out,
                from,
                target,
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
                mission_type,
            );
            return;
        };
        let mut raw = stored.raw;
        raw.target_system = target.0;
        raw.target_component = target.1;
        if int {
            out.send_mission_item_int(from, &raw);
        } else {
            let xy = match stored.legacy_xy {
                Some(xy) => xy,
                None if raw.command == CMD_DO_CHANGE_SPEED => {
                    [f32::from_bits(raw.x as u32), f32::from_bits(raw.y as u32)]
                }
                None => {
                    let scale = if is_global(raw.frame) { 1e-7 } else { 1e-4 };
                    [
                        (f64::from(raw.x) * scale) as f32,
                        (f64::from(raw.y) * scale) as f32,
                    ]
                }
            };
            out.send_mission_item_float(from, &raw, xy);
        }
    }

    /// MISSION_CLEAR_ALL.
    pub fn on_clear_all(
        &mut self,
        from: SocketAddr,
        target: (u8, u8),
        mission_type: u8,
        out: &mut Outbox,
    ) -> Option<MissionEvent> {
        if mission_type == TYPE_MISSION || mission_type == TYPE_ALL {
            if self.upload.as_ref().is_some_and(|u| u.peer == from) {
                self.upload = None;
            }
            self.mission = Mission::default();
            self.last_done = None;
            Self::ack(
                out,
                from,
                target,
                MavMissionResult::MAV_MISSION_ACCEPTED,
                mission_type,
            );
            return Some(MissionEvent::Replaced(self.mission.items.clone()));
        }
        // Nothing of that type is kept: cleared already.
        Self::ack(
            out,
            from,
            target,
            MavMissionResult::MAV_MISSION_ACCEPTED,
            mission_type,
        );
        None
    }

    /// MISSION_SET_CURRENT.
    pub fn on_set_current(&mut self, seq: u16) -> Option<MissionEvent> {
        if seq < self.mission.len() {
            Some(MissionEvent::SetCurrent(seq))
        } else {
            Some(MissionEvent::Warning(format!(
                "MISSION_SET_CURRENT {seq} refused: the mission has {} items",
                self.mission.len()
            )))
        }
    }
}
