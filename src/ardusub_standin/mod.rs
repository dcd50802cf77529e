//! A stand-in for ArduSub on a BlueROV2, for tests: the bundled plant behind ArduSub's
//! MAVLink personality (`auvpilot sim --personality ardusub`). It lives in the endpoint layer
//! (the plant crate knows nothing of it), in a module of its own apart from the service's
//! `ardusub` module: it is the independent oracle the service's ArduSub link is tested against.
//!
//! What it takes from ArduSub, file by file:
//! - `GCS_MAVLink_Sub.cpp`: HEARTBEAT as MAV_TYPE_SUBMARINE / MAV_AUTOPILOT_ARDUPILOTMEGA,
//!   base_mode STABILIZE | MANUAL_INPUT | CUSTOM_MODE (plus GUIDED in AUTO, GUIDED, CIRCLE,
//!   POSHOLD, and SAFETY_ARMED when armed), custom_mode the mode number, system_status CRITICAL during a
//!   failsafe, ACTIVE armed, STANDBY otherwise; MANUAL_CONTROL taken only from SYSID_MYGCS and
//!   only when targeted at SYSID_THISMAV, and then it refreshes the pilot-input timer;
//! - `joystick.cpp`, `mode_manual.cpp`, `AP_Motors6DOF.cpp`: the joystick gain, the RC
//!   normalisation and the Vectored frame's mixing ([`pilot_path`], its own reading of the
//!   source: it shares no code with the service's inverse in `src/ardusub/mixing.rs`, so an
//!   error there flies wrong instead of cancelling out); thrust flows armed in MANUAL and in
//!   ALT_HOLD (`mode_althold.cpp` passes forward and lateral through but takes yaw as a rate
//!   demand and holds depth: [`depth`]); the other modes run controllers the stand-in does not
//!   model, and it applies no thrust there;
//! - `failsafe.cpp`, `failsafe_pilot_input_check`: no pilot input for FS_PILOT_TIMEOUT (3 s) ->
//!   "Lost manual control", neutral controls, disarm; once per loss, whether armed or not
//!   (compiled out of SITL, there on hardware);
//! - `failsafe.cpp`, `failsafe_gcs_check` (run at about 3 Hz from the scheduler table of
//!   `Sub.cpp`): once a GCS was heard, no HEARTBEAT from SYSID_MYGCS for FS_GCS_TIMEOUT_MS
//!   (2.5 s) -> "MYGCS: 255, heartbeat lost", and armed: neutral controls and disarm
//!   (FS_GCS_ENABLE's disarm, what ArduSub 4.5.0 SITL did at its defaults); every
//!   MANUAL_CONTROL from SYSID_MYGCS counts as a GCS heartbeat (`GCS_MAVLink_Sub.cpp`,
//!   `handle_message` MANUAL_CONTROL: `failsafe.last_heartbeat_ms`);
//! - `RC_Channel.cpp`, `RC_Channel::has_override` with RC_OVERRIDE_TIME (3 s): the last
//!   MANUAL_CONTROL, an RC override, holds for 3 s after the input stops, then the channels
//!   fall back to neutral (no RC receiver);
//! - [`unasked`]: the other messages ArduSub sends with no stream asked for, at its rates;
//! - `GCS_Common.cpp`: COMMAND_ACK for COMPONENT_ARM_DISARM, DO_SET_MODE (and SET_MODE),
//!   SET_MESSAGE_INTERVAL; REQUEST_DATA_STREAM unanswered; STATUSTEXT for refusals;
//! - `Parameters.cpp` stream defaults: ATTITUDE 10 Hz (EXTRA1), LOCAL_POSITION_NED 3 Hz
//!   (POSITION), each on its own schedule and stamp (`time_boot_ms`), or the requested rates.
//!
//! The plant runs in real time (`speedup` times faster) from the first datagram; the motor
//! outputs (MOT_THST_EXPO 0, no slew) become thrust as ArduSub's SITL submarine makes it, out
//! |out| with nothing within 25 us of 1500 ([`depth::sitl_thrust`]), applied through the
//! vehicle file's thrusters, their lag and dead band included. Depth, which the 3-DOF plant
//! lacks, is the stand-in's own heave with buoyancy, flown by MANUAL's throttle or ALT_HOLD's
//! depth hold ([`depth`]); in ALT_HOLD the yaw stick is a rate demand to a heading hold. Options make it misbehave for
//! the tests: refuse to arm or to enter a mode, lose the pilot input or the streams after a
//! while, refuse SET_MESSAGE_INTERVAL.

// REQUEST_DATA_STREAM (and SET_MODE) are superseded in common.xml, but ArduSub serves them.
#![allow(deprecated)]

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use crate::endpoint::{stream_message, StepInfo, StepObserver};
use crate::udp_loop::{self, Driver, LoopSocket, Outbox};
use auvpilot_core::clock::{MonoTime, SystemClock};
use auvpilot_core::validation;
use auvpilot_dialect::auvpilot::{
    MavAutopilot, MavCmd, MavDataStream, MavModeFlag, MavResult, MavSeverity, MavState, MavType,
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, MANUAL_CONTROL_DATA, STATUSTEXT_DATA,
};
use auvpilot_dialect::codec::{decode_datagram, Encoder, MavHeader, MavMessage};
use auvpilot_sim::sensors::{SensorStreams, SensorsConfig, StreamConfig, StreamKind};
use auvpilot_sim::Simulator;

pub mod depth;
pub mod pilot_path;
pub mod unasked;

