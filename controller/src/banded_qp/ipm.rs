//! Mehrotra's predictor-corrector on the normal equations, in the step form
//! `d = x − origin`.

use super::warm::{WARM_MIN_STEP, WARM_REFINE_MU};
use super::{BandedQp, BandedStatus, FailReason};
use crate::num::inf_norm;
use crate::sparse::Pattern;

/// The least fraction of the largest step to the boundary of s, z ≥ 0
/// that an iteration takes (far from the solution).
const STEP_TO_BOUNDARY: f64 = 0.99;

/// The fraction never comes closer to 1 than this: a slack or multiplier
/// falls by at most 10⁸ per iteration. Without the limit degenerate QPs
/// (s on its upper bound at every stage with ṡ ≥ 0 active too) drive
/// W = z/s past the normal equations' precision and the direction becomes
/// NaN.
const STEP_TO_BOUNDARY_GAP: f64 = 1e-8;

/// A capped solve stops at an iterate whose capped rows `A x ≤ b` hold to
/// this (relative to `1 + ‖b‖∞`).
const CAPPED_FEASIBILITY: f64 = 1e-9;

/// Largest α ∈ (0, cap] with v + α dv ≥ 0 (v > 0). Divides only where
/// the current α would leave the orthant (few rows limit a step).
fn max_step(v: &[f64], dv: &[f64], cap: f64) -> f64 {
    let mut a = cap;
    for (&vi, &di) in v.iter().zip(dv) {
        if vi + a * di < 0.0 {
            a = -vi / di;
        }
    }
    a
}

/// The QP data of one solve in the step form, and its scales.
struct Data<'a> {
    p: &'a Pattern,
    c: &'a [f64],
    /// A's values in the held rows' order.
    av: &'a [f64],
    b: &'a [f64],
    /// Regularisation of the normal matrix.
    delta: f64,
    /// ‖c‖∞ and ‖b‖∞.
    cn: f64,
    bn: f64,
}

/// Where an iterate stands: residual norms, the gap and the objectives.
struct Progress {
    rd: f64,
    rp: f64,
    /// ‖Px‖∞ and ‖Aᵀz‖∞, the larger: the dual residual's scale.
    scale: f64,
    gap: f64,
    pobj: f64,
    dobj: f64,
}

/// The solve ends here when the iterate is solved or almost solved.
/// `last_rd` is the previous iteration's dual residual.
///
/// Almost solved: within 10⁴× of every tolerance, complementarity within
/// 10× of its own and stationarity getting worse (above its tolerance:
/// below it, a full step leaves rounding that rises and falls), or
/// complementarity already at the tolerance. W then spans its final
/// decades and further iterations lose stationarity digits to the normal
/// equations' conditioning instead of gaining any (Clarabel's "almost
/// solved", far tighter than its reduced tolerances). Complementarity may
/// not stop 10⁴× off: with full steps stationarity reaches its rounding
/// floor while the gap still has digits to gain, and such an exit leaves
/// the plan measurably off Clarabel's.
fn stop_test(g: &Progress, tol: f64, d: &Data<'_>, last_rd: f64) -> Option<BandedStatus> {
    let (rd, rp, gap) = (g.rd, g.rp, g.gap);
    // The gap is relative to the smaller objective (Clarabel's measure).
    let rp_ok = rp <= tol * (1.0 + d.bn);
    let gap_ok = gap <= tol * g.pobj.abs().min(g.dobj.abs()).max(1.0);
    let rd_tol = tol * (1.0 + d.cn.max(g.scale));
    if rp_ok && gap_ok && rd <= rd_tol {
        return Some(BandedStatus::Solved);
    }
    let near = rp <= 1e4 * tol * (1.0 + d.bn)
        && gap <= 1e4 * tol * g.pobj.abs().min(g.dobj.abs()).max(1.0)
        && rd <= 1e4 * rd_tol;
    let gap_almost = gap <= 10.0 * tol * g.pobj.abs().min(g.dobj.abs()).max(1.0);
    if near && (gap_ok || (rd > last_rd && rd > rd_tol && gap_almost)) {
        return Some(BandedStatus::AlmostSolved);
    }
    None
}

