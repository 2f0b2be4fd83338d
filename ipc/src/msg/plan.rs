//! The controller's predicted tip path, for viewers and recorders.

use iceoryx2::prelude::ZeroCopySend;
use nalgebra::Vector3;
use sprout_common::scenario::MAX_HORIZON;

use super::{Message, Topic};

/// The tip path the controller's plan predicts after one step: `tips[k-1]`
/// is the predicted tip position (m) at `sim_time + k·dt`, `k = 1..=len`;
/// entries past `len` are zero. Published after the [`ControlInput`] of the
/// same step (never on the state → input path), with that input's `seq`;
/// `len = 0` when the step left no plan (fallback, rejected state, Jacobian
/// controller).
///
/// Layout (bytes): size 1584, align 8.
///
/// [`ControlInput`]: super::ControlInput
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("sprout::PredictedPath")]
pub struct PredictedPath {
    /// Sequence number: the `seq` of the `ControlInput` of the same step.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` (ns) at publish; set by the link.
    pub stamp_ns: u64,
    /// `seq` of the `PlantState` the step answered.
    pub state_seq: u64,
    /// `sim_time` of that state (s).
    pub sim_time: f64,
    /// Spacing of the predicted samples (s), the controller's `Ts`.
    pub dt: f64,
    /// Number of valid tips, `0..=MAX_HORIZON`.
    pub len: u32,
    /// Explicit padding; always 0.
    pub _reserved: u32,
    /// Predicted tip positions `[x, y, z]` (m).
    pub tips: [[f64; 3]; MAX_HORIZON],
}

impl PredictedPath {
    /// No tips, all zeros.
    pub const EMPTY: Self = Self {
        seq: 0,
        stamp_ns: 0,
        state_seq: 0,
        sim_time: 0.0,
        dt: 0.0,
        len: 0,
        _reserved: 0,
        tips: [[0.0; 3]; MAX_HORIZON],
    };

    /// Replace the tips with `tips` (at most [`MAX_HORIZON`]; the rest are
    /// dropped) and zero the entries past them.
    pub fn set_tips(&mut self, tips: &[Vector3<f64>]) {
        let n = tips.len().min(MAX_HORIZON);
        self.tips = [[0.0; 3]; MAX_HORIZON];
        for (slot, p) in self.tips.iter_mut().zip(&tips[..n]) {
            *slot = [p.x, p.y, p.z];
        }
        self.len = n as u32;
    }

    /// The valid tips (`len` clamped to [`MAX_HORIZON`]).
    pub fn tips(&self) -> impl Iterator<Item = Vector3<f64>> + '_ {
        self.tips[..(self.len as usize).min(MAX_HORIZON)]
            .iter()
            .map(|t| Vector3::from(*t))
    }
}

impl Default for PredictedPath {
    fn default() -> Self {
        Self::EMPTY
    }
}

message_on_topic!(PredictedPath, Topic::Plan);
