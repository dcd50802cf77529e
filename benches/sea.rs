//! The sea figures of issue 19 (`cargo bench --bench sea`): the realistic BlueROV2 loop in a
//! current from four directions, on plants that are not the autopilot's vehicle file, and at
//! 20 Hz streams, each beside its target, then the sea campaign (missions/campaign_sea.toml) on
//! every core with its wall time and its worst runs. Figures, not timings: each case is one
//! deterministic 600 s in-process run, so the numbers are the same on every machine; only the
//! wall times vary.

use std::path::Path;
use std::time::Instant;

use auvpilot::campaign::{render_table, run_campaign, thread_pool, CampaignPlan, Shard};
use auvpilot::config::Scenario;
use auvpilot::sitl::realistic::LoopFigures;
use auvpilot::sitl::{run_inprocess, RunOptions};

/// The targets for a case: radial rms (m), heading max (rad), thruster command TV as a
/// multiple of the still-water run's (none: not a target), refused measurements (%).
#[derive(Clone, Copy)]
struct Target {
    radial_rms_m: f64,
    heading_max_rad: f64,
    tv_ratio: Option<f64>,
    refused_percent: f64,
}

const CURRENT: Target = Target {
    radial_rms_m: 0.05,
    heading_max_rad: 0.10,
    tv_ratio: None,
    refused_percent: 1.0,
};
const PLANT: Target = Target {
    tv_ratio: Some(3.0),
    ..CURRENT
};
const FAST_STREAMS: Target = Target {
    radial_rms_m: 0.02,
    heading_max_rad: 0.05,
    ..CURRENT
};

/// One case: its name, its scenario, its overrides and its target.
type Case = (
    &'static str,
    &'static str,
    &'static [&'static str],
    Option<Target>,
);

const CASES: [Case; 9] = [
    ("still water (nominal)", "bluerov2_realistic", &[], None),
    (
        "0.3 m/s current +-0.05 towards 0 deg",
        "bluerov2_current",
        &[],
        Some(CURRENT),
    ),
    (
        "0.3 m/s current +-0.05 towards 90 deg",
        "bluerov2_current",
        &["environment.current.direction_deg=90"],
        Some(CURRENT),
    ),
    (
        "0.3 m/s current +-0.05 towards 180 deg",
        "bluerov2_current",
        &["environment.current.direction_deg=180"],
        Some(CURRENT),
    ),
    (
        "0.3 m/s current +-0.05 towards 270 deg",
        "bluerov2_current",
        &["environment.current.direction_deg=270"],
        Some(CURRENT),
    ),
    (
        "plant von Benzon behind Wu",
        "bluerov2_mismatch",
        &[],
        Some(PLANT),
    ),
    (
        "plant inertia x0.7",
        "bluerov2_realistic",
        &["plant.inertia_factor=0.7"],
        Some(PLANT),
    ),
    (
        "plant inertia x1.3",
        "bluerov2_realistic",
        &["plant.inertia_factor=1.3"],
        Some(PLANT),
    ),
    (
        "20 Hz / 50 ms streams, still water",
        "bluerov2_realistic",
        &[
            "sensors.attitude.rate_hz=20",
            "sensors.local_position.rate_hz=20",
            "sensors.attitude.latency_s=0.05",
            "sensors.local_position.latency_s=0.05",
        ],
        Some(FAST_STREAMS),
    ),
];

fn run_case(scenario: &str, overrides: &[&str]) -> LoopFigures {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("missions/{scenario}.toml"));
    let overrides: Vec<String> = overrides.iter().map(|text| text.to_string()).collect();
    let loaded = Scenario::load(&path, &overrides).expect("the case loads");
    let outcome = run_inprocess(&loaded, RunOptions::default()).expect("the case runs");
    outcome.report.realistic_loop.expect("a realistic-loop run")
}

fn refused_percent(figures: &LoopFigures) -> f64 {
    let seen = figures.messages_fused + figures.rejected;
    100.0 * figures.rejected as f64 / seen.max(1) as f64
}

fn largest_tv(figures: &LoopFigures) -> f64 {
    figures
        .thruster_tv_per_s
        .iter()
        .copied()
        .fold(0.0, f64::max)
}

/// `0.0150 (<= 0.05 yes)`.
fn against(value: f64, limit: Option<f64>, digits: usize) -> String {
    match limit {
        Some(limit) => format!(
            "{value:.digits$} (<= {limit} {})",
            if value <= limit { "yes" } else { "NO" }
        ),
        None => format!("{value:.digits$}"),
    }
}

fn print_cases() {
    println!(
        "{:<40} {:>22} {:>22} {:>20} {:>10} {:>18}",
        "case (600 s)", "radial rms m", "heading max rad", "refused %", "TV max/s", "TV / nominal"
    );
    let mut nominal_tv = None;
    for (name, scenario, overrides, target) in CASES {
        let figures = run_case(scenario, overrides);
        let tv = largest_tv(&figures);
        let nominal = *nominal_tv.get_or_insert(tv);
        println!(
            "{name:<40} {:>22} {:>22} {:>20} {tv:>10.3} {:>18}",
            against(
                figures.radial_error_rms_m,
                target.map(|t| t.radial_rms_m),
                4
            ),
            against(
                figures.heading_error_max_rad,
                target.map(|t| t.heading_max_rad),
                4
            ),
            against(
                refused_percent(&figures),
                target.map(|t| t.refused_percent),
                2
            ),
            against(tv / nominal, target.and_then(|t| t.tv_ratio), 1),
        );
    }
}

fn print_campaign() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/campaign_sea.toml");
    let plan = CampaignPlan::load(&path, &[]).expect("the sea campaign loads");
    let pool = thread_pool(0).expect("a thread pool");
    let started = Instant::now();
    let rows = run_campaign(&plan, Shard::ALL, &pool, &|_| {}).expect("the campaign runs");
    let wall_s = started.elapsed().as_secs_f64();
    let meeting = rows
        .iter()
        .filter_map(|row| row.metrics.as_ref()?.realistic_loop)
        .filter(|l| {
            l.radial_error_rms_m <= 0.05
                && l.heading_error_max_rad <= 0.10
                && l.refused_fraction <= 0.01
        })
        .count();
    println!(
        "\nmissions/campaign_sea.toml: {} runs of 300 s in {wall_s:.1} s wall time on {} threads; \
         {meeting} of them within 0.05 m radial rms, 0.10 rad heading max and 1 % refused",
        rows.len(),
        pool.current_num_threads()
    );
    let table = render_table(&plan.name, &rows);
    let worst = table
        .split("\nworst run per figure")
        .nth(1)
        .expect("the summary names its worst runs");
    println!("worst run per figure{worst}");
}

fn main() {
    print_cases();
    print_campaign();
}
