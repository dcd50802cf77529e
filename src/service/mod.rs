//! The service (`auvpilot serve`): the vehicle side wired to its socket.
//!
//! Sans-IO at the core, sockets at the edge: [`VehicleSide`] is a plain state machine; this
//! module owns the tokio runtime (current-thread: the round trip stays on one core), the
//! vehicle-link UDP socket, the timer that drives the watchdog and the heartbeat, the log, and the
//! graceful shutdown (a `watch` channel set by SIGINT/SIGTERM: thrusters to zero, then return).
//!
//! The GCS link joins as one more branch of the `select!` in [`run_vehicle_link`]'s
//! loop (its own socket, same task, same `&mut VehicleSide`), through the methods documented in
//! [`vehicle_side`].

pub mod config;
pub mod gcs_link;
pub mod latency;
pub mod persist;

use std::io::Write;
use std::time::Duration;

use tokio::net::UdpSocket;
use tokio::sync::watch;
use tracing::Instrument;

use crate::ardusub::ArduSubSession;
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
    #[error("vehicle link socket: {0}")]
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
    /// Receive-to-send time of each control step, on the service's monotonic clock.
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

/// Runtime knobs of [`run_vehicle_link`].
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

/// Runs the vehicle link on `socket` until `shutdown` turns true (or its sender is dropped):
/// one control step per good state, answered at once; the watchdog and the heartbeat on
/// `clock`. On shutdown it sends zero thrust to the plant, then returns what it did.
pub async fn run_vehicle_link<C: Clock, O: StepObserver>(
    socket: &UdpSocket,
    side: &mut VehicleSide,
    clock: &C,
    observer: &mut O,
    shutdown: &mut watch::Receiver<bool>,
    options: &RuntimeOptions,
) -> LinkReport {
    run_service(socket, side, clock, observer, shutdown, options, None, None).await
}

/// [`run_vehicle_link`] with the GCS link on its own socket, in the same task: its datagrams
/// and its timer are branches of the same `select!`, after the vehicle link's (which wins
/// when both are ready), and telemetry is encoded only when the GCS timer fires.
/// With `ardusub`, the vehicle link speaks to ArduSub ([`crate::ardusub`]): the vehicle side's
/// HIL frames stay unsent and the session's own frames (heartbeat, commands, MANUAL_CONTROL) go
/// out on its timer.
#[allow(clippy::too_many_arguments)]
pub async fn run_service<C: Clock, O: StepObserver>(
    socket: &UdpSocket,
    side: &mut VehicleSide,
    clock: &C,
    observer: &mut O,
    shutdown: &mut watch::Receiver<bool>,
    options: &RuntimeOptions,
    gcs: Option<&mut gcs_link::GcsEdge>,
    ardusub: Option<&mut ArduSubSession>,
) -> LinkReport {
    // Instrumented, not entered: the span covers this future's polls only, so that what runs
    // beside it in the same task (the simulator in the UDP SITL) logs under its own name.
    let span = tracing::info_span!("vehicle_link", plant = %side.plant());
    service_loop(
        socket, side, clock, observer, shutdown, options, gcs, ardusub,
    )
    .instrument(span)
    .await
}