use depth::{DepthHold, HeadingHold, Heave};
pub use pilot_path::FlightMode;
use pilot_path::{ManualDemand, PilotPath, RcOverride};

/// ArduSub's default stream rates (SR*_EXTRA1 and SR*_POSITION).
pub const DEFAULT_ATTITUDE_HZ: f64 = 10.0;
pub const DEFAULT_LOCAL_POSITION_HZ: f64 = 3.0;

/// How the stand-in behaves.
#[derive(Debug, Clone, PartialEq)]
pub struct StandInConfig {
    pub system_id: u8,
    pub component_id: u8,
    /// SYSID_MYGCS.
    pub gcs_system_id: u8,
    /// The mode at boot.
    pub mode: FlightMode,
    /// JS_GAIN_DEFAULT.
    pub joystick_gain: f64,
    /// FS_PILOT_TIMEOUT, seconds.
    pub pilot_timeout_s: f64,
    /// FS_GCS_TIMEOUT_MS, seconds.
    pub gcs_timeout_s: f64,
    /// RC_OVERRIDE_TIME, seconds.
    pub rc_override_s: f64,
    pub speedup: f64,
    /// Refuse to arm, with this PreArm reason.
    pub refuse_arm: Option<String>,
    /// Modes it refuses to enter.
    pub refuse_modes: Vec<FlightMode>,
    /// Answer SET_MESSAGE_INTERVAL with UNSUPPORTED (REQUEST_DATA_STREAM still works).
    pub refuse_message_interval: bool,
    /// Drop all MANUAL_CONTROL from this simulation time on (a pilot link that fails).
    pub pilot_input_lost_at_s: Option<f64>,
    /// Stop ATTITUDE and LOCAL_POSITION_NED from this simulation time on.
    pub streams_stop_at_s: Option<f64>,
    /// The most wall-clock time caught up at once after a stall.
    pub max_catch_up: Duration,
    /// Where the heave starts (m, down).
    pub initial_depth_m: f64,
}

impl Default for StandInConfig {
    fn default() -> Self {
        StandInConfig {
            system_id: 1,
            component_id: 1,
            gcs_system_id: 255,
            mode: FlightMode::Manual,
            joystick_gain: 0.5,
            pilot_timeout_s: 3.0,
            gcs_timeout_s: 2.5,
            rc_override_s: 3.0,
            speedup: 1.0,
            refuse_arm: None,
            refuse_modes: Vec::new(),
            refuse_message_interval: false,
            pilot_input_lost_at_s: None,
            streams_stop_at_s: None,
            max_catch_up: Duration::from_millis(250),
            initial_depth_m: depth::SURFACE_DEPTH_M,
        }
    }
}

/// What the stand-in did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StandInCounters {
    pub steps: u64,
    pub manual_control: u64,
    /// MANUAL_CONTROL applied as thrust (armed in MANUAL).
    pub manual_control_applied: u64,
    pub manual_control_wrong_sysid: u64,
    pub manual_control_wrong_target: u64,
    /// Dropped on purpose (`pilot_input_lost_at_s`).
    pub manual_control_lost: u64,
    pub arms: u64,
    pub disarms: u64,
    pub arm_refusals: u64,
    pub mode_changes: u64,
    pub mode_refusals: u64,
    pub pilot_failsafes: u64,
    pub gcs_failsafes: u64,
    /// Messages of [`unasked::UNASKED`] sent.
    pub unasked_sent: u64,
    pub interval_requests: u64,
    pub data_stream_requests: u64,
    pub attitude_sent: u64,
    pub local_position_sent: u64,
    pub garbled: u64,
    pub stalls: u64,
}

impl std::fmt::Display for StandInCounters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "steps={} manual_control={} applied={} wrong_sysid={} wrong_target={} lost={} \
             arms={} disarms={} arm_refusals={} mode_changes={} mode_refusals={} \
             pilot_failsafes={} gcs_failsafes={} unasked_sent={} interval_requests={} data_stream_requests={} attitude_sent={} \
             local_position_sent={} garbled={} stalls={}",
            self.steps,
            self.manual_control,
            self.manual_control_applied,
            self.manual_control_wrong_sysid,
            self.manual_control_wrong_target,
            self.manual_control_lost,
            self.arms,
            self.disarms,
            self.arm_refusals,
            self.mode_changes,
            self.mode_refusals,
            self.pilot_failsafes,
            self.gcs_failsafes,
            self.unasked_sent,
            self.interval_requests,
            self.data_stream_requests,
            self.attitude_sent,
            self.local_position_sent,
            self.garbled,
            self.stalls
        )
    }
}

/// One of ArduSub's streams: its schedule, noise and latency (the scenario's `[sensors]` table
/// when it has one), at a rate that a request can change.
#[derive(Debug)]
struct Stream {
    kind: StreamKind,
    base: StreamConfig,
    seed: u64,
    generation: u64,
    rate_hz: f64,
    current: Option<SensorStreams>,
    /// Streams of earlier rates, delivering what they had sampled.
    retired: Vec<SensorStreams>,
}

impl Stream {
    fn new(kind: StreamKind, base: StreamConfig, rate_hz: f64, seed: u64) -> Self {
        let mut stream = Stream {
            kind,
            base,
            seed,
            generation: 0,
            rate_hz,
            current: None,
            retired: Vec::new(),
        };
        stream.set_rate(rate_hz, base.phase_s);
        stream
    }

