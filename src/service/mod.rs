//! The service (`auvpilot serve`): the vehicle side wired to its socket.
//!
//! Sans-IO at the core, sockets at the edge: [`VehicleSide`] is a plain state machine; this
//! module binds the vehicle-link UDP socket on the shared runtime ([`crate::runtime`]:
//! current-thread, so the round trip stays on one core), drives the watchdog and the heartbeat
//! on the side's deadline, logs, and shuts down gracefully (a `watch` channel set by
//! SIGINT/SIGTERM: thrusters to zero, then return).
//!
//! [`run_service`] runs the vehicle side, the GCS link (its own socket) and the ArduSub
//! session as one driver on the one event loop ([`crate::udp_loop`]): same task, same
//! `&mut VehicleSide`, through the methods documented in [`vehicle_side`].

pub mod config;
pub mod gcs_link;
pub mod latency;
pub mod persist;
pub mod writer;

use std::time::Duration;

use tokio::net::UdpSocket;
use tokio::sync::watch;

use crate::ardusub::ArduSubSession;
use crate::udp_loop::{self, Driver, LoopSocket, Outbox};
use auvpilot_core::clock::{Clock, MonoTime, SystemClock};
use auvpilot_core::vehicle_link::LinkCounters;
/// The vehicle side is the core's sans-IO state machine; this module runs it on sockets.
pub use auvpilot_core::vehicle_side;
use auvpilot_dialect::auvpilot::MavSeverity;
use config::{LinkSettings, LoadedServiceConfig};
use latency::{LatencyHistogram, LatencySummary};
pub use vehicle_side::{InstantRecord, StepRecord, VehicleEvent, VehicleSide};

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// The OS error as it is: where it happened is in the message of the I/O call that failed
    /// (see [`bind_error`]); a prefix here would be wrong for the other calls.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error("setting up the pilot: {0}")]
    Setup(String),
    #[error(transparent)]
    State(#[from] crate::state::StateError),
}

/// Sees every control step of the service (the SITL runner records its report from here; the
/// GCS link could feed telemetry from here). Called before the setpoint leaves.
pub trait StepObserver {
    fn on_step(&mut self, record: &StepRecord);

    /// A control instant of the navigation loop answered (a lockstep tick), flown or not:
    /// `step` is its control step when one ran.
    fn on_instant(&mut self, _instant: &InstantRecord, _step: Option<&StepRecord>) {}
}

impl StepObserver for () {
    fn on_step(&mut self, _record: &StepRecord) {}
}

/// What a run of the vehicle link did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkReport {
    pub counters: LinkCounters,
    /// Receive-to-setpoint time of each control step, on the service's monotonic clock.
    pub latency: LatencySummary,
    pub control_steps: u64,
    pub control_errors: u64,
    pub send_errors: u64,
}

impl std::fmt::Display for LinkReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} control steps; {}; link: {}; send_errors={} control_errors={}",
            self.control_steps, self.latency, self.counters, self.send_errors, self.control_errors
        )
    }
}

/// Builds the vehicle side a loaded configuration describes, with its watchdog started at `now`.
pub fn vehicle_side_for(
    loaded: &LoadedServiceConfig,
    now: MonoTime,
) -> Result<VehicleSide, ServiceError> {
    // The same construction as the SITL runner's, so that a UDP run flies the very same pilot.
    let pilot =
        (loaded.scenario.pilot()).map_err(|error| ServiceError::Setup(error.to_string()))?;
    let navigator = crate::sitl::realistic::navigator_for(
        loaded.scenario.autopilot.navigation,
        &loaded.scenario.vehicle,
        pilot.allocation.clone(),
    );
    let nav = auvpilot_core::nav::nav_loop::NavLoop::new(navigator, loaded.link.control_rate_hz);
    let mut side = VehicleSide::new(
        pilot,
        loaded.scenario.autopilot.controller.clone(),
        &loaded.link,
        loaded.config.start.armed,
        loaded.config.start.mode,
        now,
    )
    .with_navigation(nav);
    if let Some(path) = &loaded.link.signing_key_file {
        let signing = auvpilot_dialect::codec::Signing::strict_from_key_file(path)
            .map_err(ServiceError::Setup)?;
        side.set_signing(Some(std::sync::Arc::new(signing)));
    }
    Ok(side)
}

