//! The ArduSub session, sans-IO: ArduSub's datagrams and the service's monotonic time in,
//! datagrams for ArduSub and events for the operator out. It reads the service's
//! [`VehicleSide`] (armed, mode, failsafe, the controller's last wrench) and disarms it when
//! ArduSub cannot or will not be flown.
//!
//! - On ArduSub's first HEARTBEAT (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_TYPE_SUBMARINE; anything
//!   else is refused and never commanded) it asks for ATTITUDE and LOCAL_POSITION_NED at the
//!   configured rates with MAV_CMD_SET_MESSAGE_INTERVAL, and falls back to REQUEST_DATA_STREAM
//!   (EXTRA1, POSITION) when that is refused or never acknowledged.
//! - While the service is armed it brings ArduSub into MANUAL (MAV_CMD_DO_SET_MODE) and arms it
//!   (MAV_CMD_COMPONENT_ARM_DISARM); when the service disarms it disarms ArduSub (if it armed
//!   it). A change counts as done only when ArduSub's HEARTBEAT shows it (base_mode's armed bit,
//!   custom_mode); a COMMAND_ACK refusal ends the attempt with the reason (and ArduSub's latest
//!   STATUSTEXT), an unanswered command is sent again up to `command_tries` times.
//! - MANUAL_CONTROL goes out at `manual_control_hz` whenever the service is armed: neutral until
//!   ArduSub is confirmed armed in MANUAL, then the controller's wrench through
//!   [`JoystickMap`]; neutral again whenever the service has no fresh control step (failsafe,
//!   the service's own MANUAL mode, stale steps). The schedule is the vehicle's own time as
//!   ATTITUDE and LOCAL_POSITION_NED stamp it ([`ManualSchedule`]), one send per
//!   `1 / manual_control_hz` instant: the service's timer sends at the instant as the time map
//!   places it on the service's clock (evenly spaced), and when it wakes a period or more late
//!   (a loaded machine) it leaves the instants to the stamps, which send one when they pass
//!   an instant not yet sent. So the count per vehicle second is exact while the stamps come
//!   at least that often; with no stamp for [`STAMPS_STALE_S`] the timer goes on alone.
//! - ArduSub's own failsafes win: if it disarms or leaves MANUAL by itself while flown, the
//!   session stops commanding, says why, and disarms the service; nothing is sent to undo it.
//!   Arming the service again starts afresh.
//!
//! Every other interval here (heartbeat, timeouts) is in vehicle seconds, scheduled on
//! the service's clock through the [`TimeMap`] the stream stamps measure (before they flow,
//! `speedup` is assumed), so a stand-in run faster than real time sees the same rates in its
//! own time.

// REQUEST_DATA_STREAM (and SET_MODE) are superseded in common.xml, but ArduSub serves them.
#![allow(deprecated)]

use std::net::SocketAddr;
use std::time::Duration;

use auvpilot_dialect::auvpilot::{
    MavAutopilot, MavCmd, MavDataStream, MavModeFlag, MavResult, MavSeverity, MavState, MavType,
    COMMAND_LONG_DATA, HEARTBEAT_DATA, MANUAL_CONTROL_DATA, REQUEST_DATA_STREAM_DATA,
};
use auvpilot_dialect::codec::{decode_datagram, Encoder, MavHeader, MavMessage};

use super::{mode_name, ArduSubConfig, JoystickMap, LinkMode, SubMode};
use crate::service::VehicleSide;
use auvpilot_core::clock::MonoTime;
use auvpilot_core::gcs::modes::FlightMode;
use auvpilot_core::nav::TimeMap;
use auvpilot_core::vehicle_side::StepRecord;

/// MANUAL_CONTROL with the sticks centred (x, y, z, r).
const NEUTRAL: [i16; 4] = [0, 0, 500, 0];

/// Message ids of the streams the service asks for.
const ATTITUDE_ID: f32 = 30.0;
const LOCAL_POSITION_NED_ID: f32 = 32.0;
/// A control step older than this (vehicle seconds) is no demand any more.
const MAX_STEP_AGE_S: f64 = 0.5;
/// ArduSub's STATUSTEXT is quoted as the reason of what follows within this long.
const REASON_WINDOW_S: f64 = 2.0;
/// Without a stamp for this long (vehicle seconds) MANUAL_CONTROL goes out on the service's
/// timer alone: as long as a control step stays fresh, so that a stalled service that wakes to
/// its timer before its queued datagrams leaves their instants to them.
pub const STAMPS_STALE_S: f64 = MAX_STEP_AGE_S;

/// MANUAL_CONTROL's instants on the vehicle's time: `anchor_s + k / hz`, `k` counting on.
#[derive(Debug, Clone, Copy, Default)]
struct ManualSchedule {
    /// The first instant and the index of the next one due; none before the first stamp and
    /// after ArduSub's clock restarted.
    next: Option<(f64, u64)>,
    /// The newest stamp (vehicle seconds) and when it arrived.
    newest: Option<(f64, MonoTime)>,
    /// The timer woke too late for the next instant: the stamps send it.
    left_to_stamps: bool,
    /// The stamps went stale: the timer paces alone until the next stamp.
    timer_alone: bool,
}

impl ManualSchedule {
    /// The next instant not yet sent (vehicle seconds).
    fn next_instant_s(&self, period_s: f64) -> Option<f64> {
        self.next
            .map(|(anchor_s, index)| anchor_s + index as f64 * period_s)
    }

    /// The vehicle's time reached `vehicle_s`: `true` when that passed the next instant (which
    /// is then spent, with any others it passed: one send, never a bunch).
    fn pass(&mut self, vehicle_s: f64, period_s: f64) -> bool {
        let Some((anchor_s, index)) = self.next else {
            self.next = Some((vehicle_s, 1));
            return true;
        };
        // Stamps are whole milliseconds: an instant at x.0499999 is passed by x.050.
        let reached = ((vehicle_s - anchor_s) / period_s + 1e-6).floor();
        if reached < index as f64 {
            return false;
        }
        self.next = Some((anchor_s, reached as u64 + 1));
        self.left_to_stamps = false;
        true
    }
}

/// Something to tell the operator (log and GCS STATUSTEXT).
#[derive(Debug, Clone, PartialEq)]
pub struct SessionEvent {
    pub severity: MavSeverity,
    pub text: String,
}

/// Where the link to ArduSub stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkState {
    /// No HEARTBEAT yet (`reported`: the silence has been reported).
    Waiting {
        reported: bool,
    },
    Connected,
    /// HEARTBEAT stopped after it was connected.
    Lost,
    /// The system at the address is no ArduSub: never commanded.
    Incompatible,
}

