//! The GCS link as a sans-IO state machine: datagrams and wall-clock instants in, datagrams
//! (each with its destination) out, and calls into the vehicle side through [`VehicleControl`].
//!
//! - [`peers`]: who we talk to (every source address, plus configured push targets), each
//!   with its own stream schedule and mode numbering.
//! - [`modes`]: flight modes, their numberings (ArduSub's, PX4's) and the HEARTBEAT.
//! - [`commands`]: COMMAND_LONG / COMMAND_INT, each answered by a COMMAND_ACK.
//! - [`failsafe`]: the GCS link-loss failsafe; [`fence`]: the horizontal geofence.
//! - [`mission`]: the mission protocol, validation and conversion.
//! - [`params`]: the parameter table, generated from the typed configuration.
//! - [`telemetry`]: the vehicle snapshot, the streams and the per-peer schedules.
//! - [`wire`]: frames in and out (raw where the dialect's enums cannot carry a value).
//!
//! Protocol timers (mission retries, peer expiry, stream schedules) run on the wall-clock
//! instants the caller passes in; mission progress comes from the vehicle side's snapshot,
//! on vehicle time.

// The legacy messages (MISSION_ITEM, MISSION_REQUEST, SET_MODE, MISSION_SET_CURRENT) are
// deprecated in common.xml but still sent by old pymavlink scripts: we accept them on purpose.
#![allow(deprecated)]

pub mod commands;
pub mod failsafe;
pub mod fence;
pub mod ftp;
pub mod kept;
pub mod mission;
pub mod modes;
pub mod params;
pub mod peers;
pub mod sensors;
pub mod signing;
mod streams;
pub mod telemetry;
pub mod wire;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use crate::clock::MonoTime;
use crate::validation::positive;

use auvpilot_dialect::auvpilot::MavProtocolCapability as Cap;
use auvpilot_dialect::auvpilot::{
    MavResult, MavSeverity, MavType, MissionState, AUTOPILOT_VERSION_DATA, HOME_POSITION_DATA,
    MISSION_CURRENT_DATA, MISSION_ITEM_REACHED_DATA, PARAM_VALUE_DATA, STATUSTEXT_DATA,
};
use auvpilot_dialect::codec::{MavHeader, MavMessage, Message};
use serde::{Deserialize, Serialize};

use crate::guidance::MissionItem;

use failsafe::{LinkLossAction, LinkLossEvent, LinkLossMonitor};
use fence::{FenceAction, FenceEvent, FenceMonitor};
use mission::{GeoOrigin, MissionEvent, MissionProtocol, RetryPolicy};
use modes::{FlightMode, Numbering};
use params::Tunables;
use peers::Peers;
use telemetry::{Stream, TelemetryRates, VehicleSnapshot};
use wire::{Incoming, Wire};

/// Our component id: the autopilot.
pub const COMPONENT_ID: u8 = 1;

/// `[gcs]` in the service configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GcsConfig {
    /// Our MAVLink system id.
    pub system_id: u8,
    /// Where ground stations that send first (`udpout:` clients) reach us.
    pub listen: SocketAddr,
    /// Ground stations that listen (QGC 14550, MAVSDK 14540): we push to them from the start.
    pub targets: Vec<SocketAddr>,
    /// Local NED (0, 0) on the globe, for mission items in the global frames.
    pub origin: Option<GeoOrigin>,
    /// A peer silent this long is dropped (configured targets stay).
    pub peer_timeout_s: f64,
    /// At most this many peers at once.
    pub max_peers: usize,
    /// Mission upload: re-request after this long, give up after this many tries.
    pub mission_retry_s: f64,
    pub mission_tries: u32,
    /// Default stream rates (also the TEL_* parameters).
    pub telemetry: TelemetryRates,
    /// MAVLink 2 signing (`[gcs.signing]`, `--signing-key-file`); absent: unsigned. Applied at
    /// the link's edge (src/service/gcs_link.rs), never seen by the state machine.
    pub signing: Option<signing::SigningSettings>,
    /// Flight log (`tlog = "FILE"`, `--tlog FILE`): every frame in and out of the GCS link.
    pub tlog: Option<std::path::PathBuf>,
    /// With `tlog`: the vehicle link's frames too.
    pub tlog_vehicle_link: bool,
    /// How `custom_mode` numbers the modes: `"per_peer"` (the default: PX4's layout for the
    /// system ids in `px4_mode_system_ids`, ArduSub's for the others), or `"ardusub"` /
    /// `"px4"` for every ground station. See [`modes`].
    pub mode_numbers: modes::ModeNumbers,
    /// With `per_peer`: the ground stations' system ids that get PX4's layout (MAVSDK's 245).
    pub px4_mode_system_ids: Vec<u8>,
}

