//! NMPC safety and solver properties, without IPC or the CLI.

use nalgebra::Vector3;
use proptest::prelude::*;
use sprout_common::scenario::{PredictionModel, QpSolver, SolveMode};
use sprout_common::sections::{Shape, shape_from3, shape_head3};
use sprout_common::{Obstacle, ReferencePoint, Scenario, SectionLayout, ShapeBounds, kinematics};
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

fn assert_input_safe(u: &Shape, b: &ShapeBounds) {
    assert!(
        u.iter().skip(3).all(|&v| v == 0.0),
        "padding not zero: {u:?}"
    );
    let u = &shape_head3(u);
    assert!(u.iter().all(|v| v.is_finite()), "non-finite input {u:?}");
    assert!(u[0] >= 0.0, "ṡ < 0: {u:?}");
    assert_eq!(
        b.input_violation(&SectionLayout::SINGLE, &shape_from3(u)),
        0.0,
        "input {u:?} outside bounds"
    );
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
            q: shape_from3(&q),
            u_prev: shape_from3(&u_prev),
            window: &window,
        });
        assert_input_safe(&r.u, &bounds);
        assert!(!r.status.is_fallback(), "step {k}: {:?}", r.status);
        q += ts * shape_head3(&r.u);
        u_prev = shape_head3(&r.u);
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
            q: shape_from3(&q),
            u_prev: shape_from3(&u_prev),
            window: &window,
        });
        if r.status == StepStatus::Converged {
            converged += 1;
            assert!(r.kkt_residual <= tol, "step {k}: kkt {}", r.kkt_residual);
        }
        q += 0.1 * shape_head3(&r.u);
        u_prev = shape_head3(&r.u);
    }
    assert!(converged >= 95, "only {converged}/100 steps converged");
}

/// An infeasible first QP: the banded solver (no infeasibility
/// certificate) gives up, Clarabel certifies it, and the step falls back to
/// u = 0 — the same outcome with Clarabel alone. The interior-point
/// iterations count both solvers' (the banded one ran first).
#[test]
fn tip_inside_keep_out_zone_falls_back_to_safe_input() {
    let mut iterations = Vec::new();
    for solver in [QpSolver::Banded, QpSolver::Clarabel] {
        let mut cfg = config("obstacle-avoidance");
        cfg.qp_solver = solver;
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
            q: shape_from3(&Vector3::new(0.4, 0.0, 0.0)),
            u_prev: Shape::zeros(),
            window: &window,
        });
        assert_eq!(r.status, StepStatus::FallbackZero, "{solver:?}");
        assert_eq!(r.u, Shape::zeros());
        assert_input_safe(&r.u, &bounds);
        iterations.push(r.qp_iterations);
    }
    assert!(
        iterations[0] > iterations[1],
        "the banded solver ran before Clarabel: {iterations:?}"
    );
}

#[test]
fn non_finite_measurement_is_rejected_without_solving() {
    let cfg = config("tracking");
    let mut c = Nmpc::new(cfg).unwrap();
    let window = goal_window(Vector3::new(1.0, 0.0, 2.0), 20);
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let r = c.step(&StepInput {
            t: 0.0,
            q: shape_from3(&Vector3::new(0.9, bad, 0.0)),
            u_prev: Shape::zeros(),
            window: &window,
        });
        assert_eq!(r.status, StepStatus::RejectedInput);
        assert_eq!(r.sqp_iterations, 0);
        assert_eq!(r.u, Shape::zeros());
    }
    let mut bad_window = window.clone();
    bad_window[3].p.x = f64::NAN;
    let r = c.step(&StepInput {
        t: 0.0,
        q: shape_from3(&Vector3::new(0.9, 0.0, 0.0)),
        u_prev: Shape::zeros(),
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
            let r = c.step(&StepInput { t: k as f64 * 0.1, q: shape_from3(&q), u_prev: shape_from3(&u_prev), window: &window });
            assert_input_safe(&r.u, &bounds);
            q += 0.1 * shape_head3(&r.u);
            u_prev = shape_head3(&r.u);
        }
    }
}

