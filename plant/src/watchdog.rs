//! Input freshness: after `timeout` seconds without a new input the plant
//! must stop (docs/model.md §2), whatever rate it integrates at.

/// A deadline this close (s) to the end of a tick counts as covering it:
/// `(t + T) − t` is not exactly `T` in floating point, and a watchdog of
/// exactly one period must not clip every period by a rounding error.
pub const DEADLINE_SLACK: f64 = 1e-9;

/// Tracks when the last input arrived and how much of a tick it still covers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Watchdog {
    timeout: f64,
    last_input: Option<f64>,
}

impl Watchdog {
    /// `timeout` in seconds (typically 3 controller periods).
    pub fn new(timeout: f64) -> Self {
        Self {
            timeout,
            last_input: None,
        }
    }

    /// How long (s) an input stays fresh.
    pub fn timeout(&self) -> f64 {
        self.timeout
    }

    /// A fresh input arrived at `now` (s).
    pub fn feed(&mut self, now: f64) {
        self.last_input = Some(now);
    }

    /// Whether any input has arrived yet.
    pub fn has_input(&self) -> bool {
        self.last_input.is_some()
    }

    /// Time (s) after which the held input is stale; `None` before any input.
    pub fn deadline(&self) -> Option<f64> {
        self.last_input.map(|t| t + self.timeout)
    }

    /// How much of the tick `[now, now + dt)` the held input still covers
    /// (s, in `[0, dt]`). A tick that straddles the deadline is split, so
    /// the plant stops at the deadline regardless of its own rate.
    pub fn fresh_span(&self, now: f64, dt: f64) -> f64 {
        match self.deadline() {
            None => 0.0,
            Some(deadline) => {
                let dt = dt.max(0.0);
                let left = deadline - now;
                if left >= dt - DEADLINE_SLACK {
                    dt
                } else {
                    left.clamp(0.0, dt)
                }
            }
        }
    }
}