impl Default for GcsConfig {
    fn default() -> Self {
        GcsConfig {
            system_id: 1,
            listen: SocketAddr::from(([127, 0, 0, 1], 14560)),
            targets: Vec::new(),
            origin: None,
            peer_timeout_s: 10.0,
            max_peers: 32,
            mission_retry_s: 1.5,
            mission_tries: 5,
            telemetry: TelemetryRates::default(),
            signing: None,
            tlog: None,
            tlog_vehicle_link: false,
            mode_numbers: modes::ModeNumbers::default(),
            px4_mode_system_ids: vec![modes::MAVSDK_SYSTEM_ID],
        }
    }
}

impl GcsConfig {
    /// Relative paths (key file, tlog) are relative to `base` (the config file's directory).
    pub fn resolve_paths(&mut self, base: &std::path::Path) {
        if let Some(signing) = &mut self.signing {
            signing.resolve_paths(base);
        }
        if let Some(tlog) = &mut self.tlog {
            *tlog = base.join(&*tlog);
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.system_id == 0 {
            return Err("gcs.system_id = 0: must be in [1, 255]".to_string());
        }
        positive("gcs.peer_timeout_s", self.peer_timeout_s)?;
        if self.max_peers == 0 {
            return Err("gcs.max_peers = 0: must be >= 1".to_string());
        }
        positive("gcs.mission_retry_s", self.mission_retry_s)?;
        if self.mission_tries == 0 {
            return Err("gcs.mission_tries = 0: must be >= 1".to_string());
        }
        if let Some(origin) = &self.origin {
            origin.validate("gcs.origin")?;
        }
        if let Some(signing) = &self.signing {
            signing.validate("gcs.signing")?;
        }
        self.validate_px4_mode_system_ids()?;
        self.telemetry.validate("gcs.telemetry")
    }

    /// Ground stations' system ids: 1..=255, and not ours (our own frames are never a peer).
    fn validate_px4_mode_system_ids(&self) -> Result<(), String> {
        let ids = &self.px4_mode_system_ids;
        match ids.iter().find(|&&id| id == 0 || id == self.system_id) {
            Some(0) => Err(format!(
                "gcs.px4_mode_system_ids = {ids:?}: 0 is no system id (1..=255)"
            )),
            Some(id) => Err(format!(
                "gcs.px4_mode_system_ids = {ids:?}: {id} is our own gcs.system_id"
            )),
            None => Ok(()),
        }
    }

    /// Which numbering each peer gets.
    pub fn numbering_rule(&self) -> modes::NumberingRule {
        modes::NumberingRule {
            numbers: self.mode_numbers,
            px4_system_ids: self.px4_mode_system_ids.clone(),
        }
    }
}

/// Why the vehicle side refused a command: the COMMAND_ACK result and the STATUSTEXT.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{reason}")]
pub struct Refusal {
    pub result: MavResult,
    pub reason: String,
}

impl Refusal {
    pub fn denied(reason: impl Into<String>) -> Self {
        Refusal {
            result: MavResult::MAV_RESULT_DENIED,
            reason: reason.into(),
        }
    }

    pub fn temporarily_rejected(reason: impl Into<String>) -> Self {
        Refusal {
            result: MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            reason: reason.into(),
        }
    }
}

/// What the GCS link asks of the vehicle side. Each call either takes effect (from the next
/// control step on) or says why not.
pub trait VehicleControl {
    /// Arm or disarm. Arming is refused while a failsafe is active.
    fn set_armed(&mut self, armed: bool) -> Result<(), Refusal>;
    /// MANUAL or HOLD (MISSION goes through [`VehicleControl::start_mission`]).
    fn set_mode(&mut self, mode: FlightMode) -> Result<(), Refusal>;
    /// The stored mission changed (empty: cleared). It is flown from the next start.
    fn set_mission(&mut self, items: Arc<[MissionItem]>);
    /// Switch to MISSION and fly the stored mission from item `seq`, starting from wherever
    /// the vehicle is.
    fn start_mission(&mut self, seq: u16) -> Result<(), Refusal>;
    /// New gains, controller, failsafe settings: effective from the next control step.
    fn apply_tunables(&mut self, tunables: &Tunables);
}

/// Datagrams to send, each with its destination.
pub type Datagrams = Vec<(SocketAddr, Vec<u8>)>;

/// Collects outgoing frames during one call.
pub struct Outbox<'a> {
    wire: &'a mut Wire,
    datagrams: &'a mut Datagrams,
}

