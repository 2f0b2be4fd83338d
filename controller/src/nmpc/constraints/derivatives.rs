//! The rows' derivatives: A's nonlinear rows (their gradients) and their
//! multiplier terms in the Lagrangian Hessian.

use nalgebra::{Matrix3, Vector3};
use sprout_common::Obstacle;

use super::super::NmpcConfig;
use super::super::prediction::{Block, Prediction, Q};
use super::super::swept::{self, Part};
use super::{Constraints, Row, body_distance_gradient, body_distance_hessian};

impl<const NQ: usize> Constraints<NQ> {
    /// Rewrite A's nonlinear rows for the tips and Jacobians in `pred`.
    pub fn refresh_nonlinear_rows(
        &mut self,
        cfg: &NmpcConfig,
        obstacles: &[Obstacle],
        pred: &Prediction<NQ>,
    ) {
        let bounds = self.between_bounds(cfg, &pred.q[0]);
        let mut far = false;
        for (ri, row) in self.rows.iter().enumerate() {
            let (k, dir) = match *row {
                Row::Tip { k, axis, sign, .. } => {
                    let mut d = Vector3::zeros();
                    d[axis] = sign;
                    (k, d)
                }
                Row::Obstacle { k, j } => {
                    let o = &obstacles[j];
                    let v = pred.tip[k] - o.center_vector();
                    (k, -(v / v.norm().max(1e-12)))
                }
                Row::Body { k, j } => {
                    let mut rowv = -body_distance_gradient(&pred.layout, &pred.q[k], &obstacles[j]);
                    rowv[0] += self.rest_margin.1;
                    let pos = &self.row_pos[self.row_start[ri]..];
                    write_stage_row(&mut self.a.matrix.nzval, pos, &rowv);
                    continue;
                }
                Row::Between { j, at, part } => {
                    let o = &obstacles[j];
                    if at == 1 {
                        // Rows that cannot bind get no gradient: `values`
                        // gives them a constant bound.
                        far = Self::points_far(cfg, bounds, part, &pred.q[0], o).is_some();
                    }
                    let q = swept::between_point(&pred.q[0], &pred.q[1], at);
                    let l = swept::between_lambda(at);
                    let rowv = if far {
                        Q::<NQ>::zeros()
                    } else {
                        -l * part.gradient(&pred.layout, &q, o)
                    };
                    let pos = &self.row_pos[self.row_start[ri]..];
                    write_stage_row(&mut self.a.matrix.nzval, pos, &rowv);
                    continue;
                }
                Row::Swept { k, j, part } => {
                    let (qa, qb) = (&pred.q[k - 1], &pred.q[k]);
                    let (ga, gb) = swept::gradient(&pred.layout, part, qa, qb, &obstacles[j]);
                    let mut pos = self.row_start[ri];
                    for (stage, g) in [(k - 1, ga), (k, gb)] {
                        if stage == 0 {
                            continue;
                        }
                        for col in 0..NQ {
                            self.a.matrix.nzval[self.row_pos[pos]] = g[col];
                            pos += 1;
                        }
                    }
                    continue;
                }
                _ => continue,
            };
            let start = self.row_start[ri];
            let margin_slope = if matches!(row, Row::Obstacle { .. }) {
                self.rest_margin.1
            } else {
                0.0
            };
            for (idx, m) in pred.deps(k).enumerate() {
                let mut rowv = pred.jac(k, m).transpose() * dir;
                if m == k {
                    rowv[0] += margin_slope;
                }
                for col in 0..NQ {
                    self.a.matrix.nzval[self.row_pos[start + NQ * idx + col]] = rowv[col];
                }
            }
        }
    }

    /// `(d(q̂), M)` when no interior point of a step from `q_hat` can bring
    /// `part` within its rows' radius and margin of `o`
    /// (`swept::far_from_points`); None without the interior points' rows
    /// (`bounds`: the step's [`Constraints::between_bounds`]).
    pub(super) fn points_far(
        cfg: &NmpcConfig,
        bounds: Option<(f64, f64)>,
        part: Part,
        q_hat: &Q<NQ>,
        o: &Obstacle,
    ) -> Option<(f64, f64)> {
        let (motion, bend) = bounds?;
        let radius = part.radius(cfg, o);
        let need = radius + swept::between_margin(radius, motion, bend);
        swept::far_from_points(&cfg.layout, part, q_hat, o, need, motion)
    }

    /// Exact model: the multiplier terms `Σ_r z_r ∇²g_r` of the Lagrangian
    /// Hessian. Tip rows are linear in p, so they only add `z_r·sign` to the
    /// fk-curvature weights of their stage; obstacle rows add their
    /// distance curvature to the stage block and `−z_r·n` to the weights.
    pub fn add_multiplier_curvature(
        &self,
        cfg: &NmpcConfig,
        z: &[f64],
        obstacles: &[Obstacle],
        pred: &Prediction<NQ>,
        weights: &mut [Vector3<f64>],
        blocks: &mut [Block<NQ>],
    ) {
        let nh = weights.len();
        let bounds = self.between_bounds(cfg, &pred.q[0]);
        for (ri, row) in self.rows.iter().enumerate() {
            let zr = z[ri];
            if zr == 0.0 {
                continue;
            }
            match *row {
                Row::Tip { k, axis, sign, .. } => weights[k - 1][axis] += zr * sign,
                Row::Obstacle { k, j } => {
                    // g = r − ‖p − c‖: ∇²g = −[Jᵀ(I − nnᵀ)J/h + Σ n_i ∇²p_i]
                    let o = &obstacles[j];
                    let v = pred.tip[k] - o.center_vector();
                    let h = v.norm().max(1e-9);
                    let nvec = v / h;
                    let jk = *pred.jac(k, k);
                    let proj = Matrix3::identity() - nvec * nvec.transpose();
                    blocks[(k - 1) * nh + (k - 1)] -= zr * (jk.transpose() * proj * jk) / h;
                    weights[k - 1] -= zr * nvec;
                }
                Row::Body { k, j } => {
                    let hess = body_distance_hessian(&pred.layout, &pred.q[k], &obstacles[j]);
                    blocks[(k - 1) * nh + (k - 1)] -= zr * hess;
                }
                Row::Between { j, at, part } => {
                    // A row that cannot bind has a constant value: no
                    // gradient (`refresh_nonlinear_rows`), no curvature.
                    if Self::points_far(cfg, bounds, part, &pred.q[0], &obstacles[j]).is_some() {
                        continue;
                    }
                    let q = swept::between_point(&pred.q[0], &pred.q[1], at);
                    let l = swept::between_lambda(at);
                    blocks[0] -= zr * l * l * part.hessian(&pred.layout, &q, &obstacles[j]);
                }
                Row::Swept { k, j, part } => {
                    // Both distances' curvature, and M's as `swept` says.
                    for stage in swept::stages(k) {
                        let q = &pred.q[stage];
                        let hess = part.hessian(&pred.layout, q, &obstacles[j]);
                        blocks[(stage - 1) * nh + (stage - 1)] -= zr * hess;
                    }
                    if k == 1 {
                        blocks[0] +=
                            zr * swept::speed_curvature(&pred.layout, &pred.q[0], &pred.q[1]);
                    }
                }
                _ => {}
            }
        }
    }
}

/// A row of one stage's NQ entries (at A's value positions `pos`).
fn write_stage_row<const NQ: usize>(nzval: &mut [f64], pos: &[usize], rowv: &Q<NQ>) {
    for (col, &v) in rowv.iter().enumerate() {
        nzval[pos[col]] = v;
    }
}
