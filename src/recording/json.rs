//! The messages as JSON, and their JSON Schemas (MCAP `json` encoding,
//! `jsonschema` schemas: what Foxglove reads).

use nalgebra::Vector3;
use serde_json::{Value, json};
use sprout_controller::StepStatus;
use sprout_ipc::msg::{ControlInput, PlantFlags, PlantState, ReferenceWindow};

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

fn configuration_schema(description: &str) -> Value {
    json!({
        "type": "object",
        "description": description,
        "properties": {
            "s": {"type": "number", "description": "arc length (m)"},
            "theta": {"type": "number", "description": "bending angle (rad)"},
            "phi": {"type": "number", "description": "bending plane (rad)"}
        },
        "required": ["s", "theta", "phi"]
    })
}

fn configuration(q: &[f64; 3]) -> Value {
    json!({"s": q[0], "theta": q[1], "phi": q[2]})
}

fn input_rates(u: &[f64; 3]) -> Value {
    json!({"s": u[0], "theta": u[1], "phi": u[2]})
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
        "q": configuration(&m.q),
        "p": xyz(&m.p),
        "u_applied": input_rates(&m.u_applied),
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
        "u": input_rates(&m.u),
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
                "q": configuration(&[s[3], s[4], s[5]]),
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
/// its configurations where known (`sprout sim`; the wire carries tips).
pub fn plan(t: f64, tips: &[Vector3<f64>], configurations: Option<&[Vector3<f64>]>) -> Value {
    let mut v = json!({
        "t": num(t),
        "dt_note": "sample k is the plan for t + k·Ts, k = 1..N",
        "tips": tips.iter().map(|p| xyz(&[p[0], p[1], p[2]])).collect::<Vec<_>>(),
    });
    if let Some(qs) = configurations {
        v["q"] = qs
            .iter()
            .map(|q| configuration(&[q[0], q[1], q[2]]))
            .collect::<Vec<_>>()
            .into();
    }
    v
}

/// The JSON Schema of each Sprout message: `(schema name, schema)`.
pub fn schemas() -> [(&'static str, Value); 5] {
    let u = |d: &str| {
        json!({
            "type": "object",
            "description": d,
            "properties": {
                "s": {"type": "number", "description": "growth speed ṡ (m/s)"},
                "theta": {"type": "number", "description": "θ̇ (rad/s)"},
                "phi": {"type": "number", "description": "φ̇ (rad/s)"}
            },
            "required": ["s", "theta", "phi"]
        })
    };
    let int = |d: &str| json!({"type": "integer", "minimum": 0, "description": d});
    let number_or_null = |d: &str| json!({"type": ["number", "null"], "description": d});
    [
        (
            "sprout.PlantState",
            json!({
                "title": "sprout.PlantState",
                "description": "The plant's state, published every plant tick (1 kHz realtime)",
                "type": "object",
                "properties": {
                    "seq": int("publication counter, from 1"),
                    "stamp_ns": int("CLOCK_MONOTONIC at publication (ns)"),
                    "t": number_or_null("simulated time (s)"),
                    "q": configuration_schema("configuration [s, θ, φ]"),
                    "p": point_schema("tip position (m)"),
                    "u_applied": u("input applied over the last tick"),
                    "input_seq": int("seq of the input held (0: none)"),
                    "input_received_ns": int("when the plant took it (ns)"),
                    "flags": int("PlantFlags bits"),
                    "flag_names": {"type": "array", "items": {"type": "string"}},
                    "safe_input": {"type": "boolean", "description": "SAFE_INPUT is set"}
                },
                "required": ["seq", "stamp_ns", "t", "q", "p", "u_applied", "flags", "flag_names"]
            }),
        ),
        (
            "sprout.ControlInput",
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
                    "u": u("the input"),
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
            }),
        ),
        (
            "sprout.ReferenceWindow",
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
            }),
        ),
        (
            "sprout.TipReference",
            json!({
                "title": "sprout.TipReference",
                "description": "The reference tip position at t (for plots against /plant/state.p)",
                "type": "object",
                "properties": {
                    "t": number_or_null("time (s)"),
                    "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}
                },
                "required": ["t", "x", "y", "z"]
            }),
        ),
        (
            "sprout.PredictedPath",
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
            }),
        ),
    ]
}
