//! Seeded input disturbance `w ~ N(bias, diag σ²)` for robustness runs.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use sprout_common::scenario::DisturbanceSpec;
use sprout_common::sections::{SectionLayout, Shape};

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

    /// The next disturbance `w = [w_ṡ, w_θ̇_1, w_φ̇_1, …]` of a robot of
    /// `layout` (m/s, rad/s, …; zero past `2n + 1`): the scenario's σ and
    /// bias `[ṡ, θ̇, φ̇]` apply to every section's `θ̇_i`, `φ̇_i`, drawn in
    /// the order of q (one section: the three draws of docs/model.md §2).
    pub fn draw(&mut self, layout: &SectionLayout) -> Shape {
        let rng = &mut self.rng;
        let mut w = Shape::zeros();
        w[0] = self.axes[0].sample(rng);
        for i in 0..layout.sections() {
            w[SectionLayout::theta_index(i)] = self.axes[1].sample(rng);
            w[SectionLayout::phi_index(i)] = self.axes[2].sample(rng);
        }
        w
    }
}
