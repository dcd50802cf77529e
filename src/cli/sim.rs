//! `auvpilot sim --vehicle FILE --listen ADDR`: the simulator endpoint.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use nalgebra::Vector3;

use auvpilot::ardusub_standin::{run_standin, FlightMode, StandInConfig, StandInCore};
use auvpilot::config::Scenario;
use auvpilot::endpoint::{run_endpoint, EndpointConfig, Pacing, SimCore};
use auvpilot_core::validation;
use auvpilot_sim::{EnvironmentConfig, PlantState, Simulator, VehicleSpec};
use tokio::sync::watch;

#[derive(Debug, Args)]
pub struct SimArgs {
    /// Vehicle description (sim/vehicles/*.toml), or a scenario (missions/*.toml), which also
    /// gives the environment, the initial state and the step.
    #[arg(long, value_name = "FILE")]
    pub vehicle: PathBuf,
    /// Address of the plant's UDP socket (port 0: any free port; the one taken is printed).
    #[arg(long, default_value = "127.0.0.1:4560")]
    pub listen: SocketAddr,
    /// Advance only when the setpoint for the current state has arrived (the default).
    #[arg(long, conflicts_with = "realtime")]
    pub lockstep: bool,
    /// Advance on the wall clock and hold the last setpoint.
    #[arg(long)]
    pub realtime: bool,
    /// Real time: run this many times faster than the wall clock.
    #[arg(long, default_value_t = 1.0, requires = "realtime")]
    pub speedup: f64,
    /// Step in seconds (default: the scenario's, or 0.001).
    #[arg(long)]
    pub dt: Option<f64>,
    /// Stop after this much simulation time (default: run until SIGINT/SIGTERM).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Lockstep: re-send the state after this long without a setpoint (ms).
    #[arg(long, default_value_t = 20)]
    pub retry_ms: u64,
    /// A new autopilot address takes the link over once the peer is silent this long (s).
    #[arg(long, default_value_t = 1.0)]
    pub peer_timeout: f64,
    /// MAVLink 2 signing of the vehicle link with the key in FILE (64 hex digits; the service
    /// gets the same with `serve --vehicle-signing-key-file`).
    #[arg(long, value_name = "FILE")]
    pub signing_key_file: Option<PathBuf>,
    /// What the endpoint speaks: `hil` (HIL_ACTUATOR_CONTROLS, lockstep or real time) or
    /// `ardusub` (a stand-in for ArduSub on a BlueROV2: pilot input, real time).
    #[arg(long, default_value = "hil", value_parser = ["hil", "ardusub"])]
    pub personality: String,
    /// Write the true track (t, north, east, yaw at 10 Hz of plant time) as CSV here on exit,
    /// with either personality.
    #[arg(long, value_name = "FILE")]
    pub trace: Option<PathBuf>,
    #[command(flatten)]
    pub ardusub: ArduSubArgs,
}

/// Options of the ArduSub personality.
#[derive(Debug, Args)]
pub struct ArduSubArgs {
    /// SYSID_THISMAV.
    #[arg(long, default_value_t = 1)]
    pub system_id: u8,
    /// SYSID_MYGCS: the only system id whose MANUAL_CONTROL is taken.
    #[arg(long, default_value_t = 255)]
    pub gcs_system_id: u8,
    /// JS_GAIN_DEFAULT.
    #[arg(long, default_value_t = 0.5)]
    pub joystick_gain: f64,
    /// FS_PILOT_TIMEOUT (s).
    #[arg(long, default_value_t = 3.0)]
    pub pilot_timeout: f64,
    /// Refuse to arm with this PreArm reason.
    #[arg(long, value_name = "REASON")]
    pub refuse_arm: Option<String>,
    /// The mode at boot (ArduSub's is MANUAL: `joystick.cpp`, `init_joystick`).
    #[arg(long, default_value = "MANUAL", value_name = "MODE")]
    pub mode: String,
    /// Refuse to enter this mode (e.g. MANUAL); repeatable.
    #[arg(long, value_name = "MODE")]
    pub refuse_mode: Vec<String>,
    /// Answer SET_MESSAGE_INTERVAL with UNSUPPORTED.
    #[arg(long)]
    pub refuse_message_interval: bool,
    /// Drop every MANUAL_CONTROL from this simulation time (s) on.
    #[arg(long, value_name = "SECONDS")]
    pub pilot_input_lost_at: Option<f64>,
    /// Stop ATTITUDE and LOCAL_POSITION_NED from this simulation time (s) on.
    #[arg(long, value_name = "SECONDS")]
    pub streams_stop_at: Option<f64>,
    /// The depth (m, down) the stand-in starts at (default: floating at the surface).
    #[arg(long, value_name = "METRES")]
    pub depth: Option<f64>,
}

