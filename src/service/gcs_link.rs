//! The GCS link's edge in the service: binding its socket, the [`VehicleControl`] adapter over the
//! [`VehicleSide`], and the mission runner (which item of the stored mission is being flown).
//!
//! It is one part of the service's driver on the one event loop (`crate::udp_loop`), which
//! owns its socket (the second, after the vehicle link's) and sends what it queues. The control
//! path never encodes telemetry: the GCS part reads the vehicle side's latest state and step
//! when its own deadline comes, and encodes there.
//!
//! Two wire-level layers sit here, between the socket and the state machine: MAVLink 2
//! signing ([`crate::signing`]: refused frames never reach the state machine, everything sent
//! is signed) and the flight log ([`crate::tlog`]: frames as they travelled, signed ones
//! signed).

use std::net::SocketAddr;
use std::sync::Arc;

use nalgebra::Vector3;
use tokio::net::UdpSocket;

use crate::service::persist::{Persistence, Settled};
use crate::service::vehicle_side::{Mode, VehicleEvent, VehicleSide};
use crate::signing::{LinkSigning, SetupOutcome};
use crate::state::{StateDir, StateError};
use crate::tlog::{unix_time_usec, Tlog};
use auvpilot_core::clock::MonoTime;
use auvpilot_core::gcs::modes::FlightMode;
use auvpilot_core::gcs::params::{FailsafeSettings, Tunables};
use auvpilot_core::gcs::telemetry::{MissionProgress, VehicleSnapshot};
use auvpilot_core::gcs::{Datagrams, Gcs, GcsConfig, Refusal, VehicleControl};
use auvpilot_core::guidance::{GuidanceConfig, MissionItem, Motion, Trajectory};
use auvpilot_dialect::auvpilot::MavSeverity;
use auvpilot_dialect::codec::wall_clock_timestamp;
use std::time::Duration;

/// Which mission the vehicle flies and where it is in it.
#[derive(Debug, Clone)]
pub struct MissionRunner {
    items: Arc<[MissionItem]>,
    guidance: GuidanceConfig,
    progress: MissionProgress,
    /// State time the current run started at (steps before it belong to something else).
    run_start_usec: u64,
}

impl MissionRunner {
    pub fn new(guidance: GuidanceConfig) -> Self {
        MissionRunner {
            items: Arc::from(Vec::new()),
            guidance,
            progress: MissionProgress::default(),
            run_start_usec: 0,
        }
    }

    /// Flies the stored mission from item `seq`, joined from the vehicle's current pose and
    /// velocity (the guidance's [`Trajectory::build_from_motion`]); the trajectory holds the
    /// last pose at the end.
    fn start(&mut self, side: &mut VehicleSide, seq: u16) -> Result<(), Refusal> {
        let from = usize::from(seq);
        if from >= self.items.len() {
            return Err(Refusal::denied(format!(
                "mission start refused: item {seq} of {} does not exist",
                self.items.len()
            )));
        }
        let Some(state) = side.latest_state().copied() else {
            return Err(Refusal::temporarily_rejected(
                "mission start refused: no vehicle state yet",
            ));
        };
        // From any state (at rest, moving, the wrong way): the guidance joins the mission
        // from the vehicle's pose and velocity, within its acceleration and yaw limits.
        let motion = Motion {
            eta_ned: Vector3::new(state.north_m, state.east_m, state.yaw_rad),
            eta_dot_ned: Vector3::new(
                state.north_velocity_m_s,
                state.east_velocity_m_s,
                state.yaw_rate_rad_s,
            ),
        };
        let trajectory = Trajectory::build_from_motion(
            &self.items[from..],
            &self.guidance,
            state.time_s(),
            &motion,
        );
        side.set_trajectory(trajectory);
        self.progress = MissionProgress {
            run: self.progress.run.wrapping_add(1).max(1),
            start_seq: seq,
            current_seq: seq,
            finished: false,
        };
        self.run_start_usec = state.time_usec;
        Ok(())
    }

    /// Whether a mission was started from the ground (MISSION_START, AUTO, arming in
    /// MISSION): from then on the vehicle flies the stored mission, not the scenario's.
    pub fn started_from_ground(&self) -> bool {
        self.progress.run > 0
    }

    fn observe(&mut self, side: &VehicleSide) {
        let flying = side.mode() == Mode::Mission || side.mission_completed();
        if !flying || self.progress.run == 0 {
            return;
        }
        if let Some(step) = side.latest_step() {
            if step.sample.time_usec >= self.run_start_usec {
                self.progress.observe(&step.output.guidance);
            }
        }
    }
}

