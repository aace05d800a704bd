//! The step loop allocates nothing: a run twice as long makes exactly as many heap
//! allocations (setup and the end-of-run report only), for both designs on both plants.
//!
//! A counting global allocator counts this thread's `alloc` and `realloc` calls; the test
//! is a single `#[test]` so that no other test thread runs in this binary meanwhile.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use detumble::sim::config::RunConfig;
use detumble::sim::run::run;

struct Counting;

thread_local! {
    static CALLS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        CALLS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        CALLS.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations(text: &str, controller: &str, duration_s: f64) -> u64 {
    let mut cfg = RunConfig::from_toml_str(text).expect("valid study");
    cfg.scenario.duration_s = duration_s;
    let before = CALLS.with(Cell::get);
    let out = run(&cfg, controller, 7, false).expect("run");
    let after = CALLS.with(Cell::get);
    assert!(out.metrics.iter().any(|(_, v)| v.is_finite()), "{controller}: the run produced no metrics");
    after - before
}

const TWO_LINK: &str = r#"
[plant]
kind = "two-link"
[scenario]
duration_s = 1.0
dt_s = 1e-4
torque_limit_nm = 2.0
torque_filter_hz = 20.0
initial_q = [1.0, -0.5]
[scenario.measurement_errors]
position_amplitude = [1e-4, 8e-5]
velocity_amplitude = [3e-5, 2e-5]
phase_rad = [5.0, 3.0]
frequency_rad_s = [0.5, 0.7]
[scenario.disturbances.pulses]
kind = "pulse"
amplitude_nm = 15.0
width_s = 0.02
period_s = 0.5
[scenario.disturbances.noise]
kind = "uniform_noise"
amplitude_nm = 4e-6
hold_s = 1e-3
[controllers.backstepping]
design = "backstepping"
preset = "paper"
[controllers.hinf]
design = "hinf"
form = "johansson"
"#;

const SPACE_ROBOT: &str = r#"
[plant]
kind = "space-robot"
mass_factor = 1.1
[scenario]
duration_s = 0.1
dt_s = 1e-3
[scenario.disturbances.impulse]
kind = "pulse"
target = "end_effector"
force_n = 200.0
width_s = 0.01
times_s = [0.02]
[controllers.hinf]
design = "hinf"
form = "computed-torque"
[controllers.backstepping]
design = "backstepping"
preset = "sound"
[controllers.backstepping.observer]
channel = "kinematic"
"#;

#[test]
fn the_step_loop_does_not_allocate() {
    for (text, controller, short) in [
        (TWO_LINK, "backstepping", 0.5),
        (TWO_LINK, "hinf", 0.5),
        (SPACE_ROBOT, "hinf", 0.05),
        (SPACE_ROBOT, "backstepping", 0.05),
    ] {
        let a = allocations(text, controller, short);
        let b = allocations(text, controller, 2.0 * short);
        assert_eq!(a, b, "{controller}: {a} allocations for {short} s, {b} for {} s", 2.0 * short);
    }
}
