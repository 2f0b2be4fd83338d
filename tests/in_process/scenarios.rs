//! The published scenarios, closed in-process: safety on every NMPC run and
//! the figures of the control core (agreement with CasADi/IPOPT on the same
//! OCP, RTI against SQP), and the multi-section built-ins.

use sprout::metrics::Metrics;
use sprout::{Ended, SimResult, build_controller, simulate};
use sprout_common::Scenario;
use sprout_common::scenario::SolveMode;

fn run(name: &str, mode: SolveMode) -> (Scenario, SimResult, Metrics) {
    let mut scenario = Scenario::load(name).unwrap();
    scenario.controller.mode = mode;
    let mut controller = build_controller(&scenario).unwrap();
    let result = simulate(&scenario, controller.as_mut());
    let metrics = Metrics::compute(&scenario, &result);
    (scenario, result, metrics)
}

/// No NaN, every bound held to 1e-6, ṡ ≥ 0, clearance ≥ −1e-6.
fn assert_safe(name: &str, scenario: &Scenario, result: &SimResult, m: &Metrics) {
    for s in &result.samples {
        assert!(
            s.q.iter().chain(s.p.iter()).all(|v| v.is_finite()),
            "{name}: NaN state at t={}",
            s.t
        );
        if let Some(step) = &s.step {
            assert!(
                step.u.iter().all(|v| v.is_finite()),
                "{name}: NaN input at t={}",
                s.t
            );
            if scenario.controller.constraints {
                assert!(step.u[0] >= 0.0, "{name}: ṡ < 0 at t={}", s.t);
            }
        }
    }
    if scenario.controller.constraints {
        assert!(
            m.max_bound_violation <= 1e-6,
            "{name}: bound violation {}",
            m.max_bound_violation
        );
    }
    if let Some(c) = m.min_obstacle_clearance_m {
        assert!(c >= -1e-6, "{name}: obstacle clearance {c}");
    }
    assert_eq!(m.fallback_steps, 0, "{name}: fallback steps");
}

fn tip_error_at(result: &SimResult, t: f64) -> f64 {
    let s = result
        .samples
        .iter()
        .find(|s| (s.t - t).abs() < 1e-9)
        .unwrap_or_else(|| panic!("no sample at t = {t}"));
    (s.p - s.p_ref).norm()
}

fn within(value: f64, target: f64, rel: f64) -> bool {
    ((value - target) / target).abs() <= rel
}

#[test]
fn point_stabilization_reaches_set_points_and_the_reachable_optimum() {
    let (sc, r, m) = run("point-stabilization", SolveMode::Sqp);
    assert_safe("point-stabilization", &sc, &r, &m);
    assert!(
        tip_error_at(&r, 24.0) <= 0.01,
        "t=24: {}",
        tip_error_at(&r, 24.0)
    );
    assert!(
        tip_error_at(&r, 49.0) <= 0.01,
        "t=49: {}",
        tip_error_at(&r, 49.0)
    );
    // The last goal is out of reach; the reachable optimum is ≈ 0.464 m away.
    assert!(
        (m.final_tip_error_m - 0.464).abs() < 0.005,
        "final {}",
        m.final_tip_error_m
    );
    assert!(
        within(m.closed_loop_cost, 140.84, 0.01),
        "cost {}",
        m.closed_loop_cost
    );
}

#[test]
fn obstacle_avoidance_reaches_the_goal_around_the_sphere() {
    for (name, ipopt_cost) in [
        ("obstacle-avoidance", 111.06),
        ("obstacle-avoidance-high", 110.78),
    ] {
        let (sc, r, m) = run(name, SolveMode::Sqp);
        assert_safe(name, &sc, &r, &m);
        assert_eq!(r.ended, Ended::GoalReached, "{name}");
        assert!(
            m.final_tip_error_m < 0.01,
            "{name}: {}",
            m.final_tip_error_m
        );
        assert!(
            within(m.closed_loop_cost, ipopt_cost, 0.01),
            "{name}: cost {}",
            m.closed_loop_cost
        );
    }
}

#[test]
fn unconstrained_tracking_is_within_a_millimetre_after_ten_seconds() {
    let (sc, r, m) = run("tracking-unconstrained", SolveMode::Sqp);
    assert_safe("tracking-unconstrained", &sc, &r, &m);
    let worst = r
        .samples
        .iter()
        .filter(|s| s.t >= 10.0 - 1e-9)
        .map(|s| (s.p - s.p_ref).norm())
        .fold(0.0, f64::max);
    assert!(worst <= 1e-3, "worst tip error after 10 s: {worst}");
    assert!(
        within(m.closed_loop_cost, 7.295, 0.01),
        "cost {}",
        m.closed_loop_cost
    );
}