/// The ArduSub session a loaded configuration asks for (`vehicle_link.protocol = "ardusub"`),
/// with its joystick map from `[vehicle_link.ardusub]` or the vehicle file.
pub fn ardusub_session_for(
    loaded: &LoadedServiceConfig,
    now: MonoTime,
) -> Result<Option<ArduSubSession>, ServiceError> {
    let link = &loaded.config.vehicle_link;
    if link.protocol != crate::ardusub::Protocol::Ardusub {
        return Ok(None);
    }
    let config = link.ardusub.clone();
    let full_scale = match config.full_scale {
        Some(scale) => scale,
        None => {
            crate::ardusub::FullScale::for_vehicle(&loaded.scenario.vehicle).map_err(|error| {
                ServiceError::Setup(format!(
                    "vehicle_link.ardusub.full_scale: not given, and {error}"
                ))
            })?
        }
    };
    let map = crate::ardusub::JoystickMap {
        gain: config.joystick_gain,
        full_scale,
        curve: loaded
            .scenario
            .vehicle
            .thrust_curve
            .clone()
            .unwrap_or_default(),
    };
    tracing::info!(
        gain = map.gain,
        surge_n = ?full_scale.surge_n,
        sway_n = ?full_scale.sway_n,
        yaw_nm = ?full_scale.yaw_nm,
        "ardusub protocol: MANUAL_CONTROL full scale"
    );
    Ok(Some(ArduSubSession::new(
        config,
        map,
        loaded.link.plant,
        now,
    )))
}

/// Runtime knobs of [`run_service`].
#[derive(Debug, Clone, Default)]
pub struct RuntimeOptions {
    /// A status line in the log this often.
    pub status_interval: Option<Duration>,
}

impl RuntimeOptions {
    pub fn from_link(link: &LinkSettings) -> Self {
        RuntimeOptions {
            status_interval: link.status_interval,
        }
    }
}

/// The service's sockets on the event loop, in its priority order: a vehicle-link datagram is
/// handled before a ground station's when both are ready.
const VEHICLE_SOCKET: usize = 0;
const GCS_SOCKET: usize = 1;

/// The GCS link of a running service: its edge and its socket.
pub struct GcsLink {
    pub edge: gcs_link::GcsEdge,
    pub socket: UdpSocket,
}

/// What a run's GCS link starts from.
pub struct GcsStart<'a> {
    pub autopilot: &'a crate::config::AutopilotScenario,
    pub link: &'a LinkSettings,
    pub failsafe: &'a auvpilot_core::gcs::failsafe::GcsLinkFailsafe,
    /// The configuration's geofence (a persisted one wins).
    pub fence: Option<auvpilot_core::gcs::fence::Fence>,
    /// Where parameters and the mission persist (`None`: nowhere).
    pub state: Option<crate::state::StateDir>,
}

impl GcsLink {
    /// Binds `config.listen` and starts from `start` (then from what its state directory
    /// keeps), as `serve` and the real-time SITL both do.
    pub async fn open(
        config: auvpilot_core::gcs::GcsConfig,
        start: GcsStart<'_>,
        side: &mut VehicleSide,
        now: MonoTime,
    ) -> Result<GcsLink, ServiceError> {
        let (mut edge, socket) = gcs_link::GcsEdge::bind_for_run(
            config,
            start.autopilot,
            start.link,
            start.failsafe,
            now,
        )
        .await?;
        edge.set_fence(start.fence);
        if side.mode() == auvpilot_core::vehicle_side::Mode::Mission {
            edge.seed_mission(&start.autopilot.mission.items);
        }
        if let Some(dir) = start.state {
            edge.restore_state(dir, side)?;
        }
        Ok(GcsLink { edge, socket })
    }

