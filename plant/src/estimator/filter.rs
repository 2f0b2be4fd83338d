//! The filter's algebra (module docs of `estimator`): one estimate and
//! its covariance, moved forward by the motion model and updated by one
//! measurement. The bookkeeping of late and out-of-order measurements is
//! the parent's.

use nalgebra::{Matrix3, SMatrix, Vector3};
use sprout_common::sections::{
    MAX_DOF, SectionLayout, Shape, shape_body_point_jacobian, shape_tip_jacobian,
};

use super::Covariance;
use crate::sensors::Measurement;

#[derive(Debug, Clone, Copy)]
pub(super) struct Filter {
    pub(super) t: f64,
    pub(super) x: Shape,
    pub(super) p: Covariance,
    /// The actuators' rate deviation from the model's (zero for ideal
    /// inputs), its covariance with q (`c`, q by row) and its own (`a`).
    pub(super) d: Shape,
    pub(super) c: Covariance,
    pub(super) a: Covariance,
    /// Capture time of the newest accepted tip frame.
    pub(super) fix: f64,
}

/// The tuning and the robot the filter needs, fixed at construction.
#[derive(Debug, Clone)]
pub(super) struct Model {
    pub(super) layout: SectionLayout,
    /// Unmodelled rate variance per input and second.
    pub(super) q_rate: Shape,
    /// Lag τ per input (0: ideal, no actuator state) and the actuator
    /// deviation's noise intensity per second; `actuated` when any input
    /// has both.
    pub(super) tau: Shape,
    pub(super) q_act: Shape,
    pub(super) actuated: bool,
    pub(super) r_tip: f64,
    pub(super) r_len: f64,
    pub(super) gate: f64,
    pub(super) lost_after: f64,
    pub(super) max_tip_sigma: f64,
    pub(super) max_age: f64,
    pub(super) predict_to_now: bool,
    pub(super) q_min: Shape,
    pub(super) q_max: Shape,
}

impl Model {
    /// Move `f` forward to `t` by the model's motion `dq` over the span.
    pub(super) fn predict(&self, f: &mut Filter, dq: Shape, t: f64) {
        f.x += dq;
        let dt = t - f.t;
        if self.actuated {
            self.predict_actuators(f, dt);
        }
        for i in 0..MAX_DOF {
            f.p[(i, i)] += self.q_rate[i] * dt;
        }
        self.project(&mut f.x);
        f.t = t;
    }

    /// The actuator deviation over `dt`: `d ← e∘d`, `q += b∘d` with
    /// `e = exp(−dt/τ)`, `b = τ(1 − e)` (exact for ḋ = −d/τ + w), the
    /// covariances through the same transition `[[I, B], [0, E]]` plus the
    /// noise `w` integrated exactly over the span, so that one prediction
    /// over a span equals two over its halves (late frames re-fused in
    /// capture order give the in-order estimate).
    fn predict_actuators(&self, f: &mut Filter, dt: f64) {
        let tau = &self.tau;
        let e = Shape::from_fn(|i, _| {
            if tau[i] > 0.0 {
                (-dt / tau[i]).exp()
            } else {
                0.0
            }
        });
        let b = Shape::from_fn(|i, _| {
            if tau[i] > 0.0 {
                -tau[i] * (-dt / tau[i]).exp_m1()
            } else {
                0.0
            }
        });
        f.x += b.component_mul(&f.d);
        f.d = e.component_mul(&f.d);
        // B and E are diagonal: entry by entry, from the prior's C and A
        // (zero past the robot's entries).
        let (c0, a0) = (f.c, f.a);
        let n = self.layout.dof();
        for i in 0..n {
            for j in 0..n {
                f.p[(i, j)] += c0[(i, j)] * b[j] + c0[(j, i)] * b[i] + b[i] * a0[(i, j)] * b[j];
                f.c[(i, j)] = (c0[(i, j)] + b[i] * a0[(i, j)]) * e[j];
                f.a[(i, j)] = e[i] * a0[(i, j)] * e[j];
            }
            let (w, t) = (self.q_act[i], tau[i]);
            if w > 0.0 {
                // ∫ of the noise through the lag: d's, (q, d)'s and q's.
                let x = dt / t;
                let (one_e, one_e2) = (-(-x).exp_m1(), -(-2.0 * x).exp_m1());
                f.a[(i, i)] += w * t / 2.0 * one_e2;
                f.c[(i, i)] += w * t * t / 2.0 * one_e * one_e;
                f.p[(i, i)] += w * t * t * t * (x - 2.0 * one_e + one_e2 / 2.0);
            }
        }
    }

