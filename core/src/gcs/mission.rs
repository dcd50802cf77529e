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
use crate::validation::check;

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
pub const CMD_FENCE_POLYGON_VERTEX_INCLUSION: u16 =
    MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION as u16;
pub const CMD_FENCE_CIRCLE_INCLUSION: u16 = MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION as u16;

pub const FRAME_GLOBAL: u8 = MavFrame::MAV_FRAME_GLOBAL as u8;
pub const FRAME_LOCAL_NED: u8 = MavFrame::MAV_FRAME_LOCAL_NED as u8;
pub const FRAME_MISSION: u8 = MavFrame::MAV_FRAME_MISSION as u8;
pub const FRAME_GLOBAL_RELATIVE_ALT: u8 = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT as u8;
pub const FRAME_GLOBAL_INT: u8 = MavFrame::MAV_FRAME_GLOBAL_INT as u8;
pub const FRAME_GLOBAL_RELATIVE_ALT_INT: u8 = MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT as u8;

pub const TYPE_MISSION: u8 = MavMissionType::MAV_MISSION_TYPE_MISSION as u8;
pub const TYPE_FENCE: u8 = MavMissionType::MAV_MISSION_TYPE_FENCE as u8;
pub const TYPE_RALLY: u8 = MavMissionType::MAV_MISSION_TYPE_RALLY as u8;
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
        let [latitude, longitude] = [self.latitude_deg, self.longitude_deg];
        let latitude_key = format!("{key}.latitude_deg");
        check(
            &latitude_key,
            latitude,
            latitude.abs() < 89.0,
            "must be in (-89, 89)",
        )?;
        let longitude_key = format!("{key}.longitude_deg");
        let ok = longitude.abs() <= 180.0;
        check(&longitude_key, longitude, ok, "must be in [-180, 180]")?;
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
    /// A configuration's mission as the ground would have uploaded it (local NED, positions in
    /// MISSION_ITEM_INT's 1e-4 m), so that it is listed, resumed and restarted like an uploaded
    /// one. The guidance items are the configuration's own: a circle's start phase, which
    /// NAV_LOITER_TURNS cannot carry, is kept for flying.
    pub fn from_items(items: &[MissionItem]) -> Mission {
        let raw = items
            .iter()
            .enumerate()
            .map(|(seq, item)| StoredItem {
                raw: raw_item(seq as u16, item),
                legacy_xy: None,
            })
            .collect();
        Mission {
            raw,
            items: Arc::from(items),
        }
    }

    pub fn len(&self) -> u16 {
        self.raw.len() as u16
    }

    pub fn is_empty(&self) -> bool {
        self.raw.is_empty()
    }
}

