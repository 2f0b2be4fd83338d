//! The reference's process (`sprout-reference`): publishes reference
//! windows, one per plant state in lockstep, at its own rate in realtime
//! with time taken from the plant's clock; with the planner on, each
//! planning attempt on `growth_plan` right after the window it shaped.

use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use sprout_common::scenario::MAX_HORIZON;
use sprout_common::sections::Shape;
use sprout_common::{PlantFlags, ReferencePoint, Scenario};
use sprout_ipc::link::{Link, Publisher, Subscriber};
use sprout_ipc::msg::{Goal, GrowthPlan, PlantState, ReferenceWindow, now_ns};
use sprout_node::wait::wait_matching;
use sprout_node::{Clock, ProcessArgs, open_role};

use sprout_node::log::{info, warn};

use crate::Reference;
use crate::goals::{GoalInbox, GoalVerdict};
use crate::plan::{FollowEvent, PlanFollower};
use crate::wire::growth_plan;

/// The reference process: publishes reference windows (and, with the
/// planner on, each planning attempt as a `GrowthPlan`).
pub fn run_reference(args: &ProcessArgs, rate_hz: f64) -> Result<()> {
    let scenario = args.load_scenario()?;
    let instance = args.instance()?;
    let link = open_role("reference", &instance)?;
    let states = link.subscriber::<PlantState>()?;
    let rate = match args.clock {
        Clock::Lockstep => "one window per plant state".to_string(),
        Clock::Realtime => format!("windows at {rate_hz} Hz"),
    };
    sprout_node::log::started(
        args,
        &scenario.name,
        format_args!(
            "{rate}, {} samples of {} s",
            scenario.controller.horizon, scenario.ts
        ),
    );
    let mut out = Windows::new(&scenario, &link)?;
    let r = match args.clock {
        Clock::Lockstep => reference_lockstep(args, &link, &states, &mut out),
        Clock::Realtime => reference_realtime(args, &link, states, &mut out, rate_hz),
    };
    let c = out.inbox.counts();
    info!(
        "stopped after {} windows; goals at run time: {} taken, {} refused, {} dropped by the rate limit",
        out.seq, c.taken, c.refused, c.dropped
    );
    r
}

/// Goals queued between two windows (a sender faster than the windows
/// loses the oldest; the reference counts them by their seq).
const GOAL_BUFFER: usize = 16;

/// The windows this process publishes: numbered 1, 2, … and sampled every
/// `ts` from the time they start at.
struct Windows {
    reference: Reference,
    /// With the scenario's planner on: the windows follow the growth plan.
    follower: Option<PlanFollower>,
    /// The planner failure last logged (each is logged when it starts).
    last_failure: Option<String>,
    ts: f64,
    points: [ReferencePoint; MAX_HORIZON],
    window: ReferenceWindow,
    seq: u64,
    publisher: Publisher<ReferenceWindow>,
    /// Each planning attempt, for recorders and viewers (only with a follower).
    growth: Option<Publisher<GrowthPlan>>,
    growth_seq: u64,
    /// Goals sent at run time (`sprout goal`).
    goals: Subscriber<Goal>,
    inbox: GoalInbox,
    /// The refusal last logged (a repeated one is not logged again).
    last_refusal: Option<String>,
}

impl Windows {
    fn new(scenario: &Scenario, link: &Link) -> Result<Self> {
        let follower = PlanFollower::from_scenario(scenario);
        let growth = match follower {
            Some(_) => Some(link.publisher::<GrowthPlan>()?),
            None => None,
        };
        Ok(Self {
            reference: Reference::from_spec(&scenario.reference),
            follower,
            last_failure: None,
            ts: scenario.ts,
            points: [ReferencePoint::default(); MAX_HORIZON],
            window: ReferenceWindow::EMPTY,
            seq: 0,
            publisher: link.publisher::<ReferenceWindow>()?,
            growth,
            growth_seq: 0,
            goals: link.subscriber_with_buffer::<Goal>(GOAL_BUFFER)?,
            inbox: GoalInbox::new(scenario),
            last_refusal: None,
        })
    }

    /// Take the goals sent since the last window: the newest one the rate
    /// limit lets through replaces the reference (and the plan's goal).
    fn take_goals(&mut self) -> Result<()> {
        let now = now_ns() as f64 * 1e-9;
        while let Some(g) = self.goals.next()? {
            if self.inbox.receive(g.position, g.sender_id, g.seq, now) {
                warn!(
                    "goals arrive faster than {} per second: only the newest is taken, the rest dropped",
                    GoalInbox::RATE_HZ
                );
            }
        }
        match self.inbox.take(now) {
            Some(GoalVerdict::Taken(p)) => {
                info!(
                    "new goal [{:.3}, {:.3}, {:.3}] m: the reference goes there from this window",
                    p.x, p.y, p.z
                );
                self.last_refusal = None;
                self.reference = Reference::Goal(p);
                if let Some(f) = self.follower.as_mut() {
                    f.set_goal(p);
                }
            }
            Some(GoalVerdict::Refused(why)) if self.last_refusal.as_ref() != Some(&why) => {
                warn!("refused {why}; the reference keeps its goal");
                self.last_refusal = Some(why);
            }
            Some(GoalVerdict::Refused(_)) | None => {}
        }
        Ok(())
    }