    fn set_rate(&mut self, rate_hz: f64, from_s: f64) {
        self.rate_hz = rate_hz;
        self.generation += 1;
        let config = StreamConfig {
            rate_hz,
            phase_s: from_s,
            ..self.base
        };
        let one = match self.kind {
            StreamKind::Attitude => SensorsConfig {
                attitude: Some(config),
                ..Default::default()
            },
            StreamKind::LocalPosition => SensorsConfig {
                local_position: Some(config),
                ..Default::default()
            },
            StreamKind::Odometry => SensorsConfig {
                odometry: Some(config),
                ..Default::default()
            },
        };
        let fresh = SensorStreams::new(&one, self.seed.wrapping_add(self.generation));
        if let Some(old) = self.current.replace(fresh) {
            self.retired.push(old);
            // Anything older has long been delivered (latency is far below a rate change).
            if self.retired.len() > 4 {
                self.retired.remove(0);
            }
        }
    }

    fn stop(&mut self) {
        if let Some(old) = self.current.take() {
            self.retired.push(old);
        }
    }
}

/// ArduSub's state and the plant, sans-IO: datagrams and wall-clock instants in, datagrams out.
#[derive(Debug)]
pub struct StandInCore {
    simulator: Simulator,
    pilot_path: PilotPath,
    config: StandInConfig,
    encoder: Encoder,
    peer: Option<SocketAddr>,
    /// The wall-clock instant of step `epoch.1`.
    epoch: Option<(Instant, u64)>,
    armed: bool,
    mode: FlightMode,
    /// MANUAL's thruster commands, from the last MANUAL_CONTROL.
    commands: [f32; 4],
    /// The held RC override as sticks (x, y, z, r): what ALT_HOLD and the throttle fly on.
    sticks: [i16; 4],
    heave: Heave,
    /// ALT_HOLD's depth target and heading hold (from entering the mode).
    depth_hold: Option<DepthHold>,
    heading_hold: HeadingHold,
    last_input: Option<[i16; 4]>,
    last_pilot_input_s: f64,
    pilot_failsafe: bool,
    /// The last HEARTBEAT (or MANUAL_CONTROL) from SYSID_MYGCS; `None`: never heard.
    last_gcs_s: Option<f64>,
    gcs_failsafe: bool,
    gcs_warned: bool,
    next_gcs_check_s: f64,
    unasked: unasked::UnaskedSchedule,
    streams: [Stream; 2],
    next_heartbeat_s: f64,
    out: Vec<u8>,
    counters: StandInCounters,
    trace: Vec<[f64; 5]>,
    next_trace_s: f64,
}

/// Sticks centred: x, y, r 0 and z 500.
const NEUTRAL_STICKS: [i16; 4] = [0, 0, 500, 0];

impl StandInCore {
    /// `sensors`: the scenario's streams (noise, latency, phase), if any.
    pub fn new(
        simulator: Simulator,
        vehicle: &auvpilot_sim::VehicleSpec,
        sensors: &SensorsConfig,
        seed: u64,
        config: StandInConfig,
    ) -> Result<Self, String> {
        validation::positive("speedup", config.speedup)?;
        if !(0.1..=1.0).contains(&config.joystick_gain) {
            return Err(format!(
                "joystick gain = {}: must be in [0.1, 1]",
                config.joystick_gain
            ));
        }
        let pilot_path = PilotPath::new(vehicle, config.joystick_gain)?;
        validation::check(
            "depth",
            config.initial_depth_m,
            config.initial_depth_m >= depth::SURFACE_DEPTH_M,
            &format!("must be >= {} m (the surface)", depth::SURFACE_DEPTH_M),
        )?;
        let heave = Heave {
            depth_m: config.initial_depth_m,
            down_m_s: 0.0,
        };
        let streams = [
            Stream::new(
                StreamKind::Attitude,
                sensors.attitude.unwrap_or_default(),
                DEFAULT_ATTITUDE_HZ,
                seed,
            ),
            Stream::new(
                StreamKind::LocalPosition,
                sensors.local_position.unwrap_or_default(),
                DEFAULT_LOCAL_POSITION_HZ,
                seed ^ 0xA5A5,
            ),
        ];
        Ok(StandInCore {
            simulator,
            pilot_path,
            encoder: Encoder::new(config.system_id, config.component_id),
            mode: config.mode,
            config,
            peer: None,
            epoch: None,
            armed: false,
            commands: [0.0; 4],
            sticks: NEUTRAL_STICKS,
            heave,
            depth_hold: None,
            heading_hold: HeadingHold::default(),
            last_input: None,
            last_pilot_input_s: 0.0,
            pilot_failsafe: false,
            last_gcs_s: None,
            gcs_failsafe: false,
            gcs_warned: false,
            next_gcs_check_s: 0.0,
            unasked: unasked::UnaskedSchedule::default(),
            streams,
            next_heartbeat_s: 0.0,
            out: Vec::with_capacity(512),
            counters: StandInCounters::default(),
            trace: Vec::new(),
            next_trace_s: 0.0,
        })
    }

    pub fn counters(&self) -> &StandInCounters {
        &self.counters
    }

    pub fn simulator(&self) -> &Simulator {
        &self.simulator
    }

    pub fn armed(&self) -> bool {
        self.armed
    }

    pub fn mode(&self) -> FlightMode {
        self.mode
    }

    pub fn last_input(&self) -> Option<[i16; 4]> {
        self.last_input
    }

    pub fn stream_rates_hz(&self) -> [f64; 2] {
        [self.streams[0].rate_hz, self.streams[1].rate_hz]
    }

