//! The vehicle side of the service as a sans-IO state machine: the plant's datagrams and the
//! monotonic time in, the datagram to send back out. It owns the [`Pilot`] (guidance, controller,
//! allocation), the link's state assembler, the loss-of-state failsafe, and the `armed` flag and
//! the mode.
//!
//! # Seam for the GCS link
//!
//! The GCS link drives and observes the vehicle through these methods only:
//!
//! - commands: [`VehicleSide::arm`] (refused while a failsafe is active),
//!   [`VehicleSide::disarm`], [`VehicleSide::set_mode`], [`VehicleSide::hold_here`],
//!   [`VehicleSide::set_trajectory`] (switches to mission mode),
//!   [`VehicleSide::set_controller_config`] (new gains from the next step);
//! - observation: [`VehicleSide::status`] (armed, mode, failsafe, counters: HEARTBEAT and
//!   SYS_STATUS), [`VehicleSide::latest_state`] (LOCAL_POSITION_NED, ATTITUDE),
//!   [`VehicleSide::latest_step`] (the last control step: guidance sample, setpoint and
//!   controller telemetry, for AUV_CONTROLLER_STATE and MISSION_CURRENT),
//!   [`VehicleSide::take_events`] (failsafe entered and cleared, control errors, for STATUSTEXT);
//!   the service runtime also hands every step to its step observer.
//!
//! Everything here runs on state time except the watchdog, which reads the `now` it is given
//! (the service's monotonic clock).

use std::net::SocketAddr;
use std::time::Duration;

use nalgebra::Vector3;

use crate::clock::MonoTime;
use crate::control::{Controller, ControllerConfig, ControllerTelemetry};
use crate::guidance::Trajectory;
use crate::nav::nav_loop::NavLoop;
use crate::nav::Health;
use crate::pilot::{
    hold_reference, time_s_from_usec, time_usec_from_s, Pilot, Setpoint, StateSample, StepOutput,
};
use crate::vehicle_link::{
    Candidate, Inbound, LinkCounters, PlantLink, Reject, Route, StateAssembler, StateLimits,
    Watchdog, WatchdogEvent,
};
use auvpilot_dialect::auvpilot::{MavState, HEARTBEAT_DATA};
use auvpilot_dialect::codec::MavMessage;

/// The flight mode, shared with the GCS link (one definition of the modes and their PX4
/// custom-mode encoding).
pub use crate::gcs::modes::FlightMode as Mode;

/// The vehicle-link settings, checked and resolved (the service's `[vehicle_link]` table).
#[derive(Debug, Clone, PartialEq)]
pub struct LinkSettings {
    pub plant: SocketAddr,
    pub bind: SocketAddr,
    pub state_timeout: Duration,
    pub heartbeat_interval: Duration,
    pub status_interval: Option<Duration>,
    /// Control rate on the plant's time base for a plant that sends standard state streams.
    pub control_rate_hz: f64,
    pub limits: StateLimits,
    /// The vehicle link's MAVLink 2 signing key file (resolved), when signed.
    pub signing_key_file: Option<std::path::PathBuf>,
}

impl LinkSettings {
    /// Default loss-of-state timeout, seconds.
    pub const DEFAULT_STATE_TIMEOUT_S: f64 = 0.5;
    /// Default heartbeat interval to the plant, seconds.
    pub const DEFAULT_HEARTBEAT_INTERVAL_S: f64 = 1.0;
    /// Default control rate for standard state streams, Hz.
    pub const DEFAULT_CONTROL_RATE_HZ: f64 = 50.0;

    /// Defaults for a given plant address (the SITL runner's).
    pub fn for_plant(plant: SocketAddr) -> Self {
        LinkSettings {
            plant,
            bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            state_timeout: Duration::from_secs_f64(Self::DEFAULT_STATE_TIMEOUT_S),
            heartbeat_interval: Duration::from_secs_f64(Self::DEFAULT_HEARTBEAT_INTERVAL_S),
            status_interval: None,
            control_rate_hz: Self::DEFAULT_CONTROL_RATE_HZ,
            limits: StateLimits::default(),
            signing_key_file: None,
        }
    }
}

/// One control step, as it was computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepRecord {
    pub sample: StateSample,
    pub output: StepOutput,
    pub telemetry: ControllerTelemetry,
}

/// One control instant of the navigation loop (fixed rate or lockstep tick), flown or not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InstantRecord {
    /// Plant time of the instant; the setpoint sent is stamped with it.
    pub time_usec: u64,
    pub health: Health,
    /// The filter's estimate at the instant itself, when the state was flyable.
    pub estimate: Option<StateSample>,
    /// The filter's water current (north, east, m/s) at the instant, once it started.
    pub current_ned_m_s: Option<[f64; 2]>,
    /// A control step ran ([`VehicleSide::latest_step`] is this instant's).
    pub stepped: bool,
    /// The controller's telemetry after the instant (its last step's, when none ran).
    pub telemetry: ControllerTelemetry,
}

/// Something the GCS link should tell the operator about.
#[derive(Debug, Clone, PartialEq)]
pub enum VehicleEvent {
    /// No good state for `silent_for`: thrusters to zero.
    FailsafeEntered {
        silent_for: Duration,
        last_state_usec: Option<u64>,
    },
    /// Good state again after `outage`: control resumes.
    FailsafeCleared { outage: Duration, state_usec: u64 },
    /// The controller refused a step (its states are reset and the thrusters zeroed for it).
    ControlError { state_usec: u64, message: String },
    /// The controller diverged (`message` names the axis and the quantity): failsafe, zero
    /// thrust until the vehicle is disarmed (and armed again), never a spinning vehicle.
    Diverged { state_usec: u64, message: String },
    /// The navigation streams' health changed (heading or position stale, dead reckoning,
    /// recovered); `failsafe` when it stops control.
    Navigation {
        state_usec: u64,
        message: String,
        failsafe: bool,
    },
}

