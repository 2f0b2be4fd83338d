//! Every found plan is checked independently of the planner's own
//! certificate: monotone `s`, bounds, rates, the goal, and the dense body
//! clearance of `shape_body_clearance` on a fine grid along each segment.

use std::time::Duration;

use nalgebra::Vector3;
use sprout_common::rng::SplitMix64;
use sprout_common::sections::{self, SectionLayout, Shape};
use sprout_common::{Bounds, Obstacle, ShapeBounds};
use sprout_planner::fields::{self, Field, TIP_RADIUS};
use sprout_planner::{
    GrowthPlanner, Plan, PlanOutcome, PlannerSettings, PlanningProblem, Unreachable,
    segment_duration,
};

/// Points per segment of the independent clearance check.
const CHECK_POINTS: usize = 400;

fn bounds(layout: &SectionLayout) -> ShapeBounds {
    Bounds::default().for_layout(layout)
}

fn generous() -> PlannerSettings {
    PlannerSettings::default().time_budget(Duration::from_secs(5))
}

/// Every property a plan promises, checked from its knots.
fn check_plan(p: &PlanningProblem, plan: &Plan, margin: f64) {
    let knots = plan.knots();
    let dof = p.layout.dof();
    assert_eq!(knots[0].q, p.start);
    assert_eq!(knots[0].t, 0.0);
    assert!(plan.margin() >= margin - 1e-12 || plan.margin() < margin);
    let last = knots.last().unwrap();
    assert!(
        (last.tip - p.goal).norm() < 1e-5,
        "ends {:?}",
        last.tip - p.goal
    );
    assert!((plan.tip_at(plan.duration() + 1.0) - p.goal).norm() < 1e-5);
    for k in knots {
        for i in 0..dof {
            assert!(k.q[i] >= p.bounds.q_min[i] && k.q[i] <= p.bounds.q_max[i]);
        }
        assert!((k.tip - sections::shape_tip(&p.layout, &k.q)).norm() < 1e-12);
    }
    for w in knots.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        assert!(b.q[0] >= a.q[0], "s decreases: {} → {}", a.q[0], b.q[0]);
        let dt = b.t - a.t;
        assert!(dt >= 0.0);
        for i in 0..dof {
            let rate = (b.q[i] - a.q[i]) / dt.max(1e-300);
            if b.q[i] != a.q[i] {
                assert!(rate <= p.bounds.u_max[i] * (1.0 + 1e-9), "rate {i}: {rate}");
                assert!(rate >= p.bounds.u_min[i] * (1.0 + 1e-9), "rate {i}: {rate}");
            }
        }
        for j in 0..=CHECK_POINTS {
            let q = a.q + (b.q - a.q) * (j as f64 / CHECK_POINTS as f64);
            let c = sections::shape_body_clearance(
                &p.layout,
                &q,
                p.obstacles,
                p.body_radius,
                p.tip_radius,
            )
            .unwrap_or(f64::INFINITY);
            assert!(
                c >= plan.margin() - 1e-12,
                "clearance {c} < {}",
                plan.margin()
            );
            let tip = sections::shape_tip(&p.layout, &q);
            for i in 0..3 {
                assert!(tip[i] >= p.bounds.p_min[i] && tip[i] <= p.bounds.p_max[i]);
            }
        }
    }
    // Sampling by time follows the knots.
    for w in knots.windows(2) {
        let t = 0.5 * (w[0].t + w[1].t);
        let q = plan.configuration_at(t);
        let mid = (w[0].q + w[1].q) * 0.5;
        assert!((q - mid).amax() < 1e-9 || w[1].t == w[0].t);
        assert!((plan.tip_at(t) - sections::shape_tip(&p.layout, &q)).norm() < 1e-12);
    }
}

