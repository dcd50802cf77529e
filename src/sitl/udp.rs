//! The UDP SITL run (`auvpilot sitl SCENARIO --transport udp`, and `--realtime`): the simulator
//! endpoint and the service, each the same code as `auvpilot sim` and `auvpilot serve`, talking
//! MAVLink over two real loopback sockets.
//!
//! Both run in this process, as two futures on one current-thread tokio runtime (a round trip
//! then stays on one core). The report is recorded exactly as the in-process run records it:
//! the plant's truth comes from the simulator endpoint just before each step (its
//! [`StepObserver`]), and the guidance sample, setpoint and controller telemetry from the
//! service's step that computed the setpoint the plant applies over that step (its
//! [`ServiceStepObserver`]), matched by the state time the setpoint is stamped with. In lockstep
//! that is the step for the current state (or, after a lost sample, the held one, as in-process),
//! so the two transports give bit-identical metrics: MAVLink carries the state in AUV_STATE's
//! doubles and the commands as the same f32 values the in-process run applies. In real time it is
//! whichever setpoint the plant holds.
//!
//! With `[sensors]` streams the plant stops at each control instant (AUV_LOCKSTEP_TICK, see
//! `crate::endpoint`) and the service reports each instant it answered, flown or not
//! ([`ServiceStepObserver::on_instant`]): the record and the loop's figures are then taken as
//! the in-process runner takes them (zero thrust against the last reference where the state was
//! not flyable), bit for bit.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::net::SocketAddr;
use std::rc::Rc;
use std::sync::Arc;
use std::time::{Duration, Instant};

use auvpilot_dialect::codec::Signing;
use nalgebra::Vector3;
use tokio::net::UdpSocket;
use tokio::sync::watch;

use super::realistic::{navigator_for, LoopRecorder};
use super::report::{Report, ReportHeader, RunTransport};
use super::{RunOptions, RunOutcome, RunRecorder, RunSetup, SitlError};
use crate::config::LoadedScenario;
use crate::endpoint::{
    run_endpoint, EndpointConfig, EndpointCounters, Pacing, SimCore, StepInfo, StepObserver,
};
use crate::service::config::LinkSettings;
use crate::service::vehicle_side::Mode;
use crate::service::{
    run_service, GcsLink, GcsStart, InstantRecord, LinkReport, RuntimeOptions,
    StepObserver as ServiceStepObserver, StepRecord, VehicleSide,
};
use auvpilot_core::clock::{Clock, MonoTime, SystemClock};
use auvpilot_core::guidance::{GuidanceSample, Reference, Trajectory};
use auvpilot_core::nav::nav_loop::NavLoop;
use auvpilot_core::nav::{Health, NavCounters};
use auvpilot_core::pilot::{Pilot, Setpoint, StateSample, StepOutput};
use auvpilot_core::vehicle_link::time_usec_from_s;
use auvpilot_sim::sensors::SensorStreams;
use auvpilot_sim::Simulator;

/// How the plant advances in a UDP run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UdpPacing {
    Lockstep,
    Realtime { speedup: f64 },
}

/// A finished UDP run: the report and trace, plus what each end of the link counted.
#[derive(Debug, Clone)]
pub struct UdpRunOutcome {
    pub run: RunOutcome,
    pub service: LinkReport,
    pub sim: EndpointCounters,
}

impl UdpRunOutcome {
    /// One-paragraph summary of the link, for the CLI.
    pub fn link_summary(&self) -> String {
        format!(
            "vehicle link: {}\nsimulator endpoint: {}",
            self.service, self.sim
        )
    }
}

/// One service step, as the recorder needs it.
#[derive(Debug, Clone, Copy)]
struct Entry {
    time_usec: u64,
    output: StepOutput,
    gain: Vector3<f64>,
    sliding_surface: Vector3<f64>,
    /// Streams: the filter's estimate at the instant and the streams' health.
    estimate: Option<StateSample>,
    /// Streams: the filter's water current at the instant.
    current_ned_m_s: Option<[f64; 2]>,
    health: Option<Health>,
}