/// The state change the session is waiting for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Change {
    /// Into the flown mode (`vehicle_link.ardusub.mode`).
    Mode(SubMode),
    Arm,
    Disarm,
}

impl Change {
    fn verb(self) -> String {
        match self {
            Change::Mode(mode) => format!("switch to {}", mode.name()),
            Change::Arm => "arm".to_string(),
            Change::Disarm => "disarm".to_string(),
        }
    }

    fn command(self) -> MavCmd {
        match self {
            Change::Mode(_) => MavCmd::MAV_CMD_DO_SET_MODE,
            Change::Arm | Change::Disarm => MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    change: Change,
    sent_at: MonoTime,
    tries: u32,
}

/// ArduSub as its HEARTBEAT last showed it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Heard {
    pub armed: bool,
    pub custom_mode: u32,
    pub at: MonoTime,
}

impl Heard {
    fn in_mode(&self, mode: SubMode) -> bool {
        self.custom_mode == mode as u32
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct StreamRequest {
    sent_at: Option<MonoTime>,
    tries: u32,
    accepted: u32,
    done: bool,
}

/// What the session sent and heard.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SessionCounters {
    pub manual_control: u64,
    pub commands: u64,
    pub heartbeats_heard: u64,
    pub statustexts: u64,
}

/// See the module documentation.
#[derive(Debug)]
pub struct ArduSubSession {
    config: ArduSubConfig,
    map: JoystickMap,
    vehicle: SocketAddr,
    encoder: Encoder,
    time: TimeMap,
    started_at: MonoTime,
    link: LinkState,
    heard: Option<Heard>,
    streams: StreamRequest,
    pending: Option<Pending>,
    /// ArduSub confirmed armed in MANUAL while the service is armed: the wrench flows.
    engaged: bool,
    /// Why commanding stopped (until the service is armed again).
    halted: Option<String>,
    service_armed: bool,
    we_armed: bool,
    next_heartbeat: MonoTime,
    /// The next MANUAL_CONTROL on the service's timer (used while the stamps are stale).
    next_manual: MonoTime,
    manual: ManualSchedule,
    /// A stamp passed a MANUAL_CONTROL instant in the datagram being read.
    manual_due: bool,
    /// The last control step's state time and when it was first seen.
    step_seen: Option<(u64, MonoTime)>,
    /// ArduSub's recent STATUSTEXT, oldest first.
    recent_texts: Vec<(String, MonoTime)>,
    /// ArduSub's depth (m, down) from its last LOCAL_POSITION_NED.
    depth_m: Option<f64>,
    /// The z of the mission item being flown, when it gives one (depth hold flies to it).
    mission_depth_m: Option<f64>,
    events: Vec<SessionEvent>,
    out: Vec<u8>,
    counters: SessionCounters,
}

impl ArduSubSession {
    pub fn new(
        config: ArduSubConfig,
        map: JoystickMap,
        vehicle: SocketAddr,
        now: MonoTime,
    ) -> Self {
        let encoder = Encoder::new(config.gcs_system_id, config.gcs_component_id);
        let time = TimeMap::new(1.0 / config.speedup, 10.0);
        ArduSubSession {
            config,
            map,
            vehicle,
            encoder,
            time,
            started_at: now,
            link: LinkState::Waiting { reported: false },
            heard: None,
            streams: StreamRequest::default(),
            pending: None,
            engaged: false,
            halted: None,
            service_armed: false,
            we_armed: false,
            next_heartbeat: now,
            next_manual: now,
            manual: ManualSchedule::default(),
            manual_due: false,
            step_seen: None,
            recent_texts: Vec::new(),
            depth_m: None,
            mission_depth_m: None,
            events: Vec::new(),
            out: Vec::with_capacity(256),
            counters: SessionCounters::default(),
        }
    }

    pub fn link(&self) -> LinkState {
        self.link
    }

    pub fn heard(&self) -> Option<&Heard> {
        self.heard.as_ref()
    }

    pub fn engaged(&self) -> bool {
        self.engaged
    }

    pub fn halted(&self) -> Option<&str> {
        self.halted.as_deref()
    }

    pub fn counters(&self) -> &SessionCounters {
        &self.counters
    }

    pub fn vehicle(&self) -> SocketAddr {
        self.vehicle
    }

    /// ArduSub's depth (m, positive down) as its LOCAL_POSITION_NED last gave it.
    pub fn depth_m(&self) -> Option<f64> {
        self.depth_m
    }

    /// The mission item's depth (m, down; `None`: the item gives none, `depth_hold.depth_m`
    /// is flown).
    pub fn set_mission_depth(&mut self, depth_m: Option<f64>) {
        self.mission_depth_m = depth_m;
    }

    /// The depth depth hold flies to.
    pub fn target_depth_m(&self) -> f64 {
        self.mission_depth_m
            .unwrap_or(self.config.depth_hold.depth_m)
    }

    /// Depth hold: the mission's depth is flown.
    pub fn flies_depth(&self) -> bool {
        self.config.mode == LinkMode::DepthHold
    }

    /// The mode ArduSub is flown in.
    fn flown_mode(&self) -> SubMode {
        self.config.mode.sub_mode()
    }

    /// Frames for ArduSub since the last call (one datagram), emptied by the call.
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }

    pub fn take_events(&mut self) -> Vec<SessionEvent> {
        std::mem::take(&mut self.events)
    }

    fn connected_text(&self, heard: &Heard) -> String {
        format!(
            "ArduSub connected at {} ({}, {})",
            self.vehicle,
            mode_name(heard.custom_mode),
            if heard.armed { "armed" } else { "disarmed" }
        )
    }

    /// Where the link stands, in one line: for a ground station heard after it was announced.
    pub fn link_summary(&self) -> String {
        match (self.link, &self.heard) {
            (LinkState::Connected, Some(heard)) => {
                let flown = if self.engaged {
                    ": the service is flying it"
                } else {
                    ""
                };
                format!("{}{flown}", self.connected_text(heard))
            }
            (LinkState::Lost, _) => format!("ArduSub HEARTBEAT lost at {}", self.vehicle),
            (LinkState::Incompatible, _) => format!(
                "vehicle at {} is not ArduSub: not commanding it",
                self.vehicle
            ),
            _ => format!("ArduSub: no HEARTBEAT yet from {}", self.vehicle),
        }
    }

    /// Vehicle seconds as a duration on the service's clock.
    fn vehicle_duration(&self, seconds: f64) -> Duration {
        Duration::from_secs_f64((seconds * self.time.scale()).max(0.0))
    }

