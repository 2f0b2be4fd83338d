//! The one home of the OCP objective (docs/model.md §3) and its derivatives, in the
//! decision vector `x = [q_1, …, q_N]`:
//!
//! ```text
//! f(x) = Σ_{k=1..N} ‖p_k − r_k.p‖²_{Q_p} + ‖q_k − r_k.q‖²_{Q_q}
//!      + Σ_{k=0..N−1} ‖d_k‖²_R,      d_k = D_k x + e_k(q̂, u₋₁)
//! ```
//!
//! `d_k` is `u_k − u_{k−1}` (Δu penalty, `u_{−1}` the applied input) or
//! `u_k` (u penalty), with `u_k = (q_{k+1} − q_k)/Ts` and `q_0 = q̂` — for
//! lagging actuators the command of `lag::InputMap`, which also depends on
//! the lag state â: linear in x, so its part of the Hessian is the
//! constant `2DᵀRD`.
//!
//! Everything that needs the value, the gradient or a Hessian piece of `f`
//! (the line search, the KKT residual, the QP's P and c, the feedback
//! update) calls [`TrackingCost`]; `tests` checks them against each other
//! by finite differences.

use nalgebra::{Matrix3, Vector3};
use sprout_common::scenario::InputPenalty;
use sprout_common::sections::{self, SectionLayout};
use sprout_common::{ReferencePoint, Weights};

use super::lag::InputMap;
use super::prediction::{Block, Prediction, Q, q_at};
use crate::sparse::{Pattern, PatternBuilder};

/// Tracking cost with its input operator, built once; the reference window
/// of the current step is its only per-step data.
pub(super) struct TrackingCost<const NQ: usize> {
    nh: usize,
    layout: SectionLayout,
    weights: Weights,
    /// `R` per configuration entry: `r[0]` for `ṡ`, `r[1]` for every
    /// `θ̇_i`, `r[2]` for every `φ̇_i` (as the bounds spread, docs/model.md §7).
    r_dof: [f64; NQ],
    /// `Q`'s position block and configuration block (diagonal). The
    /// configuration block weighs `[s, θ_1, φ_1]` only: a configuration
    /// reference exists for one section (its weights are 0 for n > 1).
    q_p: Matrix3<f64>,
    q_q: Matrix3<f64>,
    /// Input operator `d_k = Σ_m c_{k,m} q_m + α_k q̂ + β_k u₋₁ + γ_k â`
    /// (â the lag state, `lag`), per axis separable: `d_coef[k·NQ + axis]`
    /// lists (stage m ≥ 1, coefficient c_{k,m}), `d_alpha` and `d_lag` are
    /// indexed alike.
    d_coef: Vec<Vec<(usize, f64)>>,
    d_alpha: Vec<f64>,
    d_beta: Vec<f64>,
    d_lag: Vec<f64>,
    /// The lag state of this step ([`Self::set_lag_state`]).
    lag: Q<NQ>,
    /// `r_k` for k = 1..N at `window[k − 1]`.
    window: Vec<ReferencePoint>,
}

/// `R` spread over the configuration entries (`[ṡ, θ̇_1, φ̇_1, θ̇_2, …]`).
pub(super) fn r_per_dof<const NQ: usize>(r: &[f64; 3]) -> [f64; NQ] {
    std::array::from_fn(|i| if i == 0 { r[0] } else { r[2 - i % 2] })
}

/// The first three entries `[s, θ_1, φ_1]` of a configuration.
#[inline]
fn head<const NQ: usize>(q: &Q<NQ>) -> Vector3<f64> {
    Vector3::new(q[0], q[1], q[2])
}