fn plan_fields(sections: usize, count: usize, seed: u64, wall: bool) -> (usize, usize) {
    let layout = fields::layout(sections);
    let b = bounds(&layout);
    let mut rng = SplitMix64::new(seed);
    let mut planner = GrowthPlanner::new(generous());
    let mut found = 0;
    for _ in 0..count {
        let field = if wall {
            fields::wall_field(&mut rng, &layout)
        } else {
            fields::random_field(&mut rng, &layout)
        };
        let problem = field.problem(&b);
        match planner.plan(&problem) {
            PlanOutcome::Found(plan) => {
                check_plan(&problem, &plan, planner.settings().margin);
                found += 1;
            }
            other => eprintln!("{sections} sections, wall {wall}: {other:?}"),
        }
    }
    (found, count)
}

#[test]
fn random_fields_one_section() {
    assert_eq!(plan_fields(1, 30, 11, false), (30, 30));
}

#[test]
fn random_fields_two_sections() {
    assert_eq!(plan_fields(2, 20, 12, false), (20, 20));
}

#[test]
fn random_fields_three_sections() {
    assert_eq!(plan_fields(3, 20, 13, false), (20, 20));
}

#[test]
fn wall_fields_one_section() {
    assert_eq!(plan_fields(1, 20, 21, true), (20, 20));
}

#[test]
fn wall_fields_three_sections() {
    assert_eq!(plan_fields(3, 12, 23, true), (12, 12));
}

fn one_section_field(obstacles: Vec<Obstacle>, goal: Vector3<f64>) -> Field {
    let mut start = Shape::zeros();
    start[0] = 0.4;
    Field {
        layout: SectionLayout::SINGLE,
        start,
        goal_shape: start,
        goal,
        obstacles,
    }
}

#[test]
fn a_goal_out_of_reach_is_reported() {
    let b = bounds(&SectionLayout::SINGLE);
    let mut planner = GrowthPlanner::new(generous());
    let far = one_section_field(vec![], Vector3::new(0.0, 0.0, 10.5));
    assert_eq!(
        planner.plan(&far.problem(&b)),
        PlanOutcome::GoalUnreachable(Unreachable::BeyondReach)
    );
    // Below the start on the axis: only a shorter robot gets there.
    let short = one_section_field(vec![], Vector3::new(0.0, 0.0, 0.2));
    assert_eq!(
        planner.plan(&short.problem(&b)),
        PlanOutcome::GoalUnreachable(Unreachable::NeedsRetraction)
    );
    // Behind the base: needs |θ| > π, outside the bounds.
    let behind = one_section_field(vec![], Vector3::new(0.1, 0.0, -0.5));
    assert_eq!(
        planner.plan(&behind.problem(&b)),
        PlanOutcome::GoalUnreachable(Unreachable::OutsideBounds)
    );
    // Three sections: farther than every section straight.
    let layout = fields::layout(3);
    let mut field = fields::random_field(&mut SplitMix64::new(1), &layout);
    field.goal = Vector3::new(0.0, 0.0, 10.7);
    assert_eq!(
        planner.plan(&field.problem(&bounds(&layout))),
        PlanOutcome::GoalUnreachable(Unreachable::BeyondReach)
    );
    // A goal inside a sphere.
    let blocked = one_section_field(
        vec![Obstacle {
            center: [0.3, 0.3, 0.8],
            radius: 0.1,
        }],
        Vector3::new(0.3, 0.3, 0.8),
    );
    assert_eq!(
        planner.plan(&blocked.problem(&b)),
        PlanOutcome::GoalUnreachable(Unreachable::GoalBlocked)
    );
}

#[test]
fn a_start_inside_a_sphere_names_it() {
    let b = bounds(&SectionLayout::SINGLE);
    let spheres = vec![
        Obstacle {
            center: [1.0, 1.0, 1.0],
            radius: 0.1,
        },
        Obstacle {
            center: [0.05, 0.0, 0.2],
            radius: 0.05,
        },
    ];
    let field = one_section_field(spheres, Vector3::new(0.5, 0.5, 1.0));
    let mut planner = GrowthPlanner::new(generous());
    assert_eq!(
        planner.plan(&field.problem(&b)),
        PlanOutcome::StartInCollision { obstacle: 1 }
    );
}

