//! The vehicle link, sans-IO: the plant's datagrams in, [`StateSample`]s and stream messages
//! (or the reason each was refused) out; [`Setpoint`]s in, frames for the plant out. No sockets
//! and no clocks here: the service owns those.
//!
//! [`PlantLink`] (in `link`) is the link itself: the plant's address, the MAVLink 2 signing of
//! both directions, the one decode of each datagram, the counters of what it refused by cause,
//! and the one table of state streams ([`STATE_STREAMS`]) that routes each verified frame to the
//! part of the autopilot that takes it. [`StateAssembler`] checks the full states among them.
//!
//! State arrives either as our dialect's AUV_STATE (double precision, time in us; the bundled
//! simulator sends it next to the standard pair every step) or as standard streams (ATTITUDE,
//! LOCAL_POSITION_NED, ODOMETRY, f32 and ms stamps for the first two) for the navigation filter;
//! without a filter the assembler pairs ATTITUDE with LOCAL_POSITION_NED of the same
//! `time_boot_ms`, in one datagram or two. When a datagram carries AUV_STATE the standard pair
//! beside it is ignored.
//!
//! A candidate state is refused when it is non-finite, out of range ([`StateLimits`]), older than
//! the last good state (out of order) or as old (duplicate); datagrams from any address but the
//! plant's, and bytes that are no valid frame, never leave the link. Every refusal is counted in
//! [`LinkCounters`]; the last good state stays what it was. A setpoint travels as
//! POSITION_TARGET_LOCAL_NED (the reference it tracked, after a control step) followed by
//! HIL_ACTUATOR_CONTROLS and AUV_WRENCH_SETPOINT, all stamped with the state time it answers.

pub mod link;
pub mod watchdog;

use std::net::SocketAddr;

use serde::{Deserialize, Serialize};

use crate::guidance::Reference;
use crate::pilot::{Setpoint, StateSample};
use auvpilot_dialect::auvpilot::{
    HilActuatorControlsFlags, MavFrame, MavModeFlag, PositionTargetTypemask, ATTITUDE_DATA,
    AUV_STATE_DATA, AUV_WRENCH_SETPOINT_DATA, HIL_ACTUATOR_CONTROLS_DATA, LOCAL_POSITION_NED_DATA,
    POSITION_TARGET_LOCAL_NED_DATA,
};
use auvpilot_dialect::codec::{DecodeOutcome, Encoder, MavMessage, Rejection, Signing};
use mavlink_core::error::ParserError;

pub use link::{state_stream, Inbound, PlantLink, Route, Routes, StateStream, STATE_STREAMS};
pub use watchdog::{Watchdog, WatchdogEvent};
// The wire's units, defined next to the structs they fill: both ends of the link (the service
// and the simulator endpoint) and the in-process SITL take them from here.
pub use crate::pilot::{time_s_from_usec, time_usec_from_s, CONTROL_CHANNELS};

/// The autopilot's MAVLink identity on the vehicle link.
pub const AUTOPILOT_SYSTEM_ID: u8 = 1;
pub const AUTOPILOT_COMPONENT_ID: u8 = 1;

/// Plausibility limits on a state sample (`[vehicle_link.limits]` of the service config).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StateLimits {
    /// Largest |north| and |east| position.
    pub max_position_m: f64,
    /// Largest horizontal speed over ground.
    pub max_speed_m_s: f64,
    /// Largest |yaw rate|.
    pub max_yaw_rate_rad_s: f64,
    /// Largest step of state time between two good states (a plant whose clock restarts, or
    /// jumps, is accepted again after the watchdog has tripped).
    pub max_time_jump_s: f64,
}

impl Default for StateLimits {
    fn default() -> Self {
        StateLimits {
            max_position_m: 100_000.0,
            max_speed_m_s: 20.0,
            max_yaw_rate_rad_s: 10.0,
            max_time_jump_s: 10.0,
        }
    }
}

impl StateLimits {
    /// Checks every limit; the message names `prefix.key` and the value.
    pub fn validate(&self, prefix: &str) -> Result<(), String> {
        for (key, value) in [
            ("max_position_m", self.max_position_m),
            ("max_speed_m_s", self.max_speed_m_s),
            ("max_yaw_rate_rad_s", self.max_yaw_rate_rad_s),
            ("max_time_jump_s", self.max_time_jump_s),
        ] {
            crate::validation::positive(&format!("{prefix}.{key}"), value)?;
        }
        Ok(())
    }
}

