//! The bridge's loop: drain the instance's iceoryx2 topics every poll,
//! publish their ROS 2 forms, forward ROS 2 goals. Off the control path:
//! it polls (no wake-up per message), its iceoryx2 queues are bounded
//! (a slow bridge loses old messages, never blocks a publisher), and a
//! DDS send window that is full drops the sample instead of waiting.

use std::net::IpAddr;
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, bail};
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::qos::{History, WhenFull};
use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile,
    Subscription,
};
use sprout_ipc::link::{Link, Tap, settings};
use sprout_ipc::msg::{
    ControlInput, Goal, GrowthPlan, Instance, PlantFlags, PlantState, PredictedPath,
    ReferenceWindow,
};
use sprout_node::log::{info, warn};

use crate::convert::{self, Health, Scene};
use crate::msgs::{PointStamped, Typed};

/// What `sprout-ros2` was asked to do.
#[derive(Debug, Clone)]
pub struct Options {
    /// The Sprout instance to show.
    pub instance: Instance,
    /// ROS 2 domain id (`ROS_DOMAIN_ID`), 0–232.
    pub domain_id: u16,
    /// Namespace of the topics (`/sprout`: `/sprout/joint_states`, …).
    pub namespace: String,
    /// `frame_id` of every message (the robot's base).
    pub frame_id: String,
    /// The subscribed goal topic: relative to the namespace (`goal`), or
    /// absolute (`/clicked_point`: RViz's Publish Point tool).
    pub goal_topic: String,
    /// The only networks DDS uses (discovery and data); empty: every
    /// interface, with multicast discovery.
    pub networks: Vec<IpAddr>,
    /// The robot and obstacles the markers draw.
    pub scene: Scene,
    /// Most joint states (and tips, markers) per second of run time; 0:
    /// every state.
    pub state_rate: f64,
    /// Wait this long for a subscriber of `joint_states` before taking
    /// messages (a lockstep run is over in a second).
    pub wait_subscribers: Option<Duration>,
    /// Stop after this long (default: at the plant's final state, or
    /// SIGINT/SIGTERM).
    pub duration: Option<Duration>,
}

/// How often the bridge drains its queues (each holds 256 messages: a
/// quarter second of 1 kHz plant states).
const POLL: Duration = Duration::from_millis(10);
/// How often the diagnostics go out (ROS's usual 1 Hz).
const DIAGNOSTICS_PERIOD: Duration = Duration::from_secs(1);
/// After the final state: time for the last samples to be acknowledged.
const LINGER: Duration = Duration::from_millis(500);

/// One ROS 2 publisher and how many samples it sent or dropped.
struct Out<M: Typed> {
    publisher: Publisher<M>,
    sent: u64,
    dropped: u64,
}

impl<M: Typed> Out<M> {
    fn new(node: &mut Node, name: &Name, qos: &QosProfile) -> Result<Self> {
        let (pkg, ty) = M::TYPE;
        let topic = node
            .create_topic(name, MessageTypeName::new(pkg, ty), qos)
            .with_context(|| format!("cannot create ROS 2 topic {name}"))?;
        let publisher = node
            .create_publisher::<M>(&topic, None)
            .with_context(|| format!("cannot create a publisher on {name}"))?;
        Ok(Self {
            publisher,
            sent: 0,
            dropped: 0,
        })
    }

    fn send(&mut self, msg: M) {
        match self.publisher.publish(msg) {
            Ok(()) => self.sent += 1,
            Err(_) => self.dropped += 1,
        }
    }
}

/// Every ROS 2 port of the bridge.
struct Ports {
    joint_states: Out<crate::msgs::JointState>,
    tip: Out<PointStamped>,
    markers: Out<crate::msgs::MarkerArray>,
    reference_tip: Out<PointStamped>,
    predicted_path: Out<crate::msgs::Path>,
    growth_plan: Out<crate::msgs::Path>,
    diagnostics: Out<crate::msgs::DiagnosticArray>,
    goals: Subscription<PointStamped>,
}

/// The QoS of every topic: reliable (RViz's and rclcpp's default;
/// best-effort subscribers match it too), volatile, the last 100 samples
/// kept for retransmission; a full send window drops the sample.
pub fn qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Fail)
        .history(History::KeepLast { depth: 100 })
}

fn name(namespace: &str, base: &str) -> Result<Name> {
    Name::new(namespace, base).with_context(|| format!("bad ROS 2 name {namespace}/{base}"))
}