    /// When [`ArduSubSession::on_tick`] has work next.
    pub fn next_deadline(&self) -> MonoTime {
        let mut deadline = self.next_heartbeat.min(self.manual_deadline());
        if let Some(pending) = &self.pending {
            deadline = deadline
                .min(pending.sent_at + self.vehicle_duration(self.config.command_timeout_s));
        }
        let check = self.started_at + self.vehicle_duration(self.config.connect_timeout_s);
        if matches!(self.link, LinkState::Waiting { reported: false }) {
            deadline = deadline.min(check);
        }
        if let Some(heard) = &self.heard {
            deadline =
                deadline.min(heard.at + self.vehicle_duration(self.config.heartbeat_timeout_s));
        }
        deadline
    }

    fn event(&mut self, severity: MavSeverity, text: String) {
        self.events.push(SessionEvent { severity, text });
    }

    /// ArduSub's STATUSTEXT of the last moments, which explain what just happened.
    fn reason(&self, now: MonoTime) -> String {
        let window = self.vehicle_duration(REASON_WINDOW_S);
        let texts: Vec<&str> = self
            .recent_texts
            .iter()
            .filter(|(_, at)| now.saturating_since(*at) <= window)
            .map(|(text, _)| text.as_str())
            .collect();
        if texts.is_empty() {
            String::new()
        } else {
            format!(" (ArduSub: {})", texts.join("; "))
        }
    }

    /// Stops commanding and disarms the service, with `text` for the operator.
    fn halt(&mut self, side: &mut VehicleSide, text: String) {
        self.event(MavSeverity::MAV_SEVERITY_CRITICAL, text.clone());
        self.halted = Some(text);
        self.engaged = false;
        self.pending = None;
        self.we_armed = false;
        side.disarm();
        self.service_armed = false;
    }

    /// One datagram from `source`, received at `now`.
    pub fn on_datagram(
        &mut self,
        bytes: &[u8],
        source: SocketAddr,
        now: MonoTime,
        side: &mut VehicleSide,
    ) {
        if source != self.vehicle {
            return;
        }
        for (header, message) in decode_datagram(bytes, None).frames {
            if header.system_id == u32::from(self.config.system_id) {
                self.on_message(&header, &message, now, side);
            }
        }
        self.step(now, side);
        if std::mem::take(&mut self.manual_due) && self.sending(side) {
            let inputs = self.inputs(now, side);
            self.send_manual_control(inputs);
        }
    }

    fn on_message(
        &mut self,
        header: &MavHeader,
        message: &MavMessage,
        now: MonoTime,
        side: &mut VehicleSide,
    ) {
        match message {
            MavMessage::HEARTBEAT(data) if header.component_id == self.config.component_id => {
                self.on_heartbeat(data, now)
            }
            MavMessage::COMMAND_ACK(ack)
                if ack.target_system == 0 || ack.target_system == self.config.gcs_system_id =>
            {
                self.on_ack(ack.command, ack.result, now, side)
            }
            MavMessage::STATUSTEXT(data) => {
                let text = data
                    .text
                    .to_str()
                    .unwrap_or("(not UTF-8)")
                    .trim_end_matches('\0');
                let text = text.to_string();
                self.counters.statustexts += 1;
                self.event(data.severity, format!("ArduSub: {text}"));
                self.recent_texts.push((text, now));
                if self.recent_texts.len() > 4 {
                    self.recent_texts.remove(0);
                }
            }
            MavMessage::ATTITUDE(data) => self.observe_stamp(data.time_boot_ms, now),
            MavMessage::LOCAL_POSITION_NED(data) => {
                self.depth_m = Some(f64::from(data.z)).filter(|z| z.is_finite());
                self.observe_stamp(data.time_boot_ms, now)
            }
            _ => {}
        }
    }

    /// A state message stamped `time_boot_ms` arrived at `now`: the time map learns from it, and
    /// MANUAL_CONTROL is due when it passed the next instant.
    fn observe_stamp(&mut self, time_boot_ms: u32, now: MonoTime) {
        let stamp_s = f64::from(time_boot_ms) / 1000.0;
        let kept = self.time.observe(stamp_s, now.since_origin().as_secs_f64());
        if !kept {
            // ArduSub's clock restarted: its instants start again from this stamp.
            self.manual = ManualSchedule::default();
        }
        if self.manual.next.is_none() && now < self.next_manual {
            // The timer sent one within the period: the stamps' schedule starts after it.
            self.manual.next = Some((stamp_s, 1));
        }
        // Two streams' stamps may cross by a few milliseconds: the newest counts.
        if self
            .manual
            .newest
            .is_none_or(|(newest, _)| stamp_s >= newest)
            || !kept
        {
            self.manual.newest = Some((stamp_s, now));
        }
        let period_s = 1.0 / self.config.manual_control_hz;
        self.manual.timer_alone = false;
        self.manual_due |= self.manual.pass(stamp_s, period_s);
    }

    /// The stamps have stopped (or never came): the timer paces MANUAL_CONTROL alone.
    fn stamps_stale(&self, now: MonoTime) -> bool {
        self.manual
            .newest
            .is_none_or(|(_, at)| now.saturating_since(at) >= self.vehicle_duration(STAMPS_STALE_S))
    }

    /// When the timer has MANUAL_CONTROL to send: the next instant on the service's clock
    /// while the stamps flow (or when they go stale, if it left that instant to them),
    /// `next_manual` once they are stale.
    fn manual_deadline(&self) -> MonoTime {
        let Some((_, at)) = self.manual.newest.filter(|_| !self.manual.timer_alone) else {
            return self.next_manual;
        };
        let stale_at = at + self.vehicle_duration(STAMPS_STALE_S);
        let period_s = 1.0 / self.config.manual_control_hz;
        let mapped = self
            .manual
            .next_instant_s(period_s)
            .filter(|_| !self.manual.left_to_stamps)
            .and_then(|instant_s| self.time.to_service(instant_s))
            .map(MonoTime::from_secs_f64);
        mapped.map_or(stale_at, |mapped| mapped.min(stale_at))
    }

    fn on_heartbeat(&mut self, data: &HEARTBEAT_DATA, now: MonoTime) {
        self.counters.heartbeats_heard += 1;
        let is_sub = data.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA
            && data.mavtype == MavType::MAV_TYPE_SUBMARINE;
        if !is_sub {
            if self.link != LinkState::Incompatible {
                self.link = LinkState::Incompatible;
                self.event(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    format!(
                        "vehicle at {} (system {}) is {:?} / {:?}, not ArduSub \
                         (MAV_TYPE_SUBMARINE / MAV_AUTOPILOT_ARDUPILOTMEGA): not commanding it",
                        self.vehicle, self.config.system_id, data.mavtype, data.autopilot
                    ),
                );
            }
            return;
        }
        if self.link == LinkState::Incompatible {
            return;
        }
        let heard = Heard {
            armed: data
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            custom_mode: data.custom_mode,
            at: now,
        };
        match self.link {
            LinkState::Connected => {}
            LinkState::Lost => self.event(
                MavSeverity::MAV_SEVERITY_NOTICE,
                "ArduSub HEARTBEAT back; arm again to fly".to_string(),
            ),
            _ => {
                self.event(MavSeverity::MAV_SEVERITY_INFO, self.connected_text(&heard));
                self.streams = StreamRequest::default();
            }
        }
        self.link = LinkState::Connected;
        self.heard = Some(heard);
    }