/// Why a datagram or a candidate state was refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Reject {
    #[error("datagram from {0}, not from the plant")]
    WrongSource(SocketAddr),
    #[error("state at {time_usec} us has a non-finite field")]
    NonFinite { time_usec: u64 },
    #[error("state at {time_usec} us: {field} = {value} out of range (limit {limit})")]
    OutOfRange {
        time_usec: u64,
        field: &'static str,
        value: f64,
        limit: f64,
    },
    #[error("state at {time_usec} us is older than the last good state at {last_usec} us")]
    OutOfOrder { time_usec: u64, last_usec: u64 },
    #[error("state at {time_usec} us is a duplicate of the last good state")]
    Duplicate { time_usec: u64 },
}

/// Counts of everything the link received, by fate.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LinkCounters {
    pub datagrams: u64,
    /// Good states handed to the controller.
    pub states: u64,
    pub duplicate: u64,
    pub out_of_order: u64,
    pub nonfinite: u64,
    pub out_of_range: u64,
    pub wrong_source: u64,
    /// Stretches of bytes that are no valid frame (noise, truncated or corrupted frames) plus
    /// CRC-valid frames of a known message whose payload does not decode.
    pub garbled: u64,
    /// CRC-valid frames of a message id our dialect does not decode (another dialect's).
    pub not_ours: u64,
    /// Frames refused by the link's signing: unsigned (or MAVLink 1) while signing is on.
    pub unsigned: u64,
    /// Signed frames whose signature does not verify (wrong key, altered frame).
    pub bad_signature: u64,
    /// Signed with the key but replayed: not newer than their stream's last frame, or a new
    /// stream too old.
    pub replay: u64,
    /// Valid frames of messages the link does not use.
    pub ignored: u64,
    pub heartbeats: u64,
    /// Standard state-stream messages (ATTITUDE, LOCAL_POSITION_NED, ODOMETRY) that reached
    /// the navigation filter.
    pub nav_messages: u64,
    /// Measurements the navigation filter refused (standard state streams): every kind, the
    /// gated outliers among them.
    pub nav_rejected: u64,
    pub nav_outliers: u64,
    /// Refusals that widened the filter's gate, and runs of them that re-anchored a stream on
    /// its measurement (both among `nav_outliers`).
    pub nav_inflations: u64,
    pub nav_reanchors: u64,
}

impl LinkCounters {
    /// Everything refused.
    pub fn rejected(&self) -> u64 {
        self.duplicate
            + self.out_of_order
            + self.nonfinite
            + self.out_of_range
            + self.wrong_source
            + self.garbled
            + self.unsigned
            + self.bad_signature
            + self.replay
            + self.nav_rejected
    }

    /// Counts what one decode refused, by cause.
    pub fn count_decode(&mut self, outcome: &DecodeOutcome) {
        self.garbled += outcome.garbled as u64;
        for rejection in &outcome.rejected {
            match rejection {
                Rejection::Parse {
                    error: ParserError::UnknownMessage { .. },
                    ..
                } => self.not_ours += 1,
                Rejection::Parse { .. } => self.garbled += 1,
                Rejection::Unsigned { .. } => self.unsigned += 1,
                Rejection::BadSignature { .. } => self.bad_signature += 1,
                Rejection::Replay { .. } | Rejection::StaleStream { .. } => self.replay += 1,
            }
        }
    }
}

impl LinkCounters {
    /// These counters with the state assembler's `counts`.
    pub fn with_states(mut self, counts: &StateCounts) -> Self {
        self.states = counts.states;
        self.duplicate = counts.duplicate;
        self.out_of_order = counts.out_of_order;
        self.nonfinite = counts.nonfinite;
        self.out_of_range = counts.out_of_range;
        self
    }

    /// What was refused that a healthy link never produces: everything but duplicates (which
    /// a lockstep plant sends when an answer was late or lost).
    pub fn suspicious(&self) -> u64 {
        self.rejected() - self.duplicate
    }
}

