//! The command `u_k` of each stage as a linear function of the plan, for
//! actuators that follow their command with a first-order lag.
//!
//! An ideal actuator moves the robot at the commanded rate, so
//! `u_k = (q_{k+1} − q_k)/Ts`. A lagged one (`τ ȧ = u − a`, the output
//! rate `a` drives q, the command held over each period) moves it by
//! `Δq_k = α a_k + β u_k` and leaves `a_{k+1} = e a_k + (1 − e) u_k`, with
//! `e = exp(−Ts/τ)`, `α = τ(1 − e)`, `β = Ts − α` (exact for a held
//! command). The decision stays the configuration plan: the command is
//! `u_k = (Δq_k − α a_k)/β`, and the lag state `a_k` follows from the plan
//! and the lag state `â` at the start, so `u_k` is linear in
//! `(q̂, q_1, …, q_{k+1}, â)`, per input. Inputs, input bounds and the Δu
//! penalty then describe the command the robot will really get; the tip
//! and the body rows are untouched (they depend on q only).
//!
//! Why not the lag state in the stage vector: that adds NQ entries and an
//! equality row per input and stage; eliminating it costs only a wider
//! (lower-triangular) input operator on the lagged inputs.

use super::NmpcConfig;
use super::prediction::Q;

/// `u_k[i] = Σ_{m=0}^{k+1} c_{k,m}[i] q_m[i] + g_k[i] â[i]` (`q_0 = q̂`).
#[derive(Debug, Clone)]
pub(super) struct InputMap<const NQ: usize> {
    nh: usize,
    /// Which inputs lag (τ > 0).
    lagged: [bool; NQ],
    /// `coef[row(k) + m]` = `c_{k,m}` for m = 0..=k+1.
    coef: Vec<[f64; NQ]>,
    /// `g_k`, the lag state's coefficient.
    lag_coef: Vec<[f64; NQ]>,
}

/// Where stage k's coefficients start in `coef` (k + 2 of them).
fn row(k: usize) -> usize {
    k * (k + 3) / 2
}

impl<const NQ: usize> InputMap<NQ> {
    /// The map for lags `tau` (s, per input; 0 = ideal).
    pub fn new(ts: f64, nh: usize, tau: &[f64; NQ]) -> Self {
        let lagged = std::array::from_fn(|i| tau[i] > 0.0);
        let mut coef = vec![[0.0; NQ]; row(nh)];
        let mut lag_coef = vec![[0.0; NQ]; nh];
        for i in 0..NQ {
            if !lagged[i] {
                for k in 0..nh {
                    coef[row(k) + k + 1][i] = 1.0 / ts;
                    coef[row(k) + k][i] = -1.0 / ts;
                }
                continue;
            }
            let e = (-ts / tau[i]).exp();
            let alpha = -tau[i] * (-ts / tau[i]).exp_m1();
            let beta = ts - alpha;
            // The lag state a_k over q_0..q_k (`h`) and â (`g`).
            let mut h = vec![0.0; nh + 1];
            let mut g = 1.0;
            for k in 0..nh {
                let base = row(k);
                for m in 0..=k {
                    coef[base + m][i] = -alpha / beta * h[m];
                }
                coef[base + k + 1][i] += 1.0 / beta;
                coef[base + k][i] -= 1.0 / beta;
                lag_coef[k][i] = -alpha / beta * g;
                // a_{k+1} = e a_k + (1 − e) u_k.
                for m in 0..=k + 1 {
                    h[m] = e * h[m] + (1.0 - e) * coef[base + m][i];
                }
                g = e * g + (1.0 - e) * lag_coef[k][i];
            }
        }
        Self {
            nh,
            lagged,
            coef,
            lag_coef,
        }
    }

    /// The map of the lags `cfg.actuator_lag` models.
    pub fn for_config(cfg: &NmpcConfig) -> Self {
        let tau = std::array::from_fn(|i| cfg.actuator_lag[i]);
        Self::new(cfg.ts, cfg.horizon, &tau)
    }