impl<const NQ: usize> TrackingCost<NQ> {
    pub fn new(
        layout: SectionLayout,
        weights: Weights,
        map: &InputMap<NQ>,
        nh: usize,
        penalty: InputPenalty,
    ) -> Self {
        let mut d_coef: Vec<Vec<(usize, f64)>> = Vec::with_capacity(nh * NQ);
        let mut d_alpha = vec![0.0; nh * NQ];
        let mut d_lag = vec![0.0; nh * NQ];
        let mut d_beta = vec![0.0; nh];
        for k in 0..nh {
            if penalty == InputPenalty::DeltaU && k == 0 {
                d_beta[0] = -1.0;
            }
            for axis in 0..NQ {
                // d_k = u_k (− u_{k−1} for Δu), u's coefficients from `map`.
                let earlier = penalty == InputPenalty::DeltaU && k >= 1;
                let c = |m: usize| {
                    let mut v = map.coef(k, m, axis);
                    if earlier {
                        v -= map.coef(k - 1, m, axis);
                    }
                    v
                };
                d_alpha[k * NQ + axis] = c(0);
                let first = if earlier { k - 1 } else { k }.max(1);
                let first = if map.lags(axis) { 1 } else { first };
                let terms: Vec<(usize, f64)> = (first..=k + 1)
                    .map(|m| (m, c(m)))
                    .filter(|&(_, v)| v != 0.0)
                    .collect();
                d_coef.push(terms);
                if map.lags(axis) {
                    let mut g = map.lag_coef(k, axis);
                    if earlier {
                        g -= map.lag_coef(k - 1, axis);
                    }
                    d_lag[k * NQ + axis] = g;
                }
            }
        }
        let w = weights;
        Self {
            nh,
            layout,
            weights,
            r_dof: r_per_dof(&w.r),
            q_p: Matrix3::from_diagonal(&Vector3::new(w.q[0], w.q[1], w.q[2])),
            q_q: Matrix3::from_diagonal(&Vector3::new(w.q[3], w.q[4], w.q[5])),
            d_coef,
            d_alpha,
            d_beta,
            d_lag,
            lag: Q::<NQ>::zeros(),
            window: vec![ReferencePoint::default(); nh],
        }
    }

    /// The actuators' lag state `â` at q̂ (zero for ideal inputs), which
    /// [`Self::value`] and [`Self::gradient`] use until the next call.
    pub fn set_lag_state(&mut self, lag: &Q<NQ>) {
        self.lag = *lag;
    }

    /// The reference tip of stage k (1..=N) of the loaded window.
    pub fn reference_tip(&self, k: usize) -> Vector3<f64> {
        self.window[k - 1].p
    }

    /// Copy the reference window (holding its last sample) into the cost.
    pub fn load_window(&mut self, window: &[ReferencePoint]) {
        for k in 0..self.nh {
            self.window[k] = window[k.min(window.len() - 1)];
        }
    }

    /// The part of `d_k[axis]` that does not depend on x.
    fn affine(&self, k: usize, axis: usize, q_hat: &Q<NQ>, u_prev: &Q<NQ>, lag: &Q<NQ>) -> f64 {
        let i = k * NQ + axis;
        let d = self.d_alpha[i] * q_hat[axis] + self.d_beta[k] * u_prev[axis];
        if self.d_lag[i] != 0.0 {
            d + self.d_lag[i] * lag[axis]
        } else {
            d
        }
    }

    /// `d_k[axis]` at `x`.
    fn input_residual(
        &self,
        k: usize,
        axis: usize,
        x: &[f64],
        q_hat: &Q<NQ>,
        u_prev: &Q<NQ>,
    ) -> f64 {
        let mut d = self.affine(k, axis, q_hat, u_prev, &self.lag);
        for &(s, cf) in &self.d_coef[k * NQ + axis] {
            d += cf * x[NQ * (s - 1) + axis];
        }
        d
    }

    /// `∂f/∂p_k = 2 Q_p (p_k − r_k.p)`: the gradient's tip weight, and the
    /// weight of the fk curvature in the exact Hessian.
    fn tip_weight(&self, k: usize, tips: &[Vector3<f64>]) -> Vector3<f64> {
        2.0 * (self.q_p * (tips[k] - self.window[k - 1].p))
    }