/// The GCS's view of the vehicle side for the length of one call.
struct Control<'a> {
    side: &'a mut VehicleSide,
    runner: &'a mut MissionRunner,
}

impl VehicleControl for Control<'_> {
    fn set_armed(&mut self, armed: bool) -> Result<(), Refusal> {
        if !armed {
            self.side.disarm();
            return Ok(());
        }
        let was_armed = self.side.is_armed();
        self.side
            .arm()
            .map_err(|denied| Refusal::temporarily_rejected(format!("arming refused: {denied}")))?;
        if !was_armed && self.side.mode() == Mode::Mission && !self.runner.progress.finished {
            // Armed in MISSION: fly on from where the vehicle is now, not from where the
            // trajectory went while it was disarmed.
            let seq = self.runner.progress.current_seq;
            self.runner.start(self.side, seq)?;
        }
        Ok(())
    }

    fn set_mode(&mut self, mode: FlightMode) -> Result<(), Refusal> {
        match mode {
            FlightMode::Hold => self.side.hold_here(),
            other => self.side.set_mode(other),
        }
        Ok(())
    }

    fn set_mission(&mut self, items: Arc<[MissionItem]>) {
        self.runner.items = items;
    }

    fn start_mission(&mut self, seq: u16) -> Result<(), Refusal> {
        self.runner.start(self.side, seq)
    }

    fn apply_tunables(&mut self, tunables: &Tunables) {
        self.side.set_controller_config(&tunables.controller);
        self.side
            .set_state_timeout(std::time::Duration::from_secs_f64(
                tunables.failsafe.state_timeout_s,
            ));
    }
}

/// Datagrams of one call, held (see [`GcsEdge::dispatch`]).
struct Held {
    /// The change they acknowledge, until it is durable (`None`: free to leave).
    ticket: Option<u64>,
    datagrams: Datagrams,
}

/// The GCS link of a running service.
pub struct GcsEdge {
    gcs: Gcs,
    runner: MissionRunner,
    /// Signed and logged, for the loop to send ([`GcsEdge::take_outgoing`]).
    outgoing: Datagrams,
    pub send_errors: u64,
    signing: Option<LinkSigning>,
    tlog: Option<Tlog>,
    tlog_vehicle_link: bool,
    /// Refusals already logged, and when the log may speak next.
    signing_logged: (u64, MonoTime),
    persistence: Option<Persistence>,
    /// Datagrams waiting for a change of theirs to be durable, or for ones before them (in the
    /// order the state machine produced them).
    held: std::collections::VecDeque<Held>,
    /// Whether "first vehicle state" was said (commands that need a pose work from then on).
    state_announced: bool,
    /// The vehicle's depth as the vehicle link reports it (ArduSub), for telemetry.
    depth_m: Option<f64>,
}

impl GcsEdge {
    /// Binds `config.listen` (the socket is the event loop's); `tunables` start from the
    /// service's configuration.
    pub async fn bind(
        config: GcsConfig,
        controller: &auvpilot_core::control::ControllerConfig,
        guidance: &GuidanceConfig,
        failsafe: FailsafeSettings,
        now: MonoTime,
    ) -> std::io::Result<(GcsEdge, UdpSocket)> {
        let signing = match &config.signing {
            Some(settings) => Some(
                LinkSigning::open(
                    settings,
                    config.system_id,
                    auvpilot_core::gcs::COMPONENT_ID,
                    wall_clock_timestamp(),
                )
                .map_err(std::io::Error::other)?,
            ),
            None => None,
        };
        let tlog = config.tlog.as_deref().map(Tlog::create).transpose()?;
        let tlog_vehicle_link = config.tlog_vehicle_link;
        let socket = UdpSocket::bind(config.listen)
            .await
            .map_err(super::bind_error("GCS link", config.listen))?;
        let tunables = Tunables {
            controller: controller.clone(),
            telemetry: config.telemetry.clone(),
            failsafe,
        };
        let edge = GcsEdge {
            gcs: Gcs::new(config, tunables, now),
            runner: MissionRunner::new(guidance.clone()),
            outgoing: Datagrams::new(),
            send_errors: 0,
            signing,
            tlog,
            tlog_vehicle_link,
            signing_logged: (0, now),
            persistence: None,
            held: std::collections::VecDeque::new(),
            state_announced: false,
            depth_m: None,
        };
        Ok((edge, socket))
    }

