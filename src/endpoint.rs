//! The simulator endpoint: the plant on the vehicle link, MAVLink 2 over one UDP socket.
//!
//! Each step it sends one datagram holding AUV_STATE (double precision, time in us), ATTITUDE
//! and LOCAL_POSITION_NED (f32, time in ms), stamped with simulation time, and it applies the
//! HIL_ACTUATOR_CONTROLS it receives (per-thruster commands in [-1, 1], exactly the f32 values
//! received, through [`Simulator::step_with_commands`]). AUV_WRENCH_SETPOINT is counted and
//! kept for visibility only. It sends HEARTBEAT at 1 Hz of wall-clock time.
//!
//! Pacing:
//! - lockstep (the default): it advances to `t + dt` only when the setpoint stamped `t` has
//!   arrived. It re-sends the state of `t` when no setpoint came within a short wall-clock retry
//!   interval, so a lost datagram or a restarted autopilot does not deadlock the pair. A setpoint
//!   stamped with any other time is ignored (and counted).
//! - lockstep with `[sensors]` streams ([`SimCore::with_streams`]): it samples the streams at
//!   every step and stops at each control instant, where it sends the messages that have arrived
//!   by then and AUV_LOCKSTEP_TICK (the instant, in us), in one datagram; it advances when the
//!   setpoint stamped with the instant has arrived (re-sent as above).
//! - real time: it advances on the wall clock (`speedup` times faster), from the moment its peer
//!   is known, and holds the last setpoint; it sends the state of every step (with streams: each
//!   message when it arrives, no tick).
//!
//! The peer is the first address that sends a valid MAVLink frame (the autopilot's heartbeat or
//! setpoint). Another address takes over only once the peer has been silent for
//! `peer_timeout`; until then its datagrams are counted and dropped. Garbage, truncated or
//! corrupted frames, and setpoints with non-finite or out-of-range commands are counted and never
//! change the plant.
//!
//! A lost sample (the environment's `sample_loss_rate`) is not sent: the plant steps on with the
//! held setpoint, exactly as the in-process SITL runner does, so the two stay bit-identical.
//!
//! [`SimCore`] is the sans-IO state machine (datagrams and wall-clock instants in, datagrams
//! out); [`run_endpoint`] drives it over a tokio `UdpSocket`.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use auvpilot_dialect::auvpilot::{
    MavAutopilot, MavModeFlag, MavState, MavType, AUV_LOCKSTEP_TICK_DATA, AUV_WRENCH_SETPOINT_DATA,
    HEARTBEAT_DATA, HIL_ACTUATOR_CONTROLS_DATA,
};
use auvpilot_dialect::codec::{decode_datagram, Encoder, MavMessage, Signing};
use tokio::net::UdpSocket;
use tokio::sync::watch;

use auvpilot_core::clock::{MonoTime, SystemClock};
use auvpilot_core::pilot::StateSample;
use auvpilot_core::validation::{self, ValidationError};
use auvpilot_core::vehicle_link::{state_messages, time_usec_from_s, CONTROL_CHANNELS};
use auvpilot_sim::sensors::{SensorStreams, StreamMessage};
use auvpilot_sim::{MeasuredState, Simulator};

use crate::udp_loop::{self, Driver, LoopSocket, Outbox};

/// The plant's MAVLink identity (component MAV_COMP_ID_IMU: where the vehicle state comes from).
pub const PLANT_SYSTEM_ID: u8 = 1;
pub const PLANT_COMPONENT_ID: u8 = 200;

/// A sensor stream's sample as its common.xml message.
pub fn stream_message(message: &StreamMessage) -> MavMessage {
    match *message {
        StreamMessage::Attitude {
            time_boot_ms,
            yaw_rad,
            yaw_rate_rad_s,
        } => MavMessage::ATTITUDE(auvpilot_dialect::auvpilot::ATTITUDE_DATA {
            time_boot_ms,
            yaw: yaw_rad,
            yawspeed: yaw_rate_rad_s,
            ..Default::default()
        }),
        StreamMessage::LocalPosition {
            time_boot_ms,
            north_m,
            east_m,
            north_velocity_m_s,
            east_velocity_m_s,
        } => MavMessage::LOCAL_POSITION_NED(auvpilot_dialect::auvpilot::LOCAL_POSITION_NED_DATA {
            time_boot_ms,
            x: north_m,
            y: east_m,
            vx: north_velocity_m_s,
            vy: east_velocity_m_s,
            ..Default::default()
        }),
        StreamMessage::Odometry {
            time_usec,
            north_m,
            east_m,
            quaternion,
            surge_m_s,
            sway_m_s,
            yaw_rate_rad_s,
        } => {
            // Covariances unknown: NaN in the first element, as common.xml asks.
            let mut unknown = [0.0f32; 21];
            unknown[0] = f32::NAN;
            MavMessage::ODOMETRY(auvpilot_dialect::auvpilot::ODOMETRY_DATA {
                time_usec,
                x: north_m,
                y: east_m,
                q: quaternion,
                vx: surge_m_s,
                vy: sway_m_s,
                yawspeed: yaw_rate_rad_s,
                pose_covariance: unknown,
                velocity_covariance: unknown,
                frame_id: auvpilot_dialect::auvpilot::MavFrame::MAV_FRAME_LOCAL_NED,
                child_frame_id: auvpilot_dialect::auvpilot::MavFrame::MAV_FRAME_BODY_FRD,
                ..Default::default()
            })
        }
    }
}

/// How far ahead of the plant's clock a setpoint may be stamped when the plant sends streams.
const STREAMS_LEAD_ALLOWANCE_USEC: u64 = 1_000_000;

/// How the plant advances.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pacing {
    /// Step `t -> t + dt` when the setpoint for `t` has arrived.
    Lockstep,
    /// Step on the wall clock, `speedup` times faster, holding the last setpoint.
    Realtime { speedup: f64 },
    /// Lockstep paced by the wall clock: step `t -> t + dt` only once the setpoint for `t` has
    /// arrived, and send the state for `t + dt` no earlier than its wall-clock instant
    /// (`speedup` times faster). Lateness slips the wall clock, never the control loop: for a
    /// plant and an autopilot in one process (`sitl --realtime`), where holding a setpoint
    /// over a step the autopilot had no chance to compute measures the scheduler, not the
    /// controller.
    PacedLockstep { speedup: f64 },
}

