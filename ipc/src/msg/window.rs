//! The reference over the controller's horizon.

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::Vector3;
use sprout_common::ReferencePoint;
use sprout_common::scenario::MAX_HORIZON;

use super::{Message, Topic};

/// The reference over the controller's horizon, from the reference process.
///
/// `samples[k-1]` is the reference `[x, y, z, s, θ, φ]` (`[p; q]`; m, m, m,
/// m, rad, rad) at `t0 + k·dt`, for `k = 1..=len`; entries past `len` are
/// zero and meaningless. A window shorter than the controller's horizon means
/// the reference ends; the controller holds the last sample.
///
/// Layout (bytes): size 3112, align 8.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("sprout::ReferenceWindow")]
pub struct ReferenceWindow {
    /// Sequence number, 1, 2, … per reference run.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` (ns) at publish; set by the link.
    pub stamp_ns: u64,
    /// Time the window was taken at (s).
    pub t0: f64,
    /// Spacing of the samples (s), normally the controller's `Ts`.
    pub dt: f64,
    /// Number of valid samples, `0..=MAX_HORIZON`.
    pub len: u32,
    /// Explicit padding; always 0.
    pub _reserved: u32,
    /// `[p; q]` per sample.
    pub samples: [[f64; 6]; MAX_HORIZON],
}

/// A reference window would not fit in [`ReferenceWindow`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("reference window of {len} samples exceeds the largest window ({MAX_HORIZON})")]
pub struct WindowTooLong {
    /// The samples offered.
    pub len: usize,
}

impl ReferenceWindow {
    /// No samples, all zeros.
    pub const EMPTY: Self = Self {
        seq: 0,
        stamp_ns: 0,
        t0: 0.0,
        dt: 0.0,
        len: 0,
        _reserved: 0,
        samples: [[0.0; 6]; MAX_HORIZON],
    };

    /// A window of `points` (`points[k-1]` at `t0 + k·dt`).
    pub fn from_points(
        seq: u64,
        t0: f64,
        dt: f64,
        points: &[ReferencePoint],
    ) -> Result<Self, WindowTooLong> {
        let mut w = Self {
            seq,
            t0,
            dt,
            ..Self::EMPTY
        };
        w.set_points(points)?;
        Ok(w)
    }

    /// Replace the samples with `points` (entries past them are zeroed).
    pub fn set_points(&mut self, points: &[ReferencePoint]) -> Result<(), WindowTooLong> {
        if points.len() > MAX_HORIZON {
            return Err(WindowTooLong { len: points.len() });
        }
        self.samples = [[0.0; 6]; MAX_HORIZON];
        for (slot, r) in self.samples.iter_mut().zip(points) {
            *slot = [r.p[0], r.p[1], r.p[2], r.q[0], r.q[1], r.q[2]];
        }
        self.len = points.len() as u32;
        Ok(())
    }

    /// Number of valid samples (clamped to `MAX_HORIZON` if a peer sent more).
    pub fn len(&self) -> usize {
        (self.len as usize).min(MAX_HORIZON)
    }

    /// No samples: nothing to track yet.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Sample `i` (0-based: the reference at `t0 + (i+1)·dt`), if valid.
    pub fn point(&self, i: usize) -> Option<ReferencePoint> {
        (i < self.len()).then(|| {
            let s = &self.samples[i];
            ReferencePoint {
                p: Vector3::new(s[0], s[1], s[2]),
                q: Vector3::new(s[3], s[4], s[5]),
            }
        })
    }

    /// Time of sample `i` (s): `t0 + (i+1)·dt`.
    pub fn time_of(&self, i: usize) -> f64 {
        self.t0 + (i as f64 + 1.0) * self.dt
    }

    /// The valid samples in order.
    pub fn points(&self) -> impl Iterator<Item = ReferencePoint> + '_ {
        (0..self.len()).filter_map(|i| self.point(i))
    }

    /// Copy the valid samples into `out` without allocating; returns how many
    /// were written (`min(len, out.len())`).
    pub fn write_points(&self, out: &mut [ReferencePoint]) -> usize {
        let n = self.len().min(out.len());
        for (i, slot) in out.iter_mut().take(n).enumerate() {
            if let Some(r) = self.point(i) {
                *slot = r;
            }
        }
        n
    }
}

impl Default for ReferenceWindow {
    fn default() -> Self {
        Self::EMPTY
    }
}

message_on_topic!(ReferenceWindow, Topic::Reference);

/// A window that cannot be sampled (no samples, or a spacing that is not
/// a positive number).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("reference window {seq} is empty or has dt = {dt}")]
pub struct UnusableWindow {
    /// The window's sequence number.
    pub seq: u64,
    /// Its sample spacing (s).
    pub dt: f64,
}

/// The reference at `t + k·Ts`, k = 1..=out.len(), from a window taken at
/// `w.t0` with spacing `w.dt`: linear interpolation between its samples,
/// the last one held. Exact (no interpolation) when `t = t0` and `Ts = dt`.
pub fn window_at(
    w: &ReferenceWindow,
    t: f64,
    ts: f64,
    out: &mut [ReferencePoint],
) -> Result<(), UnusableWindow> {
    let len = w.len();
    if len == 0 || w.dt.is_nan() || w.dt <= 0.0 {
        return Err(UnusableWindow {
            seq: w.seq,
            dt: w.dt,
        });
    }
    let offset = (t - w.t0) / w.dt;
    let ratio = ts / w.dt;
    for (k, slot) in out.iter_mut().enumerate() {
        // Sample i (0-based) is at t0 + (i+1)·dt.
        let pos = offset + (k as f64 + 1.0) * ratio - 1.0;
        let pos = pos.clamp(0.0, (len - 1) as f64);
        let i = pos.floor() as usize;
        let frac = pos - i as f64;
        let a = w.point(i).expect("index < len");
        *slot = if frac == 0.0 || i + 1 >= len {
            a
        } else {
            let b = w.point(i + 1).expect("index < len");
            ReferencePoint {
                p: a.p + frac * (b.p - a.p),
                q: a.q + frac * (b.q - a.q),
            }
        };
    }
    Ok(())
}
