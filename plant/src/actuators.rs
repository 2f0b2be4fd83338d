//! Actuators that follow their command late and slowly (`[plant.actuators]`):
//! a pure delay between a command's arrival and its effect, then a
//! first-order lag per input, `ȧ = (c − a)/τ`, whose output `a` is the rate
//! that drives the robot. Integrated exactly for a command held over a
//! segment, so the result does not depend on how finely a period is cut.
//! No allocation: pending commands wait in a fixed ring.

use sprout_common::scenario::ActuatorSpec;
use sprout_common::sections::Shape;

/// Commands that may wait for their delay at once; a fuller queue makes the
/// oldest take effect early (more than this many inputs per delay is far
/// beyond any controller rate).
pub const PENDING: usize = 64;

/// The actuator model of one robot.
#[derive(Debug, Clone)]
pub struct Actuators {
    tau: Shape,
    delay: f64,
    /// Commands waiting for their delay: (time they take effect, command),
    /// oldest first, `len` of them from `head`.
    pending: [(f64, Shape); PENDING],
    head: usize,
    len: usize,
    /// The command in effect.
    command: Shape,
    /// The actuators' output rates.
    output: Shape,
}

impl Actuators {
    /// The model of `spec` for inputs `0..dof`; None for ideal actuators.
    pub fn new(spec: &ActuatorSpec, dof: usize) -> Option<Self> {
        if spec.is_ideal() {
            return None;
        }
        Some(Self {
            tau: Shape::from_fn(|i, _| if i < dof { spec.lag_of(i) } else { 0.0 }),
            delay: spec.delay,
            pending: [(0.0, Shape::zeros()); PENDING],
            head: 0,
            len: 0,
            command: Shape::zeros(),
            output: Shape::zeros(),
        })
    }

    /// The pure delay (s).
    pub fn delay(&self) -> f64 {
        self.delay
    }

    /// The actuators' current output rates.
    pub fn output(&self) -> Shape {
        self.output
    }

    /// Command `c` sent at `now` (s): in effect from `now + delay`.
    pub fn command(&mut self, c: Shape, now: f64) {
        if self.len == PENDING {
            self.command = self.pending[self.head].1;
            self.head = (self.head + 1) % PENDING;
            self.len -= 1;
        }
        let slot = (self.head + self.len) % PENDING;
        self.pending[slot] = (now + self.delay, c);
        self.len += 1;
        self.activate_due(now);
    }

    /// Put every pending command due by `t` in effect.
    fn activate_due(&mut self, t: f64) {
        while self.len > 0 && self.pending[self.head].0 <= t + 1e-12 {
            self.command = self.pending[self.head].1;
            self.head = (self.head + 1) % PENDING;
            self.len -= 1;
        }
    }

    /// When the next pending command takes effect, if before `end`.
    fn next_change(&self, end: f64) -> f64 {
        if self.len > 0 {
            self.pending[self.head].0.min(end)
        } else {
            end
        }
    }

    /// Run over `[now, now + dt)`, the command in effect replaced by zero
    /// from `stop_at` on (the watchdog's safe input, which the actuators
    /// follow as slowly); `drive(mean rate, span)` moves the robot segment
    /// by segment.
    pub fn advance(&mut self, dt: f64, now: f64, stop_at: f64, mut drive: impl FnMut(&Shape, f64)) {
        let end = now + dt;
        let mut t = now;
        while t < end {
            self.activate_due(t);
            let stopped = t >= stop_at;
            let mut seg_end = self.next_change(end);
            if !stopped {
                seg_end = seg_end.min(stop_at);
            }
            // A change due within rounding of `t` was activated above.
            let h = (seg_end - t).max(0.0);
            if h <= 1e-12 {
                t = seg_end.max(t + 1e-12);
                continue;
            }
            let c = if stopped {
                Shape::zeros()
            } else {
                self.command
            };
            let mean = self.run(&c, h);
            drive(&mean, h);
            t = seg_end;
        }
        self.activate_due(end);
    }