impl Pacing {
    /// The speed-up over real time, for the paced kinds.
    fn speedup(self) -> Option<f64> {
        match self {
            Pacing::Lockstep => None,
            Pacing::Realtime { speedup } | Pacing::PacedLockstep { speedup } => Some(speedup),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct EndpointConfig {
    pub pacing: Pacing,
    /// Stop after this many steps (`None`: run until shut down).
    pub max_steps: Option<u64>,
    /// Lockstep: re-send the current state when no setpoint came for this long.
    pub retry_interval: Duration,
    pub heartbeat_interval: Duration,
    /// A new address may take the link over once the peer has been silent this long.
    pub peer_timeout: Duration,
    /// Real time: the most wall-clock time caught up at once after a stall; beyond it the
    /// plant's clock is re-based (counted as `stalls`).
    pub max_catch_up: Duration,
}

impl Default for EndpointConfig {
    fn default() -> Self {
        EndpointConfig {
            pacing: Pacing::Lockstep,
            max_steps: None,
            retry_interval: Duration::from_millis(20),
            heartbeat_interval: Duration::from_secs(1),
            peer_timeout: Duration::from_secs(1),
            max_catch_up: Duration::from_millis(250),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EndpointError {
    // The cause is in the message and not also a `source`: `{error:#}` prints the chain, and
    // would print the OS error twice.
    #[error("endpoint: {0}")]
    Invalid(ValidationError),
    #[error("socket: {0}")]
    Io(std::io::Error),
}

impl From<ValidationError> for EndpointError {
    fn from(error: ValidationError) -> Self {
        EndpointError::Invalid(error)
    }
}

impl From<std::io::Error> for EndpointError {
    fn from(error: std::io::Error) -> Self {
        EndpointError::Io(error)
    }
}

/// What the endpoint did with what it received.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EndpointCounters {
    pub datagrams: u64,
    pub steps: u64,
    pub states_sent: u64,
    pub state_resends: u64,
    pub setpoints_applied: u64,
    pub wrench_setpoints: u64,
    /// POSITION_TARGET_LOCAL_NED: the reference the autopilot tracked.
    pub targets: u64,
    pub heartbeats: u64,
    /// Stretches of bytes that are no valid frame, plus CRC-valid frames that do not decode.
    pub garbled: u64,
    pub wrong_source: u64,
    /// Setpoints stamped with a time they cannot answer (lockstep: not the current state's).
    pub stale_setpoints: u64,
    pub nonfinite_setpoints: u64,
    pub out_of_range_setpoints: u64,
    /// Valid frames of messages the plant does not use.
    pub ignored: u64,
    /// Samples lost on purpose (the environment's `sample_loss_rate`).
    pub samples_lost: u64,
    pub peer_changes: u64,
    pub send_errors: u64,
    /// Real time: times the plant fell more than `max_catch_up` behind the wall clock.
    pub stalls: u64,
}

impl EndpointCounters {
    /// Everything refused.
    pub fn rejected(&self) -> u64 {
        self.garbled
            + self.wrong_source
            + self.stale_setpoints
            + self.nonfinite_setpoints
            + self.out_of_range_setpoints
    }
}

impl EndpointCounters {
    /// What was refused that a healthy link never produces (a lockstep re-send can draw one
    /// late answer each, which is stale but harmless).
    pub fn suspicious(&self) -> u64 {
        self.rejected() - self.stale_setpoints.min(self.state_resends)
    }
}

impl std::fmt::Display for EndpointCounters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "datagrams={} steps={} states_sent={} state_resends={} setpoints_applied={} \
             wrench_setpoints={} targets={} heartbeats={} garbled={} wrong_source={} stale_setpoints={} \
             nonfinite_setpoints={} out_of_range_setpoints={} ignored={} samples_lost={} \
             peer_changes={} send_errors={} stalls={}",
            self.datagrams,
            self.steps,
            self.states_sent,
            self.state_resends,
            self.setpoints_applied,
            self.wrench_setpoints,
            self.targets,
            self.heartbeats,
            self.garbled,
            self.wrong_source,
            self.stale_setpoints,
            self.nonfinite_setpoints,
            self.out_of_range_setpoints,
            self.ignored,
            self.samples_lost,
            self.peer_changes,
            self.send_errors,
            self.stalls
        )
    }
}

/// The setpoint the plant holds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeldSetpoint {
    /// The state time it answered.
    pub time_usec: u64,
    pub controls: [f32; CONTROL_CHANNELS],
}

/// Handed to a [`StepObserver`] just before each plant step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepInfo {
    /// Index of the step about to run (the plant is at `index * dt`).
    pub index: u64,
    /// State time of the setpoint applied over this step (`None`: none received yet, zero
    /// commands).
    pub setpoint_time_usec: Option<u64>,
    /// This step's sample was lost (not sent): the held setpoint is applied.
    pub sample_lost: bool,
    /// The last reference the autopilot reported tracking (POSITION_TARGET_LOCAL_NED), if any.
    pub target: Option<ReportedTarget>,
}

/// A reference as POSITION_TARGET_LOCAL_NED reports it: where the autopilot meant the vehicle
/// to be at `time_s` (the state time it answered) and how that point moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReportedTarget {
    pub time_s: f64,
    pub north_m: f64,
    pub east_m: f64,
    pub yaw_rad: f64,
    pub north_velocity_m_s: f64,
    pub east_velocity_m_s: f64,
    pub yaw_rate_rad_s: f64,
}

impl ReportedTarget {
    fn from_message(data: &auvpilot_dialect::auvpilot::POSITION_TARGET_LOCAL_NED_DATA) -> Self {
        ReportedTarget {
            time_s: f64::from(data.time_boot_ms) / 1e3,
            north_m: f64::from(data.x),
            east_m: f64::from(data.y),
            yaw_rad: f64::from(data.yaw),
            north_velocity_m_s: f64::from(data.vx),
            east_velocity_m_s: f64::from(data.vy),
            yaw_rate_rad_s: f64::from(data.yaw_rate),
        }
    }

    /// The target carried forward to `time_s` at its own rates (the plant steps between the
    /// control instants the targets are stamped with): north, east, heading.
    pub fn at(&self, time_s: f64) -> [f64; 3] {
        let ahead_s = time_s - self.time_s;
        [
            self.north_m + self.north_velocity_m_s * ahead_s,
            self.east_m + self.east_velocity_m_s * ahead_s,
            self.yaw_rad + self.yaw_rate_rad_s * ahead_s,
        ]
    }
}

