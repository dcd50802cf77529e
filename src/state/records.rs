//! What the parameter and mission records hold (JSON payloads), and how they come back.
//!
//! - `params`: the parameters set from the ground, by name (`{"CTL_GAMMA": 0.35}`); only those,
//!   so that a value the ground never touched still follows the configuration file. At start
//!   each goes through the same setter and validation as a PARAM_SET; a name this build does not
//!   know, or a value its ranges refuse, is skipped with a message.
//! - `mission`: the stored mission's items as they were received (floats as their bits, so a
//!   NaN comes back as the very same NaN); at start each goes through the same validation as an
//!   upload, so a mission that is no longer valid (say, global items and no origin any more) is
//!   set aside whole, never half restored.

use std::collections::BTreeMap;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use auvpilot_core::gcs::mission::{self, GeoOrigin, Mission, StoredItem};
use auvpilot_core::gcs::params::{self, Tunables};
use auvpilot_core::gcs::wire::{RawMissionItem, ReceivedItem};

/// Parameters set from the ground: name -> value (as the parameter's getter gives it).
pub type GroundParams = BTreeMap<String, f64>;

pub fn encode_params(set: &GroundParams) -> Vec<u8> {
    serde_json::to_vec_pretty(set).unwrap_or_default()
}

/// Applies a `params` payload to `tunables`: the parameters applied, and a message for each one
/// skipped. `Err` when the payload is not a parameter record at all.
pub fn apply_params(
    payload: &[u8],
    tunables: &mut Tunables,
) -> Result<(GroundParams, Vec<String>), String> {
    let stored: GroundParams = serde_json::from_slice(payload)
        .map_err(|error| format!("not a parameter record: {error}"))?;
    let mut applied = GroundParams::new();
    let mut skipped = Vec::new();
    for (name, value) in stored {
        let Some(index) = params::find(name.as_bytes()) else {
            skipped.push(format!("{name}: no such parameter in this build, skipped"));
            continue;
        };
        let spec = &params::PARAMS[index];
        match params::set(
            index,
            spec.kind.encode(value),
            spec.kind.wire_type(),
            tunables,
        ) {
            Ok(()) => {
                applied.insert(name, value);
            }
            Err(error) => skipped.push(format!("{error}; skipped")),
        }
    }
    Ok((applied, skipped))
}

/// The value of parameter `index` as the record keeps it.
pub fn param_entry(index: usize, tunables: &Tunables) -> Option<(String, f64)> {
    let spec = params::PARAMS.get(index)?;
    Some((spec.name.to_string(), (spec.get)(tunables)))
}

/// One mission item as the record keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ItemRecord {
    seq: u16,
    command: u16,
    frame: u8,
    current: u8,
    autocontinue: u8,
    mission_type: u8,
    /// params 1-4 as f32 bits.
    params: [u32; 4],
    x: i32,
    y: i32,
    /// z as f32 bits.
    z: u32,
    /// The legacy MISSION_ITEM's float x / y as f32 bits, when it came that way.
    legacy_xy: Option<[u32; 2]>,
}

pub fn encode_mission(mission: &Mission) -> Vec<u8> {
    encode_items(&mission.raw)
}

/// Items as received (a mission's or a fence's), bit-exact.
pub fn encode_items(raw: &[StoredItem]) -> Vec<u8> {
    let items: Vec<ItemRecord> = raw
        .iter()
        .map(|stored| {
            let r = &stored.raw;
            ItemRecord {
                seq: r.seq,
                command: r.command,
                frame: r.frame,
                current: r.current,
                autocontinue: r.autocontinue,
                mission_type: r.mission_type,
                params: r.params.map(f32::to_bits),
                x: r.x,
                y: r.y,
                z: r.z.to_bits(),
                legacy_xy: stored.legacy_xy.map(|xy| xy.map(f32::to_bits)),
            }
        })
        .collect();
    serde_json::to_vec(&items).unwrap_or_default()
}

