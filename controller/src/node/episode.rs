//! Fault conditions of the controller loop, logged once when they begin and
//! once when they end.

/// Logs a condition once when it starts and once when it clears.
pub(super) struct Condition {
    name: &'static str,
    active: bool,
}

impl Condition {
    pub(super) fn new(name: &'static str) -> Self {
        Self {
            name,
            active: false,
        }
    }
    /// Returns true when the condition has just cleared.
    pub(super) fn set(&mut self, active: bool, t: f64, detail: impl FnOnce() -> String) -> bool {
        let cleared = self.active && !active;
        if active && !self.active {
            eprintln!(
                "sprout-controller: t = {t:.3} s: {}: {}",
                self.name,
                detail()
            );
        } else if cleared {
            eprintln!("sprout-controller: t = {t:.3} s: {} cleared", self.name);
        }
        self.active = active;
        cleared
    }
}