    /// Publish the window that starts at `t0` (s), the plant then at `q`;
    /// after it, the planning attempt this window made, if any.
    fn publish(&mut self, t0: f64, q: &Shape) -> Result<()> {
        sprout_node::log::set_sim_time(t0);
        self.take_goals()?;
        self.seq += 1;
        let mut attempt = None;
        match self.follower.as_mut() {
            Some(f) => {
                let start = Instant::now();
                let event = f.update(t0, q);
                let took = start.elapsed().as_secs_f64();
                attempt = growth_plan(&event, f.plan(), t0, took);
                self.log_planning(&event);
                if let Some(f) = &self.follower {
                    f.window_into(t0, self.ts, &mut self.points);
                }
            }
            None => self.reference.window_into(t0, self.ts, &mut self.points),
        }
        self.window.seq = self.seq;
        self.window.t0 = t0;
        self.window.dt = self.ts;
        self.window.set_points(&self.points)?;
        self.publisher.publish(&self.window)?;
        if let Some(growth) = &self.growth {
            match attempt.as_mut() {
                Some(m) => {
                    self.growth_seq += 1;
                    m.seq = self.growth_seq;
                    m.window_seq = self.seq;
                    growth.publish(m)?;
                }
                // A viewer that came since gets the newest attempt (history).
                None => growth.update_connections()?,
            }
        }
        Ok(())
    }

    /// A new plan is logged; a failure once when an episode of failed
    /// attempts begins, not at every retry nor when a retry fails for
    /// another reason (the reference is the goal until a plan is found).
    fn log_planning(&mut self, event: &FollowEvent) {
        match event {
            FollowEvent::Kept => {}
            FollowEvent::Planned => {
                self.last_failure = None;
                if let Some(plan) = self.follower.as_ref().and_then(|f| f.plan()) {
                    info!(
                        "growth plan: {} knots, {:.2} s of motion",
                        plan.knots().len(),
                        plan.duration()
                    );
                }
            }
            FollowEvent::Failed(outcome) => {
                if self.last_failure.is_none() {
                    let why = format!("{outcome:?}");
                    warn!("growth planner: {why}; the reference is the goal until a plan is found");
                    self.last_failure = Some(why);
                }
            }
        }
    }

    fn refresh(&self) -> Result<()> {
        self.publisher.update_connections()?;
        if let Some(g) = &self.growth {
            g.update_connections()?;
        }
        Ok(())
    }
}

/// One window per plant state, starting at its time, until the final state.
fn reference_lockstep(
    args: &ProcessArgs,
    link: &Link,
    states: &Subscriber<PlantState>,
    out: &mut Windows,
) -> Result<()> {
    loop {
        if link.termination_requested() {
            bail!("reference: terminated");
        }
        let refresh = || out.refresh();
        let Some(state) = wait_matching(states, args.timeout(), &refresh, |_| true)? else {
            bail!("reference: no plant state within {:?}", args.timeout());
        };
        if state.has(PlantFlags::FINAL) {
            return Ok(());
        }
        out.publish(state.sim_time, &state.q_shape())?;
    }
}

/// Windows at `rate_hz` on the wall clock. Time comes from the plant (the
/// master clock): the newest state's sim time plus its age, so the windows
/// line up with the plant's time however the processes were started.
fn reference_realtime(
    args: &ProcessArgs,
    link: &Link,
    mut states: Subscriber<PlantState>,
    out: &mut Windows,
    rate_hz: f64,
) -> Result<()> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        bail!("reference: rate must be > 0 Hz, got {rate_hz}");
    }
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut resubscribed = Instant::now();
    let refresh = || out.refresh();
    let mut newest = wait_matching(&states, args.timeout(), &refresh, |_| true)?
        .ok_or_else(|| anyhow!("reference: no plant state within {:?}", args.timeout()))?;
    let mut next = Instant::now();
    let mut plant_quiet = false;
    loop {
        if link.termination_requested() {
            bail!("reference: terminated");
        }
        if let Some(state) = states.latest()? {
            newest = state;
        }
        if newest.has(PlantFlags::FINAL) {
            return Ok(());
        }
        let age = now_ns().saturating_sub(newest.stamp_ns) as f64 * 1e-9;
        if (age > 1.0) != plant_quiet {
            plant_quiet = age > 1.0;
            if plant_quiet {
                warn!(
                    "no plant state for {age:.1} s: windows follow the wall clock from the last one"
                );
            } else {
                info!("plant states again: no plant state cleared");
            }
        }
        if age > args.peer_timeout {
            bail!("reference: no plant state for {age:.1} s");
        }
        // A restarted plant may need a fresh subscription to be seen (as in
        // the controller).
        if age > 1.0 && resubscribed.elapsed() > Duration::from_secs(1) {
            states = link.subscriber::<PlantState>()?;
            resubscribed = Instant::now();
        }
        out.publish(newest.sim_time + age, &newest.q_shape())?;
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
}
