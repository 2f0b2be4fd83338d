//! The obstacle rows between consecutive stages (docs/model.md §6): the
//! body swept along the straight configuration segment `q_{k−1} → q_k`
//! (the plant holds the input over a period, so q moves on that segment)
//! keeps clear of every obstacle, not only at the stages. Two rules
//! (`controller.swept_rows`): the interior points' rows with the margin
//! of [`between_margin`] (the default, at the end of this file), and the
//! speed-bound row described next.
//!
//! Along the segment every body point moves at most `M(q_{k−1}, q_k)` per
//! unit λ ([`sections::segment_speed_bound`]), so the clearance
//! `g(λ) = d(q(λ)) − R` (body distance `d`, a minimum over the body of
//! `M`-Lipschitz distances, is `M`-Lipschitz itself) stays above
//! `(g(0) + g(1) − M)/2`. The row
//! `2R − d(q_{k−1}) − d(q_k) + M(q_{k−1}, q_k) ≤ 0` therefore clears the
//! whole segment; it also implies `g ≥ 0` at both ends
//! (`|g(1) − g(0)| ≤ M`). M is smoothed by [`SMOOTHING`] (still an upper
//! bound). The same row with the tip distance and `r_tip` covers a tip
//! radius larger than the body's.
//!
//! With `NmpcConfig::swept_rows` the controller puts this row on the
//! segment `q̂ → q_1` only, the motion a step applies
//! (`rows::build_rows`, after every stage's rows); every stage
//! keeps its stage rows with [`rest_margin`] (affine in the stage's s)
//! added to the radius, and is planned again as a first segment before it
//! runs. The margin makes stopping feasible at the next step: at rest the
//! smoothed M is not 0 but up to twice the margin, which `g(q̂)` pays.
//! q̂ enters the row nonlinearly (d(q̂), M): RTI's feedback phase keeps the
//! row as the preparation linearised it for the predicted q̂.
//!
//! Derivatives: the distances' gradients and curvature are the stage
//! rows' (exact, Danskin with the envelope term); M's gradient is exact.
//! Of M's curvature the Lagrangian Hessian takes the smoothed `|Δq_i|`
//! terms' own (`SpeedBound::kink_b`: where M bends fastest, and without
//! which SQP steps zigzag across `Δq_i = 0`); the coefficients' curvature
//! through `s̄` and `θ̄` is left out (Gauss-Newton in them). A row of two
//! stages would couple different entries of both, which P's pattern
//! (stage blocks and the per-entry Δu coupling) does not hold.

use nalgebra::Matrix3;
use sprout_common::Obstacle;
use sprout_common::sections::{self, SectionLayout, VERSINE_RATIO_MAX};

use super::NmpcConfig;
use super::constraints::{body_distance_gradient, body_distance_hessian};
use super::prediction::{Block, Q};

/// ε of the smoothed speed bound (m, rad): entries moving more than ε in
/// a step count exactly; slower ones as `(Δ² + ε²)/(2ε)`, at most ε/2 too
/// much (a step at rest keeps ε/2 per unit coefficient, about a
/// millimetre for a metre-long robot). Smaller ε bends M sharply at
/// `Δq_i = 0`, and the SQP steps zigzag across it.
pub(super) const SMOOTHING: f64 = 2e-3;

/// Which distance a swept row keeps: the body's (radius `r_body`) or the
/// tip's (radius `r_tip`, when it is the larger).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Part {
    Body,
    Tip,
}

impl Part {
    /// `r_j + r_part`.
    pub fn radius(self, cfg: &NmpcConfig, o: &Obstacle) -> f64 {
        o.radius
            + match self {
                Part::Body => cfg.body_radius,
                Part::Tip => cfg.tip_radius,
            }
    }

    /// The distance of `q`'s body (or tip) to the obstacle's centre.
    pub fn distance<const NQ: usize>(self, layout: &SectionLayout, q: &Q<NQ>, o: &Obstacle) -> f64 {
        let c = o.center_vector();
        match self {
            Part::Body => sections::closest_body_point(layout, q, &c).distance,
            Part::Tip => (sections::tip(layout, q) - c).norm(),
        }
    }

    /// `∇d(q)`.
    pub fn gradient<const NQ: usize>(
        self,
        layout: &SectionLayout,
        q: &Q<NQ>,
        o: &Obstacle,
    ) -> Q<NQ> {
        match self {
            Part::Body => body_distance_gradient(layout, q, o),
            Part::Tip => {
                let (p, j) = sections::tip_jacobian(layout, q);
                let v = p - o.center_vector();
                j.transpose() * (v / v.norm().max(1e-12))
            }
        }
    }

