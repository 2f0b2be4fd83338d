//! `sprout echo TOPIC --instance NAME`: every message of one topic as a
//! JSON line on stdout (the `run.mcap` JSON of that topic), like `ros2
//! topic echo`. A listener only.

use std::io::Write;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use sprout_ipc::link::{self, Link, LinkError, Subscriber};
use sprout_ipc::msg::{
    ControlInput, Goal, GrowthPlan, Instance, Message, PlantState, PredictedPath, ReferenceWindow,
    StateEstimate,
};

use crate::recording::json;

/// Print one topic's messages as JSON lines.
#[derive(Debug, Clone, clap::Args)]
pub struct EchoArgs {
    /// state | input | reference | plan | growth_plan | goal | estimate (also: window, or the
    /// MCAP topic names /plant/state, /controller/input, /reference/window,
    /// /controller/plan, /reference/growth_plan).
    ///
    /// A growth plan is published only when the reference plans; the
    /// newest one is printed on attaching.
    pub topic: String,
    /// The instance to listen to.
    #[arg(long)]
    pub instance: String,
    /// Stop after this many messages.
    #[arg(long)]
    pub count: Option<u64>,
}

/// Run `sprout echo`; returns how many messages it printed.
pub fn echo(args: &EchoArgs) -> Result<u64> {
    let instance = Instance::new(&args.instance).context("--instance")?;
    let link = Link::open("echo", &instance)?;
    match args.topic.as_str() {
        "state" | "/plant/state" => run::<PlantState>(&link, args, json::state),
        "input" | "/controller/input" => run::<ControlInput>(&link, args, json::input),
        "reference" | "window" | "/reference/window" => {
            run::<ReferenceWindow>(&link, args, json::window)
        }
        "plan" | "/controller/plan" => run::<PredictedPath>(&link, args, plan_json),
        "growth_plan" | "/reference/growth_plan" => {
            run::<GrowthPlan>(&link, args, json::growth_plan)
        }
        "goal" => run::<Goal>(&link, args, goal_json),
        "estimate" => run::<StateEstimate>(&link, args, estimate_json),
        other => {
            bail!(
                "unknown topic `{other}` (state | input | reference | plan | growth_plan | goal | estimate)"
            )
        }
    }
}

/// A goal sent at run time.
fn goal_json(m: &Goal) -> serde_json::Value {
    serde_json::json!({ "seq": m.seq, "stamp_ns": m.stamp_ns, "position": m.position,
                        "sender_id": m.sender_id })
}

/// The plant estimator's side of a state: the covariance's diagonal, the
/// tip's σ, the fix age, the counts, the true q (simulated; else null).
fn estimate_json(m: &StateEstimate) -> serde_json::Value {
    let dof = (2 * m.sections as usize + 1).min(m.q_true.len());
    let variance: Vec<f64> = (0..dof).map(|i| m.covariance_at(i, i)).collect();
    let truth = m.truth().map(|q| q.as_slice()[..dof].to_vec());
    serde_json::json!({ "seq": m.seq, "stamp_ns": m.stamp_ns, "sim_time": m.sim_time,
                        "variance": variance, "tip_sigma": m.tip_sigma, "fix_age": m.fix_age,
                        "tips_fused": m.tips_fused, "lengths_fused": m.lengths_fused,
                        "rejected": m.rejected, "dropped": m.dropped, "q_true": truth })
}

/// A predicted path as `run.mcap`'s `/controller/plan` JSON, plus its `seq`.
fn plan_json(m: &PredictedPath) -> serde_json::Value {
    let tips: Vec<_> = m.tips().collect();
    let mut v = json::plan(m.sim_time, &tips, None);
    v["seq"] = m.seq.into();
    v["state_seq"] = m.state_seq.into();
    v
}

fn run<M: Message>(
    link: &Link,
    args: &EchoArgs,
    to_json: fn(&M) -> serde_json::Value,
) -> Result<u64> {
    let sub: Subscriber<M> =
        link.subscriber_with_buffer(link::settings::SUBSCRIBER_MAX_BUFFER_SIZE)?;
    let stdout = std::io::stdout();
    let mut printed = 0u64;
    loop {
        if args.count.is_some_and(|n| printed >= n) || link.termination_requested() {
            return Ok(printed);
        }
        match sub.wait_next(Duration::from_millis(100)) {
            Ok(Some(m)) => {
                let mut out = stdout.lock();
                // A closed pipe (`| head`) ends the echo quietly.
                if writeln!(out, "{}", to_json(&m))
                    .and_then(|_| out.flush())
                    .is_err()
                {
                    return Ok(printed);
                }
                printed += 1;
            }
            Ok(None) => {}
            Err(LinkError::Interrupted { .. }) => return Ok(printed),
            Err(e) => return Err(e.into()),
        }
    }
}