    /// The configuration's mission as the stored one, for a vehicle that starts flying it
    /// (`start.mode = "mission"`): listed to the ground, resumed when armed, restarted by
    /// MISSION_START like an uploaded mission (with none stored, ARM was refused "item 0 of 0
    /// does not exist" while the vehicle armed and flew it). A persisted mission replaces it.
    pub fn seed_mission(&mut self, items: &[MissionItem]) {
        let mission = auvpilot_core::gcs::mission::Mission::from_items(items);
        self.runner.items = mission.items.clone();
        let tunables = self.gcs.tunables().clone();
        self.gcs.restore(tunables, Some(mission));
    }

    /// Keeps parameters and the mission in `dir` from now on, and starts from what it holds:
    /// persisted parameters over the configuration's, and a persisted mission instead of the
    /// configuration's (flown at once when the vehicle starts in MISSION; an empty one, cleared
    /// from the ground, makes such a start a HOLD).
    pub fn restore_state(
        &mut self,
        dir: StateDir,
        side: &mut VehicleSide,
    ) -> Result<(), StateError> {
        let (persistence, restored) = Persistence::restore(dir, &mut self.gcs)?;
        self.persistence = Some(persistence);
        let tunables = self.gcs.tunables().clone();
        let mut control = Control {
            side,
            runner: &mut self.runner,
        };
        control.apply_tunables(&tunables);
        if let Some(items) = restored.mission {
            self.runner.items = items.clone();
            if side.mode() == Mode::Mission {
                if items.is_empty() {
                    tracing::warn!("state: the stored mission is empty: holding instead");
                    side.hold_here();
                } else {
                    side.set_trajectory(Trajectory::build(
                        &items,
                        &self.runner.guidance,
                        0.0,
                        None,
                    ));
                }
            }
        }
        Ok(())
    }

    /// What one call of the state machine produced: sent at once, unless it changed a record
    /// (then held until the writer reports the record durable) or something before it is held
    /// (then kept behind it, in order).
    fn dispatch(&mut self, out: Datagrams) {
        let changes = self.gcs.take_changes();
        let ticket = match self.persistence.as_mut() {
            Some(persistence) if !changes.is_empty() => {
                Some(persistence.submit(changes, &self.gcs))
            }
            _ => None,
        };
        if ticket.is_none() && self.held.is_empty() {
            self.send(out);
        } else {
            self.held.push_back(Held {
                ticket,
                datagrams: out,
            });
        }
    }

    /// The writer's reports: the acknowledgements of durable changes leave; changes the disk
    /// refused are undone (the vehicle side with them) and answered as refused.
    pub fn on_persisted(&mut self, side: &mut VehicleSide) {
        let Some(persistence) = self.persistence.as_mut() else {
            return;
        };
        for settled in persistence.settle() {
            match settled {
                Settled::Durable(ticket) => self.answer(ticket, None),
                Settled::Refused {
                    refused,
                    kept,
                    cause,
                } => {
                    let mut all = auvpilot_core::gcs::Changes::default();
                    for (_, changes) in &refused {
                        all.extend(changes);
                    }
                    let mut control = Control {
                        side: &mut *side,
                        runner: &mut self.runner,
                    };
                    self.gcs.restore_kept(&kept, &all, &mut control);
                    for (ticket, changes) in refused {
                        let answer = self.gcs.refuse(&changes, &cause);
                        self.answer(ticket, Some(answer));
                    }
                }
            }
        }
        while self.held.front().is_some_and(|held| held.ticket.is_none()) {
            if let Some(held) = self.held.pop_front() {
                self.send(held.datagrams);
            }
        }
    }

    /// The held datagrams of `ticket` may leave (replaced by `instead` when refused).
    fn answer(&mut self, ticket: u64, instead: Option<Datagrams>) {
        if let Some(held) = self.held.iter_mut().find(|h| h.ticket == Some(ticket)) {
            held.ticket = None;
            if let Some(instead) = instead {
                held.datagrams = instead;
            }
        }
    }

    /// Notified when the state writer has reports for [`GcsEdge::on_persisted`] (`None`:
    /// nothing persists).
    pub fn waker(&self) -> Option<Arc<tokio::sync::Notify>> {
        self.persistence.as_ref().map(Persistence::waker)
    }