/// Watches the plant step by step (the SITL runner records its report from here).
pub trait StepObserver {
    /// Called with the plant at the start of a step, before it is integrated.
    fn before_step(&mut self, simulator: &Simulator, info: &StepInfo);
}

impl StepObserver for () {
    fn before_step(&mut self, _simulator: &Simulator, _info: &StepInfo) {}
}

/// Two observers, each seeing every step.
impl<A: StepObserver, B: StepObserver> StepObserver for (A, B) {
    fn before_step(&mut self, simulator: &Simulator, info: &StepInfo) {
        self.0.before_step(simulator, info);
        self.1.before_step(simulator, info);
    }
}

/// A borrowed observer.
impl<T: StepObserver> StepObserver for &mut T {
    fn before_step(&mut self, simulator: &Simulator, info: &StepInfo) {
        (**self).before_step(simulator, info);
    }
}

/// An observer that may be absent.
impl<T: StepObserver> StepObserver for Option<T> {
    fn before_step(&mut self, simulator: &Simulator, info: &StepInfo) {
        if let Some(observer) = self {
            observer.before_step(simulator, info);
        }
    }
}

/// The state sample the vehicle link carries for one measurement: the time in whole
/// microseconds, rounded as the link's [`time_usec_from_s`] does. The in-process SITL passes
/// this very struct, so a socket is the only difference between the transports.
#[inline]
pub fn state_sample(measured: &MeasuredState) -> StateSample {
    StateSample {
        time_usec: time_usec_from_s(measured.time_s),
        north_m: measured.north_m,
        east_m: measured.east_m,
        yaw_rad: measured.yaw_rad,
        north_velocity_m_s: measured.north_velocity_m_s,
        east_velocity_m_s: measured.east_velocity_m_s,
        yaw_rate_rad_s: measured.yaw_rate_rad_s,
    }
}

fn plant_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_SUBMARINE,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        // Explicit: the generated default would claim SAFETY_ARMED.
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Where the plant is in its run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// No peer yet: nothing measured, nothing sent.
    WaitingForPeer,
    /// Stepping: on the wall clock (real time), or, in lockstep, between a setpoint and the
    /// next state's send.
    Running,
    /// Lockstep: the current state is out and its setpoint has not arrived.
    AwaitingSetpoint,
    /// Paced lockstep: the next state is measured and waits for its wall-clock instant.
    AwaitingWallClock,
    /// `max_steps` reached, or stopped: no more steps.
    Finished,
}

/// The plant side of the vehicle link as a sans-IO state machine.
#[derive(Debug)]
pub struct SimCore {
    /// MAVLink 2 signing of the vehicle link (both directions), when on.
    signing: Option<std::sync::Arc<Signing>>,
    simulator: Simulator,
    config: EndpointConfig,
    encoder: Encoder,
    channels: usize,
    peer: Option<SocketAddr>,
    peer_heard: Instant,
    /// The encoded state of the current step (lockstep re-sends these bytes).
    state_datagram: Vec<u8>,
    /// Time of the newest measured state.
    state_time_usec: Option<u64>,
    phase: Phase,
    sent_at: Instant,
    held: Option<HeldSetpoint>,
    /// The current step's sample was lost.
    current_lost: bool,
    /// Real time: the wall-clock instant of step `epoch_step`.
    epoch: Option<(Instant, u64)>,
    next_heartbeat: Instant,
    counters: EndpointCounters,
    last_wrench: Option<AUV_WRENCH_SETPOINT_DATA>,
    last_target: Option<ReportedTarget>,
    /// Message streams (`[sensors]`): sent instead of the full state, each message when due.
    streams: Option<SensorStreams>,
    /// Lockstep with streams: a control instant (AUV_LOCKSTEP_TICK) every this many steps.
    steps_per_control: u64,
}

impl SimCore {
    /// Signs what the plant sends and accepts only frames signed with the same key (the
    /// vehicle link's optional signing; refused frames count as garbled).
    pub fn set_signing(&mut self, signing: Option<std::sync::Arc<Signing>>) {
        self.encoder.set_signing(signing.clone());
        self.signing = signing;
    }

    pub fn new(
        simulator: Simulator,
        config: EndpointConfig,
        now: Instant,
    ) -> Result<Self, EndpointError> {
        if let Some(speedup) = config.pacing.speedup() {
            validation::positive("speedup", speedup)?;
        }
        validation::positive("dt_s", simulator.dt_s())?;
        let channels = simulator.allocation.channels.min(CONTROL_CHANNELS);
        let phase = if config.max_steps == Some(simulator.step_index()) {
            Phase::Finished
        } else {
            Phase::WaitingForPeer
        };
        Ok(SimCore {
            simulator,
            config,
            encoder: Encoder::new(PLANT_SYSTEM_ID, PLANT_COMPONENT_ID),
            signing: None,
            channels,
            peer: None,
            peer_heard: now,
            state_datagram: Vec::with_capacity(256),
            state_time_usec: None,
            phase,
            sent_at: now,
            held: None,
            current_lost: false,
            epoch: None,
            next_heartbeat: now,
            counters: EndpointCounters::default(),
            last_wrench: None,
            last_target: None,
            streams: None,
            steps_per_control: 1,
        })
    }

    /// Sends `streams` (ATTITUDE, LOCAL_POSITION_NED on their own schedules, late, noisy)
    /// instead of one full state per step. In lockstep the plant stops at every control instant
    /// (every `steps_per_control` steps): it sends the messages due by then and an
    /// AUV_LOCKSTEP_TICK, and advances when the setpoint stamped with the instant arrives.
    pub fn with_streams(
        mut self,
        streams: SensorStreams,
        steps_per_control: u64,
    ) -> Result<Self, EndpointError> {
        if steps_per_control == 0 {
            return Err(ValidationError::new("steps_per_control", 0, "must be >= 1").into());
        }
        self.streams = Some(streams);
        self.steps_per_control = steps_per_control;
        Ok(self)
    }

    pub fn simulator(&self) -> &Simulator {
        &self.simulator
    }

    pub fn config(&self) -> &EndpointConfig {
        &self.config
    }