/// Closed loop of `cfg` toward `goal` with an ideal plant; every report.
fn reports(
    cfg: NmpcConfig,
    q0: Vector3<f64>,
    goal: Vector3<f64>,
    steps: usize,
) -> Vec<sprout_controller::StepReport> {
    let bounds = cfg.bounds;
    let (n, ts) = (cfg.horizon, cfg.ts);
    let mut c = Nmpc::new(cfg).unwrap();
    let window = goal_window(goal, n);
    let (mut q, mut u_prev) = (q0, Vector3::zeros());
    let mut out = Vec::new();
    for k in 0..steps {
        let r = c.step(&StepInput {
            t: k as f64 * ts,
            q: shape_from3(&q),
            u_prev: shape_from3(&u_prev),
            window: &window,
        });
        assert_input_safe(&r.u, &bounds);
        q += ts * shape_head3(&r.u);
        u_prev = shape_head3(&r.u);
        out.push(r);
    }
    out
}

/// RTI's one QP per sample is reported as an RTI step, not as
/// convergence, unless its KKT residual really meets the tolerance; the
/// cold first sample is solved to convergence.
#[test]
fn rti_steps_report_their_own_status() {
    let mut cfg = config("obstacle-avoidance");
    cfg.mode = SolveMode::Rti;
    let tol = cfg.kkt_tolerance;
    let rs = reports(
        cfg,
        Vector3::new(0.4, 0.0, 0.0),
        Vector3::new(1.0, 1.0, 1.0),
        120,
    );
    assert_eq!(rs[0].status, StepStatus::Converged);
    let mut rti = 0;
    for (k, r) in rs.iter().enumerate().skip(1) {
        assert_eq!(r.sqp_iterations, 1, "step {k}");
        match r.status {
            StepStatus::Converged => assert!(r.kkt_residual <= tol, "step {k}"),
            StepStatus::RtiStep => {
                assert!(r.kkt_residual > tol, "step {k}");
                rti += 1;
            }
            other => panic!("step {k}: {other:?}"),
        }
    }
    assert!(rti > 10, "only {rti} RTI steps above the tolerance");
    assert_eq!(
        StepStatus::from_code(StepStatus::RtiStep.code()),
        StepStatus::RtiStep
    );
    assert_eq!(StepStatus::RtiStep.code(), 6);
    assert_eq!(StepStatus::Infeasible.code(), 7);
    assert_eq!(StepStatus::from_code(7), StepStatus::Infeasible);
}

/// A budget far below one QP: Clarabel's deadline callback stops the first
/// QP within an interior-point iteration, the step reports `OutOfTime` and
/// applies a safe fallback input. Iteration counts show the stop; the
/// median solve time (a ratio, not a timed bound) shows it saved the time.
#[test]
fn a_tiny_time_budget_stops_within_one_qp_iteration() {
    let q0 = Vector3::new(0.4, 0.0, 0.0);
    let goal = Vector3::new(1.0, 1.0, 1.0);
    let free = reports(config("obstacle-avoidance"), q0, goal, 30);
    let mut cfg = config("obstacle-avoidance");
    cfg.time_budget = 1e-9;
    let tiny = reports(cfg, q0, goal, 30);
    for (k, r) in tiny.iter().enumerate() {
        assert_eq!(r.status, StepStatus::OutOfTime, "step {k}");
        assert!(r.sqp_iterations <= 1, "step {k}: {} QPs", r.sqp_iterations);
        assert!(
            r.qp_iterations <= 1,
            "step {k}: {} QP iterations",
            r.qp_iterations
        );
    }
    let median = |rs: &[sprout_controller::StepReport]| {
        let mut t: Vec<f64> = rs.iter().map(|r| r.solve_time).collect();
        t.sort_by(f64::total_cmp);
        t[t.len() / 2]
    };
    let (qp_free, qp_tiny): (u32, u32) = (
        free.iter().map(|r| r.qp_iterations).sum(),
        tiny.iter().map(|r| r.qp_iterations).sum(),
    );
    assert!(qp_free > 10 * qp_tiny.max(1), "{qp_free} vs {qp_tiny}");
    assert!(
        median(&tiny) < median(&free),
        "{} vs {}",
        median(&tiny),
        median(&free)
    );
}

