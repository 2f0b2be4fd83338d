//! Checks of the multi-start (`starts`): every start keeps the bounds and
//! the mirror is the same body; closed loops never keep a plan worse than
//! the shifted start's, in SQP and in RTI's preparation.

use super::NmpcCore;
use super::prediction::Q;
use super::starts::*;
use crate::StepStatus;
use sprout_common::Bounds;
use sprout_common::ShapeBounds;
use sprout_common::scenario::MultiStart;
use sprout_common::scenario::SolveMode;
use sprout_common::sections;
use sprout_common::sections::SectionLayout;

fn bounds() -> ShapeBounds {
    Bounds::default().for_layout(&SectionLayout::SINGLE)
}

#[test]
fn mirror_is_the_same_body_and_an_involution() {
    let layout = SectionLayout::new(&[0.3]).unwrap();
    for &(t1, p1, t2, p2) in &[
        (0.4, 0.3, -0.7, -2.0),
        (0.0, 0.0, 1e-9, 3.0),
        (-1.2, -3.1, 2.5, 0.5),
    ] {
        let q = [0.6, t1, p1, t2, p2];
        let mut m = q;
        mirror(&mut m);
        let shape = |v: &[f64; 5]| {
            let mut s = sections::Shape::zeros();
            s.as_mut_slice()[..5].copy_from_slice(v);
            s
        };
        for sigma in [0.1, 0.45, 0.8, 1.0] {
            for sec in 0..2 {
                let a = sections::shape_body_point(&layout, &shape(&q), sec, sigma);
                let b = sections::shape_body_point(&layout, &shape(&m), sec, sigma);
                assert!((a - b).norm() < 1e-12, "σ {sigma}: {a} vs {b}");
            }
        }
        assert!(m[2].abs() <= std::f64::consts::PI && m[4].abs() <= std::f64::consts::PI);
        let mut back = m;
        mirror(&mut back);
        for (x, y) in back.iter().zip(&q) {
            assert!((x - y).abs() < 1e-12);
        }
    }
}

#[test]
fn every_start_keeps_the_bounds() {
    let b = bounds();
    let ts = 0.1;
    let q_hat = Q::<3>::new(0.5, 0.02, 3.1);
    // A plan on ṡ = 0 and φ = π at its end.
    let mut plan = vec![0.0; 30];
    for k in 0..10 {
        plan[3 * k] = 0.5 + 0.005 * (k.min(4) as f64);
        plan[3 * k + 1] = 0.02 + 0.01 * k as f64;
        plan[3 * k + 2] = (3.1 + 0.02 * k as f64).min(std::f64::consts::PI);
    }
    let mut out = vec![0.0; 30];
    for kind in StartKind::EACH {
        match kind {
            StartKind::BoundPushed => bound_pushed::<3>(&plan, &q_hat, &b, ts, &mut out),
            StartKind::Mirrored => mirrored::<3>(&plan, &q_hat, &b, ts, &mut out),
            StartKind::StraightGrowth => straight_growth::<3>(&q_hat, &b, ts, &mut out),
        }
        let mut prev = [q_hat[0], q_hat[1], q_hat[2]];
        for k in 0..10 {
            for i in 0..3 {
                let v = out[3 * k + i];
                let u = (v - prev[i]) / ts;
                assert!(
                    v >= b.q_min[i] - 1e-12 && v <= b.q_max[i] + 1e-12,
                    "{kind:?}"
                );
                assert!(
                    u >= b.u_min[i] - 1e-9 && u <= b.u_max[i] + 1e-9,
                    "{kind:?} stage {k} entry {i}: u {u}"
                );
                prev[i] = v;
            }
        }
    }
    // The pushed start grows where the plan stopped, and leaves φ = π.
    bound_pushed::<3>(&plan, &q_hat, &b, ts, &mut out);
    assert!(out[27] > out[24], "s still grows at the end");
    assert!(out[29] < std::f64::consts::PI - 1e-3);
    // The straight start grows at half the largest rate.
    straight_growth::<3>(&q_hat, &b, ts, &mut out);
    assert!((out[27] - (0.5 + 10.0 * 0.05 * ts)).abs() < 1e-12);
    assert_eq!(out[28], q_hat[1]);
}

/// `name`'s closed loop with an ideal plant: the tip's squared
/// tracking error summed over the steps and the basin switches; every
/// step must keep a plan no worse than its shifted start's.
fn closed_loop(name: &str, multi_start: MultiStart, steps: usize) -> (f64, usize) {
    closed_loop_in(name, SolveMode::Sqp, multi_start, steps)
}

