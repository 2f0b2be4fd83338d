//! Multi-section robots (`docs/model.md` §7) through the pure API: closed
//! loops with an exact-integrator plant written here (`q += u·Ts`, clamped
//! to the configuration bounds), every step converged (KKT ≤ 1e-6) and safe
//! (inputs inside the per-entry bounds, padding zero), the tip reaching a
//! reachable goal; RTI, whole-body avoidance over every section, the
//! Jacobian baseline and the refusals.

use nalgebra::Vector3;
use sprout_common::scenario::{AvoidMode, PredictionModel, QpSolver, SolveMode};
use sprout_common::sections::{self, SectionLayout, Shape};
use sprout_common::{Bounds, Obstacle, ReferencePoint, Scenario, ShapeBounds, kinematics};
use sprout_controller::{
    GrowthController, JacobianController, Nmpc, NmpcConfig, NmpcError, StepInput, StepStatus,
};

/// The point-stabilization controller settings for a robot of `proximal`
/// fixed lengths, default bounds spread over every section.
fn config(proximal: &[f64]) -> NmpcConfig {
    let mut cfg = NmpcConfig::from_scenario(&Scenario::load("point-stabilization").unwrap());
    cfg.layout = SectionLayout::new(proximal).unwrap();
    cfg.bounds = Bounds::default().for_layout(&cfg.layout);
    cfg
}

/// q of `layout` from `[s, θ_1, φ_1, …]`.
fn shape(v: &[f64]) -> Shape {
    let mut q = Shape::zeros();
    q.as_mut_slice()[..v.len()].copy_from_slice(v);
    q
}

fn goal_window(goal: Vector3<f64>, n: usize) -> Vec<ReferencePoint> {
    vec![
        ReferencePoint {
            p: goal,
            q: kinematics::inverse(&goal),
        };
        n
    ]
}

fn assert_safe(layout: &SectionLayout, u: &Shape, b: &ShapeBounds) {
    assert!(u.iter().all(|v| v.is_finite()), "non-finite input {u:?}");
    assert!(
        u.iter().skip(layout.dof()).all(|&v| v == 0.0),
        "padding not zero: {u:?}"
    );
    assert!(u[0] >= 0.0, "ṡ < 0: {u:?}");
    assert_eq!(
        b.input_violation(layout, u),
        0.0,
        "input {u:?} outside bounds"
    );
}

/// The plant: exact integrator, clamped to the configuration bounds.
fn integrate(q: &mut Shape, u: &Shape, ts: f64, b: &ShapeBounds) {
    *q += ts * u;
    for i in 0..sections::MAX_DOF {
        q[i] = q[i].clamp(b.q_min[i], b.q_max[i]);
    }
}

struct Run {
    final_error: f64,
    converged: usize,
    steps: usize,
    worst_kkt: f64,
    min_clearance: f64,
}