/// Pairs the plant's steps with the service's.
struct Pairing {
    recorder: RunRecorder,
    /// Service steps whose setpoints the plant has not applied yet, oldest first.
    pending: VecDeque<Entry>,
    /// The step whose setpoint the plant holds.
    current: Option<Entry>,
    trajectory: Trajectory,
    error: Option<String>,
    /// Streams in lockstep: the loop's figures, recorded at each control instant.
    loop_recorder: Option<LoopRecorder>,
    steps_per_control: u64,
    /// The reference of the last instant (a control instant not flown keeps it, as in-process).
    last_reference: Reference,
}

impl Pairing {
    fn new(loaded: &LoadedScenario, pilot: &Pilot, plan: &UdpPlan, channels: usize) -> Self {
        let initial = Vector3::from(loaded.scenario.plant.initial.eta);
        Pairing {
            recorder: RunRecorder::new(loaded, plan.steps),
            pending: VecDeque::with_capacity(64),
            current: None,
            trajectory: pilot.trajectory().clone(),
            error: None,
            loop_recorder: plan.streams.then(|| LoopRecorder::new(loaded, channels)),
            steps_per_control: plan.steps_per_control,
            last_reference: Reference::hold(initial),
        }
    }

    /// The run's report and trace, as the in-process runner makes them.
    fn outcome(
        self,
        loaded: &LoadedScenario,
        plan: &UdpPlan,
        ran: &Ran,
        wall_time_s: f64,
    ) -> Result<RunOutcome, SitlError> {
        if let Some(error) = self.error {
            return Err(SitlError::Transport(error));
        }
        let transport = match plan.pacing {
            UdpPacing::Lockstep => RunTransport::Udp,
            UdpPacing::Realtime { .. } => RunTransport::UdpRealtime,
        };
        let header = ReportHeader::of(loaded, transport);
        let summary = self.recorder.metrics.summary();
        let mut report = Report::new(&header, &summary, plan.steps, wall_time_s);
        if let (Some(loop_recorder), Some(nav)) = (&self.loop_recorder, &ran.nav) {
            report.realistic_loop = Some(loop_recorder.figures(plan.control_rate_hz, nav));
        }
        if ran.ground_mission {
            report = report.flown_from_ground();
        }
        if let Some(by) = ran.stopped_by {
            tracing::warn!("run cut short by {by} at t = {:.1} s", summary.last_time_s);
            report = report.cut_short(by, summary.last_time_s);
        }
        Ok(RunOutcome {
            report,
            trace: self.recorder.trace,
        })
    }

    fn entry_for(&mut self, time_usec: u64) -> Option<Entry> {
        if let Some(current) = self.current.filter(|entry| entry.time_usec == time_usec) {
            return Some(current);
        }
        while let Some(front) = self.pending.pop_front() {
            if front.time_usec == time_usec {
                self.current = Some(front);
                return Some(front);
            }
            if front.time_usec > time_usec {
                self.pending.push_front(front);
                break;
            }
        }
        None
    }

    /// Before the first setpoint (real time only): zero thrust against the reference.
    fn no_setpoint_yet(&self, time_s: f64) -> Entry {
        let time_usec = time_usec_from_s(time_s);
        Entry {
            time_usec,
            output: StepOutput {
                setpoint: Setpoint::zero(time_usec),
                guidance: self.trajectory.sample(time_s),
            },
            gain: Vector3::zeros(),
            sliding_surface: Vector3::zeros(),
            estimate: None,
            current_ned_m_s: None,
            health: None,
        }
    }

    /// A control instant of the navigation loop, as the in-process runner records it: the
    /// step's output, or zero thrust against the last reference when none ran.
    fn on_instant(&mut self, instant: &InstantRecord, step: Option<&StepRecord>) {
        let output = match step {
            Some(step) => step.output,
            None => StepOutput {
                setpoint: Setpoint::zero(instant.time_usec),
                guidance: GuidanceSample {
                    reference: self.last_reference,
                    mission_index: None,
                    finished: false,
                },
            },
        };
        self.last_reference = output.guidance.reference;
        self.pending.push_back(Entry {
            time_usec: instant.time_usec,
            output,
            gain: instant.telemetry.adaptive_gain,
            sliding_surface: instant.telemetry.sliding_surface,
            estimate: instant.estimate,
            current_ned_m_s: instant.current_ned_m_s,
            health: Some(instant.health),
        });
    }

