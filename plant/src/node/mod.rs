//! The plant's process (`sprout-plant`): the simulated robot, or any
//! [`Robot`](crate::Robot) such as a hardware bridge, served in the plant role over
//! iceoryx2. Lockstep advances one controller period per answered state
//! (deterministic, the numbers of `sprout sim`); realtime integrates on the
//! wall clock with the newest input held and the watchdog armed.

mod episodes;
mod realtime;
mod served;

use anyhow::{Result, anyhow, bail};
use clap::Args;
use nalgebra::Vector3;
use sprout_common::sections::{SectionLayout, Shape};
use sprout_common::{PlantFlags, Scenario};
use sprout_ipc::link::{Link, Publisher, Subscriber};
use sprout_ipc::msg::{ControlInput, PlantState, StateEstimate, now_ns, sections_ok};
use sprout_node::wait::wait_matching;
use sprout_node::{Clock, ProcessArgs, open_role, sched};

use crate::{PlantConfig, SensedPlant, SimulatedPlant};
use served::Served;

use realtime::plant_realtime;
pub use realtime::{RunEnd, serve_robot};

/// How the realtime plant waits between ticks and for inputs.
///
/// Sleeping costs no CPU, but a virtual CPU woken by a timer or an event runs
/// tens of microseconds late (more when the core is busy), and that lateness
/// is plant tick jitter and input latency. So by default the plant sleeps
/// most of a tick and busy-polls only the last `tick_spin_us` before it (a
/// small share of a core at 1 kHz). Pinned to a core of its own
/// (`--cpu`, `sprout run --pin`) it busy-polls all the time: the core is its
/// own, and nothing else then stands between it and a tick or an input.
#[derive(Debug, Clone, Copy, Args)]
pub struct PlantWait {
    /// Busy-poll all the time (the default when pinned with --cpu): lowest
    /// latency and jitter, one core busy.
    #[arg(long)]
    pub spin: bool,
    /// Unpinned: busy-poll this long before each tick instead of sleeping to
    /// it (µs; 0 sleeps to the deadline).
    #[arg(long, default_value_t = PlantWait::DEFAULT.tick_spin_us)]
    pub tick_spin_us: u64,
}

impl PlantWait {
    /// Sleep to 100 µs before each tick, then busy-poll.
    pub const DEFAULT: PlantWait = PlantWait {
        spin: false,
        tick_spin_us: 100,
    };

    pub(crate) fn spins_always(&self) -> bool {
        self.spin || sched::pinned()
    }
}

impl Default for PlantWait {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// A plant busy-polling at SCHED_FIFO sleeps this long after each tick
/// (still woken at once by an input): the kernel stops a real-time task
/// that runs more than 950 ms in a second for the rest of it (RT bandwidth
/// limit), and 10 % asleep keeps it well clear of that.
pub(crate) const FIFO_REST_NS: u64 = 100_000;

/// What an input message commands a plant of `layout`: its `u`, or — for
/// an input of another robot (`sections` is not this plant's n) — a
/// non-finite one, which the plant rejects like any invalid input (safe
/// input u = 0, `SAFE_INPUT`).
pub(crate) fn commanded(input: &ControlInput, layout: &SectionLayout) -> Shape {
    if sections_ok(input.sections, layout) {
        input.u_shape()
    } else {
        Shape::repeat(f64::NAN)
    }
}

/// What a published state says about the step that led to it: the mean
/// input realised and the plant's flags over it, and the input held
/// (`seq`, receipt stamp; zeros before the first).
#[derive(Debug, Clone, Copy)]
pub(crate) struct LastStep {
    pub(crate) u_applied: Shape,
    pub(crate) flags: PlantFlags,
    pub(crate) held: (u64, u64),
}

impl LastStep {
    /// Before the first step: no input realised or held, `flags` raised.
    pub(crate) fn new(flags: PlantFlags) -> Self {
        Self {
            u_applied: Shape::zeros(),
            flags,
            held: (0, 0),
        }
    }