/// The step length of an iteration, from the largest step `a_max` that
/// keeps s, z ≥ 0 (capped at 1/0.99). Well short of the full step
/// (< 0.99): 0.99 of it. About the full step or longer (near the
/// solution): τ of it, at most the full step, with τ = max(0.99, 1 − μ)
/// (IPOPT's fraction to the boundary). A fixed 0.99 there would leave 1 %
/// of the linear residuals every iteration; τ near 1 on a step blocked far
/// short of 1 would instead put the blocking slack or multiplier on the
/// boundary, and the next iterations zig-zag.
fn step_length(a_max: f64, mu: f64) -> f64 {
    if a_max < STEP_TO_BOUNDARY {
        STEP_TO_BOUNDARY * a_max
    } else {
        let tau = STEP_TO_BOUNDARY.max(1.0 - mu.max(STEP_TO_BOUNDARY_GAP));
        (tau * a_max).min(1.0)
    }
}

/// What one predictor-corrector iteration found, for the trace.
struct Step {
    a_aff: f64,
    sigma: f64,
    alpha: f64,
}

impl BandedQp {
    /// Solve with P (upper triangle, P's pattern), c, A's values `av` (A's
    /// pattern) and b, in the step `d = x − origin` from a point near the
    /// solution (the SQP's linearisation point): the objective and gap are
    /// then the step's, whatever the size of x. `tol` is the relative
    /// tolerance on the residuals and the duality gap; `expired` is asked
    /// once per iteration. The solution is `self.x` (x, not d), `self.z`.
    #[allow(clippy::too_many_arguments)]
    pub fn solve(
        &mut self,
        p: &Pattern,
        c: &[f64],
        av: &[f64],
        b: &[f64],
        origin: &[f64],
        tol: f64,
        max_iter: u32,
        expired: &dyn Fn() -> bool,
    ) -> BandedStatus {
        // A's values in row order (the rows' loops read them contiguously).
        let mut avr = std::mem::take(&mut self.work.avr);
        for (v, &k) in avr.iter_mut().zip(&self.rows.a.pos) {
            *v = av[k];
        }
        let mut c_s = std::mem::take(&mut self.work.c_s);
        let mut b_s = std::mem::take(&mut self.work.b_s);
        p.mul_symmetric_upper(origin, &mut c_s);
        for (ci, &c0) in c_s.iter_mut().zip(c) {
            *ci += c0;
        }
        self.rows.a.mul(&avr, origin, &mut b_s);
        for (bi, &r) in b_s.iter_mut().zip(&self.rows.rows) {
            *bi = b[r] - *bi;
        }
        // Regularisation of the normal matrix: relative to P's scale, far
        // below the tolerance's effect on the step.
        let pscale = inf_norm(&p.matrix.nzval).max(1.0);
        let data = Data {
            p,
            c: &c_s,
            av: &avr,
            b: &b_s,
            delta: 1e-13 * pscale,
            cn: inf_norm(&c_s),
            bn: inf_norm(&b_s),
        };
        let st = self.solve_at_origin(&data, tol, max_iter, expired);
        for (xi, &o) in self.x.iter_mut().zip(origin) {
            *xi += o;
        }
        self.work.c_s = c_s;
        self.work.b_s = b_s;
        self.work.avr = avr;
        self.scatter_rows(av, b);
        st
    }

