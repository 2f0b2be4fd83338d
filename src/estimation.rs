//! How well the estimator saw the robot in a run with `[plant.sensors]`:
//! the estimated tip against the true one at every sample, and what the
//! sensors and the estimator counted.

use serde::Serialize;
use sprout_common::sections::shape_tip;

use crate::metrics::{Percentiles, percentiles};
use crate::sim::SimResult;

/// The estimator's accuracy and its counts over one run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EstimationMetrics {
    /// ‖fk(q̂) − fk(q)‖ over the samples (m).
    pub tip_error_m: Percentiles,
    /// |ŝ − s| over the samples (m).
    pub length_error_m: Percentiles,
    /// The largest angle error `max_i |q̂_i − q_i|` over θ and φ of every
    /// section, at each sample (rad).
    pub angle_error_rad: Percentiles,
    /// Tip frames delivered by the tracker (wrong blobs included); `None`
    /// for a recorded run (the plant process does not publish them).
    pub tip_frames: Option<u64>,
    /// Tip frames lost (dropouts).
    pub tip_frames_lost: Option<u64>,
    /// Wrong blobs the tracker delivered.
    pub outliers_sent: Option<u64>,
    /// Measurements the estimator's gate rejected.
    pub rejected: u64,
    /// Measurements dropped as bad input (not finite, future, out of
    /// order, too old).
    pub dropped: u64,
    /// Tip frames fused.
    pub tips_fused: u64,
    /// Length readings fused.
    pub lengths_fused: u64,
    /// Times the controller began holding still on an uncertain estimate.
    pub hold_episodes: u64,
    /// Steps held.
    pub held_steps: u64,
}

impl EstimationMetrics {
    /// The run's figures; `None` without `[plant.sensors]`.
    pub fn compute(run: &SimResult) -> Option<Self> {
        let sensing = run.sensing?;
        let mut tip = Vec::with_capacity(run.samples.len());
        let mut length = Vec::with_capacity(run.samples.len());
        let mut angle = Vec::with_capacity(run.samples.len());
        let dof = run.layout.dof();
        for s in &run.samples {
            if let Some(q_hat) = &s.estimate {
                tip.push((shape_tip(&run.layout, q_hat) - s.p).norm());
                length.push((q_hat[0] - s.q[0]).abs());
                let worst = (1..dof)
                    .map(|i| (q_hat[i] - s.q[i]).abs())
                    .fold(0.0, f64::max);
                angle.push(worst);
            }
        }
        let steps = run.samples.iter().filter_map(|s| s.step);
        let held: Vec<bool> = steps
            .map(|r| r.status == sprout_controller::StepStatus::HeldUncertain)
            .collect();
        let hold_episodes = held
            .iter()
            .enumerate()
            .filter(|&(k, &h)| h && (k == 0 || !held[k - 1]))
            .count() as u64;
        let sensors = sensing.sensors;
        Some(Self {
            tip_error_m: percentiles(&mut tip),
            length_error_m: percentiles(&mut length),
            angle_error_rad: percentiles(&mut angle),
            tip_frames: sensors.map(|c| c.tip_frames),
            tip_frames_lost: sensors.map(|c| c.tip_lost),
            outliers_sent: sensors.map(|c| c.outliers),
            rejected: sensing.rejected,
            dropped: sensing.dropped,
            tips_fused: sensing.tips_fused,
            lengths_fused: sensing.lengths_fused,
            hold_episodes,
            held_steps: held.iter().filter(|&&h| h).count() as u64,
        })
    }
}
