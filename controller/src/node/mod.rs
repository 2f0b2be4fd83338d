//! The controller's process (`sprout-controller`): answers plant states with
//! growth inputs. Lockstep waits for each state and its window; realtime
//! samples the newest state every `Ts`, with a preparation phase before the
//! sampling instant.
//!
//! `realtime`: the sampling instant, its preparation phase and the state it
//! takes. `phases`: where each realtime period's time goes. `episode`: the
//! fault conditions the loop logs. `guard`: what makes a state or window
//! unusable. `wire`: reports into input messages.

mod episode;
mod guard;
pub mod phases;
mod realtime;
pub mod wire;

use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use nalgebra::Vector3;
use sprout_common::sections::Shape;
use sprout_common::{PlantFlags, ReferencePoint, Scenario};
use sprout_ipc::link::{Link, Loan, Publisher, Subscriber};
use sprout_ipc::msg::{
    ControlInput, PlantState, PredictedPath, ReferenceWindow, now_ns, window_at,
};
use sprout_node::time::tight_timer_slack;
use sprout_node::wait::wait_matching;
use sprout_node::{Clock, ProcessArgs, open_role};

use crate::{GrowthController, StepInput, StepStatus, UncertaintyHold};
use episode::Episodes;
pub use guard::{state_problem, window_problem};
use wire::fill_input;

/// The controller process: answers plant states with growth inputs.
///
/// Fault behaviour (realtime): no fresh plant state → publish nothing
/// (nothing it cannot stand behind) and resume, from a cold start, when
/// states return; a reference that stopped → follow the last window to its
/// end, then hold u = 0; a bad state or window → u = 0 with status
/// `rejected_input`, never the solver. Each is logged when it starts and
/// when it clears. In lockstep a silent peer ends the process (exit 1).
///
/// With `phases`, a realtime run writes where each period's time went
/// (`phases::HEADER`) to that file when it ends.
pub fn run_controller(args: &ProcessArgs, phases: Option<&std::path::Path>) -> Result<()> {
    let scenario = args.load_scenario()?;
    let instance = args.instance()?;
    let link = open_role("controller", &instance)?;
    let states = link.subscriber::<PlantState>()?;
    let windows = link.subscriber::<ReferenceWindow>()?;
    let inputs = link.publisher::<ControlInput>()?;
    // The predicted tip path of each step, for recorders and viewers;
    // published after the input, off the state → input path.
    let plans = link.publisher::<PredictedPath>()?;
    let ports = Ports {
        states,
        resubscribed: Instant::now(),
        windows,
        inputs: &inputs,
        plans,
    };
    let controller = crate::build(&scenario)?;
    let mut main = ControllerLoop::new(args, &scenario, &link, ports, controller);
    let ran = main.run();
    if let Some(path) = phases
        && args.clock == Clock::Realtime
    {
        main.phases.write_csv(path)?;
    }
    ran
}

/// The loop's ports. The states' subscriber is renewed while the plant is
/// silent (`resubscribed`: when it last was).
struct Ports<'a> {
    states: Subscriber<PlantState>,
    resubscribed: Instant,
    windows: Subscriber<ReferenceWindow>,
    inputs: &'a Publisher<ControlInput>,
    plans: Publisher<PredictedPath>,
}

/// The reference as the loop knows it: the newest window and the points
/// the controller is given.
struct Reference {
    window: ReferenceWindow,
    /// A window was received (`window` is not the empty placeholder).
    have: bool,
    points: Vec<ReferencePoint>,
}

impl Reference {
    /// Take `w` as the newest window.
    fn set(&mut self, w: ReferenceWindow) {
        self.window = w;
        self.have = true;
    }

    /// The time of the window's last point.
    fn ends_at(&self) -> f64 {
        self.window.time_of(self.window.len().saturating_sub(1))
    }
}

/// The controller's process loop and everything it carries between states.
struct ControllerLoop<'a> {
    args: &'a ProcessArgs,
    scenario: &'a Scenario,
    link: &'a Link,
    ports: Ports<'a>,
    controller: Box<dyn GrowthController + Send>,
    ts: f64,
    reference: Reference,
    /// The input answering the last state (u₋₁ of the next step).
    u_prev: Shape,
    /// The last finite configuration measured, RTI's prediction base.
    q_last: Option<Shape>,
    /// RTI's preparation phase runs before the sampling instant, on the
    /// state predicted from the last one and the input applied since; the
    /// step after the state arrives is then only the feedback phase.
    rti: bool,
    /// This period's preparation was done (realtime).
    prepared: bool,
    /// The input slot loaned in the realtime preparation phase.
    loan: Option<Loan<'a, ControlInput>>,
    /// Inputs answered so far, and the sequence number of the last state.
    seq: u64,
    last_state_seq: u64,
    /// This run's identity in every input ([`sprout_ipc::msg::run_identity`]).
    controller_id: u64,
    /// Realtime: the clock's epoch (ns) and the next sampling instant's
    /// index (t_k = k·Ts after it).
    epoch: u64,
    k: u64,
    /// A state older than this is stale (the plant publishes every tick).
    stale_after_ns: u64,
    /// The plan's predicted tips and the path message carrying them.
    tips: Vec<Vector3<f64>>,
    path: PredictedPath,
    episodes: Episodes,
    /// Holds u = 0 while the plant's estimate is uncertain.
    hold: UncertaintyHold,
    /// Realtime: each period's wake-up, preparation, wait, feedback, publish.
    phases: phases::PhaseLog,
}