    /// Streams: the control instant at plant step `index` into the loop's figures.
    fn record_instant(&mut self, index: u64, simulator: &Simulator, entry: &Entry) {
        if !index.is_multiple_of(self.steps_per_control) {
            return;
        }
        let Some(recorder) = self.loop_recorder.as_mut() else {
            return;
        };
        match entry.health {
            Some(Health::Good) | None => {}
            Some(Health::DeadReckoning { .. }) => recorder.dead_reckoning_steps += 1,
            Some(_) => recorder.failsafe_steps += 1,
        }
        recorder.record(
            simulator.time_s(),
            simulator.state(),
            &entry.output.guidance.reference,
            entry.estimate.as_ref(),
            &entry.output.setpoint.controls,
        );
        recorder.record_current(
            simulator.time_s(),
            simulator.environment.current_ned(),
            entry.current_ned_m_s,
        );
    }
}

struct ServiceSide {
    pairing: Rc<RefCell<Pairing>>,
    /// The plant sends streams: record the control instants (ticks), not the state steps.
    streams: bool,
}

impl ServiceStepObserver for ServiceSide {
    fn on_step(&mut self, record: &StepRecord) {
        if self.streams {
            return;
        }
        self.pairing.borrow_mut().pending.push_back(Entry {
            time_usec: record.sample.time_usec,
            output: record.output,
            gain: record.telemetry.adaptive_gain,
            sliding_surface: record.telemetry.sliding_surface,
            estimate: None,
            current_ned_m_s: None,
            health: None,
        });
    }

    fn on_instant(&mut self, instant: &InstantRecord, step: Option<&StepRecord>) {
        if self.streams {
            self.pairing.borrow_mut().on_instant(instant, step);
        }
    }
}

struct PlantSide<'p, 'a> {
    pairing: Rc<RefCell<Pairing>>,
    progress: &'p mut Option<&'a mut dyn FnMut(u64, u64)>,
    steps: u64,
    progress_every: u64,
    gcs_driven: bool,
}

impl StepObserver for PlantSide<'_, '_> {
    fn before_step(&mut self, simulator: &Simulator, info: &StepInfo) {
        let time_s = simulator.time_s();
        let mut pairing = self.pairing.borrow_mut();
        let entry = match info.setpoint_time_usec {
            None => Some(pairing.no_setpoint_yet(time_s)),
            Some(time_usec) => pairing.entry_for(time_usec).or_else(|| {
                // Driven by a ground station, the vehicle answers zero thrust while disarmed
                // or in MANUAL, without a control step: record those as no setpoint.
                self.gcs_driven.then(|| pairing.no_setpoint_yet(time_s))
            }),
        };
        match entry {
            Some(entry) => {
                pairing.recorder.record(
                    info.index,
                    time_s,
                    simulator.state(),
                    &entry.output,
                    &entry.gain,
                    &entry.sliding_surface,
                    simulator,
                );
                pairing.record_instant(info.index, simulator, &entry);
            }
            None => {
                if pairing.error.is_none() {
                    pairing.error = Some(format!(
                        "step {}: the plant applies the setpoint for {:?} us, which the service \
                         never computed",
                        info.index, info.setpoint_time_usec
                    ));
                }
            }
        }
        drop(pairing);
        if info.index.is_multiple_of(self.progress_every) {
            if let Some(progress) = self.progress.as_mut() {
                progress(info.index, self.steps);
            }
        }
    }
}

fn transport(context: &str) -> impl Fn(std::io::Error) -> SitlError + '_ {
    move |error| SitlError::Transport(format!("{context}: {error}"))
}

fn setup_error(error: impl std::fmt::Display) -> SitlError {
    SitlError::Transport(error.to_string())
}

