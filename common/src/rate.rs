//! A token bucket: at most `rate` events per second on average, in bursts
//! of up to `burst`, on a clock in seconds the caller passes in (pure, so
//! tests drive it with their own times). The gateway's import limit and
//! the reference's goal limit use it.

/// See the module documentation. Full at the start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TokenBucket {
    rate: f64,
    burst: f64,
    tokens: f64,
    last_s: Option<f64>,
}

impl TokenBucket {
    /// `rate` tokens per second, at most `burst` kept.
    pub fn new(rate: f64, burst: f64) -> Self {
        Self {
            rate,
            burst,
            tokens: burst,
            last_s: None,
        }
    }

    /// Add the tokens earned since the last call (time never runs back).
    pub fn refill(&mut self, now_s: f64) {
        if let Some(last) = self.last_s {
            self.tokens = (self.tokens + (now_s - last).max(0.0) * self.rate).min(self.burst);
        }
        self.last_s = Some(now_s);
    }

    /// Refill to `now_s` and take a token: `Ok` if one was there, else
    /// how long (s) until the next.
    pub fn take(&mut self, now_s: f64) -> Result<(), f64> {
        self.refill(now_s);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            Ok(())
        } else {
            Err((1.0 - self.tokens) / self.rate)
        }
    }
}
