//! What the state directory keeps of the GCS side, and going back to it when a change could not
//! be kept.
//!
//! The caller persists what [`Gcs::take_changes`] returns off the control loop and holds the
//! acknowledgements of the same call until the records are durable. When the disk refuses them
//! (full, read-only), the change must not stay half-applied: [`Gcs::restore_kept`] puts back
//! what the disk holds ([`Gcs::kept`] taken after the last durable write), and [`Gcs::refuse`]
//! tells the ground stations instead of the held acknowledgements: each parameter's value as
//! kept (the way a refused PARAM_SET is answered), MISSION_ACK `MAV_MISSION_ERROR` to each
//! uploader, and a STATUSTEXT naming the cause.

use std::net::SocketAddr;

use auvpilot_dialect::auvpilot::{MavMissionResult, MavSeverity};
use auvpilot_dialect::codec::MavMessage;

use super::fence::{Fence, FenceMonitor};
use super::mission::{Mission, MissionProtocol, StoredItem};
use super::params::{self, Tunables};
use super::{Changes, Datagrams, Gcs, Outbox, VehicleControl};

/// A MISSION_ACK (accepted) of a mission or fence change: to `to`, for the ground station's
/// system and component `target`, of mission type `mission_type` (raw).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MissionAck {
    pub to: SocketAddr,
    pub target: (u8, u8),
    pub mission_type: u8,
}

/// The GCS side's part of the records: parameters, the stored mission, the uploaded fence.
#[derive(Debug, Clone)]
pub struct Kept {
    tunables: Tunables,
    mission: Mission,
    fence_items: Vec<StoredItem>,
    fence: Option<Fence>,
}

impl Gcs {
    /// What the records hold once the changes so far are durable.
    pub fn kept(&self) -> Kept {
        Kept {
            tunables: self.tunables.clone(),
            mission: self.mission.mission().clone(),
            fence_items: self.mission.fence_items().to_vec(),
            fence: self.fence.as_ref().map(|monitor| monitor.fence.clone()),
        }
    }

    /// Back to `kept` for what `refused` changed (only that: a fence monitor that is breached
    /// stays breached when a parameter write fails), the vehicle side with it.
    pub fn restore_kept(
        &mut self,
        kept: &Kept,
        refused: &Changes,
        vehicle: &mut dyn VehicleControl,
    ) {
        if !refused.params.is_empty() {
            self.tunables = kept.tunables.clone();
            vehicle.apply_tunables(&self.tunables);
        }
        if refused.mission {
            self.mission.restore(kept.mission.clone());
            vehicle.set_mission(kept.mission.items.clone());
        }
        if refused.fence {
            self.mission.restore_fence(kept.fence_items.clone());
            self.fence = kept.fence.clone().map(FenceMonitor::new);
        }
    }

    /// The answers to changes that could not be kept because of `cause` (after
    /// [`Gcs::restore_kept`]: the values sent are the kept ones).
    pub fn refuse(&mut self, refused: &Changes, cause: &str) -> Datagrams {
        let mut datagrams = Datagrams::new();
        let mut names: Vec<String> = Vec::new();
        for &index in &refused.params {
            let Some(value) = params::value(index, &self.tunables) else {
                continue;
            };
            let name = param_name(&<[u8; 16]>::from(value.param_id));
            if !names.contains(&name) {
                let to: Vec<_> = self.peers.addrs().collect();
                self.outbox(&mut datagrams)
                    .send_all(to, &MavMessage::PARAM_VALUE(value));
                names.push(name);
            }
        }
        for ack in &refused.mission_acks {
            let mut out = Outbox {
                wire: &mut self.wire,
                datagrams: &mut datagrams,
            };
            let error = MavMissionResult::MAV_MISSION_ERROR;
            MissionProtocol::ack(&mut out, ack.to, ack.target, error, ack.mission_type);
        }
        let mut what = names;
        if refused.mission {
            what.push("mission".to_string());
        }
        if refused.fence {
            what.push("fence".to_string());
        }
        let text = format!("state dir: {cause}; {} not saved", what.join(", "));
        self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, &text, &mut datagrams);
        datagrams
    }
}

/// A parameter's name from its PARAM_VALUE id (NUL-padded).
fn param_name(id: &[u8]) -> String {
    let end = id.iter().position(|b| *b == 0).unwrap_or(id.len());
    String::from_utf8_lossy(&id[..end]).into_owned()
}