    /// The vehicle's true depth (m) and vertical speed (m/s), both positive down.
    pub fn heave(&self) -> &Heave {
        &self.heave
    }

    /// The truth at 10 Hz: `[t, north, east, yaw, depth]`.
    pub fn trace(&self) -> &[[f64; 5]] {
        &self.trace
    }

    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }

    /// The datagram to send to the peer (emptied by the call).
    pub fn take_output(&mut self) -> Option<(SocketAddr, Vec<u8>)> {
        if self.out.is_empty() {
            return None;
        }
        let bytes = std::mem::take(&mut self.out);
        self.peer.map(|peer| (peer, bytes))
    }

    fn dt_wall_s(&self) -> f64 {
        self.simulator.dt_s() / self.config.speedup
    }

    /// When [`StandInCore::on_timer`] has a step to run (`None`: not before the first
    /// datagram).
    pub fn next_deadline(&self) -> Option<Instant> {
        let (epoch, epoch_step) = self.epoch?;
        let next = self.simulator.step_index() + 1 - epoch_step;
        Some(epoch + Duration::from_secs_f64(next as f64 * self.dt_wall_s()))
    }

    fn time_s(&self) -> f64 {
        self.simulator.time_s()
    }

    fn send(&mut self, message: &MavMessage) {
        self.encoder.encode(message, &mut self.out);
    }

    fn statustext(&mut self, severity: MavSeverity, text: &str) {
        let mut buf = [0u8; 50];
        let bytes = text.as_bytes();
        let len = bytes.len().min(50);
        buf[..len].copy_from_slice(&bytes[..len]);
        tracing::info!("ardusub statustext: {text}");
        self.send(&MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: buf.into(),
            id: 0,
            chunk_seq: 0,
        }));
    }

    /// One datagram from `source` at `now`.
    pub fn on_datagram(&mut self, bytes: &[u8], source: SocketAddr, now: Instant) {
        let outcome = decode_datagram(bytes, None);
        self.counters.garbled += (outcome.garbled + outcome.rejected.len()) as u64;
        if outcome.frames.is_empty() {
            return;
        }
        // ArduSub's UDP link answers whoever spoke last.
        self.peer = Some(source);
        if self.epoch.is_none() {
            self.epoch = Some((now, self.simulator.step_index()));
            self.heartbeat();
        }
        for (header, message) in &outcome.frames {
            self.on_message(header, message);
        }
    }

    fn on_message(&mut self, header: &MavHeader, message: &MavMessage) {
        match message {
            MavMessage::MANUAL_CONTROL(data) => self.on_manual_control(header, data),
            MavMessage::COMMAND_LONG(data)
                if data.target_system == 0 || data.target_system == self.config.system_id =>
            {
                let result = self.on_command(data);
                self.send(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: data.command,
                    result,
                    progress: 0,
                    result_param2: 0,
                    target_system: header.system_id.min(255) as u8,
                    target_component: header.component_id,
                }));
            }
            MavMessage::HEARTBEAT(_)
                if header.system_id == u32::from(self.config.gcs_system_id) =>
            {
                self.last_gcs_s = Some(self.time_s());
            }
            MavMessage::SET_MODE(data) if data.target_system == self.config.system_id => {
                self.set_mode(data.custom_mode);
            }
            MavMessage::REQUEST_DATA_STREAM(data)
                if data.target_system == self.config.system_id =>
            {
                self.counters.data_stream_requests += 1;
                let hz = f64::from(data.req_message_rate);
                let time_s = self.time_s();
                let which: &[usize] = match data.req_stream_id {
                    MavDataStream::MAV_DATA_STREAM_EXTRA1 => &[0],
                    MavDataStream::MAV_DATA_STREAM_POSITION => &[1],
                    MavDataStream::MAV_DATA_STREAM_ALL => &[0, 1],
                    _ => &[],
                };
                for index in which {
                    if data.start_stop == 0 || hz <= 0.0 {
                        self.streams[*index].stop();
                    } else {
                        self.streams[*index].set_rate(hz, time_s);
                    }
                }
            }
            _ => {}
        }
    }

    /// `GCS_MAVLink_Sub.cpp`, MANUAL_CONTROL: from SYSID_MYGCS, targeted at us.
    fn on_manual_control(&mut self, header: &MavHeader, data: &MANUAL_CONTROL_DATA) {
        self.counters.manual_control += 1;
        if header.system_id != u32::from(self.config.gcs_system_id) {
            self.counters.manual_control_wrong_sysid += 1;
            return;
        }
        if data.target != self.config.system_id {
            self.counters.manual_control_wrong_target += 1;
            return;
        }
        if self
            .config
            .pilot_input_lost_at_s
            .is_some_and(|at| self.time_s() >= at)
        {
            self.counters.manual_control_lost += 1;
            return;
        }
        self.last_pilot_input_s = self.time_s();
        self.last_gcs_s = Some(self.time_s());
        self.last_input = Some([data.x, data.y, data.z, data.r]);
        let flown = matches!(self.mode, FlightMode::Manual | FlightMode::AltHold);
        if self.armed && flown {
            self.counters.manual_control_applied += 1;
            self.sticks = [data.x, data.y, data.z, data.r];
            self.commands = self.pilot_path.plant_commands(data.x, data.y, data.r);
        } else {
            self.neutral();
        }
    }

    /// Sticks centred, thrust off (MANUAL's init, disarming, a failsafe, an expired override).
    fn neutral(&mut self) {
        self.commands = [0.0; 4];
        self.sticks = NEUTRAL_STICKS;
    }

    fn on_command(&mut self, data: &COMMAND_LONG_DATA) -> MavResult {
        match data.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                if data.param1 == 1.0 {
                    self.arm()
                } else if data.param1 == 0.0 {
                    self.disarm("disarmed by command");
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_DENIED
                }
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let base = data.param1 as u32;
                if base & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as u32 == 0 {
                    return MavResult::MAV_RESULT_DENIED;
                }
                self.set_mode(data.param2 as u32)
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => self.set_interval(data.param1, data.param2),
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    fn arm(&mut self) -> MavResult {
        if self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if let Some(reason) = self.config.refuse_arm.clone() {
            self.counters.arm_refusals += 1;
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!("PreArm: {reason}"),
            );
            return MavResult::MAV_RESULT_FAILED;
        }
        self.armed = true;
        self.counters.arms += 1;
        self.neutral();
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Arming motors");
        self.heartbeat();
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn disarm(&mut self, why: &str) {
        self.neutral();
        if !self.armed {
            return;
        }
        self.armed = false;
        self.counters.disarms += 1;
        tracing::info!("ardusub {why}");
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Disarming motors");
        self.heartbeat();
    }

    fn set_mode(&mut self, custom_mode: u32) -> MavResult {
        let Some(mode) = FlightMode::from_number(custom_mode) else {
            self.counters.mode_refusals += 1;
            return MavResult::MAV_RESULT_FAILED;
        };
        if self.config.refuse_modes.contains(&mode) {
            self.counters.mode_refusals += 1;
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("Flight mode change failed: {}", mode.name()),
            );
            return MavResult::MAV_RESULT_FAILED;
        }
        if mode != self.mode {
            self.counters.mode_changes += 1;
            tracing::info!("ardusub mode {} -> {}", self.mode.name(), mode.name());
            self.mode = mode;
            // mode_manual.cpp init: neutral controls on entry; mode_althold.cpp init: hold
            // the depth and heading the vehicle has.
            self.neutral();
            self.depth_hold = (mode == FlightMode::AltHold).then(|| DepthHold::new(&self.heave));
            self.heading_hold = HeadingHold::default();
            self.heartbeat();
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// MAV_CMD_SET_MESSAGE_INTERVAL: param1 message id, param2 interval in us (0 default,
    /// -1 off).
    fn set_interval(&mut self, message_id: f32, interval_us: f32) -> MavResult {
        self.counters.interval_requests += 1;
        if self.config.refuse_message_interval {
            return MavResult::MAV_RESULT_UNSUPPORTED;
        }
        let (index, default_hz) = match message_id as u32 {
            30 => (0, DEFAULT_ATTITUDE_HZ),
            32 => (1, DEFAULT_LOCAL_POSITION_HZ),
            _ => return MavResult::MAV_RESULT_DENIED,
        };
        let time_s = self.time_s();
        if interval_us < 0.0 {
            self.streams[index].stop();
        } else {
            let hz = if interval_us == 0.0 {
                default_hz
            } else {
                1e6 / f64::from(interval_us)
            };
            if !(hz.is_finite() && hz > 0.0 && hz <= 400.0) {
                return MavResult::MAV_RESULT_DENIED;
            }
            tracing::info!(
                "ardusub {} at {hz} Hz",
                if index == 0 {
                    "ATTITUDE"
                } else {
                    "LOCAL_POSITION_NED"
                }
            );
            self.streams[index].set_rate(hz, time_s);
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn heartbeat(&mut self) {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.mode.is_guided() {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        if self.armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let system_status = if self.pilot_failsafe {
            MavState::MAV_STATE_CRITICAL
        } else if self.armed {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        };
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.mode as u32,
            mavtype: MavType::MAV_TYPE_SUBMARINE,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode,
            system_status,
            mavlink_version: 3,
        }));
    }

    /// Runs the steps due by `now`; `observer` sees the plant before each.
    pub fn on_timer(&mut self, now: Instant, observer: &mut impl StepObserver) {
        let Some((epoch, epoch_step)) = self.epoch else {
            return;
        };
        let dt_wall_s = self.dt_wall_s();
        let elapsed_s = now.saturating_duration_since(epoch).as_secs_f64();
        let mut due = epoch_step + (elapsed_s / dt_wall_s).floor() as u64;
        let behind_s = due.saturating_sub(self.simulator.step_index()) as f64 * dt_wall_s;
        if behind_s > self.config.max_catch_up.as_secs_f64() {
            self.counters.stalls += 1;
            tracing::warn!(behind_s, "stand-in fell behind the wall clock: re-basing");
            self.epoch = Some((now, self.simulator.step_index()));
            due = self.simulator.step_index();
        }
        while self.simulator.step_index() < due {
            let info = StepInfo {
                index: self.simulator.step_index(),
                setpoint_time_usec: None,
                sample_lost: false,
                target: None,
            };
            observer.before_step(&self.simulator, &info);
            self.step();
        }
    }

    /// The plant's thruster commands and the throttle (positive up) for the next step, as the
    /// mode flies the held sticks.
    fn mode_outputs(&mut self) -> ([f32; 4], f64) {
        if !self.armed {
            return ([0.0; 4], 0.0);
        }
        let gain = self.pilot_path.gain;
        let [x, y, z, r] = self.sticks;
        let throttle_us = pilot_path::throttle_from_stick(z, gain);
        match (self.mode, self.depth_hold.as_mut()) {
            (FlightMode::Manual, _) => (
                self.commands,
                f64::from(pilot_path::normalised(throttle_us)),
            ),
            (FlightMode::AltHold, Some(hold)) => {
                let dt_s = self.simulator.dt_s();
                let climb_m_s = depth::pilot_climb_rate_m_s(throttle_us);
                let throttle = hold.throttle(climb_m_s, &self.heave, dt_s);
                let rc = RcOverride::from_sticks(x, y, r, gain);
                let truth = self.simulator.measure();
                let yaw = self.heading_hold.yaw_input(
                    depth::yaw_rate_demand_rad_s(rc.yaw_us),
                    truth.yaw_rad,
                    truth.yaw_rate_rad_s,
                    self.time_s(),
                    dt_s,
                );
                let demand = ManualDemand {
                    forward: pilot_path::normalised(rc.forward_us),
                    lateral: pilot_path::normalised(rc.lateral_us),
                    yaw: yaw as f32,
                };
                (self.pilot_path.commands_for(&demand), throttle)
            }
            // The other modes run controllers the stand-in does not model.
            _ => ([0.0; 4], 0.0),
        }
    }

    fn step(&mut self) {
        let (outputs, throttle_up) = self.mode_outputs();
        // ArduSub's SITL thrusters: thrust out |out|, none within 25 us of 1500.
        let thrusts = outputs.map(|output| depth::sitl_thrust(f64::from(output)) as f32);
        self.simulator.step_with_commands(&thrusts);
        self.heave.step(self.simulator.dt_s(), throttle_up);
        self.counters.steps += 1;
        let time_s = self.time_s();
        let truth = self.simulator.measure();
        if time_s + 1e-9 >= self.next_trace_s {
            self.next_trace_s += 0.1;
            self.trace.push([
                time_s,
                truth.north_m,
                truth.east_m,
                truth.yaw_rad,
                self.heave.depth_m,
            ]);
        }
        let streaming = self.config.streams_stop_at_s.is_none_or(|at| time_s < at);
        let mut delivered = Vec::new();
        for stream in &mut self.streams {
            if !streaming {
                stream.stop();
            }
            if let Some(current) = &mut stream.current {
                current.sample(time_s, &truth);
                current.deliver_due(time_s, |message| delivered.push(stream_message(message)));
            }
            for old in &mut stream.retired {
                old.deliver_due(time_s, |message| delivered.push(stream_message(message)));
            }
        }
        for message in &mut delivered {
            if let MavMessage::LOCAL_POSITION_NED(data) = message {
                // The plant is 3-DOF: depth is the stand-in's heave (ArduSub's EKF depth).
                data.z = self.heave.depth_m as f32;
                data.vz = self.heave.down_m_s as f32;
            }
            match message {
                MavMessage::ATTITUDE(_) => self.counters.attitude_sent += 1,
                _ => self.counters.local_position_sent += 1,
            }
            self.send(message);
        }
        self.send_unasked(time_s, &truth);
        self.pilot_input_check(time_s);
        if time_s >= self.last_pilot_input_s + self.config.rc_override_s {
            // The RC override expired: neutral sticks.
            self.neutral();
        }
        if time_s + 1e-9 >= self.next_gcs_check_s {
            self.next_gcs_check_s = time_s + 1.0 / 3.0;
            self.gcs_check(time_s);
        }
        if time_s + 1e-9 >= self.next_heartbeat_s {
            self.next_heartbeat_s = time_s + 1.0;
            self.heartbeat();
        }
    }

    fn send_unasked(&mut self, time_s: f64, truth: &auvpilot_sim::MeasuredState) {
        let due: Vec<unasked::Unasked> = self.unasked.due(time_s).collect();
        for which in due {
            self.counters.unasked_sent += 1;
            unasked::encode(which, truth, &mut self.encoder, &mut self.out);
        }
    }

    /// `failsafe.cpp`, `failsafe_gcs_check`.
    fn gcs_check(&mut self, time_s: f64) {
        let Some(last_s) = self.last_gcs_s else {
            return;
        };
        if time_s - last_s < self.config.gcs_timeout_s {
            self.gcs_failsafe = false;
            self.gcs_warned = false;
            return;
        }
        if !self.gcs_warned {
            self.gcs_warned = true;
            let text = format!("MYGCS: {}, heartbeat lost", self.config.gcs_system_id);
            self.statustext(MavSeverity::MAV_SEVERITY_WARNING, &text);
        }
        // Once per loss, and only armed (a vehicle armed later while the GCS is still lost
        // is disarmed then).
        if self.gcs_failsafe || !self.armed {
            return;
        }
        self.gcs_failsafe = true;
        self.counters.gcs_failsafes += 1;
        self.neutral();
        self.disarm("disarmed by the GCS failsafe");
    }

    /// `failsafe.cpp`, `failsafe_pilot_input_check`.
    fn pilot_input_check(&mut self, time_s: f64) {
        if time_s < self.last_pilot_input_s + self.config.pilot_timeout_s {
            self.pilot_failsafe = false;
            return;
        }
        if self.pilot_failsafe {
            return;
        }
        self.pilot_failsafe = true;
        self.counters.pilot_failsafes += 1;
        self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, "Lost manual control");
        self.neutral();
        self.disarm("disarmed by the pilot-input failsafe");
    }

    /// A one-line summary for the log.
    pub fn summary(&self) -> String {
        let input = self.last_input.map_or("none".to_string(), |[x, y, z, r]| {
            format!("x={x} y={y} z={z} r={r}")
        });
        format!(
            "t={:.3} armed={} mode={} depth_m={:.3} last_input {input} attitude_hz={} \
             local_position_hz={}; {}",
            self.time_s(),
            self.armed,
            self.mode.name(),
            self.heave.depth_m,
            self.streams[0].rate_hz,
            self.streams[1].rate_hz,
            self.counters
        )
    }
}