    /// The lag under a command `c` held for `h` s: the mean output over the
    /// span (exact), the output updated to its end.
    fn run(&mut self, c: &Shape, h: f64) -> Shape {
        let mut mean = *c;
        for i in 0..self.tau.len() {
            let tau = self.tau[i];
            if tau > 0.0 {
                let decay = -(-h / tau).exp_m1(); // 1 − e^{−h/τ}
                let gap = self.output[i] - c[i];
                mean[i] = c[i] + gap * tau / h * decay;
                self.output[i] = c[i] + gap * (1.0 - decay);
            } else {
                self.output[i] = c[i];
            }
        }
        mean
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(lag: &[f64], delay: f64) -> Actuators {
        Actuators::new(
            &ActuatorSpec {
                lag: lag.to_vec(),
                delay,
            },
            3,
        )
        .unwrap()
    }

    fn step(u: f64) -> Shape {
        let mut s = Shape::zeros();
        s[0] = u;
        s
    }

    /// Distance driven (mean rate × span, summed) over `[now, now + dt)`.
    fn moved(a: &mut Actuators, dt: f64, now: f64, stop_at: f64) -> f64 {
        let mut x = 0.0;
        a.advance(dt, now, stop_at, |m, h| x += m[0] * h);
        x
    }

    #[test]
    fn ideal_actuators_have_no_model() {
        assert!(Actuators::new(&ActuatorSpec::default(), 3).is_none());
        assert!(
            Actuators::new(
                &ActuatorSpec {
                    lag: vec![0.0],
                    delay: 0.0
                },
                3
            )
            .is_none()
        );
    }

    #[test]
    fn a_lag_follows_the_exact_first_order_response() {
        let tau = 0.1;
        let mut a = model(&[tau], 0.0);
        a.command(step(1.0), 0.0);
        let x = moved(&mut a, 0.3, 0.0, f64::INFINITY);
        // ∫₀ᵀ (1 − e^{−t/τ}) dt = T − τ(1 − e^{−T/τ})
        let exact = 0.3 - tau * (1.0 - (-3.0f64).exp());
        assert!((x - exact).abs() < 1e-12, "{x} vs {exact}");
        assert!((a.output()[0] - (1.0 - (-3.0f64).exp())).abs() < 1e-12);
    }

    #[test]
    fn cutting_a_period_finer_changes_nothing() {
        let mut coarse = model(&[0.05, 0.2, 0.0], 0.03);
        let mut fine = coarse.clone();
        coarse.command(step(0.4), 0.0);
        fine.command(step(0.4), 0.0);
        let a = moved(&mut coarse, 0.1, 0.0, f64::INFINITY);
        let b: f64 = (0..100)
            .map(|k| moved(&mut fine, 0.001, k as f64 * 0.001, f64::INFINITY))
            .sum();
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }

    #[test]
    fn a_delay_holds_the_previous_command_for_its_span() {
        let mut a = model(&[], 0.04);
        a.command(step(1.0), 0.0);
        // Nothing for 40 ms, then the full rate.
        let x = moved(&mut a, 0.1, 0.0, f64::INFINITY);
        assert!((x - 0.06).abs() < 1e-12, "{x}");
        a.command(step(-1.0), 0.1);
        let y = moved(&mut a, 0.1, 0.1, f64::INFINITY);
        assert!((y - (0.04 - 0.06)).abs() < 1e-12, "{y}");
    }

    #[test]
    fn the_safe_input_is_followed_through_the_lag() {
        let mut a = model(&[0.1], 0.0);
        a.command(step(1.0), 0.0);
        moved(&mut a, 1.0, 0.0, f64::INFINITY);
        let before = a.output()[0];
        assert!(before > 0.999);
        // Stopped at t = 1: the output decays from ≈1, it does not drop.
        let x = moved(&mut a, 0.1, 1.0, 1.0);
        let exact = before * 0.1 * (1.0 - (-1.0f64).exp());
        assert!((x - exact).abs() < 1e-12, "{x} vs {exact}");
    }

    #[test]
    fn a_full_queue_puts_its_oldest_command_in_effect() {
        let mut a = model(&[], 1.0);
        for k in 0..=PENDING {
            a.command(step((k + 1) as f64), k as f64 * 1e-3);
        }
        // The first command (rate 1) went into effect early; the rest wait.
        let x = moved(&mut a, 0.01, 0.1, f64::INFINITY);
        assert!((x - 0.01).abs() < 1e-12, "{x}");
        assert_eq!(a.len, PENDING);
    }
}
