//! MCAP recordings (`run.mcap`) that Foxglove opens as they are: one
//! channel per topic, JSON messages with a JSON Schema each, plus a
//! `foxglove.SceneUpdate` channel for the 3-D panel.
//!
//! | topic | schema | one message per |
//! |---|---|---|
//! | `/plant/state` | `sprout.PlantState` | plant state |
//! | `/controller/input` | `sprout.ControlInput` | controller answer (u, status, solve time) |
//! | `/reference/window` | `sprout.ReferenceWindow` | reference window |
//! | `/reference/tip` | `sprout.TipReference` | window: its first sample (t0 + dt) |
//! | `/controller/plan` | `sprout.PredictedPath` | controller step (the NMPC's predicted tips) |
//! | `/reference/growth_plan` | `sprout.GrowthPlan` | growth-planning attempt (status, planned path) |
//! | `/scene` | `foxglove.SceneUpdate` | controller answer: body, obstacles, reference, plan, growth plan |
//!
//! [`live::LiveView`] serves the same channels live over the Foxglove
//! WebSocket protocol (`sprout record --foxglove`, `sprout run
//! --foxglove`): attached to a recorder, it gets every message the file
//! gets.
//!
//! Log time is the simulated time (ns since t = 0), so a lockstep run
//! replays at its robot speed; publish time is the message's
//! `CLOCK_MONOTONIC` stamp. Chunks are uncompressed (the pure-Rust build
//! of the `mcap` crate).

pub mod convert;
pub mod json;
pub mod live;
pub mod scene;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use mcap::records::MessageHeader;
use nalgebra::Vector3;
use sprout_common::sections::{self, SectionLayout, Shape};
use sprout_ipc::msg::{
    ControlInput, GrowthPlan, PlannerStatus, PlantState, PredictedPath, ReferenceWindow,
};

pub use scene::SceneSetup;

/// MCAP topic of the plant's states.
pub const STATE_TOPIC: &str = "/plant/state";
/// MCAP topic of the controller's inputs.
pub const INPUT_TOPIC: &str = "/controller/input";
/// MCAP topic of the reference windows.
pub const WINDOW_TOPIC: &str = "/reference/window";
/// MCAP topic of the reference tip at each state's time (to plot against the tip).
pub const TIP_REFERENCE_TOPIC: &str = "/reference/tip";
/// MCAP topic of the controller's predicted paths.
pub const PLAN_TOPIC: &str = "/controller/plan";
/// MCAP topic of the reference's growth-planning attempts.
pub const GROWTH_PLAN_TOPIC: &str = "/reference/growth_plan";
/// MCAP topic of the 3-D scene (robot, reference, plan, obstacles).
pub const SCENE_TOPIC: &str = "/scene";

/// Messages written per topic.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    /// Plant states.
    pub states: u64,
    /// Control inputs.
    pub inputs: u64,
    /// Reference windows.
    pub windows: u64,
    /// Predicted paths.
    pub plans: u64,
    /// Growth-planning attempts.
    pub growth_plans: u64,
    /// Scene updates.
    pub scenes: u64,
}

/// Simulated time (s) as an MCAP log time (ns, ≥ 0).
fn log_time(t: f64) -> u64 {
    if t.is_finite() {
        (t.max(0.0) * 1e9).round() as u64
    } else {
        0
    }
}

struct Channels {
    state: u16,
    input: u16,
    window: u16,
    tip: u16,
    plan: Option<u16>,
    growth_plan: u16,
    scene: u16,
}

/// Writes one `run.mcap`. Feed it messages in arrival order; each input
/// also writes a scene from the newest state, window and plan.
pub struct McapRecorder {
    w: mcap::Writer<BufWriter<File>>,
    ch: Channels,
    setup: SceneSetup,
    path: PathBuf,
    counts: Counts,
    last_q: Option<Shape>,
    last_window: Vec<Vector3<f64>>,
    last_plan: Option<(f64, Vec<Vector3<f64>>)>,
    /// The tip path of the growth plan in use (none after a failure).
    growth_path: Vec<Vector3<f64>>,
    /// The live view every message also goes to.
    live: Option<live::LiveView>,
    /// Each channel's topic, schema name and schema, for a live view.
    advertised: Vec<(u16, &'static str, &'static str, Vec<u8>)>,
}