impl std::fmt::Display for VehicleEvent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            VehicleEvent::FailsafeEntered {
                silent_for,
                last_state_usec,
            } => {
                write!(
                    f,
                    "failsafe: no state for {:.3} s, thrusters to zero",
                    silent_for.as_secs_f64()
                )?;
                if let Some(time) = last_state_usec {
                    write!(f, " (last state at t = {:.3} s)", time_s_from_usec(*time))?;
                }
                Ok(())
            }
            VehicleEvent::FailsafeCleared { outage, state_usec } => write!(
                f,
                "failsafe cleared: state back after {:.3} s (t = {:.3} s)",
                outage.as_secs_f64(),
                time_s_from_usec(*state_usec)
            ),
            VehicleEvent::ControlError {
                state_usec,
                message,
            } => write!(
                f,
                "control error at t = {:.3} s: {message}; thrusters zeroed",
                time_s_from_usec(*state_usec)
            ),
            VehicleEvent::Navigation {
                state_usec,
                message,
                ..
            } => write!(f, "t = {:.3} s: {message}", time_s_from_usec(*state_usec)),
            VehicleEvent::Diverged { message, .. } => {
                write!(f, "failsafe: {message}; thrusters to zero until disarmed")
            }
        }
    }
}

/// A command the vehicle side refused, and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CommandDenied {
    #[error("cannot arm: failsafe active (no state from the plant)")]
    FailsafeActive,
}

/// The vehicle side's state, for HEARTBEAT and SYS_STATUS.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleStatus {
    pub armed: bool,
    pub mode: Mode,
    pub failsafe: bool,
    /// Time of the last good state.
    pub state_time_usec: Option<u64>,
    pub counters: LinkCounters,
    pub control_errors: u64,
}

impl VehicleStatus {
    /// MAV_STATE: CRITICAL with a failsafe, ACTIVE armed, STANDBY otherwise.
    pub fn system_status(&self) -> MavState {
        self.heartbeat().system_status
    }

    pub fn heartbeat(&self) -> HEARTBEAT_DATA {
        crate::gcs::modes::heartbeat(self.armed, self.mode, self.failsafe)
    }
}

/// What [`VehicleSide::handle_datagram`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Handled {
    /// [`VehicleSide::reply`] holds a datagram for the plant.
    pub reply: bool,
    /// A control step ran ([`VehicleSide::latest_step`] is new).
    pub stepped: bool,
    /// A good new state was accepted.
    pub accepted: bool,
    /// A lockstep tick was answered ([`VehicleSide::last_instant`] is new).
    pub instant: bool,
}

/// The vehicle side: see the module documentation.
#[derive(Debug)]
pub struct VehicleSide {
    pilot: Pilot,
    controller_config: ControllerConfig,
    /// The plant link: decode, signing, routing, counters, and the frames sent back.
    link: PlantLink,
    assembler: StateAssembler,
    watchdog: Watchdog,
    armed: bool,
    mode: Mode,
    hold_pose: Option<Vector3<f64>>,
    latest_state: Option<StateSample>,
    latest_step: Option<StepRecord>,
    /// The setpoint last answered, re-sent for a duplicate of its state.
    last_setpoint: Option<Setpoint>,
    heartbeat_interval: Duration,
    next_heartbeat: MonoTime,
    events: Vec<VehicleEvent>,
    candidates: Vec<Candidate>,
    out: Vec<u8>,
    control_errors: u64,
    last_reject: Option<Reject>,
    /// The mission ran to its end and the vehicle switched to HOLD at its last point (cleared
    /// by the next mode change).
    mission_completed: bool,
    /// Control at a fixed rate on the navigation filter, for a plant that sends standard
    /// state messages (see `nav_loop`).
    nav: Option<NavLoop>,
    /// An AUV_STATE was seen: the plant is our lockstep simulator, answered state by state.
    lockstep_seen: bool,
    /// The navigation health stops control.
    nav_failsafe: bool,
    /// The last control instant of the navigation loop.
    last_instant: Option<InstantRecord>,
    /// The controller diverged: failsafe (zero thrust) until disarmed.
    diverged: bool,
}

/// How often the service says hello while no state flows (so that a plant that has just
/// (re)started learns our address quickly).
const HELLO_INTERVAL: Duration = Duration::from_millis(200);

impl VehicleSide {
    /// A vehicle side flying `pilot`, armed or not, in `mode`, with the watchdog started at
    /// `now`.
    pub fn new(
        pilot: Pilot,
        controller_config: ControllerConfig,
        link: &LinkSettings,
        armed: bool,
        mode: Mode,
        now: MonoTime,
    ) -> Self {
        VehicleSide {
            pilot,
            controller_config,
            link: PlantLink::new(link.plant),
            assembler: StateAssembler::new(link.limits),
            watchdog: Watchdog::new(link.state_timeout, now),
            armed,
            mode,
            hold_pose: None,
            latest_state: None,
            latest_step: None,
            last_setpoint: None,
            heartbeat_interval: link.heartbeat_interval,
            next_heartbeat: now,
            events: Vec::new(),
            candidates: Vec::with_capacity(4),
            out: Vec::with_capacity(512),
            control_errors: 0,
            last_reject: None,
            mission_completed: false,
            nav: None,
            lockstep_seen: false,
            nav_failsafe: false,
            last_instant: None,
            diverged: false,
        }
    }

