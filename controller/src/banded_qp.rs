//! A primal-dual interior-point QP solver for the NMPC's banded QPs.
//!
//! `min ½xᵀPx + cᵀx  s.t.  A x + s = b, s ≥ 0` (Clarabel's form with one
//! non-negative cone, same multipliers z ≥ 0: `Px + c + Aᵀz = 0`).
//!
//! Why a second solver next to Clarabel: the NMPC's decision vector is the
//! stage-ordered plan, P is block-tridiagonal and every row of A touches one
//! stage or two neighbouring ones, so the normal matrix `P + AᵀWA` of an
//! interior-point step is banded (half-bandwidth `2·NQ − 1`). Its Cholesky
//! costs `O(n·w²)` — linear in the horizon, as a Riccati recursion — where
//! a general sparse LDLᵀ of the full KKT system costs several times more per
//! iteration. The method is Mehrotra's predictor-corrector on the normal
//! equations; the band is read off the patterns once, so any pattern is
//! solved correctly (a wide one is only slower).
//!
//! It has no infeasibility certificate: a QP it cannot solve within its
//! iterations returns [`BandedStatus::Failed`] and the caller hands the
//! same data to Clarabel, which has one (homogeneous embedding).
//!
//! Everything is sized in [`BandedQp::new`]; a solve allocates nothing.

// The kernels walk several vectors of one length in lockstep by index
// (residuals, slacks, multipliers, directions): clearer than zips of four.
#![allow(clippy::needless_range_loop)]

use clarabel::algebra::CscMatrix;

use crate::num::nan_max;
use crate::sparse::Pattern;

/// Slacks and multipliers of a warm start are at least this (relative to
/// `1 + ‖b‖∞`): barely off the boundary, so a start at the solution of a
/// neighbouring QP begins almost complementary and the predictor takes
/// nearly full steps. A start whose active set changed stalls instead; it
/// is tried again at [`WARM_FLOOR_WIDE`] (the floor before), then cold
/// ([`WARM_MIN_STEP`]). Interior-point iterations per step of the
/// built-ins, retries included (`sprout sim X --mode M`, floor 1e-3 →
/// 1e-9 with the wider retry): tracking SQP 10.27 → 6.08, RTI 8.02 →
/// 4.82; at N = 60 RTI 9.77 → 5.54; three-section-tracking SQP 17.84 →
/// 10.45, RTI 9.28 → 8.13; two-section-around SQP 14.74 → 8.89;
/// point-stabilization SQP 6.56 → 4.02. Without the wider retry 1e-9 gave
/// 6.36, 4.93, 5.87, 12.10, 9.00, 9.38, 4.02; 1e-11 was no better, 1e-13
/// worse (two-section-around 15.07).
pub(crate) const WARM_FLOOR: f64 = 1e-9;

/// The floor of a second warm attempt when the first stalls
/// ([`BandedQp::widen_warm_start`]).
pub(crate) const WARM_FLOOR_WIDE: f64 = 1e-3;

/// A warm start's μ for the refinement rule: refinement waits for
/// `μ < 1e-6·max(μ₁, this)`, the μ a cold start would have reached (the
/// first μ of a warm start is near the floor's, far below a cold start's).
const WARM_REFINE_MU: f64 = 1e-3;

/// A warm-started solve whose step falls below this fails at once (the
/// caller starts cold): only a start that cannot move is dropped. Measured
/// in total QP iterations of the built-ins (tracking N = 20 / 60, SQP and
/// RTI, three-section-tracking): 0.2 > 0.1 > 0.05 > 0.02 > 0.01 ≈ 0; a
/// warm start whose first step is short still ends sooner than a cold
/// start from the origin (tracking at N = 60, RTI: 4836 → 3934).
const WARM_MIN_STEP: f64 = 0.01;

/// The least fraction of the largest step to the boundary of s, z ≥ 0
/// that an iteration takes (far from the solution).
const STEP_TO_BOUNDARY: f64 = 0.99;

/// The fraction never comes closer to 1 than this: a slack or multiplier
/// falls by at most 10⁸ per iteration. Without the limit (μ down to
/// 1e-21) degenerate QPs drive W = z/s past the normal equations'
/// precision: stationarity grew to 0.3 and the direction became NaN in
/// three-section-tracking QPs (s on its upper bound at every stage, ṡ ≥ 0
/// active too) when τ applied to every step, and one QP of the robustness
/// grid (RTI) fell back to Clarabel with the rule as it is. With 1e-8:
/// none in the built-ins, the robustness grid or tracking at N = 60, and
/// iterations within 1 % of no limit.
const STEP_TO_BOUNDARY_GAP: f64 = 1e-8;

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum BandedStatus {
    /// Residuals and gap within the tolerance.
    Solved,
    /// Residuals within 10⁴× of their tolerances, the gap within 10×,
    /// where the normal equations' conditioning stops progress (see the
    /// solve loop).
    AlmostSolved,
    /// Out of iterations, no step possible or numerically stuck: unsolved.
    Failed,
    /// The deadline passed (checked once per iteration).
    TimedOut,
}

