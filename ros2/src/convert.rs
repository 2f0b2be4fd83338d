//! Sprout's messages as ROS 2 messages: pure functions, no DDS. Every
//! stamp is the run's clock (`sim_time`, s since the run's t = 0), the
//! frame is the robot's base (z up, docs/model.md).

use sprout_common::Obstacle;
use sprout_common::sections::{self, SectionLayout};
use sprout_controller::StepStatus;
use sprout_ipc::msg::{
    ControlInput, GrowthPlan, PlannerStatus, PlantFlags, PlantState, PredictedPath, ReferenceWindow,
};

use crate::msgs::{
    ColorRGBA, CompressedImage, DiagnosticArray, DiagnosticStatus, Duration, Header, JointState,
    KeyValue, Marker, MarkerArray, MeshFile, Path, Point, PointStamped, Pose, PoseStamped, Time,
    Vector3,
};

/// A header at run time `t` (s) in `frame`.
pub fn header(t: f64, frame: &str) -> Header {
    Header {
        stamp: Time::from_secs(t),
        frame_id: frame.to_string(),
    }
}

/// The joint names of a robot of `sections` sections, in the order of
/// `q`: `s`, `theta_1`, `phi_1`, …, `theta_n`, `phi_n`.
pub fn joint_names(sections: usize) -> Vec<String> {
    let mut names = vec!["s".to_string()];
    for i in 1..=sections {
        names.push(format!("theta_{i}"));
        names.push(format!("phi_{i}"));
    }
    names
}

/// The configuration as joint positions, the applied input
/// (`u_applied`: after saturation and disturbance) as their velocities.
pub fn joint_state(state: &PlantState, frame: &str) -> JointState {
    let dof = state.dof();
    JointState {
        header: header(state.sim_time, frame),
        name: joint_names(state.sections()),
        position: state.q[..dof].to_vec(),
        velocity: state.u_applied[..dof].to_vec(),
        effort: Vec::new(),
    }
}

/// The tip position of a state.
pub fn tip(state: &PlantState, frame: &str) -> PointStamped {
    PointStamped {
        header: header(state.sim_time, frame),
        point: state.p.into(),
    }
}

/// The reference tip the controller aims at next: the window's first
/// sample, at `t0 + dt` (none for an empty window).
pub fn reference_tip(window: &ReferenceWindow, frame: &str) -> Option<PointStamped> {
    let first = window.point(0)?;
    Some(PointStamped {
        header: header(window.time_of(0), frame),
        point: [first.p.x, first.p.y, first.p.z].into(),
    })
}

/// The goal a window ends at: its last sample (the scenario's goal, or a
/// goal sent at run time once the reference took it).
pub fn window_goal(window: &ReferenceWindow) -> Option<[f64; 3]> {
    let last = window.point(window.len().checked_sub(1)?)?;
    Some([last.p.x, last.p.y, last.p.z])
}

/// The path of `points`, the k-th stamped `times[k]`, the header `t0`.
fn path(t0: f64, points: impl Iterator<Item = (f64, [f64; 3])>, frame: &str) -> Path {
    Path {
        header: header(t0, frame),
        poses: points
            .map(|(t, p)| PoseStamped {
                header: header(t, frame),
                pose: Pose::at(p.into()),
            })
            .collect(),
    }
}

/// The controller's predicted tips: stage k + 1 at `sim_time + (k + 1) dt`.
pub fn predicted_path(plan: &PredictedPath, frame: &str) -> Path {
    let (t0, dt) = (plan.sim_time, plan.dt);
    path(
        t0,
        plan.tips()
            .enumerate()
            .map(|(k, p)| (t0 + (k + 1) as f64 * dt, [p.x, p.y, p.z])),
        frame,
    )
}

/// The growth plan's tip path, each point at its planned time (run
/// clock); an attempt without a plan gives an empty path (nothing to
/// follow, RViz clears the line).
pub fn growth_path(plan: &GrowthPlan, frame: &str) -> Path {
    let found = plan.status() == PlannerStatus::Found;
    let n = if found { plan.points() } else { 0 };
    path(
        plan.made_at,
        (0..n).map(|k| (plan.made_at + plan.times[k], plan.tips[k])),
        frame,
    )
}

