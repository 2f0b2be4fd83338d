//! The controller's process (`sprout-controller`): answers plant states with
//! growth inputs. Lockstep waits for each state and its window; realtime
//! samples the newest state every `Ts`, with a preparation phase before the
//! sampling instant.

mod episode;
mod guard;
pub mod wire;

use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use nalgebra::Vector3;
use sprout_common::sections::Shape;
use sprout_common::{PlantFlags, ReferencePoint, StallWatch};
use sprout_ipc::msg::{
    ControlInput, PlantState, PredictedPath, ReferenceWindow, now_ns, window_at,
};
use sprout_node::time::{sim_now, sleep_until, stamp_at, tight_timer_slack};
use sprout_node::wait::{spin_for, wait_matching};
use sprout_node::{Clock, ProcessArgs, open_role};

use crate::{StepInput, StepStatus};
use episode::Condition;
pub use guard::{state_problem, window_problem};
use wire::fill_input;

/// How long the realtime controller busy-polls for the first state after
/// its sampling instant (a bit more than one 1 kHz plant tick).
const FRESH_SPIN: Duration = Duration::from_micros(1500);

/// How early the realtime controller wakes before its sampling instant: a
/// timer wake-up of an idle virtual CPU is now and then several hundred µs
/// late (≈ 1 % of a core at 10 Hz).
const PRE_WAKE: Duration = Duration::from_micros(1000);

