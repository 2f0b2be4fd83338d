//! The control loop allocates nothing after warm-up.
//!
//! A counting `#[global_allocator]` wraps `System`. Counting is per thread
//! and only while a thread-local flag is on, so the other tests of this
//! binary (running on their own threads) cannot pollute a count.
//!
//! Each case builds a controller, the plant and the reference, warms up for
//! [`WARMUP_STEPS`] closed-loop steps, then counts allocations and
//! reallocations over [`STEPS`] controller steps closed through the plant at
//! `Ts/10` ([`TICKS_PER_STEP`] plant ticks per step: 10,000 ticks).
//!
//! Clarabel 0.11.1 as published allocates once per QP solve in its solve
//! timers (`InnerTimer::reset` drops and re-creates the "IP iteration"
//! sub-timer map); the workspace uses a copy patched to reset them in place
//! (`vendor/clarabel/SPROUT-PATCH.md`). Without that patch the NMPC cases
//! here fail with exactly one allocation per QP solve.
//!
//! Set `SPROUT_ALLOC_BACKTRACE=n` to print the backtraces of the first `n`
//! counted allocations of each case, and `SPROUT_ALLOC_BACKTRACE_SKIP=text`
//! to leave out those containing `text` (e.g. `start_as_current`).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use nalgebra::Vector3;
use sprout_common::scenario::{ControllerKind, SolveMode};
use sprout_common::{ReferencePoint, Scenario, Shape};
use sprout_controller::{GrowthController, StepInput};
use sprout_plant::{PlantConfig, SimulatedPlant};
use sprout_reference::Reference;

const WARMUP_STEPS: usize = 20;
const STEPS: usize = 1_000;
const TICKS_PER_STEP: usize = 10;

struct Counting;

thread_local! {
    static ENABLED: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
    static REALLOCS: Cell<u64> = const { Cell::new(0) };
    static DEALLOCS: Cell<u64> = const { Cell::new(0) };
    /// Backtraces still to print.
    static BACKTRACES: Cell<u32> = const { Cell::new(0) };
}

/// Count one event on this thread if counting is on there; print the
/// backtrace of an allocation while `BACKTRACES` is not used up.
fn record(counter: &'static std::thread::LocalKey<Cell<u64>>, trace: bool) {
    // `try_with`: the allocator also runs while thread locals are torn down.
    if !ENABLED.try_with(Cell::get).unwrap_or(false) {
        return;
    }
    let _ = counter.try_with(|c| c.set(c.get() + 1));
    if trace && BACKTRACES.try_with(Cell::get).unwrap_or(0) > 0 {
        paused(|| {
            let bt = std::backtrace::Backtrace::force_capture().to_string();
            let skip = std::env::var("SPROUT_ALLOC_BACKTRACE_SKIP").ok();
            if !skip.is_some_and(|s| bt.contains(&s)) {
                BACKTRACES.with(|b| b.set(b.get() - 1));
                eprintln!("counted allocation:\n{bt}");
            }
        });
    }
}