/// A budget of a few QPs: each step stops with `OutOfTime` or converges,
/// never hits the iteration cap by running over.
#[test]
fn a_time_budget_is_reported_when_it_ends_a_step() {
    let q0 = Vector3::new(0.4, 0.0, 0.0);
    let goal = Vector3::new(1.0, 1.0, 1.0);
    let mut cfg = config("obstacle-avoidance");
    cfg.time_budget = 2e-4;
    let rs = reports(cfg, q0, goal, 60);
    for (k, r) in rs.iter().enumerate() {
        assert!(
            matches!(r.status, StepStatus::Converged | StepStatus::OutOfTime),
            "step {k}: {:?}",
            r.status
        );
    }
}

/// RTI with the preparation phase run before each sample
/// (`GrowthController::prepare` with a predicted state) gives the inputs
/// of RTI without it to the QP tolerance, whether the prediction is right
/// or off (q̂ and u₋₁ enter the exact-model QP linearly, so the feedback
/// phase corrects them exactly, up to rounding and where its warm-started
/// solve ends inside the tolerance).
#[test]
fn rti_preparation_before_the_instant_changes_nothing_but_when() {
    let mut cfg = config("obstacle-avoidance");
    cfg.mode = SolveMode::Rti;
    // The split is exact for QPs solved to their tolerance; a capped step
    // stops where its iterations end, which depends on its start.
    cfg.rti_qp_iterations = 0;
    let (n, ts) = (cfg.horizon, cfg.ts);
    let goal = Vector3::new(1.0, 1.0, 1.0);
    let window = goal_window(goal, n);
    for offset in [0.0, 1e-3] {
        let mut plain = Nmpc::new(cfg.clone()).unwrap();
        let mut split = Nmpc::new(cfg.clone()).unwrap();
        let (mut q, mut u_prev) = (Vector3::new(0.4, 0.0, 0.0), Vector3::zeros());
        let (mut worst, mut off): (f64, usize) = (0.0, 0);
        for k in 0..100 {
            let t = k as f64 * ts;
            if k > 0 {
                // The prediction the live loop makes, off by `offset`.
                let q_pred = q + Vector3::new(0.0, offset, -offset);
                GrowthController::prepare(
                    &mut split,
                    &StepInput {
                        t,
                        q: shape_from3(&q_pred),
                        u_prev: shape_from3(&u_prev),
                        window: &window,
                    },
                );
            }
            let input = StepInput {
                t,
                q: shape_from3(&q),
                u_prev: shape_from3(&u_prev),
                window: &window,
            };
            let (a, b) = (plain.step(&input), split.step(&input));
            assert_eq!(a.status, b.status, "step {k}");
            worst = worst.max((a.u - b.u).amax());
            if (a.u - b.u).amax() > 1e-9 {
                off += 1;
            }
            q += ts * shape_head3(&a.u);
            u_prev = shape_head3(&a.u);
        }
        // The feedback solve starts from the prepared QP's solution (a warm
        // start), so it ends elsewhere inside the QP tolerance: equal to
        // rounding, except where the interior-point path of a nearly
        // degenerate QP (here one step at either offset) ends elsewhere.
        // The banded solver may stop "almost solved" within 10⁴× of its
        // 1e-11 tolerances, and u = Δq/Ts scales by 10: 1e-5 with the
        // right prediction (measured 2.4e-6).
        assert!(off <= 2, "offset {offset}: {off} steps differ");
        let bound = if offset == 0.0 { 1e-5 } else { 1e-4 };
        assert!(worst < bound, "offset {offset}: input differs by {worst}");
    }
}
