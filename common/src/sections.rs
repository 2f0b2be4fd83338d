//! Multi-section robots (SPEC §7): `n` constant-curvature sections in
//! series, base to tip. Section i (0-based here) has length `ℓ_i`, bending
//! angle `θ_i` and plane angle `φ_i` in the frame at the end of section
//! i − 1; the proximal lengths are fixed, the distal one is the state `s`.
//!
//! Configuration `q = [s, θ_1, φ_1, …, θ_n, φ_n]` (dimension `2n + 1`).
//! Outside the controller's inner math a configuration travels as a
//! [`Shape`]: `MAX_DOF` entries, the ones past `2n + 1` zero. The math is
//! generic over the dimension `NQ = 2n + 1` so that the one-section robot
//! keeps its 3×3 code path: for `NQ = 3` every function here is exactly the
//! function of the same name in [`crate::kinematics`] (bit for bit).

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::kinematics;
use crate::types::Obstacle;

/// Most sections a robot may have (messages carry this many).
pub const MAX_SECTIONS: usize = 4;
/// Largest configuration dimension `2·MAX_SECTIONS + 1`.
pub const MAX_DOF: usize = 2 * MAX_SECTIONS + 1;

/// A configuration `q` or an input `u = q̇` of up to [`MAX_SECTIONS`]
/// sections, zero past the robot's `2n + 1` entries.
pub type Shape = SVector<f64, MAX_DOF>;

/// `q` (or `u`) of a one-section robot as a [`Shape`].
pub fn shape_from3(v: &Vector3<f64>) -> Shape {
    let mut q = Shape::zeros();
    q.fixed_rows_mut::<3>(0).copy_from(v);
    q
}

/// The first three entries `[s, θ_1, φ_1]`.
pub fn shape_head3(q: &Shape) -> Vector3<f64> {
    Vector3::new(q[0], q[1], q[2])
}

/// The robot's fixed geometry: how many sections, and the lengths of the
/// proximal ones (the distal length is the state `s`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SectionLayout {
    sections: usize,
    /// `ℓ_1 … ℓ_{n−1}`; unused entries zero.
    proximal: [f64; MAX_SECTIONS - 1],
}

/// Why a [`SectionLayout`] cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LayoutError {
    #[error(
        "{given} proximal lengths make {} sections, more than the {MAX_SECTIONS} supported",
        given + 1
    )]
    TooManySections { given: usize },
    #[error("proximal length {index} must be a finite number > 0, got {value}")]
    BadLength { index: usize, value: f64 },
}

impl Default for SectionLayout {
    fn default() -> Self {
        Self::SINGLE
    }
}

impl SectionLayout {
    /// Today's robot: one growing section (SPEC §1).
    pub const SINGLE: Self = Self {
        sections: 1,
        proximal: [0.0; MAX_SECTIONS - 1],
    };

    /// `proximal` = `ℓ_1 … ℓ_{n−1}` (n − 1 entries, each > 0).
    pub fn new(proximal: &[f64]) -> Result<Self, LayoutError> {
        if proximal.len() > MAX_SECTIONS - 1 {
            return Err(LayoutError::TooManySections {
                given: proximal.len(),
            });
        }
        let mut out = [0.0; MAX_SECTIONS - 1];
        for (index, &value) in proximal.iter().enumerate() {
            if !(value.is_finite() && value > 0.0) {
                return Err(LayoutError::BadLength { index, value });
            }
            out[index] = value;
        }
        Ok(Self {
            sections: proximal.len() + 1,
            proximal: out,
        })
    }

    /// Number of sections n (1..=[`MAX_SECTIONS`]).
    pub fn sections(&self) -> usize {
        self.sections
    }

    /// Configuration dimension `2n + 1`.
    pub fn dof(&self) -> usize {
        2 * self.sections + 1
    }

    /// `ℓ_1 … ℓ_{n−1}`.
    pub fn proximal(&self) -> &[f64] {
        &self.proximal[..self.sections - 1]
    }

    /// Length of section `i` (0-based) when the distal length is `s`.
    pub fn length(&self, i: usize, s: f64) -> f64 {
        if i + 1 == self.sections {
            s
        } else {
            self.proximal[i]
        }
    }