    /// State number `seq` at time `t` of the robot at `q` with its tip at
    /// `p`: the one construction both clocks publish (`disturbed` is
    /// raised with the step's flags).
    pub(crate) fn state(
        &self,
        seq: u64,
        t: f64,
        layout: &SectionLayout,
        q: &Shape,
        p: &Vector3<f64>,
        disturbed: PlantFlags,
    ) -> PlantState {
        let mut state = PlantState::new(
            seq,
            t,
            layout.sections(),
            q,
            p,
            &self.u_applied,
            self.flags | disturbed,
        );
        (state.input_seq, state.input_received_ns) = self.held;
        state
    }
}

/// The plant process: simulates the robot and publishes its state.
pub fn run_plant(args: &ProcessArgs, rate_hz: Option<f64>, wait: PlantWait) -> Result<()> {
    let scenario = args.load_scenario()?;
    let instance = args.instance()?;
    let link = open_role("plant", &instance)?;
    let states = link.publisher::<PlantState>()?;
    let estimates = estimate_publisher(&link, &scenario)?;
    let inputs = link.subscriber::<ControlInput>()?;
    let disturbed = if scenario.plant.disturbance.is_some() {
        PlantFlags::DISTURBED
    } else {
        PlantFlags::NONE
    };
    // With `[plant.sensors]` the states carry the estimator's q, not the
    // simulator's.
    let mut exact;
    let mut sensed;
    let plant: &mut dyn Served = match SensedPlant::from_scenario(&scenario) {
        Some(p) => {
            sensed = p;
            &mut sensed
        }
        None => {
            let config = PlantConfig::from_scenario(&scenario);
            exact = SimulatedPlant::new(&config, scenario.initial_shape());
            &mut exact
        }
    };
    match args.clock {
        Clock::Lockstep => plant_lockstep(
            args,
            &scenario,
            &link,
            (&states, estimates.as_ref()),
            &inputs,
            plant,
            disturbed,
        ),
        Clock::Realtime => {
            let rate = rate_hz.unwrap_or(scenario.plant.rate_hz);
            plant_realtime(
                args,
                &scenario,
                &link,
                (&states, estimates.as_ref()),
                &inputs,
                plant,
                disturbed,
                rate,
                wait,
                &mut |_, _| {},
            )
            .map(|_| ())
        }
    }
}

/// The estimate's publisher of a plant role with `[plant.sensors]`.
pub(crate) fn estimate_publisher(
    link: &Link,
    scenario: &Scenario,
) -> Result<Option<Publisher<StateEstimate>>> {
    match scenario.plant.sensors {
        Some(_) => Ok(Some(link.publisher::<StateEstimate>()?)),
        None => Ok(None),
    }
}

/// Publish the estimator's side of state `seq` at `t`, if there is one.
pub(crate) fn publish_estimate(
    estimates: Option<&Publisher<StateEstimate>>,
    plant: &dyn Served,
    seq: u64,
    t: f64,
) -> Result<()> {
    if let (Some(p), Some(mut m)) = (estimates, plant.estimate_message()) {
        m.seq = seq;
        m.sim_time = t;
        p.publish(&m)?;
    }
    Ok(())
}

fn plant_lockstep(
    args: &ProcessArgs,
    scenario: &Scenario,
    link: &Link,
    (states, estimates): (&Publisher<PlantState>, Option<&Publisher<StateEstimate>>),
    inputs: &Subscriber<ControlInput>,
    plant: &mut dyn Served,
    disturbed: PlantFlags,
) -> Result<()> {
    let ts = scenario.ts;
    let steps = scenario.steps();
    let goal = scenario.stop_goal();
    let layout = *plant.layout();
    let mut step = LastStep::new(PlantFlags::NONE);
    sprout_node::log::started(
        args,
        &scenario.name,
        format_args!("one step of {ts} s per answered state, {steps} steps"),
    );
    for k in 0..=steps {
        if link.termination_requested() {
            bail!("plant: terminated");
        }
        let t = k as f64 * ts;
        sprout_node::log::set_sim_time(t);
        let (q, p, sensed) = plant.published();
        let tip = plant.true_tip();
        let at_goal = goal.is_some_and(|g| (tip - g).norm() < scenario.goal_tolerance);
        let last = at_goal || k == steps;
        let mut state = step.state(k as u64 + 1, t, &layout, &q, &p, disturbed | sensed);
        if last {
            state.raise(PlantFlags::FINAL);
        }
        states.publish(&state)?;
        publish_estimate(estimates, plant, state.seq, t)?;
        if last {
            return Ok(());
        }
        let refresh = || Ok(states.update_connections()?);
        let input = wait_matching(inputs, args.timeout(), &refresh, |i| {
            i.state_seq == state.seq
        })?
        .ok_or_else(|| {
            anyhow!(
                "plant: no input answering state {} within {:?}",
                state.seq,
                args.timeout()
            )
        })?;
        step.held = (input.seq, now_ns());
        plant.set_input(&commanded(&input, &layout), t);
        let tick = plant.advance(ts, t);
        step.u_applied = tick.u_applied;
        step.flags = tick.flags;
    }
    Ok(())
}