struct PlantSetup {
    /// The scenario, when the plant came from one (for its streams and the truth figures).
    scenario: Option<auvpilot::config::LoadedScenario>,
    vehicle: VehicleSpec,
    environment: EnvironmentConfig,
    initial: PlantState,
    dt_s: f64,
    name: String,
    sensors: auvpilot_sim::sensors::SensorsConfig,
}

/// A vehicle file has `mass_kg` at its top level; anything else is read as a scenario.
fn plant_setup(path: &Path) -> anyhow::Result<PlantSetup> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let table: toml::Table = text
        .parse()
        .with_context(|| format!("parsing {}", path.display()))?;
    if table.contains_key("mass_kg") {
        let vehicle = VehicleSpec::from_file(path)?;
        return Ok(PlantSetup {
            scenario: None,
            name: vehicle.name.clone(),
            vehicle,
            environment: EnvironmentConfig::default(),
            initial: PlantState {
                eta_ned: Vector3::zeros(),
                nu_body: Vector3::zeros(),
            },
            dt_s: 0.001,
            sensors: Default::default(),
        });
    }
    let loaded = Scenario::load(path, &[])?;
    let scenario = loaded.scenario.clone();
    Ok(PlantSetup {
        scenario: Some(loaded.clone()),
        name: scenario.name.clone(),
        // The plant's own vehicle (`[plant]`), not the autopilot's model of it.
        vehicle: loaded.plant_vehicle,
        environment: scenario.plant.environment.clone(),
        initial: PlantState {
            eta_ned: Vector3::from(scenario.plant.initial.eta),
            nu_body: Vector3::from(scenario.plant.initial.nu),
        },
        dt_s: scenario.plant.dt_s,
        sensors: scenario.plant.sensors.clone(),
    })
}

pub fn run(args: SimArgs) -> anyhow::Result<()> {
    let setup = plant_setup(&args.vehicle)?;
    let dt_s = args.dt.unwrap_or(setup.dt_s);
    validation::positive("--dt", dt_s)?;
    validation::positive("--speedup", args.speedup)?;
    validation::non_negative("--peer-timeout", args.peer_timeout)?;
    let max_steps = match args.duration {
        Some(duration) => {
            Some((validation::positive("--duration", duration)? / dt_s).round() as u64)
        }
        None => None,
    };
    let seed = setup.environment.seed;
    let simulator = Simulator::new(
        &setup.vehicle,
        setup.environment.clone(),
        setup.initial,
        dt_s,
    )?;
    if args.personality == "ardusub" {
        return run_ardusub(&args, &setup, simulator, seed);
    }
    let mut core = sim_core(&args, &setup, simulator, max_steps)?;
    let mut truth = setup.scenario.as_ref().map(TruthFigures::new);
    let mut track = args.trace.as_ref().map(|_| TrackTrace::default());
    auvpilot::runtime::current_thread()?.block_on(async {
        let (socket, mut shutdown) = bind_announced(args.listen).await?;
        let span = tracing::info_span!("sim", local = %socket.local_addr()?);
        span.in_scope(|| {
            tracing::info!(
                plant = %setup.name,
                vehicle = %setup.vehicle.name,
                pacing = ?core.config().pacing,
                dt_s,
                "simulator endpoint ready"
            )
        });
        let mut observers = (&mut truth, &mut track);
        run_endpoint(&socket, &mut core, &mut observers, &mut shutdown).await;
        print_truth(truth.as_ref())?;
        span.in_scope(|| {
            tracing::info!(
                time_s = core.simulator().time_s(),
                "sim stats: {}",
                core.counters()
            )
        });
        anyhow::Ok(())
    })?;
    match (&args.trace, &track) {
        (Some(path), Some(track)) => write_track(path, &track.rows),
        _ => Ok(()),
    }
}

