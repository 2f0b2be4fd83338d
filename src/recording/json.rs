//! The messages as JSON, and their JSON Schemas (MCAP `json` encoding,
//! `jsonschema` schemas: what Foxglove reads).

use nalgebra::Vector3;
use serde_json::{Map, Value, json};
use sprout_common::sections::{MAX_SECTIONS, SectionLayout, Shape};
use sprout_controller::StepStatus;
use sprout_ipc::msg::{
    ControlInput, GrowthPlan, PlannerStatus, PlantFlags, PlantState, ReferenceWindow,
    UnreachableReason,
};

fn xyz(v: &[f64; 3]) -> Value {
    json!({"x": v[0], "y": v[1], "z": v[2]})
}

/// `x`, `y`, `z` of a point, for the schemas.
fn point_schema(description: &str) -> Value {
    json!({
        "type": "object",
        "description": description,
        "properties": {
            "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}
        },
        "required": ["x", "y", "z"]
    })
}

/// `theta_2, phi_2, …` up to [`MAX_SECTIONS`]: the optional entries of
/// a configuration or input of more than one section.
fn more_sections(props: &mut Map<String, Value>, unit: &str) {
    for i in 2..=MAX_SECTIONS {
        props.insert(
            format!("theta_{i}"),
            json!({"type": "number", "description": format!("section {i}'s bending angle ({unit})")}),
        );
        props.insert(
            format!("phi_{i}"),
            json!({"type": "number", "description": format!("section {i}'s bending plane ({unit})")}),
        );
    }
}

/// An object `{s, theta, phi}` (entry descriptions `entries`) plus the
/// optional entries of sections 2..n in `unit`.
fn triple_schema(description: &str, entries: [&str; 3], unit: &str) -> Value {
    let mut props = Map::new();
    for (key, d) in ["s", "theta", "phi"].into_iter().zip(entries) {
        props.insert(key.into(), json!({"type": "number", "description": d}));
    }
    more_sections(&mut props, unit);
    json!({
        "type": "object",
        "description": description,
        "properties": props,
        "required": ["s", "theta", "phi"]
    })
}

fn configuration_schema(description: &str) -> Value {
    triple_schema(
        description,
        [
            "arc length (m)",
            "bending angle (rad)",
            "bending plane (rad)",
        ],
        "rad",
    )
}

/// `{s, theta, phi, theta_2, phi_2, …}` of the first `2n + 1` entries of
/// `v` (n = `sections`, clamped to 1..=[`MAX_SECTIONS`]).
fn per_section(v: &[f64], sections: usize) -> Value {
    let n = sections.clamp(1, MAX_SECTIONS);
    let mut m = Map::new();
    m.insert("s".into(), json!(v[0]));
    m.insert("theta".into(), json!(v[1]));
    m.insert("phi".into(), json!(v[2]));
    for i in 2..=n {
        m.insert(format!("theta_{i}"), json!(v[2 * i - 1]));
        m.insert(format!("phi_{i}"), json!(v[2 * i]));
    }
    Value::Object(m)
}

fn configuration(q: &[f64], sections: usize) -> Value {
    per_section(q, sections)
}

fn input_rates(u: &[f64], sections: usize) -> Value {
    per_section(u, sections)
}

/// Non-finite numbers are not JSON: they become `null`.
fn num(v: f64) -> Value {
    if v.is_finite() { json!(v) } else { Value::Null }
}

/// `sprout.PlantState`.
pub fn state(m: &PlantState) -> Value {
    let flags = PlantFlags(m.flags);
    json!({
        "seq": m.seq,
        "stamp_ns": m.stamp_ns,
        "t": num(m.sim_time),
        "sections": m.sections,
        "q": configuration(&m.q, m.sections()),
        "p": xyz(&m.p),
        "u_applied": input_rates(&m.u_applied, m.sections()),
        "input_seq": m.input_seq,
        "input_received_ns": m.input_received_ns,
        "flags": m.flags,
        "flag_names": flags.names().collect::<Vec<_>>(),
        "safe_input": flags.contains(PlantFlags::SAFE_INPUT),
    })
}

/// `sprout.ControlInput`.
pub fn input(m: &ControlInput) -> Value {
    json!({
        "seq": m.seq,
        "stamp_ns": m.stamp_ns,
        "state_seq": m.state_seq,
        "state_stamp_ns": m.state_stamp_ns,
        "state_received_ns": m.state_received_ns,
        "t": num(m.sim_time),
        "sections": m.sections,
        "u": input_rates(&m.u, m.sections()),
        "solve_us": num(m.solve_time_us),
        "kkt_residual": num(m.kkt_residual),
        "status": StepStatus::from_code(m.status).name(),
        "status_code": m.status,
        "sqp_iterations": m.sqp_iterations,
        "qp_iterations": m.qp_iterations,
        "state_to_controller_us": m.state_to_controller_ns() as f64 * 1e-3,
    })
}

