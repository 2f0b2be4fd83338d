//! NMPC safety and solver properties, without IPC or the CLI.

use nalgebra::Vector3;
use proptest::prelude::*;
use sprout_common::scenario::{PredictionModel, SolveMode};
use sprout_common::{Bounds, Obstacle, ReferencePoint, Scenario, kinematics};
use sprout_controller::{GrowthController, Nmpc, NmpcConfig, StepInput, StepStatus};

fn goal_window(goal: Vector3<f64>, n: usize) -> Vec<ReferencePoint> {
    vec![
        ReferencePoint {
            p: goal,
            q: kinematics::inverse(&goal),
        };
        n
    ]
}

fn config(name: &str) -> NmpcConfig {
    NmpcConfig::from_scenario(&Scenario::load(name).unwrap())
}

fn assert_input_safe(u: &Vector3<f64>, b: &Bounds) {
    assert!(u.iter().all(|v| v.is_finite()), "non-finite input {u:?}");
    assert!(u[0] >= 0.0, "ṡ < 0: {u:?}");
    assert_eq!(b.input_violation(u), 0.0, "input {u:?} outside bounds");
}

/// Closed loop with an ideal plant; returns the final tip error.
fn closed_loop(cfg: NmpcConfig, q0: Vector3<f64>, goal: Vector3<f64>, steps: usize) -> f64 {
    let bounds = cfg.bounds;
    let n = cfg.horizon;
    let ts = cfg.ts;
    let mut c = Nmpc::new(cfg).unwrap();
    let window = goal_window(goal, n);
    let (mut q, mut u_prev) = (q0, Vector3::zeros());
    for k in 0..steps {
        let r = c.step(&StepInput {
            t: k as f64 * ts,
            q,
            u_prev,
            window: &window,
        });
        assert_input_safe(&r.u, &bounds);
        assert!(!r.status.is_fallback(), "step {k}: {:?}", r.status);
        q += ts * r.u;
        u_prev = r.u;
    }
    (kinematics::forward(&q) - goal).norm()
}

#[test]
fn sqp_reaches_a_reachable_goal_from_straight() {
    let cfg = config("point-stabilization");
    let err = closed_loop(
        cfg,
        Vector3::new(0.4, 0.0, 0.0),
        Vector3::new(1.0, 1.0, 1.0),
        250,
    );
    assert!(err < 0.01, "tip error {err}");
}

#[test]
fn rti_reaches_a_reachable_goal_from_straight() {
    let mut cfg = config("point-stabilization");
    cfg.mode = SolveMode::Rti;
    let err = closed_loop(
        cfg,
        Vector3::new(0.4, 0.0, 0.0),
        Vector3::new(1.0, 1.0, 1.0),
        250,
    );
    assert!(err < 0.01, "tip error {err}");
}

#[test]
fn euler6_model_reaches_the_goal() {
    let mut cfg = config("point-stabilization");
    cfg.model = PredictionModel::Euler6;
    cfg.hessian = sprout_controller::HessianApprox::GaussNewton;
    let err = closed_loop(
        cfg,
        Vector3::new(0.4, 0.0, 0.0),
        Vector3::new(1.0, 1.0, 1.0),
        250,
    );
    assert!(err < 0.01, "tip error {err}");
}

#[test]
fn sqp_steps_report_kkt_below_tolerance_when_converged() {
    let cfg = config("point-stabilization");
    let tol = cfg.kkt_tolerance;
    let mut c = Nmpc::new(cfg).unwrap();
    let window = goal_window(Vector3::new(1.0, 1.0, 1.0), 10);
    let mut q = Vector3::new(0.4, 0.0, 0.0);
    let mut u_prev = Vector3::zeros();
    let mut converged = 0;
    for k in 0..100 {
        let r = c.step(&StepInput {
            t: k as f64 * 0.1,
            q,
            u_prev,
            window: &window,
        });
        if r.status == StepStatus::Converged {
            converged += 1;
            assert!(r.kkt_residual <= tol, "step {k}: kkt {}", r.kkt_residual);
        }
        q += 0.1 * r.u;
        u_prev = r.u;
    }
    assert!(converged >= 95, "only {converged}/100 steps converged");
}

#[test]
fn tip_inside_keep_out_zone_falls_back_to_safe_input() {
    let mut cfg = config("obstacle-avoidance");
    // Keep-out zone around the starting tip [0, 0, 0.4]: stage 1 cannot leave it.
    cfg.obstacles = vec![Obstacle {
        center: [0.0, 0.0, 0.4],
        radius: 0.2,
    }];
    let bounds = cfg.bounds;
    let mut c = Nmpc::new(cfg).unwrap();
    let window = goal_window(Vector3::new(1.0, 1.0, 1.0), 10);
    let r = c.step(&StepInput {
        t: 0.0,
        q: Vector3::new(0.4, 0.0, 0.0),
        u_prev: Vector3::zeros(),
        window: &window,
    });
    assert_eq!(r.status, StepStatus::FallbackZero);
    assert_eq!(r.u, Vector3::zeros());
    assert_input_safe(&r.u, &bounds);
}

#[test]
fn non_finite_measurement_is_rejected_without_solving() {
    let cfg = config("tracking");
    let mut c = Nmpc::new(cfg).unwrap();
    let window = goal_window(Vector3::new(1.0, 0.0, 2.0), 20);
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let r = c.step(&StepInput {
            t: 0.0,
            q: Vector3::new(0.9, bad, 0.0),
            u_prev: Vector3::zeros(),
            window: &window,
        });
        assert_eq!(r.status, StepStatus::RejectedInput);
        assert_eq!(r.sqp_iterations, 0);
        assert_eq!(r.u, Vector3::zeros());
    }
    let mut bad_window = window.clone();
    bad_window[3].p.x = f64::NAN;
    let r = c.step(&StepInput {
        t: 0.0,
        q: Vector3::new(0.9, 0.0, 0.0),
        u_prev: Vector3::zeros(),
        window: &bad_window,
    });
    assert_eq!(r.status, StepStatus::RejectedInput);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    /// Whatever the (finite, in-bounds) state and goal, the applied input is
    /// inside its bounds, ṡ ≥ 0, and finite — including θ = 0 exactly.
    #[test]
    fn applied_input_always_inside_bounds(
        s in 0.05f64..6.0,
        theta in prop_oneof![Just(0.0), -3.1f64..3.1],
        phi in -3.1f64..3.1,
        gx in -3.0f64..3.0, gy in -3.0f64..3.0, gz in -1.0f64..3.9,
        rti in any::<bool>(),
    ) {
        let mut cfg = config("obstacle-avoidance");
        cfg.mode = if rti { SolveMode::Rti } else { SolveMode::Sqp };
        cfg.max_sqp_iterations = 8;
        let bounds = cfg.bounds;
        let mut c = Nmpc::new(cfg).unwrap();
        let window = goal_window(Vector3::new(gx, gy, gz), 10);
        let mut q = Vector3::new(s, theta, phi);
        let mut u_prev = Vector3::zeros();
        for k in 0..3 {
            let r = c.step(&StepInput { t: k as f64 * 0.1, q, u_prev, window: &window });
            assert_input_safe(&r.u, &bounds);
            q += 0.1 * r.u;
            u_prev = r.u;
        }
    }
}