    pub fn counters(&self) -> &EndpointCounters {
        &self.counters
    }

    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }

    /// Time of the newest state, in microseconds.
    pub fn state_time_usec(&self) -> Option<u64> {
        self.state_time_usec
    }

    pub fn held(&self) -> Option<&HeldSetpoint> {
        self.held.as_ref()
    }

    /// The last AUV_WRENCH_SETPOINT received from the peer.
    pub fn last_wrench(&self) -> Option<&AUV_WRENCH_SETPOINT_DATA> {
        self.last_wrench.as_ref()
    }

    /// `max_steps` reached (or [`SimCore::stop`]).
    pub fn finished(&self) -> bool {
        self.phase == Phase::Finished
    }

    /// Stops the plant: thrusters to zero, no more steps.
    pub fn stop(&mut self) {
        if let Some(held) = &mut self.held {
            held.controls = [0.0; CONTROL_CHANNELS];
        }
        self.phase = Phase::Finished;
    }

    /// Counts a datagram the socket failed to send.
    pub fn count_send_error(&mut self) {
        self.counters.send_errors += 1;
    }

    /// When [`SimCore::on_timer`] has work next.
    pub fn next_deadline(&self) -> Instant {
        let mut deadline = self.next_heartbeat;
        match self.config.pacing {
            Pacing::Lockstep => {
                if self.phase == Phase::AwaitingSetpoint {
                    deadline = deadline.min(self.sent_at + self.config.retry_interval);
                }
            }
            Pacing::Realtime { speedup } => {
                if let Some(due) = self.wall_instant(self.simulator.step_index() + 1, speedup) {
                    deadline = deadline.min(due);
                }
            }
            Pacing::PacedLockstep { speedup } => match self.phase {
                Phase::AwaitingSetpoint => {
                    deadline = deadline.min(self.sent_at + self.config.retry_interval);
                }
                Phase::AwaitingWallClock => {
                    if let Some(due) = self.wall_instant(self.simulator.step_index(), speedup) {
                        deadline = deadline.min(due);
                    }
                }
                _ => {}
            },
        }
        deadline
    }

    /// Real time: the wall-clock instant of step `step`.
    fn wall_instant(&self, step: u64, speedup: f64) -> Option<Instant> {
        let (epoch, epoch_step) = self.epoch?;
        let offset = step.saturating_sub(epoch_step) as f64 * self.dt_wall_s(speedup);
        Some(epoch + Duration::from_secs_f64(offset))
    }

    fn dt_wall_s(&self, speedup: f64) -> f64 {
        self.simulator.dt_s() / speedup
    }

    /// One datagram received from `source` at `now`.
    pub fn on_datagram(
        &mut self,
        bytes: &[u8],
        source: SocketAddr,
        now: Instant,
        observer: &mut impl StepObserver,
        out: &mut Outbox,
    ) {
        self.counters.datagrams += 1;
        let outcome = decode_datagram(bytes, self.signing.as_deref());
        self.counters.garbled += (outcome.garbled + outcome.rejected.len()) as u64;
        if outcome.frames.is_empty() {
            return;
        }
        match self.peer {
            None => {
                tracing::info!(%source, "peer connected");
                self.peer = Some(source);
                self.peer_heard = now;
            }
            Some(peer) if peer == source => self.peer_heard = now,
            Some(peer) => {
                let silent = now.saturating_duration_since(self.peer_heard);
                if silent <= self.config.peer_timeout {
                    self.counters.wrong_source += 1;
                    return;
                }
                tracing::info!(
                    old = %peer,
                    new = %source,
                    silent_s = silent.as_secs_f64(),
                    "peer silent: switching"
                );
                self.peer = Some(source);
                self.peer_heard = now;
                self.counters.peer_changes += 1;
                if self.phase == Phase::AwaitingSetpoint {
                    self.resend(now, out);
                }
            }
        }
        if self.phase == Phase::WaitingForPeer {
            self.start(now, observer, out);
        }
        for (_, msg) in &outcome.frames {
            match msg {
                MavMessage::HIL_ACTUATOR_CONTROLS(data) => {
                    self.on_setpoint(data, now, observer, out)
                }
                MavMessage::AUV_WRENCH_SETPOINT(data) => {
                    self.counters.wrench_setpoints += 1;
                    self.last_wrench = Some(data.clone());
                }
                MavMessage::POSITION_TARGET_LOCAL_NED(data) => {
                    self.counters.targets += 1;
                    self.last_target = Some(ReportedTarget::from_message(data));
                }
                MavMessage::HEARTBEAT(_) => self.counters.heartbeats += 1,
                _ => self.counters.ignored += 1,
            }
        }
    }

    /// Timers: real-time steps, lockstep re-sends, heartbeats.
    pub fn on_timer(&mut self, now: Instant, observer: &mut impl StepObserver, out: &mut Outbox) {
        if let (Pacing::Realtime { speedup }, Some(_)) = (self.config.pacing, self.epoch) {
            self.run_due_steps(speedup, now, observer, out);
        }
        if let (Pacing::PacedLockstep { speedup }, Phase::AwaitingWallClock) =
            (self.config.pacing, self.phase)
        {
            self.send_when_due(speedup, now, observer, out);
        }
        if self.phase == Phase::AwaitingSetpoint
            && now.saturating_duration_since(self.sent_at) >= self.config.retry_interval
        {
            self.resend(now, out);
        }
        if now >= self.next_heartbeat {
            if let Some(peer) = self.peer {
                let encoder = &mut self.encoder;
                out.push_with(peer, |bytes| {
                    encoder.encode(&plant_heartbeat(), bytes);
                });
            }
            self.next_heartbeat = now + self.config.heartbeat_interval;
        }
    }

    fn start(&mut self, now: Instant, observer: &mut impl StepObserver, out: &mut Outbox) {
        self.phase = Phase::Running;
        self.next_heartbeat = now;
        match self.config.pacing {
            Pacing::Lockstep => self.next_lockstep_state(now, observer, out),
            Pacing::Realtime { .. } => {
                self.epoch = Some((now, self.simulator.step_index()));
                self.measure_and_send(now, out);
            }
            Pacing::PacedLockstep { .. } => {
                self.epoch = Some((now, self.simulator.step_index()));
                self.next_lockstep_state(now, observer, out);
            }
        }
    }

    /// Paced lockstep: the next state goes out at its wall-clock instant, or now if that has
    /// passed; beyond `max_catch_up` behind, the plant's clock is re-based (a stall).
    fn send_when_due(
        &mut self,
        speedup: f64,
        now: Instant,
        observer: &mut impl StepObserver,
        out: &mut Outbox,
    ) {
        let step = self.simulator.step_index();
        let Some(due) = self.wall_instant(step, speedup) else {
            return;
        };
        if self.finished() {
            return;
        }
        if now < due {
            self.phase = Phase::AwaitingWallClock;
            return;
        }
        self.phase = Phase::Running;
        let behind = now.saturating_duration_since(due);
        if behind > self.config.max_catch_up {
            self.counters.stalls += 1;
            tracing::warn!(
                behind_s = behind.as_secs_f64(),
                "plant fell behind the wall clock: re-basing its clock"
            );
            self.epoch = Some((now, step));
        }
        self.next_lockstep_state(now, observer, out);
    }

    fn on_setpoint(
        &mut self,
        data: &HIL_ACTUATOR_CONTROLS_DATA,
        now: Instant,
        observer: &mut impl StepObserver,
        out: &mut Outbox,
    ) {
        if self.finished() {
            return;
        }
        let commands = &data.controls[..self.channels];
        if commands.iter().any(|c| !c.is_finite()) {
            self.counters.nonfinite_setpoints += 1;
            return;
        }
        if commands.iter().any(|c| c.abs() > 1.0) {
            self.counters.out_of_range_setpoints += 1;
            return;
        }
        let setpoint = HeldSetpoint {
            time_usec: data.time_usec,
            controls: data.controls,
        };
        match self.config.pacing {
            pacing @ (Pacing::Lockstep | Pacing::PacedLockstep { .. }) => {
                if self.phase != Phase::AwaitingSetpoint
                    || self.state_time_usec != Some(data.time_usec)
                {
                    self.counters.stale_setpoints += 1;
                    return;
                }
                self.held = Some(setpoint);
                self.counters.setpoints_applied += 1;
                self.phase = Phase::Running;
                self.advance(observer);
                match pacing {
                    // Paced: the next state waits for its wall-clock instant.
                    Pacing::PacedLockstep { speedup } => {
                        self.send_when_due(speedup, now, observer, out)
                    }
                    _ => self.next_lockstep_state(now, observer, out),
                }
            }
            Pacing::Realtime { .. } => {
                let mut newest = self.state_time_usec.unwrap_or(0);
                if self.streams.is_some() {
                    // The autopilot places its control instants on our clock from arrival
                    // times and its latency estimate: allow it to run a little ahead.
                    newest = newest.saturating_add(STREAMS_LEAD_ALLOWANCE_USEC);
                }
                let older_than_held = self
                    .held
                    .is_some_and(|held| data.time_usec < held.time_usec);
                if data.time_usec > newest || older_than_held {
                    self.counters.stale_setpoints += 1;
                    return;
                }
                self.held = Some(setpoint);
                self.counters.setpoints_applied += 1;
            }
        }
    }

    /// Integrates one step with the held setpoint.
    fn advance(&mut self, observer: &mut impl StepObserver) {
        let info = StepInfo {
            index: self.simulator.step_index(),
            setpoint_time_usec: self.held.map(|held| held.time_usec),
            sample_lost: self.current_lost,
            target: self.last_target,
        };
        observer.before_step(&self.simulator, &info);
        let controls = self
            .held
            .map_or([0.0; CONTROL_CHANNELS], |held| held.controls);
        self.simulator
            .step_with_commands(&controls[..self.channels]);
        self.counters.steps += 1;
        if self.config.max_steps == Some(self.simulator.step_index()) {
            self.phase = Phase::Finished;
        }
    }

    /// Measures the current step; returns `true` when the sample is lost (and so not sent).
    fn measure(&mut self) -> bool {
        let measured = self.simulator.measure();
        // Drawn for every step, as the in-process runner does, so the random streams agree.
        let lost = self.simulator.environment.sample_lost();
        // The first sample always goes through: there is nothing to hold yet.
        self.current_lost = lost && self.held.is_some();
        let sample = state_sample(&measured);
        self.state_time_usec = Some(sample.time_usec);
        if self.current_lost {
            self.counters.samples_lost += 1;
        } else {
            self.state_datagram.clear();
            for msg in state_messages(&sample) {
                self.encoder.encode(&msg, &mut self.state_datagram);
            }
        }
        self.current_lost
    }

    /// Lockstep: measures (stepping on over lost samples) and sends the next state.
    fn next_lockstep_state(
        &mut self,
        now: Instant,
        observer: &mut impl StepObserver,
        out: &mut Outbox,
    ) {
        if self.streams.is_some() {
            self.next_lockstep_instant(now, observer, out);
            return;
        }
        while !self.finished() {
            if self.measure() {
                self.advance(observer);
                continue;
            }
            self.phase = Phase::AwaitingSetpoint;
            self.send_state(now, out);
            return;
        }
    }

    /// Lockstep with streams: steps on (sampling the streams at every step, as they fall due)
    /// to the next control instant, then sends what has arrived by then and the tick.
    fn next_lockstep_instant(
        &mut self,
        now: Instant,
        observer: &mut impl StepObserver,
        out: &mut Outbox,
    ) {
        while !self.finished() {
            self.sample_streams();
            if self
                .simulator
                .step_index()
                .is_multiple_of(self.steps_per_control)
            {
                self.encode_instant();
                self.phase = Phase::AwaitingSetpoint;
                self.send_state(now, out);
                return;
            }
            self.advance(observer);
        }
    }

    /// Samples the streams due at the plant's time.
    fn sample_streams(&mut self) {
        let Some(streams) = self.streams.as_mut() else {
            return;
        };
        let time_s = self.simulator.time_s();
        if time_s + 1e-9 >= streams.next_sample_s() {
            let truth = self.simulator.measure();
            streams.sample(time_s, &truth);
        }
    }

    /// The control instant's datagram: the messages arrived by now, then AUV_LOCKSTEP_TICK.
    fn encode_instant(&mut self) {
        let Some(streams) = self.streams.as_mut() else {
            return;
        };
        let time_s = self.simulator.time_s();
        let time_usec = time_usec_from_s(time_s);
        self.state_time_usec = Some(time_usec);
        self.state_datagram.clear();
        let (encoder, datagram) = (&mut self.encoder, &mut self.state_datagram);
        streams.deliver_due(time_s, |message| {
            encoder.encode(&stream_message(message), datagram);
        });
        let tick = AUV_LOCKSTEP_TICK_DATA { time_usec };
        encoder.encode(&MavMessage::AUV_LOCKSTEP_TICK(tick), datagram);
    }

    fn measure_and_send(&mut self, now: Instant, out: &mut Outbox) {
        if self.streams.is_some() {
            self.send_streams(out);
            return;
        }
        if !self.measure() {
            self.send_state(now, out);
        }
    }

    /// Samples the streams due now and sends whatever has arrived by now, in one datagram.
    fn send_streams(&mut self, out: &mut Outbox) {
        let Some(streams) = self.streams.as_mut() else {
            return;
        };
        let time_s = self.simulator.time_s();
        self.state_time_usec = Some(time_usec_from_s(time_s));
        if time_s + 1e-9 >= streams.next_sample_s() {
            let truth = self.simulator.measure();
            streams.sample(time_s, &truth);
        }
        let encoder = &mut self.encoder;
        let mut datagram = Vec::new();
        streams.deliver_due(time_s, |message| {
            encoder.encode(&stream_message(message), &mut datagram);
        });
        if let (false, Some(peer)) = (datagram.is_empty(), self.peer) {
            out.push_with(peer, |bytes| bytes.extend_from_slice(&datagram));
            self.counters.states_sent += 1;
        }
    }

    fn send_state(&mut self, now: Instant, out: &mut Outbox) {
        self.sent_at = now;
        if let Some(peer) = self.peer {
            let state = &self.state_datagram;
            out.push_with(peer, |bytes| bytes.extend_from_slice(state));
            self.counters.states_sent += 1;
        }
    }

    fn resend(&mut self, now: Instant, out: &mut Outbox) {
        self.counters.state_resends += 1;
        self.send_state(now, out);
    }

    fn run_due_steps(
        &mut self,
        speedup: f64,
        now: Instant,
        observer: &mut impl StepObserver,
        out: &mut Outbox,
    ) {
        let Some((epoch, epoch_step)) = self.epoch else {
            return;
        };
        let dt_wall_s = self.dt_wall_s(speedup);
        let elapsed_s = now.saturating_duration_since(epoch).as_secs_f64();
        let mut due = epoch_step + (elapsed_s / dt_wall_s).floor() as u64;
        let behind_s = due.saturating_sub(self.simulator.step_index()) as f64 * dt_wall_s;
        if behind_s > self.config.max_catch_up.as_secs_f64() {
            self.counters.stalls += 1;
            tracing::warn!(
                behind_s,
                "plant fell behind the wall clock: re-basing its clock"
            );
            self.epoch = Some((now, self.simulator.step_index()));
            due = self.simulator.step_index();
        }
        while self.simulator.step_index() < due && !self.finished() {
            self.advance(observer);
            if !self.finished() {
                self.measure_and_send(now, out);
            }
        }
    }
}