    /// `∇²d(q)`; for the tip `Jᵀ(I − nnᵀ)J/h + Σ n_i ∇²p_i`.
    pub fn hessian<const NQ: usize>(
        self,
        layout: &SectionLayout,
        q: &Q<NQ>,
        o: &Obstacle,
    ) -> Block<NQ> {
        match self {
            Part::Body => body_distance_hessian(layout, q, o),
            Part::Tip => {
                let (p, j) = sections::tip_jacobian(layout, q);
                let v = p - o.center_vector();
                let h = v.norm().max(1e-9);
                let n = v / h;
                let proj = Matrix3::identity() - n * n.transpose();
                let mut hess = j.transpose() * proj * j / h;
                for (i, hi) in sections::tip_hessians(layout, q).iter().enumerate() {
                    hess += hi * n[i];
                }
                hess
            }
        }
    }
}

/// The stages whose configurations a row ending at stage k depends on:
/// k − 1 (unless it is q̂) and k.
pub(super) fn stages(k: usize) -> std::ops::RangeInclusive<usize> {
    k.saturating_sub(1).max(1)..=k
}

/// The row's value `2R − d(q_a) − d(q_b) + M(q_a, q_b)` (≤ 0: the segment
/// is clear).
pub(super) fn value<const NQ: usize>(
    cfg: &NmpcConfig,
    part: Part,
    qa: &Q<NQ>,
    qb: &Q<NQ>,
    o: &Obstacle,
) -> f64 {
    let l = &cfg.layout;
    let m = sections::segment_speed_bound(l, qa, qb, SMOOTHING).value;
    2.0 * part.radius(cfg, o) - part.distance(l, qa, o) - part.distance(l, qb, o) + m
}

/// The row's gradient with respect to `q_a` and `q_b`.
pub(super) fn gradient<const NQ: usize>(
    layout: &SectionLayout,
    part: Part,
    qa: &Q<NQ>,
    qb: &Q<NQ>,
    o: &Obstacle,
) -> (Q<NQ>, Q<NQ>) {
    let m = sections::segment_speed_bound(layout, qa, qb, SMOOTHING);
    (
        m.d_a - part.gradient(layout, qa, o),
        m.d_b - part.gradient(layout, qb, o),
    )
}

/// `∂²M/∂q_b²`, the curvature of the row of `q̂ → q_1` beyond the
/// distances'.
pub(super) fn speed_curvature<const NQ: usize>(
    layout: &SectionLayout,
    qa: &Q<NQ>,
    qb: &Q<NQ>,
) -> Block<NQ> {
    sections::segment_speed_bound(layout, qa, qb, SMOOTHING).hess_b
}

/// How many times the rest need the rest margin is. At exactly the need a
/// robot stopped at the margin holds its swept row at its bound as well
/// as the stage row, a degenerate pair the SQP converges on slowly; with
/// twice the need the stage row binds first.
const REST_SLACK: f64 = 2.0;

/// The clearance beyond its radius a stage keeps when the swept rows are
/// on, `a + b·s` for the stage's length s: the largest `M(q, q)/2` over
/// the configurations of that length (the smoothed bound of a segment at
/// rest, [`SMOOTHING`]/2 per unit coefficient, every angle factor at its
/// cap), times [`REST_SLACK`]. A stage that keeps it can start a step that stops
/// (`2g(q̂) ≥ M(q̂, q̂)`), so the next step's swept row is feasible: without
/// it a robot touching an obstacle (`g = 0`, which the swept row alone
/// allows at q_1) meets an infeasible QP at the next step. The margin is
/// the stage's own (its s), not the longest reachable one: a step that
/// stops plans q̂ at every stage, which the last step's stage 1 cleared by
/// exactly this margin. M's coefficients are affine in the distal length
/// s, so the margin is too.
pub(super) fn rest_margin(layout: &SectionLayout) -> (f64, f64) {
    const _: () = assert!(REST_SLACK >= 1.0);
    let e = SMOOTHING;
    let coefficients = |s: f64| {
        let mut c = 1.0;
        let mut beyond = 0.0;
        for j in (0..layout.sections()).rev() {
            let len = layout.length(j, s + e);
            c += 0.5 * len + beyond;
            c += len * (VERSINE_RATIO_MAX + e) + (2.0 + e) * beyond;
            beyond += len;
        }
        c
    };
    let (c0, c1) = (coefficients(0.0), coefficients(1.0));
    (
        REST_SLACK * 0.25 * e * c0,
        REST_SLACK * 0.25 * e * (c1 - c0),
    )
}

/// A bound on M over every segment a step can plan from `q_hat` within the
/// input bounds (∞ when they are unbounded): per stage `|Δq_i| ≤ Ts·ū_i`,
/// the distal length at most its reach over the horizon and every angle
/// factor at its cap, each inflated by the smoothing.
pub(super) fn step_motion_bound<const NQ: usize>(cfg: &NmpcConfig, q_hat: &Q<NQ>) -> f64 {
    let b = &cfg.bounds;
    let e = SMOOTHING;
    let step = |i: usize| cfg.ts * b.u_min[i].abs().max(b.u_max[i].abs()) + e;
    let reach = cfg.horizon as f64 * cfg.ts;
    let s_hi = (q_hat[0] + reach * b.u_max[0].max(0.0))
        .abs()
        .max((q_hat[0] + reach * b.u_min[0].min(0.0)).abs())
        + e;
    let layout = &cfg.layout;
    let mut m = step(0);
    let mut beyond = 0.0;
    for j in (0..layout.sections()).rev() {
        let len = layout.length(j, s_hi);
        let l_theta = 0.5 * len + beyond;
        let l_phi = len * (VERSINE_RATIO_MAX + e) + (2.0 + e) * beyond;
        m += l_theta * step(SectionLayout::theta_index(j))
            + l_phi * step(SectionLayout::phi_index(j));
        beyond += len;
    }
    if m.is_nan() { f64::INFINITY } else { m }
}