    pub fn local_addr(&self) -> std::io::Result<std::net::SocketAddr> {
        self.socket.local_addr()
    }
}

/// Runs the vehicle link on `socket` until `shutdown` turns true (or its sender is dropped):
/// one control step per good state, answered at once; the watchdog and the heartbeat on
/// `clock`. On shutdown it sends zero thrust to the plant, then returns what it did.
///
/// With `gcs`, the GCS link shares the loop (its socket after the vehicle link's, which wins
/// when both are ready), and telemetry is encoded only when the GCS link's deadline comes.
/// With `ardusub`, the vehicle link speaks to ArduSub ([`crate::ardusub`]): the vehicle side's
/// HIL frames stay unsent and the session's own frames (heartbeat, commands, MANUAL_CONTROL) go
/// out on its deadlines.
#[allow(clippy::too_many_arguments)]
pub async fn run_service<C: Clock, O: StepObserver>(
    socket: &UdpSocket,
    side: &mut VehicleSide,
    clock: &C,
    observer: &mut O,
    shutdown: &mut watch::Receiver<bool>,
    options: &RuntimeOptions,
    gcs: Option<&mut GcsLink>,
    ardusub: Option<&mut ArduSubSession>,
) -> LinkReport {
    let span = tracing::info_span!("vehicle_link", plant = %side.plant());
    let now = clock.now();
    let mut sockets = vec![LoopSocket::waiting(socket)];
    let flies_depth = ardusub
        .as_ref()
        .is_some_and(|session| session.flies_depth());
    let gcs = gcs.map(|GcsLink { edge, socket }| {
        sockets.push(LoopSocket::dropping(socket));
        edge.set_depth_flown(flies_depth);
        Timed::due_at(edge, now)
    });
    let mut driver = ServiceDriver {
        side,
        clock,
        observer,
        gcs,
        ardusub: ardusub.map(|session| Timed::due_at(session, now)),
        log: RuntimeLog::new(now, options),
        latency: LatencyHistogram::new(),
        control_steps: 0,
        send_errors: 0,
    };
    udp_loop::run(span.clone(), &sockets, &mut driver, clock, shutdown).await;
    let report = driver.report();
    span.in_scope(|| tracing::info!("vehicle link stats: {report}"));
    if let Some(session) = driver.ardusub.as_ref().filter(|a| a.part.flies_depth()) {
        let depth = session
            .part
            .depth_m()
            .map_or("none".to_string(), |d| format!("{d:.3}"));
        let target = session.part.target_depth_m();
        span.in_scope(|| tracing::info!("ardusub depth: depth_m={depth} target_m={target:.3}"));
    }
    report
}

/// One control step counted, with its latency from `started` (the datagram's arrival, or the
/// timer's instant) to the setpoint ready.
fn record_step(
    control_steps: &mut u64,
    latency: &mut LatencyHistogram,
    clock: &impl Clock,
    started: MonoTime,
) {
    *control_steps += 1;
    latency.record(clock.now().saturating_since(started));
}

/// A part of the service with its own deadline.
struct Timed<T> {
    part: T,
    due: MonoTime,
}

impl<T> Timed<T> {
    /// Its first timer at once (the first heartbeat, the first telemetry).
    fn due_at(part: T, now: MonoTime) -> Self {
        Timed { part, due: now }
    }
}

