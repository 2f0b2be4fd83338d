//! The wire messages: pinned layouts, flags, conversions, topics.

use std::mem::{align_of, offset_of, size_of};

use iceoryx2::prelude::*;
use nalgebra::Vector3;
use sprout_common::scenario::MAX_HORIZON;
use sprout_common::sections::{Shape, shape_from3};
use sprout_ipc::msg::{
    ControlInput, GROWTH_PLAN_POINTS, Goal, GrowthPlan, Message, PlantFlags, PlantState,
    PredictedPath, ReferenceWindow, StateEstimate, Topic,
};

use crate::state;

// ---------------------------------------------------------------------------
// (a) Layout
// ---------------------------------------------------------------------------

#[test]
fn plant_state_layout_is_pinned() {
    assert_eq!(size_of::<PlantState>(), 216);
    assert_eq!(align_of::<PlantState>(), 8);
    assert_eq!(offset_of!(PlantState, seq), 0);
    assert_eq!(offset_of!(PlantState, stamp_ns), 8);
    assert_eq!(offset_of!(PlantState, sim_time), 16);
    assert_eq!(offset_of!(PlantState, q), 24);
    assert_eq!(offset_of!(PlantState, p), 96);
    assert_eq!(offset_of!(PlantState, u_applied), 120);
    assert_eq!(offset_of!(PlantState, input_seq), 192);
    assert_eq!(offset_of!(PlantState, input_received_ns), 200);
    assert_eq!(offset_of!(PlantState, flags), 208);
    assert_eq!(offset_of!(PlantState, sections), 212);
    assert_eq!(
        unsafe { <PlantState as ZeroCopySend>::type_name() },
        "sprout::PlantState2"
    );
}

#[test]
fn control_input_layout_is_pinned() {
    assert_eq!(size_of::<ControlInput>(), 160);
    assert_eq!(align_of::<ControlInput>(), 8);
    assert_eq!(offset_of!(ControlInput, seq), 0);
    assert_eq!(offset_of!(ControlInput, stamp_ns), 8);
    assert_eq!(offset_of!(ControlInput, state_seq), 16);
    assert_eq!(offset_of!(ControlInput, state_stamp_ns), 24);
    assert_eq!(offset_of!(ControlInput, state_received_ns), 32);
    assert_eq!(offset_of!(ControlInput, sim_time), 40);
    assert_eq!(offset_of!(ControlInput, u), 48);
    assert_eq!(offset_of!(ControlInput, solve_time_us), 120);
    assert_eq!(offset_of!(ControlInput, kkt_residual), 128);
    assert_eq!(offset_of!(ControlInput, status), 136);
    assert_eq!(offset_of!(ControlInput, sqp_iterations), 140);
    assert_eq!(offset_of!(ControlInput, qp_iterations), 144);
    assert_eq!(offset_of!(ControlInput, sections), 148);
    assert_eq!(offset_of!(ControlInput, controller_id), 152);
    assert_eq!(
        unsafe { <ControlInput as ZeroCopySend>::type_name() },
        "sprout::ControlInput3"
    );
}

#[test]
fn reference_window_layout_is_pinned() {
    assert_eq!(MAX_HORIZON, 64);
    assert_eq!(size_of::<ReferenceWindow>(), 3112);
    assert_eq!(align_of::<ReferenceWindow>(), 8);
    assert_eq!(offset_of!(ReferenceWindow, seq), 0);
    assert_eq!(offset_of!(ReferenceWindow, stamp_ns), 8);
    assert_eq!(offset_of!(ReferenceWindow, t0), 16);
    assert_eq!(offset_of!(ReferenceWindow, dt), 24);
    assert_eq!(offset_of!(ReferenceWindow, len), 32);
    assert_eq!(offset_of!(ReferenceWindow, _reserved), 36);
    assert_eq!(offset_of!(ReferenceWindow, samples), 40);
    assert_eq!(
        unsafe { <ReferenceWindow as ZeroCopySend>::type_name() },
        "sprout::ReferenceWindow"
    );
}

#[test]
fn predicted_path_layout_is_pinned() {
    assert_eq!(size_of::<PredictedPath>(), 1584);
    assert_eq!(align_of::<PredictedPath>(), 8);
    assert_eq!(offset_of!(PredictedPath, seq), 0);
    assert_eq!(offset_of!(PredictedPath, stamp_ns), 8);
    assert_eq!(offset_of!(PredictedPath, state_seq), 16);
    assert_eq!(offset_of!(PredictedPath, sim_time), 24);
    assert_eq!(offset_of!(PredictedPath, dt), 32);
    assert_eq!(offset_of!(PredictedPath, len), 40);
    assert_eq!(offset_of!(PredictedPath, _reserved), 44);
    assert_eq!(offset_of!(PredictedPath, tips), 48);
    assert_eq!(
        unsafe { <PredictedPath as ZeroCopySend>::type_name() },
        "sprout::PredictedPath"
    );
}

