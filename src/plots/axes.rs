//! Axis ranges (data extents, where bound lines go) and tick and value
//! labels.

use std::f64::consts::PI;
use std::ops::Range;

/// Smallest and largest finite value, if any.
pub(super) fn extent(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// `[lo, hi]` padded by `frac` of its span; a flat or empty extent gets a
/// span of its own so the axis never degenerates.
pub(super) fn padded((lo, hi): (f64, f64), frac: f64) -> Range<f64> {
    let span = hi - lo;
    if span > 1e-12 * (1.0 + lo.abs().max(hi.abs())) {
        (lo - frac * span)..(hi + frac * span)
    } else {
        let half = (0.1 * lo.abs()).max(1e-3);
        (lo - half)..(hi + half)
    }
}

/// Where a bound line sits relative to the plotted y-range.
#[derive(Clone, Copy, PartialEq)]
pub(super) enum BoundPlace {
    Shown,
    Above,
    Below,
}

/// Widest axis (in data spans) that still shows both bounds with the data.
const BOTH_BOUNDS_MAX_ZOOM: f64 = 5.0;
/// Widest axis (in data spans) that shows one bound with the data.
const ONE_BOUND_MAX_ZOOM: f64 = 3.0;

/// The y-extent of a panel: the data, widened to its finite bounds unless
/// that would squash the data (then a bound is reported as off scale
/// instead of drawn). Both bounds are shown if the axis stays within
/// [`BOTH_BOUNDS_MAX_ZOOM`] data spans, else the nearer one if it alone
/// stays within [`ONE_BOUND_MAX_ZOOM`]; flat data always shows them.
pub(super) fn y_extent(
    data: Option<(f64, f64)>,
    bounds: [f64; 2],
) -> ((f64, f64), [Option<BoundPlace>; 2]) {
    let finite = extent(bounds);
    let Some((dlo, dhi)) = data.or(finite) else {
        return ((-1.0, 1.0), [None, None]);
    };
    let span = dhi - dlo;
    let widened = |b: f64| (dhi.max(b) - dlo.min(b)) / span;
    let off = |b: f64| {
        if b > dhi {
            BoundPlace::Above
        } else {
            BoundPlace::Below
        }
    };
    let mut places = bounds.map(|b| b.is_finite().then(|| off(b)));
    let show_all = match finite {
        None => false,
        Some((flo, fhi)) => {
            span < 1e-9 || (dhi.max(fhi) - dlo.min(flo)) <= BOTH_BOUNDS_MAX_ZOOM * span
        }
    };
    if show_all {
        places = bounds.map(|b| b.is_finite().then_some(BoundPlace::Shown));
    } else {
        // The nearer finite bound, if it alone fits.
        let nearer = (0..2)
            .filter(|&i| bounds[i].is_finite())
            .min_by(|&i, &j| widened(bounds[i]).total_cmp(&widened(bounds[j])));
        if let Some(i) = nearer.filter(|&i| widened(bounds[i]) <= ONE_BOUND_MAX_ZOOM) {
            places[i] = Some(BoundPlace::Shown);
        }
    }
    let (mut lo, mut hi) = (dlo, dhi);
    for (b, place) in bounds.iter().zip(places) {
        if place == Some(BoundPlace::Shown) {
            lo = lo.min(*b);
            hi = hi.max(*b);
        }
    }
    ((lo, hi), places)
}

/// A tick label: the shortest form of `v` to 1e-9, a true minus sign and
/// no negative zero.
pub(super) fn fmt_tick(v: &f64) -> String {
    let r = (v * 1e9).round() / 1e9;
    let r = if r == 0.0 { 0.0 } else { r };
    format!("{r}").replace('-', "−")
}

/// Three significant digits, no trailing zeros, and `π/n` where it is one.
pub(super) fn fmt_value(v: f64) -> String {
    for n in [1.0, 2.0, 4.0, 5.0, 10.0, 20.0] {
        if (v.abs() - PI / n).abs() < 1e-9 {
            let sign = if v < 0.0 { "−" } else { "" };
            return if n == 1.0 {
                format!("{sign}π")
            } else {
                format!("{sign}π/{n}")
            };
        }
    }
    let s = format!("{:.3}", v);
    let s = s.trim_end_matches('0').trim_end_matches('.');
    let s = if s == "-0" { "0" } else { s };
    s.replace('-', "−")
}
