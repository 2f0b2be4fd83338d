//! The banded solver against Clarabel, rows left out, warm starts, and
//! the ways a solve fails.

use super::*;
use crate::num::nan_max;
use crate::sparse::PatternBuilder;

/// A tridiagonal PD P and box rows plus difference rows, like the NMPC.
fn problem(n: usize) -> (Pattern, Pattern, Vec<f64>, Vec<f64>) {
    let mut pb = PatternBuilder::default();
    for i in 0..n {
        pb.add(i, i);
        if i + 1 < n {
            pb.add(i, i + 1);
        }
    }
    let mut p = pb.build(n, n);
    for i in 0..n {
        let k = p.pos(i, i);
        p.values_mut()[k] = 2.0 + (i % 3) as f64;
        if i + 1 < n {
            let k = p.pos(i, i + 1);
            p.values_mut()[k] = -0.5;
        }
    }
    let m = 3 * n;
    let mut ab = PatternBuilder::default();
    for i in 0..n {
        ab.add(i, i);
        ab.add(n + i, i);
        ab.add(2 * n + i, i);
        if i > 0 {
            ab.add(2 * n + i, i - 1);
        }
    }
    let mut a = ab.build(m, n);
    let mut b = vec![0.0; m];
    for i in 0..n {
        let k = a.pos(i, i);
        a.values_mut()[k] = 1.0;
        b[i] = 0.3;
        let k = a.pos(n + i, i);
        a.values_mut()[k] = -1.0;
        b[n + i] = 0.2;
        let k = a.pos(2 * n + i, i);
        a.values_mut()[k] = 1.0;
        if i > 0 {
            let k = a.pos(2 * n + i, i - 1);
            a.values_mut()[k] = -1.0;
        }
        b[2 * n + i] = 0.05;
    }
    let c: Vec<f64> = (0..n).map(|i| ((i * 7) % 5) as f64 - 2.0).collect();
    (p, a, c, b)
}

#[test]
fn matches_clarabel_on_a_banded_qp_with_active_rows() {
    use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT};
    let n = 30;
    let (p, a, c, b) = problem(n);
    let mut qp = BandedQp::new(&p.matrix, &a);
    assert_eq!(qp.bandwidth(), 1);
    // The step form must not depend on where it starts.
    let origin: Vec<f64> = (0..n).map(|i| 0.1 * i as f64 - 1.0).collect();
    let st = qp.solve(&p, &c, &a.matrix.nzval, &b, &origin, 1e-11, 100, &|| false);
    assert_eq!(st, BandedStatus::Solved);
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .tol_gap_abs(1e-11)
        .tol_gap_rel(1e-11)
        .tol_feas(1e-11)
        .build()
        .unwrap();
    let cones = [NonnegativeConeT(a.matrix.m)];
    let mut cl = DefaultSolver::new(&p.matrix, &c, &a.matrix, &b, &cones, settings).unwrap();
    cl.solve();
    let mut active = 0;
    for i in 0..n {
        assert!((qp.x[i] - cl.solution.x[i]).abs() < 1e-8, "x[{i}]");
    }
    for r in 0..a.matrix.m {
        assert!((qp.z[r] - cl.solution.z[r]).abs() < 1e-7, "z[{r}]");
        if qp.z[r] > 1e-6 {
            active += 1;
        }
    }
    assert!(active > 5, "the test needs active rows, has {active}");
    assert!(qp.iterations < 30, "{} iterations", qp.iterations);
}

/// Solve from the origin at tolerance 1e-11, 100 iterations.
fn solve(
    qp: &mut BandedQp,
    p: &Pattern,
    a: &Pattern,
    c: &[f64],
    b: &[f64],
    expired: &dyn Fn() -> bool,
) -> BandedStatus {
    let origin = vec![0.0; p.matrix.n];
    qp.solve(p, c, &a.matrix.nzval, b, &origin, 1e-11, 100, expired)
}