/// The loop of [`run_service`], inside its span.
#[allow(clippy::too_many_arguments)]
async fn service_loop<C: Clock, O: StepObserver>(
    socket: &UdpSocket,
    side: &mut VehicleSide,
    clock: &C,
    observer: &mut O,
    shutdown: &mut watch::Receiver<bool>,
    options: &RuntimeOptions,
    mut gcs: Option<&mut gcs_link::GcsEdge>,
    mut ardusub: Option<&mut ArduSubSession>,
) -> LinkReport {
    let plant = side.plant();
    let mut buffer = vec![0u8; 65_536];
    let mut latency = LatencyHistogram::new();
    let mut send_errors = 0u64;
    let mut control_steps = 0u64;
    let mut log = RuntimeLog::new(clock.now(), options);
    // The first poll sends the first heartbeat, which tells the plant where we are.
    let mut armed_deadline = clock.now();
    let sleep = tokio::time::sleep(Duration::ZERO);
    tokio::pin!(sleep);
    let gcs_sleep = tokio::time::sleep(Duration::ZERO);
    tokio::pin!(gcs_sleep);
    let ardusub_sleep = tokio::time::sleep(Duration::ZERO);
    tokio::pin!(ardusub_sleep);
    let hil = ardusub.is_none();
    loop {
        if *shutdown.borrow() {
            break;
        }
        let mut fired = false;
        tokio::select! {
            biased;
            changed = shutdown.changed() => {
                if changed.is_err() || *shutdown.borrow() {
                    break;
                }
            }
            () = &mut sleep => {
                fired = true;
                let now = clock.now();
                if side.poll(now) && hil {
                    log_vehicle_link(&mut gcs, side.reply());
                    send(socket, side.reply(), plant, &mut send_errors).await;
                }
                forward_events(log.events(side), &mut gcs);
                log.periodic(now, side);
            }
            received = socket.recv_from(&mut buffer) => match received {
                Ok((len, source)) => {
                    let received_at = clock.now();
                    if let Some(edge) = gcs.as_deref_mut() {
                        edge.log_vehicle_link(&buffer[..len]);
                    }
                    let handled = side.handle_datagram(&buffer[..len], source, received_at);
                    if handled.stepped {
                        if let Some(record) = side.latest_step() {
                            observer.on_step(record);
                        }
                    }
                    if let (true, Some(instant)) = (handled.instant, side.last_instant()) {
                        observer.on_instant(instant, handled.stepped.then(|| side.latest_step()).flatten());
                    }
                    if handled.reply && hil {
                        log_vehicle_link(&mut gcs, side.reply());
                        send(socket, side.reply(), plant, &mut send_errors).await;
                    }
                    if let Some(session) = ardusub.as_deref_mut() {
                        session.on_datagram(&buffer[..len], source, received_at, side);
                        flush_ardusub(socket, session, &mut send_errors, &mut gcs).await;
                        let wait = session.next_deadline().saturating_since(clock.now());
                        ardusub_sleep.as_mut().reset(tokio::time::Instant::now() + wait);
                    }
                    if handled.stepped {
                        control_steps += 1;
                        latency.record(clock.now().saturating_since(received_at));
                    }
                    if handled.accepted {
                        forward_events(log.events(side), &mut gcs);
                    }
                }
                // Errors on receive (an ICMP error reported late, a signal) are never fatal.
                Err(error) => tracing::debug!(%error, "receive failed"),
            },
            received = gcs_recv(&mut gcs) => match received {
                Ok((len, source)) => {
                    if let Some(edge) = gcs.as_deref_mut() {
                        edge.on_datagram(len, source, side, clock.now());
                    }
                }
                Err(error) => tracing::debug!(%error, "gcs receive failed"),
            },
            () = &mut gcs_sleep, if gcs.is_some() => {
                let now = clock.now();
                if let Some(edge) = gcs.as_deref_mut() {
                    edge.on_tick(side, now);
                    let wait = edge.next_deadline(now).saturating_since(clock.now());
                    gcs_sleep.as_mut().reset(tokio::time::Instant::now() + wait);
                }
            }
            () = &mut ardusub_sleep, if !hil => {
                if let Some(session) = ardusub.as_deref_mut() {
                    session.on_tick(clock.now(), side);
                    flush_ardusub(socket, session, &mut send_errors, &mut gcs).await;
                    let wait = session.next_deadline().saturating_since(clock.now());
                    ardusub_sleep.as_mut().reset(tokio::time::Instant::now() + wait);
                }
            }
        }
        // Re-arm the timer when it fired or when its work moved earlier; the watchdog deadline
        // moves later with every state, which costs one spurious wake-up per timeout at most.
        let next = side.next_deadline().min(log.next_deadline());
        if fired || next < armed_deadline {
            armed_deadline = next;
            let wait = next.saturating_since(clock.now());
            sleep.as_mut().reset(tokio::time::Instant::now() + wait);
        }
    }
    // Thrusters to zero before anything else.
    let zero = side.shutdown().to_vec();
    match ardusub {
        None => {
            log_vehicle_link(&mut gcs, &zero);
            send(socket, &zero, plant, &mut send_errors).await;
        }
        Some(session) => {
            session.shutdown(side);
            flush_ardusub(socket, session, &mut send_errors, &mut gcs).await;
        }
    }
    forward_events(log.events(side), &mut gcs);
    let report = LinkReport {
        counters: side.counters(),
        latency: latency.summary(),
        control_steps,
        control_errors: side.status().control_errors,
        send_errors,
    };
    tracing::info!("vehicle link stats: {report}");
    report
}

