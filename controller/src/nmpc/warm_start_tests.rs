//! The first QP of an SQP step starts from the previous step's last QP
//! solution shifted by one stage: same closed loop to the tolerances,
//! fewer interior-point iterations; the shifted plan holds its last input.

use nalgebra::Vector3;
use sprout_common::{ReferencePoint, Scenario, kinematics};

use super::prediction::Q;
use super::{NmpcConfig, NmpcCore};
use crate::StepStatus;
use crate::num::nan_max;

/// The reference window of a goal: the goal at every stage.
fn goal_window(goal: Vector3<f64>, horizon: usize) -> Vec<ReferencePoint> {
    vec![
        ReferencePoint {
            p: goal,
            q: kinematics::inverse(&goal),
        };
        horizon
    ]
}

/// A closed loop with an ideal plant on `name`'s goal, `shifted` or cold
/// first QPs: the inputs and the total QP iterations.
fn closed_loop(name: &str, goal: Vector3<f64>, steps: usize, shifted: bool) -> (Vec<Q<3>>, u32) {
    let mut cfg = NmpcConfig::from_scenario(&Scenario::load(name).unwrap());
    // Both loops solved far past the default KKT tolerance (1e-6), so the
    // comparison sees the starts, not where inside it each SQP stopped.
    // 1e-10 is not far enough on obstacle-avoidance: near the goal (step
    // 72) KKT 2e-11 and 4e-11 left θ̇ 1e-7 apart, a flat direction.
    cfg.kkt_tolerance = 1e-12;
    let ts = cfg.ts;
    let window = goal_window(goal, cfg.horizon);
    let mut core = NmpcCore::<3>::new(cfg).unwrap();
    let (mut q, mut u_prev) = (Q::<3>::new(0.4, 0.0, 0.0), Q::<3>::zeros());
    let (mut inputs, mut qp_iterations) = (Vec::new(), 0);
    for k in 0..steps {
        if !shifted {
            core.banded_key = None;
        }
        let r = core.solve_step(&q, &u_prev, &window);
        assert_eq!(
            r.status,
            StepStatus::Converged,
            "step {k} (shifted {shifted})"
        );
        let u = Q::<3>::new(r.u[0], r.u[1], r.u[2]);
        qp_iterations += r.qp_iterations;
        inputs.push(u);
        q += ts * u;
        u_prev = u;
    }
    (inputs, qp_iterations)
}

#[test]
fn the_shifted_start_of_the_first_qp_keeps_the_closed_loop_and_saves_iterations() {
    for name in ["obstacle-avoidance", "tracking"] {
        let goal = Vector3::new(1.0, 1.0, 1.0);
        let (warm, warm_its) = closed_loop(name, goal, 80, true);
        let (cold, cold_its) = closed_loop(name, goal, 80, false);
        // Both solve every SQP step to KKT 1e-12; the converged plans
        // agree far closer than the bound (measured 2.4e-12 and 1e-13).
        let worst = warm
            .iter()
            .zip(&cold)
            .map(|(a, b)| (a - b).amax())
            .fold(0.0, nan_max);
        assert!(worst < 1e-8, "{name}: inputs differ by {worst}");
        assert!(
            warm_its < cold_its,
            "{name}: {warm_its} QP iterations shifted, {cold_its} cold"
        );
        eprintln!(
            "{name}: QP iterations {warm_its} shifted, {cold_its} cold, inputs within {worst:.1e}"
        );
    }
}

#[test]
fn the_warm_start_holds_the_last_input_within_the_bounds() {
    let cfg = NmpcConfig::from_scenario(&Scenario::load("tracking").unwrap());
    let (nh, s_max) = (cfg.horizon, cfg.bounds.q_max[0]);
    assert!(nh >= 3 && s_max.is_finite());
    let mut core = NmpcCore::<3>::new(cfg).unwrap();
    // A plan moving at a constant input: the shifted plan continues it.
    let q0 = Q::<3>::new(0.5, 0.2, -0.3);
    let d = Q::<3>::new(0.004, 0.01, -0.02);
    let ramp = |core: &mut NmpcCore<3>, q0: Q<3>| {
        for k in 0..nh {
            let q = q0 + (k + 1) as f64 * d;
            core.iterate.x[3 * k..3 * k + 3].copy_from_slice(q.as_slice());
        }
        core.iterate.has_plan = true;
    };
    ramp(&mut core, q0);
    core.warm_start(&q0);
    for k in 0..nh {
        let want = q0 + (k + 2) as f64 * d;
        let got = Q::<3>::from_column_slice(&core.iterate.x[3 * k..3 * k + 3]);
        assert!(
            (got - want).amax() < 1e-15,
            "stage {}: {got} vs {want}",
            k + 1
        );
    }
    // Where holding the input would leave a bound (s here), the plan stops
    // there: the last stage repeats the one before it.
    let q0 = Q::<3>::new(s_max - (nh as f64 + 0.5) * d[0], 0.2, -0.3);
    ramp(&mut core, q0);
    core.warm_start(&q0);
    let last = Q::<3>::from_column_slice(&core.iterate.x[3 * (nh - 1)..3 * nh]);
    assert_eq!(last, q0 + nh as f64 * d);
    // A plan on the bound, the held entry past it by rounding only: held,
    // and put back on the bound.
    let q0 = Q::<3>::new(s_max - nh as f64 * d[0], 0.2, -0.3);
    ramp(&mut core, q0);
    let k = 3 * (nh - 1);
    core.iterate.x[k] = s_max;
    core.iterate.x[k - 3] = s_max - 1e-10;
    core.warm_start(&q0);
    let last = &core.iterate.x[3 * (nh - 1)..3 * nh];
    let want = q0 + (nh + 1) as f64 * d;
    assert_eq!(last[0], s_max);
    assert!((last[1] - want[1]).abs() < 1e-15 && (last[2] - want[2]).abs() < 1e-15);
}