/// Drives `core` over `socket` (on [`udp_loop::run`], in the span `sim`) until it finishes
/// (`max_steps`) or `shutdown` turns true (or its sender is dropped); then the plant stops
/// ([`SimCore::stop`]). Never fails on what it receives; failed sends are counted.
pub async fn run_endpoint<O: StepObserver>(
    socket: &UdpSocket,
    core: &mut SimCore,
    observer: &mut O,
    shutdown: &mut watch::Receiver<bool>,
) {
    let span = match socket.local_addr() {
        Ok(local) => tracing::info_span!("sim", %local),
        Err(_) => tracing::info_span!("sim"),
    };
    let clock = SystemClock::new();
    let mut driver = EndpointDriver {
        core,
        observer,
        clock,
        stats: StatsLog::new(Instant::now()),
    };
    let sockets = [LoopSocket::waiting(socket)];
    udp_loop::run(span, &sockets, &mut driver, &clock, shutdown).await;
}

/// [`SimCore`] as a loop driver: the loop's clock read as `Instant`s, the refusals logged.
struct EndpointDriver<'a, O> {
    core: &'a mut SimCore,
    observer: &'a mut O,
    clock: SystemClock,
    stats: StatsLog,
}

impl<O: StepObserver> Driver for EndpointDriver<'_, O> {
    fn on_datagram(
        &mut self,
        _socket: usize,
        bytes: &[u8],
        from: SocketAddr,
        now: MonoTime,
        out: &mut Outbox,
    ) {
        let now = self.clock.instant(now);
        self.core.on_datagram(bytes, from, now, self.observer, out);
    }

    fn on_timer(&mut self, now: MonoTime, out: &mut Outbox) {
        let now = self.clock.instant(now);
        self.core.on_timer(now, self.observer, out);
        self.stats.maybe_log(now, self.core.counters());
    }

    fn next_deadline(&self) -> MonoTime {
        self.clock.time_of(self.core.next_deadline())
    }

    fn finished(&self) -> bool {
        self.core.finished()
    }

    fn on_shutdown(&mut self, _now: MonoTime, _out: &mut Outbox) {
        self.core.stop();
    }

    fn on_send_error(&mut self, _socket: usize, _to: SocketAddr, _error: &std::io::Error) {
        self.core.count_send_error();
    }
}