/// The service as one driver of the event loop: the vehicle side, with the GCS link and the
/// ArduSub session when on.
struct ServiceDriver<'a, C, O> {
    side: &'a mut VehicleSide,
    clock: &'a C,
    observer: &'a mut O,
    gcs: Option<Timed<&'a mut gcs_link::GcsEdge>>,
    ardusub: Option<Timed<&'a mut ArduSubSession>>,
    log: RuntimeLog,
    latency: LatencyHistogram,
    control_steps: u64,
    /// Vehicle-link datagrams not sent (the GCS link counts its own).
    send_errors: u64,
}

impl<C: Clock, O: StepObserver> ServiceDriver<'_, C, O> {
    fn on_vehicle_datagram(
        &mut self,
        bytes: &[u8],
        from: std::net::SocketAddr,
        received_at: MonoTime,
        out: &mut Outbox,
    ) {
        let side = &mut *self.side;
        let mut gcs = self.gcs.as_mut().map(|gcs| &mut *gcs.part);
        if let Some(edge) = gcs.as_deref_mut() {
            edge.log_vehicle_link(bytes);
        }
        let handled = side.handle_datagram(bytes, from, received_at);
        let step = handled.stepped.then(|| side.latest_step()).flatten();
        if let Some(record) = step {
            self.observer.on_step(record);
        }
        if let (true, Some(instant)) = (handled.instant, side.last_instant()) {
            self.observer.on_instant(instant, step);
        }
        match self.ardusub.as_mut() {
            None if handled.reply => to_plant(side.reply(), side.plant(), gcs.as_deref_mut(), out),
            None => {}
            Some(ardusub) => {
                share_depth(ardusub.part, gcs.as_deref_mut());
                ardusub.part.on_datagram(bytes, from, received_at, side);
                flush_ardusub(ardusub.part, gcs.as_deref_mut(), out);
                ardusub.due = ardusub.part.next_deadline();
            }
        }
        if handled.stepped {
            // Receive to setpoint ready (the loop sends it next).
            record_step(
                &mut self.control_steps,
                &mut self.latency,
                self.clock,
                received_at,
            );
        }
        if handled.accepted {
            forward_events(self.log.events(side), gcs);
        }
    }

    /// Hands what the GCS link queued to the loop.
    fn drain_gcs(&mut self, out: &mut Outbox) {
        if let Some(gcs) = self.gcs.as_mut() {
            for (to, bytes) in gcs.part.take_outgoing() {
                out.push(GCS_SOCKET, to, &bytes);
            }
        }
    }

    fn report(&self) -> LinkReport {
        LinkReport {
            counters: self.side.counters(),
            latency: self.latency.summary(),
            control_steps: self.control_steps,
            control_errors: self.side.status().control_errors,
            send_errors: self.send_errors,
        }
    }
}

