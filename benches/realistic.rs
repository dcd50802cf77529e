//! The realistic loop's speed (`cargo bench --bench realistic`):
//! - one navigation-and-control step: fuse one ATTITUDE sample (and every third a
//!   LOCAL_POSITION_NED), predict to the control instant and one thruster time constant beyond
//!   it, run the pilot (BlueROV2, ci-dlasmc, holding a pose);
//! - the 600 s realistic BlueROV2 run (missions/bluerov2_realistic.toml) in lockstep, in-process
//!   and over two loopback UDP sockets (one AUV_LOCKSTEP_TICK/setpoint round trip per 50 Hz
//!   control instant), with their real-time factors printed (wall clock, and the process's CPU
//!   time, which a loaded machine does not inflate; over UDP the CPU time includes the kernel's
//!   share of the socket work).

use std::path::Path;
use std::time::Duration;

use criterion::{black_box, Criterion, SamplingMode};

use auvpilot::config::{LoadedScenario, Scenario};
use auvpilot::sitl::realistic::navigator_for;
use auvpilot::sitl::udp::{run_udp, UdpPacing};
use auvpilot::sitl::{run_inprocess, RunOptions};
use auvpilot_dialect::auvpilot::{ATTITUDE_DATA, LOCAL_POSITION_NED_DATA};
use auvpilot_dialect::codec::MavMessage;

fn bluerov2() -> LoadedScenario {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    Scenario::load(&root.join("missions/bluerov2_realistic.toml"), &[]).expect("loads")
}

fn attitude(ms: u32) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: ms,
        yaw: 0.0,
        yawspeed: 0.0,
        ..Default::default()
    })
}

fn position(ms: u32) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms: ms,
        y: 12.0,
        ..Default::default()
    })
}

fn nav_control_step(c: &mut Criterion) {
    let loaded = bluerov2();
    let mut pilot = loaded.pilot().expect("pilot");
    let mut navigator = navigator_for(
        loaded.scenario.autopilot.navigation,
        &loaded.vehicle,
        pilot.allocation.clone(),
    );
    let lead_s = navigator.config().lead_s();
    // Five seconds of streams first, so that the history and the commands are in steady state.
    let mut ms = 0u32;
    let step = |navigator: &mut auvpilot_core::nav::Navigator,
                pilot: &mut auvpilot_core::pilot::Pilot,
                ms: u32| {
        navigator.on_message(&attitude(ms));
        if ms.is_multiple_of(300) {
            navigator.on_message(&position(ms));
        }
        let time_s = f64::from(ms) / 1000.0 + 0.1;
        let (_, ahead) = navigator.estimates(time_s, lead_s).expect("started");
        // Holding the pose the (motionless) streams report: the same work as tracking.
        let hold = auvpilot_core::pilot::hold_reference(nalgebra::Vector3::new(0.0, 12.0, 0.0));
        let output = pilot
            .step_with_reference(&ahead, hold, navigator.current_estimate())
            .expect("control");
        navigator.on_command(time_s, &output.setpoint.controls);
        output.setpoint.controls[0]
    };
    for _ in 0..50 {
        step(&mut navigator, &mut pilot, ms);
        ms += 100;
    }
    c.bench_function("nav_fuse_predict_control_step", |b| {
        b.iter(|| {
            ms += 100;
            black_box(step(&mut navigator, &mut pilot, ms))
        })
    });
}

fn cpu_seconds() -> f64 {
    // utime + stime of this process, from /proc (Linux), in clock ticks of 1/100 s.
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let fields: Vec<&str> = stat
        .rsplit_once(')')
        .map(|(_, rest)| rest.split_whitespace().collect())
        .unwrap_or_default();
    let ticks = |index: usize| fields.get(index).and_then(|v| v.parse::<f64>().ok());
    match (ticks(11), ticks(12)) {
        (Some(user), Some(system)) => (user + system) / 100.0,
        _ => f64::NAN,
    }
}

fn realistic_run(c: &mut Criterion) {
    let loaded = bluerov2();
    let duration_s = loaded.scenario.run.duration_s;
    let mut group = c.benchmark_group("bluerov2_realistic_600s");
    group.sample_size(10);
    group.sampling_mode(SamplingMode::Flat);
    group.measurement_time(Duration::from_secs(10));
    let mut factors = Vec::new();
    group.bench_function("inproc_lockstep", |b| {
        b.iter(|| {
            let cpu = cpu_seconds();
            let outcome = run_inprocess(&loaded, RunOptions::default()).expect("runs");
            factors.push((
                outcome.report.realtime_factor,
                duration_s / (cpu_seconds() - cpu),
            ));
            outcome.report.steps
        })
    });
    let mut udp_factors = Vec::new();
    group.bench_function("udp_lockstep", |b| {
        b.iter(|| {
            let cpu = cpu_seconds();
            let outcome =
                run_udp(&loaded, UdpPacing::Lockstep, RunOptions::default()).expect("runs");
            udp_factors.push((
                outcome.run.report.realtime_factor,
                duration_s / (cpu_seconds() - cpu),
            ));
            outcome.run.report.steps
        })
    });
    group.finish();
    let median = |factors: &mut Vec<(f64, f64)>| {
        factors.sort_by(|a, b| a.0.total_cmp(&b.0));
        factors[factors.len() / 2]
    };
    let (wall, cpu) = median(&mut factors);
    println!(
        "600 s realistic BlueROV2 run in-process: median {wall:.0}x real time on the wall clock, \
         {cpu:.0}x on CPU time"
    );
    let (wall, cpu) = median(&mut udp_factors);
    println!(
        "600 s realistic BlueROV2 run over UDP lockstep (30,000 tick/setpoint round trips): \
         median {wall:.0}x real time on the wall clock, {cpu:.0}x on CPU time"
    );
}

fn main() {
    let mut criterion = Criterion::default().configure_from_args();
    nav_control_step(&mut criterion);
    realistic_run(&mut criterion);
    criterion.final_summary();
}
