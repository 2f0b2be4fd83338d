//! The first QP of an SQP step starts from the previous step's last QP
//! solution shifted by one stage: same closed loop to the tolerances,
//! fewer interior-point iterations.

use nalgebra::Vector3;
use sprout_common::{ReferencePoint, Scenario, kinematics};

use super::prediction::Q;
use super::{NmpcConfig, NmpcCore};
use crate::StepStatus;

/// A closed loop with an ideal plant on `name`'s goal, `shifted` or cold
/// first QPs: the inputs and the total QP iterations.
fn closed_loop(name: &str, goal: Vector3<f64>, steps: usize, shifted: bool) -> (Vec<Q<3>>, u32) {
    let cfg = NmpcConfig::from_scenario(&Scenario::load(name).unwrap());
    let ts = cfg.ts;
    let window = vec![
        ReferencePoint {
            p: goal,
            q: kinematics::inverse(&goal),
        };
        cfg.horizon
    ];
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
        // Both solve every SQP step to the KKT tolerance (1e-6) and every QP
        // to 1e-11; the converged plans agree far closer than the first
        // (measured 1e-13 on both scenes).
        let worst = warm
            .iter()
            .zip(&cold)
            .map(|(a, b)| (a - b).amax())
            .fold(0.0, f64::max);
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