/// Drives `core` over `socket` (on [`udp_loop::run`], in the span `ardusub`) until `shutdown`
/// turns true (or its sender is dropped). Never fails on what it receives; failed sends are
/// logged and skipped.
pub async fn run_standin(
    socket: &tokio::net::UdpSocket,
    core: &mut StandInCore,
    observer: &mut impl StepObserver,
    shutdown: &mut tokio::sync::watch::Receiver<bool>,
) {
    let clock = SystemClock::new();
    let mut driver = StandInDriver {
        core,
        observer,
        clock,
        next_status: Instant::now() + STATUS_INTERVAL,
    };
    let sockets = [LoopSocket::waiting(socket)];
    let span = tracing::info_span!("ardusub");
    udp_loop::run(span, &sockets, &mut driver, &clock, shutdown).await;
}

/// How often the stand-in logs its summary.
const STATUS_INTERVAL: Duration = Duration::from_secs(1);

/// [`StandInCore`] as a loop driver: the loop's clock read as `Instant`s, a status line now
/// and then.
struct StandInDriver<'a, O> {
    core: &'a mut StandInCore,
    observer: &'a mut O,
    clock: SystemClock,
    next_status: Instant,
}

impl<O> StandInDriver<'_, O> {
    fn take_output(&mut self, out: &mut Outbox) {
        if let Some((to, bytes)) = self.core.take_output() {
            out.push(0, to, &bytes);
        }
    }
}

