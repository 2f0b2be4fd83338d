//! Float helpers that keep NaN: `f64::max` drops it, so a norm or residual
//! built on it reads a NaN iterate as 0 (a NaN QP solution then passed as
//! solved and a NaN plan as converged).

/// The larger of a and b, NaN when either is.
pub(crate) fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

/// ‖v‖∞ (0 for an empty v), NaN when any entry is NaN.
pub(crate) fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |a, x| nan_max(a, x.abs()))
}