    /// `f(x)`, with `tips` the predicted tips at `x`.
    pub fn value(&self, x: &[f64], q_hat: &Q<NQ>, u_prev: &Q<NQ>, tips: &[Vector3<f64>]) -> f64 {
        let w = &self.weights;
        let mut f = 0.0;
        #[allow(clippy::needless_range_loop)] // k is the stage, not just an index
        for k in 1..=self.nh {
            let r = &self.window[k - 1];
            let e = tips[k] - r.p;
            let q = q_at(x, q_hat, k);
            let eq = head(&q) - r.q;
            for i in 0..3 {
                f += w.q[i] * e[i] * e[i] + w.q[3 + i] * eq[i] * eq[i];
            }
        }
        for k in 0..self.nh {
            for axis in 0..NQ {
                let d = self.input_residual(k, axis, x, q_hat, u_prev);
                f += self.r_dof[axis] * d * d;
            }
        }
        f
    }

    /// `∇f(x)` into `out`; `pred` holds tips and Jacobians at `x`.
    pub fn gradient(
        &self,
        x: &[f64],
        q_hat: &Q<NQ>,
        u_prev: &Q<NQ>,
        pred: &Prediction<NQ>,
        out: &mut [f64],
    ) {
        self.tracking_gradient(x, q_hat, pred, out);
        let r_w = self.r_dof;
        for k in 0..self.nh {
            for axis in 0..NQ {
                let d = self.input_residual(k, axis, x, q_hat, u_prev);
                for &(s, cf) in &self.d_coef[k * NQ + axis] {
                    out[NQ * (s - 1) + axis] += 2.0 * r_w[axis] * cf * d;
                }
            }
        }
    }

    /// Gradient of the stage (tracking) terms alone into `out`: `∇f` minus
    /// the input part `2DᵀR(Dx + e)` = [`Self::input_hessian`]`·x +`
    /// [`Self::add_input_gradient_affine`].
    pub fn tracking_gradient(
        &self,
        x: &[f64],
        q_hat: &Q<NQ>,
        pred: &Prediction<NQ>,
        out: &mut [f64],
    ) {
        out.fill(0.0);
        for k in 1..=self.nh {
            let r = self.window[k - 1];
            let we = self.tip_weight(k, &pred.tip);
            let q = q_at(x, q_hat, k);
            let gq = 2.0 * (self.q_q * (head(&q) - r.q));
            for i in 0..3 {
                out[NQ * (k - 1) + i] += gq[i];
            }
            for m in pred.deps(k) {
                let gr = pred.jac(k, m).transpose() * we;
                for i in 0..NQ {
                    out[NQ * (m - 1) + i] += gr[i];
                }
            }
        }
    }

    /// `out += sign · 2DᵀR e(q̂, u₋₁, â)`: the part of the input gradient
    /// that does not depend on x.
    pub fn add_input_gradient_affine(
        &self,
        q_hat: &Q<NQ>,
        u_prev: &Q<NQ>,
        lag: &Q<NQ>,
        sign: f64,
        out: &mut [f64],
    ) {
        let r_w = self.r_dof;
        for k in 0..self.nh {
            for axis in 0..NQ {
                let e = self.affine(k, axis, q_hat, u_prev, lag);
                if e == 0.0 {
                    continue;
                }
                for &(s, cf) in &self.d_coef[k * NQ + axis] {
                    out[NQ * (s - 1) + axis] += sign * 2.0 * r_w[axis] * cf * e;
                }
            }
        }
    }

    /// Add the entries of `2DᵀRD` (upper triangle) to a P pattern.
    pub fn add_input_pattern(&self, pb: &mut PatternBuilder) {
        for (i, terms) in self.d_coef.iter().enumerate() {
            let axis = i % NQ;
            for &(sa, _) in terms {
                for &(sb, _) in terms {
                    let (r, c) = (NQ * (sa - 1) + axis, NQ * (sb - 1) + axis);
                    if r <= c {
                        pb.add(r, c);
                    }
                }
            }
        }
    }

