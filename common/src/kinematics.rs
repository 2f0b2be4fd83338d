//! Constant-curvature kinematics of one growing section (docs/model.md §1).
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
    /// The function's value.
    pub value: f64,
    /// Its first derivative in θ.
    pub d1: f64,
    /// Its second derivative in θ.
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

/// Point `b(σ; q) = fk([σ·s, σ·θ, φ])` of the body centreline (docs/model.md §6);
/// `σ = 0` is the fixed base (the origin), `σ = 1` the tip.
pub fn body_point(q: &Vector3<f64>, sigma: f64) -> Vector3<f64> {
    forward(&Vector3::new(sigma * q[0], sigma * q[1], q[2]))
}

/// `∂b(σ; q)/∂q` at fixed σ: the task Jacobian at `[σs, σθ, φ]` with its
/// s and θ columns scaled by σ.
pub fn body_jacobian(q: &Vector3<f64>, sigma: f64) -> Matrix3<f64> {
    let mut j = jacobian(&Vector3::new(sigma * q[0], sigma * q[1], q[2]));
    for r in 0..3 {
        j[(r, 0)] *= sigma;
        j[(r, 1)] *= sigma;
    }
    j
}

/// `[∇²b_x, ∇²b_y, ∇²b_z]` of `b(σ; q)` over q at fixed σ.
pub fn body_hessians(q: &Vector3<f64>, sigma: f64) -> [Matrix3<f64>; 3] {
    let scale = Matrix3::from_diagonal(&Vector3::new(sigma, sigma, 1.0));
    hessians(&Vector3::new(sigma * q[0], sigma * q[1], q[2])).map(|h| scale * h * scale)
}

/// Unit tangent `t(σ)` of the centreline (`∂b/∂σ = s·t`) and the in-plane
/// normal `n(σ)` (`∂²b/∂σ² = s·θ·n`), both at bending angle `α = σθ`.
fn arc_frame(q: &Vector3<f64>, sigma: f64) -> (Vector3<f64>, Vector3<f64>) {
    let (sa, ca) = (sigma * q[1]).sin_cos();
    let (sp, cp) = q[2].sin_cos();
    (
        Vector3::new(sa * cp, sa * sp, ca),
        Vector3::new(ca * cp, ca * sp, -sa),
    )
}

/// The point of the body centreline nearest to a point `c` (docs/model.md §6).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyClosest {
    /// Arc parameter of the nearest point, σ* ∈ [0, 1].
    pub sigma: f64,
    /// `b(σ*; q)`.
    pub point: Vector3<f64>,
    /// `‖b(σ*; q) − c‖`.
    pub distance: f64,
    /// `∂²/∂σ² ‖b(σ; q) − c‖` at σ* when σ* is interior (0 < σ* < 1; the
    /// envelope correction of the distance's Hessian), else 0.
    pub d2_sigma: f64,
}

/// Exact nearest point of the centreline `σ ↦ b(σ; q)`, σ ∈ [0, 1], to `c`.
///
/// One constant-curvature section lies on a circle (a line at θ = 0) in
/// the plane of `ẑ` and `e = (cos φ, sin φ, 0)`. With `c`'s in-plane
/// coordinates `c_e = c·e`, `c_z`, the squared distance along the arc is
/// `A − 2(s/θ²)·(v_e cos α + v_z sin α)` in the bending angle `α = σθ`,
/// where `v = (s − θc_e, θc_z)` (no division by θ: `v` is the direction
/// from the circle's centre toward c, scaled by θ). It is smallest at
/// `α* = atan2(v_z, v_e) + 2πk`; the nearest point is the candidate of
/// those inside `[0, θ]` (or `[θ, 0]`) or an end of the arc, whichever is
/// nearest. At θ → 0 `α*/θ → c_z/s`, the projection onto the straight
/// body. Exact to rounding (no sampling, no iteration), finite for every
/// finite q.
pub fn closest_body_point(q: &Vector3<f64>, c: &Vector3<f64>) -> BodyClosest {
    use std::f64::consts::TAU;
    let (s, theta) = (q[0], q[1]);
    let at = |sigma: f64| {
        let point = body_point(q, sigma);
        BodyClosest {
            sigma,
            point,
            distance: (point - c).norm(),
            d2_sigma: 0.0,
        }
    };
    let mut best = at(0.0);
    let tip = at(1.0);
    if tip.distance < best.distance {
        best = tip;
    }
    let (sp, cp) = q[2].sin_cos();
    let c_e = c.x * cp + c.y * sp;
    let (v_e, v_z) = (s - theta * c_e, theta * c.z);
    if s.is_nan() || s <= 0.0 || (v_e == 0.0 && v_z == 0.0) {
        // No body, or c on the circle's axis: every point as near.
        return best;
    }
    let interior = |sigma: f64, best: &mut BodyClosest| {
        if sigma.is_nan() || sigma <= 0.0 || sigma >= 1.0 {
            return;
        }
        let mut cand = at(sigma);
        if cand.distance < best.distance {
            if cand.distance > 0.0 {
                // F = ‖r‖: F'' = (f'' − F'²)/F with F' = 0 at the minimum,
                // f'' = s² + sθ·n(σ)·r.
                let (_, n) = arc_frame(q, sigma);
                let r = cand.point - c;
                cand.d2_sigma = ((s * s + s * theta * n.dot(&r)) / cand.distance).max(0.0);
            }
            *best = cand;
        }
    };
    let alpha0 = v_z.atan2(v_e);
    if theta.abs() < 1e-9 {
        // α*/θ to first order: the projection onto the straight body.
        interior(c.z / s, &mut best);
        return best;
    }
    let (lo, hi) = if theta > 0.0 {
        (0.0, theta)
    } else {
        (theta, 0.0)
    };
    let first = ((lo - alpha0) / TAU).ceil() as i64;
    let last = ((hi - alpha0) / TAU).floor() as i64;
    for k in first..=last.min(first + 64) {
        interior((alpha0 + k as f64 * TAU) / theta, &mut best);
    }
    best
}

/// `∂/∂q (∂b/∂σ)` at fixed σ (columns s, θ, φ), for the envelope correction
/// of the body distance's Hessian.
pub fn body_tangent_jacobian(q: &Vector3<f64>, sigma: f64) -> Matrix3<f64> {
    let (t, n) = arc_frame(q, sigma);
    let s = q[0];
    let sa = (sigma * q[1]).sin();
    let (sp, cp) = q[2].sin_cos();
    let dphi = Vector3::new(-sa * sp, sa * cp, 0.0) * s;
    Matrix3::from_columns(&[t, n * (s * sigma), dphi])
}

/// `∂b/∂σ = s·t(σ)`.
pub fn body_tangent(q: &Vector3<f64>, sigma: f64) -> Vector3<f64> {
    arc_frame(q, sigma).0 * q[0]
}
