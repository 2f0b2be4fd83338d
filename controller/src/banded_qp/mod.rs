//! A primal-dual interior-point QP solver for the NMPC's banded QPs.
//!
//! `min ½xᵀPx + cᵀx  s.t.  A x + s = b, s ≥ 0` (Clarabel's form with one
//! non-negative cone, same multipliers z ≥ 0: `Px + c + Aᵀz = 0`).
//!
//! Why a second solver next to Clarabel: the NMPC's decision vector is the
//! stage-ordered plan, P is block-tridiagonal and every row of A touches one
//! stage or two neighbouring ones, so the normal matrix `P + AᵀWA` of an
//! interior-point step is banded (its half-bandwidth is read off P's and
//! A's patterns in [`BandedQp::new`]). Its Cholesky costs `O(n·w²)` —
//! linear in the horizon, as a Riccati recursion — where a general sparse
//! LDLᵀ of the full KKT system costs several times more per iteration. The
//! method is Mehrotra's predictor-corrector on the normal equations; any
//! pattern is solved correctly (a wide one is only slower).
//!
//! It has no infeasibility certificate: a QP it cannot solve within its
//! iterations returns [`BandedStatus::Failed`] and the caller hands the
//! same data to Clarabel, which has one (homogeneous embedding).
//!
//! Everything is sized in [`BandedQp::new`]; a solve allocates nothing.
//!
//! `band`: the normal matrix's band Cholesky. `rows`: A by rows and the
//! rows a solve holds. `warm`: warm starts. `ipm`: the interior-point
//! iteration.

// The kernels walk several vectors of one length in lockstep by index
// (residuals, slacks, multipliers, directions): clearer than zips of four.
#![allow(clippy::needless_range_loop)]

mod band;
mod ipm;
mod rows;
#[cfg(test)]
mod tests;
mod warm;

use clarabel::algebra::CscMatrix;
use sprout_common::sections::MAX_DOF;

use crate::sparse::Pattern;
use band::Band;
use rows::{HeldRows, RowIndex};
use warm::WarmStart;

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum BandedStatus {
    /// Residuals and gap within the tolerance.
    Solved,
    /// Residuals within 10⁴× of their tolerances, the gap within 10×,
    /// where the normal equations' conditioning stops progress (see
    /// `ipm::stop_test`).
    AlmostSolved,
    /// Unsolved; the caller starts cold or hands the QP to Clarabel.
    Failed(FailReason),
    /// The deadline passed (checked once per iteration).
    TimedOut,
    /// Stopped past [`BandedQp::cap`]'s iterations, unsolved, at an
    /// iterate that keeps the cap's rows (`ipm`'s `CAPPED_FEASIBILITY`).
    Capped,
}

/// A solve past `after` iterations returns [`BandedStatus::Capped`] at
/// the first iterate that keeps every held row touching only the first
/// `columns` variables (`A x ≤ b` there; the other rows may still be
/// violated) and whose last iteration moved each of those variables by at
/// most its `settle` (they have stopped moving; the rest may not have;
/// variables past `settle`'s length need not).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct IterationCap {
    pub after: u32,
    pub columns: usize,
    pub settle: [f64; MAX_DOF],
}

impl IterationCap {
    /// Never stop unsolved.
    pub const NONE: Self = Self {
        after: u32::MAX,
        columns: 0,
        settle: [f64::INFINITY; MAX_DOF],
    };

    /// Whether a solve may stop unsolved at all.
    pub fn applies(&self) -> bool {
        self.after < u32::MAX
    }
}

/// Why a solve failed (for traces: every reason is handled alike).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum FailReason {
    /// A pivot of the normal matrix was not positive (P not positive
    /// definite, or the data not finite).
    NotPositiveDefinite,
    /// A residual, the gap or the solution was not finite.
    NotFinite,
    /// The step to the boundary was nil or NaN.
    NoStep,
    /// A warm start took a step too short to recover ([`warm`]'s
    /// `WARM_MIN_STEP`).
    WarmStartStalled,
    /// Out of iterations.
    IterationLimit,
}

/// Slacks and multipliers of the held rows during a solve.
struct Interior {
    s: Vec<f64>,
    z: Vec<f64>,
}

impl Interior {
    fn new(m: usize) -> Self {
        Self {
            s: vec![0.0; m],
            z: vec![0.0; m],
        }
    }