    /// The constant input Hessian `2DᵀRD` (upper triangle) as values of `p`'s
    /// pattern, which must hold [`Self::add_input_pattern`]'s entries.
    pub fn input_hessian(&self, p: &Pattern) -> Vec<f64> {
        let mut vals = vec![0.0; p.matrix.nzval.len()];
        for (i, terms) in self.d_coef.iter().enumerate() {
            let axis = i % NQ;
            let rw = self.r_dof[axis];
            for &(sa, ca) in terms {
                for &(sb, cb) in terms {
                    let (r, c) = (NQ * (sa - 1) + axis, NQ * (sb - 1) + axis);
                    if r <= c {
                        vals[p.pos(r, c)] += 2.0 * rw * ca * cb;
                    }
                }
            }
        }
        vals
    }

    /// Gauss-Newton Hessian of the stage terms, `2 Σ_k (∂p_k)ᵀ Q_p ∂p_k +
    /// 2Q_q`, as stage-pair blocks (a ≤ b) `blocks[(a−1)·N + (b−1)]`,
    /// overwritten.
    pub fn gauss_newton_blocks(&self, pred: &Prediction<NQ>, blocks: &mut [Block<NQ>]) {
        let nh = self.nh;
        // Each stage's tip depends on its own q only (exact model): only
        // the diagonal blocks are ever written, so only they are zeroed
        // (zeroing all N² made the build O(N²)). Euler6's tips depend on
        // every earlier stage: all of them.
        let deps_n = pred.deps(nh);
        if deps_n.start() == deps_n.end() {
            for k in 1..=nh {
                blocks[(k - 1) * nh + (k - 1)] = Block::<NQ>::zeros();
            }
        } else {
            blocks.fill(Block::<NQ>::zeros());
        }
        for k in 1..=nh {
            let ms = pred.deps(k);
            for ma in ms.clone() {
                let ga = *pred.jac(k, ma);
                for mb in ms.clone() {
                    if mb < ma {
                        continue;
                    }
                    let gb = *pred.jac(k, mb);
                    blocks[(ma - 1) * nh + (mb - 1)] += 2.0 * ga.transpose() * self.q_p * gb;
                }
            }
            let mut top = blocks[(k - 1) * nh + (k - 1)].fixed_view_mut::<3, 3>(0, 0);
            top += 2.0 * self.q_q;
        }
    }

    /// The cost's tip weights `∂f/∂p_k` (k = 1..N) into `out[k − 1]`: what
    /// [`Self::add_tip_curvature`] weighs the fk Hessians with (a Lagrangian
    /// adds its multiplier terms to them first).
    pub fn tip_weights(&self, tips: &[Vector3<f64>], out: &mut [Vector3<f64>]) {
        for k in 1..=self.nh {
            out[k - 1] = self.tip_weight(k, tips);
        }
    }

    /// Exact model: add the fk curvature `Σ_i w_k[i] ∇²p_i(q_k)` to the
    /// diagonal block of each stage k, `w_k = weights[k − 1]`. With
    /// [`Self::tip_weights`] as weights, this plus the Gauss-Newton blocks is
    /// the exact Hessian of the stage terms.
    pub fn add_tip_curvature(
        &self,
        weights: &[Vector3<f64>],
        x: &[f64],
        q_hat: &Q<NQ>,
        blocks: &mut [Block<NQ>],
    ) {
        let nh = self.nh;
        for k in 1..=nh {
            let q = q_at(x, q_hat, k);
            let hs = sections::tip_hessians(&self.layout, &q);
            let wk = weights[k - 1];
            let blk = &mut blocks[(k - 1) * nh + (k - 1)];
            for i in 0..3 {
                *blk += wk[i] * hs[i];
            }
        }
    }
}
