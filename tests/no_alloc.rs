//! The step loop allocates nothing: a run's heap allocations do not grow with its length.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

use auvpilot::config::Scenario;
use auvpilot::sitl::{run_inprocess, RunOptions};

struct CountingAllocator;

thread_local! {
    // Per thread: the run is single-threaded, and the test harness's own threads allocate now
    // and then while they wait (seen as 6 vs 10 allocations in one CI run).
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count_one() {
    // `try_with`: no panic when a thread allocates while its locals are torn down.
    let _ = ALLOCATIONS.try_with(|count| count.set(count.get() + 1));
}

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_one();
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_one();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations_for(duration_s: f64, controller: &str) -> u64 {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("missions/paper_circle.toml");
    let overrides = vec![
        format!("run.duration_s={duration_s}"),
        "run.metric_start_s=1".to_string(),
        format!("controller.kind=\"{controller}\""),
        "environment.noise.position_m=0.01".to_string(),
        "environment.noise.sample_loss_rate=0.1".to_string(),
    ];
    let loaded = Scenario::load(&path, &overrides).unwrap();
    let before = allocations();
    let outcome = run_inprocess(&loaded, RunOptions::default()).unwrap();
    let after = allocations();
    assert!(outcome.report.steps > 0);
    after - before
}

#[test]
fn step_loop_does_not_allocate() {
    for controller in ["dlasmc", "ci-dlasmc", "pid", "fftc"] {
        let short = allocations_for(5.0, controller);
        let long = allocations_for(200.0, controller);
        // The counter sees the run's set-up (its buffers), so it is counting this thread.
        assert!(short > 0, "{controller}: no allocation counted at all");
        // 5,000 steps or 200,000: the same set-up allocations, none per step.
        assert_eq!(
            short, long,
            "{controller}: {short} allocations for 5 s, {long} for 200 s"
        );
    }
}
