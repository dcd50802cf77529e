//! The short soak in the suite (the day is `cargo bench --bench soak`): the real `serve`
//! against `sim --lockstep` for 15 s of wall time (a few minutes of plant time), a ground
//! station polling a parameter and uploading missions throughout (benches/support/soak.rs).
//!
//! Bounds with margins a noisy machine cannot cross by itself: resident memory grows at most
//! 1 MiB after the 5 s warm-up; the states taken equal the plant's clock exactly (no step lost
//! or doubled, no counter wrapped); telemetry's time_boot_ms never goes back; and the ground is
//! answered in every window (parameters and uploads).

#[path = "../benches/support/mod.rs"]
mod support;

use std::time::Duration;

#[test]
fn a_short_soak_keeps_memory_flat_and_the_state_count_on_the_plant_clock() {
    let figures = support::soak::run(&support::soak::Plan {
        wall: Duration::from_secs(15),
        warm_up: Duration::from_secs(5),
        windows: 2,
        plant_step_s: 0.001,
        plant_s: None,
        scenario: "paper_circle.toml".to_string(),
    });
    println!("{figures}");
    assert!(
        figures.rss_growth_kib <= 1024,
        "resident memory grew {} KiB after the warm-up\n{figures}",
        figures.rss_growth_kib
    );
    assert!(figures.plant_time_s > 20.0, "{figures}");
    assert!(figures.status_lines >= 10, "{figures}");
    assert_eq!(figures.state_count_drift, 0, "{figures}");
    assert_eq!(figures.time_boot_backwards, 0, "{figures}");
    assert!(figures.last_time_boot_ms > 0, "no telemetry\n{figures}");
    for window in &figures.windows {
        assert!(window.param_answers > 10, "{figures}");
        assert!(window.uploads_accepted >= 1, "{figures}");
    }
    assert!(figures.link_stats.contains("control_errors=0"), "{figures}");
}