/// The items of a payload, as received (not validated yet).
fn decode_items(payload: &[u8]) -> Result<Vec<ReceivedItem>, String> {
    let records: Vec<ItemRecord> =
        serde_json::from_slice(payload).map_err(|error| format!("not an item record: {error}"))?;
    if records.len() > usize::from(mission::MAX_ITEMS) {
        return Err(format!(
            "{} items, at most {}",
            records.len(),
            mission::MAX_ITEMS
        ));
    }
    records
        .iter()
        .enumerate()
        .map(|(index, record)| {
            if usize::from(record.seq) != index {
                return Err(format!("item {index} has seq {}", record.seq));
            }
            Ok(ReceivedItem {
                item: RawMissionItem {
                    params: record.params.map(f32::from_bits),
                    x: record.x,
                    y: record.y,
                    z: f32::from_bits(record.z),
                    seq: record.seq,
                    command: record.command,
                    target_system: 0,
                    target_component: 0,
                    frame: record.frame,
                    current: record.current,
                    autocontinue: record.autocontinue,
                    mission_type: record.mission_type,
                },
                legacy_xy: record.legacy_xy.map(|xy| xy.map(f32::from_bits)),
            })
        })
        .collect()
}

/// The fence of a `fence` payload: its items and the shape they make, validated as an upload.
pub fn decode_fence(
    payload: &[u8],
    origin: Option<&GeoOrigin>,
) -> Result<(Vec<StoredItem>, Option<auvpilot_core::gcs::fence::Shape>), String> {
    let mut raw = Vec::new();
    let mut items = Vec::new();
    for received in decode_items(payload)? {
        let (stored, item) =
            mission::convert_fence(&received, origin).map_err(|refusal| refusal.reason)?;
        raw.push(stored);
        items.push(item);
    }
    let shape = mission::fence_shape(&items)?;
    Ok((raw, shape))
}