    /// Index of `θ_i` in q (section `i` 0-based).
    pub const fn theta_index(i: usize) -> usize {
        1 + 2 * i
    }

    /// Index of `φ_i` in q (section `i` 0-based).
    pub const fn phi_index(i: usize) -> usize {
        2 + 2 * i
    }
}

/// One section's own transform `T_i(ℓ, θ, φ)` and the pieces of its first
/// and second partials that the chain rule needs, all in the section's
/// base frame. Built from the Taylor-safe helpers of [`kinematics`]: finite
/// for every finite input, θ = 0 included.
#[derive(Debug, Clone, Copy)]
struct Local {
    /// `R_i = Rz(φ)·Ry(θ)·Rz(−φ)`.
    r: Matrix3<f64>,
    /// `t_i = kinematics::forward([ℓ, θ, φ])`.
    t: Vector3<f64>,
    /// `∂t/∂θ`, `∂t/∂φ`.
    t_th: Vector3<f64>,
    t_ph: Vector3<f64>,
    /// `∂²t/∂θ²`, `∂²t/∂θ∂φ`, `∂²t/∂φ²`.
    t_thth: Vector3<f64>,
    t_thph: Vector3<f64>,
    t_phph: Vector3<f64>,
    /// Bending axis `e_φ = Rz(φ)·e_y`: `∂R/∂θ = [e_φ]×·R`.
    e_phi: Vector3<f64>,
    /// `e_ρ = Rz(φ)·e_x = −∂e_φ/∂φ`.
    e_rho: Vector3<f64>,
}