/// [`closed_loop`] in `mode`; in RTI every step is prepared for the
/// state it will measure (the ideal plant's), as the controller
/// process does, so the preparation's start choice runs.
fn closed_loop_in(
    name: &str,
    mode: SolveMode,
    multi_start: MultiStart,
    steps: usize,
) -> (f64, usize) {
    use sprout_common::{ReferencePoint, Scenario};
    let scenario = Scenario::load(name).unwrap();
    let reference = sprout_reference::Reference::from_spec(&scenario.reference);
    let mut cfg = super::super::NmpcConfig::from_scenario(&scenario);
    cfg.multi_start = multi_start;
    cfg.mode = mode;
    let ts = cfg.ts;
    let nh = cfg.horizon;
    let mut core = NmpcCore::<3>::new(cfg).unwrap();
    let init = scenario.initial_shape();
    let mut q = Q::<3>::new(init[0], init[1], init[2]);
    let mut u_prev = Q::<3>::zeros();
    let (mut cost, mut switches) = (0.0, 0);
    for k in 0..steps {
        let mut window = vec![ReferencePoint::default(); nh];
        reference.window_into(k as f64 * ts, ts, &mut window);
        core.starts.objectives = (f64::NAN, f64::NAN);
        let r = core.solve_step(&q, &u_prev, &window);
        let expected = if mode == SolveMode::Rti && k > 0 {
            StepStatus::RtiStep
        } else {
            StepStatus::Converged
        };
        assert!(
            r.status == expected || r.status == StepStatus::Converged,
            "{name} step {k}: {:?}",
            r.status
        );
        let (primary, kept) = core.starts.objectives;
        if !primary.is_nan() {
            assert!(
                kept <= primary,
                "{name} step {k}: kept {kept} > shifted {primary}"
            );
        }
        switches += usize::from(r.switched_basin);
        let u = Q::<3>::new(r.u[0], r.u[1], r.u[2]);
        let p = sections::tip(&SectionLayout::SINGLE, &q);
        cost += (p - window[0].p).norm_squared();
        q += ts * u;
        u_prev = u;
        if mode == SolveMode::Rti {
            core.starts.objectives = (f64::NAN, f64::NAN);
            reference.window_into((k + 1) as f64 * ts, ts, &mut window);
            core.prepare_rti(&q, &u_prev, &window);
            let (primary, kept) = core.starts.objectives;
            assert!(
                primary.is_nan() || kept <= primary,
                "{name} preparation {k}: kept {kept} > shifted {primary}"
            );
        }
    }
    (cost, switches)
}

#[test]
fn the_kept_plan_is_never_worse_than_the_shifted_start() {
    // tracking's helix drives φ onto its ±π bound: the mirror wins
    // there (tried with `true`; "auto" needs an obstacle as well).
    let (off, none) = closed_loop("tracking", MultiStart::Off, 200);
    let (auto, no_switch) = closed_loop("tracking", MultiStart::Auto, 200);
    let (every, switches) = closed_loop("tracking", MultiStart::On, 200);
    assert_eq!(none + no_switch, 0);
    assert_eq!(auto, off);
    assert!(switches > 0, "no basin switch on tracking");
    assert!(
        every <= off * (1.0 + 1e-3),
        "every start {every} vs off {off}"
    );
    // Every start on an obstacle scene: never worse, step by step.
    closed_loop("obstacle-avoidance", MultiStart::On, 60);
}

#[test]
fn rti_takes_the_better_start_in_its_preparation() {
    // The helix's φ bound: the mirror, prepared as one QP per start,
    // lowers RTI's closed-loop error; "auto" (no obstacle) changes
    // nothing.
    let (off, none) = closed_loop_in("tracking", SolveMode::Rti, MultiStart::Off, 200);
    let (auto, no_switch) = closed_loop_in("tracking", SolveMode::Rti, MultiStart::Auto, 200);
    let (every, switches) = closed_loop_in("tracking", SolveMode::Rti, MultiStart::On, 200);
    assert_eq!(none + no_switch, 0);
    assert_eq!(auto, off);
    assert!(switches > 0, "no basin switch on RTI tracking");
    assert!(every < off, "every start {every} vs off {off}");
    eprintln!("tracking RTI: off {off:.6}, every start {every:.6}, {switches} switches");
    let (_, switches) = closed_loop_in("obstacle-avoidance", SolveMode::Rti, MultiStart::On, 60);
    eprintln!("obstacle-avoidance RTI: {switches} switches");
}

#[test]
fn phi_on_its_bound_is_seen() {
    let b = bounds();
    let mut plan = vec![0.3, 0.1, 0.5, 0.3, 0.1, std::f64::consts::PI];
    assert!(phi_on_bound::<3>(&plan, &b));
    plan[5] = 3.0;
    assert!(!phi_on_bound::<3>(&plan, &b));
}
