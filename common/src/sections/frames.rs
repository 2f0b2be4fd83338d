//! The chain of section frames: each section's own transform and its
//! partials, composed base to tip.

use nalgebra::{Matrix3, SVector, Vector3};

use super::{MAX_SECTIONS, SectionLayout};
use crate::kinematics;

/// One section's own transform `T_i(ℓ, θ, φ)` and the pieces of its first
/// and second partials that the chain rule needs, all in the section's
/// base frame. Built from the Taylor-safe helpers of [`kinematics`]: finite
/// for every finite input, θ = 0 included.
#[derive(Debug, Clone, Copy)]
pub(super) struct Local {
    /// `R_i = Rz(φ)·Ry(θ)·Rz(−φ)`.
    pub(super) r: Matrix3<f64>,
    /// `t_i = kinematics::forward([ℓ, θ, φ])`.
    pub(super) t: Vector3<f64>,
    /// `∂t/∂θ`, `∂t/∂φ`.
    pub(super) t_th: Vector3<f64>,
    pub(super) t_ph: Vector3<f64>,
    /// `∂²t/∂θ²`, `∂²t/∂θ∂φ`, `∂²t/∂φ²`.
    pub(super) t_thth: Vector3<f64>,
    pub(super) t_thph: Vector3<f64>,
    pub(super) t_phph: Vector3<f64>,
    /// Bending axis `e_φ = Rz(φ)·e_y`: `∂R/∂θ = [e_φ]×·R`.
    pub(super) e_phi: Vector3<f64>,
    /// `e_ρ = Rz(φ)·e_x = −∂e_φ/∂φ`.
    pub(super) e_rho: Vector3<f64>,
}

impl Local {
    pub(super) fn new(l: f64, theta: f64, phi: f64) -> Self {
        let c = kinematics::versine_ratio(theta);
        let sc = kinematics::sinc(theta);
        let st = theta.sin();
        let (sp, cp) = phi.sin_cos();
        // 1 − cos θ = θ·c(θ), without the cancellation of `1.0 - cos`.
        let v = c.value * theta;
        let ct = 1.0 - v;
        #[rustfmt::skip]
        let r = Matrix3::new(
            1.0 - cp * cp * v, -cp * sp * v,      cp * st,
            -cp * sp * v,      1.0 - sp * sp * v, sp * st,
            -cp * st,          -sp * st,          ct,
        );
        Self {
            r,
            // the expressions of `kinematics::forward`, operation for operation
            t: Vector3::new(l * cp * c.value, l * sp * c.value, l * sc.value),
            t_th: Vector3::new(l * cp * c.d1, l * sp * c.d1, l * sc.d1),
            t_ph: Vector3::new(-l * sp * c.value, l * cp * c.value, 0.0),
            t_thth: Vector3::new(l * cp * c.d2, l * sp * c.d2, l * sc.d2),
            t_thph: Vector3::new(-l * sp * c.d1, l * cp * c.d1, 0.0),
            t_phph: Vector3::new(-l * cp * c.value, -l * sp * c.value, 0.0),
            e_phi: Vector3::new(-sp, cp, 0.0),
            e_rho: Vector3::new(cp, sp, 0.0),
        }
    }
}

/// `[ℓ_i, θ_i, φ_i]` of section `i`.
pub(super) fn section_q<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    i: usize,
) -> Vector3<f64> {
    Vector3::new(
        layout.length(i, q[0]),
        q[SectionLayout::theta_index(i)],
        q[SectionLayout::phi_index(i)],
    )
}

/// The chain of base frames up to section `k`: `rot[j]`, `org[j]` are the
/// rotation and origin of `T_1·…·T_{j−1}` (j = 0..=k), `local[j]` the
/// sections' own transforms (j < k).
pub(super) struct Frames {
    pub(super) rot: [Matrix3<f64>; MAX_SECTIONS],
    pub(super) org: [Vector3<f64>; MAX_SECTIONS],
    pub(super) local: [Option<Local>; MAX_SECTIONS],
}

impl Frames {
    pub(super) fn new<const NQ: usize>(
        layout: &SectionLayout,
        q: &SVector<f64, NQ>,
        k: usize,
    ) -> Self {
        debug_assert!(k < layout.sections());
        let mut f = Frames {
            rot: [Matrix3::identity(); MAX_SECTIONS],
            org: [Vector3::zeros(); MAX_SECTIONS],
            local: [None; MAX_SECTIONS],
        };
        for j in 0..k {
            let qj = section_q(layout, q, j);
            let loc = Local::new(qj[0], qj[1], qj[2]);
            f.org[j + 1] = f.org[j] + f.rot[j] * loc.t;
            f.rot[j + 1] = f.rot[j] * loc.r;
            f.local[j] = Some(loc);
        }
        f
    }

    /// World "angular velocities" of section `j < k`'s two angles: every
    /// world vector carried by the sections after `j` changes as
    /// `∂v/∂θ_j = ω_θ × v`, `∂v/∂φ_j = ω_φ × v`, with `ω_θ = R·e_φ` and
    /// `ω_φ = z_j − z_{j+1}` (`∂R/∂φ = [e_z − R e_z]×·R`).
    pub(super) fn omegas(&self, j: usize) -> (Vector3<f64>, Vector3<f64>) {
        let loc = self.local[j].as_ref().expect("section before k");
        let z = self.rot[j].column(2).into_owned();
        let m = self.rot[j + 1].column(2).into_owned();
        (self.rot[j] * loc.e_phi, z - m)
    }
}