impl std::fmt::Display for LinkCounters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "datagrams={} states={} duplicate={} out_of_order={} nonfinite={} out_of_range={} \
             wrong_source={} garbled={} not_ours={} unsigned={} bad_signature={} replay={} \
             ignored={} heartbeats={} nav_messages={} nav_rejected={} nav_outliers={} \
             nav_inflations={} nav_reanchors={}",
            self.datagrams,
            self.states,
            self.duplicate,
            self.out_of_order,
            self.nonfinite,
            self.out_of_range,
            self.wrong_source,
            self.garbled,
            self.not_ours,
            self.unsigned,
            self.bad_signature,
            self.replay,
            self.ignored,
            self.heartbeats,
            self.nav_messages,
            self.nav_rejected,
            self.nav_outliers,
            self.nav_inflations,
            self.nav_reanchors
        )
    }
}

/// The fate of one assembled state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Candidate {
    /// A new good state: run the controller on it.
    Accepted(StateSample),
    /// The last good state again (a lockstep plant re-sends it when our answer was lost):
    /// answer with the setpoint already computed for it.
    Duplicate(StateSample),
    Rejected(Reject),
}

/// What the state assembler decided, by fate (merged into the link's with
/// [`LinkCounters::with_states`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StateCounts {
    /// Good states handed to the controller.
    pub states: u64,
    pub duplicate: u64,
    pub out_of_order: u64,
    pub nonfinite: u64,
    pub out_of_range: u64,
}

/// Turns the full states among a plant datagram's verified frames ([`Inbound`]) into checked
/// state samples.
#[derive(Debug, Clone)]
pub struct StateAssembler {
    limits: StateLimits,
    last_time_usec: Option<u64>,
    pending_attitude: Option<ATTITUDE_DATA>,
    pending_position: Option<LOCAL_POSITION_NED_DATA>,
    counts: StateCounts,
}

impl StateAssembler {
    pub fn new(limits: StateLimits) -> Self {
        StateAssembler {
            limits,
            last_time_usec: None,
            pending_attitude: None,
            pending_position: None,
            counts: StateCounts::default(),
        }
    }

    pub fn limits(&self) -> &StateLimits {
        &self.limits
    }

    pub fn counts(&self) -> &StateCounts {
        &self.counts
    }

    /// Time of the last good state.
    pub fn last_time_usec(&self) -> Option<u64> {
        self.last_time_usec
    }

    /// Forgets the order of the stream: after a loss of state the plant may have restarted with
    /// its clock at zero, so the next good state is taken whatever its time.
    pub fn restart(&mut self) {
        self.last_time_usec = None;
        self.pending_attitude = None;
        self.pending_position = None;
    }

    /// A datagram's verified frames: calls `on_candidate` for each state they complete.
    pub fn on_inbound(&mut self, inbound: &Inbound, mut on_candidate: impl FnMut(Candidate)) {
        let has_auv_state = inbound.routes.has(Route::FullState);
        for (_, msg) in &inbound.frames {
            let pending = match msg {
                MavMessage::AUV_STATE(data) => {
                    on_candidate(self.check(sample_from_auv_state(data)));
                    continue;
                }
                MavMessage::ATTITUDE(data) if !has_auv_state => {
                    // A piece older than the one waiting would never be completed.
                    if self
                        .pending_attitude
                        .as_ref()
                        .is_none_or(|pending| pending.time_boot_ms <= data.time_boot_ms)
                    {
                        self.pending_attitude = Some(data.clone());
                    }
                    true
                }
                MavMessage::LOCAL_POSITION_NED(data) if !has_auv_state => {
                    if self
                        .pending_position
                        .as_ref()
                        .is_none_or(|pending| pending.time_boot_ms <= data.time_boot_ms)
                    {
                        self.pending_position = Some(data.clone());
                    }
                    true
                }
                _ => false,
            };
            if let Some(candidate) = pending.then(|| self.try_pair()).flatten() {
                on_candidate(candidate);
            }
        }
    }

    /// ATTITUDE and LOCAL_POSITION_NED of the same `time_boot_ms` make a state.
    fn try_pair(&mut self) -> Option<Candidate> {
        let (attitude_ms, position_ms) = (
            self.pending_attitude.as_ref()?.time_boot_ms,
            self.pending_position.as_ref()?.time_boot_ms,
        );
        if attitude_ms != position_ms {
            // Keep the newer piece; the older one will never be completed.
            if attitude_ms < position_ms {
                self.pending_attitude = None;
            } else {
                self.pending_position = None;
            }
            return None;
        }
        let attitude = self.pending_attitude.take()?;
        let position = self.pending_position.take()?;
        Some(self.check(sample_from_pair(&attitude, &position)))
    }