/// Runs `loaded` with the plant and the service on two loopback UDP sockets.
pub fn run_udp(
    loaded: &LoadedScenario,
    pacing: UdpPacing,
    options: RunOptions,
) -> Result<UdpRunOutcome, SitlError> {
    let scenario = &loaded.scenario;
    if scenario.plant.sensors.is_ideal() && scenario.steps_per_control() != 1 {
        return Err(SitlError::Transport(format!(
            "run.control_rate_hz = {:?} with exact full states ([sensors] off) runs in-process \
             only (auvpilot sitl); over UDP give it [sensors] streams, or drop the control rate",
            scenario.autopilot.control_rate_hz
        )));
    }
    run_udp_with_gcs(loaded, pacing, options, None, None)
}

/// [`run_udp`] with the service's GCS link on (`sitl --realtime --gcs-listen ...`): the vehicle
/// then starts disarmed in MANUAL with no mission stored (or the one `state` kept), and waits
/// for a ground station.
pub fn run_udp_with_gcs(
    loaded: &LoadedScenario,
    pacing: UdpPacing,
    options: RunOptions,
    gcs: Option<auvpilot_core::gcs::GcsConfig>,
    state: Option<crate::state::StateDir>,
) -> Result<UdpRunOutcome, SitlError> {
    run_udp_with_links(loaded, pacing, options, gcs, None, state)
}

/// How a UDP run is laid out.
#[derive(Debug, Clone, Copy)]
struct UdpPlan {
    pacing: UdpPacing,
    /// The plant sends `[sensors]` streams (and the service runs its navigation loop).
    streams: bool,
    steps_per_control: u64,
    control_rate_hz: f64,
    steps: u64,
}

impl UdpPlan {
    fn new(loaded: &LoadedScenario, pacing: UdpPacing, steps: u64) -> Self {
        let scenario = &loaded.scenario;
        let steps_per_control = scenario.steps_per_control();
        UdpPlan {
            pacing,
            streams: !scenario.plant.sensors.is_ideal(),
            steps_per_control,
            control_rate_hz: 1.0 / (steps_per_control as f64 * scenario.plant.dt_s),
            steps,
        }
    }

    /// The service's vehicle link to `plant`.
    fn link_settings(&self, plant: SocketAddr) -> LinkSettings {
        let mut link = LinkSettings::for_plant(plant);
        if self.pacing == UdpPacing::Lockstep {
            // In lockstep state time stops while either side waits; only a real stall of the
            // process should trip the failsafe (and so perturb the run).
            link.state_timeout = Duration::from_secs(5);
        }
        link
    }

    fn endpoint_pacing(&self) -> Pacing {
        match self.pacing {
            UdpPacing::Lockstep => Pacing::Lockstep,
            // Sensor streams model a real vehicle's timing (latency, arrival jitter): the plant
            // runs on the wall clock and holds the last setpoint, as a real one does.
            UdpPacing::Realtime { speedup } if self.streams => Pacing::Realtime { speedup },
            // The ideal loop: plant and service share this process and its event loop; a step
            // waits for its setpoint, so a busy machine slows the run down instead of
            // stretching the control period (see `Pacing::PacedLockstep`).
            UdpPacing::Realtime { speedup } => Pacing::PacedLockstep { speedup },
        }
    }
}

/// The plant end: the simulator endpoint for `plan`, signed with `signing`.
fn sim_core(
    loaded: &LoadedScenario,
    simulator: Simulator,
    plan: &UdpPlan,
    signing: Option<Arc<Signing>>,
) -> Result<SimCore, SitlError> {
    let config = EndpointConfig {
        pacing: plan.endpoint_pacing(),
        max_steps: Some(plan.steps),
        ..EndpointConfig::default()
    };
    let mut core = SimCore::new(simulator, config, Instant::now()).map_err(setup_error)?;
    if plan.streams {
        let plant = &loaded.scenario.plant;
        let streams = SensorStreams::new(&plant.sensors, plant.environment.seed);
        core = core
            .with_streams(streams, plan.steps_per_control)
            .map_err(setup_error)?;
    }
    core.set_signing(signing);
    Ok(core)
}

