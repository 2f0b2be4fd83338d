//! Child processes: this test binary re-executed as a controller or a
//! port holder, two processes exchanging messages, dead-node cleanup.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::thread;
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use sprout_common::sections::shape_from3;
use sprout_ipc::link::{self, Link, Liveness, NodeFilter, settings};
use sprout_ipc::msg::{ControlInput, Instance, PlantFlags, PlantState, now_ns};

use crate::{CHILD_INSTANCE_ENV, CHILD_ROLE_ENV, CHILD_TAG, SHORT, instance, state, summary};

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
            .args([
                "processes::child_role",
                "--exact",
                "--nocapture",
                "--test-threads=1",
            ])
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