    /// Whether input `axis` lags.
    pub fn lags(&self, axis: usize) -> bool {
        self.lagged[axis]
    }

    /// `c_{k,m}[axis]` (m = 0..=k+1; 0 past it).
    pub fn coef(&self, k: usize, m: usize, axis: usize) -> f64 {
        if m > k + 1 {
            0.0
        } else {
            self.coef[row(k) + m][axis]
        }
    }

    /// `g_k[axis]` (0 for an ideal input).
    pub fn lag_coef(&self, k: usize, axis: usize) -> f64 {
        self.lag_coef[k][axis]
    }

    /// The stages m ≥ 1 whose configuration the command of stage k
    /// depends on, for input `axis`.
    pub fn stages(&self, k: usize, axis: usize) -> std::ops::RangeInclusive<usize> {
        if self.lagged[axis] {
            1..=k + 1
        } else {
            k.max(1)..=k + 1
        }
    }

    /// The part of `u_k[axis]` that does not depend on the plan.
    pub fn affine(&self, k: usize, axis: usize, q_hat: &Q<NQ>, lag: &Q<NQ>) -> f64 {
        let d = self.coef(k, 0, axis) * q_hat[axis];
        if self.lagged[axis] {
            d + self.lag_coef[k][axis] * lag[axis]
        } else {
            d
        }
    }

    /// `u_k[axis]` of the plan `x = [q_1, …, q_N]`.
    pub fn input(&self, k: usize, axis: usize, x: &[f64], q_hat: &Q<NQ>, lag: &Q<NQ>) -> f64 {
        debug_assert!(k < self.nh);
        let mut u = self.affine(k, axis, q_hat, lag);
        for m in self.stages(k, axis) {
            u += self.coef(k, m, axis) * x[NQ * (m - 1) + axis];
        }
        u
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The lagged actuator of `plant::actuators`, integrated exactly over
    /// one held command: the position change and the new lag state.
    fn plant_period(tau: f64, ts: f64, a: f64, u: f64) -> (f64, f64) {
        let decay = -(-ts / tau).exp_m1();
        let gap = a - u;
        (ts * u + gap * tau * decay, u + gap * (1.0 - decay))
    }

    #[test]
    fn the_commands_of_a_plan_drive_a_lagged_actuator_along_it() {
        let (ts, nh) = (0.1, 12);
        let tau = [0.3, 0.0, 0.05];
        let map = InputMap::<3>::new(ts, nh, &tau);
        let q_hat = Q::<3>::new(0.4, -0.2, 1.0);
        let lag = Q::<3>::new(0.05, 0.1, -0.3);
        let x: Vec<f64> = (0..3 * nh)
            .map(|j| 0.3 + 0.07 * (j as f64 * 0.9).sin())
            .collect();
        for axis in 0..3 {
            let (mut q, mut a) = (q_hat[axis], lag[axis]);
            for k in 0..nh {
                let u = map.input(k, axis, &x, &q_hat, &lag);
                if tau[axis] > 0.0 {
                    let (dq, a_next) = plant_period(tau[axis], ts, a, u);
                    q += dq;
                    a = a_next;
                } else {
                    q += ts * u;
                }
                let planned = x[3 * k + axis];
                assert!(
                    (q - planned).abs() < 1e-10,
                    "axis {axis} stage {}: {q} vs {planned}",
                    k + 1
                );
            }
        }
    }

    #[test]
    fn an_ideal_input_is_the_rate_of_the_plan() {
        let map = InputMap::<3>::new(0.1, 4, &[0.0; 3]);
        assert!((0..3).all(|i| !map.lags(i)));
        for k in 0..4 {
            assert_eq!(map.stages(k, 1), k.max(1)..=k + 1);
            assert_eq!(map.coef(k, k + 1, 1), 1.0 / 0.1);
            assert_eq!(map.coef(k, k, 1), -1.0 / 0.1);
        }
    }
}