impl Outbox<'_> {
    pub fn send(&mut self, to: SocketAddr, msg: &MavMessage) {
        let frame = self.wire.encode(msg);
        self.datagrams.push((to, frame));
    }

    /// One frame to several destinations (encoded once).
    pub fn send_all(&mut self, to: impl IntoIterator<Item = SocketAddr>, msg: &MavMessage) {
        let frame = self.wire.encode(msg);
        for addr in to {
            self.datagrams.push((addr, frame.clone()));
        }
    }

    pub fn send_bytes(&mut self, to: SocketAddr, frame: Vec<u8>) {
        self.datagrams.push((to, frame));
    }

    pub fn send_mission_item_int(&mut self, to: SocketAddr, item: &wire::RawMissionItem) {
        let frame = self.wire.mission_item_int(item);
        self.datagrams.push((to, frame));
    }

    pub fn send_mission_item_float(
        &mut self,
        to: SocketAddr,
        item: &wire::RawMissionItem,
        xy: [f32; 2],
    ) {
        let frame = self.wire.mission_item_float(item, xy);
        self.datagrams.push((to, frame));
    }

    pub fn command_ack(
        &mut self,
        to: SocketAddr,
        command: u16,
        result: MavResult,
        target: (u8, u8),
    ) {
        let frame = self
            .wire
            .command_ack(command, result as u8, target.0, target.1);
        self.datagrams.push((to, frame));
    }
}

/// Counters for logs and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GcsStats {
    pub datagrams: u64,
    pub frames: u64,
    pub dropped: u64,
    /// Frames addressed to another system or component.
    pub ignored: u64,
}

/// How far mission progress has been reported to the ground stations.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Reported {
    /// The mission run it belongs to (each start or resume is a new run; 0: none yet).
    run: u32,
    /// The next item to report with MISSION_ITEM_REACHED.
    next: u16,
    /// "mission complete" was announced.
    finished: bool,
}

/// The GCS side of the service.
pub struct Gcs {
    config: GcsConfig,
    wire: Wire,
    peers: Peers,
    mission: MissionProtocol,
    tunables: Tunables,
    snapshot: VehicleSnapshot,
    /// Mission progress already reported.
    reported: Reported,
    /// Where a MISSION mode entered by DO_SET_MODE resumes.
    resume_seq: u16,
    statustext_id: u16,
    stats: GcsStats,
    link_loss: LinkLossMonitor,
    fence: Option<FenceMonitor>,
    /// The breach action of a fence uploaded through the mission protocol (the `[fence]`
    /// table's, or HOLD).
    fence_action: FenceAction,
    /// What changed since the last [`Gcs::take_changes`] (for the state directory).
    changes: Changes,
}

/// What the ground changed that the state directory keeps.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Changes {
    /// Indices of the parameters set (in order, repeats possible).
    pub params: Vec<usize>,
    /// The stored mission was replaced (or cleared).
    pub mission: bool,
    /// The fence was replaced through the mission protocol (or cleared).
    pub fence: bool,
    /// The MISSION_ACKs (accepted) sent for the mission and fence changes: to whom, so that a
    /// change the state directory could not keep is refused to the same ground station.
    pub mission_acks: Vec<kept::MissionAck>,
}

impl Changes {
    pub fn is_empty(&self) -> bool {
        self.params.is_empty() && !self.mission && !self.fence
    }

    /// `other`'s changes after these (both in the order they came).
    pub fn extend(&mut self, other: &Changes) {
        self.params.extend_from_slice(&other.params);
        self.mission |= other.mission;
        self.fence |= other.fence;
        self.mission_acks.extend_from_slice(&other.mission_acks);
    }
}

impl Gcs {
    pub fn new(config: GcsConfig, tunables: Tunables, now: MonoTime) -> Self {
        let peers = Peers::new(
            &config.targets,
            Duration::from_secs_f64(config.peer_timeout_s.max(0.001)),
            config.max_peers,
            config.numbering_rule(),
            now,
        );
        let mission = MissionProtocol::new(
            config.origin,
            RetryPolicy {
                interval: Duration::from_secs_f64(config.mission_retry_s.max(0.001)),
                tries: config.mission_tries.max(1),
            },
        );
        Gcs {
            wire: Wire::new(config.system_id, COMPONENT_ID),
            config,
            peers,
            mission,
            tunables,
            snapshot: VehicleSnapshot::default(),
            reported: Reported::default(),
            resume_seq: 0,
            statustext_id: 0,
            stats: GcsStats::default(),
            changes: Changes::default(),
            link_loss: LinkLossMonitor::default(),
            fence: None,
            fence_action: FenceAction::Hold,
        }
    }

    /// The fence items a restart brought back, and the shape they make.
    pub fn restore_fence(&mut self, items: Vec<mission::StoredItem>, shape: Option<fence::Shape>) {
        self.mission.restore_fence(items);
        self.fence = shape.map(|shape| {
            FenceMonitor::new(fence::Fence {
                shape,
                action: self.fence_action,
            })
        });
    }

    /// The fence items uploaded through the mission protocol.
    pub fn fence_items(&self) -> &[mission::StoredItem] {
        self.mission.fence_items()
    }

    /// Watch `fence` from now on (`None`: no fence).
    pub fn set_fence(&mut self, fence: Option<fence::Fence>) {
        if let Some(fence) = &fence {
            self.fence_action = fence.action;
        }
        self.fence = fence.map(FenceMonitor::new);
    }

    /// A failsafe of the GCS side is active (link lost, fence breached).
    pub fn failsafe_active(&self) -> bool {
        self.link_loss.is_tripped() || self.fence.as_ref().is_some_and(|f| f.is_breached())
    }