/// What the markers show besides the robot: fixed for a run.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    /// The robot's sections (to draw a multi-section body).
    pub layout: SectionLayout,
    /// The obstacles, drawn as spheres.
    pub obstacles: Vec<Obstacle>,
}

/// Backbone points per section of the body's line strip.
pub const BODY_POINTS_PER_SECTION: usize = 40;

fn rgba(r: f32, g: f32, b: f32, a: f32) -> ColorRGBA {
    ColorRGBA { r, g, b, a }
}

fn marker(h: &Header, ns: &str, id: i32, kind: i32, pose: Pose, scale: f64) -> Marker {
    Marker {
        header: h.clone(),
        ns: ns.to_string(),
        id,
        r#type: kind,
        action: Marker::ADD,
        pose,
        scale: Vector3 {
            x: scale,
            y: scale,
            z: scale,
        },
        color: ColorRGBA::default(),
        lifetime: Duration::default(),
        frame_locked: false,
        points: Vec::new(),
        colors: Vec::new(),
        texture_resource: String::new(),
        texture: CompressedImage {
            header: h.clone(),
            format: String::new(),
            data: Vec::new(),
        },
        uv_coordinates: Vec::new(),
        text: String::new(),
        mesh_resource: String::new(),
        mesh_file: MeshFile {
            filename: String::new(),
            data: Vec::new(),
        },
        mesh_use_embedded_materials: false,
    }
}

/// RViz's view of a state: the body as a line strip base to tip (namespace
/// `body`, its last point the tip), the obstacles as spheres (`obstacles`,
/// id = index), the goal as a small sphere (`goal`) when known. The
/// body's line is drawn 2 cm wide; its radius in the model is a margin of
/// the obstacle rows, not drawn.
pub fn markers(
    scene: &Scene,
    state: &PlantState,
    goal: Option<[f64; 3]>,
    frame: &str,
) -> MarkerArray {
    let h = header(state.sim_time, frame);
    let q = state.q_shape();
    let mut markers = Vec::new();
    // The body needs the proximal lengths: drawn only for the scenario's
    // robot (a state of another robot shows obstacles and goal alone).
    if scene.layout.sections() == state.sections() {
        let mut body = marker(
            &h,
            "body",
            0,
            Marker::LINE_STRIP,
            Pose::at(Point::default()),
            0.02,
        );
        body.color = rgba(0.2, 0.7, 0.2, 1.0);
        for i in 0..scene.layout.sections() {
            for k in usize::from(i > 0)..=BODY_POINTS_PER_SECTION {
                let f = k as f64 / BODY_POINTS_PER_SECTION as f64;
                let p = sections::shape_body_point(&scene.layout, &q, i, f);
                body.points.push([p.x, p.y, p.z].into());
            }
        }
        markers.push(body);
    }
    for (i, o) in scene.obstacles.iter().enumerate() {
        let mut m = marker(
            &h,
            "obstacles",
            i as i32,
            Marker::SPHERE,
            Pose::at(o.center.into()),
            2.0 * o.radius,
        );
        m.color = rgba(0.85, 0.2, 0.2, 0.9);
        markers.push(m);
    }
    if let Some(g) = goal {
        let mut m = marker(&h, "goal", 0, Marker::SPHERE, Pose::at(g.into()), 0.03);
        m.color = rgba(0.1, 0.4, 0.95, 1.0);
        markers.push(m);
    }
    MarkerArray { markers }
}