/// The goal topic's name: `topic` under `namespace`, or `topic` itself
/// when absolute.
fn goal_name(namespace: &str, topic: &str) -> Result<Name> {
    if topic.starts_with('/') {
        Name::parse(topic).with_context(|| format!("bad ROS 2 name {topic}"))
    } else {
        name(namespace, topic)
    }
}

impl Ports {
    fn open(node: &mut Node, namespace: &str, goal: &str) -> Result<Self> {
        let q = qos();
        let goal_topic = node
            .create_topic(
                &goal_name(namespace, goal)?,
                MessageTypeName::new("geometry_msgs", "PointStamped"),
                &q,
            )
            .context("cannot create the goal topic")?;
        Ok(Self {
            joint_states: Out::new(node, &name(namespace, "joint_states")?, &q)?,
            tip: Out::new(node, &name(namespace, "tip")?, &q)?,
            markers: Out::new(node, &name(namespace, "markers")?, &q)?,
            reference_tip: Out::new(node, &name(namespace, "reference_tip")?, &q)?,
            predicted_path: Out::new(node, &name(namespace, "predicted_path")?, &q)?,
            growth_plan: Out::new(node, &name(namespace, "growth_plan")?, &q)?,
            diagnostics: Out::new(node, &name("/", "diagnostics")?, &q)?,
            goals: node
                .create_subscription::<PointStamped>(&goal_topic, None)
                .context("cannot subscribe to the goal topic")?,
        })
    }
}

/// The node name for an instance: ROS names allow letters, digits and
/// `_` only.
pub fn node_name(instance: &Instance) -> String {
    let clean: String = instance
        .as_str()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect();
    format!("sprout_{clean}")
}

/// Check what clap cannot: the names ROS 2 must accept.
pub fn validate(opts: &Options) -> Result<()> {
    if opts.domain_id > 232 {
        bail!(
            "--domain-id must be 0–232 (DDS's port mapping), got {}",
            opts.domain_id
        );
    }
    name(&opts.namespace, "joint_states").context("--namespace")?;
    goal_name(&opts.namespace, &opts.goal_topic).context("--goal-topic")?;
    NodeName::new(&opts.namespace, &node_name(&opts.instance)).context("--namespace")?;
    if opts.frame_id.trim().is_empty() {
        bail!("--frame-id must not be empty");
    }
    if !(opts.state_rate.is_finite() && opts.state_rate >= 0.0) {
        bail!(
            "--state-rate must be ≥ 0 Hz (0: every state), got {}",
            opts.state_rate
        );
    }
    Ok(())
}

/// The iceoryx2 side: taps on the loop's topics (polled: no wake-up added
/// to the loop's publishes).
struct Taps {
    states: Tap<PlantState>,
    inputs: Tap<ControlInput>,
    windows: Tap<ReferenceWindow>,
    plans: Tap<PredictedPath>,
    growth_plans: Tap<GrowthPlan>,
}

/// What the bridge has seen and done.
#[derive(Debug, Default)]
struct Seen {
    state: Option<PlantState>,
    input: Option<ControlInput>,
    growth_plan: Option<GrowthPlan>,
    goal: Option<[f64; 3]>,
    /// Run time of the last state published (thinning).
    last_published: Option<f64>,
    safety_episodes: u64,
    in_safe_input: bool,
    goals_forwarded: u64,
    goals_refused: u64,
    final_seen: bool,
}