    fn resize_rows(&mut self, m: usize) {
        self.s.resize(m, 0.0);
        self.z.resize(m, 0.0);
    }
}

/// A Newton direction and the predictor's, whose product the corrector
/// uses.
struct Directions {
    dx: Vec<f64>,
    ds: Vec<f64>,
    dz: Vec<f64>,
    ds_aff: Vec<f64>,
    dz_aff: Vec<f64>,
}

impl Directions {
    fn new(n: usize, m: usize) -> Self {
        Self {
            dx: vec![0.0; n],
            ds: vec![0.0; m],
            dz: vec![0.0; m],
            ds_aff: vec![0.0; m],
            dz_aff: vec![0.0; m],
        }
    }

    fn resize_rows(&mut self, m: usize) {
        for v in [
            &mut self.ds,
            &mut self.dz,
            &mut self.ds_aff,
            &mut self.dz_aff,
        ] {
            v.resize(m, 0.0);
        }
    }
}

/// Residuals, scalings, the step form's data and scratch of one solve.
struct Workspace {
    /// Dual residual `Px + c + Aᵀz`, primal `Ax + s − b`, and the
    /// complementarity target of the direction being computed.
    r_d: Vec<f64>,
    r_p: Vec<f64>,
    r_c: Vec<f64>,
    /// W = z / s and 1 / s.
    wdiag: Vec<f64>,
    inv_s: Vec<f64>,
    tmp_m: Vec<f64>,
    tmp_n: Vec<f64>,
    /// A's values in the held rows' order.
    avr: Vec<f64>,
    /// Right-hand side and residual of the normal equations.
    rhs: Vec<f64>,
    res: Vec<f64>,
    /// c and b of the step form.
    c_s: Vec<f64>,
    b_s: Vec<f64>,
}

impl Workspace {
    fn new(n: usize, m: usize, nnz: usize) -> Self {
        Self {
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
        }
    }

    fn resize_rows(&mut self, m: usize, nnz: usize) {
        self.avr.resize(nnz, 0.0);
        for v in [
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
}

/// Workspace of one QP shape (P's and A's patterns fixed).
pub(crate) struct BandedQp {
    n: usize,
    rows: HeldRows,
    band: Band,
    /// The solution (x, not the step), written by a solve.
    pub x: Vec<f64>,
    /// Slacks and multipliers of every row of A (a row not held: its
    /// slack at x, multiplier 0), written at the end of a solve.
    pub s: Vec<f64>,
    pub z: Vec<f64>,
    point: Interior,
    dir: Directions,
    work: Workspace,
    warm: WarmStart,
    /// Iterations of the last solve.
    pub iterations: u32,
    /// When a solve may stop unsolved (set per solve by the caller).
    pub cap: IterationCap,
    /// The last iteration moved each of the cap's variables by at most
    /// its `settle`.
    settled: bool,
    /// Print every iteration to stderr (env `SPROUT_TRACE_QP`, read once).
    trace: bool,
}

impl BandedQp {
    /// Workspace for P (upper triangle, n × n) and A (m × n) of fixed
    /// patterns.
    pub fn new(p: &CscMatrix<f64>, a: &Pattern) -> Self {
        let n = p.n;
        let m = a.matrix.m;
        let index = RowIndex::of(a);
        let mut w = index.widest_span();
        for c in 0..n {
            for &r in &p.rowval[p.colptr[c]..p.colptr[c + 1]] {
                w = w.max(c.abs_diff(r));
            }
        }
        let w = w.min(n.saturating_sub(1));
        let nnz = a.matrix.rowval.len();
        let trace = std::env::var_os("SPROUT_TRACE_QP").is_some();
        if trace {
            eprintln!("banded QP: n {n}, m {m}, half-bandwidth {w}, nnz(A) {nnz}");
        }
        Self {
            n,
            rows: HeldRows::all(index),
            band: Band::new(n, w),
            x: vec![0.0; n],
            s: vec![0.0; m],
            z: vec![0.0; m],
            point: Interior::new(m),
            dir: Directions::new(n, m),
            work: Workspace::new(n, m, nnz),
            warm: WarmStart::new(n, m),
            iterations: 0,
            cap: IterationCap::NONE,
            settled: false,
            trace,
        }
    }

    /// Half-bandwidth of the normal matrix.
    #[cfg(test)]
    pub fn bandwidth(&self) -> usize {
        self.band.w
    }
}