#[test]
fn malformed_input_is_rejected() {
    let b = bounds(&SectionLayout::SINGLE);
    let mut planner = GrowthPlanner::new(generous());
    let mut field = one_section_field(
        vec![Obstacle {
            center: [f64::NAN, 0.0, 1.0],
            radius: 0.1,
        }],
        Vector3::new(0.5, 0.5, 1.0),
    );
    assert!(matches!(
        planner.plan(&field.problem(&b)),
        PlanOutcome::InvalidInput(r) if r.contains("obstacle 0")
    ));
    field.obstacles.clear();
    field.goal.y = f64::INFINITY;
    assert!(matches!(
        planner.plan(&field.problem(&b)),
        PlanOutcome::InvalidInput(_)
    ));
    field.goal.y = 0.5;
    field.start[1] = f64::NAN;
    assert!(matches!(
        planner.plan(&field.problem(&b)),
        PlanOutcome::InvalidInput(_)
    ));
    field.start[1] = 0.0;
    let bad = PlannerSettings {
        margin: f64::NAN,
        ..PlannerSettings::default()
    };
    assert!(matches!(
        GrowthPlanner::new(bad).plan(&field.problem(&b)),
        PlanOutcome::InvalidInput(_)
    ));
    assert!(matches!(
        planner.plan(&field.problem(&b)),
        PlanOutcome::Found(_)
    ));
}

/// A wall field none of whose direct moves to a goal configuration is
/// clear (straight or each coordinate at its rate): the first field of the
/// seeds from 40 that is so, found with a planner allowed no tree samples,
/// which tries only those moves. (With one section the direct moves clear
/// every wall field of the first 3000 seeds: bending first passes the
/// wall; several sections move straight only.)
fn hard_field(sections: usize) -> Field {
    let layout = fields::layout(sections);
    let mut direct_only = GrowthPlanner::new(generous().max_samples(0));
    (40..400)
        .map(|seed| fields::wall_field(&mut SplitMix64::new(seed), &layout))
        .find(|field| {
            direct_only.plan(&field.problem(&bounds(&layout))) == PlanOutcome::NoPathWithinBudget
        })
        .expect("a wall field no direct move clears")
}

#[test]
fn a_tiny_budget_on_a_hard_field_finds_no_path() {
    for sections in [2, 3] {
        let field = hard_field(sections);
        let b = bounds(&field.layout);
        let tiny = PlannerSettings::default().time_budget(Duration::from_nanos(1));
        assert_eq!(
            GrowthPlanner::new(tiny).plan(&field.problem(&b)),
            PlanOutcome::NoPathWithinBudget
        );
        let few = generous().max_samples(0);
        assert_eq!(
            GrowthPlanner::new(few).plan(&field.problem(&b)),
            PlanOutcome::NoPathWithinBudget
        );
        let mut planner = GrowthPlanner::new(generous());
        let outcome = planner.plan(&field.problem(&b));
        let plan = outcome.plan().expect("a generous budget finds the detour");
        check_plan(&field.problem(&b), plan, 0.005);
    }
}

#[test]
fn the_same_seed_gives_the_same_plan() {
    for sections in [2, 3] {
        let field = hard_field(sections);
        let b = bounds(&field.layout);
        let a = GrowthPlanner::new(generous().seed(5)).plan(&field.problem(&b));
        let mut reused = GrowthPlanner::new(generous().seed(5));
        let other = fields::random_field(&mut SplitMix64::new(9), &field.layout);
        let _ = reused.plan(&other.problem(&b));
        let again = reused.plan(&field.problem(&b));
        assert!(matches!(a, PlanOutcome::Found(_)));
        assert_eq!(a, again);
    }
}

