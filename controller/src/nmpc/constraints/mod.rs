//! The inequality rows `g(x) ≤ 0` of the OCP: which rows a QP holds, their
//! values and `b` of their linearisation; `derivatives` writes their rows
//! of `A` and their multiplier terms in the Lagrangian Hessian.

use nalgebra::Vector3;
use sprout_common::Obstacle;
use sprout_common::sections;

use super::NmpcConfig;
pub(super) use super::distance::{body_distance_gradient, body_distance_hessian};
use super::lag::InputMap;
use super::prediction::{Q, q_at};
use super::reach::RowGroups;
pub(super) use super::rows::{Row, axis_kind, build_rows};
use super::swept;
use crate::sparse::{Pattern, PatternBuilder};

mod derivatives;

/// The gradient entries (column, value) of one row of A
/// ([`Constraints::row_entries`]).
#[derive(Clone)]
pub(super) enum RowEntries<'a> {
    /// A linear row's one or two entries.
    Short {
        entries: [(usize, f64); 2],
        len: usize,
        next: usize,
    },
    /// A row whose entries A holds (at `pos`).
    Stored {
        pos: std::slice::Iter<'a, usize>,
        a: &'a Pattern,
    },
}

impl Iterator for RowEntries<'_> {
    type Item = (usize, f64);

    fn next(&mut self) -> Option<(usize, f64)> {
        match self {
            RowEntries::Short { entries, len, next } => (*next < *len).then(|| {
                *next += 1;
                entries[*next - 1]
            }),
            RowEntries::Stored { pos, a } => pos.next().map(|&p| (a.cols[p], a.matrix.nzval[p])),
        }
    }
}

/// The rows of one QP shape with the fixed pattern of their gradients `A`
/// (linear rows' values set once, nonlinear rows' rewritten per iterate).
pub(super) struct Constraints<const NQ: usize> {
    pub rows: Vec<Row>,
    pub a: Pattern,
    /// A positions of nonlinear rows: for row r, `row_pos[row_start[r]..]`
    /// holds positions for columns of q_m, m in deps(k), NQ per m.
    row_start: Vec<usize>,
    row_pos: Vec<usize>,
    /// Input rows come first, `input_rows_per_stage` per stage; then
    /// `stage_rows` rows per stage k = 1..N (for shifting multipliers);
    /// then the swept rows, if any.
    pub input_rows_per_stage: usize,
    pub stage_rows: usize,
    /// `(a, b)`: `a + b·s_k` is added to stage k's obstacle rows' radius
    /// (`swept::rest_margin` with swept rows, else 0).
    rest_margin: (f64, f64),
    /// The interior points' rows are on: every obstacle row's radius grows
    /// by the step's between-points margin (`swept::between_margin`).
    between: bool,
    /// The commands as functions of the plan: an input row of a lagging
    /// input bounds `Ts·u_k` over every stage up to k + 1.
    map: InputMap<NQ>,
}