#[test]
fn infeasible_rows_fail_instead_of_answering() {
    let n = 5;
    let (p, a, c, mut b) = problem(n);
    // x_0 ≤ 0.3 and −x_0 ≤ −1 (x_0 ≥ 1): no solution.
    b[n] = -1.0;
    let mut qp = BandedQp::new(&p.matrix, &a);
    let st = solve(&mut qp, &p, &a, &c, &b, &|| false);
    assert!(matches!(st, BandedStatus::Failed(_)), "{st:?}");
}

#[test]
fn rows_left_out_that_cannot_bind_change_nothing() {
    let n = 30;
    let (p, a, c, b) = problem(n);
    let mut full = BandedQp::new(&p.matrix, &a);
    assert_eq!(
        solve(&mut full, &p, &a, &c, &b, &|| false),
        BandedStatus::Solved
    );
    // Leave out every row far from binding at the solution.
    let keep: Vec<bool> = full.s.iter().map(|&s| s < 0.05).collect();
    let out = keep.iter().filter(|&&k| !k).count();
    assert!(out > 10, "the test needs rows to leave out, has {out}");
    let mut part = BandedQp::new(&p.matrix, &a);
    part.set_rows(&keep);
    assert_eq!(
        solve(&mut part, &p, &a, &c, &b, &|| false),
        BandedStatus::Solved
    );
    for i in 0..n {
        assert!((part.x[i] - full.x[i]).abs() < 1e-9, "x[{i}]");
    }
    for r in 0..a.matrix.m {
        assert!((part.z[r] - full.z[r]).abs() < 1e-8, "z[{r}]");
        assert!((part.s[r] - full.s[r]).abs() < 1e-8, "s[{r}]");
        if !keep[r] {
            assert_eq!(part.z[r], 0.0, "a row left out has no multiplier");
        }
    }
    // And back to every row.
    part.set_rows(&vec![true; a.matrix.m]);
    assert_eq!(
        solve(&mut part, &p, &a, &c, &b, &|| false),
        BandedStatus::Solved
    );
    assert!((0..n).all(|i| (part.x[i] - full.x[i]).abs() < 1e-9));
}

#[test]
fn a_nan_in_the_data_fails_instead_of_passing_as_solved() {
    // `f64::max` drops NaN: residual norms built on it read a NaN
    // iterate as 0 and called it solved.
    let n = 6;
    for entry in 0..3 {
        let (p, a, mut c, mut b) = problem(n);
        let mut av = a.matrix.nzval.clone();
        match entry {
            0 => c[2] = f64::NAN,
            1 => b[n + 3] = f64::NAN,
            _ => av[4] = f64::NAN,
        }
        let mut qp = BandedQp::new(&p.matrix, &a);
        let origin = vec![0.0; n];
        let st = qp.solve(&p, &c, &av, &b, &origin, 1e-11, 100, &|| false);
        assert!(
            matches!(st, BandedStatus::Failed(_)),
            "NaN in entry kind {entry}: {st:?}"
        );
    }
}

#[test]
fn an_expired_deadline_stops_before_the_first_iteration() {
    let (p, a, c, b) = problem(10);
    let mut qp = BandedQp::new(&p.matrix, &a);
    let st = solve(&mut qp, &p, &a, &c, &b, &|| true);
    assert_eq!(st, BandedStatus::TimedOut);
    assert_eq!(qp.iterations, 0);
}

/// RTI's feedback phase: a QP whose b and c moved a little (the
/// measured state off the predicted one), started from the neighbour's
/// solution, ends where a cold start does, in fewer iterations; the
/// warm start is used once.
#[test]
fn a_warm_start_from_a_neighbouring_qp_reaches_the_same_solution() {
    let n = 30;
    let (p, a, c, b) = problem(n);
    let origin: Vec<f64> = (0..n).map(|i| 0.05 * i as f64 - 0.5).collect();
    let av = &a.matrix.nzval;
    let mut qp = BandedQp::new(&p.matrix, &a);
    assert_eq!(
        qp.solve(&p, &c, av, &b, &origin, 1e-11, 100, &|| false),
        BandedStatus::Solved
    );
    qp.keep_warm_start(&origin);
    let c2: Vec<f64> = c
        .iter()
        .enumerate()
        .map(|(i, v)| v + 1e-3 * (i % 5) as f64)
        .collect();
    let b2: Vec<f64> = b
        .iter()
        .enumerate()
        .map(|(i, v)| v + 1e-3 * (i % 3) as f64)
        .collect();
    let warm = qp.solve(&p, &c2, av, &b2, &origin, 1e-11, 100, &|| false);
    assert!(
        matches!(warm, BandedStatus::Solved | BandedStatus::AlmostSolved),
        "{warm:?}"
    );
    let (x_warm, its_warm) = (qp.x.clone(), qp.iterations);
    assert!(!qp.has_warm_start());
    let mut cold = BandedQp::new(&p.matrix, &a);
    let st = cold.solve(&p, &c2, av, &b2, &origin, 1e-11, 100, &|| false);
    assert_eq!(st, BandedStatus::Solved);
    let dx = x_warm
        .iter()
        .zip(&cold.x)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, nan_max);
    assert!(dx < 1e-7, "warm and cold solutions differ by {dx}");
    assert!(
        its_warm < cold.iterations,
        "warm {its_warm} iterations, cold {}",
        cold.iterations
    );
}