#[test]
fn after_a_reset_the_first_step_is_a_fresh_controllers() {
    for name in ["obstacle-avoidance", "tracking"] {
        let cfg = NmpcConfig::from_scenario(&Scenario::load(name).unwrap());
        let window = goal_window(Vector3::new(1.0, 1.0, 1.0), cfg.horizon);
        let ts = cfg.ts;
        let q0 = Q::<3>::new(0.4, 0.0, 0.0);
        let mut fresh = NmpcCore::<3>::new(cfg.clone()).unwrap();
        let first = fresh.solve_step(&q0, &Q::<3>::zeros(), &window);
        // A used controller: 30 steps towards the goal, then reset.
        let mut used = NmpcCore::<3>::new(cfg).unwrap();
        let (mut q, mut u_prev) = (q0, Q::<3>::zeros());
        for _ in 0..30 {
            let r = used.solve_step(&q, &u_prev, &window);
            let u = Q::<3>::new(r.u[0], r.u[1], r.u[2]);
            q += ts * u;
            u_prev = u;
        }
        used.reset();
        let again = used.solve_step(&q0, &Q::<3>::zeros(), &window);
        // Nothing of the forgotten plan (nor the banded solver's last
        // solution) starts the new one.
        assert_eq!(again.u, first.u, "{name}");
        assert_eq!(
            (again.qp_iterations, again.sqp_iterations),
            (first.qp_iterations, first.sqp_iterations),
            "{name}"
        );
    }
}

/// Without a plan and without obstacles the first plan heads for the
/// reference within every bound (each stage's tip nearer its reference
/// than q̂'s), and the first step converges from it.
#[test]
fn a_cold_start_heads_for_the_reference_within_the_bounds() {
    let s = Scenario::load("three-section-tracking").unwrap();
    let cfg = NmpcConfig::from_scenario(&s);
    assert!(cfg.obstacles.is_empty());
    let (ts, nh, b, layout) = (cfg.ts, cfg.horizon, cfg.bounds, cfg.layout);
    let q0 = s.initial_shape();
    let q_hat = Q::<7>::from_fn(|i, _| q0[i]);
    let reference = sprout_reference::Reference::from_spec(&s.reference);
    let mut window = vec![ReferencePoint::default(); nh];
    reference.window_into(0.0, ts, &mut window);
    let mut core = NmpcCore::<7>::new(cfg).unwrap();
    core.cost.load_window(&window);
    core.heading_start(&q_hat);
    let x = core.iterate.x.clone();
    let tip0 = sprout_common::sections::tip(&layout, &q_hat);
    let mut prev = q_hat;
    for k in 0..nh {
        let q = Q::<7>::from_column_slice(&x[7 * k..7 * k + 7]);
        for i in 0..7 {
            let u = (q[i] - prev[i]) / ts;
            assert!(
                u >= b.u_min[i] - 1e-9 && u <= b.u_max[i] + 1e-9,
                "stage {k} input {i}: {u}"
            );
            assert!(
                q[i] >= b.q_min[i] && q[i] <= b.q_max[i],
                "stage {k} entry {i}"
            );
        }
        let r = window[k].p;
        let tip = sprout_common::sections::tip(&layout, &q);
        assert!(
            (tip - r).norm() < (tip0 - r).norm(),
            "stage {k}: {} against q̂'s {}",
            (tip - r).norm(),
            (tip0 - r).norm()
        );
        prev = q;
    }
    let r = core.solve_step(&q_hat, &Q::<7>::zeros(), &window);
    assert_eq!(r.status, StepStatus::Converged);
}