impl Local {
    fn new(l: f64, theta: f64, phi: f64) -> Self {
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
fn section_q<const NQ: usize>(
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
struct Frames {
    rot: [Matrix3<f64>; MAX_SECTIONS],
    org: [Vector3<f64>; MAX_SECTIONS],
    local: [Option<Local>; MAX_SECTIONS],
}

impl Frames {
    fn new<const NQ: usize>(layout: &SectionLayout, q: &SVector<f64, NQ>, k: usize) -> Self {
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
    fn omegas(&self, j: usize) -> (Vector3<f64>, Vector3<f64>) {
        let loc = self.local[j].as_ref().expect("section before k");
        let z = self.rot[j].column(2).into_owned();
        let m = self.rot[j + 1].column(2).into_owned();
        (self.rot[j] * loc.e_phi, z - m)
    }
}

/// Where a pair's second derivative goes: both (a, b) and (b, a).
fn set_pair<const NQ: usize>(
    h: &mut [SMatrix<f64, NQ, NQ>; 3],
    a: usize,
    b: usize,
    v: &Vector3<f64>,
) {
    for (c, hc) in h.iter_mut().enumerate() {
        hc[(a, b)] = v[c];
        hc[(b, a)] = v[c];
    }
}

/// Point `b` of section `k` at σ, its Jacobian `∂b/∂q` and (when `hess`
/// is given) its Hessians, exactly (SPEC §7).
///
/// With `o_j`, `R̄_j` the base frame of section j and `U_j = b − o_{j+1}`:
/// for j < k, `∂b/∂θ_j = R̄_j ∂t_j/∂θ + ω_θ × U_j` and
/// `∂b/∂φ_j = R̄_j ∂t_j/∂φ + ω_φ × U_j` ([`Frames::omegas`]); section k's
/// own columns are `R̄_k` times [`kinematics::body_jacobian`]'s (`s` only
/// when k is the distal section). Second derivatives: a pair (a, b) with
/// a of section i < j, b of section j, is `ω_a × ∂b/∂q_b` (angle a turns
/// everything after section i rigidly); within a section j < k the closed
/// forms below; within section k `R̄_k` times
/// [`kinematics::body_hessians`]'s. No allocation: fixed-size arrays of
/// [`MAX_SECTIONS`] frames.
fn point_derivatives<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    k: usize,
    sigma: f64,
    mut hess: Option<&mut [SMatrix<f64, NQ, NQ>; 3]>,
) -> (Vector3<f64>, SMatrix<f64, 3, NQ>) {
    let n = (NQ - 1) / 2;
    debug_assert!(k < n);
    let distal = k + 1 == n;
    let fr = Frames::new(layout, q, k);
    let ra = fr.rot[k];
    let qk = section_q(layout, q, k);
    let qs = Vector3::new(sigma * qk[0], sigma * qk[1], qk[2]);
    let (f, jl) = kinematics::forward_jacobian(&qs);
    let p = fr.org[k] + ra * f;

    let mut jac = SMatrix::<f64, 3, NQ>::zeros();
    let (ik_th, ik_ph) = (SectionLayout::theta_index(k), SectionLayout::phi_index(k));
    // Section k's own columns (kinematics::body_jacobian: s, θ scaled by σ).
    jac.set_column(ik_th, &(ra * jl.column(1) * sigma));
    jac.set_column(ik_ph, &(ra * jl.column(2)));
    if distal {
        jac.set_column(0, &(ra * jl.column(0) * sigma));
    }
    if let Some(h) = hess.as_deref_mut() {
        for hc in h.iter_mut() {
            hc.fill(0.0);
        }
        // Section k's own block: R̄_k · kinematics::body_hessians.
        let hl = kinematics::hessians(&qs);
        let scale = [sigma, sigma, 1.0];
        let index = [0, ik_th, ik_ph];
        for a in 0..3 {
            for b in a..3 {
                if !distal && (a == 0 || b == 0) {
                    continue;
                }
                let local = Vector3::new(hl[0][(a, b)], hl[1][(a, b)], hl[2][(a, b)]);
                set_pair(h, index[a], index[b], &(ra * local * (scale[a] * scale[b])));
            }
        }
    }
    // ω of every upstream column (by q index).
    let mut omega = [Vector3::zeros(); NQ];
    for j in 0..k {
        let loc = fr.local[j].as_ref().expect("upstream section");
        let (w_th, w_ph) = fr.omegas(j);
        let u = p - fr.org[j + 1];
        let (it, ip) = (SectionLayout::theta_index(j), SectionLayout::phi_index(j));
        let wu_th = w_th.cross(&u);
        let wu_ph = w_ph.cross(&u);
        jac.set_column(it, &(fr.rot[j] * loc.t_th + wu_th));
        jac.set_column(ip, &(fr.rot[j] * loc.t_ph + wu_ph));
        omega[it] = w_th;
        omega[ip] = w_ph;
        if let Some(h) = hess.as_deref_mut() {
            // ∂²R/∂θ² = [e_φ]×²R, ∂²R/∂θ∂φ = ([−e_ρ]× + [e_φ]×[Ω]×)R and
            // ∂²R/∂φ² = ([−e_z × m]× + [Ω]×²)R with Ω = e_z − m, m = R e_z,
            // applied to the rest of the chain (R·w = U in the base frame),
            // everything rotated to the world by R̄_j.
            let z = fr.rot[j].column(2).into_owned();
            let m = fr.rot[j + 1].column(2).into_owned();
            let e_rho = fr.rot[j] * loc.e_rho;
            let h_thth = fr.rot[j] * loc.t_thth + w_th.cross(&wu_th);
            let h_thph = fr.rot[j] * loc.t_thph - e_rho.cross(&u) + w_th.cross(&wu_ph);
            let h_phph = fr.rot[j] * loc.t_phph - z.cross(&m).cross(&u) + w_ph.cross(&wu_ph);
            set_pair(h, it, it, &h_thth);
            set_pair(h, it, ip, &h_thph);
            set_pair(h, ip, ip, &h_phph);
        }
    }
    if let Some(h) = hess {
        // Pairs from different sections i < j ≤ k: ω_a × ∂b/∂q_b.
        for (a, w) in omega.iter().enumerate().take(2 * k + 1).skip(1) {
            let after = 2 * ((a - 1) / 2) + 3; // first column of the next section
            for b in after..=2 * k + 2 {
                set_pair(h, a, b, &w.cross(&jac.column(b).into_owned()));
            }
            if distal {
                set_pair(h, a, 0, &w.cross(&jac.column(0).into_owned()));
            }
        }
    }
    (p, jac)
}
/// Tip position `p = fk(q)` (m): the translation of `T_1·…·T_n`.
pub fn tip<const NQ: usize>(layout: &SectionLayout, q: &SVector<f64, NQ>) -> Vector3<f64> {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        return kinematics::forward(&Vector3::new(q[0], q[1], q[2]));
    }
    body_point(layout, q, layout.sections() - 1, 1.0)
}

/// Point of section `i`'s centreline at `σ ∈ [0, 1]` along it (SPEC §6 for
/// each section): section i's own arc `fk([σℓ_i, σθ_i, φ_i])` placed by
/// `T_1·…·T_{i−1}`. `σ = 1` of section i is `σ = 0` of section i + 1.
pub fn body_point<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    section: usize,
    sigma: f64,
) -> Vector3<f64> {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        return kinematics::body_point(&Vector3::new(q[0], q[1], q[2]), sigma);
    }
    let fr = Frames::new(layout, q, section);
    let qk = section_q(layout, q, section);
    fr.org[section] + fr.rot[section] * kinematics::body_point(&qk, sigma)
}

