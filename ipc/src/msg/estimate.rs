//! What the plant's estimator knows beside the state it publishes
//! (`[plant.sensors]`): its covariance, how fresh the tracker is, its
//! counts, and — in a simulation — the exact configuration, so a recording
//! scores the true robot.

use iceoryx2::prelude::ZeroCopySend;
use sprout_common::sections::{MAX_DOF, Shape};

use super::{Message, Topic, arr_dof, shape};

/// Entries of the covariance's upper triangle (row-major, `MAX_DOF` rows).
pub const COVARIANCE_ENTRIES: usize = MAX_DOF * (MAX_DOF + 1) / 2;

/// The estimator's side of one `PlantState` (same `seq`), published right
/// after it by a plant role with `[plant.sensors]`.
///
/// Layout (bytes): size 512, align 8; see the compile-time assertions.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("sprout::StateEstimate")]
pub struct StateEstimate {
    /// The `seq` of the `PlantState` whose `q` this is the estimate of.
    pub seq: u64,
    /// `CLOCK_MONOTONIC` (ns) at publish; set by the link.
    pub stamp_ns: u64,
    /// Simulated time of that state (s).
    pub sim_time: f64,
    /// Number of sections n.
    pub sections: u32,
    /// 1 when `q_true` holds the exact configuration (a simulated plant),
    /// 0 when nobody knows it (a real robot; `q_true` is then NaN).
    pub has_truth: u32,
    /// The exact configuration (simulation only), zero past `2n + 1`.
    pub q_true: [f64; MAX_DOF],
    /// The covariance of the estimate, upper triangle row by row:
    /// `P[0][0], P[0][1], …, P[0][8], P[1][1], …`.
    pub covariance: [f64; COVARIANCE_ENTRIES],
    /// √trace of the tip's covariance (m).
    pub tip_sigma: f64,
    /// Age of the newest accepted tip frame (s).
    pub fix_age: f64,
    /// Tip frames fused so far.
    pub tips_fused: u64,
    /// Length readings fused so far.
    pub lengths_fused: u64,
    /// Measurements the gate rejected so far.
    pub rejected: u64,
    /// Measurements dropped as bad input so far (not finite, future, out of
    /// order, too old).
    pub dropped: u64,
}

impl StateEstimate {
    /// All zeros.
    pub const ZERO: Self = Self {
        seq: 0,
        stamp_ns: 0,
        sim_time: 0.0,
        sections: 1,
        has_truth: 0,
        q_true: [0.0; MAX_DOF],
        covariance: [0.0; COVARIANCE_ENTRIES],
        tip_sigma: 0.0,
        fix_age: 0.0,
        tips_fused: 0,
        lengths_fused: 0,
        rejected: 0,
        dropped: 0,
    };

    /// Pack a full covariance (`MAX_DOF × MAX_DOF`, symmetric).
    pub fn set_covariance(&mut self, p: &nalgebra::SMatrix<f64, MAX_DOF, MAX_DOF>) {
        let mut k = 0;
        for i in 0..MAX_DOF {
            for j in i..MAX_DOF {
                self.covariance[k] = p[(i, j)];
                k += 1;
            }
        }
    }

    /// Entry `(i, j)` of the covariance.
    pub fn covariance_at(&self, i: usize, j: usize) -> f64 {
        let (i, j) = if i <= j { (i, j) } else { (j, i) };
        // Rows 0..i hold MAX_DOF, MAX_DOF − 1, … entries.
        let start = i * MAX_DOF - i * i.saturating_sub(1) / 2;
        self.covariance[start + (j - i)]
    }

    /// Set the exact configuration (a simulated plant).
    pub fn set_truth(&mut self, q: &Shape) {
        self.q_true = arr_dof(q);
        self.has_truth = 1;
    }

    /// The exact configuration, if the plant knows it.
    pub fn truth(&self) -> Option<Shape> {
        (self.has_truth == 1).then(|| shape(&self.q_true))
    }
}

impl Default for StateEstimate {
    fn default() -> Self {
        Self::ZERO
    }
}

message_on_topic!(StateEstimate, Topic::Estimate);