impl<O: StepObserver> Driver for StandInDriver<'_, O> {
    fn on_datagram(
        &mut self,
        _socket: usize,
        bytes: &[u8],
        from: SocketAddr,
        now: MonoTime,
        out: &mut Outbox,
    ) {
        self.core.on_datagram(bytes, from, self.clock.instant(now));
        self.take_output(out);
    }

    fn on_timer(&mut self, now: MonoTime, out: &mut Outbox) {
        let now = self.clock.instant(now);
        self.core.on_timer(now, self.observer);
        if now >= self.next_status {
            self.next_status = now + STATUS_INTERVAL;
            tracing::info!("ardusub status: {}", self.core.summary());
        }
        self.take_output(out);
    }

    fn next_deadline(&self) -> MonoTime {
        self.core
            .next_deadline()
            .map_or(MonoTime::from_duration(Duration::MAX), |deadline| {
                self.clock.time_of(deadline)
            })
    }

    fn on_send_error(&mut self, _socket: usize, _to: SocketAddr, _error: &std::io::Error) {}
}

#[cfg(test)]
mod tests {
    use super::*;
    use auvpilot_sim::{EnvironmentConfig, PlantState, VehicleSpec};
    use nalgebra::Vector3;

    fn core(config: StandInConfig) -> StandInCore {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/sim/vehicles/bluerov2.toml");
        let vehicle = VehicleSpec::from_file(std::path::Path::new(path)).unwrap();
        let initial = PlantState {
            eta_ned: Vector3::zeros(),
            nu_body: Vector3::zeros(),
        };
        let simulator =
            Simulator::new(&vehicle, EnvironmentConfig::default(), initial, 0.001).unwrap();
        StandInCore::new(simulator, &vehicle, &SensorsConfig::default(), 1, config).unwrap()
    }

