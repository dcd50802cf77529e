//! Telemetry: the vehicle snapshot the streams are built from, the streams and their rates, and
//! each peer's schedule (SET_MESSAGE_INTERVAL changes the requester's schedule only).
//!
//! The vehicle loop only copies a [`VehicleSnapshot`] into a [`SnapshotCell`]; everything is
//! encoded here, on the GCS side, at the GCS's own pace.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use crate::clock::MonoTime;

use auvpilot_dialect::auvpilot::{
    ATTITUDE_DATA, AUV_CONTROLLER_STATE_DATA, CURRENT_MODE_DATA, GLOBAL_POSITION_INT_DATA,
    HEARTBEAT_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA, MISSION_CURRENT_DATA,
    SYS_STATUS_DATA,
};
use mavlink_core::MessageData;
use serde::{Deserialize, Serialize};
use strum::EnumCount;

use crate::control::{ControllerKind, ControllerTelemetry};
use crate::guidance::GuidanceSample;
use crate::pilot::StateSample;

use super::modes::FlightMode;

/// The periodic streams (declared in the order they are sent in when due together).
#[derive(Debug, Clone, Copy, PartialEq, Eq, strum::EnumCount, strum::VariantArray)]
pub enum Stream {
    Heartbeat,
    LocalPositionNed,
    Attitude,
    MissionCurrent,
    SysStatus,
    ControllerState,
    /// Only with a geographic origin; at the local position's rate.
    GlobalPositionInt,
    /// 0.5 Hz (a map's home marker; MAVProxy asks for it every 2 s until it has one).
    HomePosition,
    /// 0.5 Hz, as the standard-modes protocol asks (and on every change).
    CurrentMode,
}

impl Stream {
    pub const ALL: &'static [Stream] = <Self as strum::VariantArray>::VARIANTS;

    pub fn message_id(self) -> u32 {
        match self {
            Stream::Heartbeat => HEARTBEAT_DATA::ID,
            Stream::SysStatus => SYS_STATUS_DATA::ID,
            Stream::Attitude => ATTITUDE_DATA::ID,
            Stream::LocalPositionNed => LOCAL_POSITION_NED_DATA::ID,
            Stream::MissionCurrent => MISSION_CURRENT_DATA::ID,
            Stream::GlobalPositionInt => GLOBAL_POSITION_INT_DATA::ID,
            Stream::HomePosition => HOME_POSITION_DATA::ID,
            Stream::CurrentMode => CURRENT_MODE_DATA::ID,
            Stream::ControllerState => AUV_CONTROLLER_STATE_DATA::ID,
        }
    }

    /// The message carries `custom_mode`, so each peer gets it in its own numbering.
    pub fn carries_mode(self) -> bool {
        matches!(self, Stream::Heartbeat | Stream::CurrentMode)
    }

    pub fn from_message_id(id: u32) -> Option<Stream> {
        Self::ALL.iter().copied().find(|s| s.message_id() == id)
    }

    /// Position in [`Stream::ALL`] (the declaration order).
    fn index(self) -> usize {
        self as usize
    }
}

/// Default stream rates (`[gcs.telemetry]`, and the TEL_* parameters). 0 turns a stream off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TelemetryRates {
    pub local_position_hz: f64,
    pub attitude_hz: f64,
    pub mission_current_hz: f64,
    pub sys_status_hz: f64,
    pub controller_state_hz: f64,
}

impl Default for TelemetryRates {
    fn default() -> Self {
        TelemetryRates {
            local_position_hz: 10.0,
            attitude_hz: 10.0,
            mission_current_hz: 10.0,
            sys_status_hz: 10.0,
            controller_state_hz: 10.0,
        }
    }
}

/// Fastest rate a stream may be asked for.
pub const MAX_RATE_HZ: f64 = 200.0;

