//! The soak of `serve` (benches/support/soak.rs says what runs and what is measured): a
//! simulated day at the speed lockstep gives, or `SOAK_HOURS` of wall time (default 0.05: three
//! minutes, about an hour and a half of plant time here).
//!
//!     cargo bench --bench soak
//!     SOAK_HOURS=0.8 cargo bench --bench soak      # about a day of plant time at 30x

mod support;

use std::time::Duration;

fn main() {
    let hours: f64 = std::env::var("SOAK_HOURS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.05);
    let wall = Duration::from_secs_f64(hours * 3600.0);
    let warm_up = Duration::from_secs_f64((wall.as_secs_f64() / 10.0).clamp(5.0, 300.0));
    let windows = if hours >= 0.5 { 8 } else { 4 };
    println!(
        "{}: soak for {:.0} s of wall time ({:.0} s warm-up, {windows} windows)",
        support::binary(),
        wall.as_secs_f64(),
        warm_up.as_secs_f64()
    );
    println!("{}", support::soak::run(wall, warm_up, windows));
}