#[test]
fn constrained_tracking_does_the_best_feasible_thing() {
    let (sc, r, m) = run("tracking", SolveMode::Sqp);
    assert_safe("tracking", &sc, &r, &m);
    assert!(within(m.tip_rmse_m, 3.543, 0.01), "rmse {}", m.tip_rmse_m);
}

#[test]
fn rti_cost_is_within_two_percent_of_sqp() {
    for name in [
        "point-stabilization",
        "obstacle-avoidance",
        "obstacle-avoidance-high",
        "tracking",
        "tracking-unconstrained",
    ] {
        let (_, _, sqp) = run(name, SolveMode::Sqp);
        let (sc, r, rti) = run(name, SolveMode::Rti);
        assert_safe(name, &sc, &r, &rti);
        assert!(
            within(rti.closed_loop_cost, sqp.closed_loop_cost, 0.02),
            "{name}: RTI {} vs SQP {}",
            rti.closed_loop_cost,
            sqp.closed_loop_cost
        );
    }
}

#[test]
fn jacobian_baseline_only_saturates_its_inputs() {
    let (sc, r, m) = run("jacobian", SolveMode::Sqp);
    assert_eq!(m.bound_violation.input, 0.0);
    // It knows nothing of state bounds: it leaves them (the contrast with NMPC).
    assert!(
        m.bound_violation.configuration > 0.1,
        "{:?}",
        m.bound_violation
    );
    assert!(r.samples.iter().all(|s| s.q.iter().all(|v| v.is_finite())));
    let _ = sc;
}

/// Every SQP step of every built-in NMPC scenario converges (KKT ≤ 1e-6)
/// within the iteration cap: the Hessian keeps Newton steps on the active
/// constraints (`nmpc/hessian.rs`) and full steps the ℓ1 merit rejects are
/// taken when they halve the KKT residual (`nmpc/sqp.rs`).
#[test]
fn every_sqp_step_of_the_built_ins_converges() {
    for name in [
        "point-stabilization",
        "obstacle-avoidance",
        "obstacle-avoidance-high",
        "tracking",
        "tracking-unconstrained",
    ] {
        let (_, r, m) = run(name, SolveMode::Sqp);
        assert_every_step_converged(name, &r, &m);
    }
}

/// The robustness helix under its input disturbance (its first run, and
/// one of its grid's runs, R = 0.05 with seed 2) converges at every SQP
/// step. The disturbed state sits on the φ ≤ π bound and the plan switches
/// to driving θ through 0, the hard case for the augmented rows'
/// multipliers (`QpShape::correct_augmented_z`); the grid run's plan has
/// every input bound active (the ρ ladder of `nmpc/hessian.rs`).
#[test]
fn every_sqp_step_of_the_disturbed_helix_converges() {
    let (_, r, m) = run("robustness", SolveMode::Sqp);
    assert_every_step_converged("robustness", &r, &m);
    let mut s = Scenario::load("robustness").unwrap();
    s.controller.mode = SolveMode::Sqp;
    s.controller.weights.r = [0.05; 3];
    s.plant.disturbance.as_mut().unwrap().seed = 2;
    let (r, m) = simulate_scenario(&s);
    assert_every_step_converged("robustness R = 0.05, seed 2", &r, &m);
}

fn assert_every_step_converged(name: &str, r: &SimResult, m: &Metrics) {
    assert_eq!(
        m.status_counts.get("converged").copied(),
        Some(r.steps()),
        "{name}: {:?}",
        m.status_counts
    );
    for s in r.samples.iter().filter_map(|s| s.step) {
        assert!(s.kkt_residual <= 1e-6, "{name}: KKT {}", s.kkt_residual);
    }
}

// ---------------------------------------------------------------------------
// Multi-section built-ins (`docs/model.md` §7)
// ---------------------------------------------------------------------------

/// `scenario` as a one-section robot: no proximal sections, one θ and φ.
fn one_section(mut scenario: Scenario) -> Scenario {
    use sprout_common::scenario::PerSection;
    scenario.proximal_lengths.clear();
    scenario.initial.theta = PerSection::One(0.0);
    scenario.initial.phi = PerSection::One(0.0);
    scenario.validate("one-section variant").unwrap();
    scenario
}

