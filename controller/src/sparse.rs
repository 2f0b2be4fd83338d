//! Fixed sparsity patterns for the QP matrices.
//!
//! Clarabel's `update_P` / `update_A` keep the factorisation structure only if
//! the pattern never changes, so the pattern is decided once from every entry
//! that may ever be non-zero (explicit zeros included) and values are written
//! in place through precomputed positions.

use clarabel::algebra::CscMatrix;

/// A CSC pattern under construction: a set of (row, col) entries.
#[derive(Debug, Default)]
pub(crate) struct PatternBuilder {
    entries: Vec<(usize, usize)>,
}

impl PatternBuilder {
    pub fn add(&mut self, row: usize, col: usize) {
        self.entries.push((row, col));
    }

    /// Build an all-zero CSC matrix holding every added entry once.
    pub fn build(mut self, m: usize, n: usize) -> Pattern {
        self.entries.sort_by_key(|&(r, c)| (c, r));
        self.entries.dedup();
        let mut colptr = vec![0usize; n + 1];
        let mut rowval = Vec::with_capacity(self.entries.len());
        let mut cols = Vec::with_capacity(self.entries.len());
        for &(r, c) in &self.entries {
            assert!(r < m && c < n, "pattern entry ({r}, {c}) outside {m}x{n}");
            colptr[c + 1] += 1;
            rowval.push(r);
            cols.push(c);
        }
        for c in 0..n {
            colptr[c + 1] += colptr[c];
        }
        let nnz = rowval.len();
        Pattern {
            matrix: CscMatrix::new(m, n, colptr, rowval, vec![0.0; nnz]),
            cols,
        }
    }
}

/// A fixed pattern with its values.
#[derive(Debug, Clone)]
pub(crate) struct Pattern {
    pub matrix: CscMatrix<f64>,
    /// Column of each stored entry (the CSC column pointers inverted).
    pub cols: Vec<usize>,
}

impl Pattern {
    /// Position of entry (row, col) in `nzval`; panics if it is not in the
    /// pattern (a construction bug, never data dependent).
    pub fn pos(&self, row: usize, col: usize) -> usize {
        let (start, end) = (self.matrix.colptr[col], self.matrix.colptr[col + 1]);
        let rows = &self.matrix.rowval[start..end];
        start
            + rows
                .binary_search(&row)
                .unwrap_or_else(|_| panic!("entry ({row}, {col}) not in pattern"))
    }

    /// Position of (row, col), `None` when it is not in the pattern.
    pub fn try_pos(&self, row: usize, col: usize) -> Option<usize> {
        let (start, end) = (self.matrix.colptr[col], self.matrix.colptr[col + 1]);
        self.matrix.rowval[start..end]
            .binary_search(&row)
            .ok()
            .map(|i| start + i)
    }

    pub fn values_mut(&mut self) -> &mut [f64] {
        &mut self.matrix.nzval
    }

    /// `y = Mᵀ x` (no allocation).
    pub fn mul_transpose(&self, x: &[f64], y: &mut [f64]) {
        y.fill(0.0);
        for (k, (&r, &c)) in self.matrix.rowval.iter().zip(&self.cols).enumerate() {
            y[c] += self.matrix.nzval[k] * x[r];
        }
    }

    /// `y = M x` where M is symmetric and stored as its upper triangle.
    pub fn mul_symmetric_upper(&self, x: &[f64], y: &mut [f64]) {
        y.fill(0.0);
        for (k, (&r, &c)) in self.matrix.rowval.iter().zip(&self.cols).enumerate() {
            let v = self.matrix.nzval[k];
            y[r] += v * x[c];
            if r != c {
                y[c] += v * x[r];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pattern_products_match_dense() {
        let mut b = PatternBuilder::default();
        for &(r, c) in &[(0, 0), (0, 1), (1, 1), (2, 0), (2, 1), (0, 1)] {
            b.add(r, c);
        }
        let mut p = b.build(3, 2);
        assert_eq!(p.matrix.nzval.len(), 5);
        let dense = [[1.0, 2.0], [0.0, 3.0], [4.0, 5.0]];
        for (r, row) in dense.iter().enumerate() {
            for (c, &v) in row.iter().enumerate() {
                if v != 0.0 {
                    let k = p.pos(r, c);
                    p.values_mut()[k] = v;
                }
            }
        }
        let z = [1.0, 1.0, 1.0];
        let mut w = [0.0; 2];
        p.mul_transpose(&z, &mut w);
        assert_eq!(w, [5.0, 10.0]);
    }
}
