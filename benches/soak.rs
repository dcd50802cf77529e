//! The soak of `serve` (benches/support/soak.rs says what runs and what is measured), for
//! `SOAK_HOURS` of wall time at most (default 0.05: three minutes), at a plant step of
//! `SOAK_PLANT_STEP_S` (default the paper's 0.001 s), until the plant's clock reaches
//! `SOAK_PLANT_HOURS` if given, flying `missions/$SOAK_SCENARIO` (default paper_circle.toml).
//!
//!     cargo bench --bench soak
//!     # a simulated day at a real vehicle's 50 Hz (4.3 million control steps):
//!     SOAK_SCENARIO=bluerov2_circle.toml SOAK_PLANT_STEP_S=0.02 SOAK_PLANT_HOURS=24 \
//!         SOAK_HOURS=3 cargo bench --bench soak

mod support;

use std::time::Duration;

fn env_f64(name: &str) -> Option<f64> {
    std::env::var(name).ok().and_then(|s| s.parse().ok())
}

fn main() {
    let hours = env_f64("SOAK_HOURS").unwrap_or(0.05);
    let wall = Duration::from_secs_f64(hours * 3600.0);
    let plan = support::soak::Plan {
        wall,
        warm_up: Duration::from_secs_f64((wall.as_secs_f64() / 10.0).clamp(5.0, 300.0)),
        windows: if hours >= 0.5 { 8 } else { 4 },
        plant_step_s: env_f64("SOAK_PLANT_STEP_S").unwrap_or(0.001),
        plant_s: env_f64("SOAK_PLANT_HOURS").map(|h| h * 3600.0),
        scenario: std::env::var("SOAK_SCENARIO").unwrap_or_else(|_| "paper_circle.toml".into()),
    };
    println!(
        "{}: soak for at most {:.0} s of wall time ({:.0} s warm-up, {} windows), plant step \
         {} s, until plant time {}",
        support::binary(),
        plan.wall.as_secs_f64(),
        plan.warm_up.as_secs_f64(),
        plan.windows,
        plan.plant_step_s,
        plan.plant_s
            .map_or("the end".to_string(), |s| format!("{s:.0} s"))
    );
    println!("{}", support::soak::run(&plan));
}