    /// [`Self::solve`] with origin 0.
    fn solve_at_origin(
        &mut self,
        d: &Data<'_>,
        tol: f64,
        max_iter: u32,
        expired: &dyn Fn() -> bool,
    ) -> BandedStatus {
        self.iterations = 0;
        self.settled = false;
        let warm = match self.start(d) {
            Ok(warm) => warm,
            Err(st) => return st,
        };
        let m = self.rows.len();
        let mut mu0 = f64::INFINITY;
        let mut last_rd = f64::INFINITY;
        for _ in 0..max_iter {
            if expired() {
                return BandedStatus::TimedOut;
            }
            let g = self.progress(d);
            if !(g.rd.is_finite() && g.rp.is_finite() && g.gap.is_finite()) {
                return BandedStatus::Failed(FailReason::NotFinite);
            }
            if let Some(st) = stop_test(&g, tol, d, last_rd) {
                return st;
            }
            if self.iterations >= self.cap.after && self.settled && self.keeps_capped_rows(d) {
                return BandedStatus::Capped;
            }
            last_rd = g.rd;
            self.iterations += 1;
            let mu = g.gap / m as f64;
            if self.iterations == 1 {
                // A warm start begins near the solution: refinement waits
                // for the μ a cold start would have reached.
                mu0 = if warm { mu.max(WARM_REFINE_MU) } else { mu };
            }
            let step = match self.predictor_corrector(d, g.gap, mu, mu0) {
                Some(step) => step,
                None => return BandedStatus::Failed(FailReason::NotPositiveDefinite),
            };
            if self.trace {
                eprintln!(
                    "bqp it {} rows {m} rd {:.2e} rp {:.2e} gap {:.2e} pobj {:.3e} dobj {:.3e} a_aff {:.3} sigma {:.2e} alpha {:.3}",
                    self.iterations,
                    g.rd,
                    g.rp,
                    g.gap,
                    g.pobj,
                    g.dobj,
                    step.a_aff,
                    step.sigma,
                    step.alpha
                );
            }
            let alpha = step.alpha;
            if alpha.is_nan() || alpha <= 1e-10 {
                return BandedStatus::Failed(FailReason::NoStep);
            }
            if warm && alpha < WARM_MIN_STEP {
                // A warm start that stalls does not recover (its slacks and
                // multipliers are badly centred): hand back for a cold start
                // after one or two iterations, not after many.
                return BandedStatus::Failed(FailReason::WarmStartStalled);
            }
            self.advance(alpha);
        }
        BandedStatus::Failed(FailReason::IterationLimit)
    }

    /// The first iterate: a kept warm start (used once), else the origin of
    /// the step form (d = 0, the SQP's linearisation point) with s = b
    /// lifted into the interior and z = 1 — cheaper than a least-squares
    /// start (no extra factorisation) and fewer iterations per QP — or,
    /// where the origin violates a row, the least-squares start. A capped
    /// solve keeps the origin even then: every row the origin keeps starts
    /// with r_p = 0, and Newton steps scale r_p by (1 − α), so those rows
    /// stay kept at every iterate and the cap can stop at the first one
    /// past it; the least-squares start violates rows the origin kept. Returns
    /// whether the start is warm, or how the solve ended already (no rows:
    /// the least-squares start is the solution, P x = −c).
    fn start(&mut self, d: &Data<'_>) -> Result<bool, BandedStatus> {
        let m = self.rows.len();
        self.x.fill(0.0);
        let warm = self.warm.take();
        if m == 0 {
            if !self.least_squares_start(d) {
                return Err(BandedStatus::Failed(FailReason::NotPositiveDefinite));
            }
            self.iterations = 1;
            return Err(if self.x.iter().all(|v| v.is_finite()) {
                BandedStatus::Solved
            } else {
                BandedStatus::Failed(FailReason::NotFinite)
            });
        }
        if warm {
            let pt = &mut self.point;
            self.warm
                .apply(d.bn, &self.rows.rows, &mut self.x, &mut pt.s, &mut pt.z);
        } else if self.cap.applies() || d.b.iter().all(|&v| v >= 0.0) {
            let floor = 1e-2 * (1.0 + d.bn);
            for i in 0..m {
                self.point.s[i] = d.b[i].max(floor);
                self.point.z[i] = 1.0;
            }
        } else if !self.least_squares_start(d) {
            return Err(BandedStatus::Failed(FailReason::NotPositiveDefinite));
        }
        Ok(warm)
    }

    /// Whether the current iterate keeps every held row of the cap's
    /// columns: `A x − b = r_p − s ≤` [`CAPPED_FEASIBILITY`]` · (1 +
    /// ‖b‖∞)` (r_p as [`Self::progress`] left it).
    fn keeps_capped_rows(&self, d: &Data<'_>) -> bool {
        let tol = CAPPED_FEASIBILITY * (1.0 + d.bn);
        let (a, rp, s) = (&self.rows.a, &self.work.r_p, &self.point.s);
        (0..self.rows.len()).all(|i| {
            let last = a.col[a.ptr[i + 1] - 1];
            last >= self.cap.columns || rp[i] - s[i] <= tol
        })
    }

    /// Residuals and objectives at the current iterate.
    fn progress(&mut self, d: &Data<'_>) -> Progress {
        let (rd, rp, scale, xpx) = self.residuals(d);
        let pt = &self.point;
        let gap: f64 = pt.s.iter().zip(&pt.z).map(|(a, b)| a * b).sum();
        let cx: f64 = d.c.iter().zip(&self.x).map(|(a, b)| a * b).sum();
        let bz: f64 = d.b.iter().zip(&pt.z).map(|(a, b)| a * b).sum();
        Progress {
            rd,
            rp,
            scale,
            gap,
            pobj: 0.5 * xpx + cx,
            dobj: -0.5 * xpx - bz,
        }
    }