/// `sprout.ReferenceWindow`.
pub fn window(m: &ReferenceWindow) -> Value {
    let points: Vec<Value> = (0..m.len())
        .map(|i| {
            let s = &m.samples[i];
            json!({
                "t": num(m.time_of(i)),
                "p": xyz(&[s[0], s[1], s[2]]),
                "q": configuration(&[s[3], s[4], s[5]], 1),
            })
        })
        .collect();
    json!({
        "seq": m.seq,
        "stamp_ns": m.stamp_ns,
        "t0": num(m.t0),
        "dt": num(m.dt),
        "points": points,
    })
}

/// `sprout.TipReference`: the reference tip position at `t`.
pub fn tip_reference(t: f64, p: &Vector3<f64>) -> Value {
    json!({"t": num(t), "x": p[0], "y": p[1], "z": p[2]})
}

/// `sprout.PredictedPath`: the controller's plan made at `t`: its tips, and
/// its configurations where known (`sprout sim`, with the robot's `layout`;
/// the wire carries tips).
pub fn plan(
    t: f64,
    tips: &[Vector3<f64>],
    configurations: Option<(&SectionLayout, &[Shape])>,
) -> Value {
    let mut v = json!({
        "t": num(t),
        "dt_note": "sample k is the plan for t + k·Ts, k = 1..N",
        "tips": tips.iter().map(|p| xyz(&[p[0], p[1], p[2]])).collect::<Vec<_>>(),
    });
    if let Some((layout, qs)) = configurations {
        v["q"] = qs
            .iter()
            .map(|q| configuration(q.as_slice(), layout.sections()))
            .collect::<Vec<_>>()
            .into();
    }
    v
}

/// `sprout.GrowthPlan`: one growth-planning attempt, its status and the
/// planned path (tips, configurations and their plan times).
pub fn growth_plan(m: &GrowthPlan) -> Value {
    let sections = m.sections as usize;
    let status = m.status();
    let mut v = json!({
        "seq": m.seq,
        "stamp_ns": m.stamp_ns,
        "window_seq": m.window_seq,
        "t": num(m.made_at),
        "status": status.name(),
        "status_code": m.status,
        "detail": m.detail,
        "reason": m.reason(),
        "planning_ms": num(m.planning_time * 1e3),
        "duration": num(m.duration),
        "knots": m.knots,
        "sections": m.sections,
        "times": m.times[..m.points()].iter().map(|t| num(*t)).collect::<Vec<_>>(),
        "tips": m.tips().map(|p| xyz(&[p[0], p[1], p[2]])).collect::<Vec<_>>(),
        "q": m.configurations[..m.points()]
            .iter()
            .map(|q| configuration(q, sections))
            .collect::<Vec<_>>(),
    });
    match status {
        PlannerStatus::GoalUnreachable => {
            v["unreachable"] = UnreachableReason::from_code(m.detail)
                .map_or("unknown", UnreachableReason::name)
                .into();
        }
        PlannerStatus::StartInCollision => v["obstacle"] = m.detail.into(),
        _ => {}
    }
    v
}