/// What the diagnostics report: the newest messages and the safety
/// episodes counted so far.
#[derive(Debug, Clone, Copy, Default)]
pub struct Health<'a> {
    /// The instance (`hardware_id`, and in each status name).
    pub instance: &'a str,
    /// The newest plant state.
    pub state: Option<&'a PlantState>,
    /// The newest controller answer.
    pub input: Option<&'a ControlInput>,
    /// The newest growth-planning attempt.
    pub growth_plan: Option<&'a GrowthPlan>,
    /// Episodes of the plant holding a safe input (rising edges of
    /// `SAFE_INPUT`).
    pub safety_episodes: u64,
    /// Run time (s) of the diagnostics.
    pub t: f64,
}

fn kv(key: &str, value: impl ToString) -> KeyValue {
    KeyValue {
        key: key.to_string(),
        value: value.to_string(),
    }
}

fn status(
    level: u8,
    name: String,
    message: String,
    hw: &str,
    values: Vec<KeyValue>,
) -> DiagnosticStatus {
    DiagnosticStatus {
        level,
        name,
        message,
        hardware_id: hw.to_string(),
        values,
    }
}

/// One status each for the plant (flags; WARN while a safe input is held
/// or the input is stale), the controller (step status, solve time; WARN
/// when a step did not converge) and the planner (its last attempt).
/// STALE where nothing was heard yet.
pub fn diagnostics(health: &Health<'_>, frame: &str) -> DiagnosticArray {
    let inst = health.instance;
    let stale = |part: &str| {
        status(
            DiagnosticStatus::STALE,
            format!("sprout/{inst}/{part}"),
            "nothing received yet".into(),
            inst,
            Vec::new(),
        )
    };
    let plant = match health.state {
        None => stale("plant"),
        Some(s) => {
            let flags = s.flags();
            let names: Vec<&str> = flags.names().collect();
            let warn =
                flags.contains(PlantFlags::SAFE_INPUT) || flags.contains(PlantFlags::STALE_INPUT);
            status(
                if warn {
                    DiagnosticStatus::WARN
                } else {
                    DiagnosticStatus::OK
                },
                format!("sprout/{inst}/plant"),
                if names.is_empty() {
                    "ok".into()
                } else {
                    names.join(" ")
                },
                inst,
                vec![
                    kv("seq", s.seq),
                    kv("sim_time", s.sim_time),
                    kv("input_seq", s.input_seq),
                    kv("flags", format!("0x{:x}", s.flags)),
                    kv("safety_episodes", health.safety_episodes),
                ],
            )
        }
    };
    let controller = match health.input {
        None => stale("controller"),
        Some(u) => {
            let st = StepStatus::from_code(u.status);
            let ok = matches!(st, StepStatus::Converged | StepStatus::RtiStep);
            status(
                if ok {
                    DiagnosticStatus::OK
                } else {
                    DiagnosticStatus::WARN
                },
                format!("sprout/{inst}/controller"),
                st.name().into(),
                inst,
                vec![
                    kv("seq", u.seq),
                    kv("solve_time_us", u.solve_time_us),
                    kv("kkt_residual", u.kkt_residual),
                    kv("sqp_iterations", u.sqp_iterations),
                    kv("qp_iterations", u.qp_iterations),
                ],
            )
        }
    };
    let planner = match health.growth_plan {
        None => status(
            DiagnosticStatus::OK,
            format!("sprout/{inst}/planner"),
            "no attempt (planner off or not needed yet)".into(),
            inst,
            Vec::new(),
        ),
        Some(g) => {
            let st = g.status();
            let found = st == PlannerStatus::Found;
            let mut message = st.name().to_string();
            if !g.reason().is_empty() {
                message = format!("{message}: {}", g.reason());
            }
            status(
                if found {
                    DiagnosticStatus::OK
                } else {
                    DiagnosticStatus::WARN
                },
                format!("sprout/{inst}/planner"),
                message,
                inst,
                vec![
                    kv("made_at", g.made_at),
                    kv("age_s", (health.t - g.made_at).max(0.0)),
                    kv("planning_time_s", g.planning_time),
                    kv("points", g.points()),
                ],
            )
        }
    };
    DiagnosticArray {
        header: header(health.t, frame),
        status: vec![plant, controller, planner],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sprout_common::sections::Shape;

    fn layout(sections: usize) -> SectionLayout {
        SectionLayout::new(&vec![0.3; sections - 1]).unwrap()
    }

    fn state(sections: usize) -> PlantState {
        let mut q = Shape::zeros();
        q[0] = 0.8;
        for i in 0..sections {
            q[1 + 2 * i] = 0.3 + 0.1 * i as f64;
            q[2 + 2 * i] = -0.5;
        }
        let layout = layout(sections);
        let mut s = PlantState::ZERO;
        s.sections = sections as u32;
        s.sim_time = 1.25;
        s.q[..q.len()].copy_from_slice(q.as_slice());
        let p = sections::shape_body_point(&layout, &q, sections - 1, 1.0);
        s.p = [p.x, p.y, p.z];
        s.u_applied[0] = 0.1;
        s
    }

    #[test]
    fn joint_state_names_positions_and_velocities_follow_q() {
        for n in 1..=4 {
            let s = state(n);
            let js = joint_state(&s, "base");
            assert_eq!(js.name.len(), 2 * n + 1);
            assert_eq!(js.name[0], "s");
            assert_eq!(js.name[2 * n], format!("phi_{n}"));
            assert_eq!(js.position, s.q[..2 * n + 1].to_vec());
            assert_eq!(js.velocity, s.u_applied[..2 * n + 1].to_vec());
            assert_eq!(
                js.header.stamp,
                Time {
                    sec: 1,
                    nanosec: 250_000_000
                }
            );
            assert_eq!(js.header.frame_id, "base");
        }
    }

    #[test]
    fn the_body_strip_ends_at_the_tip() {
        for n in 1..=4 {
            let s = state(n);
            let scene = Scene {
                layout: layout(n),
                obstacles: vec![Obstacle {
                    center: [0.1, 0.2, 0.3],
                    radius: 0.05,
                }],
            };
            let m = markers(&scene, &s, Some([0.0, 0.0, 1.0]), "f");
            let body = &m.markers[0];
            assert_eq!(body.points.len(), n * BODY_POINTS_PER_SECTION + 1);
            let last = body.points.last().unwrap();
            for (a, b) in [last.x, last.y, last.z].iter().zip(s.p) {
                assert!((a - b).abs() < 1e-12, "{a} vs {b}");
            }
            assert_eq!(body.points[0], Point::default());
            assert_eq!(m.markers[1].ns, "obstacles");
            assert_eq!(m.markers[1].scale.x, 0.1);
            assert_eq!(m.markers[2].ns, "goal");
            // Another robot than the scenario's: no body.
            let other = Scene {
                layout: layout(n % 4 + 1),
                ..scene
            };
            assert_eq!(markers(&other, &s, None, "f").markers[0].ns, "obstacles");
        }
    }

    #[test]
    fn stamps_are_run_time_to_the_nanosecond() {
        assert_eq!(Time::from_secs(0.0), Time::default());
        assert_eq!(Time::from_secs(-1.0), Time::default());
        assert_eq!(Time::from_secs(f64::NAN), Time::default());
        assert_eq!(Time::from_secs(2.000_000_001), Time { sec: 2, nanosec: 1 });
        assert!((Time::from_secs(3.7).secs() - 3.7).abs() < 1e-9);
    }

    #[test]
    fn a_failed_growth_plan_is_an_empty_path_and_a_warning() {
        let mut g = GrowthPlan::EMPTY;
        g.status = PlannerStatus::GoalUnreachable as u32;
        g.set_reason("beyond the longest body");
        assert!(growth_path(&g, "f").poses.is_empty());
        let d = diagnostics(
            &Health {
                instance: "x",
                growth_plan: Some(&g),
                ..Health::default()
            },
            "f",
        );
        assert_eq!(d.status[0].level, DiagnosticStatus::STALE);
        assert_eq!(d.status[2].level, DiagnosticStatus::WARN);
        assert!(d.status[2].message.contains("beyond the longest body"));
    }
}
