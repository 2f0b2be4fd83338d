//! Seeded input disturbance `w ~ N(bias, diag σ²)` for robustness runs.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use sprout_common::scenario::DisturbanceSpec;

/// Draws one disturbance per new input. Reproducible: the same seed gives
/// the same sequence on every machine (ChaCha8 is portable).
#[derive(Debug, Clone)]
pub struct Disturbance {
    rng: ChaCha8Rng,
    axes: [Normal<f64>; 3],
}

impl Disturbance {
    /// `None` if a σ is negative or not finite (the scenario validator
    /// rejects those already).
    pub fn new(spec: &DisturbanceSpec) -> Option<Self> {
        let axis = |i: usize| Normal::new(spec.bias[i], spec.sigma[i]).ok();
        if spec.sigma.iter().any(|s| *s < 0.0) {
            return None;
        }
        Some(Self {
            rng: ChaCha8Rng::seed_from_u64(spec.seed),
            axes: [axis(0)?, axis(1)?, axis(2)?],
        })
    }

    /// The next disturbance `w = [w_ṡ, w_θ̇, w_φ̇]` (m/s, rad/s, rad/s).
    pub fn draw(&mut self) -> Vector3<f64> {
        let rng = &mut self.rng;
        Vector3::new(
            self.axes[0].sample(rng),
            self.axes[1].sample(rng),
            self.axes[2].sample(rng),
        )
    }
}
