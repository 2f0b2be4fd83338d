//! Making the exact-Hessian P positive definite before a QP solver sees it.
//!
//! The exact Lagrangian Hessian is indefinite away from a strict local
//! minimum: active obstacle and body rows with large multipliers carry
//! negative curvature along their normals, and out-of-reach references
//! carry it in the residual-weighted fk curvature.
//! [`QpObjective::regularise_p`] modifies P only as far as needed, in
//! this order, each step tested by a banded Cholesky of P (P is banded:
//! stage blocks plus the Δu coupling of stages two apart, so the test is
//! `O(n·w²)` with half-bandwidth `w`, not the `O(n³)` of a dense one):
//!
//! 1. P as it is (near a strict local minimum: Newton steps).
//! 2. The exact P plus `ρ·Σ ââᵀ` over the active rows (multiplier above
//!    [`ACTIVE_Z`] relative; `â` the row's unit gradient) for the least ρ
//!    of a geometric ladder. `c` stays `∇f(x̄) − P x̄`, so the added term
//!    is the proximal `½ρ(âᵀ(x − x̄))²`: the QP's fixed point `x = x̄` is
//!    the NLP's KKT point unchanged, and where a row is active at x̄ and
//!    stays active its term is zero on the linearised boundary — the
//!    primal step is the Newton step on the active manifold (only the
//!    row's multiplier moves, by `ρ aᵀd/‖a‖²`; `QpShape::correct_augmented_z`
//!    takes that back out, else the next Hessian and the KKT residual see
//!    multipliers off by `O(ρ‖d‖)`, and the steps alternate between 2 and
//!    3). This is the case where the
//!    negative curvature lies along the active rows' normals (obstacles,
//!    the tip's and the angles' bounds, the input bounds).
//! 3. Each NQ×NQ stage block with its negative eigenvalues clipped to 0
//!    (the constant Δu part `2DᵀRD` is positive definite when every R
//!    entry is > 0, so P is then too): curvature elsewhere (an
//!    out-of-reach reference) is left out only where it is negative.
//! 4. A diagonal shift ladder on top, should R have zero entries.

use nalgebra::{SMatrix, SymmetricEigen};

use super::constraints::Constraints;
use super::prediction::Block;
use super::qp::QpObjective;
use crate::num::{inf_norm, nan_max};

/// Multiplier above which a row counts as active for step 2 (relative to
/// `1 + max z`).
const ACTIVE_Z: f64 = 1e-8;

/// Rungs of step 2's ρ ladder, `1e-4·4^k` times P's largest diagonal
/// entry. Sixteen reach `1.1e5×`: when every input bound of a plan is
/// active (a helix the robot cannot follow), the active rows are a chain
/// of stage differences whose unit normals are nearly dependent
/// (σ_min ≈ 0.055 at N = 20), and P + ρÂᵀÂ is positive definite only from
/// ρ ≈ 10³×; a shorter ladder leaves those steps to step 3's clipping,
/// which converges linearly.
const AUG_RUNGS: usize = 16;

/// Which step of [`QpObjective::regularise_p`] made P positive definite.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Regularised {
    /// Step 1: P as it is.
    AsIs,
    /// Step 2: the proximal term along the active rows.
    Augmented,
    /// Step 3: the stage blocks' negative eigenvalues clipped.
    Clipped,
    /// Step 4: clipped plus a diagonal shift.
    Shifted,
    /// None did: P is left shifted, and the QP solvers find out.
    NotPositiveDefinite,
}

/// Whether a row with multiplier `z` (largest `zmax`) is augmented.
fn is_active(z: f64, zmax: f64) -> bool {
    z > ACTIVE_Z * (1.0 + zmax)
}

impl<const NQ: usize> QpObjective<NQ> {
    /// Make P positive definite (steps 1–4 of the module doc). Returns the
    /// step that succeeded, for traces and tests.
    /// `z` are the multipliers P was built with; A's rows must be at the
    /// linearisation point. The ρ of step 2 is left in `aug_rho`.
    pub fn regularise_p(
        &mut self,
        nh: usize,
        con: &Constraints<NQ>,
        z: &[f64],
        trace: bool,
    ) -> Regularised {
        self.aug_rho = 0.0;
        self.aug_rows.clear();
        if self.banded_cholesky() {
            return Regularised::AsIs;
        }
        let scale = self
            .diag_pos
            .iter()
            .map(|&k| self.p.matrix.nzval[k].abs())
            .fold(0.0f64, nan_max)
            .max(1e-12);
        // Step 2: augmentation along the active rows' normals.
        self.p_exact.copy_from_slice(&self.p.matrix.nzval);
        self.aug.fill(0.0);
        let zmax = inf_norm(z);
        let mut any = false;
        for (r, &zr) in z.iter().enumerate() {
            if !is_active(zr, zmax) {
                continue;
            }
            if self.add_row_outer(con, r) {
                self.aug_rows.push(r);
                any = true;
            }
        }
        if any {
            let mut rho = 1e-4 * scale;
            for _ in 0..AUG_RUNGS {
                for ((p, &e), &a) in self
                    .p
                    .matrix
                    .nzval
                    .iter_mut()
                    .zip(&self.p_exact)
                    .zip(&self.aug)
                {
                    *p = e + rho * a;
                }
                if self.banded_cholesky() {
                    if trace {
                        eprintln!("   augment rho {rho:.3e} scale {scale:.3e}");
                    }
                    self.aug_rho = rho;
                    return Regularised::Augmented;
                }
                rho *= 4.0;
            }
        }
        if trace && any {
            let na = z.iter().filter(|&&v| is_active(v, zmax)).count();
            eprintln!(
                "   augment failed: {na} of {} rows active, {} augmented",
                z.len(),
                self.aug_rows.len()
            );
        }
        // Step 3: per-stage eigenvalue clipping.
        self.aug_rows.clear();
        self.p
            .values_mut()
            .copy_from_slice(&self.p_input.matrix.nzval);
        for k in 1..=nh {
            let idx = (k - 1) * nh + (k - 1);
            let blk = project_psd(&self.blocks[idx]);
            let posv = &self.block_pos[idx * NQ * NQ..(idx + 1) * NQ * NQ];
            for i in 0..NQ {
                for j in i..NQ {
                    self.p.matrix.nzval[posv[NQ * i + j]] += blk[(i, j)];
                }
            }
        }
        if self.banded_cholesky() {
            if trace {
                eprintln!("   clipped stage blocks");
            }
            return Regularised::Clipped;
        }
        // Step 4: diagonal shift ladder.
        let mut shift = 0.0;
        for attempt in 0..16 {
            let next = if attempt == 0 {
                1e-8 * scale
            } else {
                shift * 4.0
            };
            for &k in &self.diag_pos {
                self.p.matrix.nzval[k] += next - shift;
            }
            shift = next;
            if self.banded_cholesky() {
                if trace {
                    eprintln!("   clipped + shift {shift:.3e}");
                }
                return Regularised::Shifted;
            }
        }
        Regularised::NotPositiveDefinite
    }