/// Run the bridge until the plant's final state, `duration` or a signal.
pub fn run(opts: &Options) -> Result<()> {
    validate(opts)?;
    let mut builder = DomainParticipantBuilder::new(opts.domain_id);
    if !opts.networks.is_empty() {
        builder = builder.with_only_networks(opts.networks.iter().copied());
    }
    let participant = builder
        .build()
        .context("cannot start the DDS participant")?;
    let context =
        Context::from_domain_participant(participant).context("cannot start the ROS 2 context")?;
    let mut node = context
        .new_node(
            NodeName::new(&opts.namespace, &node_name(&opts.instance))?,
            NodeOptions::new()
                .enable_rosout(false)
                .start_parameter_services(false),
        )
        .context("cannot create the ROS 2 node")?;
    let mut ports = Ports::open(&mut node, &opts.namespace, &opts.goal_topic)?;
    // ROS graph discovery (who subscribes) runs in the node's spinner.
    let spinner = node.spinner().context("cannot start the ROS 2 spinner")?;
    std::thread::Builder::new()
        .name("ros2-spinner".into())
        .spawn(move || futures::executor::block_on(spinner.spin()))
        .context("cannot start the spinner thread")?;

    let link = Link::open("ros2", &opts.instance)?;
    let buffer = settings::SUBSCRIBER_MAX_BUFFER_SIZE;
    let taps = Taps {
        states: link.tap(buffer)?,
        inputs: link.tap(buffer)?,
        windows: link.tap(buffer)?,
        plans: link.tap(buffer)?,
        growth_plans: link.tap(buffer)?,
    };
    let goal_out = link.publisher::<Goal>()?;
    let networks = if opts.networks.is_empty() {
        "every interface".to_string()
    } else {
        opts.networks
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join(", ")
    };
    if let Some(wait) = opts.wait_subscribers {
        let deadline = Instant::now() + wait;
        while ports.joint_states.publisher.get_subscription_count(&node) == 0
            && Instant::now() < deadline
            && !link.termination_requested()
        {
            std::thread::sleep(Duration::from_millis(20));
        }
        match ports.joint_states.publisher.get_subscription_count(&node) {
            0 => warn!("no ROS 2 subscriber of joint_states within {wait:?}; publishing anyway"),
            n => info!("{n} ROS 2 subscriber(s) of joint_states"),
        }
    }
    info!(
        "ready: instance {} on ROS 2 domain {}, namespace {}, frame {}, DDS on {networks}",
        opts.instance, opts.domain_id, opts.namespace, opts.frame_id
    );

    let started = Instant::now();
    let mut next_diagnostics = Instant::now();
    let mut seen = Seen::default();
    let mut goal_seq = 0;
    let sender_id = sprout_ipc::msg::run_identity();
    let mut final_at = None;
    let stopped = loop {
        poll(opts, &taps, &mut ports, &mut seen)?;
        while let Ok(Some((g, _))) = ports.goals.take() {
            match check_goal(&g, &opts.frame_id) {
                Ok(position) => {
                    goal_seq += 1;
                    goal_out.publish(&Goal {
                        seq: goal_seq,
                        position,
                        sender_id,
                        ..Goal::ZERO
                    })?;
                    seen.goals_forwarded += 1;
                    if seen.goals_forwarded <= 3 || seen.goals_forwarded.is_multiple_of(100) {
                        info!(
                            "goal {position:?} from ROS 2 forwarded to the reference ({} so far)",
                            seen.goals_forwarded
                        );
                    }
                }
                Err(why) => {
                    seen.goals_refused += 1;
                    if seen.goals_refused <= 3 || seen.goals_refused.is_multiple_of(100) {
                        warn!(
                            "goal from ROS 2 refused: {why} ({} so far)",
                            seen.goals_refused
                        );
                    }
                }
            }
        }
        if Instant::now() >= next_diagnostics || (seen.final_seen && final_at.is_none()) {
            next_diagnostics = Instant::now() + DIAGNOSTICS_PERIOD;
            let health = Health {
                instance: opts.instance.as_str(),
                state: seen.state.as_ref(),
                input: seen.input.as_ref(),
                growth_plan: seen.growth_plan.as_ref(),
                safety_episodes: seen.safety_episodes,
                t: seen.state.map_or(0.0, |s| s.sim_time),
            };
            ports
                .diagnostics
                .send(convert::diagnostics(&health, &opts.frame_id));
        }
        if seen.final_seen && final_at.is_none() {
            final_at = Some(Instant::now());
        }
        if final_at.is_some_and(|t| t.elapsed() >= LINGER) {
            break "the plant's final state".to_string();
        }
        if link.termination_requested() {
            break "interrupted (SIGINT/SIGTERM)".to_string();
        }
        if opts.duration.is_some_and(|d| started.elapsed() >= d) {
            break format!(
                "--duration {:.1} s",
                opts.duration.unwrap_or_default().as_secs_f64()
            );
        }
        std::thread::sleep(POLL);
    };
    info!(
        "stopped: {stopped}; published {} joint states, {} tips, {} marker arrays, {} reference \
         tips, {} predicted paths, {} growth plans, {} diagnostics ({} dropped: send window \
         full); goals from ROS 2: {} forwarded, {} refused; {} safety episodes",
        ports.joint_states.sent,
        ports.tip.sent,
        ports.markers.sent,
        ports.reference_tip.sent,
        ports.predicted_path.sent,
        ports.growth_plan.sent,
        ports.diagnostics.sent,
        ports.joint_states.dropped
            + ports.tip.dropped
            + ports.markers.dropped
            + ports.reference_tip.dropped
            + ports.predicted_path.dropped
            + ports.growth_plan.dropped
            + ports.diagnostics.dropped,
        seen.goals_forwarded,
        seen.goals_refused,
        seen.safety_episodes,
    );
    Ok(())
}