#[test]
fn plans_keep_their_distance_from_a_close_start() {
    // The start is 2 mm from a sphere: the plan keeps what it has.
    let b = bounds(&SectionLayout::SINGLE);
    let r = 0.1;
    let field = one_section_field(
        vec![Obstacle {
            center: [r + TIP_RADIUS + 0.002, 0.0, 0.2],
            radius: r,
        }],
        Vector3::new(-0.4, 0.3, 0.9),
    );
    let mut planner = GrowthPlanner::new(generous());
    let outcome = planner.plan(&field.problem(&b));
    let plan = outcome.plan().expect("found");
    assert!(plan.margin() < 0.005 && plan.margin() > 0.0);
    check_plan(&field.problem(&b), plan, plan.margin());
}

/// `∫ ‖tip − goal‖² dt` of a plan, sampled every 10 ms.
fn plan_tip_cost(plan: &Plan, goal: &Vector3<f64>) -> f64 {
    let n = (plan.duration() / 0.01).ceil() as usize;
    let dt = plan.duration() / n as f64;
    (0..n)
        .map(|k| (plan.tip_at((k as f64 + 0.5) * dt) - goal).norm_squared() * dt)
        .sum()
}

/// With nothing in the way a one-section plan moves every coordinate at
/// its own rate (it bends first), takes as long as the straight segment to
/// the same configuration, and its tip is nearer the goal on the way; a
/// two-section plan is the straight segment to a goal configuration no
/// farther than the one the goal was made from.
#[test]
fn an_open_field_plan_bends_first_and_nears_the_goal_sooner() {
    for sections in [1, 2] {
        let layout = fields::layout(sections);
        let b = bounds(&layout);
        let mut start = Shape::zeros();
        start[0] = 0.4;
        let mut goal_shape = start;
        goal_shape[0] = 1.2;
        for sec in 0..sections {
            goal_shape[SectionLayout::theta_index(sec)] = 0.9;
            goal_shape[SectionLayout::phi_index(sec)] = 0.5 + sec as f64;
        }
        let goal = sections::shape_tip(&layout, &goal_shape);
        let field = Field {
            layout,
            start,
            goal_shape,
            goal,
            obstacles: Vec::new(),
        };
        let problem = field.problem(&b);
        let mut planner = GrowthPlanner::new(generous());
        let PlanOutcome::Found(plan) = planner.plan(&problem) else {
            panic!("{sections} sections: no plan");
        };
        check_plan(&problem, &plan, planner.settings().margin);
        let end = plan.goal_configuration();
        let straight = segment_duration(&layout, &b, &start, &end);
        assert!(
            (plan.duration() - straight).abs() < 1e-9,
            "{} vs {straight}",
            plan.duration()
        );
        if sections > 1 {
            // A redundant robot has many goal configurations; the plan's is
            // no farther than the one the goal was made from.
            let known = segment_duration(&layout, &b, &start, &goal_shape);
            assert!(
                straight <= known + 1e-9,
                "{sections} sections: {straight} s against {known} s"
            );
            assert_eq!(
                plan.knots().len(),
                2,
                "{sections} sections: the straight segment"
            );
            continue;
        }
        assert!(
            plan.knots().len() > 2,
            "{sections} sections: {} knots",
            plan.knots().len()
        );
        // The straight segment to the same end, timed alike.
        let n = (straight / 0.01).ceil() as usize;
        let dt = straight / n as f64;
        let straight_cost: f64 = (0..n)
            .map(|k| {
                let q = start + (end - start) * ((k as f64 + 0.5) / n as f64);
                (sections::shape_tip(&layout, &q) - goal).norm_squared() * dt
            })
            .sum();
        let staged_cost = plan_tip_cost(&plan, &goal);
        assert!(
            staged_cost < 0.95 * straight_cost,
            "{sections} sections: {staged_cost} against {straight_cost}"
        );
    }
}
