//! The Python plant of `examples/python/plant.py` (iceoryx2 Python package,
//! ctypes mirrors of the messages) in place of `sprout-plant`, with the real
//! `sprout-reference` and `sprout-controller` on the wall clock.
//!
//! Without `python3` or its `iceoryx2` package the tests are skipped as
//! `support::require_tool` says (never under `CI=true`).

use std::process::Command;
use std::time::{Duration, Instant};

use sprout_common::sections::{self, SectionLayout, Shape};
use sprout_ipc::link::Link;
use sprout_ipc::msg::{ControlInput, Instance, PlantFlags, PlantState};

use crate::serial;
use crate::support::*;

const PLANT_PY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/python/plant.py");

/// Whether the Python side can run (`support::require_tool`).
fn python_ready() -> bool {
    require_tool(
        "python3 with the iceoryx2 package (python3 -m pip install iceoryx2==0.10.0)",
        || runs("python3", &["-c", "import iceoryx2, ctypes, tomllib"]),
    )
}

fn python_plant(instance: &str, scenario: &std::path::Path) -> Command {
    let mut c = Command::new("python3");
    c.args([
        PLANT_PY,
        "--instance",
        instance,
        "--scenario",
        scenario.to_str().unwrap(),
        "--rate-hz",
        "200",
    ]);
    c
}

#[test]
fn python_plant_reaches_the_goal() {
    if !python_ready() {
        return;
    }
    let _g = serial();
    let dir = tmp("python");
    let scenario = write_goal_scenario(&dir);
    let inst = instance("py");
    let rec = run_scenario(
        &dir,
        &inst,
        &scenario,
        "python-plant",
        &mut python_plant(&inst, &scenario),
        Duration::from_secs(45),
    );
    rec.assert_goal_reached();
    let r = rec.report();
    let first = &rec.states[0];
    assert_eq!(first.q[..3], [0.4, 0.0, 0.0], "{r}");
    assert_eq!(first.sections, 1, "{r}");
    assert!(
        first.has(PlantFlags::NO_INPUT_YET | PlantFlags::SAFE_INPUT),
        "{r}"
    );
    // The Python plant took the controller's inputs and stamped its states.
    let last = rec.last();
    assert!(last.input_seq > 10 && last.input_received_ns > 0, "{r}");
    assert!(
        rec.states
            .windows(2)
            .all(|w| w[1].seq > w[0].seq && w[1].stamp_ns >= w[0].stamp_ns)
    );
}

/// The Python plant honours the plant-role watchdog: the controller dies →
/// STALE_INPUT | SAFE_INPUT and the robot stops.
#[test]
fn python_plant_stops_when_the_controller_dies() {
    if !python_ready() {
        return;
    }
    let _g = serial();
    let dir = tmp("python-wd");
    let scenario = write_goal_scenario(&dir);
    let inst = instance("pywd");
    let link = Link::open("recorder", &Instance::new(&inst).unwrap()).unwrap();
    let sub = link.subscriber_with_buffer::<PlantState>(256).unwrap();
    let args = process_args(&inst, &scenario);
    let plant = Guard::spawn("python-plant", &mut python_plant(&inst, &scenario), &dir);
    let _reference = Guard::spawn("reference", Command::new(&*REFERENCE).args(&args), &dir);
    let mut controller = Guard::spawn("controller", Command::new(&*CONTROLLER).args(&args), &dir);
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut moving = false;
    while Instant::now() < deadline && !moving {
        if let Some(s) = sub.wait(Duration::from_millis(50)).unwrap() {
            moving = s.input_seq > 5 && s.u_applied.iter().any(|v| v.abs() > 1e-3);
        }
    }
    assert!(
        moving,
        "never moved\nplant: {}\ncontroller: {}\nreference: {}",
        plant.stderr_text(),
        controller.stderr_text(),
        _reference.stderr_text()
    );
    let _ = controller.wait(Duration::ZERO); // kills and reaps
    let killed = Instant::now();
    let mut stale = Vec::new();
    let mut newest = None;
    while Instant::now() < killed + Duration::from_secs(3) && stale.len() < 40 {
        if let Some(s) = sub.wait(Duration::from_millis(50)).unwrap() {
            newest = Some(s);
            if s.has(PlantFlags::STALE_INPUT) {
                stale.push(s);
            }
        }
    }
    assert!(
        stale.len() >= 2,
        "no STALE_INPUT states; newest {newest:?}\n{}",
        plant.stderr_text()
    );
    for s in &stale {
        assert!(s.has(PlantFlags::SAFE_INPUT), "{s:?}");
    }
    let (a, b) = (stale[1], *stale.last().unwrap());
    assert_eq!(a.q, b.q, "robot moved after the watchdog fired");
    assert_eq!(b.u_applied, [0.0; 9]);
    drop(plant);
}