    /// Checks a candidate state against the limits and the stream order.
    pub fn check(&mut self, sample: StateSample) -> Candidate {
        match self.verdict(&sample) {
            Ok(()) => {
                self.last_time_usec = Some(sample.time_usec);
                self.counts.states += 1;
                Candidate::Accepted(sample)
            }
            Err(Reject::Duplicate { .. }) => {
                self.counts.duplicate += 1;
                Candidate::Duplicate(sample)
            }
            Err(reject) => {
                match reject {
                    Reject::NonFinite { .. } => self.counts.nonfinite += 1,
                    Reject::OutOfRange { .. } => self.counts.out_of_range += 1,
                    Reject::OutOfOrder { .. } => self.counts.out_of_order += 1,
                    // The link refuses these before any state is assembled.
                    Reject::WrongSource(_) => {}
                    Reject::Duplicate { .. } => self.counts.duplicate += 1,
                }
                Candidate::Rejected(reject)
            }
        }
    }

    fn verdict(&self, sample: &StateSample) -> Result<(), Reject> {
        let time_usec = sample.time_usec;
        if !sample.is_finite() {
            return Err(Reject::NonFinite { time_usec });
        }
        let limits = &self.limits;
        let out_of_range = |field: &'static str, value: f64, limit: f64| {
            if value.abs() > limit {
                Err(Reject::OutOfRange {
                    time_usec,
                    field,
                    value,
                    limit,
                })
            } else {
                Ok(())
            }
        };
        out_of_range("x", sample.north_m, limits.max_position_m)?;
        out_of_range("y", sample.east_m, limits.max_position_m)?;
        out_of_range("yaw", sample.yaw_rad, std::f64::consts::TAU)?;
        out_of_range(
            "speed",
            sample.north_velocity_m_s.hypot(sample.east_velocity_m_s),
            limits.max_speed_m_s,
        )?;
        out_of_range("yawspeed", sample.yaw_rate_rad_s, limits.max_yaw_rate_rad_s)?;
        if let Some(last_usec) = self.last_time_usec {
            if time_usec < last_usec {
                return Err(Reject::OutOfOrder {
                    time_usec,
                    last_usec,
                });
            }
            if time_usec == last_usec {
                return Err(Reject::Duplicate { time_usec });
            }
            let jump_s = time_s_from_usec(time_usec - last_usec);
            out_of_range("time step (s)", jump_s, limits.max_time_jump_s)?;
        }
        Ok(())
    }
}

/// AUV_STATE as a state sample (exact: the same doubles and microseconds).
pub fn sample_from_auv_state(data: &AUV_STATE_DATA) -> StateSample {
    StateSample {
        time_usec: data.time_usec,
        north_m: data.x,
        east_m: data.y,
        yaw_rad: data.yaw,
        north_velocity_m_s: data.vx,
        east_velocity_m_s: data.vy,
        yaw_rate_rad_s: data.yawspeed,
    }
}

/// ATTITUDE + LOCAL_POSITION_NED (of the same `time_boot_ms`) as a state sample.
pub fn sample_from_pair(
    attitude: &ATTITUDE_DATA,
    position: &LOCAL_POSITION_NED_DATA,
) -> StateSample {
    StateSample {
        time_usec: u64::from(position.time_boot_ms) * 1000,
        north_m: f64::from(position.x),
        east_m: f64::from(position.y),
        yaw_rad: f64::from(attitude.yaw),
        north_velocity_m_s: f64::from(position.vx),
        east_velocity_m_s: f64::from(position.vy),
        yaw_rate_rad_s: f64::from(attitude.yawspeed),
    }
}

/// The messages a state sample travels in, as the bundled simulator sends them.
pub fn state_messages(sample: &StateSample) -> [MavMessage; 3] {
    let time_boot_ms = (sample.time_usec / 1000) as u32;
    [
        MavMessage::AUV_STATE(AUV_STATE_DATA {
            time_usec: sample.time_usec,
            x: sample.north_m,
            y: sample.east_m,
            yaw: sample.yaw_rad,
            vx: sample.north_velocity_m_s,
            vy: sample.east_velocity_m_s,
            yawspeed: sample.yaw_rate_rad_s,
        }),
        MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms,
            yaw: sample.yaw_rad as f32,
            yawspeed: sample.yaw_rate_rad_s as f32,
            ..Default::default()
        }),
        MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
            time_boot_ms,
            x: sample.north_m as f32,
            y: sample.east_m as f32,
            vx: sample.north_velocity_m_s as f32,
            vy: sample.east_velocity_m_s as f32,
            ..Default::default()
        }),
    ]
}