/// Closed loop of `cfg` from `q0` toward `goal`.
fn closed_loop(cfg: NmpcConfig, q0: Shape, goal: Vector3<f64>, steps: usize) -> Run {
    let (layout, bounds, ts, n) = (cfg.layout, cfg.bounds, cfg.ts, cfg.horizon);
    let (obstacles, body_radius, tip_radius) =
        (cfg.obstacles.clone(), cfg.body_radius, cfg.tip_radius);
    let tol = cfg.kkt_tolerance;
    let mut c = Nmpc::new(cfg).unwrap();
    assert_eq!(c.layout(), layout);
    let window = goal_window(goal, n);
    let (mut q, mut u_prev) = (q0, Shape::zeros());
    let mut run = Run {
        final_error: f64::NAN,
        converged: 0,
        steps,
        worst_kkt: 0.0,
        min_clearance: f64::INFINITY,
    };
    for k in 0..steps {
        let r = c.step(&StepInput {
            t: k as f64 * ts,
            q,
            u_prev,
            window: &window,
        });
        assert_safe(&layout, &r.u, &bounds);
        assert!(!r.status.is_fallback(), "step {k}: {:?}", r.status);
        if r.status == StepStatus::Converged {
            run.converged += 1;
            assert!(r.kkt_residual <= tol, "step {k}: kkt {}", r.kkt_residual);
        }
        if r.kkt_residual.is_finite() {
            run.worst_kkt = run.worst_kkt.max(r.kkt_residual);
        }
        // The plan and its tips are the robot's size and agree.
        let tips: Vec<_> = c.planned_tips().collect();
        let plan: Vec<_> = c.planned_configurations().collect();
        assert_eq!((tips.len(), plan.len()), (n, n));
        let mut published = [Vector3::zeros(); 64];
        assert_eq!(c.predicted_tips(&mut published), n);
        assert_eq!(&published[..n], &tips[..]);
        for (p, qk) in tips.iter().zip(&plan) {
            assert!(qk.iter().skip(layout.dof()).all(|&v| v == 0.0));
            assert!((sections::shape_tip(&layout, qk) - p).norm() < 1e-12);
        }
        integrate(&mut q, &r.u, ts, &bounds);
        u_prev = r.u;
        if let Some(cl) =
            sections::shape_body_clearance(&layout, &q, &obstacles, body_radius, tip_radius)
        {
            run.min_clearance = run.min_clearance.min(cl);
        }
    }
    run.final_error = (sections::shape_tip(&layout, &q) - goal).norm();
    run
}

/// A goal the robot of `layout` reaches from `q0`: the tip of a bent
/// configuration with a longer distal section.
fn reachable_goal(layout: &SectionLayout, q_goal: &[f64]) -> Vector3<f64> {
    sections::shape_tip(layout, &shape(q_goal))
}

#[test]
fn two_sections_sqp_converge_every_step_and_reach_the_goal() {
    let cfg = config(&[0.5]);
    let goal = reachable_goal(&cfg.layout, &[0.8, 0.6, 0.3, 0.7, 1.2]);
    let run = closed_loop(cfg, shape(&[0.4, 0.0, 0.0, 0.0, 0.0]), goal, 250);
    eprintln!(
        "2 sections: goal {goal:?} error {:.2e}, {}/{} converged, worst kkt {:.2e}",
        run.final_error, run.converged, run.steps, run.worst_kkt
    );
    assert_eq!(run.converged, run.steps, "every step converged");
    assert!(run.worst_kkt <= 1e-6);
    assert!(run.final_error < 0.01, "tip error {}", run.final_error);
}

#[test]
fn three_sections_sqp_converge_every_step_and_reach_the_goal() {
    let cfg = config(&[0.4, 0.4]);
    let goal = reachable_goal(&cfg.layout, &[0.7, 0.5, 0.2, 0.5, 1.0, -0.4, 2.0]);
    let run = closed_loop(cfg, shape(&[0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]), goal, 250);
    eprintln!(
        "3 sections: goal {goal:?} error {:.2e}, {}/{} converged, worst kkt {:.2e}",
        run.final_error, run.converged, run.steps, run.worst_kkt
    );
    assert_eq!(run.converged, run.steps, "every step converged");
    assert!(run.worst_kkt <= 1e-6);
    assert!(run.final_error < 0.01, "tip error {}", run.final_error);
}

#[test]
fn three_sections_rti_reach_the_goal() {
    let mut cfg = config(&[0.4, 0.4]);
    cfg.mode = SolveMode::Rti;
    let goal = reachable_goal(&cfg.layout, &[0.7, 0.5, 0.2, 0.5, 1.0, -0.4, 2.0]);
    let run = closed_loop(cfg, shape(&[0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]), goal, 250);
    eprintln!(
        "3 sections RTI: error {:.2e}, {}/{} converged",
        run.final_error, run.converged, run.steps
    );
    assert!(run.final_error < 0.01, "tip error {}", run.final_error);
}

