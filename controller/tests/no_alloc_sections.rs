//! A controller step allocates nothing after construction, for any number
//! of sections (`docs/model.md` §7): a counting `#[global_allocator]` (per
//! thread, only while a flag is on) over closed-loop steps of 1-, 2- and
//! 3-section robots, SQP and RTI, whole-body avoidance with an obstacle in
//! the way. (The workspace's patched Clarabel resets its solve timers in
//! place; see the root test binary `tests/no_alloc/`, which also covers the
//! plant.)

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use nalgebra::Vector3;
use sprout_common::scenario::{AvoidMode, SolveMode};
use sprout_common::sections::{self, SectionLayout, Shape};
use sprout_common::{Bounds, Obstacle, ReferencePoint, Scenario, kinematics};
use sprout_controller::{GrowthController, Nmpc, NmpcConfig, StepInput};

struct Counting;

thread_local! {
    static ENABLED: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

fn record() {
    if ENABLED.try_with(Cell::get).unwrap_or(false) {
        let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        record();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        record();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        record();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations over `steps` closed-loop steps after `warmup` uncounted ones.
fn count(cfg: NmpcConfig, q0: Shape, goal: Vector3<f64>, warmup: usize, steps: usize) -> u64 {
    let (layout, bounds, ts, n) = (cfg.layout, cfg.bounds, cfg.ts, cfg.horizon);
    let mut c = Nmpc::new(cfg).unwrap();
    let window = vec![
        ReferencePoint {
            p: goal,
            q: kinematics::inverse(&goal),
        };
        n
    ];
    let (mut q, mut u_prev) = (q0, Shape::zeros());
    let mut tips = [Vector3::zeros(); 64];
    let mut total = 0;
    for k in 0..warmup + steps {
        let counting = k >= warmup;
        ALLOCS.with(|a| a.set(0));
        ENABLED.with(|e| e.set(counting));
        let input = StepInput {
            t: k as f64 * ts,
            q,
            u_prev,
            window: &window,
        };
        if k % 3 == 1 {
            c.prepare(&input);
        }
        let r = c.step(&input);
        std::hint::black_box(c.predicted_tips(&mut tips));
        ENABLED.with(|e| e.set(false));
        total += ALLOCS.with(Cell::get);
        q += ts * r.u;
        for i in 0..layout.dof() {
            q[i] = q[i].clamp(bounds.q_min[i], bounds.q_max[i]);
        }
        u_prev = r.u;
    }
    total
}

#[test]
fn steps_allocate_nothing_for_one_to_three_sections() {
    // The counter counts.
    ALLOCS.with(|a| a.set(0));
    ENABLED.with(|e| e.set(true));
    std::hint::black_box(vec![1u8; 16]);
    ENABLED.with(|e| e.set(false));
    assert_eq!(ALLOCS.with(Cell::get), 1);
    let base = NmpcConfig::from_scenario(&Scenario::load("point-stabilization").unwrap());
    for proximal in [&[][..], &[0.5][..], &[0.4, 0.4][..]] {
        for mode in [SolveMode::Sqp, SolveMode::Rti] {
            let mut cfg = base.clone();
            cfg.layout = SectionLayout::new(proximal).unwrap();
            cfg.bounds = Bounds::default().for_layout(&cfg.layout);
            cfg.mode = mode;
            cfg.avoid = AvoidMode::Body;
            cfg.body_radius = 0.05;
            cfg.tip_radius = 0.05;
            cfg.obstacles = vec![Obstacle {
                center: [0.25, 0.25, 0.75],
                radius: 0.12,
            }];
            let mut q0 = Shape::zeros();
            q0[0] = 0.4;
            let mut q_goal = Shape::zeros();
            q_goal.as_mut_slice()[..cfg.layout.dof()]
                .copy_from_slice(&[0.8, 0.6, 0.8, 0.7, 0.8, 0.2, 0.3][..cfg.layout.dof()]);
            let goal = sections::shape_tip(&cfg.layout, &q_goal);
            let n = cfg.layout.sections();
            let allocs = count(cfg, q0, goal, 20, 200);
            eprintln!("{n} section(s) {mode:?}: {allocs} allocations in 200 steps");
            assert_eq!(allocs, 0, "{n} section(s) {mode:?}");
        }
    }
}