fn forward_events(events: Vec<VehicleEvent>, gcs: &mut Option<&mut gcs_link::GcsEdge>) {
    if let (false, Some(edge)) = (events.is_empty(), gcs.as_deref_mut()) {
        edge.on_events(&events);
    }
}

/// A vehicle-link datagram for the GCS link's flight log (when it logs the vehicle link).
fn log_vehicle_link(gcs: &mut Option<&mut gcs_link::GcsEdge>, bytes: &[u8]) {
    if let Some(edge) = gcs.as_deref_mut() {
        edge.log_vehicle_link(bytes);
    }
}

/// Sends the ArduSub session's frames and hands its events to the log and the GCS link.
async fn flush_ardusub(
    socket: &UdpSocket,
    session: &mut ArduSubSession,
    errors: &mut u64,
    gcs: &mut Option<&mut gcs_link::GcsEdge>,
) {
    let bytes = session.take_output();
    if !bytes.is_empty() {
        send(socket, &bytes, session.vehicle(), errors).await;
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

/// The GCS socket's next datagram; never, without a GCS link.
async fn gcs_recv(
    gcs: &mut Option<&mut gcs_link::GcsEdge>,
) -> std::io::Result<(usize, std::net::SocketAddr)> {
    match gcs.as_deref_mut() {
        Some(edge) => edge.recv().await,
        None => std::future::pending().await,
    }
}

async fn send(socket: &UdpSocket, bytes: &[u8], to: std::net::SocketAddr, errors: &mut u64) {
    if let Err(error) = socket.send_to(bytes, to).await {
        *errors += 1;
        tracing::debug!(%to, %error, "send failed");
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
    let time_s = status.state_time_usec.map(|t| t as f64 / 1e6);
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
    let fence = match (&loaded.config.fence, &gcs) {
        (None, _) => None,
        (Some(_), None) => {
            return Err(ServiceError::Setup(
                "[fence] needs the GCS link ([gcs] or --gcs-listen)".to_string(),
            ))
        }
        (Some(fence), Some(gcs)) => Some(
            fence
                .resolve(gcs.origin.as_ref())
                .map_err(ServiceError::Setup)?,
        ),
    };
    crate::runtime::current_thread()?.block_on(async {
        let socket = UdpSocket::bind(loaded.link.bind).await?;
        let local = socket.local_addr()?;
        let clock = SystemClock::new();
        let mut side = vehicle_side_for(loaded, clock.now())?;
        let mut shutdown = crate::runtime::shutdown_on_signals()?;
        {
            let mut stdout = std::io::stdout().lock();
            writeln!(
                stdout,
                "vehicle link listening on {local}, plant {}",
                loaded.link.plant
            )?;
            stdout.flush()?;
        }
        let mut gcs_edge = match gcs {
            Some(config) => {
                let edge = gcs_link::GcsEdge::bind_for_run(
                    config,
                    &loaded.scenario.autopilot,
                    &loaded.link,
                    &loaded.config.failsafe,
                    clock.now(),
                )
                .await?;
                let mut edge = edge;
                edge.set_fence(fence.clone());
                if let Some(dir) = state {
                    edge.restore_state(dir, &mut side)?;
                }
                let mut stdout = std::io::stdout().lock();
                writeln!(stdout, "gcs link listening on {}", edge.local_addr()?)?;
                stdout.flush()?;
                Some(edge)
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
            gcs_edge.as_mut(),
            session.as_mut(),
        )
        .await)
    })
}