/// The wire form of one guidance item, the inverse of [`convert`] in the local frame.
fn raw_item(seq: u16, item: &MissionItem) -> RawMissionItem {
    let local_xy = |[north_m, east_m]: [f64; 2]| {
        (
            (north_m * 1e4).round() as i32,
            (east_m * 1e4).round() as i32,
        )
    };
    let (command, params, (x, y)) = match *item {
        MissionItem::Waypoint { north_m, east_m } => {
            (CMD_NAV_WAYPOINT, [0.0; 4], local_xy([north_m, east_m]))
        }
        MissionItem::Circle {
            center_m,
            radius_m,
            direction,
            turns,
            ..
        } => {
            let signed_radius_m = match direction {
                Direction::Clockwise => radius_m,
                Direction::CounterClockwise => -radius_m,
            };
            (
                CMD_NAV_LOITER_TURNS,
                [turns as f32, 0.0, signed_radius_m as f32, 0.0],
                local_xy(center_m),
            )
        }
        // p1 1: ground speed.
        MissionItem::ChangeSpeed { speed_m_s } => (
            CMD_DO_CHANGE_SPEED,
            [1.0, speed_m_s as f32, 0.0, 0.0],
            (0, 0),
        ),
    };
    RawMissionItem {
        params,
        x,
        y,
        z: 0.0,
        seq,
        command,
        target_system: 0,
        target_component: 0,
        frame: FRAME_LOCAL_NED,
        current: u8::from(seq == 0),
        autocontinue: 1,
        mission_type: 0,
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

/// The command of an item by its dialect name, when it is one of `supported`.
fn command_of(raw: &RawMissionItem, supported: &[MavCmd]) -> Option<MavCmd> {
    supported
        .iter()
        .copied()
        .find(|command| *command as u16 == raw.command)
}

/// `value` when it is finite and `ok` holds; else the refusal `item N: name = value: rule`.
fn checked(
    seq: u16,
    value: f64,
    ok: bool,
    (result, name, rule): (MavMissionResult, &str, &str),
) -> Result<f64, ItemRefusal> {
    if value.is_finite() && ok {
        Ok(value)
    } else {
        Err(refuse(
            result,
            format!("item {seq}: {name} = {value}: {rule}"),
        ))
    }
}

/// Whether the item's frame is global (its x / y latitude and longitude); refused when the frame
/// is neither local NED nor global.
fn global_frame(raw: &RawMissionItem) -> Result<bool, ItemRefusal> {
    let global = is_global(raw.frame);
    if raw.frame != FRAME_LOCAL_NED && !global {
        return Err(refuse(
            MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
            format!(
                "item {}: frame {} not supported (1 local NED, 0/3/5/6 global)",
                raw.seq, raw.frame
            ),
        ));
    }
    Ok(global)
}

/// The item's x / y in its frame's own units (m, or degrees in a global frame), both finite.
fn frame_xy(received: &ReceivedItem, global: bool) -> Result<[f64; 2], ItemRefusal> {
    use MavMissionResult::*;
    let raw = &received.item;
    let (x, y) = match received.legacy_xy {
        Some([x, y]) => (f64::from(x), f64::from(y)),
        None if global => (f64::from(raw.x) * 1e-7, f64::from(raw.y) * 1e-7),
        None => (f64::from(raw.x) * 1e-4, f64::from(raw.y) * 1e-4),
    };
    let rule = "must be a number";
    let x = checked(raw.seq, x, true, (MAV_MISSION_INVALID_PARAM5_X, "x", rule))?;
    let y = checked(raw.seq, y, true, (MAV_MISSION_INVALID_PARAM6_Y, "y", rule))?;
    Ok([x, y])
}

/// Local NED (north, east, m) of a latitude / longitude through the configured origin.
fn global_to_local(
    raw: &RawMissionItem,
    [latitude, longitude]: [f64; 2],
    origin: Option<&GeoOrigin>,
) -> Result<[f64; 2], ItemRefusal> {
    use MavMissionResult::*;
    let seq = raw.seq;
    let Some(origin) = origin else {
        return Err(refuse(
            MAV_MISSION_UNSUPPORTED_FRAME,
            format!(
                "item {seq}: global frame {} but no origin is configured ([gcs.origin])",
                raw.frame
            ),
        ));
    };
    if latitude.abs() > 90.0 {
        return Err(refuse(
            MAV_MISSION_INVALID_PARAM5_X,
            format!("item {seq}: latitude {latitude}: must be in [-90, 90]"),
        ));
    }
    if longitude.abs() > 180.0 {
        return Err(refuse(
            MAV_MISSION_INVALID_PARAM6_Y,
            format!("item {seq}: longitude {longitude}: must be in [-180, 180]"),
        ));
    }
    Ok(origin.to_local(latitude, longitude))
}

/// A legacy item's float x / y scaled into `raw` as MISSION_ITEM_INT carries them.
fn store_legacy_position(received: &ReceivedItem, raw: &mut RawMissionItem, global: bool) {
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
}

/// The local NED position (north, east, m) of an item with a position, from its frame (local
/// NED, or global through `origin`); x and y (and z when `check_z`) must be finite. A legacy
/// item's float x / y are scaled into `raw` as MISSION_ITEM_INT carries them.
fn position(
    received: &ReceivedItem,
    raw: &mut RawMissionItem,
    origin: Option<&GeoOrigin>,
    check_z: bool,
) -> Result<[f64; 2], ItemRefusal> {
    let global = global_frame(raw)?;
    let xy = frame_xy(received, global)?;
    if check_z && !raw.z.is_finite() {
        return Err(refuse(
            MavMissionResult::MAV_MISSION_INVALID_PARAM7,
            format!(
                "item {}: z = {}: must be a number (depth or altitude, m)",
                raw.seq, raw.z
            ),
        ));
    }
    let north_east = if global {
        global_to_local(raw, xy, origin)?
    } else {
        xy
    };
    store_legacy_position(received, raw, global);
    Ok(north_east)
}

/// The item as stored: its fields as checked, and its legacy floats if it came as MISSION_ITEM.
fn stored(received: &ReceivedItem, raw: RawMissionItem) -> StoredItem {
    StoredItem {
        raw,
        legacy_xy: received.legacy_xy,
    }
}

/// The refusal of a command this vehicle does not take (`kind` "command" or "fence command").
fn unsupported_command(raw: &RawMissionItem, kind: &str, supported: &str) -> ItemRefusal {
    refuse(
        MavMissionResult::MAV_MISSION_UNSUPPORTED,
        format!(
            "item {}: {kind} {} not supported ({supported})",
            raw.seq, raw.command
        ),
    )
}

/// The commands a mission may hold.
const MISSION_COMMANDS: [MavCmd; 3] = [
    MavCmd::MAV_CMD_NAV_WAYPOINT,
    MavCmd::MAV_CMD_NAV_LOITER_TURNS,
    MavCmd::MAV_CMD_DO_CHANGE_SPEED,
];

/// NAV_WAYPOINT: x, y, z.
fn waypoint(
    received: &ReceivedItem,
    raw: &mut RawMissionItem,
    origin: Option<&GeoOrigin>,
) -> Result<MissionItem, ItemRefusal> {
    let [north_m, east_m] = position(received, raw, origin, true)?;
    Ok(MissionItem::Waypoint { north_m, east_m })
}

/// NAV_LOITER_TURNS: x, y, z, p1 turns (> 0), p3 radius (m, > 0 clockwise).
fn loiter_turns(
    received: &ReceivedItem,
    raw: &mut RawMissionItem,
    origin: Option<&GeoOrigin>,
) -> Result<MissionItem, ItemRefusal> {
    use MavMissionResult::*;
    let center_m = position(received, raw, origin, true)?;
    let [p1, _, p3, _] = raw.params.map(f64::from);
    let turns = checked(
        raw.seq,
        p1,
        p1 > 0.0,
        (
            MAV_MISSION_INVALID_PARAM1,
            "loiter turns",
            "must be a number > 0",
        ),
    )?;
    let radius = checked(
        raw.seq,
        p3,
        p3 != 0.0,
        (
            MAV_MISSION_INVALID_PARAM3,
            "loiter radius",
            "must be a non-zero number (m, > 0 clockwise)",
        ),
    )?;
    Ok(MissionItem::Circle {
        center_m,
        radius_m: radius.abs(),
        direction: if radius > 0.0 {
            Direction::Clockwise
        } else {
            Direction::CounterClockwise
        },
        start_phase_deg: None,
        turns,
    })
}

/// DO_CHANGE_SPEED: p2 speed (m/s, > 0); x / y are no position, their bits are kept.
fn change_speed(
    received: &ReceivedItem,
    raw: &mut RawMissionItem,
) -> Result<MissionItem, ItemRefusal> {
    let p2 = f64::from(raw.params[1]);
    let speed_m_s = checked(
        raw.seq,
        p2,
        p2 > 0.0,
        (
            MavMissionResult::MAV_MISSION_INVALID_PARAM2,
            "speed",
            "must be a number > 0 (m/s)",
        ),
    )?;
    if let Some([x, y]) = received.legacy_xy {
        raw.x = x.to_bits() as i32;
        raw.y = y.to_bits() as i32;
    }
    Ok(MissionItem::ChangeSpeed { speed_m_s })
}

/// Checks one received item and turns it into a stored item and a guidance item.
///
/// What each command reads (everything it reads must be a finite number; every other field is
/// ignored, whatever it holds):
///
/// | command | reads | ignored |
/// | --- | --- | --- |
/// | NAV_WAYPOINT (16) | x, y, z | p1 hold time, p2 acceptance radius, p3 pass radius, p4 yaw (NaN: unchanged) |
/// | NAV_LOITER_TURNS (18) | x, y, z, p1 turns (> 0), p3 radius (m, > 0 clockwise, < 0 counter-clockwise) | p2, p4 |
/// | DO_CHANGE_SPEED (178) | p2 speed (m/s, > 0) | p1 speed type, p3 throttle, p4, x, y, z (MAVSDK sends NaN) |
///
/// A refusal names the field with its MAV_MISSION_RESULT: INVALID_PARAM1..4, INVALID_PARAM5_X,
/// INVALID_PARAM6_Y, INVALID_PARAM7 (z). The vehicle moves on the horizontal plane: a finite
/// non-zero z is accepted but not flown ([`depth_ignored`] says so, once per upload).
pub fn convert(
    received: &ReceivedItem,
    origin: Option<&GeoOrigin>,
) -> Result<(StoredItem, MissionItem), ItemRefusal> {
    use MavCmd::*;
    let mut raw = received.item;
    let item = match command_of(&raw, &MISSION_COMMANDS) {
        Some(MAV_CMD_NAV_WAYPOINT) => waypoint(received, &mut raw, origin)?,
        Some(MAV_CMD_NAV_LOITER_TURNS) => loiter_turns(received, &mut raw, origin)?,
        Some(MAV_CMD_DO_CHANGE_SPEED) => change_speed(received, &mut raw)?,
        _ => {
            return Err(unsupported_command(
                &raw,
                "command",
                "16 waypoint, 18 loiter turns, 178 change speed",
            ))
        }
    };
    item.validate(&format!("item {}", raw.seq))
        .map_err(|reason| refuse(MavMissionResult::MAV_MISSION_INVALID, reason))?;
    Ok((stored(received, raw), item))
}

/// The depth (or altitude) of a navigation item that asks for one, which this horizontal-plane
/// vehicle does not control.
pub fn depth_ignored(raw: &RawMissionItem) -> Option<f32> {
    let nav = matches!(raw.command, CMD_NAV_WAYPOINT | CMD_NAV_LOITER_TURNS);
    (nav && raw.z.is_finite() && raw.z != 0.0).then_some(raw.z)
}

/// The one warning of an upload whose items ask for depths (short enough for one STATUSTEXT).
fn depth_warning(count: usize) -> String {
    format!("depth not controlled: z ignored on {count} item(s)")
}

/// One item of a fence upload (mission type FENCE), in local NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FenceItem {
    /// A vertex of an inclusion polygon of `count` vertices.
    Vertex {
        count: u16,
        point: [f64; 2],
    },
    Circle {
        center: [f64; 2],
        radius_m: f64,
    },
}

/// The commands a fence may hold.
const FENCE_COMMANDS: [MavCmd; 2] = [
    MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
    MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
];

/// FENCE_POLYGON_VERTEX_INCLUSION: p1 the vertex count (whole, 3..=MAX_ITEMS), x / y.
fn fence_vertex(
    received: &ReceivedItem,
    raw: &mut RawMissionItem,
    origin: Option<&GeoOrigin>,
) -> Result<FenceItem, ItemRefusal> {
    let p1 = f64::from(raw.params[0]);
    let whole_count = p1 >= 3.0 && p1 <= f64::from(MAX_ITEMS) && p1.fract() == 0.0;
    let count = checked(
        raw.seq,
        p1,
        whole_count,
        (
            MavMissionResult::MAV_MISSION_INVALID_PARAM1,
            "vertex count",
            "must be a whole number >= 3",
        ),
    )?;
    let point = position(received, raw, origin, false)?;
    Ok(FenceItem::Vertex {
        count: count as u16,
        point,
    })
}

/// FENCE_CIRCLE_INCLUSION: p1 the radius (m, > 0), x / y the centre.
fn fence_circle(
    received: &ReceivedItem,
    raw: &mut RawMissionItem,
    origin: Option<&GeoOrigin>,
) -> Result<FenceItem, ItemRefusal> {
    let p1 = f64::from(raw.params[0]);
    let radius_m = checked(
        raw.seq,
        p1,
        p1 > 0.0,
        (
            MavMissionResult::MAV_MISSION_INVALID_PARAM1,
            "fence radius",
            "must be a number > 0 (m)",
        ),
    )?;
    let center = position(received, raw, origin, false)?;
    Ok(FenceItem::Circle { center, radius_m })
}

/// Checks one fence item: FENCE_POLYGON_VERTEX_INCLUSION (5001, p1 the vertex count) or
/// FENCE_CIRCLE_INCLUSION (5003, p1 the radius, m), x / y in local NED or a global frame. z and
/// the other params are not read.
pub fn convert_fence(
    received: &ReceivedItem,
    origin: Option<&GeoOrigin>,
) -> Result<(StoredItem, FenceItem), ItemRefusal> {
    use MavCmd::*;
    let mut raw = received.item;
    let item = match command_of(&raw, &FENCE_COMMANDS) {
        Some(MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION) => {
            fence_vertex(received, &mut raw, origin)?
        }
        Some(MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION) => fence_circle(received, &mut raw, origin)?,
        _ => {
            return Err(unsupported_command(
                &raw,
                "fence command",
                "5001 inclusion polygon vertex, 5003 inclusion circle",
            ))
        }
    };
    Ok((stored(received, raw), item))
}

/// The fence a whole fence upload describes: one inclusion circle or one inclusion polygon
/// (`None`: no items, no fence).
pub fn fence_shape(items: &[FenceItem]) -> Result<Option<super::fence::Shape>, String> {
    use super::fence::Shape;
    match items {
        [] => Ok(None),
        [FenceItem::Circle { center, radius_m }] => Ok(Some(Shape::Circle {
            center: *center,
            radius_m: *radius_m,
        })),
        [FenceItem::Vertex { count, .. }, ..] => {
            let points: Vec<[f64; 2]> = items
                .iter()
                .filter_map(|item| match item {
                    FenceItem::Vertex { count: c, point } if c == count => Some(*point),
                    _ => None,
                })
                .collect();
            if points.len() != items.len() || usize::from(*count) != items.len() {
                return Err(format!(
                    "fence refused: {} items, but vertex counts say {count} (one inclusion polygon)",
                    items.len()
                ));
            }
            let fence = super::fence::Fence {
                shape: Shape::Polygon(points),
                action: super::fence::FenceAction::Hold,
            };
            if fence.area_m2() < 1e-6 {
                return Err("fence refused: the polygon encloses no area".to_string());
            }
            Ok(Some(fence.shape))
        }
        _ => Err(format!(
            "fence refused: {} items; one inclusion circle or one inclusion polygon is supported",
            items.len()
        )),
    }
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
    /// How many items ask for a depth.
    depths: usize,
    /// A fence upload's items.
    fence: Vec<FenceItem>,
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
    /// A fence upload replaced the fence (`None`: cleared).
    FenceReplaced(Option<super::fence::Shape>),
}

/// The mission type of a raw `mission_type` field (an unknown one as MISSION).
pub fn mission_type_enum(value: u8) -> MavMissionType {
    match value {
        TYPE_FENCE => MavMissionType::MAV_MISSION_TYPE_FENCE,
        TYPE_RALLY => MavMissionType::MAV_MISSION_TYPE_RALLY,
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
    /// The fence as uploaded (mission type FENCE), bit-exact for download.
    fence: Vec<StoredItem>,
    /// The vehicle link flies the items' z (ArduSub in depth hold): no "z ignored" warning.
    depth_flown: bool,
}

impl MissionProtocol {
    pub fn new(origin: Option<GeoOrigin>, retry: RetryPolicy) -> Self {
        MissionProtocol {
            mission: Mission::default(),
            upload: None,
            retry,
            origin,
            last_done: None,
            fence: Vec::new(),
            depth_flown: false,
        }
    }

    /// Whether the items' z is flown (no warning on uploads that give one).
    pub fn set_depth_flown(&mut self, flown: bool) {
        self.depth_flown = flown;
    }

    pub fn mission(&self) -> &Mission {
        &self.mission
    }

    /// The fence as uploaded.
    pub fn fence_items(&self) -> &[StoredItem] {
        &self.fence
    }

    /// Replaces the stored fence items with ones validated elsewhere (the state directory's).
    pub fn restore_fence(&mut self, items: Vec<StoredItem>) {
        self.fence = items;
    }

    /// Replaces the stored mission with one validated elsewhere (the state directory's).
    pub fn restore(&mut self, mission: Mission) {
        self.mission = mission;
        self.last_done = None;
    }

    pub fn origin(&self) -> Option<&GeoOrigin> {
        self.origin.as_ref()
    }

    pub fn upload_in_progress(&self) -> bool {
        self.upload.is_some()
    }

    pub(crate) fn ack(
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
        if mission_type == TYPE_FENCE && count == 0 {
            self.fence.clear();
            Self::ack(out, from, target, MAV_MISSION_ACCEPTED, mission_type);
            return Some(MissionEvent::FenceReplaced(None));
        }
        if mission_type != TYPE_MISSION && mission_type != TYPE_FENCE {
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
            depths: 0,
            fence: Vec::new(),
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
    ) -> Vec<MissionEvent> {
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
            return Vec::new();
        };
        if received.item.mission_type != upload.mission_type {
            let mission_type = upload.mission_type;
            let text = format!(
                "mission upload cancelled: item {seq} has mission type {}",
                received.item.mission_type
            );
            let result = MavMissionResult::MAV_MISSION_INVALID_SEQUENCE;
            return self.refuse_upload(out, from, target, result, mission_type, text);
        }
        let expected = upload.received.len() as u16;
        if seq != expected {
            // A gap or a duplicate: ask again for the one we need.
            upload.last_request = now;
            Self::request(out, upload);
            return Vec::new();
        }
        if upload.mission_type == TYPE_FENCE {
            return self.on_fence_item(from, target, received, now, out);
        }
        let (stored, item) = match convert(received, self.origin.as_ref()) {
            Ok(converted) => converted,
            Err(refusal) => {
                let mission_type = upload.mission_type;
                let text = format!(
                    "mission refused, stored mission unchanged: {}",
                    refusal.reason
                );
                return self.refuse_upload(out, from, target, refusal.result, mission_type, text);
            }
        };
        if depth_ignored(&stored.raw).is_some() {
            upload.depths += 1;
        }
        upload.items.push(item);
        match self.accept_item(stored, now, out) {
            Some(done) => self.replace_mission(done, from, target, out),
            None => Vec::new(),
        }
    }

    /// A whole mission upload arrived and validated: it becomes the stored mission.
    fn replace_mission(
        &mut self,
        done: Upload,
        from: SocketAddr,
        target: (u8, u8),
        out: &mut Outbox,
    ) -> Vec<MissionEvent> {
        self.mission = Mission {
            raw: done.received,
            items: done.items.into(),
        };
        self.last_done = Some((from, done.count));
        let accepted = MavMissionResult::MAV_MISSION_ACCEPTED;
        Self::ack(out, from, target, accepted, done.mission_type);
        let mut events = vec![MissionEvent::Replaced(self.mission.items.clone())];
        if done.depths > 0 && !self.depth_flown {
            events.push(MissionEvent::Warning(depth_warning(done.depths)));
        }
        events
    }

    /// The next item of a fence upload (its sequence checked by the caller).
    fn on_fence_item(
        &mut self,
        from: SocketAddr,
        target: (u8, u8),
        received: &ReceivedItem,
        now: MonoTime,
        out: &mut Outbox,
    ) -> Vec<MissionEvent> {
        let Some(upload) = self.upload.as_mut() else {
            return Vec::new();
        };
        let (stored, item) = match convert_fence(received, self.origin.as_ref()) {
            Ok(converted) => converted,
            Err(refusal) => {
                let text = format!("fence refused, stored fence unchanged: {}", refusal.reason);
                return self.refuse_upload(out, from, target, refusal.result, TYPE_FENCE, text);
            }
        };
        upload.fence.push(item);
        let Some(done) = self.accept_item(stored, now, out) else {
            return Vec::new();
        };
        match fence_shape(&done.fence) {
            Ok(shape) => {
                self.fence = done.received;
                let accepted = MavMissionResult::MAV_MISSION_ACCEPTED;
                Self::ack(out, from, target, accepted, TYPE_FENCE);
                vec![MissionEvent::FenceReplaced(shape)]
            }
            Err(reason) => {
                let invalid = MavMissionResult::MAV_MISSION_INVALID;
                Self::ack(out, from, target, invalid, TYPE_FENCE);
                vec![MissionEvent::Warning(format!(
                    "{reason}; stored fence unchanged"
                ))]
            }
        }
    }

    /// Keeps an upload's converted item: asks for the next one, or hands back the finished
    /// upload (no longer under way) when that was the last.
    fn accept_item(
        &mut self,
        stored: StoredItem,
        now: MonoTime,
        out: &mut Outbox,
    ) -> Option<Upload> {
        let upload = self.upload.as_mut()?;
        upload.received.push(stored);
        upload.tries = 1;
        upload.last_request = now;
        if upload.received.len() < usize::from(upload.count) {
            Self::request(out, upload);
            return None;
        }
        self.upload.take()
    }

    /// Ends the upload with `result`; the stored mission or fence stays.
    fn refuse_upload(
        &mut self,
        out: &mut Outbox,
        to: SocketAddr,
        target: (u8, u8),
        result: MavMissionResult,
        mission_type: u8,
        text: String,
    ) -> Vec<MissionEvent> {
        self.upload = None;
        Self::ack(out, to, target, result, mission_type);
        vec![MissionEvent::Warning(text)]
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
        let count = match mission_type {
            TYPE_MISSION => self.mission.len(),
            TYPE_FENCE => self.fence.len() as u16,
            _ => 0,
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
        let stored = match mission_type {
            TYPE_MISSION => self.mission.raw.get(usize::from(seq)),
            TYPE_FENCE => self.fence.get(usize::from(seq)),
            _ => None,
        };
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
    ) -> Vec<MissionEvent> {
        let mut events = Vec::new();
        if self.upload.as_ref().is_some_and(|u| {
            u.peer == from && (mission_type == TYPE_ALL || u.mission_type == mission_type)
        }) {
            self.upload = None;
        }
        if mission_type == TYPE_MISSION || mission_type == TYPE_ALL {
            self.mission = Mission::default();
            self.last_done = None;
            events.push(MissionEvent::Replaced(self.mission.items.clone()));
        }
        if mission_type == TYPE_FENCE || mission_type == TYPE_ALL {
            self.fence.clear();
            events.push(MissionEvent::FenceReplaced(None));
        }
        // A type we do not keep (rally points) is cleared already.
        Self::ack(
            out,
            from,
            target,
            MavMissionResult::MAV_MISSION_ACCEPTED,
            mission_type,
        );
        events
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gcs::wire::Wire;
    use MavMissionResult::*;

    fn nav(command: u16) -> RawMissionItem {
        RawMissionItem {
            params: [1.0, 0.0, 10.0, f32::NAN],
            x: 10_000,
            y: -20_000,
            z: 0.0,
            command,
            frame: FRAME_LOCAL_NED,
            autocontinue: 1,
            ..RawMissionItem::default()
        }
    }

    fn check(
        item: RawMissionItem,
        legacy_xy: Option<[f32; 2]>,
    ) -> Result<MissionItem, ItemRefusal> {
        convert(&ReceivedItem { item, legacy_xy }, None).map(|(_, item)| item)
    }

    fn result(item: RawMissionItem, legacy_xy: Option<[f32; 2]>) -> MavMissionResult {
        match check(item, legacy_xy) {
            Ok(_) => MAV_MISSION_ACCEPTED,
            Err(refusal) => refusal.result,
        }
    }

    #[test]
    fn a_configured_mission_reads_back_as_the_items_it_came_from() {
        let items = [
            MissionItem::ChangeSpeed { speed_m_s: 0.5 },
            MissionItem::Waypoint {
                north_m: 12.3456,
                east_m: -7.0,
            },
            MissionItem::Circle {
                center_m: [100.0, -50.25],
                radius_m: 10.0,
                direction: Direction::CounterClockwise,
                start_phase_deg: None,
                turns: 2.5,
            },
        ];
        let mission = Mission::from_items(&items);
        assert_eq!(mission.len(), 3);
        assert_eq!(&mission.items[..], &items[..]);
        for (seq, (stored, item)) in mission.raw.iter().zip(&items).enumerate() {
            assert_eq!(usize::from(stored.raw.seq), seq);
            // The same item, to the wire's 1e-4 m.
            let read_back = check(stored.raw, None).unwrap();
            let near = |a: f64, b: f64| (a - b).abs() < 1e-9;
            let same = match (&read_back, item) {
                (
                    MissionItem::Waypoint { north_m, east_m },
                    MissionItem::Waypoint {
                        north_m: n,
                        east_m: e,
                    },
                ) => near(*north_m, *n) && near(*east_m, *e),
                (
                    MissionItem::Circle {
                        center_m,
                        radius_m,
                        direction,
                        turns,
                        ..
                    },
                    MissionItem::Circle {
                        center_m: c,
                        radius_m: r,
                        direction: d,
                        turns: t,
                        ..
                    },
                ) => {
                    near(center_m[0], c[0])
                        && near(center_m[1], c[1])
                        && (radius_m, direction, turns) == (r, d, t)
                }
                _ => read_back == *item,
            };
            assert!(same, "{read_back:?} for {item:?}");
        }
    }

    #[test]
    fn non_finite_fields_a_command_reads_are_refused_by_name() {
        for command in [CMD_NAV_WAYPOINT, CMD_NAV_LOITER_TURNS] {
            assert_eq!(result(nav(command), None), MAV_MISSION_ACCEPTED);
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                assert_eq!(
                    result(nav(command), Some([bad, 0.0])),
                    MAV_MISSION_INVALID_PARAM5_X
                );
                assert_eq!(
                    result(nav(command), Some([0.0, bad])),
                    MAV_MISSION_INVALID_PARAM6_Y
                );
                let item = RawMissionItem {
                    z: bad,
                    ..nav(command)
                };
                assert_eq!(
                    result(item, None),
                    MAV_MISSION_INVALID_PARAM7,
                    "{command} z {bad}"
                );
            }
        }
        let loiter = nav(CMD_NAV_LOITER_TURNS);
        for (index, expected) in [
            (0, MAV_MISSION_INVALID_PARAM1),
            (2, MAV_MISSION_INVALID_PARAM3),
        ] {
            let mut item = loiter;
            item.params[index] = f32::NAN;
            assert_eq!(result(item, None), expected);
        }
        let mut speed = nav(CMD_DO_CHANGE_SPEED);
        speed.params = [1.0, f32::INFINITY, -1.0, 0.0];
        assert_eq!(result(speed, None), MAV_MISSION_INVALID_PARAM2);
        let error = check(
            RawMissionItem {
                z: f32::NAN,
                seq: 4,
                ..loiter
            },
            None,
        )
        .unwrap_err();
        assert_eq!(
            error.reason,
            "item 4: z = NaN: must be a number (depth or altitude, m)"
        );
    }

    #[test]
    fn fields_a_command_does_not_read_are_ignored() {
        // NAV_WAYPOINT: hold time, radii and yaw (NaN: unchanged) are not read.
        let mut waypoint = nav(CMD_NAV_WAYPOINT);
        waypoint.params = [f32::NAN, f32::INFINITY, f32::NAN, f32::NAN];
        assert_eq!(
            check(waypoint, None),
            Ok(MissionItem::Waypoint {
                north_m: 1.0,
                east_m: -2.0
            })
        );
        // NAV_LOITER_TURNS: p2 and p4 are not read.
        let mut loiter = nav(CMD_NAV_LOITER_TURNS);
        loiter.params = [2.0, f32::NAN, -5.0, f32::INFINITY];
        assert!(check(loiter, None).is_ok());
        // DO_CHANGE_SPEED: only the speed; MAVSDK's NaN z, and x / y whatever they hold.
        let speed = RawMissionItem {
            params: [f32::NAN, 0.5, f32::NAN, f32::NAN],
            x: i32::MIN,
            y: f32::NAN.to_bits() as i32,
            z: f32::NAN,
            command: CMD_DO_CHANGE_SPEED,
            frame: FRAME_MISSION,
            ..RawMissionItem::default()
        };
        assert_eq!(
            check(speed, None),
            Ok(MissionItem::ChangeSpeed { speed_m_s: 0.5 })
        );
        assert_eq!(
            check(speed, Some([f32::NAN, f32::INFINITY])).map(|_| ()),
            Ok(())
        );
        assert_eq!(depth_ignored(&speed), None);
    }

    fn upload(protocol: &mut MissionProtocol, items: &[RawMissionItem]) -> Vec<MissionEvent> {
        let peer: SocketAddr = "127.0.0.1:14550".parse().unwrap();
        let mut wire = Wire::new(1, 1);
        let mut datagrams = Vec::new();
        let mut out = Outbox {
            wire: &mut wire,
            datagrams: &mut datagrams,
        };
        let now = MonoTime::ZERO;
        let mut events: Vec<MissionEvent> = protocol
            .on_count(
                peer,
                (255, 190),
                items.len() as u16,
                TYPE_MISSION,
                now,
                &mut out,
            )
            .into_iter()
            .collect();
        for (seq, item) in items.iter().enumerate() {
            let received = ReceivedItem {
                item: RawMissionItem {
                    seq: seq as u16,
                    ..*item
                },
                legacy_xy: None,
            };
            events.extend(protocol.on_item(peer, (255, 190), &received, now, &mut out));
        }
        events
    }

    fn warnings(events: &[MissionEvent]) -> Vec<&str> {
        events
            .iter()
            .filter_map(|e| match e {
                MissionEvent::Warning(text) => Some(text.as_str()),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_depth_is_accepted_and_reported_once_per_upload() {
        let mut protocol = MissionProtocol::new(None, RetryPolicy::default());
        let deep = |z| RawMissionItem {
            z,
            ..nav(CMD_NAV_WAYPOINT)
        };
        let events = upload(&mut protocol, &[deep(0.0), deep(5.0), deep(-2.5)]);
        assert!(matches!(events[0], MissionEvent::Replaced(ref items) if items.len() == 3));
        assert_eq!(
            warnings(&events),
            ["depth not controlled: z ignored on 2 item(s)"]
        );
        let events = upload(&mut protocol, &[deep(0.0)]);
        assert!(warnings(&events).is_empty());
        assert_eq!(protocol.mission().len(), 1);
        // A refused item: no depth warning, the stored mission stays.
        let events = upload(&mut protocol, &[deep(3.0), deep(f32::NAN)]);
        assert_eq!(warnings(&events).len(), 1);
        assert!(warnings(&events)[0].starts_with("mission refused, stored mission unchanged"));
        assert_eq!(protocol.mission().len(), 1);
    }
}