impl<C: Clock, O: StepObserver> Driver for ServiceDriver<'_, C, O> {
    fn on_datagram(
        &mut self,
        socket: usize,
        bytes: &[u8],
        from: std::net::SocketAddr,
        now: MonoTime,
        out: &mut Outbox,
    ) {
        match (socket, self.gcs.as_mut()) {
            (VEHICLE_SOCKET, _) => self.on_vehicle_datagram(bytes, from, now, out),
            (_, Some(gcs)) => {
                let heard = gcs.part.heard_peers();
                gcs.part.on_datagram(bytes, from, self.side, now);
                // A ground station heard for the first time missed the ArduSub link's
                // announcements: where it stands goes out again.
                if let (Some(ardusub), true) = (&self.ardusub, gcs.part.heard_peers() > heard) {
                    let summary = ardusub.part.link_summary();
                    gcs.part
                        .statustext(MavSeverity::MAV_SEVERITY_INFO, &summary);
                }
            }
            (_, None) => {}
        }
        if let Some(gcs) = self.gcs.as_mut() {
            // What was just logged is flushed within the flight log's interval.
            if let Some(due) = gcs.part.tlog_flush_due() {
                gcs.due = gcs.due.min(due);
            }
        }
        self.drain_gcs(out);
    }

    fn on_timer(&mut self, now: MonoTime, out: &mut Outbox) {
        let side = &mut *self.side;
        let mut gcs = self.gcs.as_mut();
        let hil = self.ardusub.is_none();
        let polled = side.poll(now);
        if let (true, Some(record)) = (polled.stepped, side.latest_step()) {
            // A control instant on the timer (standard streams): timer to setpoint ready.
            self.observer.on_step(record);
            record_step(&mut self.control_steps, &mut self.latency, self.clock, now);
        }
        if polled.reply && hil {
            to_plant(
                side.reply(),
                side.plant(),
                gcs.as_mut().map(|gcs| &mut *gcs.part),
                out,
            );
        }
        forward_events(
            self.log.events(side),
            gcs.as_mut().map(|gcs| &mut *gcs.part),
        );
        self.log.periodic(now, side);
        if let Some(gcs) = gcs.as_mut().filter(|gcs| now >= gcs.due) {
            gcs.part.on_tick(side, now);
            gcs.due = gcs.part.next_deadline(now);
        }
        if let Some(ardusub) = self.ardusub.as_mut().filter(|ardusub| now >= ardusub.due) {
            share_depth(ardusub.part, gcs.as_mut().map(|gcs| &mut *gcs.part));
            ardusub.part.on_tick(now, side);
            flush_ardusub(ardusub.part, gcs.map(|gcs| &mut *gcs.part), out);
            ardusub.due = ardusub.part.next_deadline();
        }
        self.drain_gcs(out);
    }

    fn next_deadline(&self) -> MonoTime {
        let mut deadline = self.side.next_deadline().min(self.log.next_deadline());
        if let Some(gcs) = &self.gcs {
            deadline = deadline.min(gcs.due);
        }
        if let Some(ardusub) = &self.ardusub {
            deadline = deadline.min(ardusub.due);
        }
        deadline
    }

    /// Thrusters to zero before anything else.
    fn on_shutdown(&mut self, _now: MonoTime, out: &mut Outbox) {
        let side = &mut *self.side;
        let mut gcs = self.gcs.as_mut().map(|gcs| &mut *gcs.part);
        let plant = side.plant();
        match self.ardusub.as_mut() {
            None => to_plant(side.shutdown(), plant, gcs.as_deref_mut(), out),
            Some(ardusub) => {
                ardusub.part.shutdown(side);
                flush_ardusub(ardusub.part, gcs.as_deref_mut(), out);
            }
        }
        forward_events(self.log.events(side), gcs);
        self.drain_gcs(out);
    }

    fn on_send_error(&mut self, socket: usize, _to: std::net::SocketAddr, _error: &std::io::Error) {
        match (socket, self.gcs.as_mut()) {
            (GCS_SOCKET, Some(gcs)) => gcs.part.send_errors += 1,
            _ => self.send_errors += 1,
        }
    }

    /// The state writer's thread (off this loop: the control steps never wait on the disk).
    fn waker(&self) -> Option<std::sync::Arc<tokio::sync::Notify>> {
        self.gcs.as_ref().and_then(|gcs| gcs.part.waker())
    }

    /// The state writer reported: acknowledgements of what is durable leave now.
    fn on_wake(&mut self, _now: MonoTime, out: &mut Outbox) {
        if let Some(gcs) = self.gcs.as_mut() {
            gcs.part.on_persisted(self.side);
        }
        self.drain_gcs(out);
    }
}

fn forward_events(events: Vec<VehicleEvent>, gcs: Option<&mut gcs_link::GcsEdge>) {
    if let (false, Some(edge)) = (events.is_empty(), gcs) {
        edge.on_events(&events);
    }
}

/// A vehicle-link datagram for the plant, also into the GCS link's flight log (when it logs
/// the vehicle link).
fn to_plant(
    bytes: &[u8],
    plant: std::net::SocketAddr,
    gcs: Option<&mut gcs_link::GcsEdge>,
    out: &mut Outbox,
) {
    if let Some(edge) = gcs {
        edge.log_vehicle_link(bytes);
    }
    out.push(VEHICLE_SOCKET, plant, bytes);
}