/// Logs the counters when anything was refused since the last line, at most once a second.
struct StatsLog {
    next: Instant,
    rejected: u64,
}

impl StatsLog {
    fn new(now: Instant) -> Self {
        StatsLog {
            next: now,
            rejected: 0,
        }
    }

    fn maybe_log(&mut self, now: Instant, counters: &EndpointCounters) {
        if now < self.next || counters.suspicious() == self.rejected {
            return;
        }
        self.rejected = counters.suspicious();
        self.next = now + Duration::from_secs(1);
        tracing::warn!("sim stats: {counters}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use auvpilot_sim::{EnvironmentConfig, PlantState, VehicleSpec};
    use nalgebra::Vector3;

    fn simulator(loss: f64) -> Simulator {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("sim/vehicles/paper_auv.toml");
        let vehicle = VehicleSpec::from_file(&path).unwrap();
        let mut environment = EnvironmentConfig::default();
        environment.noise.sample_loss_rate = loss;
        let initial = PlantState {
            eta_ned: Vector3::new(0.0, 110.0, 0.0),
            nu_body: Vector3::zeros(),
        };
        Simulator::new(&vehicle, environment, initial, 0.001).unwrap()
    }

    fn peer() -> SocketAddr {
        "127.0.0.1:40000".parse().unwrap()
    }

    fn frames(messages: &[MavMessage]) -> Vec<u8> {
        let mut encoder = Encoder::new(1, 1);
        let mut out = Vec::new();
        for msg in messages {
            encoder.encode(msg, &mut out);
        }
        out
    }

    fn setpoint(time_usec: u64, surge: f32) -> MavMessage {
        let mut controls = [0.0; CONTROL_CHANNELS];
        controls[0] = surge;
        MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
            time_usec,
            controls,
            ..Default::default()
        })
    }