#[test]
fn four_sections_sqp_reach_the_goal() {
    let cfg = config(&[0.3, 0.3, 0.3]);
    let goal = reachable_goal(&cfg.layout, &[0.6, 0.4, 0.2, 0.4, 1.0, -0.3, 2.0, 0.3, 0.5]);
    let q0 = shape(&[0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let run = closed_loop(cfg, q0, goal, 250);
    eprintln!(
        "4 sections: error {:.2e}, {}/{} converged, worst kkt {:.2e}",
        run.final_error, run.converged, run.steps, run.worst_kkt
    );
    assert_eq!(run.converged, run.steps, "every step converged");
    assert!(run.final_error < 0.01, "tip error {}", run.final_error);
}

/// Whole-body avoidance over every section: an obstacle on the straight
/// line between the start and the goal region of the proximal section.
#[test]
fn two_sections_keep_the_whole_body_out_of_an_obstacle() {
    let mut cfg = config(&[0.5]);
    cfg.avoid = AvoidMode::Body;
    cfg.body_radius = 0.05;
    cfg.tip_radius = 0.05;
    cfg.obstacles = vec![Obstacle {
        center: [0.25, 0.25, 0.75],
        radius: 0.12,
    }];
    let goal = reachable_goal(&cfg.layout, &[0.8, 0.6, 0.8, 0.7, 0.8]);
    let q0 = shape(&[0.4, 0.0, 0.0, 0.0, 0.0]);
    // Tip-only avoidance drives the body through the obstacle: the case
    // is one where the body rows matter.
    let mut tip_only = cfg.clone();
    tip_only.avoid = AvoidMode::Tip;
    let tip_run = closed_loop(tip_only, q0, goal, 300);
    let run = closed_loop(cfg, q0, goal, 300);
    eprintln!(
        "2 sections body: error {:.2e}, {}/{} converged, min dense body clearance {:.2e} (tip-only avoidance: {:.2e})",
        run.final_error, run.converged, run.steps, run.min_clearance, tip_run.min_clearance
    );
    assert!(
        tip_run.min_clearance < -0.01,
        "tip-only {}",
        tip_run.min_clearance
    );
    assert!(
        run.min_clearance >= -1e-4,
        "clearance {}",
        run.min_clearance
    );
    assert_eq!(run.converged, run.steps);
    assert!(run.final_error < 0.01, "tip error {}", run.final_error);
}

#[test]
fn euler6_and_configuration_weights_are_refused_for_several_sections() {
    let mut cfg = config(&[0.5]);
    cfg.model = PredictionModel::Euler6;
    cfg.hessian = sprout_controller::HessianApprox::GaussNewton;
    assert!(matches!(
        Nmpc::new(cfg),
        Err(NmpcError::Euler6MultiSection(2))
    ));
    let mut cfg = config(&[0.5]);
    cfg.weights.q[4] = 1.0;
    assert!(matches!(
        Nmpc::new(cfg),
        Err(NmpcError::ConfigurationWeight { index: 4, .. })
    ));
}

/// A non-finite entry, padding included, is a rejected measurement.
#[test]
fn non_finite_padding_is_rejected() {
    let cfg = config(&[0.5]);
    let mut c = Nmpc::new(cfg).unwrap();
    let window = goal_window(Vector3::new(0.3, 0.3, 1.0), 10);
    let mut q = shape(&[0.4, 0.0, 0.0, 0.0, 0.0]);
    q[7] = f64::NAN;
    let r = c.step(&StepInput {
        t: 0.0,
        q,
        u_prev: Shape::zeros(),
        window: &window,
    });
    assert_eq!(r.status, StepStatus::RejectedInput);
    assert_eq!(r.u, Shape::zeros());
}

/// The damped least-squares baseline moves a 3-section tip to a reachable
/// goal and stays inside the input bounds.
#[test]
fn jacobian_baseline_reaches_a_goal_with_three_sections() {
    let layout = SectionLayout::new(&[0.4, 0.4]).unwrap();
    let bounds = Bounds::default().for_layout(&layout);
    let mut c = JacobianController::new([1.0; 3], layout, bounds);
    let goal = reachable_goal(&layout, &[0.7, 0.5, 0.2, 0.5, 1.0, -0.4, 2.0]);
    let window = goal_window(goal, 1);
    let mut q = shape(&[0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let mut u_prev = Shape::zeros();
    for k in 0..600 {
        let r = c.step(&StepInput {
            t: k as f64 * 0.1,
            q,
            u_prev,
            window: &window,
        });
        assert_safe(&layout, &r.u, &bounds);
        integrate(&mut q, &r.u, 0.1, &bounds);
        u_prev = r.u;
    }
    let err = (sections::shape_tip(&layout, &q) - goal).norm();
    eprintln!("jacobian 3 sections: error {err:.2e}");
    assert!(err < 0.02, "tip error {err}");
}

/// A two-section scenario file (proximal length, per-section initial
/// angles and bounds) builds both controllers; the NMPC keeps the
/// per-section rate bound of the distal section and reaches the goal.
#[test]
fn a_two_section_scenario_file_builds_both_controllers() {
    let text = r#"
name = "two-sections"
ts = 0.1
duration = 20.0
proximal_lengths = [0.5]
initial = { s = 0.4, theta = [0.0, 0.0], phi = [0.0, 0.0] }
avoid = "body"
[[section_bounds]]
[[section_bounds]]
theta_rate = [-0.1, 0.1]
[reference]
kind = "goal"
position = [0.5, 0.3, 0.9]
[controller]
horizon = 10
"#;
    let s = Scenario::from_toml(text, "two-sections").unwrap();
    let layout = s.layout();
    assert_eq!(layout.sections(), 2);
    let bounds = s.shape_bounds();
    assert_eq!(bounds.u_max[3], 0.1);
    let goal = Vector3::new(0.5, 0.3, 0.9);
    let window = goal_window(goal, s.controller.horizon);
    for kind in ["nmpc", "jacobian"] {
        let mut s = s.clone();
        s.controller.kind = match kind {
            "nmpc" => sprout_common::scenario::ControllerKind::Nmpc,
            _ => sprout_common::scenario::ControllerKind::Jacobian,
        };
        let mut c = sprout_controller::build(&s).unwrap();
        let (mut q, mut u_prev) = (s.initial_shape(), Shape::zeros());
        let mut fastest_theta2: f64 = 0.0;
        for k in 0..s.steps() {
            let r = c.step(&StepInput {
                t: k as f64 * s.ts,
                q,
                u_prev,
                window: &window,
            });
            assert_safe(&layout, &r.u, &bounds);
            fastest_theta2 = fastest_theta2.max(r.u[3].abs());
            integrate(&mut q, &r.u, s.ts, &bounds);
            u_prev = r.u;
        }
        let err = (sections::shape_tip(&layout, &q) - goal).norm();
        eprintln!("{kind}: error {err:.2e}, |θ̇_2| ≤ {fastest_theta2:.3}");
        assert!(fastest_theta2 <= 0.1);
        if kind == "nmpc" {
            assert!(err < 0.01, "{kind}: tip error {err}");
        }
    }
}

/// RTI with the preparation run before each sample gives the inputs of
/// RTI without it for a 2-section robot, for both QP solvers: to the QP
/// tolerance (q̂ and u₋₁ enter the QP linearly), and exactly with Clarabel
/// when the prediction is right (no warm start there).
#[test]
fn two_section_rti_preparation_changes_nothing_but_when() {
    let mut cfg = config(&[0.5]);
    cfg.mode = SolveMode::Rti;
    // The split is exact for QPs solved to their tolerance; a capped step
    // stops where its iterations end, which depends on its start.
    cfg.rti_qp_iterations = 0;
    cfg.avoid = AvoidMode::Body;
    cfg.body_radius = 0.05;
    cfg.tip_radius = 0.05;
    cfg.obstacles = vec![Obstacle {
        center: [0.25, 0.25, 0.75],
        radius: 0.12,
    }];
    let (layout, bounds, n, ts) = (cfg.layout, cfg.bounds, cfg.horizon, cfg.ts);
    let goal = reachable_goal(&layout, &[0.8, 0.6, 0.8, 0.7, 0.8]);
    let window = goal_window(goal, n);
    // The inputs' resolution of each QP solver: Clarabel solves to 1e-11;
    // the banded solver may stop "almost solved" within 10⁴× of that
    // (the normal equations' conditioning), and u = Δq/Ts scales by 10.
    for (solver, eps) in [(QpSolver::Clarabel, 1e-9), (QpSolver::Banded, 1e-5)] {
        cfg.qp_solver = solver;
        for offset in [0.0, 1e-3] {
            let mut plain = Nmpc::new(cfg.clone()).unwrap();
            let mut split = Nmpc::new(cfg.clone()).unwrap();
            let (mut q, mut u_prev) = (shape(&[0.4, 0.0, 0.0, 0.0, 0.0]), Shape::zeros());
            let (mut worst, mut off): (f64, usize) = (0.0, 0);
            for k in 0..150 {
                let t = k as f64 * ts;
                if k > 0 {
                    let mut q_pred = q;
                    q_pred[3] += offset;
                    q_pred[4] -= offset;
                    GrowthController::prepare(
                        &mut split,
                        &StepInput {
                            t,
                            q: q_pred,
                            u_prev,
                            window: &window,
                        },
                    );
                }
                let input = StepInput {
                    t,
                    q,
                    u_prev,
                    window: &window,
                };
                let (a, b) = (plain.step(&input), split.step(&input));
                assert_eq!(a.status, b.status, "step {k}");
                worst = worst.max((a.u - b.u).amax());
                if (a.u - b.u).amax() > eps {
                    off += 1;
                }
                integrate(&mut q, &a.u, ts, &bounds);
                u_prev = a.u;
            }
            eprintln!(
                "{solver:?}, offset {offset}: worst input difference {worst:.2e}, {off} steps > {eps:e}"
            );
            if offset == 0.0 && solver == QpSolver::Clarabel {
                assert_eq!(worst, 0.0);
            } else {
                // The banded solver's feedback solve starts warm from the
                // prepared QP's solution and ends elsewhere inside its
                // tolerance.
                assert!(off <= 3, "{solver:?}, offset {offset}: {off} steps differ");
                assert!(
                    worst < 1e-4,
                    "{solver:?}, offset {offset}: input differs by {worst}"
                );
            }
        }
    }
}

mod props {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// Whatever the (finite, in-bounds) 2- or 3-section state and goal
        /// (reachable or not), every applied input is finite, inside its
        /// per-entry bounds, ṡ ≥ 0 and zero past 2n + 1 — θ_i = 0 exactly
        /// included.
        #[test]
        fn applied_input_always_inside_bounds(
            three in any::<bool>(),
            s in 0.05f64..3.0,
            angles in proptest::collection::vec(
                (prop_oneof![Just(0.0), -3.1f64..3.1], -3.1f64..3.1), 3),
            gx in -2.0f64..2.0, gy in -2.0f64..2.0, gz in -1.0f64..3.0,
            rti in any::<bool>(),
            body in any::<bool>(),
        ) {
            let mut cfg = config(if three { &[0.4, 0.4] } else { &[0.5] });
            cfg.mode = if rti { SolveMode::Rti } else { SolveMode::Sqp };
            cfg.max_sqp_iterations = 8;
            if body {
                cfg.avoid = AvoidMode::Body;
                cfg.body_radius = 0.05;
                cfg.obstacles = vec![Obstacle { center: [0.3, 0.3, 0.8], radius: 0.15 }];
            }
            let (layout, bounds) = (cfg.layout, cfg.bounds);
            let mut c = Nmpc::new(cfg).unwrap();
            let window = goal_window(Vector3::new(gx, gy, gz), 10);
            let mut q = Shape::zeros();
            q[0] = s;
            for i in 0..layout.sections() {
                q[SectionLayout::theta_index(i)] = angles[i].0;
                q[SectionLayout::phi_index(i)] = angles[i].1;
            }
            let mut u_prev = Shape::zeros();
            for k in 0..3 {
                let r = c.step(&StepInput { t: k as f64 * 0.1, q, u_prev, window: &window });
                assert_safe(&layout, &r.u, &bounds);
                integrate(&mut q, &r.u, 0.1, &bounds);
                u_prev = r.u;
            }
        }
    }
}