/// [`tip`] of a [`Shape`] (the layout says how many entries are used).
pub fn shape_tip(layout: &SectionLayout, q: &Shape) -> Vector3<f64> {
    match layout.sections() {
        1 => tip::<3>(layout, &q.fixed_rows::<3>(0).into_owned()),
        2 => tip::<5>(layout, &q.fixed_rows::<5>(0).into_owned()),
        3 => tip::<7>(layout, &q.fixed_rows::<7>(0).into_owned()),
        _ => tip::<9>(layout, q),
    }
}

/// [`body_point`] of a [`Shape`].
pub fn shape_body_point(
    layout: &SectionLayout,
    q: &Shape,
    section: usize,
    sigma: f64,
) -> Vector3<f64> {
    match layout.sections() {
        1 => body_point::<3>(layout, &q.fixed_rows::<3>(0).into_owned(), section, sigma),
        2 => body_point::<5>(layout, &q.fixed_rows::<5>(0).into_owned(), section, sigma),
        3 => body_point::<7>(layout, &q.fixed_rows::<7>(0).into_owned(), section, sigma),
        _ => body_point::<9>(layout, q, section, sigma),
    }
}

/// Tip and task Jacobian `J = ∂p/∂q` (3 × NQ).
pub fn tip_jacobian<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
) -> (Vector3<f64>, SMatrix<f64, 3, NQ>) {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let (p, j) = kinematics::forward_jacobian(&Vector3::new(q[0], q[1], q[2]));
        return (p, SMatrix::from_column_slice(j.as_slice()));
    }
    point_derivatives(layout, q, layout.sections() - 1, 1.0, None)
}

/// `[∇²x, ∇²y, ∇²z]` of the tip, each symmetric NQ × NQ.
pub fn tip_hessians<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
) -> [SMatrix<f64, NQ, NQ>; 3] {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let h = kinematics::hessians(&Vector3::new(q[0], q[1], q[2]));
        return h.map(|h| SMatrix::from_column_slice(h.as_slice()));
    }
    let mut h = [SMatrix::zeros(); 3];
    point_derivatives(layout, q, layout.sections() - 1, 1.0, Some(&mut h));
    h
}

/// `∂b/∂q` of section `section`'s centreline point at fixed σ (3 × NQ;
/// zero columns for the sections past it, and for `s` unless `section` is
/// the distal one).
pub fn body_jacobian<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    section: usize,
    sigma: f64,
) -> SMatrix<f64, 3, NQ> {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let j = kinematics::body_jacobian(&Vector3::new(q[0], q[1], q[2]), sigma);
        return SMatrix::from_column_slice(j.as_slice());
    }
    point_derivatives(layout, q, section, sigma, None).1
}

/// `[∇²b_x, ∇²b_y, ∇²b_z]` of section `section`'s point at fixed σ, each
/// symmetric NQ × NQ.
pub fn body_hessians<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    section: usize,
    sigma: f64,
) -> [SMatrix<f64, NQ, NQ>; 3] {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let h = kinematics::body_hessians(&Vector3::new(q[0], q[1], q[2]), sigma);
        return h.map(|h| SMatrix::from_column_slice(h.as_slice()));
    }
    let mut h = [SMatrix::zeros(); 3];
    point_derivatives(layout, q, section, sigma, Some(&mut h));
    h
}