/// Run `f` with counting off on this thread (for diagnostics that allocate).
fn paused(f: impl FnOnce()) {
    let was = ENABLED.with(|e| e.replace(false));
    f();
    ENABLED.with(|e| e.set(was));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        record(&ALLOCS, true);
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        record(&ALLOCS, true);
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        record(&REALLOCS, true);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        record(&DEALLOCS, false);
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocator events on this thread while counting was on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Counts {
    allocs: u64,
    reallocs: u64,
    deallocs: u64,
}

/// Run `f` with counting on (this thread only) and return its events.
fn counted<T>(f: impl FnOnce() -> T) -> (T, Counts) {
    let backtraces = std::env::var("SPROUT_ALLOC_BACKTRACE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    for c in [&ALLOCS, &REALLOCS, &DEALLOCS] {
        c.with(|c| c.set(0));
    }
    BACKTRACES.with(|b| b.set(backtraces));
    ENABLED.with(|e| e.set(true));
    let out = f();
    ENABLED.with(|e| e.set(false));
    let counts = Counts {
        allocs: ALLOCS.with(Cell::get),
        reallocs: REALLOCS.with(Cell::get),
        deallocs: DEALLOCS.with(Cell::get),
    };
    (out, counts)
}

/// Controller, plant and reference of one closed loop.
struct Loop {
    ts: f64,
    controller: Box<dyn GrowthController + Send>,
    plant: SimulatedPlant,
    reference: Reference,
    window: Vec<ReferencePoint>,
    u_prev: Shape,
    k: usize,
}

/// What the counted part of a run did.
#[derive(Debug, Default, Clone, Copy)]
struct Work {
    steps: usize,
    ticks: usize,
    /// QPs solved (Σ `sqp_iterations`) and their interior-point iterations.
    qp_solves: u64,
    qp_iterations: u64,
    fallbacks: usize,
    /// Allocations inside `GrowthController::step`.
    step_allocs: u64,
    /// Steps that allocated at all.
    odd_steps: usize,
}

impl Loop {
    fn new(scenario: &Scenario) -> Self {
        Self {
            ts: scenario.ts,
            controller: sprout_controller::from_scenario(scenario).unwrap(),
            plant: SimulatedPlant::new(
                &PlantConfig::from_scenario(scenario),
                scenario.initial_shape(),
            ),
            reference: Reference::from_spec(&scenario.reference),
            window: vec![ReferencePoint::default(); scenario.controller.horizon],
            u_prev: Shape::zeros(),
            k: 0,
        }
    }

    /// `steps` controller steps, each held over `TICKS_PER_STEP` plant ticks.
    fn run(&mut self, steps: usize, work: &mut Work) {
        let dt = self.ts / TICKS_PER_STEP as f64;
        for _ in 0..steps {
            let t = self.k as f64 * self.ts;
            let q = self.plant.configuration();
            self.reference.window_into(t, self.ts, &mut self.window);
            let before = ALLOCS.with(Cell::get);
            let report = self.controller.step(&StepInput {
                t,
                q,
                u_prev: self.u_prev,
                window: &self.window,
            });
            let allocs = ALLOCS.with(Cell::get) - before;
            work.step_allocs += allocs;
            if allocs != 0 {
                work.odd_steps += 1;
                if ENABLED.with(Cell::get) {
                    paused(|| {
                        eprintln!(
                            "step {} (t = {t:.1} s): {allocs} allocations, {} QPs, {:?}",
                            self.k, report.sqp_iterations, report.status
                        );
                    });
                }
            }
            assert!(report.u.iter().all(|v| v.is_finite()));
            self.plant.set_input(&report.u, t);
            for i in 0..TICKS_PER_STEP {
                let tick = self.plant.advance(dt, t + i as f64 * dt);
                assert!(tick.q.iter().all(|v| v.is_finite()));
                work.ticks += 1;
            }
            self.u_prev = report.u;
            self.k += 1;
            work.steps += 1;
            work.qp_solves += u64::from(report.sqp_iterations);
            work.qp_iterations += u64::from(report.qp_iterations);
            work.fallbacks += usize::from(report.status.is_fallback());
        }
    }
}

/// Warm up, then count over `STEPS` steps; prints and returns the counts.
fn measure(name: &str, mode: Option<SolveMode>) -> (Counts, Work) {
    let mut scenario = Scenario::load(name).unwrap();
    if let Some(mode) = mode {
        scenario.controller.mode = mode;
    }
    let mut lp = Loop::new(&scenario);
    lp.run(WARMUP_STEPS, &mut Work::default());
    let mut work = Work::default();
    let ((), counts) = counted(|| lp.run(STEPS, &mut work));
    println!(
        "{name} ({}): {} steps, {} plant ticks, {} QP solves ({} IP iterations): \
         {} allocations ({} in controller steps), {} reallocations, {} deallocations",
        mode.map_or("-", |m| match m {
            SolveMode::Sqp => "sqp",
            SolveMode::Rti => "rti",
        }),
        work.steps,
        work.ticks,
        work.qp_solves,
        work.qp_iterations,
        counts.allocs,
        work.step_allocs,
        counts.reallocs,
        counts.deallocs,
    );
    assert_eq!(work.steps, STEPS);
    assert_eq!(work.ticks, STEPS * TICKS_PER_STEP);
    assert_eq!(work.fallbacks, 0, "{name}: fallback steps");
    (counts, work)
}

/// NMPC: nothing allocated, reallocated or freed over the counted steps.
fn assert_nmpc(name: &str, mode: SolveMode) {
    let (counts, work) = measure(name, Some(mode));
    assert!(work.qp_solves >= STEPS as u64);
    assert_eq!(work.odd_steps, 0, "{name} {mode:?}: steps that allocated");
    assert_eq!(
        (counts.allocs, counts.reallocs, counts.deallocs),
        (0, 0, 0),
        "{name} {mode:?}: {} QP solves",
        work.qp_solves
    );
}

#[test]
fn nmpc_sqp_tracking_allocates_nothing() {
    assert_nmpc("tracking", SolveMode::Sqp);
}

#[test]
fn nmpc_rti_tracking_allocates_nothing() {
    assert_nmpc("tracking", SolveMode::Rti);
}

#[test]
fn nmpc_sqp_obstacle_avoidance_allocates_nothing() {
    assert_nmpc("obstacle-avoidance", SolveMode::Sqp);
}

#[test]
fn nmpc_rti_obstacle_avoidance_allocates_nothing() {
    assert_nmpc("obstacle-avoidance", SolveMode::Rti);
}

#[test]
fn jacobian_controller_allocates_nothing() {
    let scenario = Scenario::load("jacobian").unwrap();
    assert_eq!(scenario.controller.kind, ControllerKind::Jacobian);
    let (counts, _) = measure("jacobian", None);
    assert_eq!((counts.allocs, counts.reallocs), (0, 0));
}

/// The plant alone, with the seeded disturbance drawn at every input.
#[test]
fn plant_ticks_allocate_nothing() {
    let scenario = Scenario::load("robustness").unwrap();
    assert!(scenario.plant.disturbance.is_some());
    let mut plant = SimulatedPlant::new(
        &PlantConfig::from_scenario(&scenario),
        scenario.initial_shape(),
    );
    let u = sprout_common::sections::shape_from3(&Vector3::new(0.05, 0.01, -0.02));
    let dt = scenario.ts / TICKS_PER_STEP as f64;
    plant.set_input(&u, 0.0);
    plant.advance(dt, 0.0);
    let ((), counts) = counted(|| {
        for k in 0..STEPS {
            let t = k as f64 * scenario.ts;
            plant.set_input(&u, t);
            for i in 0..TICKS_PER_STEP {
                plant.advance(dt, t + i as f64 * dt);
            }
        }
    });
    println!(
        "plant (disturbed): {} inputs, {} ticks: {} allocations, {} reallocations",
        STEPS,
        STEPS * TICKS_PER_STEP,
        counts.allocs,
        counts.reallocs
    );
    assert_eq!((counts.allocs, counts.reallocs), (0, 0));
}
