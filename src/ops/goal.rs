//! `sprout goal --instance NAME --scenario S X Y Z`: send the running
//! reference a new tip goal. The goal is checked here first (finite,
//! within the model's reach: the check the reference applies), so a goal
//! the robot cannot reach is refused with the reason and nothing is sent.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use sprout_common::Scenario;
use sprout_ipc::link::{Link, Liveness, NodeFilter, list_nodes};
use sprout_ipc::msg::{Goal, Instance, ReferenceWindow, node_name, now_ns};
use sprout_reference::goals::{GoalInbox, GoalVerdict};

/// Send a running instance's reference a new tip goal.
#[derive(Debug, Clone, clap::Args)]
pub struct GoalArgs {
    /// The instance whose reference takes the goal.
    #[arg(long)]
    pub instance: String,
    /// The running instance's scenario (the robot the goal is checked for).
    #[arg(long)]
    pub scenario: String,
    /// Goal tip position x (m).
    #[arg(allow_negative_numbers = true)]
    pub x: f64,
    /// y (m).
    #[arg(allow_negative_numbers = true)]
    pub y: f64,
    /// z (m).
    #[arg(allow_negative_numbers = true)]
    pub z: f64,
    /// How long to wait for the reference's next windows (s).
    #[arg(long, default_value_t = 2.0)]
    pub timeout: f64,
}

/// Why `sprout goal` did not send: a goal or flags that cannot be honoured
/// (exit 2), or nobody to send it to (exit 1).
#[derive(Debug)]
pub enum GoalError {
    /// The goal or a flag is refused; nothing was sent.
    Refused(anyhow::Error),
    /// The instance is not running, or sending failed.
    Failed(anyhow::Error),
}

/// Check, send, and wait for the reference's next windows; returns the
/// tip the newest window ends at.
pub fn goal(args: &GoalArgs) -> Result<[f64; 3], GoalError> {
    let refused = GoalError::Refused;
    let instance = Instance::new(&args.instance)
        .context("--instance")
        .map_err(refused)?;
    let scenario = Scenario::load(&args.scenario)
        .map_err(|e| anyhow!(e))
        .and_then(|s| s.validate("--scenario").map(|()| s).map_err(|e| anyhow!(e)))
        .map_err(refused)?;
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        return Err(refused(anyhow!("--timeout must be > 0 s")));
    }
    let position = [args.x, args.y, args.z];
    if let GoalVerdict::Refused(why) = GoalInbox::new(&scenario).check(&position) {
        return Err(refused(anyhow!("{why}; nothing sent")));
    }
    send(&instance, position, args.timeout).map_err(GoalError::Failed)
}

fn send(instance: &Instance, position: [f64; 3], timeout: f64) -> Result<[f64; 3]> {
    // The reference here, or a gateway that carries goals to it.
    let takers = [
        node_name("reference", instance)?,
        node_name("gwx_goal", instance)?,
    ];
    let running = list_nodes(NodeFilter::Instance(instance))?.iter().any(|n| {
        n.liveness == Liveness::Alive && takers.iter().any(|t| n.name.as_deref() == Some(t))
    });
    if !running {
        bail!(
            "no reference process of instance `{instance}` is running here (nor a gateway \
             exporting `goal` to one); nothing sent"
        );
    }
    let link = Link::open("goal", instance)?;
    let windows = link.subscriber::<ReferenceWindow>()?;
    let publisher = link.publisher::<Goal>()?;
    let goal = Goal {
        seq: 1,
        position,
        sender_id: sprout_ipc::msg::run_identity(),
        ..Goal::ZERO
    };
    let sent = now_ns();
    publisher.publish(&goal)?;
    // Stay until the reference has published twice since: it has taken the
    // goal in (a sender gone too early could take its sample along).
    let deadline = Instant::now() + Duration::from_secs_f64(timeout);
    let mut after = 0;
    let mut end = None;
    while Instant::now() < deadline && after < 2 {
        if let Some(w) = windows.wait_next(Duration::from_millis(50))?
            && w.stamp_ns > sent
        {
            after += 1;
            end = w.points().last().map(|p| [p.p.x, p.p.y, p.p.z]);
        }
    }
    end.ok_or_else(|| {
        anyhow!("goal sent, but the reference published no window within {timeout} s")
    })
}
