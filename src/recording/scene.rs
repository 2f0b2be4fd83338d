//! `foxglove.SceneUpdate` messages: what Foxglove's 3-D panel draws — the
//! body as a line strip, the obstacles as spheres, the reference window,
//! the predicted tip path and the growth plan's tip path as line strips,
//! all in frame `world` (the robot's base at the origin, z up).

use nalgebra::Vector3;
use serde_json::{Value, json};
use sprout_common::Obstacle;
use sprout_common::sections::{self, SectionLayout, Shape};

/// The schema, vendored from foxglove/foxglove-sdk (`assets/foxglove/`).
pub const SCENE_UPDATE_SCHEMA: &str = include_str!("../../assets/foxglove/SceneUpdate.json");

/// The frame every entity is drawn in.
pub const FRAME: &str = "world";

/// What the scene shows besides the robot: fixed for a run.
#[derive(Debug, Clone, Default)]
pub struct SceneSetup {
    /// The robot's sections (to draw the body of a configuration).
    pub layout: SectionLayout,
    /// The obstacles (docs/model.md §6), drawn as spheres.
    pub obstacles: Vec<Obstacle>,
    /// Tip radius (m): the obstacles' keep-out margin.
    pub tip_radius: f64,
}

/// The backbone of each section of configuration `q` (base at the
/// origin), `points + 1` points per section, base to tip (the last point
/// of section i is the first of section i + 1).
pub fn section_backbones(
    layout: &SectionLayout,
    q: &Shape,
    points: usize,
) -> Vec<Vec<Vector3<f64>>> {
    (0..layout.sections())
        .map(|i| {
            (0..=points)
                .map(|k| sections::shape_body_point(layout, q, i, k as f64 / points as f64))
                .collect()
        })
        .collect()
}

/// The whole backbone of configuration `q` (base at the origin): 40
/// segments per section, one strip base to tip (41 points for one section).
pub fn backbone(layout: &SectionLayout, q: &Shape) -> Vec<Vector3<f64>> {
    let mut out = Vec::with_capacity(40 * layout.sections() + 1);
    for (i, section) in section_backbones(layout, q, 40).into_iter().enumerate() {
        out.extend(section.into_iter().skip(usize::from(i > 0)));
    }
    out
}

fn time(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Value {
    json!({"r": r, "g": g, "b": b, "a": a})
}

fn identity_pose(p: [f64; 3]) -> Value {
    json!({
        "position": {"x": p[0], "y": p[1], "z": p[2]},
        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    })
}

fn line_strip(points: &[Vector3<f64>], thickness: f64, rgba: Value) -> Value {
    json!({
        "type": 0, // LINE_STRIP
        "pose": identity_pose([0.0; 3]),
        "thickness": thickness,
        "scale_invariant": false,
        "points": points.iter().map(|p| json!({"x": p[0], "y": p[1], "z": p[2]})).collect::<Vec<_>>(),
        "color": rgba,
        "colors": [],
        "indices": []
    })
}

/// One entity with every field the schema requires.
fn entity(id: &str, stamp_ns: u64, lines: Vec<Value>, spheres: Vec<Value>) -> Value {
    json!({
        "timestamp": time(stamp_ns),
        "frame_id": FRAME,
        "id": id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": false,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": spheres,
        "cylinders": [],
        "lines": lines,
        "triangles": [],
        "texts": [],
        "models": []
    })
}

/// The lines a scene draws besides the body; an empty one is left out.
#[derive(Debug, Clone, Copy, Default)]
pub struct Paths<'a> {
    /// The reference window's tips.
    pub reference: &'a [Vector3<f64>],
    /// The controller's predicted tips of this step.
    pub predicted: Option<&'a [Vector3<f64>]>,
    /// The tip path of the growth plan in use (start to goal).
    pub growth: &'a [Vector3<f64>],
}

/// The colour of the growth plan's tip path (magenta: apart from the body's
/// green, the obstacles' red, the reference's blue and the prediction's
/// orange).
pub const GROWTH_PLAN_RGB: (f64, f64, f64) = (0.8, 0.15, 0.75);

/// The scene at log time `stamp_ns`: the body of `q`, the obstacles, the
/// reference points, the predicted tips and the growth plan (lines).
pub fn scene_update(setup: &SceneSetup, stamp_ns: u64, q: &Shape, paths: &Paths<'_>) -> Value {
    let Paths {
        reference,
        predicted: plan,
        growth,
    } = *paths;
    let body = backbone(&setup.layout, q);
    let tip = body.last().copied().unwrap_or_default();
    let mut entities = vec![entity(
        "body",
        stamp_ns,
        vec![line_strip(&body, 0.02, color(0.2, 0.7, 0.2, 1.0))],
        vec![json!({
            "pose": identity_pose([tip[0], tip[1], tip[2]]),
            "size": {"x": 0.03, "y": 0.03, "z": 0.03},
            "color": color(0.1, 0.5, 0.1, 1.0)
        })],
    )];
    let mut spheres = Vec::new();
    for o in &setup.obstacles {
        let d = 2.0 * o.radius;
        spheres.push(json!({
            "pose": identity_pose(o.center),
            "size": {"x": d, "y": d, "z": d},
            "color": color(0.85, 0.2, 0.2, 0.9)
        }));
        if setup.tip_radius > 0.0 {
            let d = 2.0 * (o.radius + setup.tip_radius);
            spheres.push(json!({
                "pose": identity_pose(o.center),
                "size": {"x": d, "y": d, "z": d},
                "color": color(0.85, 0.2, 0.2, 0.2)
            }));
        }
    }
    entities.push(entity("obstacles", stamp_ns, Vec::new(), spheres));
    if !reference.is_empty() {
        entities.push(entity(
            "reference",
            stamp_ns,
            vec![line_strip(reference, 0.006, color(0.2, 0.4, 0.95, 1.0))],
            Vec::new(),
        ));
    }
    if let Some(plan) = plan.filter(|p| !p.is_empty()) {
        let mut path = vec![tip];
        path.extend_from_slice(plan);
        entities.push(entity(
            "predicted_path",
            stamp_ns,
            vec![line_strip(&path, 0.008, color(1.0, 0.55, 0.0, 1.0))],
            Vec::new(),
        ));
    }
    if !growth.is_empty() {
        let (r, g, b) = GROWTH_PLAN_RGB;
        entities.push(entity(
            "growth_plan",
            stamp_ns,
            vec![line_strip(growth, 0.005, color(r, g, b, 0.9))],
            Vec::new(),
        ));
    }
    json!({"deletions": [], "entities": entities})
}