/// The service end: the pilot on the vehicle side (with its navigation loop for streams),
/// armed in MISSION, or disarmed in MANUAL waiting for a ground station.
fn vehicle_side(
    loaded: &LoadedScenario,
    pilot: Pilot,
    plan: &UdpPlan,
    link: &LinkSettings,
    gcs_driven: bool,
    signing: Option<Arc<Signing>>,
    now: MonoTime,
) -> VehicleSide {
    let navigation = plan.streams.then(|| {
        let navigator = navigator_for(
            loaded.scenario.autopilot.navigation,
            &loaded.vehicle,
            pilot.allocation.clone(),
        );
        NavLoop::new(navigator, plan.control_rate_hz)
    });
    let (armed, mode) = if gcs_driven {
        (false, Mode::Manual)
    } else {
        (true, Mode::Mission)
    };
    let controller = loaded.scenario.autopilot.controller.clone();
    let mut side = VehicleSide::new(pilot, controller, link, armed, mode, now);
    if let Some(nav) = navigation {
        side = side.with_navigation(nav);
    }
    side.set_signing(signing);
    side
}

/// [`run_udp_with_gcs`] with the vehicle link signed (both ends share `vehicle_signing`'s key,
/// each with its own state, as two programs would).
pub fn run_udp_with_links(
    loaded: &LoadedScenario,
    pacing: UdpPacing,
    mut options: RunOptions,
    gcs: Option<auvpilot_core::gcs::GcsConfig>,
    vehicle_signing: Option<auvpilot_dialect::signing::SecretKey>,
    state: Option<crate::state::StateDir>,
) -> Result<UdpRunOutcome, SitlError> {
    let RunSetup {
        simulator,
        pilot,
        steps,
    } = RunSetup::new(loaded)?;
    let plan = UdpPlan::new(loaded, pacing, steps);
    let channels = simulator.allocation.channels;
    let pairing = Rc::new(RefCell::new(Pairing::new(loaded, &pilot, &plan, channels)));
    let signing = || {
        let key = vehicle_signing.as_ref()?;
        Some(Arc::new(Signing::strict(key.clone())))
    };
    let mut core = sim_core(loaded, simulator, &plan, signing())?;
    let ends = Ends {
        loaded,
        plan,
        plant_side: PlantSide {
            pairing: Rc::clone(&pairing),
            progress: &mut options.progress,
            steps,
            progress_every: (steps / 100).max(1),
            gcs_driven: gcs.is_some(),
        },
        service_side: ServiceSide {
            pairing: Rc::clone(&pairing),
            streams: plan.streams,
        },
        core: &mut core,
        pilot,
        signing: signing(),
        gcs,
        state,
    };
    let runtime = crate::runtime::current_thread().map_err(transport("tokio runtime"))?;
    let started = Instant::now();
    let ran = runtime.block_on(ends.run())?;
    let wall_time_s = started.elapsed().as_secs_f64();
    if let Some(progress) = options.progress.as_mut() {
        progress(steps, steps);
    }
    let pairing = Rc::try_unwrap(pairing)
        .map_err(|_| setup_error("recorder still shared"))?
        .into_inner();
    let run = pairing.outcome(loaded, &plan, &ran, wall_time_s)?;
    Ok(UdpRunOutcome {
        run,
        service: ran.service,
        sim: *core.counters(),
    })
}

/// Both ends of a UDP run, ready for its task.
struct Ends<'a, 'p, 'o> {
    loaded: &'a LoadedScenario,
    plan: UdpPlan,
    core: &'a mut SimCore,
    plant_side: PlantSide<'p, 'o>,
    service_side: ServiceSide,
    pilot: Pilot,
    signing: Option<Arc<Signing>>,
    gcs: Option<auvpilot_core::gcs::GcsConfig>,
    state: Option<crate::state::StateDir>,
}

/// What the run's task returns.
struct Ran {
    service: LinkReport,
    nav: Option<NavCounters>,
    /// The signal that cut a real-time run short.
    stopped_by: Option<&'static str>,
    /// A ground station started a mission: the run flew its mission, not the scenario's.
    ground_mission: bool,
}

