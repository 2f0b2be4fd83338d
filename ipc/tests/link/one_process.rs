//! Publishers and subscribers of one process: round trips, history, wait
//! sets, bounded allocations, version and name refusals.

use std::mem::size_of;
use std::thread;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use nalgebra::Vector3;
use sprout_common::ReferencePoint;
use sprout_common::scenario::MAX_HORIZON;
use sprout_common::sections::shape_from3;
use sprout_ipc::link::{self, Ipc, Link, LinkError, settings};
use sprout_ipc::msg::{
    ControlInput, Instance, PlantFlags, PlantState, ReferenceWindow, Topic, now_ns, wire_version,
};

use crate::{SHORT, allocs_on_this_thread, instance, state};

// ---------------------------------------------------------------------------
// (b) One process
// ---------------------------------------------------------------------------

#[test]
fn round_trip_in_one_process() {
    let inst = instance("rt");
    let plant = Link::open("plant", &inst).unwrap();
    let ctrl = Link::open("controller", &inst).unwrap();
    assert_eq!(plant.node_name(), format!("sprout-plant-{inst}"));

    let states = ctrl.subscriber::<PlantState>().unwrap();
    let publisher = plant.publisher::<PlantState>().unwrap();

    // Nothing yet: wait times out after (about) the timeout.
    let t = Instant::now();
    assert_eq!(states.wait(Duration::from_millis(30)).unwrap(), None);
    let waited = t.elapsed();
    assert!(waited >= Duration::from_millis(30), "{waited:?}");
    assert!(waited < Duration::from_millis(500), "{waited:?}");

    // latest() drains and returns the newest; the stamp is set on publish.
    let before = now_ns();
    for seq in 1..=3 {
        publisher.publish(&state(seq, PlantFlags::NONE)).unwrap();
    }
    let got = states.latest().unwrap().expect("a state");
    assert_eq!(got.seq, 3);
    assert_eq!(got.q, state(3, PlantFlags::NONE).q);
    assert!(got.stamp_ns >= before && got.stamp_ns <= now_ns());
    assert_eq!(states.latest().unwrap(), None);

    // next() is FIFO.
    publisher.publish(&state(4, PlantFlags::NONE)).unwrap();
    publisher.publish(&state(5, PlantFlags::NONE)).unwrap();
    assert_eq!(states.next().unwrap().map(|s| s.seq), Some(4));
    assert_eq!(states.wait_next(SHORT).unwrap().map(|s| s.seq), Some(5));

    // A queued message is returned at once; stale wake-ups are harmless.
    publisher.publish(&state(6, PlantFlags::NONE)).unwrap();
    let t = Instant::now();
    assert_eq!(states.wait(SHORT).unwrap().map(|s| s.seq), Some(6));
    assert!(t.elapsed() < Duration::from_millis(100));
    assert_eq!(states.wait(Duration::from_millis(10)).unwrap(), None);

    // A message published while waiting wakes the waiter (other thread).
    let inst2 = inst.clone();
    let sender = thread::spawn(move || {
        let link = Link::open("plant2", &inst2).unwrap();
        let p = link.publisher::<PlantState>().unwrap();
        thread::sleep(Duration::from_millis(50));
        p.publish(&state(7, PlantFlags::NONE)).unwrap();
        thread::sleep(Duration::from_millis(200)); // keep the port until read
    });
    let t = Instant::now();
    let got = states.wait(SHORT).unwrap();
    assert_eq!(got.map(|s| s.seq), Some(7));
    assert!(t.elapsed() < Duration::from_secs(2), "{:?}", t.elapsed());
    sender.join().unwrap();
}

#[test]
fn reference_and_input_round_trip() {
    let inst = instance("refin");
    let link = Link::open("reference", &inst).unwrap();
    let windows_in = link.subscriber::<ReferenceWindow>().unwrap();
    let inputs_in = link.subscriber::<ControlInput>().unwrap();
    let windows = link.publisher::<ReferenceWindow>().unwrap();
    let inputs = link.publisher::<ControlInput>().unwrap();

    let pts: Vec<_> = (0..MAX_HORIZON)
        .map(|k| ReferencePoint {
            p: Vector3::new(0.0, 0.0, k as f64 * 0.02),
            q: Vector3::new(k as f64 * 0.02, 0.0, 0.0),
        })
        .collect();
    let w = ReferenceWindow::from_points(1, 2.0, 0.1, &pts).unwrap();
    windows.publish(&w).unwrap();
    let got = windows_in.wait(SHORT).unwrap().expect("window");
    assert_eq!(got.len(), MAX_HORIZON);
    assert_eq!(got.points().collect::<Vec<_>>(), pts);
    assert_eq!(got.samples, w.samples);

    let mut c = ControlInput::answering(
        1,
        &state(1, PlantFlags::NONE),
        now_ns(),
        &shape_from3(&Vector3::new(0.1, 0.0, 0.0)),
    );
    c.status = 3;
    c.sqp_iterations = 2;
    c.qp_iterations = 17;
    c.solve_time_us = 512.5;
    inputs.publish(&c).unwrap();
    let got = inputs_in.wait(SHORT).unwrap().expect("input");
    assert_eq!(
        (got.status, got.sqp_iterations, got.qp_iterations),
        (3, 2, 17)
    );
    assert_eq!(got.solve_time_us, 512.5);
    assert_eq!(got.u[..3], [0.1, 0.0, 0.0]);
}