/// The two messages a setpoint travels in: HIL_ACTUATOR_CONTROLS (the commands the plant
/// applies) and AUV_WRENCH_SETPOINT (for visibility), both stamped with the state time answered.
pub fn setpoint_messages(setpoint: &Setpoint, armed: bool) -> [MavMessage; 2] {
    let mut mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    [
        MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
            time_usec: setpoint.time_usec,
            flags: HilActuatorControlsFlags::empty(),
            controls: setpoint.controls,
            mode,
        }),
        MavMessage::AUV_WRENCH_SETPOINT(AUV_WRENCH_SETPOINT_DATA {
            time_usec: setpoint.time_usec,
            surge_force_n: setpoint.wrench[0] as f32,
            sway_force_n: setpoint.wrench[1] as f32,
            yaw_moment_nm: setpoint.wrench[2] as f32,
            saturated: u8::from(setpoint.saturated),
        }),
    ]
}

/// The reference a control step tracked, as an autopilot reports its target: position,
/// velocity and acceleration on the horizontal plane, heading and yaw rate, stamped with the
/// state time answered (milliseconds, as the message carries it). Depth is not ours to set.
pub fn target_message(time_usec: u64, reference: &Reference) -> MavMessage {
    let unused = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE
        | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE;
    MavMessage::POSITION_TARGET_LOCAL_NED(POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms: (time_usec / 1000) as u32,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        type_mask: unused,
        x: reference.eta[0] as f32,
        y: reference.eta[1] as f32,
        vx: reference.eta_dot[0] as f32,
        vy: reference.eta_dot[1] as f32,
        afx: reference.eta_ddot[0] as f32,
        afy: reference.eta_ddot[1] as f32,
        yaw: reference.eta[2] as f32,
        yaw_rate: reference.eta_dot[2] as f32,
        ..Default::default()
    })
}

/// Encodes what the autopilot sends on the vehicle link.
#[derive(Debug, Clone)]
pub struct LinkEncoder {
    encoder: Encoder,
}

impl Default for LinkEncoder {
    fn default() -> Self {
        Self::new()
    }
}

impl LinkEncoder {
    pub fn new() -> Self {
        LinkEncoder {
            encoder: Encoder::new(AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID),
        }
    }

    /// Sign every frame (the vehicle link's optional signing).
    pub fn set_signing(&mut self, signing: Option<std::sync::Arc<Signing>>) {
        self.encoder.set_signing(signing);
    }

    /// Appends the setpoint's frames to `out`: the tracked reference first (when a control step
    /// ran), so a plant that steps on HIL_ACTUATOR_CONTROLS already holds it, then the two of
    /// [`setpoint_messages`].
    pub fn setpoint(&mut self, setpoint: &Setpoint, armed: bool, out: &mut Vec<u8>) {
        if let Some(reference) = &setpoint.reference {
            self.encoder
                .encode(&target_message(setpoint.time_usec, reference), out);
        }
        for msg in setpoint_messages(setpoint, armed) {
            self.encoder.encode(&msg, out);
        }
    }