/// Workspace of one QP shape (P's and A's patterns fixed).
pub(crate) struct BandedQp {
    n: usize,
    /// Rows the solve holds (see [`Self::set_rows`]; A has `held.len()`).
    m: usize,
    /// Half-bandwidth of `P + AᵀA`.
    w: usize,
    /// All of A by rows: for row r, `all_pos[all_ptr[r]..all_ptr[r+1]]`
    /// are positions in A's values and `all_col[..]` their columns
    /// (ascending).
    all_ptr: Vec<usize>,
    all_pos: Vec<usize>,
    all_col: Vec<usize>,
    /// The rows held, ascending, and whether each row of A is held.
    rows: Vec<usize>,
    held: Vec<bool>,
    /// The held rows by rows, as `all_*` (the solve's row i is `rows[i]`).
    a_ptr: Vec<usize>,
    a_pos: Vec<usize>,
    a_col: Vec<usize>,
    /// Band storage of the normal matrix and its Cholesky factor L (see
    /// [`Self::factor`]).
    band: Vec<f64>,
    /// 1 / the factor's diagonal.
    dinv: Vec<f64>,
    pub x: Vec<f64>,
    /// Slacks and multipliers of every row of A (a row not held: its
    /// slack at x, multiplier 0), written at the end of a solve.
    pub s: Vec<f64>,
    pub z: Vec<f64>,
    /// Slacks and multipliers of the held rows, during a solve.
    sh: Vec<f64>,
    zh: Vec<f64>,
    dx: Vec<f64>,
    ds: Vec<f64>,
    dz: Vec<f64>,
    ds_aff: Vec<f64>,
    dz_aff: Vec<f64>,
    r_d: Vec<f64>,
    r_p: Vec<f64>,
    r_c: Vec<f64>,
    wdiag: Vec<f64>,
    inv_s: Vec<f64>,
    tmp_m: Vec<f64>,
    tmp_n: Vec<f64>,
    /// A's values in row order.
    avr: Vec<f64>,
    /// Right-hand side and residual of the normal equations.
    rhs: Vec<f64>,
    res: Vec<f64>,
    /// c and b of the step form.
    c_s: Vec<f64>,
    b_s: Vec<f64>,
    /// A warm start for the next solve (step d, s, z of an earlier solve
    /// of the same P and A), used once: see [`Self::keep_warm_start`].
    warm_d: Vec<f64>,
    warm_s: Vec<f64>,
    warm_z: Vec<f64>,
    has_warm: bool,
    /// The floor the kept warm start is lifted to.
    warm_floor: f64,
    /// Iterations of the last solve.
    pub iterations: u32,
    /// Print every iteration to stderr (env `SPROUT_TRACE_QP`, read once).
    trace: bool,
}

/// `y = A x` over A's rows.
fn mul_a(ptr: &[usize], col: &[usize], av: &[f64], x: &[f64], y: &mut [f64]) {
    for (r, yr) in y.iter_mut().enumerate() {
        let mut acc = 0.0;
        for k in ptr[r]..ptr[r + 1] {
            acc += av[k] * x[col[k]];
        }
        *yr = acc;
    }
}

/// `y = Aᵀ v` over A's rows.
fn mul_at(ptr: &[usize], col: &[usize], av: &[f64], v: &[f64], y: &mut [f64]) {
    y.fill(0.0);
    for (r, &vr) in v.iter().enumerate() {
        if vr == 0.0 {
            continue;
        }
        for k in ptr[r]..ptr[r + 1] {
            y[col[k]] += av[k] * vr;
        }
    }
}

/// ‖v‖∞, NaN when any entry is NaN ([`nan_max`]).
fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |a, x| nan_max(a, x.abs()))
}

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