    /// Factor the normal matrix at the current W, then the predictor
    /// (affine scaling) and the corrector (centring plus the second-order
    /// term) directions; the direction is left in `dir` and its step
    /// length returned. None when the factorisation fails.
    fn predictor_corrector(&mut self, d: &Data<'_>, gap: f64, mu: f64, mu0: f64) -> Option<Step> {
        let m = self.rows.len();
        let (pt, w) = (&self.point, &mut self.work);
        for i in 0..m {
            w.inv_s[i] = 1.0 / pt.s[i];
            w.wdiag[i] = pt.z[i] * w.inv_s[i];
        }
        if !self.band.factor(d.p, &self.rows.a, d.av, &w.wdiag, d.delta) {
            return None;
        }
        for i in 0..m {
            self.work.r_c[i] = self.point.s[i] * self.point.z[i];
        }
        self.direction(d, 0);
        let (pt, dir) = (&self.point, &mut self.dir);
        let a_aff = max_step(&pt.s, &dir.ds, 1.0).min(max_step(&pt.z, &dir.dz, 1.0));
        let mut gap_aff = 0.0;
        for i in 0..m {
            gap_aff += (pt.s[i] + a_aff * dir.ds[i]) * (pt.z[i] + a_aff * dir.dz[i]);
        }
        let sigma = (gap_aff / gap).clamp(0.0, 1.0).powi(3);
        std::mem::swap(&mut dir.ds, &mut dir.ds_aff);
        std::mem::swap(&mut dir.dz, &mut dir.dz_aff);
        for i in 0..m {
            self.work.r_c[i] = pt.s[i] * pt.z[i] + dir.ds_aff[i] * dir.dz_aff[i] - sigma * mu;
        }
        // Refine only once W spans many decades (small μ): before that
        // the factor is accurate to far below the step's own error.
        let refine = usize::from(mu < 1e-6 * mu0);
        self.direction(d, refine);
        let full = 1.0 / STEP_TO_BOUNDARY;
        let (pt, dir) = (&self.point, &self.dir);
        let a_max = max_step(&pt.s, &dir.ds, full).min(max_step(&pt.z, &dir.dz, full));
        Some(Step {
            a_aff,
            sigma,
            alpha: step_length(a_max, mu),
        })
    }

    /// Move the iterate by `alpha` along the direction, noting whether the
    /// cap's variables settled (a variable past `settle`'s length need not).
    fn advance(&mut self, alpha: f64) {
        let cap = &self.cap;
        self.settled = (0..cap.columns.min(self.n)).all(|i| {
            let tol = cap.settle.get(i).copied().unwrap_or(f64::INFINITY);
            (alpha * self.dir.dx[i]).abs() <= tol
        });
        for i in 0..self.n {
            self.x[i] += alpha * self.dir.dx[i];
        }
        // Kept off zero, NaN kept (the next residuals fail on it).
        let floor = |v: f64| {
            if v < f64::MIN_POSITIVE {
                f64::MIN_POSITIVE
            } else {
                v
            }
        };
        let (pt, dir) = (&mut self.point, &self.dir);
        for i in 0..self.rows.len() {
            pt.s[i] = floor(pt.s[i] + alpha * dir.ds[i]);
            pt.z[i] = floor(pt.z[i] + alpha * dir.dz[i]);
        }
    }

