//! The band Cholesky factor of the normal matrix `P + Aᵀ diag(w) A + δI`.

use super::rows::RowIndex;
use crate::sparse::Pattern;

/// Row-oriented storage of the lower band: L(i, j), i − w ≤ j ≤ i, at
/// `l[i·(w+1) + j + w − i]`, so every inner product of the factorisation
/// and of the forward solve runs over two contiguous row segments.
pub(super) struct Band {
    n: usize,
    /// Half-bandwidth.
    pub w: usize,
    l: Vec<f64>,
    /// 1 / the factor's diagonal.
    dinv: Vec<f64>,
}

impl Band {
    pub fn new(n: usize, w: usize) -> Self {
        Self {
            n,
            w,
            l: vec![0.0; n * (w + 1)],
            dinv: vec![0.0; n],
        }
    }

    /// Index of entry (i, j), j ≤ i ≤ j + w.
    fn at(&self, i: usize, j: usize) -> usize {
        i * (self.w + 1) + j + self.w - i
    }

    /// Write `P + Aᵀ diag(wdiag) A + δI` (P upper triangle, A's held rows
    /// `a` with values `av` in that order) and factor it in place (LLᵀ).
    /// False when a pivot is not positive (P not positive definite).
    pub fn factor(
        &mut self,
        p: &Pattern,
        a: &RowIndex,
        av: &[f64],
        wdiag: &[f64],
        delta: f64,
    ) -> bool {
        self.assemble(p, a, av, wdiag, delta);
        self.cholesky()
    }

    fn assemble(&mut self, p: &Pattern, a: &RowIndex, av: &[f64], wdiag: &[f64], delta: f64) {
        self.l.fill(0.0);
        for ((&r, &c), &v) in p.matrix.rowval.iter().zip(&p.cols).zip(&p.matrix.nzval) {
            let (i, j) = if r >= c { (r, c) } else { (c, r) };
            let k = self.at(i, j);
            self.l[k] += v;
        }
        for (r, &wr) in wdiag.iter().enumerate() {
            let (lo, hi) = (a.ptr[r], a.ptr[r + 1]);
            for k1 in lo..hi {
                let j = a.col[k1];
                let vj = wr * av[k1];
                // Columns ascend within a row: k2 ≥ k1 is the lower entry.
                for k2 in k1..hi {
                    let k = self.at(a.col[k2], j);
                    self.l[k] += vj * av[k2];
                }
            }
        }
        for i in 0..self.n {
            let k = self.at(i, i);
            self.l[k] += delta;
        }
    }

    fn cholesky(&mut self) -> bool {
        let (n, w) = (self.n, self.w);
        let ld = w + 1;
        let band = &mut self.l;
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
    pub fn solve(&self, r: &mut [f64]) {
        let (n, w) = (self.n, self.w);
        let ld = w + 1;
        let band = &self.l;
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
}