    /// Flies standard state streams through `nav` (at its fixed control rate).
    pub fn with_navigation(mut self, nav: NavLoop) -> Self {
        self.nav = Some(nav);
        self
    }

    /// The navigation streams' health at the last control instant (`None` while no standard
    /// streams flow: a lockstep plant sends full states).
    pub fn navigation_health(&self) -> Option<Health> {
        self.nav
            .as_ref()
            .filter(|nav| nav.is_active())
            .and_then(|nav| nav.last_health())
    }

    /// The navigation loop, when there is one.
    pub fn navigation(&self) -> Option<&NavLoop> {
        self.nav.as_ref()
    }

    pub fn plant(&self) -> SocketAddr {
        self.link.plant()
    }

    /// MAVLink 2 signing of the vehicle link: everything sent signed, only signed frames in.
    pub fn set_signing(
        &mut self,
        signing: Option<std::sync::Arc<auvpilot_dialect::codec::Signing>>,
    ) {
        self.link.set_signing(signing);
    }

    pub fn pilot(&self) -> &Pilot {
        &self.pilot
    }

    pub fn pilot_mut(&mut self) -> &mut Pilot {
        &mut self.pilot
    }

    /// The link's counters, with what the navigation filter refused.
    pub fn counters(&self) -> LinkCounters {
        let mut counters = self.link.counters().with_states(self.assembler.counts());
        if let Some(nav) = &self.nav {
            let nav = nav.navigator.counters();
            counters.nav_messages = nav.attitude + nav.local_position + nav.odometry;
            counters.nav_rejected = nav.rejected();
            counters.nav_outliers = nav.filter.outliers;
            counters.nav_inflations = nav.filter.inflations;
            counters.nav_reanchors = nav.filter.resets;
        }
        counters
    }

    /// The last refusal (for the log).
    pub fn last_reject(&self) -> Option<&Reject> {
        self.last_reject.as_ref()
    }

    pub fn status(&self) -> VehicleStatus {
        VehicleStatus {
            armed: self.armed,
            mode: self.mode,
            failsafe: self.failsafe_active(),
            state_time_usec: self.assembler.last_time_usec(),
            counters: self.counters(),
            control_errors: self.control_errors,
        }
    }

