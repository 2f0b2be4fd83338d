//! The Python plant of `examples/python/plant.py` (iceoryx2 Python package,
//! ctypes mirrors of the messages) in place of `sprout-plant`, with the real
//! `sprout-reference` and `sprout-controller` on the wall clock.
//!
//! Skipped, with a message, only when `python3` or its `iceoryx2` package is
//! missing — and never under CI (`CI` set), where `.ci/run` installs it.

mod support;

use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use sprout_ipc::link::Link;
use sprout_ipc::msg::{Instance, PlantFlags, PlantState};
use support::*;

static SERIAL: Mutex<()> = Mutex::new(());

const PLANT_PY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/python/plant.py");

/// Whether the Python side can run; panics under CI if it cannot.
fn python_ready() -> bool {
    let probe = Command::new("python3")
        .args(["-c", "import iceoryx2, ctypes, tomllib"])
        .output();
    let why = match probe {
        Ok(o) if o.status.success() => return true,
        Ok(o) => format!(
            "python3 cannot import iceoryx2 ({}): python3 -m pip install iceoryx2==0.10.0",
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Err(e) => format!("python3 not found ({e})"),
    };
    assert!(
        std::env::var_os("CI").is_none(),
        "under CI the Python bridge test must run: {why}"
    );
    eprintln!("SKIPPED python bridge test: {why}");
    false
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
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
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
    assert_eq!(first.q, [0.4, 0.0, 0.0], "{r}");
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
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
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
    assert_eq!(b.u_applied, [0.0; 3]);
    drop(plant);
}