    fn sent_states(out: &Outbox) -> Vec<(SocketAddr, u64)> {
        out.iter()
            .flat_map(|(_, to, bytes)| {
                decode_datagram(bytes, None).frames.into_iter().filter_map(
                    move |(_, msg)| match msg {
                        MavMessage::AUV_STATE(state) => Some((to, state.time_usec)),
                        _ => None,
                    },
                )
            })
            .collect()
    }

    #[test]
    fn lockstep_advances_only_on_the_setpoint_for_the_current_state() {
        let now = Instant::now();
        let mut core = SimCore::new(simulator(0.0), EndpointConfig::default(), now).unwrap();
        let mut out = Outbox::default();
        let heartbeat = frames(&[plant_heartbeat()]);
        core.on_datagram(&heartbeat, peer(), now, &mut (), &mut out);
        assert_eq!(sent_states(&out), vec![(peer(), 0)]);
        out.clear();

        // Junk, wrong times, NaN and out-of-range commands: no step.
        let junk: Vec<Vec<u8>> = vec![
            vec![0xFD, 0xFF, 0x00],
            frames(&[setpoint(1000, 0.5)]),
            frames(&[setpoint(0, f32::NAN)]),
            frames(&[setpoint(0, 1.5)]),
            frames(&[setpoint(0, 0.5)])[..20].to_vec(),
        ];
        for bytes in &junk {
            core.on_datagram(bytes, peer(), now, &mut (), &mut out);
        }
        let stranger: SocketAddr = "127.0.0.1:40001".parse().unwrap();
        core.on_datagram(
            &frames(&[setpoint(0, 0.5)]),
            stranger,
            now,
            &mut (),
            &mut out,
        );
        assert!(out.is_empty());
        assert_eq!(core.simulator().step_index(), 0);
        let counters = *core.counters();
        assert_eq!(counters.stale_setpoints, 1);
        assert_eq!(counters.nonfinite_setpoints, 1);
        assert_eq!(counters.out_of_range_setpoints, 1);
        assert_eq!(counters.wrong_source, 1);
        assert!(counters.garbled >= 2, "{counters}");

        core.on_datagram(&frames(&[setpoint(0, 0.5)]), peer(), now, &mut (), &mut out);
        assert_eq!(core.simulator().step_index(), 1);
        assert_eq!(sent_states(&out), vec![(peer(), 1000)]);
        assert_eq!(core.held().unwrap().controls[0], 0.5);
    }

    #[test]
    fn lockstep_resends_the_state_when_no_setpoint_comes() {
        let now = Instant::now();
        let config = EndpointConfig::default();
        let retry = config.retry_interval;
        let mut core = SimCore::new(simulator(0.0), config, now).unwrap();
        let mut out = Outbox::default();
        core.on_datagram(
            &frames(&[plant_heartbeat()]),
            peer(),
            now,
            &mut (),
            &mut out,
        );
        out.clear();
        core.on_timer(now + retry / 2, &mut (), &mut out);
        assert!(sent_states(&out).is_empty());
        let later = now + retry;
        assert!(core.next_deadline() <= later);
        core.on_timer(later, &mut (), &mut out);
        assert_eq!(sent_states(&out), vec![(peer(), 0)]);
        assert_eq!(core.counters().state_resends, 1);
        assert_eq!(core.simulator().step_index(), 0);
    }

    #[test]
    fn a_silent_peer_is_replaced_and_gets_the_current_state() {
        let now = Instant::now();
        let config = EndpointConfig::default();
        let peer_timeout = config.peer_timeout;
        let mut core = SimCore::new(simulator(0.0), config, now).unwrap();
        let mut out = Outbox::default();
        core.on_datagram(
            &frames(&[plant_heartbeat()]),
            peer(),
            now,
            &mut (),
            &mut out,
        );
        out.clear();
        let newcomer: SocketAddr = "127.0.0.1:40002".parse().unwrap();
        let heartbeat = frames(&[plant_heartbeat()]);
        core.on_datagram(&heartbeat, newcomer, now, &mut (), &mut out);
        assert_eq!(core.peer(), Some(peer()));
        let later = now + peer_timeout + Duration::from_millis(1);
        core.on_datagram(&heartbeat, newcomer, later, &mut (), &mut out);
        assert_eq!(core.peer(), Some(newcomer));
        assert_eq!(sent_states(&out), vec![(newcomer, 0)]);
    }

    #[test]
    fn lost_samples_are_not_sent_and_the_held_setpoint_is_applied() {
        struct Log(Vec<StepInfo>);
        impl StepObserver for Log {
            fn before_step(&mut self, _simulator: &Simulator, info: &StepInfo) {
                self.0.push(*info);
            }
        }
        let now = Instant::now();
        let mut core = SimCore::new(simulator(0.5), EndpointConfig::default(), now).unwrap();
        let mut log = Log(Vec::new());
        let mut out = Outbox::default();
        core.on_datagram(
            &frames(&[plant_heartbeat()]),
            peer(),
            now,
            &mut log,
            &mut out,
        );
        for _ in 0..50 {
            let time = core.state_time_usec().unwrap();
            out.clear();
            core.on_datagram(
                &frames(&[setpoint(time, 0.25)]),
                peer(),
                now,
                &mut log,
                &mut out,
            );
            assert_eq!(sent_states(&out).len(), 1);
        }
        let lost = log.0.iter().filter(|info| info.sample_lost).count() as u64;
        assert!(lost > 10, "{lost}");
        assert_eq!(lost, core.counters().samples_lost);
        assert_eq!(core.counters().setpoints_applied, 50);
        assert_eq!(core.simulator().step_index(), 50 + lost);
        for info in &log.0 {
            if info.sample_lost {
                assert!(info.setpoint_time_usec.unwrap() < info.index * 1000);
            } else {
                assert_eq!(info.setpoint_time_usec, Some(info.index * 1000));
            }
        }
    }