    /// Appends any message to `out`.
    pub fn message(&mut self, msg: &MavMessage, out: &mut Vec<u8>) {
        self.encoder.encode(msg, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use auvpilot_dialect::auvpilot::HEARTBEAT_DATA;
    use auvpilot_dialect::codec::decode_datagram;

    fn plant() -> SocketAddr {
        "127.0.0.1:14560".parse().unwrap()
    }

    fn sample(time_usec: u64) -> StateSample {
        StateSample {
            time_usec,
            north_m: 1.5,
            east_m: 100.25,
            yaw_rad: 0.3,
            north_velocity_m_s: 1.0,
            east_velocity_m_s: -0.1,
            yaw_rate_rad_s: 0.01,
        }
    }

    fn datagram(messages: &[MavMessage]) -> Vec<u8> {
        let mut encoder = Encoder::new(1, 200);
        let mut out = Vec::new();
        for msg in messages {
            encoder.encode(msg, &mut out);
        }
        out
    }

    /// The link and the assembler, as the vehicle side holds them.
    struct Rig {
        link: PlantLink,
        assembler: StateAssembler,
    }

    impl Rig {
        fn new() -> Self {
            Rig {
                link: PlantLink::new(plant()),
                assembler: StateAssembler::new(StateLimits::default()),
            }
        }

        fn counters(&self) -> LinkCounters {
            self.link.counters().with_states(self.assembler.counts())
        }
    }

    fn feed(rig: &mut Rig, bytes: &[u8], source: SocketAddr) -> Vec<Candidate> {
        let mut seen = Vec::new();
        match rig.link.handle(bytes, source) {
            Ok(inbound) => rig
                .assembler
                .on_inbound(&inbound, |candidate| seen.push(candidate)),
            Err(reject) => seen.push(Candidate::Rejected(reject)),
        }
        seen
    }

    #[test]
    fn signed_link_takes_only_states_signed_with_its_key() {
        use auvpilot_dialect::signing::SecretKey;
        use std::sync::Arc;
        let signing = |key: u8| Arc::new(Signing::strict(SecretKey::from_bytes([key; 32])));
        let mut rig = Rig::new();
        rig.link.set_signing(Some(signing(1)));
        let signed_datagram = |key: u8, state: &StateSample| {
            let mut encoder = Encoder::new(1, 200).with_signing(signing(key));
            let mut out = Vec::new();
            for msg in state_messages(state) {
                encoder.encode(&msg, &mut out);
            }
            out
        };
        let unsigned = datagram(&state_messages(&sample(1_000)));
        assert!(feed(&mut rig, &unsigned, plant()).is_empty());
        let wrong = signed_datagram(2, &sample(2_000));
        assert!(feed(&mut rig, &wrong, plant()).is_empty());
        // Three frames each, all refused, each counted by its cause (none as garbled).
        let counters = rig.counters();
        assert_eq!((counters.unsigned, counters.bad_signature), (3, 3));
        assert_eq!((counters.garbled, counters.replay), (0, 0));
        let good = signed_datagram(1, &sample(3_000));
        assert_eq!(
            feed(&mut rig, &good, plant()),
            vec![Candidate::Accepted(sample(3_000))]
        );
        // The same datagram again is a replay.
        assert!(feed(&mut rig, &good, plant()).is_empty());
        assert_eq!(rig.counters().replay, 3);
        assert_eq!(rig.counters().rejected(), 9);
    }

    #[test]
    fn auv_state_is_exact_and_preferred_over_the_standard_pair() {
        let mut rig = Rig::new();
        let state = sample(1_234_567);
        let bytes = datagram(&state_messages(&state));
        assert_eq!(
            feed(&mut rig, &bytes, plant()),
            vec![Candidate::Accepted(state)]
        );
        assert_eq!(rig.counters().states, 1);
        assert_eq!(rig.assembler.last_time_usec(), Some(1_234_567));
    }

    #[test]
    fn standard_pair_assembles_across_datagrams_with_f32_rounding() {
        let mut rig = Rig::new();
        let state = sample(2_000_000);
        let [_, attitude, position] = state_messages(&state);
        assert!(feed(&mut rig, &datagram(&[attitude]), plant()).is_empty());
        let seen = feed(&mut rig, &datagram(&[position]), plant());
        let expected = StateSample {
            time_usec: 2_000_000,
            north_m: f64::from(1.5f32),
            east_m: f64::from(100.25f32),
            yaw_rad: f64::from(0.3f32),
            north_velocity_m_s: 1.0,
            east_velocity_m_s: f64::from(-0.1f32),
            yaw_rate_rad_s: f64::from(0.01f32),
        };
        assert_eq!(seen, vec![Candidate::Accepted(expected)]);
    }

    #[test]
    fn pair_with_different_times_keeps_the_newer_piece() {
        let mut rig = Rig::new();
        let [_, old_attitude, _] = state_messages(&sample(1_000_000));
        let [_, new_attitude, new_position] = state_messages(&sample(2_000_000));
        let [_, _, old_position] = state_messages(&sample(1_000_000));
        assert!(feed(&mut rig, &datagram(&[old_attitude]), plant()).is_empty());
        assert!(feed(&mut rig, &datagram(&[new_position]), plant()).is_empty());
        // The old position does not complete the new attitude.
        assert!(feed(&mut rig, &datagram(&[old_position]), plant()).is_empty());
        let seen = feed(&mut rig, &datagram(&[new_attitude]), plant());
        assert!(matches!(seen[..], [Candidate::Accepted(s)] if s.time_usec == 2_000_000));
    }

    #[test]
    fn out_of_order_and_duplicate_are_refused_and_counted() {
        let mut rig = Rig::new();
        assert!(matches!(
            rig.assembler.check(sample(2_000)),
            Candidate::Accepted(_)
        ));
        assert!(matches!(
            rig.assembler.check(sample(2_000)),
            Candidate::Duplicate(_)
        ));
        assert_eq!(
            rig.assembler.check(sample(1_000)),
            Candidate::Rejected(Reject::OutOfOrder {
                time_usec: 1_000,
                last_usec: 2_000
            })
        );
        assert_eq!(
            rig.assembler.last_time_usec(),
            Some(2_000),
            "last good state kept"
        );
        assert!(matches!(
            rig.assembler.check(sample(3_000)),
            Candidate::Accepted(_)
        ));
        let counters = rig.counters();
        assert_eq!(
            (counters.states, counters.duplicate, counters.out_of_order),
            (2, 1, 1)
        );
        // After a restart of the stream (the watchdog tripped), an older time is taken.
        rig.assembler.restart();
        assert!(matches!(
            rig.assembler.check(sample(0)),
            Candidate::Accepted(_)
        ));
    }

    #[test]
    fn non_finite_and_out_of_range_are_refused_and_counted() {
        let mut rig = Rig::new();
        let mut bad = sample(1_000);
        bad.east_m = f64::NAN;
        assert_eq!(
            rig.assembler.check(bad),
            Candidate::Rejected(Reject::NonFinite { time_usec: 1_000 })
        );
        let mut infinite = sample(1_000);
        infinite.yaw_rate_rad_s = f64::INFINITY;
        assert!(matches!(
            rig.assembler.check(infinite),
            Candidate::Rejected(Reject::NonFinite { .. })
        ));
        for (field, edit) in [
            (
                "x",
                (|s: &mut StateSample| s.north_m = 2e5) as fn(&mut StateSample),
            ),
            ("y", |s| s.east_m = -2e5),
            ("yaw", |s| s.yaw_rad = 7.0),
            ("speed", |s| s.north_velocity_m_s = 30.0),
            ("yawspeed", |s| s.yaw_rate_rad_s = -11.0),
        ] {
            let mut state = sample(1_000);
            edit(&mut state);
            match rig.assembler.check(state) {
                Candidate::Rejected(Reject::OutOfRange { field: named, .. }) => {
                    assert_eq!(named, field)
                }
                other => panic!("{field}: expected OutOfRange, got {other:?}"),
            }
        }
        assert!(matches!(
            rig.assembler.check(sample(1_000)),
            Candidate::Accepted(_)
        ));
        // A jump of state time beyond the limit.
        assert!(matches!(
            rig.assembler.check(sample(1_000 + 11_000_000)),
            Candidate::Rejected(Reject::OutOfRange { .. })
        ));
        let counters = rig.counters();
        assert_eq!(
            (counters.nonfinite, counters.out_of_range, counters.states),
            (2, 6, 1)
        );
        assert_eq!(rig.assembler.last_time_usec(), Some(1_000));
    }

    #[test]
    fn nan_in_the_standard_pair_is_refused() {
        let mut rig = Rig::new();
        let mut state = sample(5_000);
        state.north_m = f64::NAN;
        let [_, attitude, position] = state_messages(&state);
        let seen = feed(&mut rig, &datagram(&[attitude, position]), plant());
        assert_eq!(
            seen,
            vec![Candidate::Rejected(Reject::NonFinite { time_usec: 5_000 })]
        );
    }

    #[test]
    fn wrong_source_and_garbage_never_reach_the_state() {
        let mut rig = Rig::new();
        let bytes = datagram(&state_messages(&sample(1_000)));
        let stranger: SocketAddr = "127.0.0.1:9999".parse().unwrap();
        assert_eq!(
            feed(&mut rig, &bytes, stranger),
            vec![Candidate::Rejected(Reject::WrongSource(stranger))]
        );
        // Truncated, bit-flipped and random bytes from the plant's own address.
        let [auv_state, _, _] = state_messages(&sample(1_000));
        let alone = datagram(&[auv_state]);
        assert!(feed(&mut rig, &alone[..alone.len() - 3], plant()).is_empty());
        for bit in [3usize, 20 * 8 + 4, alone.len() * 8 - 1] {
            let mut flipped = alone.clone();
            flipped[bit / 8] ^= 1 << (bit % 8);
            assert!(feed(&mut rig, &flipped, plant()).is_empty(), "bit {bit}");
        }
        assert_eq!(rig.assembler.last_time_usec(), None);
        assert!(feed(&mut rig, &[0xFD, 0x01, 0x02, 0xFE, 0x00], plant()).is_empty());
        assert!(feed(&mut rig, &[], plant()).is_empty());
        let counters = rig.counters();
        assert_eq!(counters.wrong_source, 1);
        assert!(counters.garbled >= 5, "{counters}");
        assert_eq!(counters.datagrams, 7);
        assert_eq!(counters.states, 0);
    }

    #[test]
    fn heartbeats_and_other_messages_are_counted_not_states() {
        let mut rig = Rig::new();
        let bytes = datagram(&[
            MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
            setpoint_messages(&Setpoint::zero(0), false)[1].clone(),
        ]);
        assert!(feed(&mut rig, &bytes, plant()).is_empty());
        assert_eq!(rig.counters().heartbeats, 1);
        assert_eq!(rig.counters().ignored, 1);
    }

    #[test]
    fn a_setpoint_of_a_control_step_reports_its_reference_first() {
        let mut setpoint = Setpoint::zero(42_123_000);
        setpoint.reference = Some(crate::guidance::Reference {
            eta: nalgebra::Vector3::new(100.0, -5.5, 1.25),
            eta_dot: nalgebra::Vector3::new(0.5, -1.0, 0.01),
            eta_ddot: nalgebra::Vector3::new(-0.0025, 0.0, 0.0),
        });
        let mut out = Vec::new();
        LinkEncoder::new().setpoint(&setpoint, true, &mut out);
        let outcome = decode_datagram(&out, None);
        assert!(outcome.is_clean());
        let [(_, MavMessage::POSITION_TARGET_LOCAL_NED(target)), (_, MavMessage::HIL_ACTUATOR_CONTROLS(_)), (_, MavMessage::AUV_WRENCH_SETPOINT(_))] =
            &outcome.frames[..]
        else {
            panic!("unexpected frames {:?}", outcome.frames);
        };
        assert_eq!(target.time_boot_ms, 42_123);
        assert_eq!((target.x, target.y, target.yaw), (100.0, -5.5, 1.25));
        assert_eq!((target.vx, target.vy, target.yaw_rate), (0.5, -1.0, 0.01));
        assert_eq!(target.afx, -0.0025);
        assert_eq!(target.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
        assert!(target
            .type_mask
            .contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE));
        // Without a control step (zero thrust) there is no target to report.
        let mut out = Vec::new();
        LinkEncoder::new().setpoint(&Setpoint::zero(0), false, &mut out);
        assert_eq!(decode_datagram(&out, None).frames.len(), 2);
    }

    #[test]
    fn setpoint_frames_carry_the_exact_f32_commands_and_the_state_time() {
        let mut setpoint = Setpoint::zero(42_000);
        setpoint.controls[0] = 0.123_456_79;
        setpoint.controls[2] = -1.0;
        setpoint.wrench = nalgebra::Vector3::new(10.0, -20.0, 3.5);
        setpoint.saturated = true;
        let mut encoder = LinkEncoder::new();
        let mut out = Vec::new();
        encoder.setpoint(&setpoint, true, &mut out);
        let outcome = decode_datagram(&out, None);
        assert!(outcome.is_clean());
        match &outcome.frames[..] {
            [(_, MavMessage::HIL_ACTUATOR_CONTROLS(controls)), (_, MavMessage::AUV_WRENCH_SETPOINT(wrench))] =>
            {
                assert_eq!(controls.time_usec, 42_000);
                assert_eq!(controls.controls, setpoint.controls);
                assert!(controls
                    .mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED));
                assert_eq!(wrench.time_usec, 42_000);
                assert_eq!(wrench.sway_force_n, -20.0);
                assert_eq!(wrench.saturated, 1);
            }
            other => panic!("unexpected frames {other:?}"),
        }
    }
}