/// A two-section robot (`proximal_lengths = [0.5]`) in the Python plant:
/// its states say 2 sections, carry q and u of 5 entries and a tip equal
/// to the Rust kinematics (`docs/model.md` §7); it integrates every
/// section's input; an input for a one-section robot is refused (safe
/// input, no motion).
#[test]
fn python_plant_with_two_sections() {
    if !python_ready() {
        return;
    }
    let _g = serial();
    let dir = tmp("python-two");
    let scenario = dir.join("two.toml");
    std::fs::write(
        &scenario,
        r#"
name = "python-two"
ts = 0.1
duration = 30.0
proximal_lengths = [0.5]
initial = { s = 0.3, theta = [0.2, 0.1], phi = [0.0, 0.5] }
[reference]
kind = "goal"
position = [0.1, 0.1, 0.7]
[controller]
weights = { q = [10.0, 10.0, 10.0, 0.0, 0.0, 0.0], r = [0.1, 0.1, 0.1] }
"#,
    )
    .unwrap();
    let layout = SectionLayout::new(&[0.5]).unwrap();
    let inst = instance("pytwo");
    let link = Link::open("controller", &Instance::new(&inst).unwrap()).unwrap();
    let states = link.subscriber_with_buffer::<PlantState>(256).unwrap();
    let inputs = link.publisher::<ControlInput>().unwrap();
    let plant = Guard::spawn("python-plant", &mut python_plant(&inst, &scenario), &dir);
    let first = {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(s) = states.wait(Duration::from_millis(50)).unwrap() {
                break s;
            }
            assert!(
                Instant::now() < deadline,
                "no state\n{}",
                plant.stderr_text()
            );
        }
    };
    assert_eq!(first.sections, 2, "{first:?}");
    assert_eq!(first.q[..5], [0.3, 0.2, 0.0, 0.1, 0.5], "{first:?}");
    assert_eq!(first.q[5..], [0.0; 4]);
    let tip = |s: &PlantState| sections::shape_tip(&layout, &s.q_shape());
    assert!((tip(&first) - first.p_vector()).norm() < 1e-12, "{first:?}");
    // Drive θ̇_2 for a while, answering states as a controller would.
    let mut u = Shape::zeros();
    u[0] = 0.02;
    u[3] = 0.2;
    let mut seq = 0;
    let mut last = first;
    let start = Instant::now();
    while start.elapsed() < Duration::from_millis(1500) {
        if let Some(s) = states.wait(Duration::from_millis(20)).unwrap() {
            last = s;
            if s.seq % 10 == 0 {
                seq += 1;
                inputs
                    .publish(&ControlInput::answering(
                        seq,
                        &s,
                        sprout_ipc::msg::now_ns(),
                        &u,
                    ))
                    .unwrap();
            }
        }
    }
    assert!(
        last.q[3] > 0.1 + 0.1,
        "θ_2 did not grow: {last:?}\n{}",
        plant.stderr_text()
    );
    assert!(
        last.q[0] > 0.3 && (last.q[1] - 0.2).abs() < 1e-12,
        "{last:?}"
    );
    assert!((tip(&last) - last.p_vector()).norm() < 1e-12, "{last:?}");
    assert!(!last.has(PlantFlags::SAFE_INPUT), "{last:?}");
    // An input for a one-section robot: refused.
    let mut wrong = ControlInput::answering(seq + 1, &last, sprout_ipc::msg::now_ns(), &u);
    wrong.sections = 1;
    inputs.publish(&wrong).unwrap();
    let deadline = Instant::now() + Duration::from_secs(2);
    let refused = loop {
        if let Some(s) = states.wait(Duration::from_millis(20)).unwrap()
            && s.input_seq == seq + 1
            && s.has(PlantFlags::SAFE_INPUT)
        {
            break s;
        }
        assert!(Instant::now() < deadline, "the wrong input was not refused");
    };
    assert_eq!(refused.u_applied, [0.0; 9], "{refused:?}");
    drop(plant);
}

/// The Python plant as a two-section robot with the real reference and
/// controller on the wall clock: `two-section-around` (the goal behind the
/// sphere) is reached through wire v3.
#[test]
fn python_plant_two_sections_reaches_the_goal_around_the_sphere() {
    if !python_ready() {
        return;
    }
    let _g = serial();
    let dir = tmp("python-around");
    let scenario =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/two-section-around.toml");
    let inst = instance("pyaround");
    let rec = run_scenario(
        &dir,
        &inst,
        &scenario,
        "python-plant",
        &mut python_plant(&inst, &scenario),
        Duration::from_secs(60),
    );
    let r = rec.report();
    for (name, st, _) in &rec.exits {
        assert!(
            st.is_some_and(|s| s.success()),
            "{name} did not exit 0\n{r}"
        );
    }
    let last = rec.last();
    assert!(last.has(PlantFlags::FINAL), "no FINAL state\n{r}");
    assert_eq!(last.sections, 2, "{r}");
    let goal = nalgebra::Vector3::new(0.05, 0.0, 1.15);
    let e = (last.p_vector() - goal).norm();
    assert!(e < 0.01, "tip error {e} at t = {}\n{r}", last.sim_time);
    assert!(last.sim_time < 30.0, "took {} s\n{r}", last.sim_time);
}