/// The SQP's next QP: the same rows and P with c moved (a new
/// linearisation point), started from the last slacks and multipliers
/// at the tight floor — the same solution as a cold start in fewer
/// iterations; widened once, it still gets there, and a second widening
/// is refused (the caller starts cold). The feedback start is wide
/// already.
#[test]
fn a_tight_warm_start_reaches_the_same_solution_and_widens_once() {
    let n = 30;
    let (p, a, c, b) = problem(n);
    let origin = vec![0.0; n];
    let av = &a.matrix.nzval;
    let c2: Vec<f64> = c
        .iter()
        .enumerate()
        .map(|(i, v)| v + 1e-3 * (i % 4) as f64)
        .collect();
    let mut cold = BandedQp::new(&p.matrix, &a);
    assert_eq!(
        cold.solve(&p, &c2, av, &b, &origin, 1e-11, 100, &|| false),
        BandedStatus::Solved
    );
    let dist = |x: &[f64]| {
        x.iter()
            .zip(&cold.x)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, nan_max)
    };
    let mut qp = BandedQp::new(&p.matrix, &a);
    assert_eq!(
        qp.solve(&p, &c, av, &b, &origin, 1e-11, 100, &|| false),
        BandedStatus::Solved
    );
    qp.keep_warm_duals();
    let tight = qp.solve(&p, &c2, av, &b, &origin, 1e-11, 100, &|| false);
    assert!(
        matches!(tight, BandedStatus::Solved | BandedStatus::AlmostSolved),
        "{tight:?}"
    );
    assert!(dist(&qp.x) < 1e-7, "tight start: {}", dist(&qp.x));
    let its_tight = qp.iterations;
    assert!(
        its_tight < cold.iterations,
        "tight {its_tight} iterations, cold {}",
        cold.iterations
    );
    // The same start, widened: used once, then refused.
    qp.keep_warm_duals();
    let _ = qp.solve(&p, &c2, av, &b, &origin, 1e-11, 100, &|| false);
    assert!(qp.widen_warm_start());
    assert!(qp.has_warm_start());
    let wide = qp.solve(&p, &c2, av, &b, &origin, 1e-11, 100, &|| false);
    assert!(
        matches!(wide, BandedStatus::Solved | BandedStatus::AlmostSolved),
        "{wide:?}"
    );
    assert!(dist(&qp.x) < 1e-7, "wide start: {}", dist(&qp.x));
    assert!(!qp.widen_warm_start());
    qp.keep_warm_start(&origin);
    assert!(!qp.widen_warm_start());
}

#[test]
fn a_matrix_that_is_not_positive_definite_fails() {
    let (mut p, a, c, b) = problem(4);
    let k = p.pos(2, 2);
    p.values_mut()[k] = -50.0;
    let mut qp = BandedQp::new(&p.matrix, &a);
    let st = solve(&mut qp, &p, &a, &c, &b, &|| false);
    assert!(matches!(st, BandedStatus::Failed(_)), "{st:?}");
}

