//! Constant-curvature kinematics of one growing section (SPEC §1).
//!
//! Convention (Webster & Jones 2010): `x = s cosφ c(θ)`, `y = s sinφ c(θ)`,
//! `z = s sc(θ)` with `c(θ) = (1 − cos θ)/θ` and `sc(θ) = sin θ / θ`. The
//! source report uses the mirror image (θ → −θ).
//!
//! Every function here is smooth on all of ℝ³ and never divides by a small θ:
//! below [`TAYLOR_SWITCH`] the helpers are evaluated from their Taylor series.

use nalgebra::{Matrix3, Vector3};

/// |θ| below which `c`, `sc` and their derivatives come from Taylor series.
///
/// At 0.1 the direct formulas lose at most ≈1e-16/θ³ ≈ 1e-13 in the second
/// derivatives, and the series (terms to θ¹⁵) is exact to rounding.
pub const TAYLOR_SWITCH: f64 = 0.1;

/// Number of series terms kept below the switch.
const TERMS: usize = 8;

/// `c(θ) = (1 − cos θ)/θ` and its first two derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Helper {
    pub value: f64,
    pub d1: f64,
    pub d2: f64,
}

/// `c(θ) = (1 − cos θ)/θ`, odd, `c(0) = 0`, with `c'` and `c''`.
pub fn versine_ratio(theta: f64) -> Helper {
    if theta.abs() < TAYLOR_SWITCH {
        // c = Σ_{n≥1} (−1)^{n+1} θ^{2n−1} / (2n)!
        let t2 = theta * theta;
        let (mut value, mut d1, mut d2) = (0.0, 0.0, 0.0);
        let mut fact = 2.0; // (2n)!
        let mut sign = 1.0;
        let mut pow_m2 = 1.0; // θ^{2n−3} for n ≥ 2 (unused at n = 1)
        let mut pow_m1; // θ^{2n−2}
        let mut pow = theta; // θ^{2n−1}
        pow_m1 = 1.0;
        for n in 1..=TERMS {
            let k = (2 * n - 1) as f64;
            value += sign * pow / fact;
            d1 += sign * k * pow_m1 / fact;
            if n >= 2 {
                d2 += sign * k * (k - 1.0) * pow_m2 / fact;
            }
            // advance
            pow_m2 = pow; // θ^{2n−1} becomes θ^{2(n+1)−3}
            pow_m1 *= t2;
            pow *= t2;
            sign = -sign;
            fact *= ((2 * n + 1) * (2 * n + 2)) as f64;
        }
        Helper { value, d1, d2 }
    } else {
        // c' = (θ sin θ − 1 + cos θ)/θ² = (sin θ − c)/θ and
        // c'' = (θ² cos θ − 2θ sin θ + 2(1 − cos θ))/θ³ = (cos θ − 2c')/θ:
        // the same closed forms, nested so that no θ² or θ³ is formed (they
        // overflow for |θ| ≳ 1.3e154 and gave ∞/∞ = NaN).
        let (s, c) = theta.sin_cos();
        let half = (0.5 * theta).sin();
        let value = 2.0 * half * half / theta;
        let d1 = (s - value) / theta;
        Helper {
            value,
            d1,
            d2: (c - 2.0 * d1) / theta,
        }
    }
}

/// `sc(θ) = sin θ / θ`, even, `sc(0) = 1`, with `sc'` and `sc''`.
pub fn sinc(theta: f64) -> Helper {
    if theta.abs() < TAYLOR_SWITCH {
        // sc = Σ_{n≥0} (−1)^n θ^{2n} / (2n+1)!
        let t2 = theta * theta;
        let (mut value, mut d1, mut d2) = (0.0, 0.0, 0.0);
        let mut fact = 1.0; // (2n+1)!
        let mut sign = 1.0;
        let mut pow = 1.0; // θ^{2n}
        let mut pow_m1 = 0.0; // θ^{2n−1}
        let mut pow_m2 = 0.0; // θ^{2n−2}
        for n in 0..TERMS {
            let k = (2 * n) as f64;
            value += sign * pow / fact;
            if n >= 1 {
                d1 += sign * k * pow_m1 / fact;
                d2 += sign * k * (k - 1.0) * pow_m2 / fact;
            }
            pow_m2 = pow;
            pow_m1 = if n == 0 { theta } else { pow_m1 * t2 };
            pow *= t2;
            sign = -sign;
            fact *= ((2 * n + 2) * (2 * n + 3)) as f64;
        }
        Helper { value, d1, d2 }
    } else {
        // sc' = (θ cos θ − sin θ)/θ² = (cos θ − sc)/θ and
        // sc'' = (−θ² sin θ − 2θ cos θ + 2 sin θ)/θ³ = −(sin θ + 2sc')/θ,
        // nested for the same reason as in `versine_ratio`.
        let (s, c) = theta.sin_cos();
        let value = s / theta;
        let d1 = (c - value) / theta;
        Helper {
            value,
            d1,
            d2: -(s + 2.0 * d1) / theta,
        }
    }
}

