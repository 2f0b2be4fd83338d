//! The realtime plant loop: ticks on the wall clock, inputs taken the
//! moment they arrive, watchdog, shutdown.

use anyhow::{Result, bail};
use nalgebra::Vector3;
use sprout_common::sections::{MAX_DOF, Shape};
use sprout_common::{PlantFlags, Scenario};
use sprout_ipc::link::{Link, LinkError, Loan, Publisher, Subscriber};
use sprout_ipc::msg::{ControlInput, PlantState, StateEstimate, now_ns};
use sprout_node::time::{sim_time_at, sleep_until, stamp_at, tight_timer_slack};
use sprout_node::{ProcessArgs, open_role, sched};

use super::episodes::Episodes;
use super::served::{EstimatedRobot, Served};
use super::{FIFO_REST_NS, LastStep, PlantWait, commanded};
use crate::{Plant, Robot, Watchdog};
use sprout_common::takeover::{Admission, InputGate};

/// Serve a robot in the plant role in realtime: the timing, the watchdog
/// (safe input u = 0 after `plant.watchdog_periods · Ts` without a fresh
/// input), publishing and shutdown of `sprout-plant`, around any [`Robot`]
/// — the simulator, or a hardware bridge.
///
/// `on_input(input, received_ns)` is called with every input the moment the
/// loop takes it, before the robot is driven with it: a robot that forwards
/// inputs asynchronously (a device bridge) uses it to gate what it sends by
/// the age of the input (`docs/bridge.md`, the watchdog rule). The
/// simulator passes `|_, _| {}`.
pub fn serve_robot<R: Robot>(
    args: &ProcessArgs,
    role: &str,
    robot: R,
    rate_hz: f64,
    wait: PlantWait,
    on_input: &mut dyn FnMut(&ControlInput, u64),
) -> Result<RunEnd> {
    let scenario = args.load_scenario()?;
    if *robot.layout() != scenario.layout() {
        bail!(
            "{role}: the robot has {} section(s), scenario `{}` {} (proximal_lengths)",
            robot.layout().sections(),
            scenario.name,
            scenario.layout().sections()
        );
    }
    let instance = args.instance()?;
    let link = open_role(role, &instance)?;
    let states = link.publisher::<PlantState>()?;
    let estimates = super::estimate_publisher(&link, &scenario)?;
    let inputs = link.subscriber::<ControlInput>()?;
    let watchdog = Watchdog::new(scenario.plant.watchdog_periods * scenario.ts);
    let plant = Plant::with_robot(robot, watchdog, None);
    // With `[plant.sensors]` the robot sends raw sensor readings: the
    // states carry the estimator's q.
    let mut exact;
    let mut estimated;
    let served: &mut dyn Served = match &scenario.plant.sensors {
        Some(spec) => {
            let sigma = initial_sigma(&scenario.layout());
            estimated = EstimatedRobot::new(plant, spec, &scenario, args.epoch(), &sigma);
            &mut estimated
        }
        None => {
            exact = plant;
            &mut exact
        }
    };
    plant_realtime(
        args,
        &scenario,
        &link,
        (&states, estimates.as_ref()),
        &inputs,
        served,
        PlantFlags::NONE,
        rate_hz,
        wait,
        on_input,
    )
}

/// How far a real robot may be from the scenario's initial configuration
/// at start: 1 cm of length, 0.05 rad of each angle.
fn initial_sigma(layout: &sprout_common::sections::SectionLayout) -> Shape {
    Shape::from_fn(|i, _| match i {
        0 => 0.01,
        i if i < layout.dof() => 0.05,
        _ => 0.0,
    })
}

/// How a realtime plant run ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunEnd {
    /// The goal ended it (`stop_at_goal`), not the duration.
    pub at_goal: bool,
    /// The tip of the last state published (m): measured, or estimated.
    pub tip: Vector3<f64>,
}