impl BandedQp {
    /// Workspace for P (upper triangle, n × n) and A (m × n) of fixed
    /// patterns.
    pub fn new(p: &CscMatrix<f64>, a: &Pattern) -> Self {
        let n = p.n;
        let m = a.matrix.m;
        let mut w = 0usize;
        for c in 0..n {
            for &r in &p.rowval[p.colptr[c]..p.colptr[c + 1]] {
                w = w.max(c.abs_diff(r));
            }
        }
        // Rows of A: counting sort of the CSC entries by row.
        let mut a_ptr = vec![0usize; m + 1];
        for &r in &a.matrix.rowval {
            a_ptr[r + 1] += 1;
        }
        for r in 0..m {
            a_ptr[r + 1] += a_ptr[r];
        }
        let nnz = a.matrix.rowval.len();
        let mut a_pos = vec![0usize; nnz];
        let mut a_col = vec![0usize; nnz];
        let mut fill = a_ptr.clone();
        // CSC is column-major, so each row's entries arrive by ascending column.
        for (k, (&r, &c)) in a.matrix.rowval.iter().zip(&a.cols).enumerate() {
            a_pos[fill[r]] = k;
            a_col[fill[r]] = c;
            fill[r] += 1;
        }
        for r in 0..m {
            let cols = &a_col[a_ptr[r]..a_ptr[r + 1]];
            if let (Some(&lo), Some(&hi)) = (cols.first(), cols.last()) {
                w = w.max(hi - lo);
            }
        }
        let w = w.min(n.saturating_sub(1));
        if std::env::var_os("SPROUT_TRACE_QP").is_some() {
            eprintln!("banded QP: n {n}, m {m}, half-bandwidth {w}, nnz(A) {nnz}");
        }
        Self {
            n,
            m,
            w,
            all_ptr: a_ptr.clone(),
            all_pos: a_pos.clone(),
            all_col: a_col.clone(),
            rows: (0..m).collect(),
            held: vec![true; m],
            a_ptr,
            a_pos,
            a_col,
            band: vec![0.0; n * (w + 1)],
            dinv: vec![0.0; n],
            x: vec![0.0; n],
            s: vec![0.0; m],
            z: vec![0.0; m],
            sh: vec![0.0; m],
            zh: vec![0.0; m],
            dx: vec![0.0; n],
            ds: vec![0.0; m],
            dz: vec![0.0; m],
            ds_aff: vec![0.0; m],
            dz_aff: vec![0.0; m],
            r_d: vec![0.0; n],
            r_p: vec![0.0; m],
            r_c: vec![0.0; m],
            wdiag: vec![0.0; m],
            inv_s: vec![0.0; m],
            tmp_m: vec![0.0; m],
            tmp_n: vec![0.0; n],
            avr: vec![0.0; nnz],
            rhs: vec![0.0; n],
            res: vec![0.0; n],
            c_s: vec![0.0; n],
            b_s: vec![0.0; m],
            warm_d: vec![0.0; n],
            warm_s: vec![0.0; m],
            warm_z: vec![0.0; m],
            has_warm: false,
            warm_floor: WARM_FLOOR,
            iterations: 0,
            trace: std::env::var_os("SPROUT_TRACE_QP").is_some(),
        }
    }

    /// Hold only the rows with `keep[r]` in the next solves (all rows at
    /// first): a row that no plan within the input bounds can make active
    /// costs iterations' work and nothing else. A row left out reports
    /// multiplier 0 and its slack at the solution. No allocation (every
    /// buffer has room for all rows).
    pub fn set_rows(&mut self, keep: &[bool]) {
        if keep == &self.held[..] {
            return;
        }
        self.held.copy_from_slice(keep);
        self.rows.clear();
        self.rows.extend((0..keep.len()).filter(|&r| keep[r]));
        let m = self.rows.len();
        self.m = m;
        self.a_ptr.clear();
        self.a_pos.clear();
        self.a_col.clear();
        self.a_ptr.push(0);
        for &r in &self.rows {
            let span = self.all_ptr[r]..self.all_ptr[r + 1];
            self.a_pos.extend_from_slice(&self.all_pos[span.clone()]);
            self.a_col.extend_from_slice(&self.all_col[span]);
            self.a_ptr.push(self.a_pos.len());
        }
        let nnz = self.a_pos.len();
        self.avr.resize(nnz, 0.0);
        for v in [
            &mut self.sh,
            &mut self.zh,
            &mut self.ds,
            &mut self.dz,
            &mut self.ds_aff,
            &mut self.dz_aff,
            &mut self.r_p,
            &mut self.r_c,
            &mut self.wdiag,
            &mut self.inv_s,
            &mut self.tmp_m,
            &mut self.b_s,
        ] {
            v.resize(m, 0.0);
        }
    }