/// Publish what one poll drained, in arrival order per topic.
fn poll(opts: &Options, taps: &Taps, ports: &mut Ports, seen: &mut Seen) -> Result<()> {
    let frame = opts.frame_id.as_str();
    while let Some(w) = taps.windows.next()? {
        if let Some(p) = convert::reference_tip(&w, frame) {
            ports.reference_tip.send(p);
        }
        seen.goal = convert::window_goal(&w).or(seen.goal);
    }
    while let Some(s) = taps.states.next()? {
        let safe = s.has(PlantFlags::SAFE_INPUT);
        seen.safety_episodes += u64::from(safe && !seen.in_safe_input);
        seen.in_safe_input = safe;
        seen.state = Some(s);
        if s.sim_time.is_finite() {
            sprout_node::log::set_sim_time(s.sim_time);
        }
        let is_final = s.has(PlantFlags::FINAL);
        seen.final_seen |= is_final;
        if !(is_final || due(seen.last_published, s.sim_time, opts.state_rate)) {
            continue;
        }
        seen.last_published = Some(s.sim_time);
        ports.joint_states.send(convert::joint_state(&s, frame));
        ports.tip.send(convert::tip(&s, frame));
        ports
            .markers
            .send(convert::markers(&opts.scene, &s, seen.goal, frame));
    }
    while let Some(u) = taps.inputs.next()? {
        seen.input = Some(u);
    }
    while let Some(p) = taps.plans.next()? {
        ports
            .predicted_path
            .send(convert::predicted_path(&p, frame));
    }
    while let Some(g) = taps.growth_plans.next()? {
        ports.growth_plan.send(convert::growth_path(&g, frame));
        seen.growth_plan = Some(g);
    }
    Ok(())
}

/// Whether a state at run time `t` is due with `rate` states per second
/// (0: every state), the last published at `last`.
pub fn due(last: Option<f64>, t: f64, rate: f64) -> bool {
    match last {
        None => true,
        _ if rate <= 0.0 => true,
        // A state older than the last published one is a new run: due.
        Some(last) => t < last || t - last >= 1.0 / rate - 1e-9,
    }
}

/// A ROS 2 goal as a Sprout goal: finite, in the bridge's frame (or with
/// no frame). Its reach is the reference's to judge (it logs a refusal).
pub fn check_goal(g: &PointStamped, frame: &str) -> Result<[f64; 3], String> {
    let p = [g.point.x, g.point.y, g.point.z];
    if p.iter().any(|v| !v.is_finite()) {
        return Err(format!("not finite: {p:?}"));
    }
    let f = g.header.frame_id.as_str();
    if !(f.is_empty() || f == frame) {
        return Err(format!(
            "frame `{f}`, not the robot's `{frame}` (no TF lookup: send goals in `{frame}`)"
        ));
    }
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::{Header, Point, Time};

    #[test]
    fn states_are_thinned_by_run_time() {
        assert!(due(None, 0.0, 100.0));
        assert!(!due(Some(0.0), 0.005, 100.0));
        assert!(due(Some(0.0), 0.01, 100.0));
        assert!(due(Some(0.0), 0.001, 0.0));
        assert!(due(Some(5.0), 0.0, 100.0), "a restarted run");
    }

    #[test]
    fn goals_must_be_finite_and_in_the_robot_frame() {
        let g = |x: f64, frame: &str| PointStamped {
            header: Header {
                stamp: Time::default(),
                frame_id: frame.into(),
            },
            point: Point { x, y: 0.2, z: 0.9 },
        };
        assert_eq!(check_goal(&g(0.1, ""), "base"), Ok([0.1, 0.2, 0.9]));
        assert_eq!(check_goal(&g(0.1, "base"), "base"), Ok([0.1, 0.2, 0.9]));
        assert!(
            check_goal(&g(f64::NAN, "base"), "base")
                .unwrap_err()
                .contains("finite")
        );
        assert!(
            check_goal(&g(0.1, "map"), "base")
                .unwrap_err()
                .contains("`map`")
        );
    }

    #[test]
    fn the_goal_topic_is_relative_to_the_namespace_or_absolute() {
        let n = |t: &str| goal_name("/sprout", t).map(|n| n.to_string());
        assert_eq!(n("goal").unwrap(), "/sprout/goal");
        assert_eq!(n("/clicked_point").unwrap(), "/clicked_point");
        assert!(n("bad name").is_err());
        assert!(n("/").is_err());
    }

    #[test]
    fn node_names_are_ros_names() {
        let i = Instance::new("lab-1.a").unwrap_or_else(|_| Instance::new("lab-1").unwrap());
        let n = node_name(&i);
        assert!(
            n.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'),
            "{n}"
        );
        assert!(NodeName::new("/sprout", &n).is_ok());
    }
}
