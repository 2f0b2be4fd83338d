//! Tests of the wire messages and the iceoryx2 link.
//!
//! Every test uses its own instance name (pid + test name + clock bits), so
//! tests run in parallel with each other and with other users of iceoryx2 on
//! the machine; nothing here deletes iceoryx2 state except through the
//! dead-node API. Multi-process tests re-execute this test binary with
//! `SPROUT_LINK_CHILD_ROLE` set, which turns the `child_role` test into the
//! child; every child is killed and reaped by a guard, every wait is bounded.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::{BufRead, BufReader};
use std::mem::{align_of, offset_of, size_of};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::thread;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use nalgebra::Vector3;
use sprout_common::ReferencePoint;
use sprout_common::scenario::MAX_HORIZON;
use sprout_common::sections::{Shape, shape_from3};
use sprout_ipc::link::{self, Ipc, Link, LinkError, Liveness, NodeFilter, settings};
use sprout_ipc::msg::{
    ControlInput, Instance, Message, PlantFlags, PlantState, PredictedPath, ReferenceWindow, Topic,
    now_ns, wire_version,
};

// ---------------------------------------------------------------------------
// Allocation counter (per thread) for the no-allocation test
// ---------------------------------------------------------------------------

struct CountingAlloc;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

fn count_alloc() {
    let _ = ALLOCS.try_with(|c| c.set(c.get() + 1));
}

fn allocs_on_this_thread() -> u64 {
    ALLOCS.with(|c| c.get())
}

unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count_alloc();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count_alloc();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count_alloc();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

// ---------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------

const CHILD_ROLE_ENV: &str = "SPROUT_LINK_CHILD_ROLE";
const CHILD_INSTANCE_ENV: &str = "SPROUT_LINK_CHILD_INSTANCE";
const CHILD_TAG: &str = "SPROUT-CHILD ";

/// A fresh instance name for one test.
fn instance(test: &str) -> Instance {
    let name = format!(
        "t{}-{}-{:x}",
        std::process::id(),
        test,
        now_ns() & 0xff_ffff
    );
    Instance::new(&name).expect("test instance name")
}

/// A child process running `child_role` with a role; killed and reaped on
/// drop, whatever happens in the test.
struct ChildGuard {
    child: Option<Child>,
    lines: Receiver<String>,
}

impl ChildGuard {
    fn spawn(role: &str, instance: &Instance) -> Self {
        let exe = std::env::current_exe().expect("current_exe");
        let mut child = Command::new(exe)
            .args(["child_role", "--exact", "--nocapture", "--test-threads=1"])
            .env(CHILD_ROLE_ENV, role)
            .env(CHILD_INSTANCE_ENV, instance.as_str())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn child test process");
        let stdout = child.stdout.take().expect("child stdout");
        let (tx, lines) = mpsc::channel();
        thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                // libtest may print "test child_role ... " before our tag.
                let Some(at) = line.find(CHILD_TAG) else {
                    continue;
                };
                if tx.send(line[at + CHILD_TAG.len()..].to_string()).is_err() {
                    break;
                }
            }
        });
        Self {
            child: Some(child),
            lines,
        }
    }

    fn pid(&self) -> i32 {
        self.child.as_ref().map(|c| c.id() as i32).unwrap_or(-1)
    }

    /// The next tagged line starting with `prefix`, within `timeout`.
    fn expect_line(&self, prefix: &str, timeout: Duration) -> String {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) if line.starts_with(prefix) => return line,
                Ok(_) => continue,
                Err(e) => panic!("child did not print {prefix:?} within {timeout:?}: {e}"),
            }
        }
    }

    /// Wait for the child to exit by itself, within `timeout`.
    fn wait_exit(&mut self, timeout: Duration) -> ExitStatus {
        let deadline = Instant::now() + timeout;
        let child = self.child.as_mut().expect("child already reaped");
        loop {
            if let Some(status) = child.try_wait().expect("try_wait") {
                self.child = None;
                return status;
            }
            assert!(
                Instant::now() < deadline,
                "child did not exit within {timeout:?}"
            );
            thread::sleep(Duration::from_millis(10));
        }
    }

    /// SIGKILL and reap.
    fn kill(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        self.kill();
    }
}