    /// Keep the last solution (around `origin`) as the next solve's start.
    /// For RTI's feedback phase: the preparation solves the QP for the
    /// predicted state, the feedback QP differs from it only in b and c
    /// (the measured state and input enter linearly), so its solution is
    /// near — but the measured state is off the predicted one on a real
    /// robot, and its active set may differ: slacks and multipliers are
    /// lifted off the boundary by [`WARM_FLOOR_WIDE`], not the tight
    /// [`WARM_FLOOR`] (with it the bench's disturbed feedback, `fb±σ`, took
    /// p50 839–1034 against 520–871 µs on three-section-tracking, its
    /// tight starts stalling and being retried).
    pub fn keep_warm_start(&mut self, origin: &[f64]) {
        for ((d, &x), &o) in self.warm_d.iter_mut().zip(&self.x).zip(origin) {
            *d = x - o;
        }
        self.warm_s.copy_from_slice(&self.s);
        self.warm_z.copy_from_slice(&self.z);
        self.has_warm = true;
        self.warm_floor = WARM_FLOOR_WIDE;
    }

    /// Keep the last solution's slacks and multipliers (the step d = 0)
    /// as the next solve's start: the next SQP iteration's QP, linearised
    /// at the point this one's step reached.
    pub fn keep_warm_duals(&mut self) {
        self.warm_d.fill(0.0);
        self.warm_s.copy_from_slice(&self.s);
        self.warm_z.copy_from_slice(&self.z);
        self.has_warm = true;
        self.warm_floor = WARM_FLOOR;
    }

    /// Drop a kept warm start (P or A changed).
    pub fn clear_warm_start(&mut self) {
        self.has_warm = false;
    }

    /// The kept start solved this very QP (RTI feedback with the measured
    /// state exactly the predicted one): lift it only to [`WARM_FLOOR`].
    pub fn tighten_warm_start(&mut self) {
        if self.has_warm {
            self.warm_floor = WARM_FLOOR;
        }
    }

    /// After a warm start that stalled: start again from the same one,
    /// lifted to [`WARM_FLOOR_WIDE`] (better centred, more iterations),
    /// once; false when that was tried (the caller starts cold).
    pub fn widen_warm_start(&mut self) -> bool {
        if self.warm_floor >= WARM_FLOOR_WIDE {
            return false;
        }
        self.warm_floor = WARM_FLOOR_WIDE;
        self.has_warm = true;
        true
    }

    /// Which rows of A the solves hold.
    pub fn held_rows(&self) -> &[bool] {
        &self.held
    }

    /// Whether the next solve starts warm.
    pub fn has_warm_start(&self) -> bool {
        self.has_warm
    }

    /// Half-bandwidth of the normal matrix.
    #[cfg(test)]
    pub fn bandwidth(&self) -> usize {
        self.w
    }

    /// Band of `P + Aᵀ diag(wdiag) A + δI`, factored in place (LLᵀ).
    /// False when a pivot is not positive (P not positive definite).
    ///
    /// Row-oriented storage of the lower band: L(i, j), i − w ≤ j ≤ i, at
    /// `band[i·(w+1) + j + w − i]`, so every inner product of the
    /// factorisation and of the forward solve runs over two contiguous row
    /// segments.
    fn factor(&mut self, p: &Pattern, av: &[f64], delta: f64) -> bool {
        let (n, w) = (self.n, self.w);
        let ld = w + 1;
        let band = &mut self.band;
        band.fill(0.0);
        for ((&r, &c), &v) in p.matrix.rowval.iter().zip(&p.cols).zip(&p.matrix.nzval) {
            let (i, j) = if r >= c { (r, c) } else { (c, r) };
            band[i * ld + j + w - i] += v;
        }
        for r in 0..self.m {
            let wr = self.wdiag[r];
            let (lo, hi) = (self.a_ptr[r], self.a_ptr[r + 1]);
            for k1 in lo..hi {
                let j = self.a_col[k1];
                let vj = wr * av[k1];
                // Columns ascend within a row: k2 ≥ k1 is the lower entry.
                for k2 in k1..hi {
                    let i = self.a_col[k2];
                    band[i * ld + j + w - i] += vj * av[k2];
                }
            }
        }
        for i in 0..n {
            band[i * ld + w] += delta;
        }
        for i in 0..n {
            let j0 = i.saturating_sub(w);
            for j in j0..=i {
                // L(i, j) = (M(i, j) − Σ_{k<j} L(i, k) L(j, k)) / L(j, j).
                let k0 = j0.max(j.saturating_sub(w));
                let ri = &band[i * ld + k0 + w - i..i * ld + j + w - i];
                let rj = &band[j * ld + k0 + w - j..j * ld + w];
                let dot: f64 = ri.iter().zip(rj).map(|(a, b)| a * b).sum();
                let v = band[i * ld + j + w - i] - dot;
                if j == i {
                    if !(v > 0.0 && v.is_finite()) {
                        return false;
                    }
                    let d = v.sqrt();
                    band[i * ld + w] = d;
                    self.dinv[i] = 1.0 / d;
                } else {
                    band[i * ld + j + w - i] = v * self.dinv[j];
                }
            }
        }
        true
    }