/// The largest `A x − b` over the rows whose columns all lie below `cols`.
fn violation_below(a: &Pattern, x: &[f64], b: &[f64], cols: usize) -> f64 {
    let index = RowIndex::of(a);
    let mut worst = f64::NEG_INFINITY;
    for r in 0..a.matrix.m {
        let span = index.ptr[r]..index.ptr[r + 1];
        if index.col[span.clone()].iter().all(|&c| c < cols) {
            let ax: f64 = span
                .map(|k| a.matrix.nzval[index.pos[k]] * x[index.col[k]])
                .sum();
            worst = worst.max(ax - b[r]);
        }
    }
    worst
}

#[test]
fn a_capped_solve_stops_early_at_an_iterate_that_keeps_the_capped_rows() {
    use sprout_common::sections::MAX_DOF;
    let n = 30;
    let (p, a, c, b) = problem(n);
    // A start outside the rows: the first iterates violate them.
    let origin: Vec<f64> = (0..n).map(|i| 0.6 - 0.02 * i as f64).collect();
    let mut full = BandedQp::new(&p.matrix, &a);
    let st = full.solve(&p, &c, &a.matrix.nzval, &b, &origin, 1e-11, 100, &|| false);
    assert_eq!(st, BandedStatus::Solved);
    let bn = 1.0 + b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for columns in [3, n] {
        let mut qp = BandedQp::new(&p.matrix, &a);
        qp.cap = IterationCap {
            after: 2,
            columns,
            settle: [f64::INFINITY; MAX_DOF],
        };
        let st = qp.solve(&p, &c, &a.matrix.nzval, &b, &origin, 1e-11, 100, &|| false);
        assert_eq!(st, BandedStatus::Capped, "columns {columns}");
        assert!(qp.iterations >= 2, "{} iterations", qp.iterations);
        assert!(
            qp.iterations < full.iterations,
            "capped {} vs {} iterations",
            qp.iterations,
            full.iterations
        );
        let kept = violation_below(&a, &qp.x, &b, columns);
        assert!(
            kept <= 1e-9 * bn,
            "columns {columns}: rows violated by {kept:.3e}"
        );
        let dx = (0..n)
            .map(|i| (qp.x[i] - full.x[i]).abs())
            .fold(0.0, f64::max);
        assert!(
            dx > 1e-9,
            "the capped iterate is the solution: the test needs a cut"
        );
    }
    // The start violates rows of the first columns: a capped solve may
    // not stop at its first iterate even past the cap.
    assert!(violation_below(&a, &origin, &b, 3) > 0.0);
    // Variables that must have stopped moving: the solve runs on until
    // they do, and they are then at the solution.
    let mut loose = BandedQp::new(&p.matrix, &a);
    loose.cap = IterationCap {
        after: 2,
        columns: 3,
        settle: [f64::INFINITY; MAX_DOF],
    };
    loose.solve(&p, &c, &a.matrix.nzval, &b, &origin, 1e-11, 100, &|| false);
    let mut moving = BandedQp::new(&p.matrix, &a);
    moving.cap = IterationCap {
        after: 2,
        columns: 3,
        settle: [1e-10; MAX_DOF],
    };
    let st = moving.solve(&p, &c, &a.matrix.nzval, &b, &origin, 1e-11, 100, &|| false);
    assert!(
        matches!(st, BandedStatus::Capped | BandedStatus::Solved),
        "{st:?}"
    );
    assert!(
        moving.iterations > loose.iterations,
        "settling took {} iterations, the cap alone {}",
        moving.iterations,
        loose.iterations
    );
    for i in 0..3 {
        assert!((moving.x[i] - full.x[i]).abs() < 1e-8, "x[{i}] not settled");
    }
    // A cap the solve never reaches: solved (from the origin, not the
    // least-squares start), at the same solution.
    let mut late = BandedQp::new(&p.matrix, &a);
    late.cap = IterationCap {
        after: 100,
        columns: n,
        settle: [f64::INFINITY; MAX_DOF],
    };
    let st = late.solve(&p, &c, &a.matrix.nzval, &b, &origin, 1e-11, 100, &|| false);
    assert_eq!(st, BandedStatus::Solved);
    for i in 0..n {
        assert!((late.x[i] - full.x[i]).abs() < 1e-8, "x[{i}]");
    }
}