/// Tip position `p = fk(q)` (m).
pub fn forward(q: &Vector3<f64>) -> Vector3<f64> {
    let (s, theta, phi) = (q[0], q[1], q[2]);
    let c = versine_ratio(theta).value;
    let sc = sinc(theta).value;
    let (sp, cp) = phi.sin_cos();
    Vector3::new(s * cp * c, s * sp * c, s * sc)
}

/// Tip position and task Jacobian `J = ∂p/∂q` in one pass.
pub fn forward_jacobian(q: &Vector3<f64>) -> (Vector3<f64>, Matrix3<f64>) {
    let (s, theta, phi) = (q[0], q[1], q[2]);
    let c = versine_ratio(theta);
    let sc = sinc(theta);
    let (sp, cp) = phi.sin_cos();
    let p = Vector3::new(s * cp * c.value, s * sp * c.value, s * sc.value);
    #[rustfmt::skip]
    let j = Matrix3::new(
        cp * c.value, s * cp * c.d1, -s * sp * c.value,
        sp * c.value, s * sp * c.d1,  s * cp * c.value,
        sc.value,     s * sc.d1,      0.0,
    );
    (p, j)
}

/// Task Jacobian `J = ∂p/∂q` (3×3; columns s, θ, φ).
pub fn jacobian(q: &Vector3<f64>) -> Matrix3<f64> {
    forward_jacobian(q).1
}

/// Second derivatives: `[∇²x, ∇²y, ∇²z]`, each symmetric 3×3 over (s, θ, φ).
pub fn hessians(q: &Vector3<f64>) -> [Matrix3<f64>; 3] {
    let (s, theta, phi) = (q[0], q[1], q[2]);
    let c = versine_ratio(theta);
    let sc = sinc(theta);
    let (sp, cp) = phi.sin_cos();
    #[rustfmt::skip]
    let hx = Matrix3::new(
        0.0,            cp * c.d1,          -sp * c.value,
        cp * c.d1,      s * cp * c.d2,      -s * sp * c.d1,
        -sp * c.value,  -s * sp * c.d1,     -s * cp * c.value,
    );
    #[rustfmt::skip]
    let hy = Matrix3::new(
        0.0,            sp * c.d1,          cp * c.value,
        sp * c.d1,      s * sp * c.d2,      s * cp * c.d1,
        cp * c.value,   s * cp * c.d1,      -s * sp * c.value,
    );
    #[rustfmt::skip]
    let hz = Matrix3::new(
        0.0,     sc.d1,      0.0,
        sc.d1,   s * sc.d2,  0.0,
        0.0,     0.0,        0.0,
    );
    [hx, hy, hz]
}

/// Closed-form inverse kinematics.
///
/// Branch: `φ = atan2(y, x)` and `θ = 2·atan2(ρ, z) ∈ [0, 2π)`, ρ = √(x²+y²);
/// for targets with `z ≥ 0` this is θ ∈ [0, π]. The mirrored solution
/// (−θ, φ ± π) reaches the same tip. On the z axis φ is undefined and set to 0.
/// The arc length is the chord `‖p‖` divided by `sc(θ/2)` (chord = s·sc(θ/2)),
/// which is smooth through ρ → 0 (limit `s = z`).
pub fn inverse(p: &Vector3<f64>) -> Vector3<f64> {
    let rho = p.x.hypot(p.y);
    let phi = if rho > 0.0 { p.y.atan2(p.x) } else { 0.0 };
    let theta = 2.0 * rho.atan2(p.z);
    let chord = rho.hypot(p.z);
    let s = chord / sinc(0.5 * theta).value;
    Vector3::new(s, theta, phi)
}