    fn on_ack(
        &mut self,
        command: MavCmd,
        result: MavResult,
        now: MonoTime,
        side: &mut VehicleSide,
    ) {
        if command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL && !self.streams.done {
            if result == MavResult::MAV_RESULT_ACCEPTED {
                self.streams.accepted += 1;
                if self.streams.accepted >= 2 {
                    self.streams.done = true;
                    self.event(
                        MavSeverity::MAV_SEVERITY_INFO,
                        format!(
                            "ArduSub streams: ATTITUDE at {} Hz, LOCAL_POSITION_NED at {} Hz",
                            self.config.attitude_hz, self.config.local_position_hz
                        ),
                    );
                }
            } else {
                self.fall_back_to_data_streams(format!("refused ({result:?})"));
            }
            return;
        }
        let Some(pending) = self.pending else {
            return;
        };
        if pending.change.command() != command {
            return;
        }
        match result {
            MavResult::MAV_RESULT_ACCEPTED | MavResult::MAV_RESULT_IN_PROGRESS => {}
            refused => {
                let reason = self.reason(now);
                self.halt(
                    side,
                    format!(
                        "ArduSub refused to {} ({refused:?}){reason}: the service stops \
                         commanding and disarms",
                        pending.change.verb()
                    ),
                );
            }
        }
    }

    /// Timers at `now`.
    pub fn on_tick(&mut self, now: MonoTime, side: &mut VehicleSide) {
        if now >= self.next_heartbeat {
            self.next_heartbeat = now + self.vehicle_duration(1.0);
            self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_GCS,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
        }
        self.step(now, side);
        if self.stamps_stale(now) {
            self.manual.timer_alone = true;
            if now >= self.next_manual {
                self.manual_on_timer(now, side);
            }
        } else if now >= self.manual_deadline() {
            self.manual_at_instant(now, side);
        }
    }

    /// The timer at the next instant's mapped time while the stamps flow: sends when it is
    /// within a period of it, else leaves it (and those after) to the queued stamps.
    fn manual_at_instant(&mut self, now: MonoTime, side: &VehicleSide) {
        let period_s = 1.0 / self.config.manual_control_hz;
        let (Some(instant_s), Some(vehicle_s)) = (
            self.manual.next_instant_s(period_s),
            self.time.to_plant(now.since_origin().as_secs_f64()),
        ) else {
            return;
        };
        if vehicle_s >= instant_s + period_s {
            self.manual.left_to_stamps = true;
            return;
        }
        // The instant itself: the mapped time may fall a hair before it in vehicle time.
        self.manual.pass(instant_s.max(vehicle_s), period_s);
        if self.sending(side) {
            let inputs = self.inputs(now, side);
            self.send_manual_control(inputs);
        }
        self.next_manual = now + self.vehicle_duration(period_s);
    }

    /// No stamp for [`STAMPS_STALE_S`] (or none yet): MANUAL_CONTROL on the service's clock,
    /// the vehicle's instants it stands for spent, so that the stamps, back, do not repeat it.
    fn manual_on_timer(&mut self, now: MonoTime, side: &VehicleSide) {
        let period_s = 1.0 / self.config.manual_control_hz;
        let period = self.vehicle_duration(period_s);
        // Steady: on the schedule, never bunched after a late wake-up.
        self.next_manual = self.next_manual + period;
        if self.next_manual <= now {
            self.next_manual = now + period;
        }
        if let Some((stamp_s, at)) = self.manual.newest {
            let since_s = now.saturating_since(at).as_secs_f64() / self.time.scale();
            self.manual.pass(stamp_s + since_s, period_s);
        }
        if self.sending(side) {
            let inputs = self.inputs(now, side);
            self.send_manual_control(inputs);
        }
    }

    /// MANUAL_CONTROL flows: the service is armed and ArduSub is there to be flown.
    fn sending(&self, side: &VehicleSide) -> bool {
        side.is_armed() && self.link == LinkState::Connected && self.halted.is_none()
    }

    /// The MANUAL_CONTROL x, y, r for now: the last fresh control step's wrench once ArduSub is
    /// flown, neutral otherwise.
    fn inputs(&mut self, now: MonoTime, side: &VehicleSide) -> [i16; 4] {
        let step = side.latest_step();
        if let Some(record) = step {
            let time_usec = record.sample.time_usec;
            if self.step_seen.is_none_or(|(seen, _)| seen != time_usec) {
                self.step_seen = Some((time_usec, now));
            }
        }
        let fresh = self.step_seen.is_some_and(|(_, at)| {
            now.saturating_since(at) <= self.vehicle_duration(MAX_STEP_AGE_S)
        });
        let flying =
            self.engaged && fresh && !side.failsafe_active() && side.mode() != FlightMode::Manual;
        match step {
            Some(record) if flying => self.flying_inputs(record),
            _ => NEUTRAL,
        }
    }

    /// x, y from the wrench; in MANUAL r from it too and z neutral, in depth hold r from the
    /// heading law and z toward the target depth ([`super::depth_hold`]).
    fn flying_inputs(&self, record: &StepRecord) -> [i16; 4] {
        let [x, y, r] = self.map.inputs(&record.output.setpoint.wrench);
        if self.config.mode == LinkMode::Manual {
            return [x, y, 500, r];
        }
        let hold = &self.config.depth_hold;
        let gain = self.config.joystick_gain;
        let reference = &record.output.guidance.reference;
        let rate = hold.yaw_rate_demand(
            reference.eta[2],
            reference.eta_dot[2],
            record.sample.yaw_rad,
        );
        let z = self.depth_m.map_or(500, |depth_m| {
            hold.depth_input(depth_m, self.target_depth_m(), gain)
        });
        [x, y, z, hold.yaw_rate_input(rate, gain)]
    }

