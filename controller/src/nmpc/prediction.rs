//! Tip prediction over the horizon and its Jacobians with respect to the
//! decision vector `x = [q_1, …, q_N]` (`q_0 = q̂` is data), for a robot of
//! `NQ = 2n + 1` configuration entries.

use std::ops::RangeInclusive;

use nalgebra::{SMatrix, SVector, Vector3};
use sprout_common::scenario::PredictionModel;
use sprout_common::sections::{self, SectionLayout};

/// A configuration (or input) of the NMPC's robot.
pub(super) type Q<const NQ: usize> = SVector<f64, NQ>;
/// A task Jacobian `∂p/∂q` (3 × NQ).
pub(super) type Jac<const NQ: usize> = SMatrix<f64, 3, NQ>;
/// A stage block of the Hessian (NQ × NQ).
pub(super) type Block<const NQ: usize> = SMatrix<f64, NQ, NQ>;

/// `q_k` of the plan `x` (`q_0 = q̂`).
#[inline]
pub(super) fn q_at<const NQ: usize>(x: &[f64], q_hat: &Q<NQ>, k: usize) -> Q<NQ> {
    if k == 0 {
        *q_hat
    } else {
        Q::<NQ>::from_column_slice(&x[NQ * (k - 1)..NQ * k])
    }
}

/// The stages m whose configuration q_m the predicted tip p_k depends on:
/// only k for the exact model, 1..=k for euler6 (Euler-propagated tip).
pub(super) fn stage_deps(model: PredictionModel, k: usize) -> RangeInclusive<usize> {
    match model {
        PredictionModel::Exact => k..=k,
        PredictionModel::Euler6 => 1..=k,
    }
}

/// Where ∂p_k/∂q_m lives in the flat tip-Jacobian workspace.
fn jac_index(model: PredictionModel, nh: usize, k: usize, m: usize) -> usize {
    match model {
        PredictionModel::Exact => k - 1,
        PredictionModel::Euler6 => (k - 1) * nh + (m - 1),
    }
}

/// Predicted tips `p_k` (k = 0..=N) and `∂p_k/∂q_m` at one plan.
pub(super) struct Prediction<const NQ: usize> {
    model: PredictionModel,
    nh: usize,
    pub layout: SectionLayout,
    /// `tip[k] = p_k`; `tip[0]` is `p_hat` for euler6 (unused for exact).
    pub tip: Vec<Vector3<f64>>,
    /// ∂p_k/∂q_m, flat by `jac_index(k, m)`.
    tip_jac: Vec<Jac<NQ>>,
    /// fk(q̂): where the euler6 tip propagation starts.
    pub p_hat: Vector3<f64>,
    /// `q[k] = q_k` of the last evaluated plan (k = 0..=N, `q[0] = q̂`).
    pub q: Vec<Q<NQ>>,
}

impl<const NQ: usize> Prediction<NQ> {
    pub fn new(layout: SectionLayout, model: PredictionModel, nh: usize) -> Self {
        let jac_len = match model {
            PredictionModel::Exact => nh,
            PredictionModel::Euler6 => nh * nh,
        };
        Self {
            model,
            nh,
            layout,
            tip: vec![Vector3::zeros(); nh + 1],
            tip_jac: vec![Jac::<NQ>::zeros(); jac_len],
            p_hat: Vector3::zeros(),
            q: vec![Q::<NQ>::zeros(); nh + 1],
        }
    }

    /// The stages m with `∂p_k/∂q_m ≠ 0`.
    pub fn deps(&self, k: usize) -> RangeInclusive<usize> {
        stage_deps(self.model, k)
    }

    /// `∂p_k/∂q_m` (m in [`Self::deps`]`(k)`), as last evaluated.
    pub fn jac(&self, k: usize, m: usize) -> &Jac<NQ> {
        &self.tip_jac[jac_index(self.model, self.nh, k, m)]
    }

    /// Evaluate tip predictions (and with `with_jac` their Jacobians) at
    /// `x`. For euler6 the tip starts from `p_hat`.
    pub fn eval(&mut self, x: &[f64], q_hat: &Q<NQ>, with_jac: bool) {
        let nh = self.nh;
        let layout = self.layout;
        for k in 0..=nh {
            self.q[k] = q_at(x, q_hat, k);
        }
        match self.model {
            PredictionModel::Exact => {
                for k in 1..=nh {
                    let q = q_at(x, q_hat, k);
                    if with_jac {
                        let (p, j) = sections::tip_jacobian(&layout, &q);
                        self.tip[k] = p;
                        self.tip_jac[k - 1] = j;
                    } else {
                        self.tip[k] = sections::tip(&layout, &q);
                    }
                }
            }
            PredictionModel::Euler6 => {
                // p_k = p̂ + Σ_{j<k} J(q_j)(q_{j+1} − q_j)
                let jacobian = |q: &Q<NQ>| sections::tip_jacobian(&layout, q).1;
                self.tip[0] = self.p_hat;
                let mut prev_j = jacobian(q_hat);
                for k in 1..=nh {
                    let q_prev = q_at(x, q_hat, k - 1);
                    let q_k = q_at(x, q_hat, k);
                    let d = q_k - q_prev;
                    self.tip[k] = self.tip[k - 1] + prev_j * d;
                    if with_jac {
                        // ∂p_k/∂q_m = J(q_{m−1}) + [m ≤ k−1](T_m − J(q_m)),
                        // T_m[d](i,l) = Σ_c ∂²p_i/∂q_c∂q_l d_c, d = q_{m+1} − q_m.
                        for m in 1..=k {
                            let j_prev = jacobian(&q_at(x, q_hat, m - 1));
                            let mut g = j_prev;
                            if m < k {
                                let qm = q_at(x, q_hat, m);
                                let dm = q_at(x, q_hat, m + 1) - qm;
                                let h = sections::tip_hessians(&layout, &qm);
                                let jm = jacobian(&qm);
                                let mut t = Jac::<NQ>::zeros();
                                for i in 0..3 {
                                    let row = h[i] * dm;
                                    for l in 0..NQ {
                                        t[(i, l)] = row[l];
                                    }
                                }
                                g += t - jm;
                            }
                            self.tip_jac[jac_index(self.model, nh, k, m)] = g;
                        }
                    }
                    prev_j = jacobian(&q_k);
                }
            }
        }
    }
}