fn percentile(sorted: &[u64], q: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

fn summary(name: &str, mut ns: Vec<u64>) -> String {
    ns.sort_unstable();
    format!(
        "{name}: n={} p50={:.1}us p99={:.1}us max={:.1}us",
        ns.len(),
        percentile(&ns, 0.5) as f64 / 1e3,
        percentile(&ns, 0.99) as f64 / 1e3,
        ns.last().copied().unwrap_or(0) as f64 / 1e3
    )
}

fn state(seq: u64, flags: PlantFlags) -> PlantState {
    let q = Vector3::new(0.1 * seq as f64, 0.2, -0.3);
    let p = Vector3::new(1.0, 2.0, seq as f64);
    PlantState::new(
        seq,
        seq as f64 * 0.001,
        1,
        &shape_from3(&q),
        &p,
        &Shape::zeros(),
        flags,
    )
}

const SHORT: Duration = Duration::from_secs(5);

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
    assert_eq!(size_of::<ControlInput>(), 152);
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
    assert_eq!(
        unsafe { <ControlInput as ZeroCopySend>::type_name() },
        "sprout::ControlInput2"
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
fn plant_flags_are_distinct_bits() {
    let all = [
        PlantFlags::SAFE_INPUT,
        PlantFlags::STALE_INPUT,
        PlantFlags::NO_INPUT_YET,
        PlantFlags::INPUT_SATURATED,
        PlantFlags::DISTURBED,
        PlantFlags::FINAL,
        PlantFlags::DEVICE_STALE,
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
        msg.contains("this build speaks wire v2 (sprout::PlantState2, size 216, align 8)"),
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

// ---------------------------------------------------------------------------
// Child processes
// ---------------------------------------------------------------------------

/// Entry point of the child processes; does nothing in a normal test run.
#[test]
fn child_role() {
    let Ok(role) = std::env::var(CHILD_ROLE_ENV) else {
        return;
    };
    let inst = Instance::new(&std::env::var(CHILD_INSTANCE_ENV).unwrap()).unwrap();
    match role.as_str() {
        "controller" => child_controller(&inst),
        "holder" => child_holder(&inst),
        other => panic!("unknown child role {other}"),
    }
}

fn say(line: &str) {
    println!("{CHILD_TAG}{line}");
}

/// Answers every new PlantState with a ControlInput until the FINAL state.
fn child_controller(inst: &Instance) {
    let link = Link::open("controller", inst).unwrap();
    let states = link.subscriber::<PlantState>().unwrap();
    let inputs = link.publisher::<ControlInput>().unwrap();
    say("READY");
    let mut answered = 0u64;
    let mut last_seq = 0;
    let mut seq = 0;
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        assert!(Instant::now() < deadline, "controller child ran too long");
        let s = states
            .wait(Duration::from_secs(10))
            .unwrap()
            .expect("no PlantState within 10 s");
        let received = now_ns();
        if s.seq == last_seq {
            // A re-sent state we already answered: answer again (the plant
            // may have missed it), but do not count it.
        } else {
            assert!(
                s.seq > last_seq,
                "state seq went back: {} < {last_seq}",
                s.seq
            );
            answered += 1;
            last_seq = s.seq;
        }
        seq += 1;
        let mut c = ControlInput::answering(
            seq,
            &s,
            received,
            &shape_from3(&Vector3::new(s.seq as f64, 0.0, 0.0)),
        );
        c.status = 0;
        inputs.publish(&c).unwrap();
        if s.has(PlantFlags::FINAL) {
            break;
        }
    }
    say(&format!("DONE {answered}"));
    // Give the parent time to read the last input before our ports go.
    thread::sleep(Duration::from_millis(100));
}

/// Opens ports, then sleeps until killed.
fn child_holder(inst: &Instance) {
    let link = Link::open("plant", inst).unwrap();
    let states = link.publisher::<PlantState>().unwrap();
    let _inputs = link.subscriber::<ControlInput>().unwrap();
    states.publish(&state(1, PlantFlags::NONE)).unwrap();
    say(&format!("READY {}", std::process::id()));
    thread::sleep(Duration::from_secs(30));
    panic!("holder child was not killed within 30 s");
}

// ---------------------------------------------------------------------------
// (c) Two processes
// ---------------------------------------------------------------------------

#[test]
fn two_processes_exchange_100_messages_with_event_wakeups() {
    const N: u64 = 100;
    let inst = instance("twoproc");
    let mut child = ChildGuard::spawn("controller", &inst);
    child.expect_line("READY", Duration::from_secs(20));

    let link = Link::open("plant", &inst).unwrap();
    let inputs = link.subscriber::<ControlInput>().unwrap();
    let states = link.publisher::<PlantState>().unwrap();

    let mut full_loop = Vec::new();
    let mut to_controller = Vec::new();
    let mut to_plant = Vec::new();
    for k in 1..=N {
        let flags = if k == N {
            PlantFlags::FINAL
        } else {
            PlantFlags::NONE
        };
        let s = state(k, flags);
        let deadline = Instant::now() + Duration::from_secs(10);
        let mut stamp = states.publish(&s).unwrap();
        let answer = loop {
            match inputs.wait(Duration::from_millis(500)).unwrap() {
                Some(c) if c.state_seq == k => break c,
                Some(_) => continue, // an answer to an earlier re-send
                None => {
                    assert!(Instant::now() < deadline, "no answer to state {k} in 10 s");
                    // Only the first exchange can race the connection set-up.
                    stamp = states.publish(&s).unwrap();
                }
            }
        };
        let rx = now_ns();
        assert_eq!(answer.state_stamp_ns, stamp);
        assert_eq!(answer.u[0], k as f64);
        assert!(answer.state_received_ns >= stamp && answer.stamp_ns >= answer.state_received_ns);
        full_loop.push(rx - stamp);
        to_controller.push(answer.state_to_controller_ns());
        to_plant.push(rx - answer.stamp_ns);
    }
    let done = child.expect_line("DONE", Duration::from_secs(10));
    assert_eq!(done, format!("DONE {N}"));
    let status = child.wait_exit(Duration::from_secs(10));
    assert!(status.success(), "controller child failed: {status}");

    println!("{}", summary("state->controller", to_controller));
    println!("{}", summary("controller->plant", to_plant));
    println!("{}", summary("full loop", full_loop));
}

// ---------------------------------------------------------------------------
// (d) Dead-node cleanup
// ---------------------------------------------------------------------------

#[test]
fn dead_node_is_cleaned_and_instance_reopens() {
    let inst = instance("dead");
    let mut child = ChildGuard::spawn("holder", &inst);
    child.expect_line("READY", Duration::from_secs(20));
    let pid = child.pid();
    let node = format!("sprout-plant-{inst}");

    let nodes = link::list_nodes(NodeFilter::Instance(&inst)).unwrap();
    assert!(
        nodes
            .iter()
            .any(|n| n.name.as_deref() == Some(node.as_str())
                && n.pid == Some(pid)
                && n.liveness == Liveness::Alive),
        "child node not listed as alive: {nodes:?}"
    );

    child.kill(); // SIGKILL: no chance to clean up

    // iceoryx2 sees the node as dead (unless another process in this
    // machine already cleaned it up as a side effect of creating a node).
    let deadline = Instant::now() + SHORT;
    loop {
        let nodes = link::list_nodes(NodeFilter::Instance(&inst)).unwrap();
        if nodes.iter().all(|n| n.liveness != Liveness::Alive) {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "node still alive after SIGKILL: {nodes:?}"
        );
        thread::sleep(Duration::from_millis(10));
    }

    let report = link::cleanup_dead_nodes(NodeFilter::Instance(&inst), SHORT).unwrap();
    assert!(report.failed.is_empty(), "{report:?}");
    assert!(report.dead <= 1, "{report:?}");
    let left = link::list_nodes(NodeFilter::Instance(&inst)).unwrap();
    assert!(left.is_empty(), "nodes left after cleanup: {left:?}");

    // The same instance opens and works again, with the full port counts.
    let plant = Link::open("plant", &inst).unwrap();
    let ctrl = Link::open("controller", &inst).unwrap();
    let states_in = ctrl.subscriber::<PlantState>().unwrap();
    let publishers: Vec<_> = (0..settings::MAX_PUBLISHERS)
        .map(|_| plant.publisher::<PlantState>().unwrap())
        .collect();
    let _inputs_in = plant.subscriber::<ControlInput>().unwrap();
    publishers[0].publish(&state(2, PlantFlags::NONE)).unwrap();
    assert_eq!(states_in.wait(SHORT).unwrap().map(|s| s.seq), Some(2));
    println!("cleanup report: {report:?}");
}

#[test]
fn message_topics_match_their_types() {
    assert_eq!(PlantState::TOPIC, Topic::State);
    assert_eq!(ControlInput::TOPIC, Topic::Input);
    assert_eq!(ReferenceWindow::TOPIC, Topic::Reference);
    assert_eq!(PredictedPath::TOPIC, Topic::Plan);
}
