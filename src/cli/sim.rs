//! `auvpilot sim --vehicle FILE --listen ADDR`: the simulator endpoint.

use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use nalgebra::Vector3;

use auvpilot::config::Scenario;
use auvpilot::endpoint::{run_endpoint, EndpointConfig, Pacing, SimCore};
use auvpilot_sim::{EnvironmentConfig, PlantState, Simulator, VehicleSpec};
use tracing::Instrument;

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
}

struct PlantSetup {
    vehicle: VehicleSpec,
    environment: EnvironmentConfig,
    initial: PlantState,
    dt_s: f64,
    name: String,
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
            name: vehicle.name.clone(),
            vehicle,
            environment: EnvironmentConfig::default(),
            initial: PlantState {
                eta_ned: Vector3::zeros(),
                nu_body: Vector3::zeros(),
            },
            dt_s: 0.001,
        });
    }
    let loaded = Scenario::load(path, &[])?;
    let scenario = loaded.scenario;
    Ok(PlantSetup {
        name: scenario.name.clone(),
        vehicle: loaded.vehicle,
        environment: scenario.environment.clone(),
        initial: PlantState {
            eta_ned: Vector3::from(scenario.initial.eta),
            nu_body: Vector3::from(scenario.initial.nu),
        },
        dt_s: scenario.run.dt_s,
    })
}

pub fn run(args: SimArgs) -> anyhow::Result<()> {
    let setup = plant_setup(&args.vehicle)?;
    let dt_s = args.dt.unwrap_or(setup.dt_s);
    if !(dt_s.is_finite() && dt_s > 0.0) {
        anyhow::bail!("--dt {dt_s}: must be > 0");
    }
    if !(args.speedup.is_finite() && args.speedup > 0.0) {
        anyhow::bail!("--speedup {}: must be > 0", args.speedup);
    }
    if !(args.peer_timeout.is_finite() && args.peer_timeout >= 0.0) {
        anyhow::bail!("--peer-timeout {}: must be >= 0", args.peer_timeout);
    }
    let max_steps = match args.duration {
        Some(duration) if duration.is_finite() && duration > 0.0 => {
            Some((duration / dt_s).round() as u64)
        }
        Some(duration) => anyhow::bail!("--duration {duration}: must be > 0"),
        None => None,
    };
    let simulator = Simulator::new(&setup.vehicle, setup.environment, setup.initial, dt_s)?;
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

    auvpilot::runtime::current_thread()?.block_on(async {
        let socket = tokio::net::UdpSocket::bind(args.listen)
            .await
            .with_context(|| format!("binding {}", args.listen))?;
        let local = socket.local_addr()?;
        let mut shutdown = auvpilot::runtime::shutdown_on_signals()?;
        {
            let mut stdout = std::io::stdout().lock();
            writeln!(stdout, "listening on {local}")?;
            stdout.flush()?;
        }
        let span = tracing::info_span!("sim", %local);
        span.in_scope(|| {
            tracing::info!(
                plant = %setup.name,
                vehicle = %setup.vehicle.name,
                pacing = ?pacing,
                dt_s,
                "simulator endpoint ready"
            )
        });
        run_endpoint(&socket, &mut core, &mut (), &mut shutdown)
            .instrument(span.clone())
            .await;
        span.in_scope(|| {
            tracing::info!(
                time_s = core.simulator().time_s(),
                "sim stats: {}",
                core.counters()
            )
        });
        anyhow::Ok(())
    })
}