/// Depth both ways between the ArduSub session and the GCS link: the mission item's z to fly,
/// ArduSub's depth for telemetry.
fn share_depth(session: &mut ArduSubSession, gcs: Option<&mut gcs_link::GcsEdge>) {
    if let Some(edge) = gcs {
        session.set_mission_depth(edge.current_item_depth_m());
        edge.set_vehicle_depth(session.depth_m());
    }
}

/// Queues the ArduSub session's frames and hands its events to the log and the GCS link.
fn flush_ardusub(
    session: &mut ArduSubSession,
    mut gcs: Option<&mut gcs_link::GcsEdge>,
    out: &mut Outbox,
) {
    let bytes = session.take_output();
    if !bytes.is_empty() {
        if let Some(edge) = gcs.as_deref_mut() {
            edge.log_vehicle_link(&bytes);
        }
        out.push(VEHICLE_SOCKET, session.vehicle(), &bytes);
    }
    for event in session.take_events() {
        if event.severity as u32 <= MavSeverity::MAV_SEVERITY_WARNING as u32 {
            tracing::warn!("{}", event.text);
        } else {
            tracing::info!("{}", event.text);
        }
        if let Some(edge) = gcs.as_deref_mut() {
            edge.statustext(event.severity, &event.text);
        }
    }
}

/// The service's log lines: events as they happen, a status line now and then, and the link's
/// counters whenever something was refused (at most once a second).
struct RuntimeLog {
    status_interval: Option<Duration>,
    next_status: MonoTime,
    next_stats: MonoTime,
    rejected: u64,
}

impl RuntimeLog {
    fn new(now: MonoTime, options: &RuntimeOptions) -> Self {
        RuntimeLog {
            status_interval: options.status_interval,
            next_status: now + options.status_interval.unwrap_or(Duration::MAX),
            next_stats: now,
            rejected: 0,
        }
    }

    fn next_deadline(&self) -> MonoTime {
        self.next_status
            .min(self.next_stats + Duration::from_secs(1))
    }

    /// Logs the vehicle side's events and hands them on (to the GCS link's STATUSTEXT).
    fn events(&mut self, side: &mut VehicleSide) -> Vec<VehicleEvent> {
        let events = side.take_events();
        for event in &events {
            match event {
                VehicleEvent::FailsafeCleared { .. } => tracing::info!("{event}"),
                _ => tracing::warn!("{event}"),
            }
        }
        events
    }

    fn periodic(&mut self, now: MonoTime, side: &VehicleSide) {
        let counters = side.counters();
        if now >= self.next_stats && counters.suspicious() != self.rejected {
            self.rejected = counters.suspicious();
            self.next_stats = now + Duration::from_secs(1);
            match side.last_reject() {
                Some(reject) => {
                    tracing::warn!("vehicle link refused input: {counters} (last: {reject})")
                }
                None => tracing::warn!("vehicle link refused input: {counters}"),
            }
        }
        if let Some(interval) = self.status_interval {
            if now >= self.next_status {
                self.next_status = now + interval;
                log_status(side);
            }
        }
    }
}

fn log_status(side: &VehicleSide) {
    let status = side.status();
    let time_s = status
        .state_time_usec
        .map(auvpilot_core::vehicle_link::time_s_from_usec);
    let error = side.latest_step().map(|step| step.telemetry.tracking_error);
    match (time_s, error) {
        (Some(time_s), Some(error)) => tracing::info!(
            "status: t={time_s:.3} armed={} mode={} failsafe={} e_x={:.4} e_y={:.4} e_psi={:.4} states={}",
            status.armed,
            status.mode.name(),
            status.failsafe,
            error[0],
            error[1],
            error[2],
            status.counters.states
        ),
        _ => tracing::info!(
            "status: t={} armed={} mode={} failsafe={} states={}",
            time_s.map_or("none".to_string(), |t| format!("{t:.3}")),
            status.armed,
            status.mode.name(),
            status.failsafe,
            status.counters.states
        ),
    }
}

