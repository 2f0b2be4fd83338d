//! Goals sent at run time (`sprout goal`, a ROS 2 client, a script): each
//! is validated against the model (finite, within reach) and the newest
//! one replaces the reference, at most [`GoalInbox::RATE_HZ`] times a second
//! so that a sender gone wild cannot keep the planner busy. Pure: no IPC,
//! the clock is passed in.

use nalgebra::Vector3;
use sprout_common::rate::TokenBucket;
use sprout_common::sections::SectionLayout;
use sprout_common::{Scenario, ShapeBounds};
use sprout_planner::Unreachable;

/// What became of a goal.
#[derive(Debug, Clone, PartialEq)]
pub enum GoalVerdict {
    /// Valid: the reference goes to it from the next window on.
    Taken(Vector3<f64>),
    /// Not a goal this robot can reach; the reason, for the log.
    Refused(String),
}

/// Counts for the reference's end line.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GoalCounts {
    /// Goals that replaced the reference.
    pub taken: u64,
    /// Goals refused (not finite, out of reach).
    pub refused: u64,
    /// Goals superseded by a newer one while the rate limit held them.
    pub dropped: u64,
}

/// The goals received, the newest waiting for its turn.
#[derive(Debug, Clone)]
pub struct GoalInbox {
    layout: SectionLayout,
    bounds: ShapeBounds,
    pending: Option<[f64; 3]>,
    bucket: TokenBucket,
    /// An episode of dropped goals is on (it ends after a quiet second).
    limiting: bool,
    last_drop_s: f64,
    /// The last sender and its last `seq`: a gap is goals lost before
    /// they were read (counted as dropped).
    last_sender: Option<(u64, u64)>,
    counts: GoalCounts,
}

impl GoalInbox {
    /// Most goal changes per second.
    pub const RATE_HZ: f64 = 10.0;
    /// Goals taken back to back before the rate applies.
    pub const BURST: f64 = 3.0;

    /// An inbox for the robot of `scenario`.
    pub fn new(scenario: &Scenario) -> Self {
        Self {
            layout: scenario.layout(),
            bounds: scenario.shape_bounds(),
            pending: None,
            bucket: TokenBucket::new(Self::RATE_HZ, Self::BURST),
            limiting: false,
            last_drop_s: f64::NEG_INFINITY,
            last_sender: None,
            counts: GoalCounts::default(),
        }
    }

    /// Goal number `seq` of sender `sender` arrived at clock `now_s`: it
    /// replaces any goal still waiting (counted as dropped, as are the
    /// sender's goals missing between two seqs). Returns true when this
    /// starts an episode of dropping (log it once).
    pub fn receive(&mut self, goal: [f64; 3], sender: u64, seq: u64, now_s: f64) -> bool {
        // A new sender's goals before this one never arrived either.
        let last = match self.last_sender {
            Some((id, last)) if id == sender => last,
            _ => 0,
        };
        let mut dropped = seq.saturating_sub(last + 1);
        self.last_sender = Some((sender, seq));
        if self.pending.replace(goal).is_some() {
            dropped += 1;
        }
        if dropped == 0 {
            return false;
        }
        self.counts.dropped += dropped;
        self.last_drop_s = now_s;
        let starts = !self.limiting;
        self.limiting = true;
        starts
    }

    /// At clock `now_s` (s): the waiting goal's verdict if the rate lets
    /// one through now; `None` if none waits or it must wait.
    pub fn take(&mut self, now_s: f64) -> Option<GoalVerdict> {
        self.bucket.refill(now_s);
        if now_s - self.last_drop_s > 1.0 {
            self.limiting = false;
        }
        if self.pending.is_none() || self.bucket.take(now_s).is_err() {
            return None;
        }
        let goal = self.pending.take()?;
        let verdict = self.check(&goal);
        match verdict {
            GoalVerdict::Taken(_) => self.counts.taken += 1,
            GoalVerdict::Refused(_) => self.counts.refused += 1,
        }
        Some(verdict)
    }