/// Listeners of `topic`'s event service: each is one datagram per publish.
fn listeners(link: &Link, topic: Topic) -> usize {
    let name = topic.event_service_name(link.instance());
    link.node()
        .service_builder(&name.as_str().try_into().unwrap())
        .event()
        .max_notifiers(settings::EVENT_MAX_NOTIFIERS)
        .max_listeners(settings::EVENT_MAX_LISTENERS)
        .max_nodes(settings::EVENT_MAX_NODES)
        .open()
        .unwrap()
        .dynamic_config()
        .number_of_listeners()
}

#[test]
fn a_tap_reads_every_message_in_order_and_adds_no_listener() {
    let inst = instance("tap");
    let plant = Link::open("plant", &inst).unwrap();
    let rec = Link::open("record", &inst).unwrap();
    let publisher = plant.publisher::<PlantState>().unwrap();
    let waiting = rec.subscriber::<PlantState>().unwrap();
    assert_eq!(listeners(&rec, Topic::State), 1);
    let tap = rec
        .tap::<PlantState>(settings::SUBSCRIBER_MAX_BUFFER_SIZE)
        .unwrap();
    assert_eq!(listeners(&rec, Topic::State), 1, "a tap opens no listener");
    for seq in 1..=5 {
        publisher.publish(&state(seq, PlantFlags::NONE)).unwrap();
    }
    let got: Vec<u64> = std::iter::from_fn(|| tap.next().unwrap().map(|s| s.seq)).collect();
    assert_eq!(got, [1, 2, 3, 4, 5]);
    assert_eq!(tap.next().unwrap(), None);
    publisher.publish(&state(6, PlantFlags::NONE)).unwrap();
    publisher.publish(&state(7, PlantFlags::NONE)).unwrap();
    assert_eq!(tap.latest().unwrap().map(|s| s.seq), Some(7));
    // The waiting subscriber is woken as before.
    assert_eq!(waiting.wait(SHORT).unwrap().map(|s| s.seq), Some(7));
}

#[test]
fn late_subscriber_gets_the_newest_message_from_history() {
    let inst = instance("late");
    let link = Link::open("plant", &inst).unwrap();
    let publisher = link.publisher::<PlantState>().unwrap();
    publisher.publish(&state(1, PlantFlags::NONE)).unwrap();
    publisher.publish(&state(2, PlantFlags::NONE)).unwrap();
    let late = link.subscriber::<PlantState>().unwrap();
    publisher.update_connections().unwrap();
    assert_eq!(late.wait(SHORT).unwrap().map(|s| s.seq), Some(2));
}

#[test]
fn waitset_wakes_on_any_attached_subscriber() {
    let inst = instance("ws");
    let link = Link::open("controller", &inst).unwrap();
    let states = link.subscriber::<PlantState>().unwrap();
    let windows = link.subscriber::<ReferenceWindow>().unwrap();
    let pub_windows = link.publisher::<ReferenceWindow>().unwrap();

    let waitset = WaitSetBuilder::new().create::<Ipc>().unwrap();
    let g_states = waitset.attach_notification(&states).unwrap();
    let g_windows = waitset.attach_notification(&windows).unwrap();

    pub_windows.publish(&ReferenceWindow::EMPTY).unwrap();
    let mut woke_states = false;
    let mut woke_windows = false;
    waitset
        .wait_and_process_once_with_timeout(
            |id| {
                woke_states |= id.has_event_from(&g_states);
                woke_windows |= id.has_event_from(&g_windows);
                CallbackProgression::Continue
            },
            SHORT,
        )
        .unwrap();
    assert!(woke_windows && !woke_states);
    assert!(windows.clear_wakeups().unwrap() >= 1);
    assert_eq!(windows.latest().unwrap().map(|w| w.seq), Some(0));
    assert_eq!(windows.clear_wakeups().unwrap(), 0);
}

