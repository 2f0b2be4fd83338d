//! Whole-body obstacle avoidance (`docs/model.md` §6) on the two-sphere
//! goal scene of the in-process obstacle tests.

use sprout::build_controller;
use sprout_common::scenario::SolveMode;
use sprout_common::{ReferencePoint, Scenario};
use sprout_controller::StepInput;
use sprout_reference::Reference;

use crate::counted;

const TWO_OBSTACLES: &str = include_str!("../support/two-obstacles.toml");

/// Body rows, the nearest-point search and the obstacle slots that follow
/// the reach (levels 0 → 1 → 2 here as the robot grows toward the
/// spheres) allocate nothing per step, in SQP and RTI.
#[test]
fn whole_body_steps_allocate_nothing() {
    // The counter counts (the harness is not vacuous).
    let (probe, counts) = counted(|| std::hint::black_box(vec![1u8; 16]));
    drop(probe);
    assert_eq!(counts.allocs, 1);
    for mode in [SolveMode::Sqp, SolveMode::Rti] {
        let mut scenario = Scenario::from_toml(TWO_OBSTACLES, "two-obstacles").unwrap();
        scenario.controller.mode = mode;
        let mut controller = build_controller(&scenario).unwrap();
        let reference = Reference::from_spec(&scenario.reference);
        let mut window = vec![ReferencePoint::default(); scenario.controller.horizon];
        let (mut q, mut u_prev) = (
            scenario.initial_shape(),
            sprout_common::sections::Shape::zeros(),
        );
        let ts = scenario.ts;
        let mut allocations = 0;
        for k in 0..160 {
            let t = k as f64 * ts;
            reference.window_into(t, ts, &mut window);
            let input = StepInput {
                t,
                q,
                u_prev,
                window: &window,
            };
            // The first step sizes the workspaces; every later one is counted.
            let r = if k == 0 {
                controller.step(&input)
            } else {
                let (r, counts) = counted(|| controller.step(&input));
                allocations += counts.allocs + counts.reallocs;
                r
            };
            q += ts * r.u;
            u_prev = r.u;
        }
        assert_eq!(allocations, 0, "{mode:?}: allocations in steps");
    }
}