impl<const NQ: usize> Constraints<NQ> {
    /// The rows of the groups in `mask` and `A`, with the constant part of
    /// `b` (linear rows for q̂ = 0; nonlinear rows 0).
    pub fn new(cfg: &NmpcConfig, mask: RowGroups, n_slots: usize) -> (Self, Vec<f64>) {
        let nh = cfg.horizon;
        let n = NQ * nh;
        let rows = build_rows(cfg, mask, n_slots);
        let m = rows.len();
        let n_input = rows
            .iter()
            .filter(|r| matches!(r, Row::Input { .. }))
            .count();
        let n_swept = rows
            .iter()
            .filter(|r| matches!(r, Row::Swept { .. } | Row::Between { .. }))
            .count();
        let between = rows.iter().any(|r| matches!(r, Row::Between { .. }));
        let input_rows_per_stage = n_input / nh;
        let stage_rows = (m - n_input - n_swept) / nh;
        let rest_margin = if rows.iter().any(|r| matches!(r, Row::Swept { .. })) {
            swept::rest_margin(&cfg.layout)
        } else {
            (0.0, 0.0)
        };

        let deps = |k: usize| super::prediction::stage_deps(cfg.model, k);
        let map = InputMap::<NQ>::for_config(cfg);

        let mut ab = PatternBuilder::default();
        for (r, row) in rows.iter().enumerate() {
            match *row {
                Row::Input { k, axis, .. } if map.lags(axis) => {
                    for m in map.stages(k, axis) {
                        ab.add(r, NQ * (m - 1) + axis);
                    }
                }
                Row::Input { k, axis, .. } => {
                    ab.add(r, NQ * k + axis); // q_{k+1}
                    if k >= 1 {
                        ab.add(r, NQ * (k - 1) + axis); // q_k
                    }
                }
                Row::State { k, axis, .. } => ab.add(r, NQ * (k - 1) + axis),
                Row::Body { k, .. } => {
                    for col in 0..NQ {
                        ab.add(r, NQ * (k - 1) + col);
                    }
                }
                Row::Between { .. } => {
                    for col in 0..NQ {
                        ab.add(r, col);
                    }
                }
                Row::Swept { k, .. } => {
                    for mstage in swept::stages(k) {
                        for col in 0..NQ {
                            ab.add(r, NQ * (mstage - 1) + col);
                        }
                    }
                }
                Row::Tip { k, .. } | Row::Obstacle { k, .. } => {
                    for mstage in deps(k) {
                        for col in 0..NQ {
                            ab.add(r, NQ * (mstage - 1) + col);
                        }
                    }
                }
            }
        }
        let mut a = ab.build(m, n);
        let mut row_start = vec![0usize; m + 1];
        let mut row_pos = Vec::new();
        let mut b = vec![0.0; m];
        for (r, row) in rows.iter().enumerate() {
            row_start[r] = row_pos.len();
            match *row {
                Row::Input {
                    k,
                    axis,
                    sign,
                    bound,
                } if map.lags(axis) => {
                    for m in map.stages(k, axis) {
                        let pos = a.pos(r, NQ * (m - 1) + axis);
                        a.values_mut()[pos] = sign * cfg.ts * map.coef(k, m, axis);
                        row_pos.push(pos);
                    }
                    b[r] = sign * bound * cfg.ts;
                }
                Row::Input {
                    k,
                    axis,
                    sign,
                    bound,
                } => {
                    let pos = a.pos(r, NQ * k + axis);
                    a.values_mut()[pos] = sign;
                    if k >= 1 {
                        let pos = a.pos(r, NQ * (k - 1) + axis);
                        a.values_mut()[pos] = -sign;
                    }
                    b[r] = sign * bound * cfg.ts;
                }
                Row::State {
                    k,
                    axis,
                    sign,
                    bound,
                } => {
                    let pos = a.pos(r, NQ * (k - 1) + axis);
                    a.values_mut()[pos] = sign;
                    b[r] = sign * bound;
                }
                Row::Body { k, .. } => {
                    for col in 0..NQ {
                        row_pos.push(a.pos(r, NQ * (k - 1) + col));
                    }
                }
                Row::Between { .. } => {
                    for col in 0..NQ {
                        row_pos.push(a.pos(r, col));
                    }
                }
                Row::Swept { k, .. } => {
                    for mstage in swept::stages(k) {
                        for col in 0..NQ {
                            row_pos.push(a.pos(r, NQ * (mstage - 1) + col));
                        }
                    }
                }
                Row::Tip { k, .. } | Row::Obstacle { k, .. } => {
                    for mstage in deps(k) {
                        for col in 0..NQ {
                            row_pos.push(a.pos(r, NQ * (mstage - 1) + col));
                        }
                    }
                }
            }
        }
        row_start[m] = row_pos.len();
        let con = Self {
            rows,
            a,
            row_start,
            row_pos,
            input_rows_per_stage,
            stage_rows,
            rest_margin,
            between,
            map,
        };
        (con, b)
    }

    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Row r's kind and stage.
    #[cfg(test)]
    pub fn row(&self, r: usize) -> Row {
        self.rows[r]
    }

    /// The rest margin of a stage of length `s`.
    fn margin_at(&self, s: f64) -> f64 {
        self.rest_margin.0 + self.rest_margin.1 * s
    }

    /// The step's bounds `(M, P)` on the motion and its bending along any
    /// segment it can plan from `q_hat` (`swept::between_margin` takes
    /// them); None without the interior points' rows.
    pub fn between_bounds(&self, cfg: &NmpcConfig, q_hat: &Q<NQ>) -> Option<(f64, f64)> {
        self.between.then(|| {
            (
                swept::step_motion_bound(cfg, q_hat),
                swept::step_acceleration_bound(cfg, q_hat),
            )
        })
    }

