//! The closed loop of a built-in scenario (controller, plant at `Ts/10`,
//! reference) and the plant alone: nothing allocated over [`STEPS`]
//! controller steps after [`WARMUP_STEPS`] of warm-up.

use std::cell::Cell;

use nalgebra::Vector3;
use sprout_common::scenario::{ControllerKind, SolveMode};
use sprout_common::{ReferencePoint, Scenario, Shape};
use sprout_controller::{GrowthController, StepInput};
use sprout_plant::{PlantConfig, SimulatedPlant};
use sprout_reference::Reference;

use crate::{ALLOCS, Counts, ENABLED, counted, paused};

const WARMUP_STEPS: usize = 20;
const STEPS: usize = 1_000;
const TICKS_PER_STEP: usize = 10;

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
    measure_scenario(name, Scenario::load(name).unwrap(), mode)
}

/// [`measure`] of a scenario edited by the test.
fn measure_scenario(name: &str, mut scenario: Scenario, mode: Option<SolveMode>) -> (Counts, Work) {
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
    assert_nmpc_of(name, Scenario::load(name).unwrap(), mode);
}

fn assert_nmpc_of(name: &str, scenario: Scenario, mode: SolveMode) {
    let (counts, work) = measure_scenario(name, scenario, Some(mode));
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

/// Delayed, lagging actuators in the plant, the controller's delay
/// compensation over the inputs sent and its lag model.
#[test]
fn nmpc_with_delayed_lagging_actuators_allocates_nothing() {
    let mut scenario = Scenario::load("tracking").unwrap();
    scenario.plant.actuators = sprout_common::scenario::ActuatorSpec {
        lag: vec![0.1],
        delay: 0.25,
    };
    assert!(scenario.controller.compensate_delay && scenario.controller.compensate_lag);
    assert_nmpc_of(
        "tracking (delay 0.25 s, lag 0.1 s)",
        scenario,
        SolveMode::Sqp,
    );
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

/// The plant seen through its sensors: tracker frames captured and
/// delivered late, lengths, wrong blobs rejected, a dropout coasted
/// through, bad measurements dropped — the estimator fusing all of it,
/// over q and the lagging actuators' states.
#[test]
fn sensed_plant_and_its_estimator_allocate_nothing() {
    let mut scenario = Scenario::load("tracking-camera").unwrap();
    let spec = scenario.plant.sensors.as_mut().unwrap();
    spec.estimator.actuator_noise = [0.02, 0.03, 0.03];
    spec.tracker.outlier_every = 2.0;
    spec.tracker.dropout_probability = 0.05;
    spec.tracker.dropouts = vec![[30.0, 31.0]];
    let mut plant =
        sprout_plant::SensedPlant::new(&scenario, scenario.plant.sensors.as_ref().unwrap());
    let u = sprout_common::sections::shape_from3(&Vector3::new(0.01, 0.01, -0.02));
    let ts = scenario.ts;
    plant.set_input(&u, 0.0);
    plant.advance(ts, 0.0);
    let ((), counts) = counted(|| {
        for k in 1..STEPS {
            let t = k as f64 * ts;
            plant.set_input(&u, t);
            plant.advance(ts, t);
            let nan = sprout_plant::Measurement::Length {
                captured: t,
                s: f64::NAN,
            };
            plant.estimator_mut().observe(&nan, t + ts);
            assert!(plant.estimate().q.iter().all(|v| v.is_finite()));
        }
    });
    let e = plant.estimator_counts();
    println!(
        "sensed plant: {} periods, {} frames fused, {} rejected, {} dropped: {} allocations, {} reallocations",
        STEPS,
        e.tips_fused,
        e.rejected,
        e.dropped(),
        counts.allocs,
        counts.reallocs
    );
    assert!(e.rejected >= 40 && e.dropped() >= 999, "{e:?}");
    assert_eq!((counts.allocs, counts.reallocs), (0, 0));
}