/// `∂b/∂σ` of section `section` at σ (world frame; length `ℓ_i`).
pub fn body_tangent<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    section: usize,
    sigma: f64,
) -> Vector3<f64> {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        return kinematics::body_tangent(&Vector3::new(q[0], q[1], q[2]), sigma);
    }
    let fr = Frames::new(layout, q, section);
    fr.rot[section] * kinematics::body_tangent(&section_q(layout, q, section), sigma)
}

/// `∂/∂q (∂b/∂σ)` of section `section` at fixed σ (3 × NQ).
pub fn body_tangent_jacobian<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    section: usize,
    sigma: f64,
) -> SMatrix<f64, 3, NQ> {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let j = kinematics::body_tangent_jacobian(&Vector3::new(q[0], q[1], q[2]), sigma);
        return SMatrix::from_column_slice(j.as_slice());
    }
    // ∂b/∂σ = R̄_k·τ_k(σ): section k's own columns are R̄_k times
    // kinematics::body_tangent_jacobian's, an upstream angle a turns it as
    // ω_a × (∂b/∂σ) (see `Frames::omegas`).
    let k = section;
    let fr = Frames::new(layout, q, k);
    let ra = fr.rot[k];
    let qk = section_q(layout, q, k);
    let tangent = ra * kinematics::body_tangent(&qk, sigma);
    let jl = kinematics::body_tangent_jacobian(&qk, sigma);
    let mut jac = SMatrix::<f64, 3, NQ>::zeros();
    jac.set_column(SectionLayout::theta_index(k), &(ra * jl.column(1)));
    jac.set_column(SectionLayout::phi_index(k), &(ra * jl.column(2)));
    if k + 1 == layout.sections() {
        jac.set_column(0, &(ra * jl.column(0)));
    }
    for j in 0..k {
        let (w_th, w_ph) = fr.omegas(j);
        jac.set_column(SectionLayout::theta_index(j), &w_th.cross(&tangent));
        jac.set_column(SectionLayout::phi_index(j), &w_ph.cross(&tangent));
    }
    jac
}

/// The point of the whole body centreline (every section) nearest to a
/// point `c`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SectionClosest {
    /// Section (0-based) of the nearest point.
    pub section: usize,
    /// Arc parameter within that section, σ* ∈ [0, 1].
    pub sigma: f64,
    /// The nearest point (world frame).
    pub point: Vector3<f64>,
    /// `‖point − c‖`.
    pub distance: f64,
    /// `∂²/∂σ² ‖b(σ) − c‖` at σ* when σ* is interior to its section (as in
    /// [`kinematics::BodyClosest`]), else 0.
    pub d2_sigma: f64,
}

/// Exact nearest point of the body centreline to `c`: each section's own
/// [`kinematics::closest_body_point`] in that section's base frame, the
/// smallest distance wins (ties: the more proximal section).
pub fn closest_body_point<const NQ: usize>(
    layout: &SectionLayout,
    q: &SVector<f64, NQ>,
    c: &Vector3<f64>,
) -> SectionClosest {
    debug_assert_eq!(NQ, layout.dof());
    if NQ == 3 {
        let b = kinematics::closest_body_point(&Vector3::new(q[0], q[1], q[2]), c);
        return SectionClosest {
            section: 0,
            sigma: b.sigma,
            point: b.point,
            distance: b.distance,
            d2_sigma: b.d2_sigma,
        };
    }
    let n = layout.sections();
    let fr = Frames::new(layout, q, n - 1);
    let mut best: Option<SectionClosest> = None;
    for i in 0..n {
        let c_local = fr.rot[i].transpose() * (c - fr.org[i]);
        let b = kinematics::closest_body_point(&section_q(layout, q, i), &c_local);
        let point = fr.org[i] + fr.rot[i] * b.point;
        let cand = SectionClosest {
            section: i,
            sigma: b.sigma,
            point,
            distance: (point - c).norm(),
            // invariant under the section's rigid placement
            d2_sigma: b.d2_sigma,
        };
        if best.is_none_or(|bst| cand.distance < bst.distance) {
            best = Some(cand);
        }
    }
    best.expect("at least one section")
}