    /// Which rows `a·x ≤ b_r` of the QP (A and `b` as built) some point
    /// of the QP's feasible set could make active, into `keep`. The input
    /// rows (always kept, and exact: they are linear) hold stage k's
    /// configuration in the box `q̂ + k·Ts·[u_min, u_max]`, so a row whose
    /// largest `a·x` over that box is below `b_r` cannot bind — for a
    /// configuration bound, a stage that cannot reach it on that side; for
    /// a linearised row (tip, obstacle), a linearisation that cannot reach
    /// its bound, which is exact for the QP (the tip itself may get nearer
    /// than its linearisation says). `required_groups`' reasoning, per
    /// row and stage. Rows of more than one stage (euler6 tip rows) and
    /// anything not finite are kept.
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // `!(a < b)` is true on NaN, on purpose
    pub fn reachable_rows(&self, cfg: &NmpcConfig, q_hat: &Q<NQ>, b: &[f64], keep: &mut [bool]) {
        let (lo, hi) = (&cfg.bounds.u_min, &cfg.bounds.u_max);
        for (r, k) in keep.iter_mut().enumerate() {
            if matches!(self.rows[r], Row::Input { .. }) {
                *k = true;
                continue;
            }
            let largest = |col: usize, val: f64| {
                let (stage, axis) = (col / NQ + 1, col % NQ);
                let reach = stage as f64 * cfg.ts;
                let q = if val >= 0.0 {
                    q_hat[axis] + reach * hi[axis]
                } else {
                    q_hat[axis] + reach * lo[axis]
                };
                val * q
            };
            let most: f64 = match self.row_entries(r) {
                Some(entries) => entries.map(|(col, val)| largest(col, val)).sum(),
                // A swept row of two stages: each stage has its own box.
                None if matches!(self.rows[r], Row::Swept { .. }) => self.row_pos
                    [self.row_start[r]..self.row_start[r + 1]]
                    .iter()
                    .map(|&pos| largest(self.a.cols[pos], self.a.matrix.nzval[pos]))
                    .sum(),
                None => {
                    *k = true;
                    continue;
                }
            };
            *k = !(most < b[r] - 1e-9 * (1.0 + b[r].abs()));
        }
    }

    /// Move per-row values (multipliers, slacks) one stage earlier, as the
    /// warm start moves the plan: the input rows and the stage rows of
    /// stage k + 1 become those of stage k; the last stage and the swept
    /// rows keep their own.
    pub fn shift_stage_rows(&self, horizon: usize, v: &mut [f64]) {
        let (ni, ns) = (self.input_rows_per_stage, self.stage_rows);
        let n_input = ni * horizon;
        v.copy_within(ni..n_input, 0);
        v.copy_within(n_input + ns..n_input + ns * horizon, n_input);
    }

