//! Lockstep SITL over UDP: the 600 s paper scenario, 600,000 state/setpoint round trips over two
//! loopback sockets (the target is under 10 s on the 2-core reference machine, above 60x real
//! time). Each iteration is a whole run (seconds), so samples are few and flat; the median wall
//! time and the service's state-to-setpoint latency (p50, p99, measured inside the service) are
//! printed at the end. The in-process run of the same scenario is measured alongside, for scale.
//!
//! `cargo bench --bench lockstep`

use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use criterion::{Criterion, SamplingMode};

use auvpilot::config::{LoadedScenario, Scenario};
use auvpilot::service::latency::LatencySummary;
use auvpilot::sitl::udp::{run_udp, UdpPacing};
use auvpilot::sitl::{run_inprocess, RunOptions};

fn paper() -> LoadedScenario {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    Scenario::load(&root.join("missions/paper_circle.toml"), &[]).expect("the paper scenario loads")
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn lockstep(c: &mut Criterion) {
    let loaded = paper();
    let runs: Mutex<Vec<(f64, LatencySummary)>> = Mutex::new(Vec::new());
    let mut group = c.benchmark_group("lockstep_600s_paper");
    group.sample_size(10);
    group.sampling_mode(SamplingMode::Flat);
    group.warm_up_time(Duration::from_millis(1));
    group.measurement_time(Duration::from_secs(60));
    group.bench_function("udp", |b| {
        b.iter_custom(|iterations| {
            let mut total = Duration::ZERO;
            for _ in 0..iterations {
                let started = Instant::now();
                let outcome = run_udp(&loaded, UdpPacing::Lockstep, RunOptions::default())
                    .expect("the UDP run completes");
                let wall = started.elapsed();
                total += wall;
                runs.lock()
                    .unwrap()
                    .push((wall.as_secs_f64(), outcome.service.latency));
            }
            total
        })
    });
    group.finish();
    let mut group = c.benchmark_group("inproc_600s_paper");
    group.sample_size(10);
    group.sampling_mode(SamplingMode::Flat);
    group.measurement_time(Duration::from_secs(3));
    group.bench_function("inproc", |b| {
        b.iter(|| run_inprocess(&loaded, RunOptions::default()).expect("the run completes"))
    });
    group.finish();

    let runs = runs.into_inner().unwrap();
    let mut walls: Vec<f64> = runs.iter().map(|(wall, _)| *wall).collect();
    let mut p50: Vec<f64> = runs.iter().map(|(_, latency)| latency.p50_us).collect();
    let mut p99: Vec<f64> = runs.iter().map(|(_, latency)| latency.p99_us).collect();
    let wall = median(&mut walls);
    println!(
        "UDP lockstep, 600 s paper scenario, {} runs: median wall time {wall:.2} s ({:.0}x real \
         time; min {:.2} s, max {:.2} s); service state-to-setpoint latency median of runs: \
         p50 {:.1} us, p99 {:.1} us",
        runs.len(),
        600.0 / wall,
        walls.first().copied().unwrap_or(0.0),
        walls.last().copied().unwrap_or(0.0),
        median(&mut p50),
        median(&mut p99),
    );
}

fn main() {
    let mut criterion = Criterion::default().configure_from_args();
    lockstep(&mut criterion);
    criterion.final_summary();
}