impl TelemetryRates {
    pub fn validate(&self, key: &str) -> Result<(), String> {
        for (field, value) in [
            ("local_position_hz", self.local_position_hz),
            ("attitude_hz", self.attitude_hz),
            ("mission_current_hz", self.mission_current_hz),
            ("sys_status_hz", self.sys_status_hz),
            ("controller_state_hz", self.controller_state_hz),
        ] {
            if !(value.is_finite() && (0.0..=MAX_RATE_HZ).contains(&value)) {
                return Err(format!(
                    "{key}.{field} = {value}: must be in [0, {MAX_RATE_HZ}] (0 = off)"
                ));
            }
        }
        Ok(())
    }

    /// Default interval of a stream (`None`: off).
    pub fn interval(&self, stream: Stream) -> Option<Duration> {
        let hz = match stream {
            Stream::Heartbeat => 1.0,
            Stream::HomePosition | Stream::CurrentMode => 0.5,
            Stream::LocalPositionNed | Stream::GlobalPositionInt => self.local_position_hz,
            Stream::Attitude => self.attitude_hz,
            Stream::MissionCurrent => self.mission_current_hz,
            Stream::SysStatus => self.sys_status_hz,
            Stream::ControllerState => self.controller_state_hz,
        };
        (hz > 0.0).then(|| Duration::from_secs_f64(1.0 / hz.min(MAX_RATE_HZ)))
    }
}

/// What SET_MESSAGE_INTERVAL left for one stream of one peer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IntervalSetting {
    Default,
    Off,
    Every(Duration),
}

/// One peer's stream schedule.
#[derive(Debug, Clone)]
pub struct Schedule {
    settings: [IntervalSetting; Stream::COUNT],
    next_due: [MonoTime; Stream::COUNT],
}

impl Schedule {
    pub fn new(now: MonoTime) -> Self {
        Schedule {
            settings: [IntervalSetting::Default; Stream::COUNT],
            next_due: [now; Stream::COUNT],
        }
    }

    pub fn set(&mut self, stream: Stream, setting: IntervalSetting, now: MonoTime) {
        self.settings[stream.index()] = setting;
        self.next_due[stream.index()] = now;
    }

    pub fn interval(&self, stream: Stream, rates: &TelemetryRates) -> Option<Duration> {
        match self.settings[stream.index()] {
            IntervalSetting::Default => rates.interval(stream),
            IntervalSetting::Off => None,
            IntervalSetting::Every(interval) => Some(interval),
        }
    }

    /// Whether `stream` is due at `now`; if so, schedules the next one.
    pub fn take_due(&mut self, stream: Stream, rates: &TelemetryRates, now: MonoTime) -> bool {
        let Some(interval) = self.interval(stream, rates) else {
            return false;
        };
        let due = &mut self.next_due[stream.index()];
        if now < *due {
            return false;
        }
        *due = *due + interval;
        if *due <= now {
            // Fell behind (a slow tick): do not burst to catch up.
            *due = now + interval;
        }
        true
    }

    /// Earliest time any stream is due.
    pub fn next_due(&self, rates: &TelemetryRates) -> Option<MonoTime> {
        Stream::ALL
            .iter()
            .filter(|s| self.interval(**s, rates).is_some())
            .map(|s| self.next_due[s.index()])
            .min()
    }
}

/// Where the mission stands, on vehicle time (filled in by the vehicle side each step).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MissionProgress {
    /// Bumped each time a mission is (re)started; 0 = never started.
    pub run: u32,
    /// Item the run started from.
    pub start_seq: u16,
    /// Item being flown (or being transited to).
    pub current_seq: u16,
    /// Past the end of the last item, holding.
    pub finished: bool,
}

impl MissionProgress {
    /// Updates the progress from one guidance sample of a run that started at `start_seq`.
    pub fn observe(&mut self, guidance: &GuidanceSample) {
        if let Some(index) = guidance.mission_index {
            let seq = usize::from(self.start_seq) + index;
            self.current_seq = u16::try_from(seq).unwrap_or(u16::MAX);
        }
        self.finished = guidance.finished;
    }
}