/// The simulated robot needs no gate of its own: [`Plant::advance`] drives
/// it with the held input only for [`crate::Watchdog::fresh_span`], i.e. up
/// to `received + watchdog` in plant time (a stalled loop that catches up
/// replays the stall in plant time and stops at that deadline too), and an
/// input taken during such a catch-up is fed at the tick being integrated,
/// no later than its receipt in plant time, so its deadline comes no later
/// than `receipt + watchdog` — no simulated instant is ever driven by an
/// input older than the rule.
#[allow(clippy::too_many_arguments)]
pub(super) fn plant_realtime(
    args: &ProcessArgs,
    scenario: &Scenario,
    link: &Link,
    (states, estimates): (&Publisher<PlantState>, Option<&Publisher<StateEstimate>>),
    inputs: &Subscriber<ControlInput>,
    plant: &mut dyn Served,
    disturbed: PlantFlags,
    rate_hz: f64,
    wait: PlantWait,
    on_input: &mut dyn FnMut(&ControlInput, u64),
) -> Result<RunEnd> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        bail!("plant: rate must be > 0 Hz, got {rate_hz}");
    }
    let clock = TickClock {
        epoch: args.epoch(),
        dt: 1.0 / rate_hz,
        tick_spin_ns: wait.tick_spin_us.saturating_mul(1000),
        spin_always: wait.spins_always(),
        fifo: sched::at_fifo(),
    };
    let dt = clock.dt;
    let duration = scenario.duration;
    let goal = scenario.stop_goal();
    let mut tick_no: u64 = 0;
    let layout = *plant.layout();
    let mut step = LastStep::new(PlantFlags::NO_INPUT_YET);
    let mut next_slot: Option<Loan<'_, PlantState>> = None;
    sprout_node::log::started(
        args,
        &scenario.name,
        format_args!(
            "plant {rate_hz} Hz, controller period {} s, watchdog {:.3} s, duration {} s",
            scenario.ts,
            plant.watchdog_timeout(),
            scenario.duration
        ),
    );
    let mut taking = Taking {
        episodes: Episodes::new(plant.watchdog_timeout()),
        gate: InputGate::new(plant.watchdog_timeout()),
    };
    tight_timer_slack();
    sleep_until(clock.epoch, 0.0);
    loop {
        if link.termination_requested() {
            bail!("plant: terminated");
        }
        let t = tick_no as f64 * dt;
        let (q, p, sensed) = plant.published();
        let tip = plant.true_tip();
        let stale = plant.stale();
        taking.episodes.device(stale, t);
        let at_goal = !stale && goal.is_some_and(|g| (tip - g).norm() < scenario.goal_tolerance);
        let last = at_goal || t >= duration - 0.5 * dt;
        let mut state = step.state(tick_no + 1, t, &layout, &q, &p, disturbed | sensed);
        if stale {
            // A bridge without a current measurement: the device is stopped
            // (or unreachable); say so rather than pass old q off as new.
            state.raise(PlantFlags::DEVICE_STALE | PlantFlags::SAFE_INPUT);
            state.u_applied = [0.0; MAX_DOF];
        }
        if last {
            state.raise(PlantFlags::FINAL);
        }
        match next_slot.take() {
            Some(slot) => slot.publish(&state)?,
            None => states.publish(&state)?,
        };
        super::publish_estimate(estimates, plant, state.seq, t)?;
        if last {
            return Ok(RunEnd {
                at_goal,
                tip: Vector3::from(state.p),
            });
        }
        // The next state's slot, loaned now rather than at the tick.
        next_slot = Some(states.loan()?);
        integrate_tick(&clock, t, inputs, plant, &mut step, &mut taking, on_input)?;
        tick_no += 1;
        taking.episodes.tick(step.flags, t + dt);
    }
}

/// The realtime loop's tick grid and how it waits within a tick (see
/// [`PlantWait`]).
struct TickClock {
    /// CLOCK_MONOTONIC (ns) of simulated time 0.
    epoch: u64,
    /// Tick length (s).
    dt: f64,
    tick_spin_ns: u64,
    spin_always: bool,
    fifo: bool,
}

impl TickClock {
    /// When the wait for an input in the tick starting at `t` turns from
    /// sleeping to busy-polling (ns). Pinned or --spin: busy-poll
    /// throughout (at SCHED_FIFO after a short rest, see [`FIFO_REST_NS`]);
    /// else sleep to just before the tick's end `end_ns`.
    fn spin_from(&self, t: f64, end_ns: u64) -> u64 {
        if !self.spin_always {
            end_ns.saturating_sub(self.tick_spin_ns)
        } else if self.fifo {
            stamp_at(self.epoch, t) + FIFO_REST_NS
        } else {
            0
        }
    }
}

/// How the loop takes inputs: the takeover rule and the episodes it logs.
struct Taking {
    episodes: Episodes,
    gate: InputGate,
}

/// Integrate `[t, t + dt)` and record it in `step`. Sleeps on the input
/// event rather than the clock, so a new input is taken the moment it
/// arrives: the part of the tick before it runs on the old input (exact
/// ZOH either way).
fn integrate_tick(
    clock: &TickClock,
    t: f64,
    inputs: &Subscriber<ControlInput>,
    plant: &mut dyn Served,
    step: &mut LastStep,
    taking: &mut Taking,
    on_input: &mut dyn FnMut(&ControlInput, u64),
) -> Result<()> {
    let (epoch, dt) = (clock.epoch, clock.dt);
    let layout = *plant.layout();
    let end = t + dt;
    let mut now_t = t;
    let mut moved = Shape::zeros();
    let mut tick_flags = PlantFlags::NONE;
    let end_ns = stamp_at(epoch, end);
    loop {
        let now = now_ns();
        if now >= end_ns {
            break;
        }
        // Every queued input goes through the takeover rule in order, so a
        // refused one published after the controller's cannot hide it.
        let mut how = Admission::First;
        let mut admit = |i: &ControlInput| {
            let at = sim_time_at(now_ns(), epoch).clamp(now_t, end);
            let verdict = taking.gate.admit(i.controller_id, i.seq, at);
            match verdict {
                Admission::Dropped(why) => taking.episodes.dropped(i, why, at),
                _ => how = verdict,
            }
            verdict.taken()
        };
        let input =
            match inputs.latest_admitted_until(end_ns, clock.spin_from(t, end_ns), &mut admit) {
                Err(LinkError::Interrupted { .. }) => bail!("plant: terminated"),
                other => other?,
            };
        if let Some(input) = input {
            // Received = applied: the simulated robot takes the input at
            // this instant (t_in), the integration below only catches up
            // with the old one.
            let received = now_ns();
            let t_in = sim_time_at(received, epoch).clamp(now_t, end);
            let part = plant.advance(t_in - now_t, now_t);
            moved += part.u_applied * (t_in - now_t);
            tick_flags |= part.flags;
            now_t = t_in;
            step.held = (input.seq, received);
            let u = commanded(&input, &layout);
            taking
                .episodes
                .input(&input, how, &u, layout.sections(), t_in);
            on_input(&input, received);
            plant.set_input(&u, t_in);
        }
    }
    let part = plant.advance(end - now_t, now_t);
    moved += part.u_applied * (end - now_t);
    tick_flags |= part.flags;
    step.u_applied = moved / dt;
    step.flags = tick_flags;
    Ok(())
}