    /// Fuse one measurement at `f`'s time; false when the gate rejects it.
    pub(super) fn update(&self, f: &mut Filter, m: &Measurement) -> bool {
        match *m {
            Measurement::Tip { captured, p: z } => {
                let (p, j) = shape_tip_jacobian(&self.layout, &f.x);
                if !self.fuse_point(f, &p, &j, &z) {
                    return false;
                }
                f.fix = f.fix.max(captured);
            }
            Measurement::Marker { section, p: z, .. } => {
                let (p, j) = shape_body_point_jacobian(&self.layout, &f.x, section, 1.0);
                if !self.fuse_point(f, &p, &j, &z) {
                    return false;
                }
            }
            Measurement::Length { s: z, .. } => {
                let s = f.p[(0, 0)] + self.r_len;
                let nu = z - f.x[0];
                if nu * nu / s > self.gate {
                    return false;
                }
                let k = f.p.column(0) / s;
                f.x += k * nu;
                if self.actuated {
                    let (hp, hc) = (f.p.row(0).into_owned(), f.c.row(0).into_owned());
                    let k_a = hc.transpose() / s;
                    f.d += k_a * nu;
                    Self::update_joint(f, &hp, &hc, &k, &k_a);
                } else {
                    let mut ikh = Covariance::identity();
                    for i in 0..MAX_DOF {
                        ikh[(i, 0)] -= k[i];
                    }
                    f.p = ikh * f.p * ikh.transpose() + k * k.transpose() * self.r_len;
                }
            }
        }
        f.p = (f.p + f.p.transpose()) * 0.5;
        if self.actuated {
            f.a = (f.a + f.a.transpose()) * 0.5;
        }
        self.project(&mut f.x);
        true
    }

    /// The update of the joint covariance of q and the actuator states in
    /// the optimal-gain form, `P ← P − K_q H P`, `C ← C − K_q H C`, `A ← A −
    /// K_a H C` (the Joseph form reduces to it for the optimal gains; a
    /// third of its work, which matters in the re-fusion of a late frame),
    /// from the prior's `H P`, `H C`.
    fn update_joint<const R: usize>(
        f: &mut Filter,
        hp: &SMatrix<f64, R, MAX_DOF>,
        hc: &SMatrix<f64, R, MAX_DOF>,
        k_q: &SMatrix<f64, MAX_DOF, R>,
        k_a: &SMatrix<f64, MAX_DOF, R>,
    ) {
        f.p -= k_q * hp;
        f.a -= k_a * hc;
        f.c -= k_q * hc;
    }

    /// Fuse a tracked point `z` of prediction `p` and Jacobian `j` (tip or
    /// section end); false when the gate rejects it.
    fn fuse_point(
        &self,
        f: &mut Filter,
        p: &Vector3<f64>,
        j: &SMatrix<f64, 3, MAX_DOF>,
        z: &Vector3<f64>,
    ) -> bool {
        let pj = f.p * j.transpose();
        let s = j * pj + Matrix3::identity() * self.r_tip;
        let Some(s_inv) = s.try_inverse() else {
            return false;
        };
        let nu = z - p;
        if (nu.transpose() * s_inv * nu)[0] > self.gate {
            return false;
        }
        let k = pj * s_inv;
        f.x += k * nu;
        if self.actuated {
            let hc = j * f.c;
            let k_a = hc.transpose() * s_inv;
            f.d += k_a * nu;
            Self::update_joint(f, &pj.transpose(), &hc, &k, &k_a);
        } else {
            let ikh = Covariance::identity() - k * j;
            f.p = ikh * f.p * ikh.transpose() + k * k.transpose() * self.r_tip;
        }
        true
    }

    fn project(&self, x: &mut Shape) {
        for i in 0..self.layout.dof() {
            x[i] = x[i].clamp(self.q_min[i], self.q_max[i]);
        }
    }
}