/// The mission of a `mission` payload, every item validated as an upload's would be.
pub fn decode_mission(payload: &[u8], origin: Option<&GeoOrigin>) -> Result<Mission, String> {
    let mut raw = Vec::new();
    let mut items = Vec::new();
    for received in decode_items(payload)? {
        let (stored, guidance) =
            mission::convert(&received, origin).map_err(|refusal| refusal.reason)?;
        raw.push(StoredItem {
            raw: stored.raw,
            legacy_xy: received.legacy_xy,
        });
        items.push(guidance);
    }
    Ok(Mission {
        raw,
        items: Arc::from(items),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use auvpilot_core::gcs::mission::{CMD_DO_CHANGE_SPEED, CMD_NAV_WAYPOINT, FRAME_LOCAL_NED};

    fn item(seq: u16, command: u16, x: i32) -> ReceivedItem {
        ReceivedItem {
            item: RawMissionItem {
                params: [0.0, 1.5, f32::NAN, f32::from_bits(0x7fc0_1234)],
                x,
                y: -x,
                z: 0.0,
                seq,
                command,
                frame: FRAME_LOCAL_NED,
                autocontinue: 1,
                ..RawMissionItem::default()
            },
            legacy_xy: None,
        }
    }

    #[test]
    fn missions_come_back_bit_exact_and_validated() {
        let received = [
            item(0, CMD_DO_CHANGE_SPEED, 0),
            item(1, CMD_NAV_WAYPOINT, 100_000),
            ReceivedItem {
                legacy_xy: Some([3.5, f32::from_bits(0x4000_0001)]),
                ..item(2, CMD_NAV_WAYPOINT, 0)
            },
        ];
        let mut raw = Vec::new();
        let mut items = Vec::new();
        for r in &received {
            let (stored, guidance) = mission::convert(r, None).unwrap();
            raw.push(stored);
            items.push(guidance);
        }
        let mission = Mission {
            raw,
            items: Arc::from(items),
        };
        let back = decode_mission(&encode_mission(&mission), None).unwrap();
        assert_eq!(back.items, mission.items);
        for (a, b) in back.raw.iter().zip(&mission.raw) {
            assert!(a.raw.bits_eq(&b.raw), "{a:?} != {b:?}");
            assert_eq!(
                a.legacy_xy.map(|xy| xy.map(f32::to_bits)),
                b.legacy_xy.map(|xy| xy.map(f32::to_bits))
            );
        }
        // A global item without an origin is refused whole.
        let mut global = item(0, CMD_NAV_WAYPOINT, 470_000_000);
        global.item.frame = mission::FRAME_GLOBAL_INT;
        let origin = GeoOrigin {
            latitude_deg: 47.0,
            longitude_deg: 8.0,
        };
        let (stored, guidance) = mission::convert(&global, Some(&origin)).unwrap();
        let payload = encode_mission(&Mission {
            raw: vec![stored],
            items: Arc::from(vec![guidance]),
        });
        assert!(decode_mission(&payload, Some(&origin)).is_ok());
        let error = decode_mission(&payload, None).unwrap_err();
        assert!(error.contains("no origin"), "{error}");
        assert!(decode_mission(b"{}", None).is_err());
    }

    #[test]
    fn fences_come_back_as_the_same_shape() {
        let vertex = |seq: u16, x: i32, y: i32| ReceivedItem {
            item: RawMissionItem {
                params: [3.0, 0.0, 0.0, 0.0],
                x,
                y,
                z: f32::NAN,
                seq,
                command: mission::CMD_FENCE_POLYGON_VERTEX_INCLUSION,
                frame: FRAME_LOCAL_NED,
                mission_type: mission::TYPE_FENCE,
                ..RawMissionItem::default()
            },
            legacy_xy: None,
        };
        let received = [
            vertex(0, 0, 0),
            vertex(1, 100_000, 0),
            vertex(2, 0, 100_000),
        ];
        let mut raw = Vec::new();
        let mut items = Vec::new();
        for r in &received {
            let (stored, item) = mission::convert_fence(r, None).unwrap();
            raw.push(stored);
            items.push(item);
        }
        let shape = mission::fence_shape(&items).unwrap();
        let (back, back_shape) = decode_fence(&encode_items(&raw), None).unwrap();
        assert_eq!(back_shape, shape);
        assert!(
            matches!(back_shape, Some(auvpilot_core::gcs::fence::Shape::Polygon(ref p)) if p.len() == 3)
        );
        assert!(back.iter().zip(&raw).all(|(a, b)| a.raw.bits_eq(&b.raw)));
        // Two vertices of a triangle: not a fence.
        assert!(decode_fence(&encode_items(&raw[..2]), None).is_err());
    }

    #[test]
    fn params_apply_through_the_setters_and_skip_what_does_not_fit() {
        let mut tunables = Tunables::default();
        let payload = br#"{"CTL_GAMMA": 0.25, "CTL_ALPHA": 1.3, "NO_SUCH": 1.0}"#;
        let (applied, skipped) = apply_params(payload, &mut tunables).unwrap();
        assert_eq!(applied.len(), 1);
        assert_eq!(tunables.controller.gamma, f64::from(0.25f32));
        assert_eq!(
            tunables.controller.alpha,
            Tunables::default().controller.alpha
        );
        assert_eq!(skipped.len(), 2, "{skipped:?}");
        assert!(skipped.iter().any(|s| s.contains("must be in (0, 1)")));
        assert!(skipped.iter().any(|s| s.contains("NO_SUCH")));
        let encoded = encode_params(&applied);
        let mut again = Tunables::default();
        assert_eq!(apply_params(&encoded, &mut again).unwrap().0, applied);
        assert_eq!(again, tunables);
        assert!(apply_params(b"[1, 2]", &mut again).is_err());
    }
}