/// Interior points of the applied segment `q̂ → q_1` the [`SweptRule::Points`]
/// rows check, at `λ = i/(BETWEEN_POINTS + 1)`.
///
/// [`SweptRule::Points`]: sprout_common::scenario::SweptRule::Points
pub(super) const BETWEEN_POINTS: usize = 3;

/// `λ` of interior point `i` (1-based).
pub(super) fn between_lambda(i: usize) -> f64 {
    i as f64 / (BETWEEN_POINTS + 1) as f64
}

/// A bound on `‖∂²b/∂λ²‖` (`sections::acceleration_bound`) over every
/// segment a step can plan from `q_hat` within the input bounds, taken as
/// [`step_motion_bound`] takes M: per stage `|Δq_i| ≤ Ts·ū_i`, the distal
/// length at its reach over the horizon, every angle factor at its cap.
pub(super) fn step_acceleration_bound<const NQ: usize>(cfg: &NmpcConfig, q_hat: &Q<NQ>) -> f64 {
    let b = &cfg.bounds;
    let mut rate = [0.0; sections::MAX_DOF];
    for (i, r) in rate.iter_mut().enumerate().take(NQ) {
        *r = cfg.ts * b.u_min[i].abs().max(b.u_max[i].abs());
    }
    let reach = cfg.horizon as f64 * cfg.ts;
    let s_hi = (q_hat[0] + reach * b.u_max[0].max(0.0))
        .abs()
        .max((q_hat[0] + reach * b.u_min[0].min(0.0)).abs());
    let caps = [f64::INFINITY; sections::MAX_SECTIONS];
    let p = sections::acceleration_bound(
        &cfg.layout,
        &rate[..NQ],
        s_hi,
        &caps[..cfg.layout.sections()],
    );
    if p.is_nan() { f64::INFINITY } else { p }
}

/// The clearance beyond `radius` (obstacle plus body or tip radius) each
/// interior point of the applied segment keeps, so that the gaps between
/// them are clear too. Between two neighbouring points (or a point and an
/// end) each body point moves along a curve of chord `L ≤ M/m` (m =
/// `BETWEEN_POINTS + 1` pieces) that leaves the chord by at most `P/(8m²)`;
/// a chord whose ends are `radius + δ` from a centre passes no nearer than
/// `√((radius + δ)² − L²/4)`, so
/// `δ = √((radius + P/(8m²))² + (M/(2m))²) − radius` keeps the piece clear.
/// M and P are the step's bounds over every reachable segment.
pub(super) fn between_margin(radius: f64, motion: f64, bend: f64) -> f64 {
    let m = (BETWEEN_POINTS + 1) as f64;
    let r = radius + bend / (8.0 * m * m);
    (r * r + (motion / (2.0 * m)).powi(2)).sqrt() - radius
}

/// How many times the interior points' margin the stage rows keep: a
/// robot that stops plans q̂ at every interior point, which the last
/// step's stage 1 cleared by this margin, and the margin grows a little
/// from one step to the next with the reach of s.
pub(super) const STAGE_MARGIN_RATIO: f64 = 2.0;

/// Interior point `at` of the segment `q_hat → q_1`.
pub(super) fn between_point<const NQ: usize>(q_hat: &Q<NQ>, q_1: &Q<NQ>, at: usize) -> Q<NQ> {
    q_hat + (q_1 - q_hat) * between_lambda(at)
}

/// Whether no interior point of any segment a step can plan from `q_hat`
/// can bring `part` within `need` of obstacle `o`: every body point moves
/// at most `λ·motion` by λ ([`step_motion_bound`]), so the distance at
/// point λ is at least `d(q̂) − λ·motion`, and the last point (λ = 3/4) is
/// the nearest that can get. Then `(d(q̂), motion)`, from which the rows'
/// values are bounded (below 0) without evaluating them.
pub(super) fn far_from_points<const NQ: usize>(
    layout: &SectionLayout,
    part: Part,
    q_hat: &Q<NQ>,
    o: &Obstacle,
    need: f64,
    motion: f64,
) -> Option<(f64, f64)> {
    let d_hat = part.distance(layout, q_hat, o);
    (d_hat - between_lambda(BETWEEN_POINTS) * motion > need).then_some((d_hat, motion))
}
