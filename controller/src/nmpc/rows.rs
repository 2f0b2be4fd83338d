//! The OCP's inequality rows as a list: what each row keeps, and the
//! fixed order the QP's `A` has them in.

use sprout_common::scenario::{AvoidMode, SweptRule};

use super::NmpcConfig;
use super::reach::RowGroups;
use super::swept::Part;

/// One inequality row `a(x) ≤ b` of the QP, in the order of `A`'s rows.
#[derive(Debug, Clone, Copy)]
pub(super) enum Row {
    /// `sign·(q_{k+1} − q_k)[axis] ≤ bound·Ts` (k = 0..N−1, q_0 = q̂).
    Input {
        k: usize,
        axis: usize,
        sign: f64,
        bound: f64,
    },
    /// `sign·q_k[axis] ≤ sign·bound` (k = 1..N; any of the 2n + 1 entries).
    State {
        k: usize,
        axis: usize,
        sign: f64,
        bound: f64,
    },
    /// `sign·p_k[axis] ≤ sign·bound`.
    Tip {
        k: usize,
        axis: usize,
        sign: f64,
        bound: f64,
    },
    /// `‖p_k − c_j‖ ≥ r_j + r_tip`, linearised to a half-space.
    Obstacle { k: usize, j: usize },
    /// `min_σ ‖b(σ; q_k) − c_j‖ ≥ r_j + r_body` (docs/model.md §6): the exact
    /// distance of the body — the nearest point over every section's arc
    /// (docs/model.md §7) — linearised at that point (Danskin: the gradient of a
    /// minimum over a fixed set is the gradient at the minimiser).
    Body { k: usize, j: usize },
    /// The segment `q_{k−1} → q_k` keeps the body (or the tip) clear of
    /// obstacle j (`swept`): rows of stages k − 1 and k (q_0 = q̂).
    Swept { k: usize, j: usize, part: Part },
    /// Interior point `at` (1-based, `swept::between_lambda`) of the
    /// applied segment `q̂ → q_1` keeps the body (or the tip) clear of
    /// obstacle j by the step's between-points margin: a row of stage 1.
    Between { j: usize, at: usize, part: Part },
}

/// The obstacle rows of one stage for obstacle j: the tip row in tip mode;
/// in body mode the body row, plus the tip row when `r_tip > r_body` (the
/// body row covers σ = 1 with `r_body` otherwise). With
/// [`NmpcConfig::swept_rows`] their radius grows by a margin (the rest
/// margin `swept::rest_margin` of the swept row, or twice the interior
/// points' `swept::between_margin`), and [`swept_rows`] come after every
/// stage.
fn obstacle_rows(cfg: &NmpcConfig, k: usize, j: usize, rows: &mut Vec<Row>) {
    match cfg.avoid {
        AvoidMode::Tip => rows.push(Row::Obstacle { k, j }),
        AvoidMode::Body => {
            rows.push(Row::Body { k, j });
            if cfg.tip_radius > cfg.body_radius {
                rows.push(Row::Obstacle { k, j });
            }
        }
    }
}

/// In body mode, the rows of the segment `q̂ → q_1` for obstacle j
/// ([`NmpcConfig::swept_rows`]: the interior points' rows or the swept
/// row, `swept`): that segment is the motion the step applies, and every
/// later one is planned again, as the first, before it runs. They follow
/// every stage's rows, so the stage blocks stay alike (the multiplier
/// shift moves them as a whole).
fn swept_rows(cfg: &NmpcConfig, j: usize, rows: &mut Vec<Row>) {
    if cfg.avoid != AvoidMode::Body {
        return;
    }
    let tip = (cfg.tip_radius > cfg.body_radius).then_some(Part::Tip);
    for part in [Some(Part::Body), tip].into_iter().flatten() {
        match cfg.swept_rows {
            SweptRule::Points => {
                for at in 1..=super::swept::BETWEEN_POINTS {
                    rows.push(Row::Between { j, at, part });
                }
            }
            SweptRule::Bound => rows.push(Row::Swept { k: 1, j, part }),
            SweptRule::Off => {}
        }
    }
}

/// The QP rows for the row groups in `mask`, in a fixed order: input rows
/// for k = 0..N−1 first, then per stage k = 1..N state, tip, obstacle rows.
///
/// Obstacle rows are per slot `j < n_slots`: the step maps slots to the
/// obstacles that can matter (see `Nmpc::select_obstacles`).
pub(super) fn build_rows(cfg: &NmpcConfig, mask: RowGroups, n_slots: usize) -> Vec<Row> {
    let nh = cfg.horizon;
    let nq = cfg.layout.dof();
    let bnd = cfg.bounds;
    let mut rows = Vec::new();
    for k in 0..nh {
        for axis in 0..nq {
            if bnd.u_max[axis].is_finite() {
                rows.push(Row::Input {
                    k,
                    axis,
                    sign: 1.0,
                    bound: bnd.u_max[axis],
                });
            }
            if bnd.u_min[axis].is_finite() {
                rows.push(Row::Input {
                    k,
                    axis,
                    sign: -1.0,
                    bound: bnd.u_min[axis],
                });
            }
        }
    }
    for k in 1..=nh {
        for axis in 0..nq {
            // s, then θ_i (odd entries) and φ_i (even entries).
            let group = [RowGroups::S_UPPER, RowGroups::THETA, RowGroups::PHI][axis_kind(axis)];
            if bnd.q_max[axis].is_finite() && mask.includes(group) {
                rows.push(Row::State {
                    k,
                    axis,
                    sign: 1.0,
                    bound: bnd.q_max[axis],
                });
            }
            // s ≥ s_min is implied when the robot only grows (ṡ_min ≥ 0)
            // and q̂ satisfies it (the plant guarantees that): a row that
            // can never be active only costs solve time.
            let implied = axis == 0 && bnd.u_min[0] >= 0.0;
            let group = [RowGroups::NONE, RowGroups::THETA, RowGroups::PHI][axis_kind(axis)];
            if bnd.q_min[axis].is_finite() && !implied && mask.includes(group) {
                rows.push(Row::State {
                    k,
                    axis,
                    sign: -1.0,
                    bound: bnd.q_min[axis],
                });
            }
        }
        for axis in 0..3 {
            if bnd.p_max[axis].is_finite() && mask.includes(RowGroups::TIP) {
                rows.push(Row::Tip {
                    k,
                    axis,
                    sign: 1.0,
                    bound: bnd.p_max[axis],
                });
            }
            if bnd.p_min[axis].is_finite() && mask.includes(RowGroups::TIP) {
                rows.push(Row::Tip {
                    k,
                    axis,
                    sign: -1.0,
                    bound: bnd.p_min[axis],
                });
            }
        }
        for j in 0..n_slots {
            obstacle_rows(cfg, k, j, &mut rows);
        }
    }
    for j in 0..n_slots {
        swept_rows(cfg, j, &mut rows);
    }
    rows
}

/// 0 for `s`, 1 for a `θ_i`, 2 for a `φ_i` (index into `[s, θ, φ]`-style
/// tables).
pub(super) fn axis_kind(axis: usize) -> usize {
    if axis == 0 { 0 } else { 2 - axis % 2 }
}
