//! Goals at run time: `sprout goal` moves a running robot to a new tip
//! goal; a goal the robot cannot reach, or no running instance, is refused
//! before anything is sent; a 1 kHz stream of goals is rate-limited by the
//! reference, logged once, and the loop runs on.

use std::process::Command;
use std::time::{Duration, Instant};

use sprout_ipc::link::Link;
use sprout_ipc::msg::{Goal, Instance, PlantFlags, PlantState};

use crate::support::{
    CONTROLLER, GOAL, GOAL_SCENARIO, PLANT, REFERENCE, SPROUT, instance, logs, start, tmp,
};

/// Farther out than [`GOAL`], so the robot reaches it by growing on.
const SECOND_GOAL: [f64; 3] = [0.15, 0.3, 0.8];

fn distance(s: &PlantState, g: [f64; 3]) -> f64 {
    s.p.iter()
        .zip(g)
        .map(|(p, g)| (p - g).powi(2))
        .sum::<f64>()
        .sqrt()
}

fn sprout_goal(inst: &str, scenario: &str, p: [&str; 3]) -> std::process::Output {
    Command::new(SPROUT)
        .args(["goal", "--instance", inst, "--scenario", scenario])
        .args(p)
        .output()
        .expect("sprout goal")
}

#[test]
fn sprout_goal_moves_a_running_robot_and_a_goal_flood_is_rate_limited() {
    let dir = tmp("goal-live");
    let inst = instance("goal-live");
    let sc = dir.join("goal.toml");
    std::fs::write(
        &sc,
        GOAL_SCENARIO
            .replace("duration = 30.0", "duration = 16.0")
            .replace("stop_at_goal = true", "stop_at_goal = false"),
    )
    .unwrap();
    let link = Link::open("goaltest", &Instance::new(&inst).unwrap()).unwrap();
    let states = link.subscriber_with_buffer::<PlantState>(256).unwrap();
    let mut plant = start(&PLANT, &inst, &sc, &[]);
    let mut reference = start(&REFERENCE, &inst, &sc, &[]);
    let mut controller = start(&CONTROLLER, &inst, &sc, &[]);
    let wait_until = |what: &str, timeout: Duration, pred: &dyn Fn(&PlantState) -> bool| {
        let deadline = Instant::now() + timeout;
        let mut seen = 0u64;
        while Instant::now() < deadline {
            if let Some(s) = states.wait_next(Duration::from_millis(50)).unwrap() {
                seen += 1;
                assert!(
                    !s.has(PlantFlags::STALE_INPUT),
                    "the loop stalled: {s:?}\n{}",
                    logs(&dir)
                );
                if pred(&s) {
                    return (s, seen);
                }
            }
        }
        panic!("timed out waiting for {what}\n{}", logs(&dir));
    };
    wait_until("the first goal", Duration::from_secs(20), &|s| {
        distance(s, GOAL) < 0.02
    });
    let xyz = SECOND_GOAL.map(|v| v.to_string());
    let out = sprout_goal(&inst, sc.to_str().unwrap(), [&xyz[0], &xyz[1], &xyz[2]]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("goal sent"),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A script gone wild: 1000 goals 1 ms apart, alternating 1 mm around
    // the second goal, the last one exactly on it.
    let goals = link.publisher::<Goal>().unwrap();
    let start_flood = Instant::now();
    for k in 0..1000u64 {
        let mut g = Goal {
            seq: k + 1,
            position: SECOND_GOAL,
            sender_id: 0x5c41,
            ..Goal::ZERO
        };
        if k % 2 == 0 && k < 999 {
            g.position[0] += 0.001;
        }
        goals.publish(&g).unwrap();
        let due = start_flood + Duration::from_millis(k + 1);
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
    }
    let (s, _) = wait_until("the second goal", Duration::from_secs(12), &|s| {
        distance(s, SECOND_GOAL) < 0.01
    });
    eprintln!(
        "second goal reached at t = {:.2} s, tip error {:.4} m",
        s.sim_time,
        distance(&s, SECOND_GOAL)
    );
    for g in [&mut plant, &mut controller] {
        assert!(
            g.wait(Duration::from_secs(20))
                .is_some_and(|st| st.success()),
            "{}",
            logs(&dir)
        );
    }
    assert!(
        reference
            .wait(Duration::from_secs(10))
            .is_some_and(|st| st.success()),
        "{}",
        logs(&dir)
    );
    let log = reference.stderr_text();
    assert_eq!(log.matches("goals arrive faster than").count(), 1, "{log}");
    let end = log
        .lines()
        .find(|l| l.contains("goals at run time:"))
        .unwrap_or_else(|| panic!("no end line\n{log}"));
    let num = |after: &str| -> u64 {
        end.split(after)
            .next()
            .unwrap()
            .rsplit(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let (taken, refused, dropped) = (num(" taken"), num(" refused"), num(" dropped"));
    assert_eq!(refused, 0, "{end}");
    assert_eq!(taken + dropped, 1001, "{end}");
    assert!(
        taken <= 30,
        "the rate limit let {taken} goals through: {end}"
    );
    eprintln!("{end}");
}

#[test]
fn sprout_goal_refuses_bad_goals_and_a_missing_instance() {
    let inst = instance("goal-bad");
    for (p, code, says) in [
        (["NaN", "0", "0.5"], 2, "not finite"),
        (["0", "0", "50"], 2, "longest robot"),
        (["0.2", "0.1", "0.7"], 1, "no reference process"),
    ] {
        let out = sprout_goal(&inst, "obstacle-avoidance", p);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(code), "{p:?}: {err}");
        assert!(
            err.contains(says) && err.contains("nothing sent"),
            "{p:?}: {err}"
        );
    }
}
