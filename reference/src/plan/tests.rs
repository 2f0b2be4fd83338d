use super::*;
use sprout_common::Bounds;
use sprout_common::rng::SplitMix64;
use sprout_common::scenario::AvoidMode;
use sprout_common::scenario::planner::{Lookahead, PlannerEnabled};
use sprout_planner::fields::{self, Field, TIP_RADIUS};

fn world_of(field: &Field) -> PlanWorld {
    PlanWorld {
        layout: field.layout,
        bounds: Bounds::default().for_layout(&field.layout),
        obstacles: field.obstacles.clone(),
        body_radius: TIP_RADIUS,
        tip_radius: TIP_RADIUS,
        goal: field.goal,
    }
}

/// A one-section wall field and a follower that has planned at t = 0,
/// its reference at the robot's progress (no lookahead).
fn planned() -> (Field, PlanFollower) {
    planned_with(Lookahead::Seconds(0.0))
}

fn planned_with(lookahead: Lookahead) -> (Field, PlanFollower) {
    let field = fields::wall_field(&mut SplitMix64::new(3), &SectionLayout::SINGLE);
    let config = PlannerConfig {
        time_budget_ms: 2000.0,
        lookahead,
        ..PlannerConfig::default()
    };
    let mut f = PlanFollower::new(world_of(&field), &config);
    assert_eq!(f.update(0.0, &field.start), FollowEvent::Planned);
    (field, f)
}

fn window(f: &PlanFollower, t: f64) -> [ReferencePoint; 10] {
    let mut w = [ReferencePoint::default(); 10];
    f.window_into(t, 0.1, &mut w);
    w
}

#[test]
fn the_planner_follows_the_scenario_switch() {
    let mut s = Scenario::load("obstacle-avoidance").unwrap();
    assert!(
        PlanFollower::from_scenario(&s).is_none(),
        "auto: the report's tip-only scenario has no planner"
    );
    s.avoid = AvoidMode::Body;
    assert!(
        PlanFollower::from_scenario(&s).is_some(),
        "auto with obstacles"
    );
    s.planner.enabled = PlannerEnabled::Off;
    assert!(PlanFollower::from_scenario(&s).is_none());
    s.planner.enabled = PlannerEnabled::Auto;
    s.obstacles.clear();
    assert!(
        PlanFollower::from_scenario(&s).is_none(),
        "auto without obstacles"
    );
    s.planner.enabled = PlannerEnabled::On;
    assert!(PlanFollower::from_scenario(&s).is_some());
    let helix = Scenario::load("tracking").unwrap();
    assert!(PlanFollower::from_scenario(&helix).is_none(), "not a goal");
}

#[test]
fn a_robot_on_the_plan_sees_the_plan_ahead_and_keeps_it() {
    for (lookahead, lead) in [
        (Lookahead::Seconds(0.0), 0.0),
        (Lookahead::Seconds(1.5), 1.5),
        (Lookahead::Auto, Lookahead::ONE_SECTION),
    ] {
        on_the_plan(lookahead, lead);
    }
}

/// A robot exactly on the plan sees the plan `lead` (s) ahead of it, then
/// the goal, and keeps the plan.
fn on_the_plan(lookahead: Lookahead, lead: f64) {
    let (field, mut f) = planned_with(lookahead);
    let plan = f.plan().unwrap().clone();
    assert!(plan.duration() > lead + 1.0, "the window meets the plan");
    let mut t = 0.0;
    while t < plan.duration() + 2.0 {
        let q = plan.configuration_at(t);
        assert_eq!(f.update(t, &q), FollowEvent::Kept, "t = {t}");
        let w = window(&f, t);
        for (k, point) in w.iter().enumerate() {
            let ahead = t + lead + (k + 1) as f64 * 0.1;
            let want = if ahead < plan.duration() {
                plan.tip_at(ahead)
            } else {
                field.goal
            };
            assert!(
                (point.p - want).norm() < 1e-9,
                "lead {lead}, t = {t}, stage {k}"
            );
            assert_eq!(point.q, kinematics::inverse(&point.p));
        }
        t += 0.1;
    }
}

#[test]
fn a_lagging_robot_is_waited_for() {
    let (_, mut f) = planned();
    let plan = f.plan().unwrap().clone();
    let mut t = 0.0;
    while t < plan.duration() {
        let q = plan.configuration_at(0.5 * t);
        assert_eq!(f.update(t, &q), FollowEvent::Kept, "t = {t}");
        let first = window(&f, t)[0].p;
        let want = plan.tip_at(0.5 * t + 0.1);
        assert!(
            (first - want).norm() < 0.02,
            "t = {t}: {}",
            (first - want).norm()
        );
        t += 0.1;
    }
}