    pub fn is_armed(&self) -> bool {
        self.armed
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn failsafe_active(&self) -> bool {
        self.watchdog.is_tripped() || self.nav_failsafe || self.diverged
    }

    /// The last good state from the plant.
    pub fn latest_state(&self) -> Option<&StateSample> {
        self.latest_state.as_ref()
    }

    /// The last control instant of the navigation loop (fixed rate or lockstep tick).
    pub fn last_instant(&self) -> Option<&InstantRecord> {
        self.last_instant.as_ref()
    }

    /// The last control step.
    pub fn latest_step(&self) -> Option<&StepRecord> {
        self.latest_step.as_ref()
    }

    /// Events since the last call, oldest first.
    pub fn take_events(&mut self) -> Vec<VehicleEvent> {
        std::mem::take(&mut self.events)
    }

    /// Arms: control from the next state on, with fresh controller states.
    pub fn arm(&mut self) -> Result<(), CommandDenied> {
        if self.failsafe_active() {
            return Err(CommandDenied::FailsafeActive);
        }
        if !self.armed {
            self.reset_controller();
            self.armed = true;
        }
        Ok(())
    }

    /// Disarms: zero thrust from the next state on (and the divergence failsafe is over: the
    /// next arming starts a fresh controller).
    pub fn disarm(&mut self) {
        self.armed = false;
        self.diverged = false;
    }

    /// Switches mode; HOLD keeps the pose of the next state (use [`VehicleSide::hold_here`] to
    /// keep the current one).
    pub fn set_mode(&mut self, mode: Mode) {
        if mode == Mode::Hold && self.mode != Mode::Hold {
            self.hold_pose = None;
        }
        self.enter(mode);
    }

    /// The one way into a mode from a command. Leaving MANUAL starts a fresh controller, as
    /// arming does: MANUAL does not step the law, so its states are as old as the mode, and
    /// the first step after it would integrate eqs. (40)-(42) over the whole stay (seconds of
    /// `dt`: the second-layer rate `r_c` jumps and the gain swings until the law diverges).
    fn enter(&mut self, mode: Mode) {
        if self.mode == Mode::Manual && mode != Mode::Manual {
            self.reset_controller();
        }
        self.mode = mode;
        self.mission_completed = false;
    }

    /// The last mission flown ran to its end, and the vehicle holds its last point since.
    pub fn mission_completed(&self) -> bool {
        self.mission_completed
    }

    /// HOLD at the pose of the last good state (or of the next one, if none yet).
    pub fn hold_here(&mut self) {
        self.enter(Mode::Hold);
        self.hold_pose = self
            .latest_state
            .map(|state| Vector3::new(state.north_m, state.east_m, state.yaw_rad));
    }

    /// The pose HOLD keeps.
    pub fn hold_pose(&self) -> Option<Vector3<f64>> {
        self.hold_pose
    }

    /// Flies `trajectory` from the next state on (joined from wherever the vehicle is, when the
    /// guidance has a join time), in mission mode.
    pub fn set_trajectory(&mut self, trajectory: Trajectory) {
        self.pilot.set_trajectory(trajectory);
        self.enter(Mode::Mission);
    }

    /// New controller settings from the next step on (a change of kind starts a fresh
    /// controller).
    pub fn set_controller_config(&mut self, config: &ControllerConfig) {
        self.pilot.reconfigure(config);
        self.controller_config = config.clone();
    }

    pub fn controller_config(&self) -> &ControllerConfig {
        &self.controller_config
    }

    /// A new loss-of-state timeout (the GCS link's FS_STATE_TMO), from the next check on.
    pub fn set_state_timeout(&mut self, timeout: Duration) {
        self.watchdog.set_timeout(timeout);
    }

    fn reset_controller(&mut self) {
        self.pilot.controller =
            Controller::new(&self.controller_config, self.pilot.plant_inertia_diag());
    }

    /// The datagram to send, after [`VehicleSide::handle_datagram`] or [`VehicleSide::poll`]
    /// said there is one.
    pub fn reply(&self) -> &[u8] {
        &self.out
    }

    /// One datagram from `source`, received at `now`. The link decodes it once, with its
    /// signing ([`PlantLink::handle`]), and routes its verified frames to the navigation loop
    /// or the state assembler, so nothing it refused reaches either.
    pub fn handle_datagram(&mut self, bytes: &[u8], source: SocketAddr, now: MonoTime) -> Handled {
        self.out.clear();
        let inbound = match self.link.handle(bytes, source) {
            Ok(inbound) => inbound,
            Err(reject) => {
                self.note_reject(reject);
                return Handled::default();
            }
        };
        if self.nav.is_some() && !self.lockstep_seen {
            if let Some(handled) = self.handle_streams(&inbound, now) {
                return handled;
            }
        }
        let mut candidates = std::mem::take(&mut self.candidates);
        candidates.clear();
        self.assembler
            .on_inbound(&inbound, |candidate| candidates.push(candidate));
        let mut handled = Handled::default();
        for candidate in &candidates {
            match *candidate {
                Candidate::Accepted(sample) => {
                    self.on_good_state(&sample, now, &mut handled);
                }
                Candidate::Duplicate(sample) => {
                    if let Some(setpoint) = self
                        .last_setpoint
                        .filter(|setpoint| setpoint.time_usec == sample.time_usec)
                    {
                        self.link
                            .send_setpoint(&setpoint, self.armed, &mut self.out);
                        handled.reply = true;
                    }
                }
                Candidate::Rejected(reject) => self.note_reject(reject),
            }
        }
        self.candidates = candidates;
        handled
    }

    fn note_reject(&mut self, reject: Reject) {
        tracing::debug!(%reject, "state refused");
        self.last_reject = Some(reject);
    }

    /// Standard state messages (no AUV_STATE) go to the navigation loop; `None` hands the
    /// frames to the state assembler (our lockstep simulator's AUV_STATE, or no state at all).
    fn handle_streams(&mut self, inbound: &Inbound, now: MonoTime) -> Option<Handled> {
        let frames = &inbound.frames;
        if inbound.routes.has(Route::FullState) {
            self.lockstep_seen = true;
            return None;
        }
        if inbound.routes.has(Route::Tick) {
            return Some(self.handle_lockstep(frames, now));
        }
        if !inbound.routes.has(Route::Stream) {
            return None;
        }
        let nav = self.nav.as_mut()?;
        if nav.schedule() == crate::nav::nav_loop::Schedule::Lockstep {
            // A lockstep plant's messages arrive beside their tick; alone they are late
            // re-sends: fused, answered at the next tick.
            let mut handled = Handled::default();
            for (_, msg) in frames {
                handled.accepted |= nav.on_lockstep_message(msg);
            }
            return Some(handled);
        }
        let mut taken = false;
        for (_, msg) in frames {
            taken |= nav.on_message(msg, now);
        }
        let mut handled = Handled::default();
        if taken {
            handled.accepted = true;
            let state_usec = nav
                .navigator
                .stream_health()
                .heading_s
                .map_or(0, time_usec_from_s);
            self.on_state_arrived(now, state_usec);
        }
        Some(handled)
    }

    /// A lockstep datagram: the messages due by the instant, fused in order, then the instant
    /// flown and answered with a setpoint stamped with it.
    fn handle_lockstep(
        &mut self,
        frames: &[(auvpilot_dialect::codec::MavHeader, MavMessage)],
        now: MonoTime,
    ) -> Handled {
        let mut handled = Handled::default();
        let tick = frames.iter().find_map(|(_, msg)| match msg {
            MavMessage::AUV_LOCKSTEP_TICK(data) => Some(data.time_usec),
            _ => None,
        });
        let answered = self.last_instant.map(|instant| instant.time_usec);
        if let (Some(time_usec), Some(setpoint)) = (tick, self.last_setpoint) {
            if answered == Some(time_usec) && setpoint.time_usec == time_usec {
                // The plant re-sent the instant (our answer was lost or late): the same answer,
                // nothing fused or flown twice.
                self.link
                    .send_setpoint(&setpoint, self.armed, &mut self.out);
                handled.reply = true;
                return handled;
            }
        }
        let Some(nav) = self.nav.as_mut() else {
            return handled;
        };
        for (_, msg) in frames {
            if !matches!(msg, MavMessage::AUV_LOCKSTEP_TICK(_)) {
                handled.accepted |= nav.on_lockstep_message(msg);
            }
        }
        let Some(time_usec) = tick else {
            return handled;
        };
        // The tick is the plant alive: the streams' own health says whether to fly.
        let instant = nav.tick(time_usec);
        self.on_state_arrived(now, time_usec);
        self.out.clear();
        handled.stepped = self.fly_instant(instant, time_usec);
        handled.reply = true;
        handled.instant = true;
        handled
    }

    /// The watchdog hears of good state; after an outage the controller starts afresh.
    fn on_state_arrived(&mut self, now: MonoTime, state_usec: u64) {
        if let Some(WatchdogEvent::Cleared { outage }) = self.watchdog.on_state(now) {
            self.events
                .push(VehicleEvent::FailsafeCleared { outage, state_usec });
            self.reset_controller();
            if self.mode == Mode::Mission {
                let trajectory = self.pilot.trajectory().clone();
                self.pilot.set_trajectory(trajectory);
            }
        }
    }

    /// One control instant of the navigation loop, when one is due: health, estimate,
    /// control, setpoint. Returns whether a control step ran.
    fn nav_control(&mut self, now: MonoTime) -> bool {
        let Some(nav) = self.nav.as_mut() else {
            return false;
        };
        let Some(instant) = nav.due(now) else {
            return false;
        };
        let time_usec = time_usec_from_s(instant.time_s);
        self.fly_instant(instant, time_usec)
    }

    /// Flies one control instant: health events, the estimate, the control step (when armed,
    /// in a flying mode and the state is flyable), the setpoint stamped `time_usec` into the
    /// reply. Returns whether a control step ran.
    fn fly_instant(&mut self, instant: crate::nav::nav_loop::Instant, time_usec: u64) -> bool {
        let Some(nav) = self.nav.as_mut() else {
            return false;
        };
        if let Some((previous, health)) = nav.health_changed(instant.health) {
            let recovered = previous.is_some_and(|p| p != Health::Good) && health.is_flyable();
            if health != Health::Good || recovered {
                self.events.push(VehicleEvent::Navigation {
                    state_usec: time_usec,
                    message: if health == Health::Good {
                        "navigation good again".to_string()
                    } else {
                        health.to_string()
                    },
                    failsafe: !health.is_flyable(),
                });
            }
        }
        let flyable = instant.health.is_flyable() && !self.watchdog.is_tripped();
        self.nav_failsafe = !instant.health.is_flyable();
        let lead_s = nav.navigator.config().lead_s();
        // Only a flyable state is predicted: the prediction is kept for the next instant.
        let estimates = flyable
            .then(|| nav.navigator.estimates(instant.time_s, lead_s))
            .flatten();
        // The current the filter has learnt, for the controller's model feed-forward.
        let current_ned_m_s = nav.navigator.current_estimate();
        let mut setpoint = Setpoint::zero(time_usec);
        let mut stepped = false;
        if let Some((now_state, ahead)) = estimates {
            self.latest_state = Some(now_state);
            // Flown on the estimate `lead_s` ahead, the setpoint answers the instant itself.
            if let Some(record) = self.control_step(&ahead, current_ned_m_s, time_usec) {
                setpoint = record.output.setpoint;
                stepped = true;
                if self.heading_runaway(&record, time_usec) {
                    setpoint = Setpoint::zero(time_usec);
                }
            }
        }
        if let Some(nav) = self.nav.as_mut() {
            nav.navigator.on_command(instant.time_s, &setpoint.controls);
        }
        self.last_instant = Some(InstantRecord {
            time_usec,
            health: instant.health,
            estimate: estimates.map(|(now_state, _)| now_state),
            current_ned_m_s,
            stepped,
            telemetry: self.pilot.controller.telemetry(),
        });
        self.last_setpoint = Some(setpoint);
        self.link
            .send_setpoint(&setpoint, self.armed, &mut self.out);
        stepped
    }

    /// Whether the heading tracking error of `record` is beyond `navigation.max_heading_error_rad`:
    /// the law is diverging, and the vehicle would spin. Enters the divergence failsafe.
    fn heading_runaway(&mut self, record: &StepRecord, time_usec: u64) -> bool {
        let Some(config) = self.nav.as_ref().map(|nav| *nav.navigator.config()) else {
            return false;
        };
        let heading_rad = record.telemetry.tracking_error[2];
        let yaw_rate_rad_s =
            record.sample.yaw_rate_rad_s - record.output.guidance.reference.eta_dot[2];
        let beyond = |value: f64, limit: Option<f64>| limit.filter(|limit| value.abs() > *limit);
        let (quantity, value, unit, key, limit) =
            if let Some(limit) = beyond(heading_rad, config.max_heading_error_rad) {
                (
                    "heading error",
                    heading_rad,
                    "rad",
                    "max_heading_error_rad",
                    limit,
                )
            } else if let Some(limit) = beyond(yaw_rate_rad_s, config.max_yaw_rate_error_rad_s) {
                (
                    "yaw rate error",
                    yaw_rate_rad_s,
                    "rad/s",
                    "max_yaw_rate_error_rad_s",
                    limit,
                )
            } else {
                return false;
            };
        self.diverged = true;
        self.control_errors += 1;
        self.events.push(VehicleEvent::Diverged {
            state_usec: time_usec,
            message: format!(
                "controller diverged at t = {:.3} s on the psi axis: {quantity} = {value:.3} \
                 {unit} (beyond navigation.{key} = {limit})",
                time_s_from_usec(time_usec)
            ),
        });
        true
    }

    fn on_good_state(&mut self, sample: &StateSample, now: MonoTime, handled: &mut Handled) {
        if let Some(WatchdogEvent::Cleared { outage }) = self.watchdog.on_state(now) {
            self.events.push(VehicleEvent::FailsafeCleared {
                outage,
                state_usec: sample.time_usec,
            });
            // The controller's states are stale after the outage (and the plant may have
            // restarted): start them afresh, and re-join the trajectory from where we are.
            self.reset_controller();
            if self.mode == Mode::Mission {
                let trajectory = self.pilot.trajectory().clone();
                self.pilot.set_trajectory(trajectory);
            }
        }
        self.latest_state = Some(*sample);
        handled.accepted = true;
        // A full state from our lockstep simulator: no filter, no current estimate.
        let setpoint = match self.control_step(sample, None, sample.time_usec) {
            Some(record) => {
                handled.stepped = true;
                record.output.setpoint
            }
            None => Setpoint::zero(sample.time_usec),
        };
        self.last_setpoint = Some(setpoint);
        self.link
            .send_setpoint(&setpoint, self.armed, &mut self.out);
        handled.reply = true;
    }

    /// Runs guidance and the controller on `sample` (in the water current `current_ned_m_s`,
    /// see [`Pilot::step`]) when armed and in a flying mode; the setpoint answers the state time
    /// `answers_usec`, in the record as on the wire.
    fn control_step(
        &mut self,
        sample: &StateSample,
        current_ned_m_s: Option<[f64; 2]>,
        answers_usec: u64,
    ) -> Option<StepRecord> {
        if !self.armed || self.diverged {
            return None;
        }
        let result = match self.mode {
            Mode::Manual => return None,
            Mode::Mission => self.pilot.step(sample, current_ned_m_s),
            Mode::Hold => {
                let pose = *self.hold_pose.get_or_insert(Vector3::new(
                    sample.north_m,
                    sample.east_m,
                    sample.yaw_rad,
                ));
                self.pilot
                    .step_with_reference(sample, hold_reference(pose), current_ned_m_s)
            }
        };
        match result {
            Ok(mut output) => {
                output.setpoint.time_usec = answers_usec;
                if self.mode == Mode::Mission {
                    self.end_mission_if_done(&output);
                }
                let record = StepRecord {
                    sample: *sample,
                    output,
                    telemetry: self.pilot.controller.telemetry(),
                };
                self.latest_step = Some(record);
                Some(record)
            }
            Err(error) => {
                self.control_errors += 1;
                let state_usec = sample.time_usec;
                let message = error.to_string();
                // On the navigation loop (standard streams, lag, latency) a diverged law would
                // spin the vehicle: failsafe. A lockstep plant's exact states keep the old
                // answer (fresh controller states, on again), which the SITL figures rely on.
                let streams = self.nav.as_ref().is_some_and(NavLoop::is_active);
                if streams && matches!(error, crate::control::ControlError::Diverged { .. }) {
                    self.diverged = true;
                    self.events.push(VehicleEvent::Diverged {
                        state_usec,
                        message,
                    });
                } else {
                    self.events.push(VehicleEvent::ControlError {
                        state_usec,
                        message,
                    });
                }
                self.reset_controller();
                None
            }
        }
    }

    /// At the end of a mission, HOLD at its last point (the trajectory's final pose, not where
    /// the vehicle happens to be), once any join onto the trajectory is over: from then on the
    /// reference is the same standing pose either way, so the switch changes no number.
    fn end_mission_if_done(&mut self, output: &StepOutput) {
        let final_pose = self.pilot.trajectory().final_pose();
        if output.guidance.finished
            && output.guidance.reference == crate::guidance::Reference::hold(final_pose)
        {
            self.mode = Mode::Hold;
            self.hold_pose = Some(final_pose);
            self.mission_completed = true;
        }
    }

    /// Timers at `now`: the watchdog, the heartbeat and the navigation loop's control instant
    /// (a plant that sends standard streams is flown on this timer). `reply` says
    /// [`VehicleSide::reply`] holds a datagram for the plant, `stepped` that a control step ran
    /// ([`VehicleSide::latest_step`] is new).
    pub fn poll(&mut self, now: MonoTime) -> Handled {
        self.out.clear();
        let mut zero_sent = false;
        if let Some(WatchdogEvent::Tripped { silent_for }) = self.watchdog.poll(now) {
            self.events.push(VehicleEvent::FailsafeEntered {
                silent_for,
                last_state_usec: self.assembler.last_time_usec(),
            });
            // The plant may come back restarted, its clock at zero: take its next good state
            // whatever its time.
            self.assembler.restart();
            self.push_zero_setpoint();
            zero_sent = true;
        }
        if now >= self.next_heartbeat {
            let heartbeat = self.status().heartbeat();
            self.link
                .send(&MavMessage::HEARTBEAT(heartbeat), &mut self.out);
            let tripped = self.watchdog.is_tripped();
            if tripped && !zero_sent {
                // Keep telling a plant that may be back that the thrusters are to be off.
                self.push_zero_setpoint();
            }
            // While no state flows, say hello more often, so that a plant that has just
            // (re)started learns our address quickly.
            let interval = if tripped || self.latest_state.is_none() {
                self.heartbeat_interval.min(HELLO_INTERVAL)
            } else {
                self.heartbeat_interval
            };
            self.next_heartbeat = now + interval;
        }
        let stepped = self.nav_control(now);
        Handled {
            reply: !self.out.is_empty(),
            stepped,
            ..Handled::default()
        }
    }

    /// When [`VehicleSide::poll`] has work next.
    pub fn next_deadline(&self) -> MonoTime {
        let deadline = match self.watchdog.deadline() {
            Some(deadline) => deadline.min(self.next_heartbeat),
            None => self.next_heartbeat,
        };
        match self.nav.as_ref().and_then(NavLoop::next_deadline) {
            Some(control) => deadline.min(control),
            None => deadline,
        }
    }

    /// Zero thrust, stamped with the last state time: what to send before exiting.
    pub fn shutdown(&mut self) -> &[u8] {
        self.out.clear();
        self.armed = false;
        self.push_zero_setpoint();
        &self.out
    }

    fn push_zero_setpoint(&mut self) {
        let time_usec = self.latest_state.map_or(0, |state| state.time_usec);
        let zero = Setpoint::zero(time_usec);
        self.link.send_setpoint(&zero, false, &mut self.out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::allocation::Allocation;
    use crate::clock::{Clock, ManualClock};
    use crate::guidance::{GuidanceConfig, MissionItem};
    use crate::vehicle::VehicleSpec;
    use crate::vehicle_link::state_messages;
    use auvpilot_dialect::codec::{decode_datagram, Encoder};

    fn plant() -> SocketAddr {
        "127.0.0.1:14560".parse().unwrap()
    }

    /// The parts of the paper's scenario file the vehicle side needs.
    #[derive(serde::Deserialize)]
    struct PaperScenario {
        controller: ControllerConfig,
        guidance: GuidanceConfig,
        mission: PaperMission,
    }

    #[derive(serde::Deserialize)]
    struct PaperMission {
        items: Vec<MissionItem>,
    }

    fn side(clock: &ManualClock) -> VehicleSide {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let text = std::fs::read_to_string(root.join("missions/paper_circle.toml")).unwrap();
        let paper: PaperScenario = toml::from_str(&text).unwrap();
        let vehicle = VehicleSpec::from_file(&root.join("sim/vehicles/paper_auv.toml")).unwrap();
        let trajectory = Trajectory::build(&paper.mission.items, &paper.guidance, 0.0, None);
        let pilot = Pilot::new(
            &paper.controller,
            Allocation::from_spec(&vehicle.actuator).unwrap(),
            vehicle.inertia_diag(),
            trajectory,
            paper.guidance.join_time_s,
        );
        VehicleSide::new(
            pilot,
            paper.controller.clone(),
            &LinkSettings::for_plant(plant()),
            true,
            Mode::Mission,
            clock.now(),
        )
    }

    fn state(time_usec: u64) -> Vec<u8> {
        let sample = StateSample {
            time_usec,
            north_m: 0.0,
            east_m: 110.0,
            yaw_rad: 0.0,
            north_velocity_m_s: 0.0,
            east_velocity_m_s: 0.0,
            yaw_rate_rad_s: 0.0,
        };
        let mut encoder = Encoder::new(1, 200);
        let mut out = Vec::new();
        for msg in state_messages(&sample) {
            encoder.encode(&msg, &mut out);
        }
        out
    }

    fn setpoints(bytes: &[u8]) -> Vec<(u64, [f32; 16])> {
        decode_datagram(bytes, None)
            .frames
            .into_iter()
            .filter_map(|(_, msg)| match msg {
                MavMessage::HIL_ACTUATOR_CONTROLS(data) => Some((data.time_usec, data.controls)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn answers_each_state_with_a_setpoint_stamped_with_its_time() {
        let clock = ManualClock::new();
        let mut side = side(&clock);
        let handled = side.handle_datagram(&state(0), plant(), clock.now());
        assert_eq!(
            handled,
            Handled {
                reply: true,
                stepped: true,
                accepted: true,
                instant: false,
            }
        );
        let first = setpoints(side.reply());
        assert_eq!(first.len(), 1);
        assert_eq!(first[0].0, 0);
        assert!(first[0].1.iter().any(|c| *c != 0.0));
        // The lockstep plant re-sends a state whose answer was lost: same setpoint, no step.
        let handled = side.handle_datagram(&state(0), plant(), clock.now());
        assert!(handled.reply && !handled.stepped);
        assert_eq!(setpoints(side.reply()), first);
        assert_eq!(side.counters().duplicate, 1);
        // Out of order: no answer.
        side.handle_datagram(&state(1000), plant(), clock.now());
        let handled = side.handle_datagram(&state(500), plant(), clock.now());
        assert!(!handled.reply);
        assert_eq!(side.counters().out_of_order, 1);
    }

    #[test]
    fn disarmed_answers_zero() {
        let clock = ManualClock::new();
        let mut side = side(&clock);
        side.disarm();
        side.handle_datagram(&state(0), plant(), clock.now());
        let answer = setpoints(side.reply());
        assert_eq!(answer, vec![(0, [0.0; 16])]);
        assert!(side.latest_step().is_none());
        assert!(side.arm().is_ok());
        assert!(
            side.handle_datagram(&state(1000), plant(), clock.now())
                .stepped
        );
    }

    #[test]
    fn watchdog_failsafe_zeroes_thrust_and_clears_by_itself() {
        let clock = ManualClock::new();
        let mut side = side(&clock);
        side.handle_datagram(&state(0), plant(), clock.now());
        side.handle_datagram(&state(1000), plant(), clock.now());
        assert!(side.poll(clock.now()).reply, "first heartbeat");
        clock.advance(Duration::from_millis(400));
        side.poll(clock.now());
        assert!(!side.failsafe_active());
        clock.set(
            side.next_deadline()
                .max(clock.now() + Duration::from_millis(101)),
        );
        assert!(side.poll(clock.now()).reply);
        assert!(side.failsafe_active());
        assert_eq!(setpoints(side.reply()), vec![(1000, [0.0; 16])]);
        let events = side.take_events();
        assert!(
            matches!(events[..], [VehicleEvent::FailsafeEntered { silent_for, last_state_usec: Some(1000) }] if silent_for > Duration::from_millis(500)),
            "{events:?}"
        );
        assert!(events[0].to_string().starts_with("failsafe: no state for"));
        assert!(side.status().heartbeat().system_status == MavState::MAV_STATE_CRITICAL);
        assert_eq!(side.arm(), Err(CommandDenied::FailsafeActive));
        // Junk and strangers do not clear it.
        side.handle_datagram(&[0xFD, 1, 2, 3], plant(), clock.now());
        side.handle_datagram(&state(2000), "127.0.0.1:1".parse().unwrap(), clock.now());
        assert!(side.failsafe_active());
        // The plant restarted: its clock is back at zero, and that is taken.
        clock.advance(Duration::from_secs(2));
        let handled = side.handle_datagram(&state(0), plant(), clock.now());
        assert!(handled.stepped);
        assert!(!side.failsafe_active());
        let events = side.take_events();
        assert!(
            matches!(
                events[..],
                [VehicleEvent::FailsafeCleared { state_usec: 0, .. }]
            ),
            "{events:?}"
        );
        assert!(events[0].to_string().starts_with("failsafe cleared"));
    }

    #[test]
    fn hold_keeps_the_pose_of_the_last_state() {
        let clock = ManualClock::new();
        let mut side = side(&clock);
        side.handle_datagram(&state(0), plant(), clock.now());
        side.hold_here();
        assert_eq!(side.hold_pose(), Some(Vector3::new(0.0, 110.0, 0.0)));
        side.handle_datagram(&state(1000), plant(), clock.now());
        let step = side.latest_step().unwrap();
        assert_eq!(
            step.output.guidance.reference.eta,
            Vector3::new(0.0, 110.0, 0.0)
        );
        // At the held pose and at rest, nothing to correct.
        assert!(step.output.setpoint.wrench.norm() < 1e-9);
        side.set_mode(Mode::Manual);
        side.handle_datagram(&state(2000), plant(), clock.now());
        assert_eq!(setpoints(side.reply()), vec![(2000, [0.0; 16])]);
    }

    #[test]
    fn leaving_manual_starts_a_fresh_controller() {
        let second = |s: u64| s * 1_000_000;
        let clock = ManualClock::new();
        let mut side = side(&clock);
        // Two seconds of the mission at 100 Hz, its reference running away from the still
        // vehicle: the law adapts.
        for step in 0..200 {
            side.handle_datagram(&state(step * 10_000), plant(), clock.now());
        }
        assert_eq!(side.status().control_errors, 0);
        let adapted = side.latest_step().unwrap().telemetry;
        // Twenty seconds of MANUAL (armed, no control), then HOLD.
        side.set_mode(Mode::Manual);
        for s in 2..25 {
            side.handle_datagram(&state(second(s)), plant(), clock.now());
        }
        side.take_events();
        let control_errors = side.status().control_errors;
        side.set_mode(Mode::Hold);
        side.handle_datagram(&state(second(25)), plant(), clock.now());
        // Integrated over the 23 s since its last step, the gain would jump by about 1e5 here,
        // and the law go on to diverge (a ground-station session saw r_c reach 1e7).
        let events = side.take_events();
        assert!(events.is_empty(), "{events:?}");
        assert_eq!(side.status().control_errors, control_errors);
        let resumed = side.latest_step().unwrap().telemetry;
        // Exactly what a controller that never flew gives at that state.
        let mut fresh = super::tests::side(&clock);
        fresh.set_mode(Mode::Hold);
        fresh.handle_datagram(&state(second(25)), plant(), clock.now());
        let first = fresh.latest_step().unwrap().telemetry;
        assert_eq!(resumed.adaptive_gain, first.adaptive_gain);
        assert_eq!(resumed.adaptation_rate, first.adaptation_rate);
        assert_eq!(resumed.wrench, first.wrench);
        assert_ne!(adapted.adaptive_gain, first.adaptive_gain);
    }

    #[test]
    fn at_the_mission_end_it_holds_the_last_point() {
        use crate::guidance::{GuidanceConfig, MissionItem};
        let clock = ManualClock::new();
        let mut side = side(&clock);
        side.handle_datagram(&state(0), plant(), clock.now());
        // A short mission ending 30 m north of where the vehicle is (at north 0, east 110).
        let items = [MissionItem::Waypoint {
            north_m: 30.0,
            east_m: 110.0,
        }];
        let trajectory = Trajectory::build(
            &items,
            &GuidanceConfig::default(),
            0.0,
            Some(Vector3::new(0.0, 110.0, 0.0)),
        );
        let last_point = trajectory.final_pose();
        let end_s = trajectory.end_time_s();
        side.set_trajectory(trajectory);
        // States a second apart (the link refuses big jumps in time).
        let time = time_usec_from_s;
        let mut t_s = 0.0;
        while t_s + 1.0 < end_s {
            t_s += 1.0;
            side.handle_datagram(&state(time(t_s)), plant(), clock.now());
            assert_eq!(side.mode(), Mode::Mission, "t = {t_s}");
        }
        assert!(!side.mission_completed());
        // Past the end (and past the join onto the trajectory): HOLD at the mission's last
        // point, not where the vehicle is (it never moved in this test).
        while side.mode() == Mode::Mission && t_s < end_s + 100.0 {
            t_s += 1.0;
            side.handle_datagram(&state(time(t_s)), plant(), clock.now());
        }
        assert!(t_s >= end_s, "{t_s} {end_s}");
        let after = t_s;
        assert_eq!(side.mode(), Mode::Hold);
        assert!(side.mission_completed());
        assert_eq!(side.hold_pose(), Some(last_point));
        assert_eq!((last_point[0], last_point[1]), (30.0, 110.0));
        side.handle_datagram(&state(time(after + 1.0)), plant(), clock.now());
        let step = side.latest_step().unwrap();
        assert_eq!(step.output.guidance.reference.eta, last_point);
        assert_eq!(
            side.status().heartbeat().custom_mode,
            Mode::Hold.custom_mode()
        );
        // A new mode clears it.
        side.set_mode(Mode::Manual);
        assert!(!side.mission_completed());
    }

    #[test]
    fn shutdown_sends_zero_stamped_with_the_last_state() {
        let clock = ManualClock::new();
        let mut side = side(&clock);
        side.handle_datagram(&state(7000), plant(), clock.now());
        let bytes = side.shutdown().to_vec();
        assert_eq!(setpoints(&bytes), vec![(7000, [0.0; 16])]);
        assert!(!side.is_armed());
    }
}
