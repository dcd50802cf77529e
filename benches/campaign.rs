//! Campaign wall time: a 64-run campaign of 600 s paper-scenario runs on every core (the target
//! is under 5 s on the 2-core reference machine), and a 16-run campaign on 1 thread and on 2, to
//! show that the runs spread over both cores. Each iteration is a whole campaign (seconds), so
//! samples are few and flat; the medians and the 1-thread / 2-thread ratio are printed at the end.

use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use criterion::{Criterion, SamplingMode};

use auvpilot::campaign::{run_campaign, thread_pool, CampaignPlan, RunRow, Shard};

/// 4 controllers x 2 nominal inertias x 2 currents x 2 disturbances x 2 noise levels.
const SIXTY_FOUR: &str = r#"
controller = ["dlasmc", "dlasmc+", "ci-dlasmc", "fixed-smc"]
nominal_inertia_factor = [1.0, 1.3]
current_speed_m_s = [0.0, 0.5]
disturbance_amplitude = [150.0, 450.0]
noise_level = [0.0, 1.0]
"#;

/// 4 controllers x 2 nominal inertias x 2 currents.
const SIXTEEN: &str = r#"
controller = ["dlasmc", "dlasmc+", "ci-dlasmc", "fixed-smc"]
nominal_inertia_factor = [1.0, 1.3]
current_speed_m_s = [0.0, 0.5]
"#;

fn plan(name: &str, variations: &str) -> CampaignPlan {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scenario = root.join("missions/paper_circle.toml");
    let text = format!(
        "name = {name:?}\nscenario = {:?}\nset = [\"guidance.join_time_s=20\"]\n[variations]\n{variations}",
        scenario.display().to_string()
    );
    CampaignPlan::load_str(&text, &root.join("benches/campaign.toml"), &[])
        .expect("the benchmark campaign is valid")
}

/// Per-iteration wall times, and the rows of the last iteration, by benchmark name.
struct Measured {
    name: &'static str,
    times_s: Vec<f64>,
    rows: Vec<RunRow>,
}

static MEASURED: Mutex<Vec<Measured>> = Mutex::new(Vec::new());

fn record(name: &'static str, time_s: f64, rows: Vec<RunRow>) {
    let mut measured = MEASURED.lock().unwrap_or_else(|poison| poison.into_inner());
    match measured.iter_mut().find(|m| m.name == name) {
        Some(entry) => {
            entry.times_s.push(time_s);
            entry.rows = rows;
        }
        None => measured.push(Measured {
            name,
            times_s: vec![time_s],
            rows,
        }),
    }
}

fn bench_campaign(c: &mut Criterion, name: &'static str, plan: &CampaignPlan, threads: usize) {
    let pool = thread_pool(threads).expect("a thread pool");
    let mut group = c.benchmark_group("campaign");
    group
        .sample_size(10)
        .sampling_mode(SamplingMode::Flat)
        .warm_up_time(Duration::from_millis(100))
        // One campaign per sample: criterion notes that it cannot fit its target time; fine.
        .measurement_time(Duration::from_secs(1));
    group.bench_function(name, |b| {
        b.iter_custom(|iterations| {
            let mut total = Duration::ZERO;
            for _ in 0..iterations {
                let started = Instant::now();
                let rows =
                    run_campaign(plan, Shard::ALL, &pool, &|_| {}).expect("the campaign runs");
                let elapsed = started.elapsed();
                total += elapsed;
                assert_eq!(rows.len(), plan.runs.len());
                record(name, elapsed.as_secs_f64(), rows);
            }
            total
        })
    });
    group.finish();
}

fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let middle = sorted.len() / 2;
    if sorted.len().is_multiple_of(2) {
        (sorted[middle - 1] + sorted[middle]) / 2.0
    } else {
        sorted[middle]
    }
}

fn print_summary() {
    let measured = MEASURED.lock().unwrap_or_else(|poison| poison.into_inner());
    let find = |name: &str| measured.iter().find(|m| m.name == name);
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    // Other processes on the machine stretch wall times; the load average tells.
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "\ncampaign benchmark summary ({cores} cores available; load average {})",
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    if let Some(m) = find("64 runs x 600 s, all cores") {
        let diverged = m.rows.iter().filter(|row| row.diverged).count();
        let fastest = m.times_s.iter().copied().fold(f64::INFINITY, f64::min);
        let slowest = m.times_s.iter().copied().fold(0.0, f64::max);
        println!(
            "  64 runs x 600 s, all cores: median {:.2} s over {} campaigns (fastest {fastest:.2} s, slowest {slowest:.2} s; target < 5 s); {diverged} runs diverged",
            median(&m.times_s),
            m.times_s.len()
        );
    }
    if let (Some(one), Some(two)) = (
        find("16 runs x 600 s, 1 thread"),
        find("16 runs x 600 s, 2 threads"),
    ) {
        let (t1, t2) = (median(&one.times_s), median(&two.times_s));
        let run_sum: f64 = two.rows.iter().map(|row| row.wall_time_s).sum();
        println!(
            "  16 runs x 600 s: 1 thread {t1:.2} s, 2 threads {t2:.2} s: 1-thread / 2-thread = {:.2}",
            t1 / t2
        );
        println!(
            "  16 runs on 2 threads: campaign wall time {:.2} s against {run_sum:.2} s of summed run times ({:.2}x)",
            two.times_s.last().copied().unwrap_or(f64::NAN),
            run_sum / two.times_s.last().copied().unwrap_or(f64::NAN)
        );
    }
}

fn main() {
    let mut criterion = Criterion::default().configure_from_args();
    let sixteen = plan("bench16", SIXTEEN);
    let sixty_four = plan("bench64", SIXTY_FOUR);
    assert_eq!(sixteen.runs.len(), 16);
    assert_eq!(sixty_four.runs.len(), 64);
    bench_campaign(&mut criterion, "16 runs x 600 s, 1 thread", &sixteen, 1);
    bench_campaign(&mut criterion, "16 runs x 600 s, 2 threads", &sixteen, 2);
    // 0 threads: rayon's default, one per core.
    bench_campaign(&mut criterion, "64 runs x 600 s, all cores", &sixty_four, 0);
    criterion.final_summary();
    print_summary();
}