    fn send_manual_control(&mut self, [x, y, z, r]: [i16; 4]) {
        self.counters.manual_control += 1;
        self.send(&MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            x,
            y,
            z,
            r,
            buttons: 0,
            target: self.config.system_id,
            ..Default::default()
        }));
    }

    /// Reacts to what is known now: timeouts, ArduSub's state against the service's wish.
    fn step(&mut self, now: MonoTime, side: &mut VehicleSide) {
        let armed = side.is_armed();
        self.follow_service_arming(armed);
        if !self.check_link(now, side) {
            return;
        }
        let Some(heard) = self.heard else {
            return;
        };
        if self.engaged && !(heard.armed && heard.in_mode(self.flown_mode())) {
            self.halt_left_by_itself(now, side, heard);
            return;
        }
        if self.halted.is_some() {
            return;
        }
        self.request_streams(now);
        if armed {
            self.pursue_armed_manual(now, side, heard);
        } else {
            self.pursue_disarmed(now, side, heard);
        }
    }

    /// Tracks the service's own arming: arming it again starts afresh after a halt, disarming
    /// it stops flying ArduSub.
    fn follow_service_arming(&mut self, armed: bool) {
        if armed && !self.service_armed {
            self.halted = None;
        }
        if !armed {
            self.engaged = false;
        }
        self.service_armed = armed;
    }

    /// ArduSub, while flown, disarmed or left the flown mode (`heard`) on its own: halts.
    fn halt_left_by_itself(&mut self, now: MonoTime, side: &mut VehicleSide, heard: Heard) {
        let what = if heard.armed {
            format!(
                "left {} for {}",
                self.flown_mode().name(),
                mode_name(heard.custom_mode)
            )
        } else {
            "disarmed".to_string()
        };
        let reason = self.reason(now);
        self.halt(
            side,
            format!(
                "ArduSub {what} by itself{reason}: the service stops commanding and disarms; \
                 arm again from the ground station"
            ),
        );
    }

    /// The service is armed: ArduSub is flown once armed in the flown mode, else commanded
    /// there.
    fn pursue_armed_manual(&mut self, now: MonoTime, side: &mut VehicleSide, heard: Heard) {
        let mode = self.flown_mode();
        if heard.armed && heard.in_mode(mode) {
            if !self.engaged {
                self.engaged = true;
                self.pending = None;
                self.event(
                    MavSeverity::MAV_SEVERITY_INFO,
                    format!("ArduSub armed in {}: the service is flying it", mode.name()),
                );
            }
        } else if !heard.in_mode(mode) {
            self.change(Change::Mode(mode), now, side);
        } else {
            self.change(Change::Arm, now, side);
        }
    }

    /// The service is disarmed: ArduSub is disarmed when the service armed it.
    fn pursue_disarmed(&mut self, now: MonoTime, side: &mut VehicleSide, heard: Heard) {
        if heard.armed && self.we_armed {
            self.change(Change::Disarm, now, side);
        } else if !heard.armed {
            if self.we_armed && self.pending.is_some_and(|p| p.change == Change::Disarm) {
                self.event(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "ArduSub disarmed".to_string(),
                );
            }
            self.we_armed = false;
            self.pending = None;
        }
    }

    /// Reports silence and loss; `true` when ArduSub can be commanded.
    fn check_link(&mut self, now: MonoTime, side: &mut VehicleSide) -> bool {
        match self.link {
            LinkState::Waiting { reported } => {
                self.check_first_heartbeat(now, side, reported);
                false
            }
            LinkState::Incompatible | LinkState::Lost => {
                if side.is_armed() {
                    let text = format!("cannot arm: no ArduSub to fly at {}", self.vehicle);
                    self.disarm_service(side, text);
                }
                false
            }
            LinkState::Connected => self.check_heartbeat_kept(now, side),
        }
    }

    /// Before ArduSub's first HEARTBEAT: reports the silence once after the connect timeout
    /// (`reported` when it was), and from then refuses arming.
    fn check_first_heartbeat(&mut self, now: MonoTime, side: &mut VehicleSide, reported: bool) {
        let silent = now.saturating_since(self.started_at);
        if !reported && silent >= self.vehicle_duration(self.config.connect_timeout_s) {
            self.link = LinkState::Waiting { reported: true };
            let text = format!(
                "no HEARTBEAT from ArduSub (system {}) at {} for {:.1} s: not \
                 flying, thrust demands stop",
                self.config.system_id, self.vehicle, self.config.connect_timeout_s
            );
            self.disarm_service(side, text);
        }
        if reported && side.is_armed() {
            let text = format!("cannot arm: no HEARTBEAT from ArduSub at {}", self.vehicle);
            self.disarm_service(side, text);
        }
    }

    /// While connected: `false`, and the link lost, after the heartbeat timeout of silence.
    fn check_heartbeat_kept(&mut self, now: MonoTime, side: &mut VehicleSide) -> bool {
        let silent = self
            .heard
            .map_or(Duration::ZERO, |heard| now.saturating_since(heard.at));
        if silent < self.vehicle_duration(self.config.heartbeat_timeout_s) {
            return true;
        }
        self.link = LinkState::Lost;
        self.engaged = false;
        self.pending = None;
        // `we_armed` stays: if ArduSub comes back still armed, the (now disarmed) service
        // disarms it, as it would have on a disarm.
        let was_armed = side.is_armed();
        let text = format!(
            "ArduSub HEARTBEAT lost for {:.1} s: thrust demands stop{}",
            self.config.heartbeat_timeout_s,
            if was_armed { ", service disarmed" } else { "" }
        );
        self.disarm_service(side, text);
        false
    }

    /// Disarms the service (its thrust demands stop) and tells the operator why.
    fn disarm_service(&mut self, side: &mut VehicleSide, text: String) {
        side.disarm();
        self.service_armed = false;
        self.event(MavSeverity::MAV_SEVERITY_CRITICAL, text);
    }

    /// Sends the command for `change` (again, when unconfirmed for too long).
    fn change(&mut self, change: Change, now: MonoTime, side: &mut VehicleSide) {
        let timeout = self.vehicle_duration(self.config.command_timeout_s);
        let tries = match self.pending {
            Some(pending) if pending.change == change => {
                if now.saturating_since(pending.sent_at) < timeout {
                    return;
                }
                if pending.tries >= self.config.command_tries {
                    let reason = self.reason(now);
                    self.halt(
                        side,
                        format!(
                            "ArduSub did not {} after {} tries ({} s each){reason}: the service \
                             stops commanding and disarms",
                            change.verb(),
                            pending.tries,
                            self.config.command_timeout_s
                        ),
                    );
                    return;
                }
                pending.tries + 1
            }
            _ => 1,
        };
        self.pending = Some(Pending {
            change,
            sent_at: now,
            tries,
        });
        if change == Change::Arm {
            self.we_armed = true;
        }
        let (param1, param2) = match change {
            // DO_SET_MODE: base mode with the custom-mode flag, then ArduSub's mode number.
            Change::Mode(mode) => (
                MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
                mode as u32 as f32,
            ),
            Change::Arm => (1.0, 0.0),
            Change::Disarm => (0.0, 0.0),
        };
        self.command(change.command(), param1, param2);
    }

    fn command(&mut self, command: MavCmd, param1: f32, param2: f32) {
        self.counters.commands += 1;
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1,
            param2,
            command,
            target_system: self.config.system_id,
            target_component: self.config.component_id,
            ..Default::default()
        }));
    }

    /// SET_MESSAGE_INTERVAL for both streams until both are acknowledged.
    fn request_streams(&mut self, now: MonoTime) {
        if self.streams.done {
            return;
        }
        let timeout = self.vehicle_duration(self.config.command_timeout_s);
        if self
            .streams
            .sent_at
            .is_some_and(|at| now.saturating_since(at) < timeout)
        {
            return;
        }
        if self.streams.tries >= self.config.command_tries {
            self.fall_back_to_data_streams("never acknowledged".to_string());
            return;
        }
        self.streams.tries += 1;
        self.streams.sent_at = Some(now);
        self.streams.accepted = 0;
        for (id, hz) in [
            (ATTITUDE_ID, self.config.attitude_hz),
            (LOCAL_POSITION_NED_ID, self.config.local_position_hz),
        ] {
            self.command(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, id, (1e6 / hz) as f32);
        }
    }

    /// REQUEST_DATA_STREAM: EXTRA1 carries ATTITUDE, POSITION carries LOCAL_POSITION_NED
    /// (`GCS_Mavlink.cpp`'s stream tables), at whole hertz.
    fn fall_back_to_data_streams(&mut self, why: String) {
        self.streams.done = true;
        self.event(
            MavSeverity::MAV_SEVERITY_WARNING,
            format!("ArduSub SET_MESSAGE_INTERVAL {why}: asking with REQUEST_DATA_STREAM"),
        );
        for (stream, hz) in [
            (
                MavDataStream::MAV_DATA_STREAM_EXTRA1,
                self.config.attitude_hz,
            ),
            (
                MavDataStream::MAV_DATA_STREAM_POSITION,
                self.config.local_position_hz,
            ),
        ] {
            self.send(&MavMessage::REQUEST_DATA_STREAM(REQUEST_DATA_STREAM_DATA {
                req_message_rate: hz.round().clamp(1.0, 1000.0) as u16,
                target_system: self.config.system_id,
                target_component: self.config.component_id,
                req_stream_id: stream,
                start_stop: 1,
            }));
        }
    }

    /// On shutdown: neutral input, and ArduSub disarmed if the service armed it.
    pub fn shutdown(&mut self, side: &VehicleSide) {
        if self.link != LinkState::Connected {
            return;
        }
        if side.is_armed() || self.engaged {
            self.send_manual_control(NEUTRAL);
        }
        if self.we_armed || self.engaged {
            self.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0);
            self.event(
                MavSeverity::MAV_SEVERITY_INFO,
                "service stopping: ArduSub disarmed".to_string(),
            );
        }
        self.engaged = false;
    }

    fn send(&mut self, message: &MavMessage) {
        self.encoder.encode(message, &mut self.out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use auvpilot_dialect::auvpilot::{ATTITUDE_DATA, COMMAND_ACK_DATA};

    /// The session and vehicle side the service builds from config/bluerov2_ardusub.toml, at
    /// vehicle time = service time (speedup 1), and the time now.
    struct Flight {
        session: ArduSubSession,
        side: VehicleSide,
        now: MonoTime,
        /// What ArduSub (system 1, component 1) sends.
        ardusub: Encoder,
        /// Everything the session sent, decoded.
        sent: Vec<MavMessage>,
        events: Vec<SessionEvent>,
    }

    impl Flight {
        fn new() -> Flight {
            let path = concat!(env!("CARGO_MANIFEST_DIR"), "/config/bluerov2_ardusub.toml");
            let mut loaded =
                crate::service::config::ServiceConfig::load(std::path::Path::new(path)).unwrap();
            // These tests fly MANUAL; depth hold has its own below.
            loaded.config.vehicle_link.ardusub.mode = LinkMode::Manual;
            let now = MonoTime::from_secs_f64(100.0);
            let side = crate::service::vehicle_side_for(&loaded, now).unwrap();
            let session = crate::service::ardusub_session_for(&loaded, now)
                .unwrap()
                .unwrap();
            Flight {
                session,
                side,
                now,
                ardusub: Encoder::new(1, 1),
                sent: Vec::new(),
                events: Vec::new(),
            }
        }

        fn collect(&mut self) {
            let out = self.session.take_output();
            self.sent.extend(
                decode_datagram(&out, None)
                    .frames
                    .into_iter()
                    .map(|(_, m)| m),
            );
            self.events.extend(self.session.take_events());
        }

        /// Ticks every 10 ms for `seconds`.
        fn run(&mut self, seconds: f64) {
            let end = self.now + Duration::from_secs_f64(seconds);
            while self.now < end {
                self.now = self.now + Duration::from_millis(10);
                self.session.on_tick(self.now, &mut self.side);
                self.collect();
            }
        }

        /// `messages` from `system_id` (component 1) arriving from ArduSub's address.
        fn receive_from(&mut self, system_id: u8, messages: &[MavMessage]) {
            let mut encoder = Encoder::new(system_id, 1);
            let encoder = if system_id == 1 {
                &mut self.ardusub
            } else {
                &mut encoder
            };
            let mut bytes = Vec::new();
            for message in messages {
                encoder.encode(message, &mut bytes);
            }
            let vehicle = self.session.vehicle();
            self.session
                .on_datagram(&bytes, vehicle, self.now, &mut self.side);
            self.collect();
        }

        fn receive(&mut self, messages: &[MavMessage]) {
            self.receive_from(1, messages);
        }

        fn heartbeat(&mut self, armed: bool, mode: SubMode) {
            self.receive(&[ardusub_heartbeat(armed, mode)]);
        }

        /// ArduSub's HEARTBEAT (1 Hz) and ATTITUDE (stamped `boot_s` on) for `seconds`,
        /// ticking in between.
        fn fly(&mut self, seconds: f64, armed: bool, mode: SubMode, boot_s: f64) {
            // ATTITUDE at the 25 Hz the service asks for.
            let steps = (seconds * 25.0).round() as u32;
            for step in 0..steps {
                let boot_ms = (boot_s * 1000.0) as u32 + step * 40;
                let mut messages = vec![attitude(boot_ms)];
                if step % 25 == 0 {
                    messages.push(ardusub_heartbeat(armed, mode));
                }
                self.receive(&messages);
                self.run(0.04);
            }
        }

        fn take_sent(&mut self) -> Vec<MavMessage> {
            std::mem::take(&mut self.sent)
        }

        fn texts(&self) -> String {
            let texts: Vec<&str> = self.events.iter().map(|e| e.text.as_str()).collect();
            texts.join("\n")
        }

        /// Connected, armed by the service, ArduSub confirmed armed in MANUAL.
        fn engaged() -> Flight {
            let mut flight = Flight::new();
            flight.heartbeat(false, SubMode::Manual);
            flight.side.arm().unwrap();
            flight.run(0.1);
            assert_eq!(commands(&flight.take_sent()), [arm_command()]);
            flight.receive(&[ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)]);
            flight.fly(2.0, true, SubMode::Manual, 10.0);
            assert!(flight.session.engaged(), "{}", flight.texts());
            assert!(flight.texts().contains("ArduSub armed in MANUAL"));
            flight.take_sent();
            flight
        }
    }

    fn attitude(time_boot_ms: u32) -> MavMessage {
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms,
            ..Default::default()
        })
    }

    fn ardusub_heartbeat(armed: bool, mode: SubMode) -> MavMessage {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: mode as u32,
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn ack(command: MavCmd) -> MavMessage {
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command,
            result: MavResult::MAV_RESULT_ACCEPTED,
            target_system: 255,
            ..Default::default()
        })
    }

    /// (command, param1) of the COMMAND_LONGs other than stream requests.
    fn commands(sent: &[MavMessage]) -> Vec<(MavCmd, f32)> {
        sent.iter()
            .filter_map(|message| match message {
                MavMessage::COMMAND_LONG(data)
                    if data.command != MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL =>
                {
                    Some((data.command, data.param1))
                }
                _ => None,
            })
            .collect()
    }

    fn arm_command() -> (MavCmd, f32) {
        (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    }

    fn manual_controls(sent: &[MavMessage]) -> usize {
        sent.iter()
            .filter(|m| matches!(m, MavMessage::MANUAL_CONTROL(_)))
            .count()
    }

    #[test]
    fn depth_hold_switches_ardusub_to_alt_hold_and_reads_its_depth() {
        let mut flight = Flight::new();
        flight.session.config.mode = LinkMode::DepthHold;
        flight.heartbeat(false, SubMode::Manual);
        flight.side.arm().unwrap();
        flight.run(0.1);
        let sent = flight.take_sent();
        let mode_change = sent.iter().find_map(|message| match message {
            MavMessage::COMMAND_LONG(data) if data.command == MavCmd::MAV_CMD_DO_SET_MODE => {
                Some(data.param2)
            }
            _ => None,
        });
        assert_eq!(mode_change, Some(2.0), "{sent:?}");
        flight.fly(1.0, false, SubMode::AltHold, 10.0);
        flight.receive(&[ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)]);
        flight.fly(2.0, true, SubMode::AltHold, 11.0);
        assert!(
            flight.texts().contains("ArduSub armed in ALT_HOLD"),
            "{}",
            flight.texts()
        );
        flight.receive(&[MavMessage::LOCAL_POSITION_NED(
            auvpilot_dialect::auvpilot::LOCAL_POSITION_NED_DATA {
                time_boot_ms: 13_000,
                z: 2.5,
                ..Default::default()
            },
        )]);
        assert_eq!(flight.session.depth_m(), Some(2.5));
        assert_eq!(flight.session.target_depth_m(), 1.0);
        flight.session.set_mission_depth(Some(4.0));
        assert_eq!(flight.session.target_depth_m(), 4.0);
        // Leaving ALT_HOLD by itself halts as leaving MANUAL does.
        flight.fly(1.0, true, SubMode::Manual, 13.0);
        assert!(
            flight
                .texts()
                .contains("ArduSub left ALT_HOLD for MANUAL by itself"),
            "{}",
            flight.texts()
        );
    }

    #[test]
    fn heartbeat_lost_mid_flight_stops_the_input_and_disarms_ardusub_when_it_is_back() {
        let mut flight = Flight::engaged();
        // Streams and HEARTBEAT stop (the last one was 1 s ago): lost 3 s (heartbeat_timeout_s)
        // after it. The input goes on at 20 Hz: at the instants the time map places, then,
        // once no stamp has come for STAMPS_STALE_S, on the service's timer alone.
        flight.run(1.0);
        assert!(flight.session.engaged());
        let manual = manual_controls(&flight.take_sent());
        assert!((19..=21).contains(&manual), "{manual}");
        flight.run(1.5);
        assert_eq!(flight.session.link(), LinkState::Lost);
        assert!(!flight.side.is_armed());
        assert!(
            flight.texts().contains(
                "ArduSub HEARTBEAT lost for 3.0 s: thrust demands stop, service disarmed"
            ),
            "{}",
            flight.texts()
        );
        flight.take_sent();
        flight.run(2.0);
        assert_eq!(
            manual_controls(&flight.take_sent()),
            0,
            "no input while lost"
        );
        // ArduSub comes back still armed (its own link was fine): the service, disarmed, has
        // it disarmed since it armed it, and does not fly it again by itself.
        flight.fly(0.5, true, SubMode::Manual, 20.0);
        assert!(flight
            .texts()
            .contains("ArduSub HEARTBEAT back; arm again to fly"));
        let sent = flight.take_sent();
        assert_eq!(
            commands(&sent),
            [(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0)],
            "disarm ArduSub the service had armed"
        );
        assert_eq!(manual_controls(&sent), 0);
        flight.fly(1.0, false, SubMode::Manual, 20.5);
        assert!(
            flight.texts().ends_with("ArduSub disarmed"),
            "{}",
            flight.texts()
        );
        assert_eq!(commands(&flight.take_sent()), []);
        assert!(!flight.side.is_armed());
    }

    #[test]
    fn ardusub_leaving_manual_by_itself_halts_without_fighting_it() {
        let mut flight = Flight::engaged();
        flight.fly(0.5, true, SubMode::AltHold, 12.0);
        assert!(!flight.session.engaged());
        assert!(!flight.side.is_armed());
        assert!(
            flight.texts().contains(
                "ArduSub left MANUAL for ALT_HOLD by itself: the service stops commanding and \
                 disarms; arm again from the ground station"
            ),
            "{}",
            flight.texts()
        );
        flight.take_sent();
        flight.fly(3.0, true, SubMode::AltHold, 12.5);
        let sent = flight.take_sent();
        // Never a mode change or disarm to undo ArduSub's choice, no more pilot input.
        assert_eq!(commands(&sent), []);
        assert_eq!(manual_controls(&sent), 0);
        // Arming the service again starts afresh: back to MANUAL first.
        flight.side.arm().unwrap();
        flight.fly(0.2, true, SubMode::AltHold, 15.5);
        assert_eq!(
            commands(&flight.take_sent()),
            [(MavCmd::MAV_CMD_DO_SET_MODE, 1.0)]
        );
    }

    #[test]
    fn ardusub_rebooting_halts_and_the_clock_restarts_cleanly() {
        let mut flight = Flight::engaged();
        flight.fly(20.0, true, SubMode::Manual, 12.0);
        let resets = flight.session.time.resets();
        // Rebooted: disarmed in MANUAL (its boot mode), time_boot_ms from 0.
        flight.fly(1.0, false, SubMode::Manual, 0.0);
        assert!(flight.texts().contains("ArduSub disarmed by itself"));
        assert!(!flight.side.is_armed());
        assert_eq!(flight.session.time.resets(), resets + 1);
        flight.take_sent();
        // Armed again from the ground station: armed afresh, and the input flows at 20 Hz of
        // the restarted clock.
        flight.side.arm().unwrap();
        flight.fly(0.2, false, SubMode::Manual, 1.0);
        assert_eq!(commands(&flight.take_sent()), [arm_command()]);
        flight.fly(1.0, true, SubMode::Manual, 1.2);
        flight.take_sent();
        flight.fly(5.0, true, SubMode::Manual, 2.2);
        assert!(flight.session.engaged());
        let scale = flight.session.time.scale();
        assert!((scale - 1.0).abs() < 0.01, "{scale}");
        let manual = manual_controls(&flight.take_sent());
        assert!((99..=101).contains(&manual), "{manual}");
    }

    #[test]
    fn a_second_pilot_s_manual_control_on_the_link_changes_nothing() {
        let mut flight = Flight::engaged();
        let before = *flight.session.counters();
        // A topside ground station (system 255 as well, or another one) whose joystick
        // frames the router also forwards to the service.
        let other_pilot = MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            x: 1000,
            y: -1000,
            z: 0,
            r: 1000,
            target: 1,
            ..Default::default()
        });
        for system_id in [255, 254] {
            flight.receive_from(system_id, std::slice::from_ref(&other_pilot));
        }
        flight.fly(2.0, true, SubMode::Manual, 12.0);
        assert!(flight.session.engaged());
        assert!(flight.side.is_armed());
        let sent = flight.take_sent();
        let ours: Vec<&MANUAL_CONTROL_DATA> = sent
            .iter()
            .filter_map(|m| match m {
                MavMessage::MANUAL_CONTROL(data) => Some(data),
                _ => None,
            })
            .collect();
        // Ours go on at 20 Hz, neutral (no control step here), z at 500.
        assert!((39..=41).contains(&ours.len()), "{}", ours.len());
        assert!(ours.iter().all(|d| (d.x, d.y, d.z, d.r) == (0, 0, 500, 0)));
        assert_eq!(commands(&sent), []);
        assert_eq!(flight.session.counters().statustexts, before.statustexts);
        assert!(!flight.texts().contains("refused"), "{}", flight.texts());
    }

    /// The service's loop as the session sees it on a loaded machine, driven by vehicle time
    /// at `speedup`: ATTITUDE stamped every 40 ms (25 Hz) with a HEARTBEAT each second, arriving
    /// with a few milliseconds of jitter; the timer firing up to 4 ms late; and every 0.7 s of
    /// wall clock a stall of 80 ms (a busy core) during which nothing runs, the datagrams queue
    /// and are then read in order, the timer first (the loop is biased that way). Returns the
    /// MANUAL_CONTROL sent from vehicle time `from_s` to `to_s` (by the stamp last read).
    fn manual_controls_under_load(speedup: f64, from_s: f64, to_s: f64) -> usize {
        use rand::{Rng, SeedableRng};
        let mut flight = Flight::engaged();
        // The same session, told its vehicle runs at `speedup`, from a fresh clock.
        let mut loaded = crate::service::config::ServiceConfig::load(std::path::Path::new(
            concat!(env!("CARGO_MANIFEST_DIR"), "/config/bluerov2_ardusub.toml"),
        ))
        .unwrap();
        loaded.config.vehicle_link.ardusub.speedup = speedup;
        loaded.config.vehicle_link.ardusub.mode = LinkMode::Manual;
        let start = flight.now;
        flight.session = crate::service::ardusub_session_for(&loaded, start)
            .unwrap()
            .unwrap();
        flight.heartbeat(true, SubMode::Manual);
        let mut random = rand_chacha::ChaCha8Rng::seed_from_u64(20);
        let wall = |vehicle_s: f64| start + Duration::from_secs_f64(vehicle_s / speedup);
        let stalled_until = |at: MonoTime| {
            let s = at.saturating_since(start).as_secs_f64();
            let phase = s % 0.7;
            if phase < 0.08 {
                at + Duration::from_secs_f64(0.08 - phase)
            } else {
                at
            }
        };
        let (mut counted, mut stamp_ms, mut arrival) = (0, 40u32, start);
        let mut deadline = flight.session.next_deadline();
        while f64::from(stamp_ms) / 1000.0 <= to_s {
            let stamp_s = f64::from(stamp_ms) / 1000.0;
            let jitter = Duration::from_micros(random.gen_range(0..3000));
            arrival = arrival.max(wall(stamp_s) + jitter);
            let read_at = stalled_until(arrival);
            let fired_at =
                stalled_until(deadline + Duration::from_micros(random.gen_range(0..4000)));
            let before = flight.sent.len();
            if fired_at <= read_at {
                flight.now = fired_at;
                flight.session.on_tick(fired_at, &mut flight.side);
                flight.collect();
            } else {
                flight.now = read_at;
                let mut messages = vec![attitude(stamp_ms)];
                if stamp_ms % 1000 == 0 {
                    messages.push(ardusub_heartbeat(true, SubMode::Manual));
                }
                flight.receive(&messages);
                stamp_ms += 40;
            }
            deadline = flight.session.next_deadline();
            if stamp_s > from_s {
                counted += manual_controls(&flight.sent[before..]);
            }
        }
        assert!(flight.session.engaged(), "{}", flight.texts());
        counted
    }

    #[test]
    fn manual_control_is_20_hz_of_the_vehicle_s_time_at_4x_and_1x_on_a_jittery_clock() {
        for speedup in [4.0, 1.0] {
            // 20 vehicle seconds past the first 5 (the time map has measured the speedup).
            let sent = manual_controls_under_load(speedup, 5.0, 25.0);
            assert!((399..=401).contains(&sent), "{speedup}x: {sent} in 20 s");
        }
    }
}
