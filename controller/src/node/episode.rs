//! Fault conditions of the controller loop, logged once when they begin and
//! once when they end.

use nalgebra::Vector3;
use sprout_common::sections::Shape;
use sprout_common::{Scenario, StallWatch};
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

/// The controller loop's fault conditions, and the stall of a goal run.
pub(super) struct Episodes {
    /// No fresh plant state (realtime): nothing is published.
    pub plant_silent: Condition,
    pub bad_state: Condition,
    pub bad_window: Condition,
    pub plan_lost: Condition,
    pub reference_ended: Condition,
    /// The plant's estimate is too uncertain: holding u = 0.
    pub uncertain: Condition,
    /// A goal run holding u = 0 away from the goal ([`StallWatch`]).
    stalled: Condition,
    stall: StallWatch,
    goal: Option<Vector3<f64>>,
    goal_tolerance: f64,
}

impl Episodes {
    pub(super) fn new(scenario: &Scenario) -> Self {
        Self {
            plant_silent: Condition::new("no fresh plant state, not commanding").waiting(
                "waiting for the first plant state",
                "first plant state received",
            ),
            bad_state: Condition::new("rejected plant state, safe input"),
            bad_window: Condition::new("rejected reference window, safe input"),
            plan_lost: Condition::new("cannot publish the predicted path"),
            stalled: Condition::new(
                "stalled: holding u = 0 away from the goal, a stationary point of the OCP \
                 (e.g. the body against obstacles it cannot pass without retracting)",
            ),
            reference_ended: Condition::new("reference window exhausted, holding u = 0").waiting(
                "waiting for the first reference window",
                "first reference window received",
            ),
            uncertain: Condition::new(
                "safety: the plant's estimate is too uncertain (tracker lost), holding u = 0",
            ),
            stall: StallWatch::default(),
            goal: scenario.stop_goal(),
            goal_tolerance: scenario.goal_tolerance,
        }
    }

    /// A goal run's input `u` at sim time `t` with the tip at `tip`
    /// (`solved`: the controller computed it; anything else clears the
    /// watch).
    pub(super) fn record_input(&mut self, solved: bool, u: &Shape, tip: Vector3<f64>, t: f64) {
        let Some(g) = self.goal else {
            return;
        };
        if solved {
            self.stall.record(u);
        } else {
            self.stall.clear();
        }
        let away = (tip - g).norm();
        let stall = &self.stall;
        self.stalled
            .set(stall.stalled() && away >= self.goal_tolerance, t, || {
                format!(
                    "u = 0 for {} steps, the goal {away:.3} m away",
                    stall.steps()
                )
            });
    }
}