#[test]
fn growth_plan_layout_is_pinned() {
    assert_eq!(GROWTH_PLAN_POINTS, 64);
    assert_eq!(size_of::<GrowthPlan>(), 6792);
    assert_eq!(align_of::<GrowthPlan>(), 8);
    assert_eq!(offset_of!(GrowthPlan, seq), 0);
    assert_eq!(offset_of!(GrowthPlan, stamp_ns), 8);
    assert_eq!(offset_of!(GrowthPlan, window_seq), 16);
    assert_eq!(offset_of!(GrowthPlan, made_at), 24);
    assert_eq!(offset_of!(GrowthPlan, planning_time), 32);
    assert_eq!(offset_of!(GrowthPlan, duration), 40);
    assert_eq!(offset_of!(GrowthPlan, status), 48);
    assert_eq!(offset_of!(GrowthPlan, detail), 52);
    assert_eq!(offset_of!(GrowthPlan, sections), 56);
    assert_eq!(offset_of!(GrowthPlan, knots), 60);
    assert_eq!(offset_of!(GrowthPlan, len), 64);
    assert_eq!(offset_of!(GrowthPlan, _reserved), 68);
    assert_eq!(offset_of!(GrowthPlan, reason), 72);
    assert_eq!(offset_of!(GrowthPlan, times), 136);
    assert_eq!(offset_of!(GrowthPlan, tips), 648);
    assert_eq!(offset_of!(GrowthPlan, configurations), 2184);
    assert_eq!(
        unsafe { <GrowthPlan as ZeroCopySend>::type_name() },
        "sprout::GrowthPlan"
    );
    assert_eq!(
        sprout_ipc::msg::wire_version("sprout::GrowthPlan"),
        Some(sprout_ipc::msg::WIRE_VERSION)
    );
}

#[test]
fn goal_layout_is_pinned() {
    assert_eq!(size_of::<Goal>(), 48);
    assert_eq!(align_of::<Goal>(), 8);
    assert_eq!(offset_of!(Goal, seq), 0);
    assert_eq!(offset_of!(Goal, stamp_ns), 8);
    assert_eq!(offset_of!(Goal, position), 16);
    assert_eq!(offset_of!(Goal, sender_id), 40);
    assert_eq!(
        unsafe { <Goal as ZeroCopySend>::type_name() },
        "sprout::Goal"
    );
    assert_eq!(
        sprout_ipc::msg::wire_version("sprout::Goal"),
        Some(sprout_ipc::msg::WIRE_VERSION)
    );
}

#[test]
fn plant_flags_are_distinct_bits() {
    let all = [
        PlantFlags::SAFE_INPUT,
        PlantFlags::STALE_INPUT,
        PlantFlags::NO_INPUT_YET,
        PlantFlags::INPUT_SATURATED,
        PlantFlags::DISTURBED,
        PlantFlags::FINAL,
        PlantFlags::DEVICE_STALE,
        PlantFlags::ESTIMATED,
        PlantFlags::ESTIMATE_UNCERTAIN,
    ];
    let mut seen = 0;
    for f in all {
        assert_eq!(f.bits().count_ones(), 1);
        assert_eq!(seen & f.bits(), 0);
        seen |= f.bits();
    }
    assert_eq!(seen, PlantFlags::KNOWN.bits());
    let s = state(1, PlantFlags::SAFE_INPUT | PlantFlags::STALE_INPUT);
    assert!(s.has(PlantFlags::SAFE_INPUT | PlantFlags::STALE_INPUT));
    assert!(!s.has(PlantFlags::FINAL));
}

#[test]
fn message_conversions() {
    let s = state(3, PlantFlags::NONE);
    assert_eq!(
        s.q_shape(),
        shape_from3(&Vector3::new(0.1 * 3.0, 0.2, -0.3))
    );
    assert_eq!((s.sections(), s.dof()), (1, 3));
    assert_eq!(s.p_vector().z, 3.0);
    let mut s = s;
    s.stamp_ns = 42;
    s.sections = 2;
    let mut u = Shape::zeros();
    u[0] = 0.05;
    u[4] = -0.1;
    let c = ControlInput::answering(9, &s, 50, &u);
    assert_eq!((c.seq, c.state_seq, c.state_stamp_ns), (9, 3, 42));
    assert_eq!(c.state_to_controller_ns(), 8);
    assert_eq!(c.sections(), 2, "the answer is for the state's robot");
    assert_eq!(c.u_shape(), u);
    assert_eq!(c.u[4], -0.1);
    assert!(c.kkt_residual.is_nan());
}

#[test]
fn message_topics_match_their_types() {
    assert_eq!(PlantState::TOPIC, Topic::State);
    assert_eq!(ControlInput::TOPIC, Topic::Input);
    assert_eq!(ReferenceWindow::TOPIC, Topic::Reference);
    assert_eq!(PredictedPath::TOPIC, Topic::Plan);
    assert_eq!(GrowthPlan::TOPIC, Topic::GrowthPlan);
    assert_eq!(Goal::TOPIC, Topic::Goal);
    assert_eq!(StateEstimate::TOPIC, Topic::Estimate);
    let names: Vec<_> = Topic::ALL.iter().map(|t| t.as_str()).collect();
    assert_eq!(
        names,
        [
            "state",
            "input",
            "reference",
            "plan",
            "growth_plan",
            "goal",
            "estimate"
        ]
    );
}

#[test]
fn the_estimate_packs_its_covariance_by_rows() {
    let mut p = nalgebra::SMatrix::<f64, 9, 9>::zeros();
    for i in 0..9 {
        for j in 0..9 {
            p[(i, j)] = (10 * i.min(j) + i.max(j)) as f64;
        }
    }
    let mut e = StateEstimate::ZERO;
    e.set_covariance(&p);
    for i in 0..9 {
        for j in 0..9 {
            assert_eq!(e.covariance_at(i, j), p[(i, j)], "({i}, {j})");
        }
    }
    assert_eq!(e.covariance[..3], [0.0, 1.0, 2.0]);
    assert_eq!(e.covariance[9], 11.0, "row 1 starts at its diagonal");
    assert!(e.truth().is_none());
    e.set_truth(&Shape::repeat(0.5));
    assert_eq!(e.truth(), Some(Shape::repeat(0.5)));
}