    /// The nonzero gradient entries (column, value) of row r, for rows with
    /// at most NQ entries (every row of the exact model) and the input rows
    /// of a lagging input (one entry per stage); None for other longer rows
    /// (euler6 tip rows, swept rows).
    pub fn row_entries(&self, r: usize) -> Option<RowEntries<'_>> {
        let short = |entries, len| {
            Some(RowEntries::Short {
                entries,
                len,
                next: 0,
            })
        };
        match self.rows[r] {
            Row::Input { k, axis, sign, .. } if !self.map.lags(axis) => {
                let first = (NQ * k + axis, sign);
                if k >= 1 {
                    short([first, (NQ * (k - 1) + axis, -sign)], 2)
                } else {
                    short([first, (0, 0.0)], 1)
                }
            }
            Row::State { k, axis, sign, .. } => short([(NQ * (k - 1) + axis, sign), (0, 0.0)], 1),
            row => {
                let span = self.row_start[r]..self.row_start[r + 1];
                if span.len() > NQ && !matches!(row, Row::Input { .. }) {
                    return None;
                }
                Some(RowEntries::Stored {
                    pos: self.row_pos[span].iter(),
                    a: &self.a,
                })
            }
        }
    }

    /// Constraint values g(x) ≤ 0 into `out`; `tips` are the predicted
    /// tips at `x`, `obstacles` the step's obstacle slots.
    #[allow(clippy::too_many_arguments)] // the data of one evaluation
    pub fn values(
        &self,
        cfg: &NmpcConfig,
        obstacles: &[Obstacle],
        x: &[f64],
        q_hat: &Q<NQ>,
        lag: &Q<NQ>,
        tips: &[Vector3<f64>],
        out: &mut [f64],
    ) {
        let bounds = self.between_bounds(cfg, q_hat);
        // The margin interior points keep beyond `radius`, and the stages.
        let point_margin = |radius: f64| match bounds {
            Some((motion, bend)) => swept::between_margin(radius, motion, bend),
            None => 0.0,
        };
        let stage_margin = |radius: f64| swept::STAGE_MARGIN_RATIO * point_margin(radius);
        // `(d(q̂), M)` of the interior points' rows of the current obstacle
        // and part when none of them can bind (set at each first point).
        let mut far = None;
        for (r, row) in self.rows.iter().enumerate() {
            out[r] = match *row {
                Row::Input {
                    k,
                    axis,
                    sign,
                    bound,
                } if self.map.lags(axis) => {
                    let u = self.map.input(k, axis, x, q_hat, lag);
                    sign * cfg.ts * u - sign * bound * cfg.ts
                }
                Row::Input {
                    k,
                    axis,
                    sign,
                    bound,
                } => {
                    let d = q_at(x, q_hat, k + 1)[axis] - q_at(x, q_hat, k)[axis];
                    sign * d - sign * bound * cfg.ts
                }
                Row::State {
                    k,
                    axis,
                    sign,
                    bound,
                } => sign * (x[NQ * (k - 1) + axis] - bound),
                Row::Tip {
                    k,
                    axis,
                    sign,
                    bound,
                } => sign * (tips[k][axis] - bound),
                Row::Obstacle { k, j } => {
                    let o = &obstacles[j];
                    let radius = o.radius + cfg.tip_radius;
                    radius + self.margin_at(x[NQ * (k - 1)]) + stage_margin(radius)
                        - (tips[k] - o.center_vector()).norm()
                }
                Row::Body { k, j } => {
                    let o = &obstacles[j];
                    let q = q_at(x, q_hat, k);
                    let d =
                        sections::closest_body_point(&cfg.layout, &q, &o.center_vector()).distance;
                    let radius = o.radius + cfg.body_radius;
                    radius + self.margin_at(q[0]) + stage_margin(radius) - d
                }
                Row::Between { j, at, part } => {
                    let o = &obstacles[j];
                    let radius = part.radius(cfg, o);
                    let need = radius + point_margin(radius);
                    if at == 1 {
                        far = Self::points_far(cfg, bounds, part, q_hat, o);
                    }
                    match far {
                        // An upper bound of the value, below 0.
                        Some((d_hat, motion)) => {
                            need - (d_hat - swept::between_lambda(at) * motion)
                        }
                        None => {
                            let q = swept::between_point(q_hat, &q_at(x, q_hat, 1), at);
                            need - part.distance(&cfg.layout, &q, o)
                        }
                    }
                }
                Row::Swept { k, j, part } => {
                    let (qa, qb) = (q_at(x, q_hat, k - 1), q_at(x, q_hat, k));
                    swept::value(cfg, part, &qa, &qb, &obstacles[j])
                }
            };
        }
    }

    /// `b` of the QP linearised at `x` (A's nonlinear rows refreshed there,
    /// `g = g(x)`): `A x − g(x)` for nonlinear rows, the bounds for linear
    /// rows (input rows at k = 0 carry q̂, a lagging input's every row q̂
    /// and the lag state).
    #[allow(clippy::too_many_arguments)] // the data of one linearisation
    pub fn linearised_b(
        &self,
        ts: f64,
        x: &[f64],
        q_hat: &Q<NQ>,
        lag: &Q<NQ>,
        g: &[f64],
        b: &mut [f64],
    ) {
        for (ri, row) in self.rows.iter().enumerate() {
            if !matches!(
                row,
                Row::Tip { .. }
                    | Row::Obstacle { .. }
                    | Row::Body { .. }
                    | Row::Swept { .. }
                    | Row::Between { .. }
            ) {
                continue;
            }
            let span = self.row_start[ri]..self.row_start[ri + 1];
            let a_x: f64 = self.row_pos[span]
                .iter()
                .map(|&pos| self.a.matrix.nzval[pos] * x[self.a.cols[pos]])
                .sum();
            b[ri] = a_x - g[ri];
        }
        for (ri, row) in self.rows.iter().enumerate() {
            match *row {
                Row::Input { .. } => b[ri] = self.input_b(ts, ri, q_hat, lag),
                Row::State { sign, bound, .. } => b[ri] = sign * bound,
                _ => {}
            }
        }
    }

    /// `b` of input row `ri` (an input row) for q̂ and the lag state.
    fn input_b(&self, ts: f64, ri: usize, q_hat: &Q<NQ>, lag: &Q<NQ>) -> f64 {
        let Row::Input {
            k,
            axis,
            sign,
            bound,
        } = self.rows[ri]
        else {
            unreachable!("input rows only")
        };
        if self.map.lags(axis) {
            sign * bound * ts - sign * ts * self.map.affine(k, axis, q_hat, lag)
        } else {
            sign * bound * ts + if k == 0 { sign * q_hat[axis] } else { 0.0 }
        }
    }

    /// Put a new q̂ and lag state into `b`: only input rows depend on them
    /// (an ideal input's at k = 0 only).
    pub fn measured_b(&self, ts: f64, q_hat: &Q<NQ>, lag: &Q<NQ>, b: &mut [f64]) {
        for (ri, row) in self.rows.iter().enumerate() {
            if let Row::Input { k, axis, .. } = *row
                && (k == 0 || self.map.lags(axis))
            {
                b[ri] = self.input_b(ts, ri, q_hat, lag);
            }
        }
    }
}