impl Ends<'_, '_, '_> {
    /// Binds both sockets and runs both ends on the event loop, side by side in this task: the
    /// plant until its last step (or, in real time, a signal), then the service, which sends
    /// zero thrust and stops.
    async fn run(mut self) -> Result<Ran, SitlError> {
        let (sim_socket, plant) = bind_loopback("simulator socket").await?;
        let (service_socket, _) = bind_loopback("service socket").await?;
        let link = self.plan.link_settings(plant);
        let clock = SystemClock::new();
        let (loaded, plan, gcs_driven) = (self.loaded, &self.plan, self.gcs.is_some());
        let (pilot, signing, now) = (self.pilot, self.signing, clock.now());
        let mut side = vehicle_side(loaded, pilot, plan, &link, gcs_driven, signing, now);
        let mut gcs = match self.gcs.take() {
            Some(config) => {
                let state = self.state.take();
                Some(open_gcs(self.loaded, config, &link, state, &mut side, clock.now()).await?)
            }
            None => None,
        };
        // A real-time run may be stopped (SIGTERM, Ctrl-C); a lockstep run is a batch job: a
        // signal ends the process.
        let signals = (self.plan.pacing != UdpPacing::Lockstep)
            .then(crate::runtime::shutdown_signal)
            .transpose()
            .map_err(transport("signals"))?;
        let (stop_service, mut service_shutdown) = watch::channel(false);
        let sim = run_plant(
            &sim_socket,
            self.core,
            &mut self.plant_side,
            signals,
            stop_service,
        );
        let options = RuntimeOptions::default();
        let service = run_service(
            &service_socket,
            &mut side,
            &clock,
            &mut self.service_side,
            &mut service_shutdown,
            &options,
            gcs.as_mut(),
            None,
        );
        let (stopped_by, service) = tokio::join!(sim, service);
        let ground_mission = gcs
            .as_ref()
            .is_some_and(|gcs| gcs.edge.runner().started_from_ground());
        Ok(Ran {
            service,
            nav: side.navigation().map(|nav| nav.navigator.counters()),
            stopped_by,
            ground_mission,
        })
    }
}

/// A socket on an ephemeral loopback port, and its address.
async fn bind_loopback(what: &str) -> Result<(UdpSocket, SocketAddr), SitlError> {
    let socket = UdpSocket::bind(SocketAddr::from(([127, 0, 0, 1], 0)))
        .await
        .map_err(transport(what))?;
    let local = socket.local_addr().map_err(transport(what))?;
    Ok((socket, local))
}

/// The service's GCS link, its address on stderr.
async fn open_gcs(
    loaded: &LoadedScenario,
    config: auvpilot_core::gcs::GcsConfig,
    link: &LinkSettings,
    state: Option<crate::state::StateDir>,
    side: &mut VehicleSide,
    now: MonoTime,
) -> Result<GcsLink, SitlError> {
    let start = GcsStart {
        autopilot: &loaded.scenario.autopilot,
        link,
        failsafe: &auvpilot_core::gcs::failsafe::GcsLinkFailsafe::default(),
        fence: None,
        state,
    };
    let gcs = GcsLink::open(config, start, side, now)
        .await
        .map_err(setup_error)?;
    let local = gcs.local_addr().map_err(transport("gcs socket"))?;
    crate::runtime::say(format_args!("gcs link listening on {local}"));
    Ok(gcs)
}

/// The plant's loop until its last step; with `signals`, until the first of them, which stops
/// the plant there (the report covers the flight so far, and is cut short by its name). Then it
/// stops the service the usual way (thrusters to zero, the GCS link's counters logged, its
/// signing timestamp stored, its flight log flushed).
async fn run_plant(
    socket: &UdpSocket,
    core: &mut SimCore,
    observer: &mut PlantSide<'_, '_>,
    signals: Option<impl std::future::Future<Output = &'static str>>,
    stop_service: watch::Sender<bool>,
) -> Option<&'static str> {
    let (stop_sim, mut sim_shutdown) = watch::channel(false);
    let endpoint = run_endpoint(socket, core, observer, &mut sim_shutdown);
    tokio::pin!(endpoint);
    let signal = async {
        match signals {
            Some(signals) => signals.await,
            None => std::future::pending().await,
        }
    };
    let stopped_by = tokio::select! {
        () = &mut endpoint => None,
        by = signal => {
            let _ = stop_sim.send(true);
            endpoint.await;
            Some(by)
        }
    };
    let _ = stop_service.send(true);
    stopped_by
}