/// The configuration's geofence, resolved against the GCS link's origin (a fence needs the
/// GCS link).
fn fence_for(
    loaded: &LoadedServiceConfig,
    gcs: Option<&auvpilot_core::gcs::GcsConfig>,
) -> Result<Option<auvpilot_core::gcs::fence::Fence>, ServiceError> {
    match (&loaded.config.fence, gcs) {
        (None, _) => Ok(None),
        (Some(_), None) => Err(ServiceError::Setup(
            "[fence] needs the GCS link ([gcs] or --gcs-listen)".to_string(),
        )),
        (Some(fence), Some(gcs)) => fence
            .resolve(gcs.origin.as_ref())
            .map(Some)
            .map_err(ServiceError::Setup),
    }
}

/// A socket that could not be bound, named with its address and the OS error (once: the error
/// carries no source, so an error chain does not print the OS message twice).
pub fn bind_error(
    socket: &'static str,
    address: std::net::SocketAddr,
) -> impl FnOnce(std::io::Error) -> std::io::Error {
    move |error| std::io::Error::new(error.kind(), format!("{socket} socket {address}: {error}"))
}

/// `auvpilot serve`: binds the vehicle-link socket, prints its address on stdout, and runs
/// until SIGINT/SIGTERM.
pub fn serve(loaded: &LoadedServiceConfig) -> Result<LinkReport, ServiceError> {
    serve_with_gcs(loaded, loaded.config.gcs.clone(), None)
}

/// [`serve`] with the GCS link of `gcs` (`None`: no GCS link), keeping parameters and the
/// mission in `state` (`None`: nothing persists).
pub fn serve_with_gcs(
    loaded: &LoadedServiceConfig,
    gcs: Option<auvpilot_core::gcs::GcsConfig>,
    state: Option<crate::state::StateDir>,
) -> Result<LinkReport, ServiceError> {
    let fence = fence_for(loaded, gcs.as_ref())?;
    crate::runtime::current_thread()?.block_on(async {
        let socket = UdpSocket::bind(loaded.link.bind)
            .await
            .map_err(bind_error("vehicle link", loaded.link.bind))?;
        let clock = SystemClock::new();
        let mut side = vehicle_side_for(loaded, clock.now())?;
        let mut shutdown = crate::runtime::shutdown_on_signals()?;
        crate::runtime::announce(format_args!(
            "vehicle link listening on {}, plant {}",
            socket.local_addr()?,
            loaded.link.plant
        ))?;
        let mut gcs_link = match gcs {
            Some(config) => {
                let start = GcsStart {
                    autopilot: &loaded.scenario.autopilot,
                    link: &loaded.link,
                    failsafe: &loaded.config.failsafe,
                    fence,
                    state,
                };
                let link = GcsLink::open(config, start, &mut side, clock.now()).await?;
                crate::runtime::announce(format_args!(
                    "gcs link listening on {}",
                    link.local_addr()?
                ))?;
                Some(link)
            }
            None => None,
        };
        tracing::info!(
            scenario = %loaded.scenario.name,
            controller = loaded.scenario.autopilot.controller.kind.name(),
            armed = loaded.config.start.armed,
            mode = loaded.config.start.mode.name(),
            "serving"
        );
        let options = RuntimeOptions::from_link(&loaded.link);
        let mut session = ardusub_session_for(loaded, clock.now())?;
        Ok(run_service(
            &socket,
            &mut side,
            &clock,
            &mut (),
            &mut shutdown,
            &options,
            gcs_link.as_mut(),
            session.as_mut(),
        )
        .await)
    })
}