impl McapRecorder {
    /// Create `path`; `plans`: the recording will carry predicted paths
    /// (registers `/controller/plan`). `info` goes into a `sprout`
    /// metadata record (scenario, instance, clock, …).
    pub fn create(
        path: &Path,
        setup: SceneSetup,
        plans: bool,
        info: &[(&str, String)],
    ) -> Result<Self> {
        let file =
            File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        let opts = mcap::WriteOptions::new().profile("sprout");
        let mut w = opts
            .create(BufWriter::new(file))
            .with_context(|| format!("cannot start {}", path.display()))?;
        let mut ids = BTreeMap::new();
        for (name, schema) in json::schemas() {
            let id = w.add_schema(name, "jsonschema", schema.to_string().as_bytes())?;
            ids.insert(name, id);
        }
        let scene_schema = w.add_schema(
            "foxglove.SceneUpdate",
            "jsonschema",
            scene::SCENE_UPDATE_SCHEMA.as_bytes(),
        )?;
        let none = BTreeMap::new();
        let schemas: BTreeMap<&str, Vec<u8>> = json::schemas()
            .into_iter()
            .map(|(n, v)| (n, v.to_string().into_bytes()))
            .chain([(
                "foxglove.SceneUpdate",
                scene::SCENE_UPDATE_SCHEMA.as_bytes().to_vec(),
            )])
            .collect();
        let mut advertised = Vec::new();
        let mut channel =
            |w: &mut mcap::Writer<_>, name: &'static str, topic: &'static str| -> Result<u16> {
                let schema = if name == "foxglove.SceneUpdate" {
                    scene_schema
                } else {
                    ids[name]
                };
                let id = w.add_channel(schema, topic, "json", &none)?;
                advertised.push((id, topic, name, schemas[name].clone()));
                Ok(id)
            };
        let ch = Channels {
            state: channel(&mut w, "sprout.PlantState", STATE_TOPIC)?,
            input: channel(&mut w, "sprout.ControlInput", INPUT_TOPIC)?,
            window: channel(&mut w, "sprout.ReferenceWindow", WINDOW_TOPIC)?,
            tip: channel(&mut w, "sprout.TipReference", TIP_REFERENCE_TOPIC)?,
            plan: if plans {
                Some(channel(&mut w, "sprout.PredictedPath", PLAN_TOPIC)?)
            } else {
                None
            },
            growth_plan: channel(&mut w, "sprout.GrowthPlan", GROWTH_PLAN_TOPIC)?,
            scene: channel(&mut w, "foxglove.SceneUpdate", SCENE_TOPIC)?,
        };
        let metadata = info
            .iter()
            .map(|(k, v)| (k.to_string(), v.clone()))
            .collect();
        w.write_metadata(&mcap::records::Metadata {
            name: "sprout".into(),
            metadata,
        })?;
        Ok(Self {
            w,
            ch,
            setup,
            path: path.to_path_buf(),
            counts: Counts::default(),
            last_q: None,
            last_window: Vec::new(),
            last_plan: None,
            growth_path: Vec::new(),
            live: None,
            advertised,
        })
    }

    /// Also send every message from now on to `live` (its channels are
    /// this recording's).
    pub fn attach_live(&mut self, mut live: live::LiveView) -> Result<()> {
        for (id, topic, name, schema) in &self.advertised {
            live.add_channel(*id, topic, name, schema)?;
        }
        live.thin(self.ch.state);
        self.live = Some(live);
        Ok(())
    }

    /// The attached live view, if any.
    pub fn live(&self) -> Option<&live::LiveView> {
        self.live.as_ref()
    }

    fn put(
        &mut self,
        channel: u16,
        seq: u64,
        t: f64,
        stamp: u64,
        v: &serde_json::Value,
    ) -> Result<()> {
        let header = MessageHeader {
            channel_id: channel,
            sequence: seq as u32,
            log_time: log_time(t),
            publish_time: stamp,
        };
        let data = serde_json::to_vec(v)?;
        if let Some(live) = &mut self.live {
            live.log(channel, header.log_time, &data);
        }
        self.w
            .write_to_known_channel(&header, &data)
            .with_context(|| format!("cannot write {}", self.path.display()))
    }