    /// Add `â âᵀ` of row r (unit gradient) into `aug`; false when the row
    /// has no gradient or an entry falls outside P's pattern.
    fn add_row_outer(&mut self, con: &Constraints<NQ>, r: usize) -> bool {
        let Some(entries) = con.row_entries(r) else {
            return false;
        };
        let norm2: f64 = entries.clone().map(|(_, v)| v * v).sum();
        if norm2.is_nan() || norm2 <= 0.0 {
            return false;
        }
        for (i, _) in entries.clone() {
            for (j, _) in entries.clone() {
                if i <= j && self.p.try_pos(i, j).is_none() {
                    return false;
                }
            }
        }
        for (i, vi) in entries.clone() {
            for (j, vj) in entries.clone() {
                if i > j {
                    continue;
                }
                let pos = self.p.try_pos(i, j).expect("checked");
                self.aug[pos] += vi * vj / norm2;
            }
        }
        true
    }

    /// Banded Cholesky of P (upper CSC, half-bandwidth `band_w`) in the
    /// preallocated band buffer: whether P is positive definite. The same
    /// arithmetic as a dense Cholesky (no fill outside the band).
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(d > 0.0)` rejects NaN, on purpose
    fn banded_cholesky(&mut self) -> bool {
        let n = self.diag_pos.len();
        let w = self.band_w;
        let ld = w + 1;
        let l = &mut self.band;
        l.fill(0.0);
        // Lower entry (i, j), j ≤ i ≤ j + w, at l[i·ld + (i − j)].
        for (k, (&r, &c)) in self.p.matrix.rowval.iter().zip(&self.p.cols).enumerate() {
            l[c * ld + (c - r)] = self.p.matrix.nzval[k];
        }
        for i in 0..n {
            let j0 = i.saturating_sub(w);
            for j in j0..=i {
                let mut v = l[i * ld + (i - j)];
                let k0 = j0.max(j.saturating_sub(w));
                for k in k0..j {
                    v -= l[i * ld + (i - k)] * l[j * ld + (j - k)];
                }
                if i == j {
                    if !(v > 0.0) || !v.is_finite() {
                        return false;
                    }
                    l[i * ld] = v.sqrt();
                } else {
                    l[i * ld + (i - j)] = v / l[j * ld];
                }
            }
        }
        true
    }
}

/// Nearest PSD matrix (eigenvalues clipped at 0) of a symmetric NQ×NQ
/// block. The eigen-decomposition needs a concrete dimension: the block
/// is copied into one of the supported sizes (NQ = 3 runs on its own
/// type, unchanged) and back.
fn project_psd<const NQ: usize>(m: &Block<NQ>) -> Block<NQ> {
    macro_rules! fixed {
        ($name:ident, $d:literal) => {
            fn $name(m: &SMatrix<f64, $d, $d>) -> SMatrix<f64, $d, $d> {
                let sym = 0.5 * (m + m.transpose());
                let eig = SymmetricEigen::new(sym);
                if eig.eigenvalues.iter().all(|&l| l >= 0.0) {
                    return sym;
                }
                let clipped = eig.eigenvalues.map(|l| l.max(0.0));
                eig.eigenvectors
                    * SMatrix::<f64, $d, $d>::from_diagonal(&clipped)
                    * eig.eigenvectors.transpose()
            }
        };
    }
    fixed!(fixed3, 3);
    fixed!(fixed5, 5);
    fixed!(fixed7, 7);
    fixed!(fixed9, 9);
    fn via<const D: usize, const NQ: usize>(
        m: &Block<NQ>,
        f: fn(&SMatrix<f64, D, D>) -> SMatrix<f64, D, D>,
    ) -> Block<NQ> {
        let r = f(&SMatrix::from_fn(|i, j| m[(i, j)]));
        Block::<NQ>::from_fn(|i, j| r[(i, j)])
    }
    match NQ {
        3 => via::<3, NQ>(m, fixed3),
        5 => via::<5, NQ>(m, fixed5),
        7 => via::<7, NQ>(m, fixed7),
        9 => via::<9, NQ>(m, fixed9),
        _ => unreachable!("configuration dimensions are 2n + 1, n = 1..=4"),
    }
}