    /// Binds the GCS link of a run: the scenario's gains and guidance as the starting
    /// parameters, the vehicle link's state timeout as the failsafe setting (what `serve` and
    /// the real-time SITL both do).
    pub async fn bind_for_run(
        config: GcsConfig,
        autopilot: &crate::config::AutopilotScenario,
        link: &crate::service::config::LinkSettings,
        gcs_failsafe: &auvpilot_core::gcs::failsafe::GcsLinkFailsafe,
        now: MonoTime,
    ) -> std::io::Result<(GcsEdge, UdpSocket)> {
        let failsafe = FailsafeSettings {
            state_timeout_s: link.state_timeout.as_secs_f64(),
            link: gcs_failsafe.clone(),
        };
        Self::bind(
            config,
            &autopilot.controller,
            &autopilot.guidance,
            failsafe,
            now,
        )
        .await
    }

    /// The link's signing, when on.
    pub fn signing(&self) -> Option<&LinkSigning> {
        self.signing.as_ref()
    }

    /// A vehicle-link datagram, in or out, for the flight log (with `tlog_vehicle_link`).
    pub fn log_vehicle_link(&mut self, bytes: &[u8]) {
        if let (Some(tlog), true) = (&mut self.tlog, self.tlog_vehicle_link) {
            tlog.record_datagram(unix_time_usec(), bytes);
        }
    }

    pub fn gcs(&self) -> &Gcs {
        &self.gcs
    }

    /// The mission runner (which mission is flown, and since when).
    pub fn runner(&self) -> &MissionRunner {
        &self.runner
    }

    /// Watch a geofence from now on.
    pub fn set_fence(&mut self, fence: Option<auvpilot_core::gcs::fence::Fence>) {
        self.gcs.set_fence(fence);
    }

    fn refresh(&mut self, side: &VehicleSide) {
        if !self.state_announced {
            if let Some(state) = side.latest_state() {
                // Until now MISSION_START is TEMPORARILY_REJECTED (no pose to start from):
                // scripts and test rigs wait for this line (or for LOCAL_POSITION_NED).
                crate::runtime::say(format_args!(
                    "gcs link: first vehicle state at t = {:.3} s",
                    state.time_s()
                ));
                self.state_announced = true;
            }
        }
        self.runner.observe(side);
        let status = side.status();
        let step = side.latest_step();
        let snapshot = VehicleSnapshot {
            state: side.latest_state().copied(),
            armed: status.armed,
            mode: status.mode,
            failsafe: status.failsafe,
            controller_kind: side.controller_config().kind,
            controller: step.map(|s| s.telemetry).unwrap_or_default(),
            mission: self.runner.progress,
            steps: status.counters.states,
            navigation: side.navigation_health(),
            depth_m: self.depth_m,
        };
        self.gcs.on_vehicle_step(&snapshot);
    }

    /// The vehicle link flies the mission items' z (ArduSub's depth hold).
    pub fn set_depth_flown(&mut self, flown: bool) {
        self.gcs.set_depth_flown(flown);
    }

    /// The vehicle's depth (m, down) for telemetry, as the vehicle link last reported it.
    pub fn set_vehicle_depth(&mut self, depth_m: Option<f64>) {
        self.depth_m = depth_m;
    }

    /// The depth (m, down) the mission item being flown asks for: its z in a local frame (down),
    /// minus its z in a global one (up); `None` when it gives none or no mission runs.
    pub fn current_item_depth_m(&self) -> Option<f64> {
        let progress = &self.runner.progress;
        if progress.run == 0 {
            return None;
        }
        let stored = self
            .gcs
            .mission()
            .raw
            .get(usize::from(progress.current_seq))?;
        let z = f64::from(auvpilot_core::gcs::mission::depth_ignored(&stored.raw)?);
        let local = stored.raw.frame == auvpilot_core::gcs::mission::FRAME_LOCAL_NED;
        Some(if local { z } else { -z })
    }

    /// How many ground stations have been heard (and not expired).
    pub fn heard_peers(&self) -> usize {
        self.gcs
            .peers()
            .iter()
            .filter(|peer| peer.last_heard.is_some())
            .count()
    }