/// The vehicle's state as the GCS shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleSnapshot {
    pub state: Option<StateSample>,
    pub armed: bool,
    pub mode: FlightMode,
    /// A failsafe is active (arming is refused, HEARTBEAT says CRITICAL).
    pub failsafe: bool,
    pub controller_kind: ControllerKind,
    pub controller: ControllerTelemetry,
    pub mission: MissionProgress,
    /// Control steps so far.
    pub steps: u64,
    /// The navigation streams' health (`None`: the plant sends full states, no streams).
    pub navigation: Option<crate::nav::Health>,
    /// The vehicle's depth (m, down) where the link reports one (ArduSub's), else `None`.
    pub depth_m: Option<f64>,
}

impl Default for VehicleSnapshot {
    fn default() -> Self {
        VehicleSnapshot {
            state: None,
            armed: false,
            mode: FlightMode::Manual,
            failsafe: false,
            controller_kind: ControllerKind::Dlasmc,
            controller: ControllerTelemetry::default(),
            mission: MissionProgress::default(),
            steps: 0,
            navigation: None,
            depth_m: None,
        }
    }
}

/// The snapshot shared between the vehicle loop (writer, once a step: a lock and a copy of a
/// few hundred bytes) and the GCS task (reader, at its own rate).
#[derive(Debug, Clone, Default)]
pub struct SnapshotCell(Arc<Mutex<VehicleSnapshot>>);

impl SnapshotCell {
    pub fn new(initial: VehicleSnapshot) -> Self {
        SnapshotCell(Arc::new(Mutex::new(initial)))
    }

    pub fn publish(&self, snapshot: &VehicleSnapshot) {
        match self.0.lock() {
            Ok(mut guard) => *guard = *snapshot,
            Err(poisoned) => *poisoned.into_inner() = *snapshot,
        }
    }

    /// Changes part of the snapshot in place (e.g. the armed flag right after a command).
    pub fn update(&self, change: impl FnOnce(&mut VehicleSnapshot)) {
        match self.0.lock() {
            Ok(mut guard) => change(&mut guard),
            Err(poisoned) => change(&mut poisoned.into_inner()),
        }
    }

    pub fn latest(&self) -> VehicleSnapshot {
        match self.0.lock() {
            Ok(guard) => *guard,
            Err(poisoned) => *poisoned.into_inner(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_follows_rates_and_overrides() {
        let t0 = MonoTime::ZERO;
        let rates = TelemetryRates::default();
        let mut schedule = Schedule::new(t0);
        let mut count = 0;
        let mut t = t0;
        while t < t0 + Duration::from_secs(1) {
            if schedule.take_due(Stream::Attitude, &rates, t) {
                count += 1;
            }
            t = t + Duration::from_millis(5);
        }
        assert_eq!(count, 10);
        schedule.set(
            Stream::Attitude,
            IntervalSetting::Every(Duration::from_millis(20)),
            t,
        );
        let start = t;
        count = 0;
        while t < start + Duration::from_secs(1) {
            if schedule.take_due(Stream::Attitude, &rates, t) {
                count += 1;
            }
            t = t + Duration::from_millis(5);
        }
        assert_eq!(count, 50);
        schedule.set(Stream::Attitude, IntervalSetting::Off, t);
        assert!(!schedule.take_due(Stream::Attitude, &rates, t + Duration::from_secs(5)));
        assert_eq!(
            schedule.interval(Stream::Heartbeat, &rates),
            Some(Duration::from_secs(1))
        );
    }

    #[test]
    fn rates_are_range_checked() {
        let mut rates = TelemetryRates::default();
        assert!(rates.validate("gcs.telemetry").is_ok());
        rates.attitude_hz = 500.0;
        let message = rates.validate("gcs.telemetry").unwrap_err();
        assert!(
            message.contains("gcs.telemetry.attitude_hz = 500"),
            "{message}"
        );
    }
}