/// The controller process: answers plant states with growth inputs.
///
/// Fault behaviour (realtime): no fresh plant state → publish nothing
/// (nothing it cannot stand behind) and resume, from a cold start, when
/// states return; a reference that stopped → follow the last window to its
/// end, then hold u = 0; a bad state or window → u = 0 with status
/// `rejected_input`, never the solver. Each is logged when it starts and
/// when it clears. In lockstep a silent peer ends the process (exit 1).
pub fn run_controller(args: &ProcessArgs) -> Result<()> {
    let scenario = args.load_scenario()?;
    let instance = args.instance()?;
    let link = open_role("controller", &instance)?;
    let mut states = link.subscriber::<PlantState>()?;
    let mut resubscribed = Instant::now();
    let windows = link.subscriber::<ReferenceWindow>()?;
    let inputs = link.publisher::<ControlInput>()?;
    // The predicted tip path of each step, for recorders and viewers;
    // published after the input, off the state → input path.
    let plans = link.publisher::<PredictedPath>()?;
    let mut controller = crate::build(&scenario)?;
    sprout_node::log::started(
        args,
        &scenario.name,
        format_args!(
            "controller {} every {} s, horizon {}, mode {:?}",
            controller.name(),
            scenario.ts,
            scenario.controller.horizon,
            scenario.controller.mode
        ),
    );
    let ts = scenario.ts;
    let n = scenario.controller.horizon;
    let mut points = vec![ReferencePoint::default(); n];
    let mut tips = vec![Vector3::zeros(); n];
    let mut path = PredictedPath {
        dt: ts,
        ..PredictedPath::EMPTY
    };
    let mut window = ReferenceWindow::EMPTY;
    let mut have_window = false;
    let mut u_prev = Shape::zeros();
    // RTI's preparation phase runs before the sampling instant, on the
    // state predicted from the last one and the input applied since; the
    // step after the state arrives is then only the feedback phase.
    let rti = scenario.controller.kind == sprout_common::scenario::ControllerKind::Nmpc
        && scenario.controller.mode == sprout_common::scenario::SolveMode::Rti;
    let mut q_last: Option<Shape> = None;
    let mut prepared = false;
    let mut seq = 0u64;
    let mut last_state_seq = 0u64;
    let epoch = args.epoch();
    let mut k: u64 = 0;
    let refresh = || Ok(inputs.update_connections()?);
    // A state older than this is stale (the plant publishes every tick).
    let stale_after_ns = (0.5 * ts * 1e9) as u64;
    let mut plant_silent = Condition::new("no fresh plant state, not commanding").waiting(
        "waiting for the first plant state",
        "first plant state received",
    );
    let mut bad_state = Condition::new("rejected plant state, safe input");
    let mut bad_window = Condition::new("rejected reference window, safe input");
    let mut plan_lost = Condition::new("cannot publish the predicted path");
    // A goal run holding u = 0 away from the goal (`StallWatch`).
    let goal = scenario.stop_goal();
    let mut stall = StallWatch::default();
    let mut stalled = Condition::new(
        "stalled: holding u = 0 away from the goal, a stationary point of the OCP \
         (e.g. the body against obstacles it cannot pass without retracting)",
    );
    let mut reference_ended = Condition::new("reference window exhausted, holding u = 0").waiting(
        "waiting for the first reference window",
        "first reference window received",
    );
    // The input slot loaned in the realtime preparation phase.
    let mut loan = None;
    if args.clock == Clock::Realtime {
        tight_timer_slack();
    }
    loop {
        if link.termination_requested() {
            bail!("controller: terminated");
        }
        let state = match args.clock {
            Clock::Lockstep => wait_matching(&states, args.timeout(), &refresh, |s| {
                s.seq > last_state_seq
            })?
            .ok_or_else(|| anyhow!("controller: no new plant state within {:?}", args.timeout()))?,
            Clock::Realtime => {
                // Wake a little before the sampling instant and busy-poll
                // across it: a timer wake-up of a virtual CPU is 5–80 µs
                // late, sometimes far more, which would otherwise delay
                // taking the instant's state (or miss it and take the next
                // tick's).
                let t_k = k as f64 * ts;
                let instant_ns = stamp_at(epoch, t_k);
                sleep_until(epoch, t_k - PRE_WAKE.as_secs_f64());
                k += 1;
                // Preparation phase: everything that does not need the
                // state — the input's shared-memory slot and the newest
                // reference window — before the instant, off the
                // state → input path.
                loan = Some(inputs.loan()?);
                if let Some(w) = windows.latest()? {
                    window = w;
                    have_window = true;
                }
                prepared = false;
                if let Some(q) = q_last.filter(|_| rti && have_window)
                    && window_problem(&window).is_none()
                    && window.time_of(window.len().saturating_sub(1)) >= t_k
                    && window_at(&window, t_k, ts, &mut points).is_ok()
                {
                    controller.prepare(&StepInput {
                        t: t_k,
                        q: q + ts * u_prev,
                        u_prev,
                        window: &points,
                    });
                    prepared = true;
                }
                // The plant publishes every tick: take the first state
                // published at or after the sampling instant (already here
                // if this process woke late), or the newest if none comes.
                let newest = states.latest()?;
                if newest.is_some_and(|s| s.has(PlantFlags::FINAL)) {
                    return Ok(());
                }
                let at_instant =
                    |s: &PlantState| s.stamp_ns >= instant_ns || s.has(PlantFlags::FINAL);
                let newest_seq = newest.map_or(last_state_seq, |s| s.seq);
                let fresh = match newest.filter(at_instant) {
                    Some(s) => Some(s),
                    // Due within one plant tick: busy-poll for it (≤ PRE_WAKE
                    // + FRESH_SPIN per Ts, 1–2.5 % of a core at 10 Hz) instead
                    // of an event wake-up on the state → controller path,
                    // then fall back to sleeping on the event.
                    None => match spin_for(&states, PRE_WAKE + FRESH_SPIN, at_instant)? {
                        Some(s) => Some(s),
                        None => wait_matching(&states, Duration::from_millis(20), &refresh, |s| {
                            s.seq > newest_seq || s.has(PlantFlags::FINAL)
                        })?,
                    },
                };
                let candidate = fresh.or(newest).filter(|s| {
                    s.seq != last_state_seq && now_ns().saturating_sub(s.stamp_ns) <= stale_after_ns
                });
                let t_now = sim_now(epoch);
                match candidate {
                    Some(s) => {
                        if plant_silent.set(false, t_now, String::new) {
                            // The plant came back (maybe a new one): plan afresh.
                            controller.reset();
                        }
                        s
                    }
                    None => {
                        plant_silent.set(true, t_now, || "no plant state newer than 0.5·Ts".into());
                        // A plant restarted after a crash is not always seen
                        // by subscribers that knew the dead one: subscribe
                        // afresh once a second while it is silent.
                        if resubscribed.elapsed() > Duration::from_secs(1) {
                            states = link.subscriber::<PlantState>()?;
                            resubscribed = Instant::now();
                        }
                        continue;
                    }
                }
            }
        };
        let received = now_ns();
        if state.has(PlantFlags::FINAL) {
            return Ok(());
        }
        if state.seq <= last_state_seq && args.clock == Clock::Lockstep {
            continue;
        }
        last_state_seq = state.seq;
        if state.q.iter().all(|v| v.is_finite()) {
            q_last = Some(state.q_shape());
        }
        let t = state.sim_time;
        // Reference: lockstep waits for the window of this state; realtime
        // takes the newest.
        match args.clock {
            Clock::Lockstep => {
                if !(have_window && window.t0 == t) {
                    window = wait_matching(&windows, args.timeout(), &refresh, |w| w.t0 == t)?
                        .ok_or_else(|| {
                            anyhow!(
                                "controller: no reference window for t = {t} within {:?}",
                                args.timeout()
                            )
                        })?;
                    have_window = true;
                }
            }
            // Taken in the preparation phase; but the reference publishes
            // its first window only once it has seen the plant's first
            // state, after the first preparation looked. Wait for it (at
            // most Ts/2) instead of answering that state with u = 0: which
            // of the two happened was a race, and the u = 0 lost a period.
            // Only for the first state answered (`seq` 0): without a
            // reference at all, every later state is answered at once
            // (u = 0, `fallback_zero`), not Ts/2 late.
            Clock::Realtime if !have_window && seq == 0 => {
                let first = Duration::from_secs_f64(0.5 * ts);
                if let Some(w) = wait_matching(&windows, first, &refresh, |_| true)? {
                    window = w;
                    have_window = true;
                }
            }
            Clock::Realtime => {}
        }
        seq += 1;
        let mut planned = 0;
        let mut solved = false;
        let mut input = ControlInput::answering(seq, &state, received, &Shape::zeros());
        let state_fault = state_problem(&state, &scenario);
        let window_fault = if have_window {
            window_problem(&window)
        } else {
            None
        };
        let exhausted = !have_window || window.time_of(window.len().saturating_sub(1)) < t;
        bad_state.set(state_fault.is_some(), t, || {
            state_fault.clone().unwrap_or_default()
        });
        bad_window.set(window_fault.is_some(), t, || {
            window_fault.clone().unwrap_or_default()
        });
        if state_fault.is_some() || window_fault.is_some() {
            input.status = StepStatus::RejectedInput.code();
        } else if exhausted {
            reference_ended.set(true, t, || {
                if have_window {
                    format!(
                        "last window ends at t = {:.3} s",
                        window.time_of(window.len() - 1)
                    )
                } else {
                    "no window yet".into()
                }
            });
            input.status = StepStatus::FallbackZero.code();
        } else {
            if reference_ended.set(false, t, String::new) {
                controller.reset();
            }
            // A prepared RTI step keeps the window of its preparation (at
            // the sampling instant t_k, ≤ one plant tick before t).
            if !prepared {
                window_at(&window, t, ts, &mut points)?;
            }
            let report = controller.step(&StepInput {
                t,
                q: state.q_shape(),
                u_prev,
                window: &points,
            });
            fill_input(&mut input, &report);
            solved = true;
        }
        match loan.take() {
            Some(slot) => slot.publish(&input)?,
            None => inputs.publish(&input)?,
        };
        // Off the state → input path from here on.
        if solved {
            planned = controller.predicted_tips(&mut tips);
        }
        u_prev = input.u_shape();
        if let Some(g) = goal {
            if solved {
                stall.record(&u_prev);
            } else {
                stall.clear();
            }
            let away = (Vector3::from(state.p) - g).norm();
            stalled.set(
                stall.stalled() && away >= scenario.goal_tolerance,
                t,
                || {
                    format!(
                        "u = 0 for {} steps, the goal {away:.3} m away",
                        stall.steps()
                    )
                },
            );
        }
        path.seq = seq;
        path.state_seq = state.seq;
        path.sim_time = t;
        path.set_tips(&tips[..planned]);
        // Nobody in the loop reads the path: losing it must not stop control.
        if let Err(e) = plans.publish(&path) {
            plan_lost.set(true, t, || format!("{e}"));
        } else {
            plan_lost.set(false, t, String::new);
        }
    }
}