    fn datagram(system_id: u8, messages: &[MavMessage]) -> Vec<u8> {
        let mut encoder = Encoder::new(system_id, 191);
        let mut out = Vec::new();
        for message in messages {
            encoder.encode(message, &mut out);
        }
        out
    }

    fn manual(x: i16) -> MavMessage {
        MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            x,
            z: 500,
            target: 1,
            ..Default::default()
        })
    }

    fn arm() -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            param1: 1.0,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        })
    }

    fn peer() -> SocketAddr {
        "127.0.0.1:5000".parse().unwrap()
    }

    #[test]
    fn pilot_input_only_from_the_gcs_id_and_only_armed_in_manual() {
        let mut core = core(StandInConfig::default());
        let start = Instant::now();
        core.on_datagram(&datagram(255, &[manual(500)]), peer(), start);
        assert_eq!(core.counters().manual_control_applied, 0, "not armed");
        core.on_datagram(&datagram(255, &[arm(), manual(500)]), peer(), start);
        assert!(core.armed());
        assert_eq!(core.counters().manual_control_applied, 1);
        // Forward at half scale, gain 0.5: motor input 0.25 on each, front ones reversed.
        assert_eq!(core.commands, [0.25, 0.25, 0.25, 0.25]);
        core.on_datagram(&datagram(254, &[manual(1000)]), peer(), start);
        assert_eq!(core.counters().manual_control_wrong_sysid, 1);
        assert_eq!(core.commands, [0.25; 4]);
    }

    #[test]
    fn the_pilot_input_failsafe_disarms_after_its_timeout() {
        let mut core = core(StandInConfig {
            max_catch_up: Duration::from_secs(10),
            // The GCS failsafe (2.5 s) off, as with FS_GCS_ENABLE 0.
            gcs_timeout_s: 100.0,
            ..Default::default()
        });
        let start = Instant::now();
        core.on_datagram(&datagram(255, &[arm(), manual(0)]), peer(), start);
        core.on_timer(start + Duration::from_millis(2900), &mut ());
        assert!(core.armed());
        core.on_timer(start + Duration::from_millis(3100), &mut ());
        assert!(!core.armed());
        assert_eq!(core.counters().pilot_failsafes, 1);
    }

    fn gcs_heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            mavlink_version: 3,
            ..Default::default()
        })
    }

    /// Every frame the stand-in sent, decoded (ours) or by message id (ardupilotmega's).
    fn sent(core: &mut StandInCore) -> (Vec<MavMessage>, Vec<u32>, usize) {
        let (_, bytes) = core.take_output().unwrap();
        let outcome = decode_datagram(&bytes, None);
        let foreign = outcome
            .rejected
            .iter()
            .filter_map(|rejection| match rejection {
                auvpilot_dialect::codec::Rejection::Parse { message_id, .. } => Some(*message_id),
                _ => None,
            })
            .collect();
        let frames = outcome.frames.into_iter().map(|(_, m)| m).collect();
        (frames, foreign, outcome.garbled)
    }

    #[test]
    fn boots_in_manual_with_ardusubs_base_mode_disarmed_and_armed() {
        let mut core = core(StandInConfig::default());
        let start = Instant::now();
        core.on_datagram(&datagram(255, &[gcs_heartbeat()]), peer(), start);
        core.on_datagram(&datagram(255, &[arm()]), peer(), start);
        let heartbeats: Vec<(u8, u32)> = sent(&mut core)
            .0
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::HEARTBEAT(h) => Some((h.base_mode.bits(), h.custom_mode)),
                _ => None,
            })
            .collect();
        assert_eq!(heartbeats, [(0x51, 19), (0xd1, 19)]);
    }

    #[test]
    fn the_gcs_failsafe_disarms_2_5_s_after_the_last_heartbeat_or_manual_control() {
        let mut core = core(StandInConfig {
            max_catch_up: Duration::from_secs(10),
            pilot_timeout_s: 100.0,
            ..Default::default()
        });
        let start = Instant::now();
        core.on_datagram(&datagram(255, &[gcs_heartbeat(), arm()]), peer(), start);
        // MANUAL_CONTROL alone (no HEARTBEAT) keeps it quiet.
        for tenth in 1..=20 {
            let at = start + Duration::from_millis(100 * tenth);
            core.on_timer(at, &mut ());
            core.on_datagram(&datagram(255, &[manual(0)]), peer(), at);
        }
        core.on_timer(start + Duration::from_millis(4400), &mut ());
        assert!(core.armed(), "2.4 s after the last input");
        // Checked at 3 Hz: disarmed within a third of a second of the timeout.
        core.on_timer(start + Duration::from_millis(4840), &mut ());
        assert!(!core.armed());
        assert_eq!(core.counters().gcs_failsafes, 1);
        assert_eq!(core.counters().pilot_failsafes, 0);
        let texts: Vec<String> = sent(&mut core)
            .0
            .into_iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => Some(
                    t.text
                        .to_str()
                        .unwrap_or("")
                        .trim_end_matches('\0')
                        .to_string(),
                ),
                _ => None,
            })
            .collect();
        assert!(
            texts.contains(&"MYGCS: 255, heartbeat lost".to_string()),
            "{texts:?}"
        );
    }

    #[test]
    fn the_last_input_holds_3_s_as_an_rc_override_then_goes_neutral() {
        let mut core = core(StandInConfig {
            max_catch_up: Duration::from_secs(10),
            pilot_timeout_s: 100.0,
            gcs_timeout_s: 100.0,
            ..Default::default()
        });
        let start = Instant::now();
        core.on_datagram(&datagram(255, &[arm(), manual(500)]), peer(), start);
        core.on_timer(start + Duration::from_millis(2990), &mut ());
        assert_eq!(core.commands, [0.25; 4]);
        core.on_timer(start + Duration::from_millis(3010), &mut ());
        assert!(core.armed());
        assert_eq!(core.commands, [0.0; 4]);
    }

    #[test]
    fn sends_ardusubs_unasked_messages_at_its_rates_with_valid_ardupilotmega_frames() {
        let mut core = core(StandInConfig {
            max_catch_up: Duration::from_secs(20),
            ..Default::default()
        });
        let start = Instant::now();
        core.on_datagram(&datagram(255, &[gcs_heartbeat()]), peer(), start);
        core.on_timer(start + Duration::from_secs(10), &mut ());
        let (frames, foreign, garbled) = sent(&mut core);
        assert_eq!(garbled, 0);
        let count = |id: u32| foreign.iter().filter(|i| **i == id).count();
        // 10 s: AHRS2 and SIMSTATE at 10 Hz, AHRS and RANGEFINDER at 3, MEMINFO and
        // EKF_STATUS_REPORT at 2 (each once at t = 0 too).
        assert_eq!(
            [178, 164, 163, 173, 152, 193].map(count),
            [101, 101, 31, 31, 21, 21]
        );
        let named = |name: &str| {
            frames
                .iter()
                .filter(|m| format!("{m:?}").starts_with(name))
                .count()
        };
        assert_eq!(named("VFR_HUD("), 101);
        assert_eq!(named("NAMED_VALUE_FLOAT("), 181);
        assert_eq!(named("SYS_STATUS("), 21);
        assert_eq!(named("HEARTBEAT("), 11);
    }
}