#[test]
fn a_robot_off_the_plan_or_new_obstacles_make_a_new_plan() {
    let (field, mut f) = planned();
    let mut q = field.start;
    q[1] = 1.0;
    // Farther from the plan's start than the re-plan distance.
    let layout = SectionLayout::SINGLE;
    let off =
        (sections::shape_tip(&layout, &q) - sections::shape_tip(&layout, &field.start)).norm();
    assert!(off > PlannerConfig::default().replan_distance, "{off}");
    assert_eq!(f.update(0.1, &q), FollowEvent::Planned);
    assert_eq!(f.plan().unwrap().knots()[0].q, q);
    let same = field.obstacles.clone();
    f.set_obstacles(&same);
    assert_eq!(f.update(0.2, &q), FollowEvent::Kept);
    f.set_obstacles(&same[1..]);
    assert_eq!(f.update(0.3, &q), FollowEvent::Planned);
}

#[test]
fn without_a_plan_the_goal_is_the_reference_and_retries_wait() {
    let mut field = fields::random_field(&mut SplitMix64::new(4), &SectionLayout::SINGLE);
    field.goal = Vector3::new(0.0, 0.0, 20.0);
    let mut f = PlanFollower::new(world_of(&field), &PlannerConfig::default());
    assert!(matches!(
        f.update(0.0, &field.start),
        FollowEvent::Failed(PlanOutcome::GoalUnreachable(_))
    ));
    assert!(window(&f, 0.0).iter().all(|w| w.p == field.goal));
    assert_eq!(f.update(0.5, &field.start), FollowEvent::Kept);
    assert!(matches!(
        f.update(RETRY_INTERVAL, &field.start),
        FollowEvent::Failed(_)
    ));
}

#[test]
fn display_times_keep_every_knot_and_share_the_rest_by_duration() {
    let t = display_times(&[0.0, 1.0, 4.0], 10);
    assert_eq!(t.len(), 10);
    for knot in [0.0, 1.0, 4.0] {
        assert!(t.contains(&knot), "{t:?}");
    }
    assert!(t.windows(2).all(|w| w[1] > w[0]), "{t:?}");
    // 7 spare points: 1.75 and 5.25 by duration → 2 and 5.
    assert_eq!(t.iter().filter(|&&x| x < 1.0).count(), 3, "{t:?}");
    let many: Vec<f64> = (0..100).map(f64::from).collect();
    let u = display_times(&many, 5);
    assert_eq!(u, [0.0, 24.75, 49.5, 74.25, 99.0]);
    assert_eq!(display_times(&[0.0], 8), [0.0]);
    assert!(display_times(&[], 8).is_empty());
    assert_eq!(display_times(&[0.0, 0.0], 8), [0.0, 0.0]);
}

#[test]
fn display_points_follow_the_plan() {
    let (_field, f) = planned();
    let plan = f.plan().unwrap();
    let pts = display_points(plan, 64);
    assert_eq!(pts.len(), 64);
    let (t_end, tip_end, _) = pts[pts.len() - 1];
    assert_eq!(t_end, plan.duration());
    assert!((tip_end - plan.tip_at(plan.duration())).norm() < 1e-12);
    assert_eq!(pts[0].2, plan.knots()[0].q);
}

#[test]
fn a_robot_that_stops_short_of_the_plans_end_gets_a_new_plan() {
    let (_, mut f) = planned();
    let plan = f.plan().unwrap().clone();
    assert!(plan.duration() > 2.0);
    // It follows for a second, then stands still on the plan.
    let mut t = 0.0;
    while t < 1.0 {
        assert_eq!(f.update(t, &plan.configuration_at(t)), FollowEvent::Kept);
        t += 0.1;
    }
    let here = plan.configuration_at(1.0);
    let stopped = t;
    while t - stopped < STALL_TIME - 0.15 {
        assert_eq!(f.update(t, &here), FollowEvent::Kept, "t = {t}");
        t += 0.1;
    }
    t += 0.3;
    assert_eq!(f.update(t, &here), FollowEvent::Planned);
    assert_eq!(f.plan().unwrap().knots()[0].q, here);
}