    /// The Newton direction for complementarity target `r_c` (in
    /// `work.r_c`) with the factor of the current W: dx, ds, dz.
    fn direction(&mut self, d: &Data<'_>, refine: usize) {
        let (a, av) = (&self.rows.a, d.av);
        let w = &mut self.work;
        // rhs = −r_d − Aᵀ(W r_p − r_c / s)
        for i in 0..self.rows.len() {
            w.tmp_m[i] = w.wdiag[i] * w.r_p[i] - w.r_c[i] * w.inv_s[i];
        }
        a.mul_transpose(av, &w.tmp_m, &mut w.tmp_n);
        for i in 0..self.n {
            w.rhs[i] = -w.r_d[i] - w.tmp_n[i];
        }
        let dx = &mut self.dir.dx;
        dx.copy_from_slice(&w.rhs);
        self.band.solve(dx);
        // Iterative refinement against the unregularised matrix: as W
        // spreads over many decades near the solution the factor loses
        // digits, and the error of M·dx = rhs is exactly the stationarity
        // residual of the next iterate.
        let rn = inf_norm(&w.rhs);
        for _ in 0..refine {
            d.p.mul_symmetric_upper(dx, &mut w.tmp_n);
            a.mul(av, dx, &mut w.tmp_m);
            for (t, &wd) in w.tmp_m.iter_mut().zip(&w.wdiag) {
                *t *= wd;
            }
            a.mul_transpose(av, &w.tmp_m, &mut w.res);
            for i in 0..self.n {
                w.res[i] = w.rhs[i] - w.tmp_n[i] - w.res[i];
            }
            if inf_norm(&w.res) <= 1e-15 * rn {
                break;
            }
            self.band.solve(&mut w.res);
            for (dxi, r) in dx.iter_mut().zip(&w.res) {
                *dxi += r;
            }
        }
        a.mul(av, dx, &mut w.tmp_m);
        let dir = &mut self.dir;
        for i in 0..self.rows.len() {
            dir.ds[i] = -w.r_p[i] - w.tmp_m[i];
            dir.dz[i] = w.wdiag[i] * (w.r_p[i] + w.tmp_m[i]) - w.r_c[i] * w.inv_s[i];
        }
    }

    /// Residuals at (x, s, z): r_d = Px + c + Aᵀz, r_p = Ax + s − b.
    /// Returns (‖r_d‖∞, ‖r_p‖∞, ‖Px‖∞ + ‖Aᵀz‖∞ scale, xᵀPx).
    fn residuals(&mut self, d: &Data<'_>) -> (f64, f64, f64, f64) {
        let (a, av, w, pt) = (&self.rows.a, d.av, &mut self.work, &self.point);
        d.p.mul_symmetric_upper(&self.x, &mut w.r_d);
        let xpx: f64 = self.x.iter().zip(&w.r_d).map(|(a, b)| a * b).sum();
        let px = inf_norm(&w.r_d);
        a.mul_transpose(av, &pt.z, &mut w.tmp_n);
        let atz = inf_norm(&w.tmp_n);
        for i in 0..self.n {
            w.r_d[i] += d.c[i] + w.tmp_n[i];
        }
        a.mul(av, &self.x, &mut w.r_p);
        for i in 0..self.rows.len() {
            w.r_p[i] += pt.s[i] - d.b[i];
        }
        (inf_norm(&w.r_d), inf_norm(&w.r_p), px.max(atz), xpx)
    }

    /// The linearisation point violates a row (a disturbed state outside
    /// its bounds): start from `(P + AᵀA) x = −c + Aᵀb`, `s = b − Ax`,
    /// `z = −s`, both shifted into the interior (cvxopt's rule), which
    /// takes far fewer iterations there than the origin. Without rows it is
    /// the solution.
    fn least_squares_start(&mut self, d: &Data<'_>) -> bool {
        let (a, av, w) = (&self.rows.a, d.av, &mut self.work);
        w.wdiag.fill(1.0);
        if !self.band.factor(d.p, a, av, &w.wdiag, d.delta) {
            return false;
        }
        a.mul_transpose(av, d.b, &mut w.tmp_n);
        for i in 0..self.n {
            self.x[i] = w.tmp_n[i] - d.c[i];
        }
        self.band.solve(&mut self.x);
        a.mul(av, &self.x, &mut w.tmp_m);
        let mut smin = f64::INFINITY;
        let mut smax = f64::NEG_INFINITY;
        let pt = &mut self.point;
        for i in 0..self.rows.len() {
            pt.s[i] = d.b[i] - w.tmp_m[i];
            smin = smin.min(pt.s[i]);
            smax = smax.max(pt.s[i]);
        }
        let shift_s = if smin < 0.0 { 1.0 - smin } else { 1.0 };
        let shift_z = if smax > 0.0 { 1.0 + smax } else { 1.0 };
        for i in 0..self.rows.len() {
            pt.z[i] = -pt.s[i] + shift_z;
            pt.s[i] += shift_s;
        }
        true
    }
}