fn simulate_scenario(scenario: &Scenario) -> (SimResult, Metrics) {
    let mut controller = build_controller(scenario).unwrap();
    let result = simulate(scenario, controller.as_mut());
    let metrics = Metrics::compute(scenario, &result);
    (result, metrics)
}

/// Every step converged to KKT ≤ 1e-6, every bound held.
fn assert_converged(name: &str, r: &SimResult, m: &Metrics) {
    assert_eq!(
        m.status_counts.get("converged").copied(),
        Some(r.steps()),
        "{name}: {:?}",
        m.status_counts
    );
    for s in r.samples.iter().filter_map(|s| s.step) {
        assert!(s.kkt_residual <= 1e-6, "{name}: KKT {}", s.kkt_residual);
    }
    assert_eq!(m.max_bound_violation, 0.0, "{name}");
}

/// RMSE of the tip error over the samples at t ≥ `from` (m).
fn rmse_from(r: &SimResult, from: f64) -> f64 {
    let e: Vec<f64> = r
        .samples
        .iter()
        .filter(|s| s.t >= from - 1e-9)
        .map(|s| (s.p - s.p_ref).norm_squared())
        .collect();
    (e.iter().sum::<f64>() / e.len() as f64).sqrt()
}

/// The goal behind the sphere. Two sections reach it within
/// 1 cm with the whole body clear (SQP: every step converged; RTI too);
/// the same file with one section cannot (it stalls against the sphere,
/// final error > 5 cm), body clear.
#[test]
fn two_section_around_reaches_what_one_section_cannot() {
    let name = "two-section-around";
    for mode in [SolveMode::Sqp, SolveMode::Rti] {
        let (sc, r, m) = run(name, mode);
        assert_eq!(sc.layout().sections(), 2);
        assert_safe(name, &sc, &r, &m);
        assert_eq!(r.ended, Ended::GoalReached, "{name} {mode:?}");
        assert!(
            m.final_tip_error_m < 0.01,
            "{mode:?}: {}",
            m.final_tip_error_m
        );
        let body = m.min_body_clearance_m.unwrap();
        assert!(body >= -1e-4, "{mode:?}: body clearance {body}");
        assert_eq!(m.max_bound_violation, 0.0);
        if mode == SolveMode::Sqp {
            assert_converged(name, &r, &m);
        }
    }
    let one = one_section(Scenario::load(name).unwrap());
    let (r, m) = simulate_scenario(&one);
    // It grows into the sphere and holds still there: the run ends stalled.
    assert_eq!(r.ended, Ended::Stalled, "one section must not reach it");
    assert!(
        m.final_tip_error_m > 0.05,
        "one section: final error {}",
        m.final_tip_error_m
    );
    assert!(m.min_body_clearance_m.unwrap() >= -1e-4);
}

/// The circle off the axis. Three sections follow it to 1 mm
/// after 20 s (every SQP step converged, bounds held); one section of the
/// same initial and largest length (s = 1.2 m, s ≤ 1.35 m) cannot
/// (more than 5 cm RMSE after 20 s, 10 cm overall).
#[test]
fn three_section_tracking_follows_what_one_section_cannot() {
    let name = "three-section-tracking";
    let (sc, r, m) = run(name, SolveMode::Sqp);
    assert_eq!(sc.layout().sections(), 3);
    assert_safe(name, &sc, &r, &m);
    assert_converged(name, &r, &m);
    let late = rmse_from(&r, 20.0);
    assert!(late < 1e-3, "three sections: RMSE after 20 s {late}");
    let (_, rti, rti_m) = run(name, SolveMode::Rti);
    assert!(
        rmse_from(&rti, 20.0) < 1e-3,
        "RTI: {}",
        rmse_from(&rti, 20.0)
    );
    assert_eq!(rti_m.max_bound_violation, 0.0);

    let mut one = one_section(Scenario::load(name).unwrap());
    let total: f64 = sc.proximal_lengths.iter().sum();
    one.initial.s += total;
    one.bounds.q_max[0] += total;
    one.validate("one-section variant").unwrap();
    let (r1, m1) = simulate_scenario(&one);
    assert!(m1.tip_rmse_m > 0.1, "one section: RMSE {}", m1.tip_rmse_m);
    let late1 = rmse_from(&r1, 20.0);
    assert!(late1 > 0.05, "one section: RMSE after 20 s {late1}");
}