    fn on_gcs_heartbeat(&mut self, now: MonoTime, datagrams: &mut Datagrams) {
        if let Some(event) = self.link_loss.heard(now) {
            tracing::info!("{event}");
            self.statustext(
                MavSeverity::MAV_SEVERITY_NOTICE,
                &event.to_string(),
                datagrams,
            );
        }
    }

    /// The link-loss failsafe and the fence, on the latest snapshot.
    fn poll_failsafes(
        &mut self,
        now: MonoTime,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) {
        let (armed, mode) = (self.snapshot.armed, self.snapshot.mode);
        let settings = &self.tunables.failsafe.link;
        if let Some(event) = self.link_loss.poll(now, armed, mode, settings) {
            tracing::warn!("{event}");
            if let LinkLossEvent::Tripped { action, .. } = event {
                match action {
                    LinkLossAction::Continue => {}
                    LinkLossAction::Hold => self.hold(vehicle),
                    LinkLossAction::Disarm => self.disarm(vehicle),
                }
            }
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &event.to_string(),
                datagrams,
            );
        }
        let position = self.snapshot.state.map(|s| [s.north_m, s.east_m]);
        let event = match (self.fence.as_mut(), position) {
            (Some(fence), Some(position)) => fence.check(position),
            _ => None,
        };
        if let Some(event) = event {
            tracing::warn!("{event}");
            let severity = match event {
                FenceEvent::Breached { action, .. } => {
                    if armed {
                        match action {
                            FenceAction::Report => {}
                            FenceAction::Hold => self.hold(vehicle),
                            FenceAction::Disarm => self.disarm(vehicle),
                        }
                    }
                    MavSeverity::MAV_SEVERITY_CRITICAL
                }
                FenceEvent::Back { .. } => MavSeverity::MAV_SEVERITY_NOTICE,
            };
            self.statustext(severity, &event.to_string(), datagrams);
        }
    }

    /// HOLD where the vehicle is (unless it holds already: its hold point stays).
    fn hold(&mut self, vehicle: &mut dyn VehicleControl) {
        if self.snapshot.mode != FlightMode::Hold {
            let _ = vehicle.set_mode(FlightMode::Hold);
            self.snapshot.mode = FlightMode::Hold;
        }
    }

    fn disarm(&mut self, vehicle: &mut dyn VehicleControl) {
        if self.snapshot.armed {
            let _ = vehicle.set_armed(false);
            self.snapshot.armed = false;
        }
    }

    /// What the ground changed since the last call. The caller persists it before it sends
    /// the datagrams of the same call (the acknowledgements).
    pub fn take_changes(&mut self) -> Changes {
        std::mem::take(&mut self.changes)
    }

    /// The state a restart brought back: parameters, and the stored mission (when there was
    /// one). The caller applies them to the vehicle side.
    pub fn restore(&mut self, tunables: Tunables, mission: Option<mission::Mission>) {
        self.tunables = tunables;
        if let Some(mission) = mission {
            self.mission.restore(mission);
        }
    }

    pub fn config(&self) -> &GcsConfig {
        &self.config
    }

    pub fn tunables(&self) -> &Tunables {
        &self.tunables
    }

    pub fn mission(&self) -> &mission::Mission {
        self.mission.mission()
    }

    /// The vehicle link flies the mission items' z: uploads with depths are not warned about.
    pub fn set_depth_flown(&mut self, flown: bool) {
        self.mission.set_depth_flown(flown);
    }

    pub fn peers(&self) -> &Peers {
        &self.peers
    }

    pub fn stats(&self) -> GcsStats {
        self.stats
    }

    /// The latest vehicle snapshot (cheap: a copy). Call before `on_tick` / `on_datagram`.
    pub fn on_vehicle_step(&mut self, snapshot: &VehicleSnapshot) {
        self.snapshot = *snapshot;
    }

    fn accepts_target(&self, system: Option<u8>, component: Option<u8>) -> bool {
        system.is_none_or(|s| s == 0 || s == self.config.system_id)
            && component.is_none_or(|c| c == 0 || c == COMPONENT_ID)
    }

    /// One datagram from `from`. Never panics; junk changes nothing (not even the peer table).
    pub fn on_datagram(
        &mut self,
        bytes: &[u8],
        from: SocketAddr,
        now: MonoTime,
        vehicle: &mut dyn VehicleControl,
    ) -> Datagrams {
        let mut datagrams = Datagrams::new();
        self.stats.datagrams += 1;
        let decoded = wire::decode(bytes);
        self.stats.dropped += decoded.dropped as u64;
        for (header, incoming) in decoded.frames {
            self.stats.frames += 1;
            if header.system_id == u32::from(self.config.system_id)
                && header.component_id == COMPONENT_ID
            {
                continue; // our own frame, looped back
            }
            let (system, component) = match &incoming {
                Incoming::Message(msg) => (msg.target_system_id(), msg.target_component_id()),
                Incoming::MissionItem(item) => (
                    Some(item.item.target_system),
                    Some(item.item.target_component),
                ),
                Incoming::Command(command) => {
                    (Some(command.target_system), Some(command.target_component))
                }
            };
            let sender = (header.system_id as u8, header.component_id);
            if self.peers.heard(from, sender.0, sender.1, now).is_none() {
                continue; // peer table full
            }
            if !self.accepts_target(system, component) {
                self.stats.ignored += 1;
                continue;
            }
            self.handle(&header, incoming, from, now, vehicle, &mut datagrams);
        }
        datagrams
    }

    fn handle(
        &mut self,
        header: &MavHeader,
        incoming: Incoming,
        from: SocketAddr,
        now: MonoTime,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) {
        let target = (header.system_id as u8, header.component_id);
        match incoming {
            Incoming::Command(command) => {
                let request = commands::Request {
                    from,
                    target,
                    now,
                    vehicle,
                    datagrams,
                };
                self.on_command(&command, request);
            }
            Incoming::MissionItem(item) => {
                let mut out = Outbox {
                    wire: &mut self.wire,
                    datagrams,
                };
                let events = self.mission.on_item(from, target, &item, now, &mut out);
                self.on_mission_events(events, (from, target), vehicle, datagrams);
            }
            Incoming::Message(msg) => self.on_message(msg, from, target, now, vehicle, datagrams),
        }
    }

    /// A message that is neither a command nor a mission item.
    fn on_message(
        &mut self,
        msg: MavMessage,
        from: SocketAddr,
        target: (u8, u8),
        now: MonoTime,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) {
        match msg {
            MavMessage::PARAM_REQUEST_LIST(_) => self.send_all_params(from, datagrams),
            MavMessage::PARAM_REQUEST_READ(d) => self.on_param_read(&d, from, datagrams),
            MavMessage::PARAM_SET(d) => self.on_param_set(&d, from, vehicle, datagrams),
            MavMessage::SET_MODE(d) => self.on_set_mode(&d, from, target, vehicle, datagrams),
            MavMessage::HEARTBEAT(d) if d.mavtype == MavType::MAV_TYPE_GCS => {
                self.on_gcs_heartbeat(now, datagrams)
            }
            MavMessage::FILE_TRANSFER_PROTOCOL(d) => {
                // No file server: every request is refused at once (a client then falls back,
                // e.g. MAVProxy to PARAM_REQUEST_LIST) instead of timing out.
                // AUTOPILOT_VERSION does not claim MAV_PROTOCOL_CAPABILITY_FTP.
                let nak = ftp::refusal(&d, target);
                self.outbox(datagrams)
                    .send(from, &MavMessage::FILE_TRANSFER_PROTOCOL(nak));
            }
            msg => {
                let events = self.on_mission_message(&msg, from, target, now, datagrams);
                self.on_mission_events(events, (from, target), vehicle, datagrams);
            }
        }
    }

    /// The mission protocol's messages (items excepted); anything else is ignored.
    fn on_mission_message(
        &mut self,
        msg: &MavMessage,
        from: SocketAddr,
        target: (u8, u8),
        now: MonoTime,
        datagrams: &mut Datagrams,
    ) -> Vec<MissionEvent> {
        let mut out = Outbox {
            wire: &mut self.wire,
            datagrams,
        };
        let mission = &mut self.mission;
        match msg {
            MavMessage::MISSION_COUNT(d) => {
                let kind = d.mission_type as u8;
                mission
                    .on_count(from, target, d.count, kind, now, &mut out)
                    .into_iter()
                    .collect()
            }
            MavMessage::MISSION_REQUEST_LIST(d) => {
                mission.on_request_list(from, target, d.mission_type as u8, &mut out);
                Vec::new()
            }
            MavMessage::MISSION_REQUEST_INT(d) => {
                let kind = d.mission_type as u8;
                mission.on_request(from, target, d.seq, kind, true, &mut out);
                Vec::new()
            }
            MavMessage::MISSION_REQUEST(d) => {
                let kind = d.mission_type as u8;
                mission.on_request(from, target, d.seq, kind, false, &mut out);
                Vec::new()
            }
            MavMessage::MISSION_CLEAR_ALL(d) => {
                mission.on_clear_all(from, target, d.mission_type as u8, &mut out)
            }
            MavMessage::MISSION_SET_CURRENT(d) => {
                mission.on_set_current(d.seq).into_iter().collect()
            }
            _ => Vec::new(),
        }
    }

    fn send_all_params(&mut self, from: SocketAddr, datagrams: &mut Datagrams) {
        let mut out = Outbox {
            wire: &mut self.wire,
            datagrams,
        };
        for index in 0..usize::from(params::count()) {
            if let Some(value) = params::value(index, &self.tunables) {
                out.send(from, &MavMessage::PARAM_VALUE(value));
            }
        }
    }

    fn on_param_read(
        &mut self,
        d: &auvpilot_dialect::auvpilot::PARAM_REQUEST_READ_DATA,
        from: SocketAddr,
        datagrams: &mut Datagrams,
    ) {
        let index = if d.param_index >= 0 {
            Some(d.param_index as usize)
        } else {
            params::find(&<[u8; 16]>::from(d.param_id))
        };
        if let Some(value) = index.and_then(|i| params::value(i, &self.tunables)) {
            self.outbox(datagrams)
                .send(from, &MavMessage::PARAM_VALUE(value));
        }
    }

    fn outbox<'a>(&'a mut self, datagrams: &'a mut Datagrams) -> Outbox<'a> {
        Outbox {
            wire: &mut self.wire,
            datagrams,
        }
    }

    /// The events of one mission message from `peer` (its address, its system and component).
    fn on_mission_events(
        &mut self,
        events: Vec<MissionEvent>,
        peer: (SocketAddr, (u8, u8)),
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) {
        let mission = events
            .iter()
            .any(|event| matches!(event, MissionEvent::Replaced(_)));
        let fence = events
            .iter()
            .any(|event| matches!(event, MissionEvent::FenceReplaced(_)));
        for event in events {
            self.on_mission_event(event, vehicle, datagrams);
        }
        if mission || fence {
            // The one MISSION_ACK the protocol sent for them (MISSION_CLEAR_ALL of every type
            // clears both).
            let mission_type = match (mission, fence) {
                (true, true) => mission::TYPE_ALL,
                (true, false) => mission::TYPE_MISSION,
                _ => mission::TYPE_FENCE,
            };
            self.changes.mission_acks.push(kept::MissionAck {
                to: peer.0,
                target: peer.1,
                mission_type,
            });
        }
    }

    fn on_mission_event(
        &mut self,
        event: MissionEvent,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) {
        match event {
            MissionEvent::Replaced(items) => {
                self.changes.mission = true;
                self.resume_seq = 0;
                let n = items.len();
                vehicle.set_mission(items);
                self.statustext(
                    MavSeverity::MAV_SEVERITY_INFO,
                    &format!("mission stored: {n} items"),
                    datagrams,
                );
            }
            MissionEvent::SetCurrent(seq) => {
                self.resume_seq = seq;
                if self.snapshot.mode == FlightMode::Mission {
                    if let Err(refusal) = vehicle.start_mission(seq) {
                        self.statustext(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &refusal.reason,
                            datagrams,
                        );
                    }
                }
                let current = self.mission_current(Some(seq));
                self.broadcast(&current, datagrams);
            }
            MissionEvent::Warning(text) => {
                self.statustext(MavSeverity::MAV_SEVERITY_WARNING, &text, datagrams)
            }
            MissionEvent::FenceReplaced(shape) => {
                self.changes.fence = true;
                let text = match &shape {
                    None => "fence cleared".to_string(),
                    Some(fence::Shape::Circle { radius_m, .. }) => {
                        format!("fence stored: circle of {radius_m} m")
                    }
                    Some(fence::Shape::Polygon(points)) => {
                        format!("fence stored: polygon of {} vertices", points.len())
                    }
                };
                self.fence = shape.map(|shape| {
                    FenceMonitor::new(fence::Fence {
                        shape,
                        action: self.fence_action,
                    })
                });
                self.statustext(MavSeverity::MAV_SEVERITY_INFO, &text, datagrams);
            }
        }
    }

    fn on_param_set(
        &mut self,
        d: &auvpilot_dialect::auvpilot::PARAM_SET_DATA,
        from: SocketAddr,
        vehicle: &mut dyn VehicleControl,
        datagrams: &mut Datagrams,
    ) {
        let Some(index) = params::find(&<[u8; 16]>::from(d.param_id)) else {
            return; // unknown name: no PARAM_VALUE (as PX4)
        };
        match params::set(index, d.param_value, d.param_type, &mut self.tunables) {
            Ok(()) => {
                self.changes.params.push(index);
                vehicle.apply_tunables(&self.tunables);
                if let Some(value) = params::value(index, &self.tunables) {
                    // Every ground station learns the new value.
                    let to: Vec<_> = self.peers.addrs().collect();
                    let mut out = Outbox {
                        wire: &mut self.wire,
                        datagrams,
                    };
                    out.send_all(to, &MavMessage::PARAM_VALUE(value));
                }
            }
            Err(error) => {
                if let Some(value) = params::value(index, &self.tunables) {
                    let mut out = Outbox {
                        wire: &mut self.wire,
                        datagrams,
                    };
                    out.send(from, &MavMessage::PARAM_VALUE(value));
                }
                self.statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("PARAM_SET refused: {error}"),
                    datagrams,
                );
            }
        }
    }

    /// Every ground station hears of a mode change at once (HEARTBEAT and CURRENT_MODE, each in
    /// its own numbering), not at the next second.
    fn mode_changed(&mut self, datagrams: &mut Datagrams) {
        let to = self.peers.numbered();
        for stream in [Stream::Heartbeat, Stream::CurrentMode] {
            self.send_numbered(&to, stream, datagrams);
        }
    }

    /// MANUAL / HOLD directly; MISSION resumes (or starts) the stored mission.
    fn enter_mode(
        &mut self,
        mode: FlightMode,
        vehicle: &mut dyn VehicleControl,
    ) -> Result<(), Refusal> {
        match mode {
            FlightMode::Mission => {
                if self.mission.mission().is_empty() {
                    return Err(Refusal::denied("mission start refused: no mission stored"));
                }
                let progress = self.snapshot.mission;
                let seq = if self.snapshot.mode == FlightMode::Mission && !progress.finished {
                    return Ok(()); // already flying it
                } else {
                    self.resume_seq
                };
                vehicle.start_mission(seq.min(self.mission.mission().len().saturating_sub(1)))
            }
            _ => vehicle.set_mode(mode),
        }
    }

    /// Sends a STATUSTEXT to every peer; longer texts go in 50-byte chunks.
    pub fn statustext(&mut self, severity: MavSeverity, text: &str, datagrams: &mut Datagrams) {
        tracing::info!(target: "gcs", "statustext: {text}");
        let bytes = text.as_bytes();
        let chunks: Vec<&[u8]> = if bytes.len() <= 50 {
            vec![bytes]
        } else {
            bytes.chunks(50).collect()
        };
        let id = if chunks.len() > 1 {
            self.statustext_id = self.statustext_id.wrapping_add(1).max(1);
            self.statustext_id
        } else {
            0
        };
        let to: Vec<_> = self.peers.addrs().collect();
        let mut out = Outbox {
            wire: &mut self.wire,
            datagrams,
        };
        for (chunk_seq, chunk) in chunks.iter().enumerate() {
            let mut buf = [0u8; 50];
            buf[..chunk.len()].copy_from_slice(chunk);
            out.send_all(
                to.iter().copied(),
                &MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                    severity,
                    text: buf.into(),
                    id,
                    chunk_seq: chunk_seq as u8,
                }),
            );
        }
    }

    fn broadcast(&mut self, msg: &MavMessage, datagrams: &mut Datagrams) {
        let to: Vec<_> = self.peers.addrs().collect();
        let mut out = Outbox {
            wire: &mut self.wire,
            datagrams,
        };
        out.send_all(to, msg);
    }

    /// Periodic work: peer expiry, mission retries, progress events, the streams.
    pub fn on_tick(&mut self, now: MonoTime, vehicle: &mut dyn VehicleControl) -> Datagrams {
        let mut datagrams = Datagrams::new();
        self.peers.expire(now);
        let event = {
            let mut out = Outbox {
                wire: &mut self.wire,
                datagrams: &mut datagrams,
            };
            self.mission.on_tick(now, &mut out)
        };
        if let Some(event) = event {
            self.on_mission_event(event, vehicle, &mut datagrams);
        }
        self.report_progress(&mut datagrams);
        self.poll_failsafes(now, vehicle, &mut datagrams);
        for &stream in Stream::ALL {
            let due = self.take_due(stream, now);
            if !due.is_empty() {
                self.send_numbered(&due, stream, &mut datagrams);
            }
        }
        datagrams
    }

    /// The peers `stream` is due to, each with the numbering its message is built in: its own
    /// for a stream that carries the mode, one for all otherwise (so it is encoded once).
    fn take_due(&mut self, stream: Stream, now: MonoTime) -> Vec<(SocketAddr, Numbering)> {
        let rates = &self.tunables.telemetry;
        self.peers
            .iter_mut()
            .filter_map(|peer| {
                let numbering = if stream.carries_mode() {
                    peer.numbering
                } else {
                    Numbering::default()
                };
                let due = peer.schedule.take_due(stream, rates, now);
                due.then_some((peer.addr, numbering))
            })
            .collect()
    }

    /// `stream`'s message to each of `to` in the numbering beside it: built and encoded once
    /// per numbering in use, not once per peer.
    fn send_numbered(
        &mut self,
        to: &[(SocketAddr, Numbering)],
        stream: Stream,
        datagrams: &mut Datagrams,
    ) {
        for &numbering in Numbering::ALL {
            let group: Vec<SocketAddr> = to
                .iter()
                .filter(|(_, n)| *n == numbering)
                .map(|(addr, _)| *addr)
                .collect();
            if group.is_empty() {
                continue;
            }
            if let Some(msg) = self.stream_message_in(stream, numbering) {
                self.outbox(datagrams).send_all(group, &msg);
            }
        }
    }

    /// Earliest instant at which `on_tick` has something to do (streams, retries, expiry).
    pub fn next_deadline(&self, now: MonoTime) -> MonoTime {
        let rates = &self.tunables.telemetry;
        let streams = self
            .peers
            .iter()
            .filter_map(|peer| peer.schedule.next_due(rates))
            .min();
        let soonest = now + Duration::from_millis(20);
        streams.map_or(soonest, |due| due.min(soonest)).max(now)
    }

    fn report_progress(&mut self, datagrams: &mut Datagrams) {
        let progress = self.snapshot.mission;
        if progress.run == 0 {
            return;
        }
        let Reported {
            run,
            mut next,
            mut finished,
        } = self.reported;
        if run != progress.run {
            next = progress.start_seq;
            finished = false;
        }
        let total = self.mission.mission().len();
        let until = if progress.finished {
            total
        } else {
            progress.current_seq.min(total)
        };
        while next < until {
            self.broadcast(
                &MavMessage::MISSION_ITEM_REACHED(MISSION_ITEM_REACHED_DATA { seq: next }),
                datagrams,
            );
            next += 1;
        }
        if !finished && progress.finished {
            finished = true;
            self.statustext(
                MavSeverity::MAV_SEVERITY_INFO,
                "mission complete, holding",
                datagrams,
            );
        }
        if progress.current_seq > self.resume_seq && !progress.finished {
            self.resume_seq = progress.current_seq;
        }
        if progress.finished {
            self.resume_seq = 0;
        }
        self.reported = Reported {
            run: progress.run,
            next,
            finished,
        };
    }

    fn mission_current(&self, seq: Option<u16>) -> MavMessage {
        let total = self.mission.mission().len();
        let progress = self.snapshot.mission;
        let in_mission = self.snapshot.mode == FlightMode::Mission;
        let state = if total == 0 {
            MissionState::MISSION_STATE_NO_MISSION
        } else if progress.run == 0 {
            MissionState::MISSION_STATE_NOT_STARTED
        } else if progress.finished {
            MissionState::MISSION_STATE_COMPLETE
        } else if in_mission {
            MissionState::MISSION_STATE_ACTIVE
        } else {
            MissionState::MISSION_STATE_PAUSED
        };
        let seq = seq.unwrap_or(if progress.run == 0 {
            self.resume_seq
        } else {
            progress.current_seq
        });
        MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
            seq: seq.min(total.saturating_sub(1)),
            total,
            mission_state: state,
            mission_mode: if in_mission { 1 } else { 2 },
            mission_id: 0,
            fence_id: 0,
            rally_points_id: 0,
        })
    }

    pub(super) fn autopilot_version(&self) -> MavMessage {
        let version = |s: &str| s.parse::<u32>().unwrap_or(0);
        let mut parts = env!("CARGO_PKG_VERSION").split('.');
        let (major, minor, patch) = (
            parts.next().map_or(0, version),
            parts.next().map_or(0, version),
            parts.next().map_or(0, version),
        );
        MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
            // What we do, and nothing more: no FTP (so clients need not try it), no fence or
            // rally, no offboard setpoints. Every parameter is REAL32 (integer-valued ones
            // carry integral values), so bytewise and C-cast encodings coincide; C_CAST says
            // what a client that casts (MAVProxy, ArduPilot's tools) should do, and MAVSDK,
            // which decodes bytewise for a generic autopilot, reads the same REAL32 value.
            capabilities: Cap::MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | Cap::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | Cap::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | Cap::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
            uid: 0x4155_5650_0000_0000 | u64::from(self.config.system_id),
            // PX4 layout: major << 24 | minor << 16 | patch << 8 | type (255 = release).
            flight_sw_version: (major << 24) | (minor << 16) | (patch << 8) | 255,
            middleware_sw_version: 0,
            os_sw_version: 0,
            board_version: 0,
            vendor_id: 0,
            product_id: 0,
            flight_custom_version: [0; 8],
            middleware_custom_version: [0; 8],
            os_custom_version: [0; 8],
            uid2: [0; 18],
        })
    }

    /// Home is the local origin (0, 0): in local terms always, and on the globe when a
    /// geographic origin is configured (latitude / longitude 0 without one).
    pub(super) fn home_position(&self) -> MavMessage {
        let [lat, lon] = self
            .mission
            .origin()
            .map_or([0.0, 0.0], |o| [o.latitude_deg, o.longitude_deg]);
        MavMessage::HOME_POSITION(HOME_POSITION_DATA {
            latitude: (lat * 1e7).round() as i32,
            longitude: (lon * 1e7).round() as i32,
            altitude: 0,
            x: 0.0,
            y: 0.0,
            z: 0.0,
            q: [1.0, 0.0, 0.0, 0.0],
            approach_x: 0.0,
            approach_y: 0.0,
            approach_z: 0.0,
            time_usec: self.snapshot.state.map_or(0, |s| s.time_usec),
        })
    }

    /// A PARAM_VALUE of `index` (for tools that poll one by index).
    pub fn param_value(&self, index: usize) -> Option<PARAM_VALUE_DATA> {
        params::value(index, &self.tunables)
    }
}

#[cfg(test)]
mod tests;
