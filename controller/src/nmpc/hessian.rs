//! Making the exact-Hessian P positive definite before Clarabel sees it.
//!
//! The exact Lagrangian Hessian is indefinite away from a strict local
//! minimum (out-of-reach references, active obstacles).
//! [`QpObjective::regularise_p`] keeps it unchanged when it is positive
//! definite, and otherwise adds the least diagonal shift `σ·I` from a
//! geometric ladder that a dense Cholesky accepts; only if no shift on the
//! ladder works is P rebuilt from per-stage PSD-projected blocks.

use nalgebra::{Matrix3, SymmetricEigen};

use super::qp::QpObjective;

impl QpObjective {
    /// Make P positive definite with the least diagonal shift that a dense
    /// Cholesky accepts: none when P is already PD (as it is near a strict
    /// local minimum), else `σ = 1e-8·max|P_ii|·4^i` for the first
    /// i = 0..15 that works — Newton steps where possible, descent
    /// directions elsewhere. If even the largest shift fails, P is rebuilt
    /// unshifted as the input part plus the PSD projection of each stage
    /// block (exact model: P has only diagonal stage blocks).
    pub fn regularise_p(&mut self, nh: usize, trace: bool) {
        let scale = self
            .diag_pos
            .iter()
            .map(|&k| self.p.matrix.nzval[k].abs())
            .fold(0.0f64, f64::max)
            .max(1e-12);
        let mut shift = 0.0;
        for attempt in 0..16 {
            if self.is_positive_definite() {
                if trace {
                    eprintln!("   shift {shift:.3e} scale {scale:.3e}");
                }
                return;
            }
            let next = if attempt == 0 {
                1e-8 * scale
            } else {
                shift * 4.0
            };
            for &k in &self.diag_pos {
                self.p.matrix.nzval[k] += next - shift;
            }
            shift = next;
        }
        if self.is_positive_definite() {
            return;
        }
        // Last resort: rebuild P from PSD-projected stage blocks.
        self.p
            .values_mut()
            .copy_from_slice(&self.p_input.matrix.nzval);
        for k in 1..=nh {
            let idx = (k - 1) * nh + (k - 1);
            let blk = project_psd(&self.blocks[idx]);
            let posv = self.block_pos[idx];
            for i in 0..3 {
                for j in i..3 {
                    self.p.matrix.nzval[posv[3 * i + j]] += blk[(i, j)];
                }
            }
        }
    }

    /// Dense in-place Cholesky of P (upper CSC) in the preallocated buffer.
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(d > 0.0)` rejects NaN, on purpose
    fn is_positive_definite(&mut self) -> bool {
        let n = self.diag_pos.len();
        let l = &mut self.dense;
        l.fill(0.0);
        for (k, (&r, &c)) in self.p.matrix.rowval.iter().zip(&self.p.cols).enumerate() {
            l[c * n + r] = self.p.matrix.nzval[k]; // lower: (row c, col r)
        }
        for j in 0..n {
            let mut d = l[j * n + j];
            for k in 0..j {
                d -= l[j * n + k] * l[j * n + k];
            }
            if !(d > 0.0) || !d.is_finite() {
                return false;
            }
            let d = d.sqrt();
            l[j * n + j] = d;
            for i in j + 1..n {
                let mut v = l[i * n + j];
                for k in 0..j {
                    v -= l[i * n + k] * l[j * n + k];
                }
                l[i * n + j] = v / d;
            }
        }
        true
    }
}

/// Nearest PSD matrix (eigenvalues clipped at 0) of a symmetric 3×3 block.
fn project_psd(m: &Matrix3<f64>) -> Matrix3<f64> {
    let sym = 0.5 * (m + m.transpose());
    let eig = SymmetricEigen::new(sym);
    if eig.eigenvalues.iter().all(|&l| l >= 0.0) {
        return sym;
    }
    let clipped = eig.eigenvalues.map(|l| l.max(0.0));
    eig.eigenvectors * Matrix3::from_diagonal(&clipped) * eig.eigenvectors.transpose()
}
