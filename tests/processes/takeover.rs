//! Who commands the plant: inputs forged on the instance's input topic
//! while the real controller runs are never applied (the takeover rule,
//! docs/bridge.md "Who commands the robot"), and the plant says so once
//! per episode, not per message.

use std::time::{Duration, Instant};

use sprout_ipc::link::Link;
use sprout_ipc::msg::{ControlInput, Instance, PlantFlags, PlantState};

use super::faults::{long_tracking, wait_for};
use crate::support::{CONTROLLER, PLANT, REFERENCE, instance, start, tmp};

/// The forger's sequence numbers start here (the real controller's stay
/// far below in a few seconds): a state holding one shows a forged input
/// was applied.
const FORGED_SEQ: u64 = 1_000_000;

/// A second publisher on the input topic sends, for every real input,
/// a replay of it with seq − 2 and u rewritten (the real controller's
/// identity) and a forgery under another identity with a newer seq. The
/// plant applies only the real inputs: the input seq it reports never
/// goes backwards nor reaches the forger's, and its log has one line per
/// episode of dropped inputs.
#[test]
fn forged_inputs_are_not_applied_while_the_controller_is_alive() {
    let dir = tmp("takeover");
    let sc = long_tracking(&dir, 60.0);
    let inst = instance("takeover");
    let link = Link::open("forger", &Instance::new(&inst).unwrap()).unwrap();
    let states = link.subscriber_with_buffer::<PlantState>(256).unwrap();
    let real = link.subscriber_with_buffer::<ControlInput>(256).unwrap();
    let forged = link.publisher::<ControlInput>().unwrap();
    let plant = start(&PLANT, &inst, &sc, &[]);
    let _reference = start(&REFERENCE, &inst, &sc, &[]);
    let _controller = start(&CONTROLLER, &inst, &sc, &[]);
    wait_for(
        &states,
        Duration::from_secs(15),
        "inputs applied",
        &dir,
        |s| s.input_seq > 2,
    );
    let (mut sent, mut n, mut seen) = (0u64, 0u64, 0u64);
    let mut last_seq = 0;
    // The forger's own subscriber sees its forgeries too: only the real
    // controller's newest inputs are answered.
    let mut last_real = 0;
    let mut checked = 0;
    let until = Instant::now() + Duration::from_secs(3);
    while Instant::now() < until {
        while let Some(i) = real.next().unwrap() {
            if i.controller_id == 0xbad || i.seq <= last_real {
                continue;
            }
            last_real = i.seq;
            seen += 1;
            let mut replay = i;
            replay.seq = i.seq.saturating_sub(2);
            replay.u = [0.0; 9];
            replay.u[1] = -0.31;
            forged.publish(&replay).unwrap();
            n += 1;
            let mut other = replay;
            other.controller_id = 0xbad;
            other.seq = FORGED_SEQ + n;
            forged.publish(&other).unwrap();
            sent += 2;
        }
        while let Some(s) = states.next().unwrap() {
            assert!(
                s.input_seq < FORGED_SEQ,
                "a forged input was applied: {s:?}"
            );
            assert!(
                s.input_seq >= last_seq,
                "the applied input seq went back from {last_seq}: {s:?}"
            );
            assert!(!s.has(PlantFlags::SAFE_INPUT), "safe input: {s:?}");
            last_seq = s.input_seq;
            checked += 1;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(
        seen >= 20 && sent >= 40,
        "{seen} real inputs, {sent} forged"
    );
    assert!(checked > 1000, "{checked} states checked");
    let log = plant.kill_and_stderr();
    let dropping: Vec<_> = log
        .lines()
        .filter(|l| l.contains("dropping inputs"))
        .collect();
    assert!(!dropping.is_empty(), "no dropped-input line:\n{log}");
    // One line for the one episode (the forgeries never pause for the
    // 1 s that ends it), naming the first forgery's reason.
    assert_eq!(dropping.len(), 1, "{sent} forged inputs:\n{log}");
    assert!(
        dropping[0].contains("is not newer than")
            || dropping[0].contains("of controller 0000000000000bad"),
        "{log}"
    );
    assert!(!log.contains("took over"), "{log}");
}