    /// Whether `goal` (m) is one this robot can reach (obstacles aside:
    /// the planner, if on, finds the way or reports why not).
    pub fn check(&self, goal: &[f64; 3]) -> GoalVerdict {
        let p = Vector3::from(*goal);
        if !p.iter().all(|v| v.is_finite()) {
            return GoalVerdict::Refused(format!("goal {goal:?} is not finite"));
        }
        match sprout_planner::within_reach(&self.layout, &self.bounds, &p) {
            Ok(()) => GoalVerdict::Taken(p),
            Err(why) => GoalVerdict::Refused(format!(
                "goal [{:.3}, {:.3}, {:.3}] m: {}",
                p.x,
                p.y,
                p.z,
                match why {
                    Unreachable::BeyondReach =>
                        "farther from the base than the longest robot reaches",
                    Unreachable::NeedsRetraction => "needs a shorter robot",
                    Unreachable::OutsideBounds =>
                        "no configuration within the bounds puts the tip there",
                    Unreachable::GoalBlocked => "blocked",
                }
            )),
        }
    }

    /// The counts so far.
    pub fn counts(&self) -> GoalCounts {
        self.counts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn goal(p: [f64; 3]) -> [f64; 3] {
        p
    }

    fn inbox() -> GoalInbox {
        GoalInbox::new(&Scenario::load("obstacle-avoidance").unwrap())
    }

    #[test]
    fn goals_are_checked_against_the_model() {
        let b = inbox();
        assert!(matches!(
            b.check(&goal([0.2, 0.1, 0.7])),
            GoalVerdict::Taken(_)
        ));
        for bad in [[f64::NAN, 0.0, 0.5], [0.0, f64::INFINITY, 0.5]] {
            let GoalVerdict::Refused(why) = b.check(&goal(bad)) else {
                panic!("{bad:?} taken")
            };
            assert!(why.contains("not finite"), "{why}");
        }
        let GoalVerdict::Refused(why) = b.check(&goal([0.0, 0.0, 50.0])) else {
            panic!("50 m taken")
        };
        assert!(why.contains("longest robot"), "{why}");
    }

    /// A flood: at most the burst then RATE_HZ per second are taken, the
    /// rest dropped and counted, the newest always the one taken; one
    /// episode start per flood.
    #[test]
    fn a_flood_of_goals_is_rate_limited_newest_first() {
        let mut b = inbox();
        let (mut starts, mut taken) = (0, Vec::new());
        for k in 0..1000u64 {
            // 1 kHz for 1 s, positions numbered by k.
            let t = k as f64 * 1e-3;
            if b.receive(goal([0.2, 0.1, 0.5 + k as f64 * 1e-4]), 7, k + 1, t) {
                starts += 1;
            }
            if let Some(GoalVerdict::Taken(p)) = b.take(t) {
                taken.push(((p.z - 0.5) / 1e-4).round() as usize);
            }
        }
        let c = b.counts();
        assert!(
            (10..=14).contains(&c.taken),
            "{c:?}: burst 3 + 10/s over 1 s"
        );
        let waiting = u64::from(b.pending.is_some());
        assert_eq!(c.taken + c.dropped + waiting, 1000, "{c:?}");
        assert_eq!(starts, 1, "one episode");
        // Each taken goal was the newest at its time.
        assert!(taken.windows(2).all(|w| w[1] > w[0]), "{taken:?}");
        // After the flood the newest waiting goal is taken once allowed.
        // Goals 1001..1004 of the sender lost before they were read.
        b.receive(goal([0.2, 0.1, 0.6]), 7, 1005, 1.0);
        assert_eq!(b.counts().dropped, c.dropped + 4 + waiting);
        assert!(matches!(b.take(1.2), Some(GoalVerdict::Taken(p)) if (p.z - 0.6).abs() < 1e-12));
    }
}
