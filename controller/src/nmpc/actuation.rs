//! What the actuators do with the inputs already sent: where the robot will
//! be when a command sent now takes effect (the actuation delay), and the
//! lag state the OCP's command map starts from (`lag`). Exact for inputs
//! sent every Ts and held, as the plant holds them.

use sprout_common::sections::Shape;

/// Inputs remembered for the delay compensation.
pub const SENT_INPUTS: usize = 16;

/// The inputs sent at the last steps, newest first, one every `ts`.
#[derive(Debug, Clone)]
pub struct SentInputs {
    ts: f64,
    inputs: [Shape; SENT_INPUTS],
    len: usize,
}

impl SentInputs {
    /// None sent yet (the robot was still before the first).
    pub fn new(ts: f64) -> Self {
        Self {
            ts,
            inputs: [Shape::zeros(); SENT_INPUTS],
            len: 0,
        }
    }

    /// The input sent one period before the current step.
    pub fn push(&mut self, u: Shape) {
        self.inputs.copy_within(0..SENT_INPUTS - 1, 1);
        self.inputs[0] = u;
        self.len = (self.len + 1).min(SENT_INPUTS);
    }

    /// Forget them (a new run).
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// The input sent `j` periods back (j ≥ 1), zero before the first;
    /// older than remembered: the oldest remembered.
    pub(crate) fn back(&self, j: usize) -> Shape {
        match self.len {
            0 => Shape::zeros(),
            n if j > n => {
                if n == SENT_INPUTS {
                    self.inputs[n - 1]
                } else {
                    Shape::zeros()
                }
            }
            _ => self.inputs[j - 1],
        }
    }
}

/// Where the robot will be when a command sent now takes effect: `delay`
/// s later, moved meanwhile by the inputs already sent — the one sent j
/// periods back acts from `−j·Ts + delay` until the next one does —, kept
/// in the configuration bounds. Exact for a pure delay and inputs sent every
/// Ts; `q` itself without a delay.
pub fn delay_compensated(
    q: &Shape,
    sent: &SentInputs,
    delay: f64,
    bounds: &sprout_common::ShapeBounds,
) -> Shape {
    compensated(q, sent, None, delay, bounds)
}

/// The actuators' output rates `a` (`τ ȧ = c − a` per input) where the
/// OCP starts, as the controller models them from the inputs sent: the
/// command in effect over the period before a step is the one sent a
/// period earlier (`u₋₁`), so `a ← e·a + (1 − e)·u₋₁`, `e = exp(−Ts/τ)`,
/// wherever the delay puts the start. Ideal inputs (τ = 0) keep 0.
#[derive(Debug, Clone)]
pub struct LagTrack {
    tau: Shape,
    decay: Shape,
    /// The state at the OCP's start of the last steps, newest first
    /// (`history[0]` now), `len` of them.
    history: [Shape; SENT_INPUTS + 1],
    len: usize,
}

impl LagTrack {
    /// Actuators of lags `tau` (s per input), at rest.
    pub fn new(tau: &Shape, ts: f64) -> Self {
        Self {
            tau: *tau,
            decay: tau.map(|t| if t > 0.0 { (-ts / t).exp() } else { 0.0 }),
            history: [Shape::zeros(); SENT_INPUTS + 1],
            len: 0,
        }
    }

    /// Whether any input lags.
    pub fn lags(&self) -> bool {
        self.tau.iter().any(|&t| t > 0.0)
    }

    /// The state now.
    pub fn state(&self) -> Shape {
        self.history[0]
    }

    /// The state one period on with `u` in effect over it (not kept).
    pub fn after(&self, u: &Shape) -> Shape {
        let a = self.history[0];
        Shape::from_fn(|i, _| {
            if self.tau[i] > 0.0 {
                let e = self.decay[i];
                e * a[i] + (1.0 - e) * u[i]
            } else {
                0.0
            }
        })
    }

    /// One period on with `u` in effect over it.
    pub fn push(&mut self, u: &Shape) {
        let next = self.after(u);
        self.history.copy_within(0..SENT_INPUTS, 1);
        self.history[0] = next;
        self.len = (self.len + 1).min(SENT_INPUTS + 1);
    }

    /// At rest (a new run, or after a hold at u = 0).
    pub fn clear(&mut self) {
        self.history = [Shape::zeros(); SENT_INPUTS + 1];
        self.len = 0;
    }

    /// The state `j` periods back (at rest before the first remembered).
    fn back(&self, j: usize) -> Shape {
        if j < self.len {
            self.history[j]
        } else {
            Shape::zeros()
        }
    }
}

/// [`delay_compensated`] for lagging actuators: over each period of the
/// delay the robot moves by the lag's exact response to the command in
/// effect, from the lag state the track remembers at its start.
pub fn delay_compensated_lagged(
    q: &Shape,
    sent: &SentInputs,
    track: &LagTrack,
    delay: f64,
    bounds: &sprout_common::ShapeBounds,
) -> Shape {
    compensated(q, sent, Some(track), delay, bounds)
}

/// Both compensations: command `back(j)` acts over `[delay − j·Ts, delay −
/// (j−1)·Ts)` after now, a lagging input from the lag state the track had
/// at that span's start.
fn compensated(
    q: &Shape,
    sent: &SentInputs,
    track: Option<&LagTrack>,
    delay: f64,
    bounds: &sprout_common::ShapeBounds,
) -> Shape {
    if delay <= 0.0 {
        return *q;
    }
    let ts = sent.ts;
    let mut p = *q;
    let periods = (delay / ts).ceil() as usize;
    for j in 1..=periods {
        let seg_start = delay - j as f64 * ts;
        let (start, end) = (seg_start.max(0.0), delay - (j as f64 - 1.0) * ts);
        if end <= start {
            continue;
        }
        let c = sent.back(j);
        let a0 = track.map(|t| t.back(j));
        for i in 0..p.len() {
            let tau = track.map_or(0.0, |t| t.tau[i]);
            match a0 {
                Some(a0) if tau > 0.0 => {
                    // The lag state where the span enters the delay, then
                    // the integral of a over the rest.
                    let a = c[i] + (a0[i] - c[i]) * (-(start - seg_start) / tau).exp();
                    let h = end - start;
                    p[i] += c[i] * h - (a - c[i]) * tau * (-h / tau).exp_m1();
                }
                _ => p[i] += (end - start) * c[i],
            }
        }
    }
    // max/min, not clamp: never panics on an unused entry's bounds.
    Shape::from_fn(|i, _| p[i].max(bounds.q_min[i]).min(bounds.q_max[i]))
}