    /// The datagram just received from `from`.
    pub fn on_datagram(
        &mut self,
        received: &[u8],
        from: SocketAddr,
        side: &mut VehicleSide,
        now: MonoTime,
    ) {
        self.refresh(side);
        let mut control = Control {
            side,
            runner: &mut self.runner,
        };
        let inbound = self.signing.as_mut().map(|signing| {
            signing.inbound(received, wall_clock_timestamp(), control.side.is_armed())
        });
        let bytes = inbound
            .as_ref()
            .map_or(received, |inbound| &inbound.accepted[..]);
        if let Some(tlog) = &mut self.tlog {
            tlog.record_datagram(unix_time_usec(), bytes);
        }
        let mut out = if bytes.is_empty() && inbound.is_some() {
            Datagrams::new() // everything was refused: the state machine hears nothing
        } else {
            self.gcs.on_datagram(bytes, from, now, &mut control)
        };
        for outcome in inbound.map(|inbound| inbound.setup).unwrap_or_default() {
            let (severity, text) = match outcome {
                SetupOutcome::Applied => (
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    "signing key changed by SETUP_SIGNING".to_string(),
                ),
                SetupOutcome::Refused(why) => (MavSeverity::MAV_SEVERITY_WARNING, why),
            };
            self.gcs.statustext(severity, &text, &mut out);
        }
        self.dispatch(out);
    }

    /// The GCS timers (streams, retries, peer expiry).
    pub fn on_tick(&mut self, side: &mut VehicleSide, now: MonoTime) {
        self.refresh(side);
        let mut control = Control {
            side,
            runner: &mut self.runner,
        };
        let out = self.gcs.on_tick(now, &mut control);
        self.dispatch(out);
        self.log_signing(now);
        if let Some(tlog) = &mut self.tlog {
            tlog.flush_if_due(now);
        }
    }

    /// When the flight log must be flushed next (`None`: no log, or nothing waits).
    pub fn tlog_flush_due(&self) -> Option<MonoTime> {
        self.tlog.as_ref().and_then(Tlog::flush_due)
    }

    /// The refusal counters, when they changed (at most once a second).
    fn log_signing(&mut self, now: MonoTime) {
        let Some(signing) = &self.signing else {
            return;
        };
        let rejected = signing.stats().rejected();
        let (logged, next) = self.signing_logged;
        if rejected != logged && now >= next {
            tracing::warn!("gcs link signing refused frames: {}", signing.stats());
            self.signing_logged = (rejected, now + Duration::from_secs(1));
        }
    }

    /// Vehicle events (failsafe, control errors) as STATUSTEXT.
    pub fn on_events(&mut self, events: &[VehicleEvent]) {
        let mut out = Datagrams::new();
        for event in events {
            let severity = match event {
                VehicleEvent::FailsafeCleared { .. } => MavSeverity::MAV_SEVERITY_NOTICE,
                _ => MavSeverity::MAV_SEVERITY_CRITICAL,
            };
            self.gcs.statustext(severity, &event.to_string(), &mut out);
        }
        self.send(out);
    }

    /// One STATUSTEXT to every ground station (the ArduSub session's reports).
    pub fn statustext(&mut self, severity: MavSeverity, text: &str) {
        let mut out = Datagrams::new();
        self.gcs.statustext(severity, text, &mut out);
        self.send(out);
    }

    /// The GCS timers' next deadline, or the flight log's flush when that comes first.
    pub fn next_deadline(&self, now: MonoTime) -> MonoTime {
        let timers = self.gcs.next_deadline(now);
        self.tlog_flush_due().map_or(timers, |due| timers.min(due))
    }

    /// Signs and logs `datagrams`, and queues them for the loop (which never waits on a
    /// ground station: a full socket buffer drops the frame, counted in `send_errors`).
    fn send(&mut self, datagrams: Datagrams) {
        let (timestamp, unix_usec) = (wall_clock_timestamp(), unix_time_usec());
        for (to, mut bytes) in datagrams {
            if let Some(signing) = &mut self.signing {
                signing.outbound(&mut bytes, timestamp);
            }
            if let Some(tlog) = &mut self.tlog {
                tlog.record(unix_usec, &bytes);
            }
            self.outgoing.push((to, bytes));
        }
    }

    /// What to send since the last call, emptied by the call.
    pub fn take_outgoing(&mut self) -> Datagrams {
        std::mem::take(&mut self.outgoing)
    }
}

impl Drop for GcsEdge {
    /// The final counters in the log; the signing timestamp stored; the flight log flushed.
    fn drop(&mut self) {
        if let Some(signing) = &mut self.signing {
            signing.flush();
            let setup = signing.setup_stats();
            tracing::warn!(
                "gcs link signing: {}; setup_applied={} setup_refused_unsigned={} setup_refused_armed={} setup_refused_other={}",
                signing.stats(),
                setup.applied,
                setup.refused_unsigned,
                setup.refused_armed,
                setup.refused_other
            );
        }
        if let Some(tlog) = &mut self.tlog {
            tlog.flush();
            tracing::info!("tlog {}: {} frames", tlog.path().display(), tlog.frames());
        }
    }
}