impl<'a> ControllerLoop<'a> {
    fn new(
        args: &'a ProcessArgs,
        scenario: &'a Scenario,
        link: &'a Link,
        ports: Ports<'a>,
        controller: Box<dyn GrowthController + Send>,
    ) -> Self {
        let controller_id = sprout_ipc::msg::run_identity();
        sprout_node::log::started(
            args,
            &scenario.name,
            format_args!(
                "controller {} every {} s, horizon {}, mode {:?}, id {controller_id:016x}",
                controller.name(),
                scenario.ts,
                scenario.controller.horizon,
                scenario.controller.mode
            ),
        );
        let ts = scenario.ts;
        let n = scenario.controller.horizon;
        let c = &scenario.controller;
        Self {
            args,
            scenario,
            link,
            ports,
            controller,
            ts,
            reference: Reference {
                window: ReferenceWindow::EMPTY,
                have: false,
                points: vec![ReferencePoint::default(); n],
            },
            u_prev: Shape::zeros(),
            q_last: None,
            rti: c.kind == sprout_common::scenario::ControllerKind::Nmpc
                && c.mode == sprout_common::scenario::SolveMode::Rti,
            prepared: false,
            loan: None,
            seq: 0,
            last_state_seq: 0,
            controller_id,
            epoch: args.epoch(),
            k: 0,
            stale_after_ns: (0.5 * ts * 1e9) as u64,
            tips: vec![Vector3::zeros(); n],
            path: PredictedPath {
                dt: ts,
                ..PredictedPath::EMPTY
            },
            episodes: Episodes::new(scenario),
            hold: UncertaintyHold::default(),
            // One row per period of the scenario (a longer run logs its
            // start), sized now: the loop never allocates for it.
            phases: phases::PhaseLog::new(
                ((scenario.duration / ts).ceil() as usize + 2).min(1 << 20),
            ),
        }
    }

    /// Tell the input publisher's peers apart from dead ones (while waiting).
    fn refresh(&self) -> Result<()> {
        Ok(self.ports.inputs.update_connections()?)
    }

    /// Answer states until the plant's last one (or a fault in lockstep).
    fn run(&mut self) -> Result<()> {
        if self.args.clock == Clock::Realtime {
            tight_timer_slack();
        }
        loop {
            if self.link.termination_requested() {
                bail!("controller: terminated");
            }
            let state = match self.args.clock {
                Clock::Lockstep => self.next_lockstep_state()?,
                Clock::Realtime => match self.next_realtime_state()? {
                    Some(s) => s,
                    None => continue,
                },
            };
            let received = now_ns();
            if state.has(PlantFlags::FINAL) {
                return Ok(());
            }
            if state.seq <= self.last_state_seq && self.args.clock == Clock::Lockstep {
                continue;
            }
            self.answer(&state, received)?;
        }
    }

    /// Lockstep: the next state, waited for.
    fn next_lockstep_state(&self) -> Result<PlantState> {
        let last = self.last_state_seq;
        wait_matching(
            &self.ports.states,
            self.args.timeout(),
            &|| self.refresh(),
            |s| s.seq > last,
        )?
        .ok_or_else(|| {
            anyhow!(
                "controller: no new plant state within {:?}",
                self.args.timeout()
            )
        })
    }

    /// Answer one state: its window, the input, then (off the state → input
    /// path) the predicted path and the goal's stall watch.
    fn answer(&mut self, state: &PlantState, received: u64) -> Result<()> {
        self.last_state_seq = state.seq;
        if state.q.iter().all(|v| v.is_finite()) {
            self.q_last = Some(state.q_shape());
        }
        let t = state.sim_time;
        self.window_for(t)?;
        self.seq += 1;
        let (input, solved) = self.input_for(state, received)?;
        let computed = now_ns();
        match self.loan.take() {
            Some(slot) => slot.publish(&input)?,
            None => self.ports.inputs.publish(&input)?,
        };
        if self.args.clock == Clock::Realtime {
            self.phases.answered(received, computed, now_ns());
        }
        // Off the state → input path from here on.
        let planned = if solved {
            self.controller.predicted_tips(&mut self.tips)
        } else {
            0
        };
        self.u_prev = input.u_shape();
        let tip = Vector3::from(state.p);
        self.episodes.record_input(solved, &self.u_prev, tip, t);
        self.publish_path(state, t, planned);
        Ok(())
    }