/// Call `$f::<NQ>` on the first `2n + 1` entries of a [`Shape`].
macro_rules! dispatch {
    ($layout:expr, $q:expr, |$v:ident| $body:expr) => {
        match $layout.sections() {
            1 => {
                let $v = &$q.fixed_rows::<3>(0).into_owned();
                $body
            }
            2 => {
                let $v = &$q.fixed_rows::<5>(0).into_owned();
                $body
            }
            3 => {
                let $v = &$q.fixed_rows::<7>(0).into_owned();
                $body
            }
            _ => {
                let $v: &SVector<f64, 9> = $q;
                $body
            }
        }
    };
}

/// Copy a 3 × NQ matrix into a 3 × [`MAX_DOF`] one (zero columns past NQ).
fn pad_columns<const NQ: usize>(j: &SMatrix<f64, 3, NQ>) -> SMatrix<f64, 3, MAX_DOF> {
    let mut out = SMatrix::<f64, 3, MAX_DOF>::zeros();
    out.fixed_columns_mut::<NQ>(0).copy_from(j);
    out
}

/// [`tip_jacobian`] of a [`Shape`]: the tip and `∂p/∂q`, zero columns past
/// the robot's `2n + 1`.
pub fn shape_tip_jacobian(
    layout: &SectionLayout,
    q: &Shape,
) -> (Vector3<f64>, SMatrix<f64, 3, MAX_DOF>) {
    dispatch!(layout, q, |v| {
        let (p, j) = tip_jacobian(layout, v);
        (p, pad_columns(&j))
    })
}

/// [`closest_body_point`] of a [`Shape`].
pub fn shape_closest_body_point(
    layout: &SectionLayout,
    q: &Shape,
    c: &Vector3<f64>,
) -> SectionClosest {
    dispatch!(layout, q, |v| closest_body_point(layout, v, c))
}

/// Smallest dense body clearance (SPEC §6, the measure of
/// [`crate::types::body_clearance`]) of every section over `obstacles`
/// (m; < 0 inside): for each obstacle, `‖b(σ) − c‖ − (r + r_body)` at
/// σ = i/[`crate::types::BODY_CLEARANCE_INTERVALS`] (i = 0..=256) of every
/// section, and the tip's `‖p − c‖ − (r + r_tip)`. `None` without
/// obstacles. For one section exactly [`crate::types::body_clearance`].
pub fn shape_body_clearance(
    layout: &SectionLayout,
    q: &Shape,
    obstacles: &[Obstacle],
    body_radius: f64,
    tip_radius: f64,
) -> Option<f64> {
    if layout.sections() == 1 {
        return crate::types::body_clearance(&shape_head3(q), obstacles, body_radius, tip_radius);
    }
    if obstacles.is_empty() {
        return None;
    }
    dispatch!(layout, q, |v| {
        let n = layout.sections();
        let fr = Frames::new(layout, v, n - 1);
        let sections: [Vector3<f64>; MAX_SECTIONS] = std::array::from_fn(|i| {
            if i < n {
                section_q(layout, v, i)
            } else {
                Vector3::zeros()
            }
        });
        let tip = fr.org[n - 1] + fr.rot[n - 1] * kinematics::forward(&sections[n - 1]);
        let steps = crate::types::BODY_CLEARANCE_INTERVALS;
        obstacles
            .iter()
            .map(|o| {
                let c = o.center_vector();
                let mut worst = o.clearance(&tip, tip_radius);
                for (i, qi) in sections.iter().enumerate().take(n) {
                    for m in 0..=steps {
                        let sigma = m as f64 / steps as f64;
                        let b = fr.org[i] + fr.rot[i] * kinematics::body_point(qi, sigma);
                        worst = worst.min((b - c).norm() - o.radius - body_radius);
                    }
                }
                worst
            })
            .reduce(f64::min)
    })
}