/// The true track at 10 Hz of plant time, as the ArduSub stand-in records it.
#[derive(Default)]
struct TrackTrace {
    rows: Vec<[f64; 4]>,
    next_s: f64,
}

impl auvpilot::endpoint::StepObserver for TrackTrace {
    fn before_step(&mut self, simulator: &Simulator, _info: &auvpilot::endpoint::StepInfo) {
        let time_s = simulator.time_s();
        if time_s + 1e-9 >= self.next_s {
            self.next_s += 0.1;
            let eta = simulator.state().eta_ned;
            self.rows.push([time_s, eta[0], eta[1], eta[2]]);
        }
    }
}

/// `--trace FILE`: `t_s,north_m,east_m,yaw_rad`, one row per recorded instant.
fn write_track(path: &Path, rows: &[[f64; 4]]) -> anyhow::Result<()> {
    let mut text = String::from("t_s,north_m,east_m,yaw_rad\n");
    for [t, north, east, yaw] in rows {
        text.push_str(&format!("{t:.3},{north:.6},{east:.6},{yaw:.6}\n"));
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// The stand-in's `--trace FILE`: `t_s,north_m,east_m,yaw_rad,depth_m` (its heave's depth).
fn write_standin_track(path: &Path, rows: &[[f64; 5]]) -> anyhow::Result<()> {
    let mut text = String::from("t_s,north_m,east_m,yaw_rad,depth_m\n");
    for [t, north, east, yaw, depth] in rows {
        text.push_str(&format!(
            "{t:.3},{north:.6},{east:.6},{yaw:.6},{depth:.4}\n"
        ));
    }
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// The HIL endpoint the flags and the plant ask for (with the scenario's `[sensors]` streams,
/// when it has them).
fn sim_core(
    args: &SimArgs,
    setup: &PlantSetup,
    simulator: Simulator,
    max_steps: Option<u64>,
) -> anyhow::Result<SimCore> {
    let pacing = if args.realtime {
        Pacing::Realtime {
            speedup: args.speedup,
        }
    } else {
        Pacing::Lockstep
    };
    let config = EndpointConfig {
        pacing,
        max_steps,
        retry_interval: Duration::from_millis(args.retry_ms.max(1)),
        peer_timeout: Duration::from_secs_f64(args.peer_timeout),
        ..EndpointConfig::default()
    };
    let mut core = SimCore::new(simulator, config, Instant::now())?;
    if let Some(scenario) = setup
        .scenario
        .as_ref()
        .map(|loaded| &loaded.scenario)
        .filter(|scenario| !scenario.plant.sensors.is_ideal())
    {
        let streams = auvpilot_sim::sensors::SensorStreams::new(
            &scenario.plant.sensors,
            scenario.plant.environment.seed,
        );
        core = core.with_streams(streams, scenario.steps_per_control())?;
    }
    if let Some(path) = &args.signing_key_file {
        let signing = auvpilot_dialect::codec::Signing::strict_from_key_file(path)
            .map_err(|message| anyhow::anyhow!(message))?;
        core.set_signing(Some(std::sync::Arc::new(signing)));
    }
    Ok(core)
}

/// Binds the plant's socket, prints where on stdout (scripts and tests read it), and turns
/// SIGINT/SIGTERM into the shutdown channel.
async fn bind_announced(
    listen: SocketAddr,
) -> anyhow::Result<(tokio::net::UdpSocket, watch::Receiver<bool>)> {
    let socket = tokio::net::UdpSocket::bind(listen)
        .await
        .with_context(|| format!("binding {listen}"))?;
    let shutdown = auvpilot::runtime::shutdown_on_signals()?;
    auvpilot::runtime::announce(format_args!("listening on {}", socket.local_addr()?))?;
    Ok((socket, shutdown))
}

/// The truth's figures on stdout, when the plant came from a scenario.
fn print_truth(truth: Option<&TruthFigures>) -> std::io::Result<()> {
    let Some(truth) = truth else {
        return Ok(());
    };
    auvpilot::runtime::announce(truth.render())?;
    match truth.render_against_target() {
        Some(line) => auvpilot::runtime::announce(line),
        None => Ok(()),
    }
}

/// The truth's radial and heading errors on the scenario's circle after capture (the plant knows
/// the truth; the autopilot across the link does not), printed when the run ends.
struct TruthFigures {
    recorder: auvpilot::sitl::realistic::LoopRecorder,
    trajectory: auvpilot_core::guidance::Trajectory,
    every: u64,
    /// The plant's step, s.
    sample_dt_s: f64,
    /// Samples recorded (none: the plant never stepped, and there are no figures to give).
    samples: u64,
    mission_of: String,
    /// After capture, the truth against the reference the autopilot reported tracking: the
    /// mission actually flown, whichever the ground uploaded.
    capture_s: f64,
    target_position: auvpilot::sitl::realistic::RmsMax,
    target_heading: auvpilot::sitl::realistic::RmsMax,
}

/// A reported target older than this no longer stands for what is flown (the autopilot stopped
/// stepping: disarmed, HOLD on zero thrust, a failsafe).
const TARGET_FRESH_S: f64 = 0.5;

impl TruthFigures {
    fn new(loaded: &auvpilot::config::LoadedScenario) -> Self {
        let scenario = &loaded.scenario;
        let initial = Vector3::from(scenario.plant.initial.eta);
        let trajectory = auvpilot_core::guidance::Trajectory::build(
            &scenario.autopilot.mission.items,
            &scenario.autopilot.guidance,
            0.0,
            scenario.autopilot.guidance.transit.then_some(initial),
        );
        TruthFigures {
            recorder: auvpilot::sitl::realistic::LoopRecorder::new(loaded, 0),
            trajectory,
            // Every 20 ms of plant time.
            every: ((0.02 / scenario.plant.dt_s).round() as u64).max(1),
            sample_dt_s: scenario.plant.dt_s,
            samples: 0,
            mission_of: scenario.name.clone(),
            capture_s: scenario
                .run
                .capture_s
                .unwrap_or(scenario.run.metric_start_s),
            target_position: Default::default(),
            target_heading: Default::default(),
        }
    }

    /// The truth against the reported target carried forward to the plant's time.
    fn record_against_target(
        &mut self,
        simulator: &Simulator,
        info: &auvpilot::endpoint::StepInfo,
    ) {
        let time_s = simulator.time_s();
        let Some(target) = info.target else {
            return;
        };
        if time_s < self.capture_s || time_s - target.time_s > TARGET_FRESH_S {
            return;
        }
        let [north_m, east_m, yaw_rad] = target.at(time_s);
        let eta = &simulator.state().eta_ned;
        self.target_position
            .add((eta[0] - north_m).hypot(eta[1] - east_m));
        self.target_heading
            .add(auvpilot_core::maths::wrap_angle_rad(eta[2] - yaw_rad));
    }

    /// The second line: against the reference flown, when the autopilot reported one.
    fn render_against_target(&self) -> Option<String> {
        let samples = self.target_position.count();
        (samples > 0).then(|| {
            format!(
                "truth against the reference the autopilot reported (POSITION_TARGET_LOCAL_NED, \
                 {:.1} s after {} s): position error rms {:.4} m max {:.4} m; heading error rms \
                 {:.4} rad max {:.4} rad",
                samples as f64 * self.every as f64 * self.sample_dt_s,
                self.capture_s,
                self.target_position.rms(),
                self.target_position.max(),
                self.target_heading.rms(),
                self.target_heading.max(),
            )
        })
    }

    /// The figures, against the scenario's mission: the plant never hears of a mission
    /// uploaded from the ground, so the line says which mission it measured against; a plant
    /// that never stepped says so instead of printing zeros.
    fn render(&self) -> String {
        if self.samples == 0 {
            return "truth: no figures, the plant never stepped (no setpoint came)".to_string();
        }
        let figures = self
            .recorder
            .figures(0.0, &auvpilot_core::nav::NavCounters::default());
        format!(
            "truth after {} s: radial error rms {:.4} m max {:.4} m; heading error rms {:.4} rad max {:.4} rad (against scenario {}'s mission, not one uploaded from the ground)",
            figures.capture_s,
            figures.radial_error_rms_m,
            figures.radial_error_max_m,
            figures.heading_error_rms_rad,
            figures.heading_error_max_rad,
            self.mission_of,
        )
    }
}

impl auvpilot::endpoint::StepObserver for TruthFigures {
    fn before_step(&mut self, simulator: &Simulator, info: &auvpilot::endpoint::StepInfo) {
        if !info.index.is_multiple_of(self.every) {
            return;
        }
        self.samples += 1;
        let time_s = simulator.time_s();
        let reference = self.trajectory.sample(time_s).reference;
        self.recorder
            .record(time_s, simulator.state(), &reference, None, &[0.0; 16]);
        self.record_against_target(simulator, info);
    }
}

/// `--personality ardusub`: the stand-in in real time (`--speedup` times faster).
fn run_ardusub(
    args: &SimArgs,
    setup: &PlantSetup,
    simulator: Simulator,
    seed: u64,
) -> anyhow::Result<()> {
    let options = &args.ardusub;
    let mut refuse_modes = Vec::new();
    for name in &options.refuse_mode {
        refuse_modes.push(
            FlightMode::from_name(name)
                .with_context(|| format!("--refuse-mode {name}: not an ArduSub mode"))?,
        );
    }
    validation::positive("--pilot-timeout", options.pilot_timeout)?;
    let mode = FlightMode::from_name(&options.mode)
        .with_context(|| format!("--mode {}: not an ArduSub mode", options.mode))?;
    let config = StandInConfig {
        mode,
        system_id: options.system_id,
        gcs_system_id: options.gcs_system_id,
        joystick_gain: options.joystick_gain,
        pilot_timeout_s: options.pilot_timeout,
        speedup: args.speedup,
        refuse_arm: options.refuse_arm.clone(),
        refuse_modes,
        refuse_message_interval: options.refuse_message_interval,
        pilot_input_lost_at_s: options.pilot_input_lost_at,
        streams_stop_at_s: options.streams_stop_at,
        initial_depth_m: options
            .depth
            .unwrap_or(auvpilot::ardusub_standin::depth::SURFACE_DEPTH_M),
        ..StandInConfig::default()
    };
    let mut core = StandInCore::new(simulator, &setup.vehicle, &setup.sensors, seed, config)
        .map_err(|error| anyhow::anyhow!(error))?;
    let mut truth = setup.scenario.as_ref().map(TruthFigures::new);
    auvpilot::runtime::current_thread()?.block_on(async {
        let (socket, mut shutdown) = bind_announced(args.listen).await?;
        tracing::info!(
            plant = %setup.name,
            vehicle = %setup.vehicle.name,
            speedup = args.speedup,
            "ardusub stand-in ready"
        );
        run_standin(&socket, &mut core, &mut truth, &mut shutdown).await;
        print_truth(truth.as_ref())?;
        anyhow::Ok(())
    })?;
    tracing::info!("ardusub stats: {}", core.summary());
    match &args.trace {
        Some(path) => write_standin_track(path, core.trace()),
        None => Ok(()),
    }
}
