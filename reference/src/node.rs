//! The reference's process (`sprout-reference`): publishes reference
//! windows, one per plant state in lockstep, at its own rate in realtime
//! with time taken from the plant's clock.

use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use sprout_common::scenario::MAX_HORIZON;
use sprout_common::sections::Shape;
use sprout_common::{PlantFlags, ReferencePoint};
use sprout_ipc::msg::{PlantState, ReferenceWindow, now_ns};
use sprout_node::wait::wait_matching;
use sprout_node::{Clock, ProcessArgs, open_role};

use sprout_node::log::{info, warn};

use crate::Reference;
use crate::plan::{FollowEvent, PlanFollower};

/// The reference process: publishes reference windows.
pub fn run_reference(args: &ProcessArgs, rate_hz: f64) -> Result<()> {
    let scenario = args.load_scenario()?;
    let instance = args.instance()?;
    let link = open_role("reference", &instance)?;
    let windows = link.publisher::<ReferenceWindow>()?;
    let mut states = link.subscriber::<PlantState>()?;
    let mut resubscribed = Instant::now();
    let reference = Reference::from_spec(&scenario.reference);
    let mut follower = PlanFollower::from_scenario(&scenario);
    let mut last_failure: Option<String> = None;
    let ts = scenario.ts;
    let mut points = [ReferencePoint::default(); MAX_HORIZON];
    let mut window = ReferenceWindow::EMPTY;
    let mut seq = 0u64;
    let rate = match args.clock {
        Clock::Lockstep => "one window per plant state".to_string(),
        Clock::Realtime => format!("windows at {rate_hz} Hz"),
    };
    sprout_node::log::started(
        args,
        &scenario.name,
        format_args!(
            "{rate}, {} samples of {} s",
            scenario.controller.horizon, ts
        ),
    );
    let mut publish = |t0: f64, q: &Shape, window: &mut ReferenceWindow| -> Result<()> {
        sprout_node::log::set_sim_time(t0);
        seq += 1;
        match follower.as_mut() {
            Some(f) => {
                match f.update(t0, q) {
                    FollowEvent::Kept => {}
                    FollowEvent::Planned => {
                        last_failure = None;
                        if let Some(plan) = f.plan() {
                            info!(
                                "growth plan: {} knots, {:.2} s of motion",
                                plan.knots().len(),
                                plan.duration()
                            );
                        }
                    }
                    // A failure is logged when it first happens, not at
                    // every retry: the reference is the goal meanwhile.
                    FollowEvent::Failed(outcome) => {
                        let why = format!("{outcome:?}");
                        if last_failure.as_deref() != Some(why.as_str()) {
                            warn!(
                                "growth planner: {why}; the reference is the goal until a plan is found"
                            );
                            last_failure = Some(why);
                        }
                    }
                }
                f.window_into(t0, ts, &mut points);
            }
            None => reference.window_into(t0, ts, &mut points),
        }
        window.seq = seq;
        window.t0 = t0;
        window.dt = ts;
        window.set_points(&points)?;
        windows.publish(window)?;
        Ok(())
    };
    match args.clock {
        Clock::Lockstep => loop {
            if link.termination_requested() {
                bail!("reference: terminated");
            }
            let refresh = || Ok(windows.update_connections()?);
            let Some(state) = wait_matching(&states, args.timeout(), &refresh, |_| true)? else {
                bail!("reference: no plant state within {:?}", args.timeout());
            };
            if state.has(PlantFlags::FINAL) {
                return Ok(());
            }
            publish(state.sim_time, &state.q_shape(), &mut window)?;
        },
        Clock::Realtime => {
            if !(rate_hz.is_finite() && rate_hz > 0.0) {
                bail!("reference: rate must be > 0 Hz, got {rate_hz}");
            }
            // Time comes from the plant (the master clock): the newest
            // state's sim time plus its age, so the windows line up with the
            // plant's time however the processes were started.
            let period = Duration::from_secs_f64(1.0 / rate_hz);
            let refresh = || Ok(windows.update_connections()?);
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
                // See the controller: a restarted plant may need a fresh
                // subscription to be seen.
                if age > 1.0 && resubscribed.elapsed() > Duration::from_secs(1) {
                    states = link.subscriber::<PlantState>()?;
                    resubscribed = Instant::now();
                }
                publish(newest.sim_time + age, &newest.q_shape(), &mut window)?;
                next += period;
                std::thread::sleep(next.saturating_duration_since(Instant::now()));
            }
        }
    }
}
