//! A by rows, and the rows a solve holds: a row no plan within the input
//! bounds can make active costs iterations' work and nothing else, so the
//! caller may leave it out (it then reports multiplier 0 and its slack at
//! the solution).

use crate::sparse::Pattern;

/// Some rows of A by rows: for row r, `pos[ptr[r]..ptr[r+1]]` are
/// positions in A's values and `col[..]` their columns (ascending).
#[derive(Clone)]
pub(super) struct RowIndex {
    pub ptr: Vec<usize>,
    pub pos: Vec<usize>,
    pub col: Vec<usize>,
}

impl RowIndex {
    /// Every row of A's pattern: a counting sort of the CSC entries by row.
    pub fn of(a: &Pattern) -> Self {
        let m = a.matrix.m;
        let mut ptr = vec![0usize; m + 1];
        for &r in &a.matrix.rowval {
            ptr[r + 1] += 1;
        }
        for r in 0..m {
            ptr[r + 1] += ptr[r];
        }
        let nnz = a.matrix.rowval.len();
        let mut pos = vec![0usize; nnz];
        let mut col = vec![0usize; nnz];
        let mut fill = ptr.clone();
        // CSC is column-major, so each row's entries arrive by ascending column.
        for (k, (&r, &c)) in a.matrix.rowval.iter().zip(&a.cols).enumerate() {
            pos[fill[r]] = k;
            col[fill[r]] = c;
            fill[r] += 1;
        }
        Self { ptr, pos, col }
    }

    /// The widest column span of a row (its contribution to the normal
    /// matrix's bandwidth).
    pub fn widest_span(&self) -> usize {
        let mut w = 0;
        for r in 0..self.ptr.len() - 1 {
            let cols = &self.col[self.ptr[r]..self.ptr[r + 1]];
            if let (Some(&lo), Some(&hi)) = (cols.first(), cols.last()) {
                w = w.max(hi - lo);
            }
        }
        w
    }

    /// `y = A x`, A's values `av` in this index's order.
    pub fn mul(&self, av: &[f64], x: &[f64], y: &mut [f64]) {
        for (r, yr) in y.iter_mut().enumerate() {
            let mut acc = 0.0;
            for k in self.ptr[r]..self.ptr[r + 1] {
                acc += av[k] * x[self.col[k]];
            }
            *yr = acc;
        }
    }

    /// `y = Aᵀ v`, A's values `av` in this index's order.
    pub fn mul_transpose(&self, av: &[f64], v: &[f64], y: &mut [f64]) {
        y.fill(0.0);
        for (r, &vr) in v.iter().enumerate() {
            if vr == 0.0 {
                continue;
            }
            for k in self.ptr[r]..self.ptr[r + 1] {
                y[self.col[k]] += av[k] * vr;
            }
        }
    }
}

/// Every row of A and the ones the solves hold. No allocation after
/// construction (every buffer has room for all rows).
pub(super) struct HeldRows {
    /// All of A by rows.
    all: RowIndex,
    /// The rows held, ascending (the solve's row i is `rows[i]`).
    pub rows: Vec<usize>,
    /// Whether each row of A is held.
    pub held: Vec<bool>,
    /// The held rows by rows, positions into A's values.
    pub a: RowIndex,
}

impl HeldRows {
    /// Every row of A, all held.
    pub fn all(index: RowIndex) -> Self {
        let m = index.ptr.len() - 1;
        Self {
            a: index.clone(),
            all: index,
            rows: (0..m).collect(),
            held: vec![true; m],
        }
    }

    /// Rows held.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether every row of A is held.
    pub fn holds_all(&self) -> bool {
        self.rows.len() == self.held.len()
    }

    /// Hold the rows with `keep[r]`; false when that is already so.
    pub fn select(&mut self, keep: &[bool]) -> bool {
        if keep == &self.held[..] {
            return false;
        }
        self.held.copy_from_slice(keep);
        self.rows.clear();
        self.rows.extend((0..keep.len()).filter(|&r| keep[r]));
        self.a.ptr.clear();
        self.a.pos.clear();
        self.a.col.clear();
        self.a.ptr.push(0);
        for &r in &self.rows {
            let span = self.all.ptr[r]..self.all.ptr[r + 1];
            self.a.pos.extend_from_slice(&self.all.pos[span.clone()]);
            self.a.col.extend_from_slice(&self.all.col[span]);
            self.a.ptr.push(self.a.pos.len());
        }
        true
    }

    /// `a_r · x` of row r of A (held or not), A's values `av` in CSC order.
    pub fn row_dot(&self, r: usize, av: &[f64], x: &[f64]) -> f64 {
        let span = self.all.ptr[r]..self.all.ptr[r + 1];
        self.all.pos[span.clone()]
            .iter()
            .zip(&self.all.col[span])
            .map(|(&k, &c)| av[k] * x[c])
            .sum()
    }
}

impl super::BandedQp {
    /// Hold only the rows with `keep[r]` in the next solves (all rows at
    /// first; see the module doc). No allocation.
    pub fn set_rows(&mut self, keep: &[bool]) {
        if !self.rows.select(keep) {
            return;
        }
        let nnz = self.rows.a.pos.len();
        self.work.resize_rows(self.rows.len(), nnz);
        self.point.resize_rows(self.rows.len());
        self.dir.resize_rows(self.rows.len());
    }

    /// Which rows of A the solves hold.
    pub fn held_rows(&self) -> &[bool] {
        &self.rows.held
    }

    /// Slacks and multipliers of every row from the held rows' (rows
    /// not held: multiplier 0, slack `b − a·x`).
    pub(super) fn scatter_rows(&mut self, av: &[f64], b: &[f64]) {
        let (sh, zh) = (&self.point.s, &self.point.z);
        if self.rows.holds_all() {
            self.s.copy_from_slice(sh);
            self.z.copy_from_slice(zh);
            return;
        }
        for r in 0..self.rows.held.len() {
            if !self.rows.held[r] {
                self.s[r] = b[r] - self.rows.row_dot(r, av, &self.x);
                self.z[r] = 0.0;
            }
        }
        for (i, &r) in self.rows.rows.iter().enumerate() {
            self.s[r] = sh[i];
            self.z[r] = zh[i];
        }
    }
}