    /// Solve LLᵀ y = r in place.
    fn back_solve(&self, r: &mut [f64]) {
        let (n, w) = (self.n, self.w);
        let ld = w + 1;
        let band = &self.band;
        for i in 0..n {
            let j0 = i.saturating_sub(w);
            let row = &band[i * ld + j0 + w - i..i * ld + w];
            let dot: f64 = row.iter().zip(&r[j0..i]).map(|(a, b)| a * b).sum();
            r[i] = (r[i] - dot) * self.dinv[i];
        }
        for i in (0..n).rev() {
            let xi = r[i] * self.dinv[i];
            r[i] = xi;
            let j0 = i.saturating_sub(w);
            let row = &band[i * ld + j0 + w - i..i * ld + w];
            for (rk, &l) in r[j0..i].iter_mut().zip(row) {
                *rk -= l * xi;
            }
        }
    }

    /// The Newton direction for complementarity target `r_c` (in
    /// `self.r_c`) with the factor of the current W: dx, ds, dz.
    fn direction(&mut self, p: &Pattern, av: &[f64], refine: usize) {
        // rhs = −r_d − Aᵀ(W r_p − r_c / s)
        for i in 0..self.m {
            self.tmp_m[i] = self.wdiag[i] * self.r_p[i] - self.r_c[i] * self.inv_s[i];
        }
        mul_at(&self.a_ptr, &self.a_col, av, &self.tmp_m, &mut self.tmp_n);
        for i in 0..self.n {
            self.rhs[i] = -self.r_d[i] - self.tmp_n[i];
        }
        self.dx.copy_from_slice(&self.rhs);
        let mut dx = std::mem::take(&mut self.dx);
        self.back_solve(&mut dx);
        // Iterative refinement against the unregularised matrix: as W
        // spreads over many decades near the solution the factor loses
        // digits, and the error of M·dx = rhs is exactly the stationarity
        // residual of the next iterate.
        let rn = inf_norm(&self.rhs);
        let mut res = std::mem::take(&mut self.res);
        for _ in 0..refine {
            p.mul_symmetric_upper(&dx, &mut self.tmp_n);
            mul_a(&self.a_ptr, &self.a_col, av, &dx, &mut self.tmp_m);
            for (t, &w) in self.tmp_m.iter_mut().zip(&self.wdiag) {
                *t *= w;
            }
            mul_at(&self.a_ptr, &self.a_col, av, &self.tmp_m, &mut res);
            for i in 0..self.n {
                res[i] = self.rhs[i] - self.tmp_n[i] - res[i];
            }
            if inf_norm(&res) <= 1e-15 * rn {
                break;
            }
            self.back_solve(&mut res);
            for (d, r) in dx.iter_mut().zip(&res) {
                *d += r;
            }
        }
        self.res = res;
        self.dx = dx;
        mul_a(&self.a_ptr, &self.a_col, av, &self.dx, &mut self.tmp_m);
        for i in 0..self.m {
            self.ds[i] = -self.r_p[i] - self.tmp_m[i];
            self.dz[i] =
                self.wdiag[i] * (self.r_p[i] + self.tmp_m[i]) - self.r_c[i] * self.inv_s[i];
        }
    }

    /// Residuals at (x, s, z): r_d = Px + c + Aᵀz, r_p = Ax + s − b.
    /// Returns (‖r_d‖∞, ‖r_p‖∞, ‖Px‖∞ + ‖Aᵀz‖∞ scale, xᵀPx).
    fn residuals(&mut self, p: &Pattern, c: &[f64], av: &[f64], b: &[f64]) -> (f64, f64, f64, f64) {
        p.mul_symmetric_upper(&self.x, &mut self.r_d);
        let xpx: f64 = self.x.iter().zip(&self.r_d).map(|(a, b)| a * b).sum();
        let px = inf_norm(&self.r_d);
        mul_at(&self.a_ptr, &self.a_col, av, &self.zh, &mut self.tmp_n);
        let atz = inf_norm(&self.tmp_n);
        for i in 0..self.n {
            self.r_d[i] += c[i] + self.tmp_n[i];
        }
        mul_a(&self.a_ptr, &self.a_col, av, &self.x, &mut self.r_p);
        for i in 0..self.m {
            self.r_p[i] += self.sh[i] - b[i];
        }
        (inf_norm(&self.r_d), inf_norm(&self.r_p), px.max(atz), xpx)
    }