    #[test]
    fn realtime_steps_on_the_wall_clock_and_holds_the_setpoint() {
        let now = Instant::now();
        let config = EndpointConfig {
            pacing: Pacing::Realtime { speedup: 10.0 },
            ..EndpointConfig::default()
        };
        let mut core = SimCore::new(simulator(0.0), config, now).unwrap();
        let mut out = Outbox::default();
        core.on_timer(now + Duration::from_millis(5), &mut (), &mut out);
        assert_eq!(core.simulator().step_index(), 0, "waits for its peer");
        core.on_datagram(
            &frames(&[plant_heartbeat()]),
            peer(),
            now,
            &mut (),
            &mut out,
        );
        core.on_datagram(&frames(&[setpoint(0, 0.5)]), peer(), now, &mut (), &mut out);
        out.clear();
        // 2 ms of wall clock at 10x is 20 steps of 1 ms.
        core.on_timer(now + Duration::from_millis(2), &mut (), &mut out);
        assert_eq!(core.simulator().step_index(), 20);
        assert_eq!(sent_states(&out).len(), 20);
        assert_eq!(core.held().unwrap().controls[0], 0.5);
        // A setpoint from the future, or older than the held one, is stale.
        core.on_datagram(
            &frames(&[setpoint(99_000, 0.1)]),
            peer(),
            now,
            &mut (),
            &mut out,
        );
        core.on_datagram(
            &frames(&[setpoint(5_000, 0.2)]),
            peer(),
            now,
            &mut (),
            &mut out,
        );
        core.on_datagram(
            &frames(&[setpoint(4_000, 0.3)]),
            peer(),
            now,
            &mut (),
            &mut out,
        );
        assert_eq!(core.held().unwrap().controls[0], 0.2);
        assert_eq!(core.counters().stale_setpoints, 2);
        // A long stall re-bases the clock instead of catching up all at once.
        core.on_timer(now + Duration::from_secs(10), &mut (), &mut out);
        assert_eq!(core.counters().stalls, 1);
        assert!(core.simulator().step_index() < 30);
    }

    #[test]
    fn paced_lockstep_waits_for_each_setpoint_and_for_the_wall_clock() {
        let now = Instant::now();
        let config = EndpointConfig {
            pacing: Pacing::PacedLockstep { speedup: 10.0 },
            ..EndpointConfig::default()
        };
        let retry = config.retry_interval;
        let mut core = SimCore::new(simulator(0.0), config, now).unwrap();
        let mut out = Outbox::default();
        let at = |micros: u64| now + Duration::from_micros(micros);
        core.on_datagram(
            &frames(&[plant_heartbeat()]),
            peer(),
            now,
            &mut (),
            &mut out,
        );
        assert_eq!(sent_states(&out), vec![(peer(), 0)]);
        out.clear();
        // However late the wall clock, no step without the setpoint for the current state:
        // the state is sent again instead.
        core.on_timer(now + retry * 2, &mut (), &mut out);
        assert_eq!(core.simulator().step_index(), 0);
        assert_eq!(sent_states(&out), vec![(peer(), 0)]);
        out.clear();
        // Answered early: step 1's state waits for its instant (1 ms / 10 after the start).
        core.on_datagram(
            &frames(&[setpoint(0, 0.5)]),
            peer(),
            at(10),
            &mut (),
            &mut out,
        );
        assert_eq!(core.simulator().step_index(), 1);
        assert!(sent_states(&out).is_empty());
        let due = core.next_deadline();
        assert!(due > at(99) && due <= at(101), "{:?}", due - now);
        core.on_timer(at(50), &mut (), &mut out);
        assert!(sent_states(&out).is_empty());
        core.on_timer(due, &mut (), &mut out);
        assert_eq!(sent_states(&out), vec![(peer(), 1000)]);
        out.clear();
        // Answered late: the next state goes out at once, the plant a little behind.
        core.on_datagram(
            &frames(&[setpoint(1000, 0.4)]),
            peer(),
            at(1000),
            &mut (),
            &mut out,
        );
        assert_eq!(sent_states(&out), vec![(peer(), 2000)]);
        assert_eq!(core.held().unwrap().controls[0], 0.4);
        out.clear();
        // A setpoint for another state is stale and steps nothing.
        core.on_datagram(
            &frames(&[setpoint(1000, 0.3)]),
            peer(),
            at(1100),
            &mut (),
            &mut out,
        );
        assert_eq!(core.counters().stale_setpoints, 1);
        assert_eq!(core.simulator().step_index(), 2);
        // Far behind (a stalled process): the clock is re-based, no catching up at once.
        let late = now + Duration::from_secs(10);
        core.on_datagram(
            &frames(&[setpoint(2000, 0.2)]),
            peer(),
            late,
            &mut (),
            &mut out,
        );
        assert_eq!(core.counters().stalls, 1);
        assert_eq!(sent_states(&out), vec![(peer(), 3000)]);
        out.clear();
        core.on_datagram(
            &frames(&[setpoint(3000, 0.2)]),
            peer(),
            late,
            &mut (),
            &mut out,
        );
        assert!(
            sent_states(&out).is_empty(),
            "step 4 is due 0.1 ms after the re-base"
        );
        assert_eq!(core.counters().setpoints_applied, 4);
    }

    #[test]
    fn max_steps_finishes_the_run() {
        let now = Instant::now();
        let config = EndpointConfig {
            max_steps: Some(3),
            ..EndpointConfig::default()
        };
        let mut core = SimCore::new(simulator(0.0), config, now).unwrap();
        let mut out = Outbox::default();
        core.on_datagram(
            &frames(&[plant_heartbeat()]),
            peer(),
            now,
            &mut (),
            &mut out,
        );
        for _ in 0..5 {
            if let Some(time) = core.state_time_usec() {
                core.on_datagram(
                    &frames(&[setpoint(time, 0.0)]),
                    peer(),
                    now,
                    &mut (),
                    &mut out,
                );
            }
        }
        assert!(core.finished());
        assert_eq!(core.simulator().step_index(), 3);
    }
}