    /// Record a state; its configuration is the one the next scene draws.
    pub fn state(&mut self, m: &PlantState) -> Result<()> {
        self.put(
            self.ch.state,
            m.seq,
            m.sim_time,
            m.stamp_ns,
            &json::state(m),
        )?;
        // A state of another robot than the setup's cannot be drawn.
        self.last_q = (m.sections() == self.setup.layout.sections()).then(|| m.q_shape());
        self.counts.states += 1;
        Ok(())
    }

    /// Record a window; its points are the reference the next scene draws.
    pub fn window(&mut self, m: &ReferenceWindow) -> Result<()> {
        self.put(self.ch.window, m.seq, m.t0, m.stamp_ns, &json::window(m))?;
        self.last_window = m.points().map(|r| r.p).collect();
        if let Some(first) = self.last_window.first().copied() {
            let t = m.time_of(0);
            self.put(
                self.ch.tip,
                m.seq,
                t,
                m.stamp_ns,
                &json::tip_reference(t, &first),
            )?;
        }
        self.counts.windows += 1;
        Ok(())
    }

    /// The plan (configurations q_1..q_N) a controller made at `t`.
    pub fn plan(&mut self, seq: u64, t: f64, stamp: u64, plan: &[Shape]) -> Result<()> {
        let layout = self.setup.layout;
        let tips: Vec<_> = plan
            .iter()
            .map(|q| sections::shape_tip(&layout, q))
            .collect();
        self.put_plan(seq, t, stamp, tips, Some((&layout, plan)))
    }

    /// A predicted path from the wire; write it before the input with the
    /// same `seq`, so that input's scene shows it.
    pub fn predicted_path(&mut self, m: &PredictedPath) -> Result<()> {
        self.put_plan(m.seq, m.sim_time, m.stamp_ns, m.tips().collect(), None)
    }

    fn put_plan(
        &mut self,
        seq: u64,
        t: f64,
        stamp: u64,
        tips: Vec<Vector3<f64>>,
        configurations: Option<(&SectionLayout, &[Shape])>,
    ) -> Result<()> {
        let Some(ch) = self.ch.plan else {
            return Ok(());
        };
        self.put(ch, seq, t, stamp, &json::plan(t, &tips, configurations))?;
        self.last_plan = Some((t, tips));
        self.counts.plans += 1;
        Ok(())
    }

    /// A growth-planning attempt; a plan found is the growth plan the next
    /// scenes draw, a failure clears it (the windows lead to the goal).
    pub fn growth_plan(&mut self, m: &GrowthPlan) -> Result<()> {
        self.put(
            self.ch.growth_plan,
            m.seq,
            m.made_at,
            m.stamp_ns,
            &json::growth_plan(m),
        )?;
        self.growth_path = match m.status() {
            PlannerStatus::Found => m.tips().collect(),
            _ => Vec::new(),
        };
        self.counts.growth_plans += 1;
        Ok(())
    }

    /// An input, and the scene at its time.
    pub fn input(&mut self, m: &ControlInput) -> Result<()> {
        self.put(
            self.ch.input,
            m.seq,
            m.sim_time,
            m.stamp_ns,
            &json::input(m),
        )?;
        self.counts.inputs += 1;
        if let Some(q) = self.last_q {
            let plan = self
                .last_plan
                .as_ref()
                .filter(|(t, _)| (t - m.sim_time).abs() < 1e-9)
                .map(|(_, p)| p.as_slice());
            let t = log_time(m.sim_time);
            let paths = scene::Paths {
                reference: &self.last_window,
                predicted: plan,
                growth: &self.growth_path,
            };
            let v = scene::scene_update(&self.setup, t, &q, &paths);
            self.put(self.ch.scene, m.seq, m.sim_time, m.stamp_ns, &v)?;
            self.counts.scenes += 1;
        }
        Ok(())
    }

    /// Messages written so far, per topic.
    pub fn counts(&self) -> Counts {
        self.counts
    }

    /// Write the summary and index; the file is complete after this.
    pub fn finish(mut self) -> Result<(PathBuf, Counts)> {
        self.w
            .finish()
            .with_context(|| format!("cannot finish {}", self.path.display()))?;
        Ok((self.path, self.counts))
    }
}