    /// The linearisation point violates a row (a disturbed state outside
    /// its bounds): start from `(P + AᵀA) x = −c + Aᵀb`, `s = b − Ax`,
    /// `z = −s`, both shifted into the interior (cvxopt's rule), which
    /// takes far fewer iterations there than the origin. Without rows it is
    /// the solution.
    fn least_squares_start(
        &mut self,
        p: &Pattern,
        c: &[f64],
        av: &[f64],
        b: &[f64],
        delta: f64,
    ) -> bool {
        let (n, m) = (self.n, self.m);
        self.wdiag.fill(1.0);
        if !self.factor(p, av, delta) {
            return false;
        }
        mul_at(&self.a_ptr, &self.a_col, av, b, &mut self.tmp_n);
        for i in 0..n {
            self.x[i] = self.tmp_n[i] - c[i];
        }
        let mut x = std::mem::take(&mut self.x);
        self.back_solve(&mut x);
        self.x = x;
        mul_a(&self.a_ptr, &self.a_col, av, &self.x, &mut self.tmp_m);
        let mut smin = f64::INFINITY;
        let mut smax = f64::NEG_INFINITY;
        for i in 0..m {
            self.sh[i] = b[i] - self.tmp_m[i];
            smin = smin.min(self.sh[i]);
            smax = smax.max(self.sh[i]);
        }
        let shift_s = if smin < 0.0 { 1.0 - smin } else { 1.0 };
        let shift_z = if smax > 0.0 { 1.0 + smax } else { 1.0 };
        for i in 0..m {
            self.zh[i] = -self.sh[i] + shift_z;
            self.sh[i] += shift_s;
        }
        true
    }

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
        let av_all = av;
        // A's values in row order (the rows' loops read them contiguously).
        let mut avr = std::mem::take(&mut self.avr);
        for (v, &k) in avr.iter_mut().zip(&self.a_pos) {
            *v = av[k];
        }
        let av = &avr[..];
        let mut c_s = std::mem::take(&mut self.c_s);
        let mut b_s = std::mem::take(&mut self.b_s);
        p.mul_symmetric_upper(origin, &mut c_s);
        for (ci, &c0) in c_s.iter_mut().zip(c) {
            *ci += c0;
        }
        mul_a(&self.a_ptr, &self.a_col, av, origin, &mut b_s);
        for (bi, &r) in b_s.iter_mut().zip(&self.rows) {
            *bi = b[r] - *bi;
        }
        let st = self.solve_at_origin(p, &c_s, av, &b_s, tol, max_iter, expired);
        for (xi, &o) in self.x.iter_mut().zip(origin) {
            *xi += o;
        }
        self.c_s = c_s;
        self.b_s = b_s;
        self.avr = avr;
        self.scatter_rows(av_all, b);
        st
    }

    /// Slacks and multipliers of every row from the held rows' (rows
    /// not held: multiplier 0, slack `b − a·x`).
    fn scatter_rows(&mut self, av: &[f64], b: &[f64]) {
        if self.m == self.held.len() {
            self.s.copy_from_slice(&self.sh);
            self.z.copy_from_slice(&self.zh);
            return;
        }
        for r in 0..self.held.len() {
            if !self.held[r] {
                let span = self.all_ptr[r]..self.all_ptr[r + 1];
                let ax: f64 = self.all_pos[span.clone()]
                    .iter()
                    .zip(&self.all_col[span])
                    .map(|(&k, &c)| av[k] * self.x[c])
                    .sum();
                self.s[r] = b[r] - ax;
                self.z[r] = 0.0;
            }
        }
        for (i, &r) in self.rows.iter().enumerate() {
            self.s[r] = self.sh[i];
            self.z[r] = self.zh[i];
        }
    }

    /// [`Self::solve`] with origin 0.
    #[allow(clippy::too_many_arguments)]
    fn solve_at_origin(
        &mut self,
        p: &Pattern,
        c: &[f64],
        av: &[f64],
        b: &[f64],
        tol: f64,
        max_iter: u32,
        expired: &dyn Fn() -> bool,
    ) -> BandedStatus {
        let (n, m) = (self.n, self.m);
        self.iterations = 0;
        // Regularisation of the normal matrix: relative to P's scale, far
        // below the tolerance's effect on the step.
        let pscale = inf_norm(&p.matrix.nzval).max(1.0);
        let delta = 1e-13 * pscale;
        let cn = inf_norm(c);
        let bn = inf_norm(b);

        // Start at the origin of the step form (d = 0, the SQP's
        // linearisation point): s = b lifted into the interior, z = 1.
        // Cheaper than a least-squares start (no extra factorisation) and,
        // measured on the built-ins, 1–1.5 fewer iterations per QP. A kept
        // warm start (RTI's feedback phase) replaces it once.
        self.x.fill(0.0);
        let warm = std::mem::replace(&mut self.has_warm, false);
        if warm && m > 0 {
            let floor = self.warm_floor * (1.0 + bn);
            self.x.copy_from_slice(&self.warm_d);
            for (i, &r) in self.rows.iter().enumerate() {
                self.sh[i] = self.warm_s[r].max(floor);
                self.zh[i] = self.warm_z[r].max(floor);
            }
        } else if m == 0 {
            // No rows: the least-squares start is the solution, P x = −c.
            if !self.least_squares_start(p, c, av, b, delta) {
                return BandedStatus::Failed;
            }
            self.iterations = 1;
            return if self.x.iter().all(|v| v.is_finite()) {
                BandedStatus::Solved
            } else {
                BandedStatus::Failed
            };
        }
        if !warm && b.iter().all(|&v| v >= 0.0) {
            let floor = 1e-2 * (1.0 + bn);
            for i in 0..m {
                self.sh[i] = b[i].max(floor);
                self.zh[i] = 1.0;
            }
        } else if !warm && !self.least_squares_start(p, c, av, b, delta) {
            return BandedStatus::Failed;
        }
        let mut mu0 = f64::INFINITY;
        let mut last_rd = f64::INFINITY;
        for _ in 0..max_iter {
            if expired() {
                return BandedStatus::TimedOut;
            }
            let (rd, rp, scale, xpx) = self.residuals(p, c, av, b);
            let gap: f64 = self.sh.iter().zip(&self.zh).map(|(a, b)| a * b).sum();
            let cx: f64 = c.iter().zip(&self.x).map(|(a, b)| a * b).sum();
            let bz: f64 = b.iter().zip(&self.zh).map(|(a, b)| a * b).sum();
            // Primal and dual objectives; the gap is relative to the smaller
            // (Clarabel's measure).
            let pobj = 0.5 * xpx + cx;
            let dobj = -0.5 * xpx - bz;
            if !(rd.is_finite() && rp.is_finite() && gap.is_finite()) {
                return BandedStatus::Failed;
            }
            let rp_ok = rp <= tol * (1.0 + bn);
            let gap_ok = gap <= tol * pobj.abs().min(dobj.abs()).max(1.0);
            let rd_tol = tol * (1.0 + cn.max(scale));
            if rp_ok && gap_ok && rd <= rd_tol {
                return BandedStatus::Solved;
            }
            // Within 10⁴× of every tolerance, complementarity within 10×
            // of its own and stationarity getting worse (above its
            // tolerance: below it, a full step leaves rounding that rises
            // and falls), or complementarity already at the tolerance: W
            // spans its final decades and further iterations lose
            // stationarity digits to the normal equations' conditioning
            // instead of gaining any (Clarabel's "almost solved", far
            // tighter than its reduced tolerances). Complementarity may not
            // stop 10⁴× off: with full steps stationarity reaches its
            // rounding floor while the gap still has digits to gain, and
            // such an exit (gap 1e-8 at t = 29.6 s) left tracking's RTI
            // input 1.8e-5 off Clarabel's, where the loop branches (at 10⁴×
            // and 10² its cost went to 5036.0497 from Clarabel's 5036.3301).
            let near = rp <= 1e4 * tol * (1.0 + bn)
                && gap <= 1e4 * tol * pobj.abs().min(dobj.abs()).max(1.0)
                && rd <= 1e4 * rd_tol;
            let gap_almost = gap <= 10.0 * tol * pobj.abs().min(dobj.abs()).max(1.0);
            if near && (gap_ok || (rd > last_rd && rd > rd_tol && gap_almost)) {
                return BandedStatus::AlmostSolved;
            }
            last_rd = rd;
            self.iterations += 1;
            let mu = gap / m as f64;
            if self.iterations == 1 {
                // A warm start begins near the solution: refinement waits
                // for the μ a cold start would have reached.
                mu0 = if warm { mu.max(WARM_REFINE_MU) } else { mu };
            }
            for i in 0..m {
                self.inv_s[i] = 1.0 / self.sh[i];
                self.wdiag[i] = self.zh[i] * self.inv_s[i];
            }
            if !self.factor(p, av, delta) {
                return BandedStatus::Failed;
            }
            // Predictor (affine scaling).
            for i in 0..m {
                self.r_c[i] = self.sh[i] * self.zh[i];
            }
            self.direction(p, av, 0);
            let a_aff = max_step(&self.sh, &self.ds, 1.0).min(max_step(&self.zh, &self.dz, 1.0));
            let mut gap_aff = 0.0;
            for i in 0..m {
                gap_aff += (self.sh[i] + a_aff * self.ds[i]) * (self.zh[i] + a_aff * self.dz[i]);
            }
            let sigma = (gap_aff / gap).clamp(0.0, 1.0).powi(3);
            std::mem::swap(&mut self.ds, &mut self.ds_aff);
            std::mem::swap(&mut self.dz, &mut self.dz_aff);
            // Corrector: centring plus the second-order term.
            for i in 0..m {
                self.r_c[i] =
                    self.sh[i] * self.zh[i] + self.ds_aff[i] * self.dz_aff[i] - sigma * mu;
            }
            // Refine only once W spans many decades (small μ): before that
            // the factor is accurate to far below the step's own error.
            let refine = usize::from(mu < 1e-6 * mu0);
            self.direction(p, av, refine);
            // The largest step that keeps s, z ≥ 0: where it is well short
            // of the full step (< 0.99), 0.99 of it; where it is about the
            // full step or longer (near the solution) τ of it, at most the
            // full step, with τ = max(0.99, 1 − μ) (IPOPT's fraction to
            // the boundary). A fixed 0.99 there (of a step capped at 1)
            // left 1 % of the linear residuals every iteration: ×100 per
            // iteration, two or three iterations more per QP. τ near 1 on
            // a step blocked far short of 1 instead puts the blocking
            // slack or multiplier on the boundary, and the next iterations
            // zig-zag (a three-section-tracking QP took 29 iterations, 13
            // with 0.99). Iterations per step (`sprout sim X --mode M`),
            // 0.99 capped → this rule: tracking SQP 6.08 → 3.56, RTI
            // 4.82 → 2.98, N = 60 RTI 5.54 → 3.58; two-section-around SQP
            // 8.89 → 4.58; three-section-tracking SQP 10.45 → 7.23, RTI
            // 8.13 → 6.88 (its p99 16 → 23; τ on every step: 5.71, p99 22,
            // SQP 8.22 with p99 52).
            let full = 1.0 / STEP_TO_BOUNDARY;
            let a_max = max_step(&self.sh, &self.ds, full).min(max_step(&self.zh, &self.dz, full));
            let alpha = if a_max < STEP_TO_BOUNDARY {
                STEP_TO_BOUNDARY * a_max
            } else {
                let tau = STEP_TO_BOUNDARY.max(1.0 - mu.max(STEP_TO_BOUNDARY_GAP));
                (tau * a_max).min(1.0)
            };
            if self.trace {
                eprintln!(
                    "bqp it {} rows {m} rd {rd:.2e} rp {rp:.2e} gap {gap:.2e} pobj {pobj:.3e} dobj {dobj:.3e} a_aff {a_aff:.3} sigma {sigma:.2e} alpha {alpha:.3}",
                    self.iterations
                );
            }
            if alpha.is_nan() || alpha <= 1e-10 {
                return BandedStatus::Failed;
            }
            if warm && alpha < WARM_MIN_STEP {
                // A warm start that stalls does not recover (its slacks and
                // multipliers are badly centred): hand back for a cold start
                // after one or two iterations, not after many.
                return BandedStatus::Failed;
            }
            for i in 0..n {
                self.x[i] += alpha * self.dx[i];
            }
            // Kept off zero, NaN kept (the next residuals fail on it).
            let floor = |v: f64| {
                if v < f64::MIN_POSITIVE {
                    f64::MIN_POSITIVE
                } else {
                    v
                }
            };
            for i in 0..m {
                self.sh[i] = floor(self.sh[i] + alpha * self.ds[i]);
                self.zh[i] = floor(self.zh[i] + alpha * self.dz[i]);
            }
        }
        BandedStatus::Failed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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
        assert_eq!(st, BandedStatus::Failed);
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
            assert_eq!(st, BandedStatus::Failed, "NaN in entry kind {entry}");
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
            .fold(0.0, f64::max);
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
                .fold(0.0, f64::max)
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
        assert_eq!(st, BandedStatus::Failed);
    }
}