/// The JSON Schema of each Sprout message: `(schema name, schema)`.
pub fn schemas() -> [(&'static str, Value); 6] {
    [
        ("sprout.PlantState", plant_state_schema()),
        ("sprout.ControlInput", control_input_schema()),
        ("sprout.ReferenceWindow", reference_window_schema()),
        ("sprout.TipReference", tip_reference_schema()),
        ("sprout.PredictedPath", predicted_path_schema()),
        ("sprout.GrowthPlan", growth_plan_schema()),
    ]
}

/// An input triple (ṡ, θ̇, φ̇ and the other sections' rates).
fn input_schema(description: &str) -> Value {
    triple_schema(
        description,
        ["growth speed ṡ (m/s)", "θ̇ (rad/s)", "φ̇ (rad/s)"],
        "rad/s",
    )
}

fn int(description: &str) -> Value {
    json!({"type": "integer", "minimum": 0, "description": description})
}

/// A number that is null when not finite (JSON has no NaN).
fn number_or_null(description: &str) -> Value {
    json!({"type": ["number", "null"], "description": description})
}

fn plant_state_schema() -> Value {
    json!({
        "title": "sprout.PlantState",
        "description": "The plant's state, published every plant tick (1 kHz realtime)",
        "type": "object",
        "properties": {
            "seq": int("publication counter, from 1"),
            "stamp_ns": int("CLOCK_MONOTONIC at publication (ns)"),
            "t": number_or_null("simulated time (s)"),
            "sections": int("number of sections n of the robot"),
            "q": configuration_schema("configuration [s, θ, φ] (θ_i, φ_i of sections 2..n as theta_i, phi_i)"),
            "p": point_schema("tip position (m)"),
            "u_applied": input_schema("input applied over the last tick"),
            "input_seq": int("seq of the input held (0: none)"),
            "input_received_ns": int("when the plant took it (ns)"),
            "flags": int("PlantFlags bits"),
            "flag_names": {"type": "array", "items": {"type": "string"}},
            "safe_input": {"type": "boolean", "description": "SAFE_INPUT is set"}
        },
        "required": ["seq", "stamp_ns", "t", "q", "p", "u_applied", "flags", "flag_names"]
    })
}

fn control_input_schema() -> Value {
    json!({
        "title": "sprout.ControlInput",
        "description": "The controller's answer to one sampled state, with its solver statistics",
        "type": "object",
        "properties": {
            "seq": int("publication counter, from 1"),
            "stamp_ns": int("CLOCK_MONOTONIC at publication (ns)"),
            "state_seq": int("seq of the state answered"),
            "state_stamp_ns": int("its publication stamp (ns)"),
            "state_received_ns": int("when the controller read it (ns)"),
            "t": number_or_null("sim time of the state answered (s)"),
            "sections": int("number of sections n of the robot"),
            "u": input_schema("the input"),
            "solve_us": number_or_null("controller step time (µs)"),
            "kkt_residual": number_or_null("KKT residual (∞-norm), null if not computed"),
            "status": {"type": "string", "enum": [
                "converged", "max_iterations", "out_of_time",
                "fallback_shifted", "fallback_zero", "rejected_input"]},
            "status_code": int("StepStatus code"),
            "sqp_iterations": int("QPs solved"),
            "qp_iterations": int("Clarabel iterations"),
            "state_to_controller_us": {"type": "number"}
        },
        "required": ["seq", "stamp_ns", "state_seq", "t", "u", "solve_us", "status"]
    })
}

fn reference_window_schema() -> Value {
    json!({
        "title": "sprout.ReferenceWindow",
        "description": "The reference at t0 + (i + 1)·dt, i = 0..len",
        "type": "object",
        "properties": {
            "seq": int("publication counter, from 1"),
            "stamp_ns": int("CLOCK_MONOTONIC at publication (ns)"),
            "t0": number_or_null("window start (s)"),
            "dt": number_or_null("sample spacing (s)"),
            "points": {"type": "array", "items": {
                "type": "object",
                "properties": {
                    "t": number_or_null("sample time (s)"),
                    "p": point_schema("reference tip (m)"),
                    "q": configuration_schema("reference configuration")
                },
                "required": ["t", "p", "q"]
            }}
        },
        "required": ["seq", "stamp_ns", "t0", "dt", "points"]
    })
}

fn tip_reference_schema() -> Value {
    json!({
        "title": "sprout.TipReference",
        "description": "The reference tip position at t (for plots against /plant/state.p)",
        "type": "object",
        "properties": {
            "t": number_or_null("time (s)"),
            "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}
        },
        "required": ["t", "x", "y", "z"]
    })
}

fn predicted_path_schema() -> Value {
    json!({
        "title": "sprout.PredictedPath",
        "description": "The NMPC's plan after the step at t: tips (and, from sprout sim, configurations) at t + k·Ts; empty when the step left no plan",
        "type": "object",
        "properties": {
            "t": number_or_null("time of the step (s)"),
            "dt_note": {"type": "string"},
            "q": {"type": "array", "items": configuration_schema("planned configuration")},
            "tips": {"type": "array", "items": point_schema("planned tip (m)")}
        },
        "required": ["t", "tips"]
    })
}

fn growth_plan_schema() -> Value {
    let statuses: Vec<&str> = PlannerStatus::ALL.iter().map(|s| s.name()).collect();
    json!({
        "title": "sprout.GrowthPlan",
        "description": "One attempt of the reference's growth planner (docs/planner.md): a plan made at t, or a failure (the windows then lead to the goal)",
        "type": "object",
        "properties": {
            "seq": int("attempt counter, from 1"),
            "stamp_ns": int("CLOCK_MONOTONIC at publication (ns)"),
            "window_seq": int("seq of the reference window published with it"),
            "t": number_or_null("run clock of the attempt (s); plan time 0"),
            "status": {"type": "string", "enum": statuses},
            "status_code": int("PlannerStatus code"),
            "detail": int("unreachable reason code, or the obstacle the start penetrates"),
            "reason": {"type": "string", "description": "why the attempt failed (empty when found)"},
            "unreachable": {"type": "string", "enum": ["beyond_reach", "needs_retraction", "outside_bounds", "goal_blocked", "unknown"]},
            "obstacle": int("index of the obstacle the start penetrates"),
            "planning_ms": number_or_null("wall-clock time of the attempt (ms)"),
            "duration": number_or_null("the plan's motion time (s), 0 without a plan"),
            "knots": int("knots of the plan before sampling"),
            "sections": int("number of sections n of the robot"),
            "times": {"type": "array", "items": number_or_null("plan time of the point (s after t)")},
            "tips": {"type": "array", "items": point_schema("planned tip (m)")},
            "q": {"type": "array", "items": configuration_schema("planned configuration")}
        },
        "required": ["seq", "stamp_ns", "t", "status", "planning_ms", "duration", "tips"]
    })
}
