//! Fault conditions of the controller loop, logged once when they begin and
//! once when they end.

use sprout_node::log::{info, set_sim_time, warn};

/// Logs a condition once when it starts and once when it clears.
///
/// A condition given a [`Condition::waiting`] text is normal until the
/// first time it clears (start-up: no plant state or window yet): then it
/// logs that text once, at info, instead of the fault.
pub(super) struct Condition {
    name: &'static str,
    waiting: Option<(&'static str, &'static str)>,
    /// Cleared at least once (or has no waiting text).
    seen_ok: bool,
    waiting_logged: bool,
    active: bool,
}

impl Condition {
    pub(super) fn new(name: &'static str) -> Self {
        Self {
            name,
            waiting: None,
            seen_ok: true,
            waiting_logged: false,
            active: false,
        }
    }

    /// Before the condition first clears, log `text` once instead, and
    /// `done` when it clears.
    pub(super) fn waiting(mut self, text: &'static str, done: &'static str) -> Self {
        self.waiting = Some((text, done));
        self.seen_ok = false;
        self
    }

    /// Returns true when the condition has just cleared.
    pub(super) fn set(&mut self, active: bool, t: f64, detail: impl FnOnce() -> String) -> bool {
        set_sim_time(t);
        let cleared = self.active && !active;
        if active && !self.active {
            match self.waiting {
                Some((text, _)) if !self.seen_ok => {
                    if !self.waiting_logged {
                        info!("{text}");
                        self.waiting_logged = true;
                    }
                }
                _ => warn!("{}: {}", self.name, detail()),
            }
        } else if cleared {
            if self.seen_ok {
                info!("{} cleared", self.name);
            } else if let Some((_, done)) = self.waiting {
                info!("{done}");
            }
        }
        if !active {
            self.seen_ok = true;
        }
        self.active = active;
        cleared
    }
}