/// `latest` and `wait` allocate nothing; `publish` allocates exactly what
/// iceoryx2 0.10 allocates itself per loaned sample (one 48-byte `Arc` in
/// `ChunkMutSharedState::new`, unavoidable through its public API) and
/// nothing more. Counted per thread with a counting global allocator.
#[test]
fn publish_latest_and_wait_allocations_are_bounded() {
    let inst = instance("alloc");
    let link = Link::open("plant", &inst).unwrap();
    let states = link.subscriber::<PlantState>().unwrap();
    let publisher = link.publisher::<PlantState>().unwrap();
    let windows = link.subscriber::<ReferenceWindow>().unwrap();
    let pub_windows = link.publisher::<ReferenceWindow>().unwrap();
    let w = ReferenceWindow::EMPTY;

    let cycle = |seq: u64| -> (u64, u64) {
        let a = allocs_on_this_thread();
        publisher.publish(&state(seq, PlantFlags::NONE)).unwrap();
        pub_windows.publish(&w).unwrap();
        let b = allocs_on_this_thread();
        assert!(states.wait(SHORT).unwrap().is_some());
        assert!(states.latest().unwrap().is_none());
        assert!(windows.wait(SHORT).unwrap().is_some());
        // The blocking path: a stale wake-up, then a timed wait on the listener.
        assert!(states.wait(Duration::from_micros(200)).unwrap().is_none());
        let c = allocs_on_this_thread();
        (b - a, c - b)
    };
    for seq in 1..=20 {
        cycle(seq); // warm-up: connections, lazy statics
    }
    let (mut publish_allocs, mut receive_allocs) = (0, 0);
    const CYCLES: u64 = 500;
    for seq in 21..21 + CYCLES {
        let (p, r) = cycle(seq);
        publish_allocs += p;
        receive_allocs += r;
    }
    assert_eq!(
        receive_allocs, 0,
        "latest/wait allocated {receive_allocs} times in {CYCLES} cycles"
    );
    assert!(
        publish_allocs <= 2 * CYCLES,
        "publish allocated {publish_allocs} times for {} messages",
        2 * CYCLES
    );
    println!(
        "allocations: publish {:.2} per message (iceoryx2-internal), latest/wait 0",
        publish_allocs as f64 / (2 * CYCLES) as f64
    );
}

/// A wire-v1 peer: the one-section `PlantState` of earlier builds (the
/// layout of `sprout::PlantState`, 120 bytes).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("sprout::PlantState")]
struct PlantStateV1 {
    seq: u64,
    stamp_ns: u64,
    sim_time: f64,
    q: [f64; 3],
    p: [f64; 3],
    u_applied: [f64; 3],
    input_seq: u64,
    input_received_ns: u64,
    flags: u32,
    _reserved: u32,
}

fn open_v1_state_service(node: &Node<Ipc>, inst: &Instance) {
    let name = Topic::State.service_name(inst);
    let service = node
        .service_builder(&name.as_str().try_into().unwrap())
        .publish_subscribe::<PlantStateV1>()
        .history_size(settings::HISTORY_SIZE)
        .subscriber_max_buffer_size(settings::SUBSCRIBER_MAX_BUFFER_SIZE)
        .max_publishers(settings::MAX_PUBLISHERS)
        .max_subscribers(settings::MAX_SUBSCRIBERS)
        .max_nodes(settings::MAX_NODES)
        .open_or_create()
        .unwrap();
    std::mem::forget(service); // kept for the rest of the test process
}

#[test]
fn a_v1_peer_is_refused_naming_both_versions() {
    assert_eq!(size_of::<PlantStateV1>(), 120);
    let inst = instance("mismatch");
    let node = NodeBuilder::new().create::<Ipc>().unwrap();
    open_v1_state_service(&node, &inst);
    let name = Topic::State.service_name(&inst);

    let link = Link::open("controller", &inst).unwrap();
    let err = link.subscriber::<PlantState>().unwrap_err();
    assert!(matches!(err, LinkError::LayoutMismatch { .. }), "{err:?}");
    let msg = err.to_string();
    assert!(
        msg.contains(&format!("message layout mismatch on {name}")),
        "{msg}"
    );
    assert!(
        msg.contains("this build speaks wire v3 (sprout::PlantState2, size 216, align 8)"),
        "{msg}"
    );
    assert!(
        msg.contains(
            "the existing service holds sprout::PlantState (size 120, align 8) of wire v1"
        ),
        "{msg}"
    );
    // The other way round: a v1 peer opening a v2 service fails in
    // iceoryx2 as well (same check, other side).
    let inst2 = instance("mismatch-v1-late");
    let _v2 = link::Link::open("plant", &inst2).unwrap();
    let _pubs = _v2.publisher::<PlantState>().unwrap();
    let name2 = Topic::State.service_name(&inst2);
    let late = node
        .service_builder(&name2.as_str().try_into().unwrap())
        .publish_subscribe::<PlantStateV1>()
        .history_size(settings::HISTORY_SIZE)
        .subscriber_max_buffer_size(settings::SUBSCRIBER_MAX_BUFFER_SIZE)
        .max_publishers(settings::MAX_PUBLISHERS)
        .max_subscribers(settings::MAX_SUBSCRIBERS)
        .max_nodes(settings::MAX_NODES)
        .open_or_create();
    assert!(late.is_err(), "a v1 peer must not open a v2 service");
    assert_eq!(wire_version("sprout::ControlInput"), Some(1));
    assert_eq!(wire_version("sprout::ControlInput2"), Some(2));
    assert_eq!(wire_version("sprout::ControlInput3"), Some(3));
    assert_eq!(wire_version("other::Thing"), None);
}

#[test]
fn bad_names_are_rejected_clearly() {
    let err = Instance::new("my/robot").unwrap_err().to_string();
    assert!(err.contains("\"my/robot\"") && err.contains("'/'"), "{err}");
    let inst = instance("names");
    let err = Link::open("plant-1", &inst).unwrap_err().to_string();
    assert!(err.contains("role") && err.contains("'-'"), "{err}");
}