    /// The reference for the state at `t`: lockstep waits for the window
    /// of this state; realtime took the newest in the preparation phase.
    fn window_for(&mut self, t: f64) -> Result<()> {
        match self.args.clock {
            Clock::Lockstep => {
                if !(self.reference.have && self.reference.window.t0 == t) {
                    let w = wait_matching(
                        &self.ports.windows,
                        self.args.timeout(),
                        &|| self.refresh(),
                        |w| w.t0 == t,
                    )?
                    .ok_or_else(|| {
                        anyhow!(
                            "controller: no reference window for t = {t} within {:?}",
                            self.args.timeout()
                        )
                    })?;
                    self.reference.set(w);
                }
            }
            // The reference publishes its first window only once it has
            // seen the plant's first state, after the first preparation
            // looked. Wait for it (at most Ts/2) instead of answering that
            // state with u = 0, which would lose a period to a race. Only
            // for the first state answered (`seq` 0): without a reference
            // at all, every later state is answered at once (u = 0,
            // `fallback_zero`), not Ts/2 late.
            Clock::Realtime if !self.reference.have && self.seq == 0 => {
                let first = Duration::from_secs_f64(0.5 * self.ts);
                if let Some(w) =
                    wait_matching(&self.ports.windows, first, &|| self.refresh(), |_| true)?
                {
                    self.reference.set(w);
                }
            }
            Clock::Realtime => {}
        }
        Ok(())
    }

    /// The input answering `state` (sequence number `self.seq`), and
    /// whether the controller computed it: u = 0 for a bad state or window
    /// (`rejected_input`) or without a reference for its time
    /// (`fallback_zero`).
    fn input_for(&mut self, state: &PlantState, received: u64) -> Result<(ControlInput, bool)> {
        let t = state.sim_time;
        let mut input = ControlInput::answering(self.seq, state, received, &Shape::zeros());
        input.controller_id = self.controller_id;
        let reference = &self.reference;
        let state_fault = state_problem(state, self.scenario);
        let window_fault = if reference.have {
            window_problem(&reference.window)
        } else {
            None
        };
        let exhausted = !reference.have || reference.ends_at() < t;
        let ep = &mut self.episodes;
        ep.bad_state.set(state_fault.is_some(), t, || {
            state_fault.clone().unwrap_or_default()
        });
        ep.bad_window.set(window_fault.is_some(), t, || {
            window_fault.clone().unwrap_or_default()
        });
        if state_fault.is_some() || window_fault.is_some() {
            input.status = StepStatus::RejectedInput.code();
            return Ok((input, false));
        }
        if exhausted {
            ep.reference_ended.set(true, t, || {
                if reference.have {
                    format!("last window ends at t = {:.3} s", reference.ends_at())
                } else {
                    "no window yet".into()
                }
            });
            input.status = StepStatus::FallbackZero.code();
            return Ok((input, false));
        }
        if ep.reference_ended.set(false, t, String::new) {
            self.controller.reset();
        }
        // A prepared RTI step keeps the window of its preparation (at the
        // sampling instant t_k, ≤ one plant tick before t).
        if !self.prepared {
            window_at(
                &self.reference.window,
                t,
                self.ts,
                &mut self.reference.points,
            )?;
        }
        let uncertain = state.has(PlantFlags::ESTIMATE_UNCERTAIN);
        self.episodes.uncertain.set(uncertain, t, || {
            format!("state {} flagged ESTIMATE_UNCERTAIN", state.seq)
        });
        let report = self.hold.step(
            self.controller.as_mut(),
            uncertain,
            &StepInput {
                t,
                q: state.q_shape(),
                u_prev: self.u_prev,
                window: &self.reference.points,
            },
        );
        fill_input(&mut input, &report);
        // A held step has no plan of its own to publish.
        Ok((input, report.status != StepStatus::HeldUncertain))
    }

    /// Publish the plan's first `planned` predicted tips for the state.
    fn publish_path(&mut self, state: &PlantState, t: f64, planned: usize) {
        let path = &mut self.path;
        path.seq = self.seq;
        path.state_seq = state.seq;
        path.sim_time = t;
        path.set_tips(&self.tips[..planned]);
        // Nobody in the loop reads the path: losing it must not stop control.
        if let Err(e) = self.ports.plans.publish(path) {
            self.episodes.plan_lost.set(true, t, || format!("{e}"));
        } else {
            self.episodes.plan_lost.set(false, t, String::new);
        }
    }
}
