//! Goal runs through the three processes, local and split across the
//! gateway pair, and the pair's link lost and restored mid-run.

use std::process::Command;
use std::time::{Duration, Instant};

use sprout_controller::StepStatus;
use sprout_ipc::link::{DOMAIN_ENV, Link};
use sprout_ipc::msg::{ControlInput, Instance, PlantFlags, PlantState, now_ns};

use crate::support::{
    self, CONTROLLER, Guard, PLANT, REFERENCE, instance, logs, tmp, write_goal_scenario,
};
use crate::{
    Net, domain_b, free_port, gateway_a_on, gateway_b, role_args, tip_error, wait_for_log,
};

/// What happened mid-run in the link-loss test.
#[derive(Default)]
struct Loss {
    /// sim_time when gateway B was killed / restarted.
    killed_at: Option<f64>,
    restarted_at: Option<f64>,
    /// The plant went safe (STALE_INPUT + SAFE_INPUT) after the kill.
    went_safe: bool,
    /// A state after the restart with a fresh input (no SAFE_INPUT).
    resumed: bool,
    /// Seq of the plant state at the kill.
    kill_seq: u64,
    /// `state_seq` of every input seen in domain A after the restart.
    answered_after_restart: Vec<u64>,
}

pub(crate) struct Run {
    pub(crate) states: Vec<PlantState>,
    /// Status code of the controller's first input (seq 1), as it reached
    /// the plant's domain.
    first_input_status: Option<u32>,
    loss: Loss,
    pub(crate) exits: Vec<(String, bool, String)>,
    dir_logs: String,
}

impl Run {
    pub(crate) fn report(&self) -> String {
        let mut s = String::new();
        for (n, ok, e) in &self.exits {
            s += &format!("--- {n}: exit ok {ok}\n{e}\n");
        }
        if let Some(l) = self.states.last() {
            s += &format!("last state: {l:?}\n");
        }
        s + &self.dir_logs
    }

    /// The goal was reached (FINAL, within tolerance) and every role exited 0.
    pub(crate) fn assert_goal(&self) {
        let r = self.report();
        for (n, ok, _) in &self.exits {
            assert!(ok, "{n} did not exit 0\n{r}");
        }
        let last = self.states.last().expect("no states");
        assert!(last.has(PlantFlags::FINAL), "no FINAL state\n{r}");
        // The first state is answered with a plan, not u = 0 for want of
        // the reference's first window.
        assert_eq!(
            self.first_input_status,
            Some(StepStatus::Converged.code()),
            "first input\n{r}"
        );
        let e = tip_error(last);
        assert!(e < support::GOAL_TOLERANCE, "tip error {e}\n{r}");
    }

    /// The plant's tick period (ms) at the median and the 99th percentile,
    /// from the stamps of consecutive states, and how many states the
    /// recorder missed (gaps in `seq`): printed, not asserted (a timed
    /// tail is a benchmark's business).
    pub(crate) fn tick_figures(&self) -> (f64, f64, u64) {
        let mut dt: Vec<f64> = self
            .states
            .windows(2)
            .filter(|w| w[1].seq == w[0].seq + 1)
            .map(|w| (w[1].stamp_ns - w[0].stamp_ns) as f64 * 1e-6)
            .collect();
        dt.sort_by(f64::total_cmp);
        let q = |p: f64| dt[((dt.len() - 1) as f64 * p).round() as usize];
        let missed = self
            .states
            .windows(2)
            .map(|w| w[1].seq - w[0].seq - 1)
            .sum();
        (q(0.5), q(0.99), missed)
    }

    /// Tip RMSE (m) against the goal over the states at the controller's
    /// sampling instants k·ts, up to FINAL.
    pub(crate) fn rmse(&self, ts: f64) -> f64 {
        let mut next = 0.0;
        let mut sum = 0.0;
        let mut n = 0usize;
        for s in &self.states {
            if s.sim_time + 1e-9 >= next {
                sum += tip_error(s).powi(2);
                n += 1;
                next = ((s.sim_time / ts + 1e-9).floor() + 1.0) * ts;
            }
        }
        (sum / n as f64).sqrt()
    }
}

/// One realtime goal run: local (all in domain A) or split across the
/// gateway pair; with `kill_at = Some(t)`, gateway B is SIGKILLed once the
/// plant reaches sim time `t` and restarted once the plant is safe.
/// A zenoh client, not a gateway, on gateway A's port: it subscribes to
/// the instance's inputs and, as fast as it can for `argv[3]` seconds,
/// publishes copies of the newest one with `u` rewritten, alternately as
/// a replay (the controller's identity and seq) and under another identity
/// (0xbad) with ever newer seqs from 1,000,000. Scouting off: loopback only.
/// With `argv[4..7]` = CA, certificate, key it connects over mutual TLS.
const ROGUE_PY: &str = r#"
import json, struct, sys, time, zenoh
instance, endpoint, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
if len(sys.argv) > 4:
    ca, crt, key = sys.argv[4:7]
    conf.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": ca,
        "enable_mtls": True, "connect_certificate": crt, "connect_private_key": key}))
key = f"sprout/{instance}/input"
BAD, newest, received = 0xBAD, [None], [0]
def on_sample(sample):
    b = bytes(sample.payload.to_bytes())
    m = 32 + struct.unpack_from("<H", b, 6)[0]
    if struct.unpack_from("<Q", b, m + 152)[0] != BAD and struct.unpack_from("<d", b, m + 56)[0] != -0.31:
        received[0] += 1  # the controller's (a session also gets its own puts)
        newest[0] = (b, m)
with zenoh.open(conf) as s:
    sub = s.declare_subscriber(key, on_sample)
    pub = s.declare_publisher(key)
    print("subscribed", flush=True)
    sent, end = 0, time.time() + seconds
    while time.time() < end:
        if newest[0] is None:
            time.sleep(0.001)
            continue
        b, m = newest[0]
        f = bytearray(b)
        struct.pack_into("<d", f, m + 56, -0.31)
        if sent % 2:
            struct.pack_into("<Q", f, m + 152, BAD)
            struct.pack_into("<Q", f, m, 1_000_000 + sent)
        pub.put(bytes(f))
        sent += 1
    print(f"sent {sent} in {seconds} s, received {received[0]}", flush=True)
"#;

fn goal_run(tag: &str, split: bool, kill_at: Option<f64>) -> (Run, support::TempDir) {
    let setup = Setup {
        kill_at,
        ..Setup::default()
    };
    goal_run_with(tag, split, setup)
}

/// What a split run adds to the plain goal run.
#[derive(Default, Clone, Copy)]
pub(crate) struct Setup<'a> {
    /// Gateway B is SIGKILLed at this sim time and restarted once the
    /// plant is safe.
    pub(crate) kill_at: Option<f64>,
    /// The rogue of [`ROGUE_PY`] floods gateway A this long from the
    /// start of the run (its stdout is in the exits as `rogue`).
    pub(crate) rogue_s: Option<f64>,
    /// The pair's link.
    pub(crate) net: Option<Net<'a>>,
    /// The rogue's certificate (a name in the TLS directory).
    pub(crate) rogue_cert: Option<&'a str>,
    /// A scenario instead of the goal scenario (TOML text).
    pub(crate) scenario: Option<&'a str>,
    /// Extra flags of the plant.
    pub(crate) plant_args: &'a [&'a str],
}

/// [`goal_run`] with a [`Setup`].
pub(crate) fn goal_run_with(tag: &str, split: bool, setup: Setup) -> (Run, support::TempDir) {
    let Setup {
        kill_at,
        rogue_s,
        net,
        rogue_cert,
        scenario,
        plant_args,
    } = setup;
    let net = net.unwrap_or(Net::Plain);
    let dir = tmp(tag);
    let inst = instance(tag);
    let scenario = match scenario {
        Some(text) => {
            let p = dir.join("scenario.toml");
            std::fs::write(&p, text).unwrap();
            p
        }
        None => write_goal_scenario(&dir),
    };
    let port = free_port();
    let link = Link::open("recorder", &Instance::new(&inst).unwrap()).expect("recorder link");
    let sub = link
        .subscriber_with_buffer::<PlantState>(256)
        .expect("state subscriber");
    let inputs = link
        .subscriber_with_buffer::<ControlInput>(256)
        .expect("input subscriber");

    let mut gateways: Vec<Guard> = Vec::new();
    if split {
        let a = gateway_a_on(net, &dir, &inst, port, &scenario, &[]);
        wait_for_log(&a, "listening on", 1, Duration::from_secs(20));
        let b = gateway_b(net, &dir, &inst, port, &scenario);
        wait_for_log(&a, "link up", 1, Duration::from_secs(20));
        wait_for_log(&b, "link up", 1, Duration::from_secs(20));
        gateways = vec![a, b];
    }
    let mut rogue = None;
    if let Some(seconds) = rogue_s {
        let script = dir.join("rogue.py");
        std::fs::write(&script, ROGUE_PY).unwrap();
        let mut cmd = Command::new("python3");
        cmd.arg(&script)
            .arg(&inst)
            .arg(net.endpoint(port))
            .arg(seconds.to_string());
        if let (Net::Tls(certs), Some(name)) = (net, rogue_cert) {
            cmd.arg(certs.join("ca.pem"))
                .arg(certs.join(format!("{name}.pem")))
                .arg(certs.join(format!("{name}-key.pem")));
        }
        let g = Guard::spawn("rogue", &mut cmd, &dir);
        let deadline = Instant::now() + Duration::from_secs(30);
        while !g.stdout_text().contains("subscribed") {
            assert!(
                Instant::now() < deadline,
                "the rogue never subscribed
{}",
                logs(&dir)
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        rogue = Some(g);
    }
    let epoch = now_ns() + 1_500_000_000;
    let args = role_args(&inst, &scenario, epoch);
    let b_env = |c: &mut Command| {
        if split {
            c.env(DOMAIN_ENV, domain_b(&inst));
        } else {
            c.env_remove(DOMAIN_ENV);
        }
    };
    let mut roles = vec![
        Guard::spawn(
            "plant",
            Command::new(&*PLANT)
                .env_remove(DOMAIN_ENV)
                .args(&args)
                .args(plant_args),
            &dir,
        ),
        Guard::spawn(
            "reference",
            Command::new(&*REFERENCE).env_remove(DOMAIN_ENV).args(&args),
            &dir,
        ),
    ];
    let mut c = Command::new(&*CONTROLLER);
    b_env(&mut c);
    roles.push(Guard::spawn("controller", c.args(&args), &dir));

    let deadline = Instant::now() + Duration::from_secs(60);
    let mut states: Vec<PlantState> = Vec::new();
    let mut loss = Loss::default();
    let mut first_input_status = None;
    while Instant::now() < deadline {
        let Some(s) = sub.wait_next(Duration::from_millis(50)).expect("receive") else {
            continue;
        };
        if states.last().is_none_or(|l| s.seq > l.seq) {
            states.push(s);
        }
        if let Some(t_kill) = kill_at {
            if loss.killed_at.is_none() && s.sim_time >= t_kill {
                gateways[1].kill();
                loss.killed_at = Some(s.sim_time);
                loss.kill_seq = s.seq;
            } else if loss.killed_at.is_some() && loss.restarted_at.is_none() {
                if s.has(PlantFlags::STALE_INPUT | PlantFlags::SAFE_INPUT) {
                    loss.went_safe = true;
                    gateways[1] = gateway_b(net, &dir, &inst, port, &scenario);
                    loss.restarted_at = Some(s.sim_time);
                }
            } else if loss.restarted_at.is_some() && !s.has(PlantFlags::SAFE_INPUT) {
                loss.resumed = true;
            }
        }
        while let Some(i) = inputs.next().expect("receive input") {
            if i.seq == 1 {
                first_input_status = Some(i.status);
            }
            if loss.restarted_at.is_some() {
                loss.answered_after_restart.push(i.state_seq);
            }
        }
        if s.has(PlantFlags::FINAL) {
            break;
        }
    }
    let mut exits = Vec::new();
    for mut g in roles {
        let st = g.wait(Duration::from_secs(15));
        exits.push((
            g.name.clone(),
            st.is_some_and(|s| s.success()),
            g.stderr_text(),
        ));
    }
    if let Some(mut g) = rogue {
        let st = g.wait(Duration::from_secs(30));
        exits.push((
            "rogue".to_string(),
            st.is_some_and(|s| s.success()),
            g.stdout_text() + &g.stderr_text(),
        ));
    }
    // The gateways run until stopped: SIGTERM, a clean exit 0.
    for mut g in gateways {
        g.signal(libc::SIGTERM);
        let st = g.wait(Duration::from_secs(15));
        exits.push((
            g.name.clone(),
            st.is_some_and(|s| s.success()),
            g.stderr_text(),
        ));
    }
    let dir_logs = logs(&dir);
    (
        Run {
            states,
            first_input_status,
            loss,
            exits,
            dir_logs,
        },
        dir,
    )
}

#[test]
fn split_run_reaches_the_goal_with_the_local_rmse() {
    let ts = 0.1; // GOAL_SCENARIO's ts
    let (local, _d1) = goal_run("gw-local", false, None);
    local.assert_goal();
    let (split, _d2) = goal_run("gw-split", true, None);
    split.assert_goal();
    let (r_local, r_split) = (local.rmse(ts), split.rmse(ts));
    eprintln!("tip RMSE: local {r_local:.6} m, split {r_split:.6} m");
    let (p50, p99, missed) = split.tick_figures();
    eprintln!(
        "split run: plant tick p50 {p50:.3} ms, p99 {p99:.3} ms, {missed} states missed by the recorder"
    );
    assert!(
        (r_split - r_local).abs() <= 0.02 * r_local,
        "split RMSE {r_split} vs local {r_local} (more than 2 % apart)\n{}",
        split.report()
    );
    // The split run really crossed the gateways: B imported states and
    // A imported inputs (their stderr says so at start).
    let gw_a = &split.exits.iter().find(|e| e.0 == "gateway-a").unwrap().2;
    assert!(
        gw_a.contains("link up") && gw_a.contains("import input"),
        "{gw_a}"
    );
}

/// The rogue of [`ROGUE_PY`] on gateway A's plain-TCP port floods forged
/// inputs through the whole run: the importing gateway drops them before
/// its one-sample slot (the takeover rule), so the plant applies only the
/// controller's inputs and reaches the goal as in a quiet split run.
#[test]
fn forged_inputs_at_the_gateway_never_reach_the_plant() {
    if !support::require_tool(
        "python3 with the eclipse-zenoh package (python3 -m pip install eclipse-zenoh==1.10.2)",
        || support::runs("python3", &["-c", "import zenoh"]),
    ) {
        return;
    }
    let setup = Setup {
        rogue_s: Some(6.0),
        ..Setup::default()
    };
    let (run, _d) = goal_run_with("gw-rogue", true, setup);
    let r = run.report();
    let rogue = &run.exits.iter().find(|e| e.0 == "rogue").unwrap().2;
    let sent: u64 = rogue
        .split("sent ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count from the rogue\n{r}"));
    eprintln!("the rogue sent {sent} forged inputs in 6 s");
    assert!(sent >= 1000, "{sent} forged inputs\n{r}");
    run.assert_goal();
    let mut last = 0;
    for s in &run.states {
        assert!(
            s.input_seq < 1_000_000,
            "a forged input was applied: {s:?}\n{r}"
        );
        assert!(s.input_seq >= last, "the input seq went back: {s:?}\n{r}");
        last = s.input_seq;
    }
    let gw_a = &run.exits.iter().find(|e| e.0 == "gateway-a").unwrap().2;
    assert!(
        gw_a.contains("dropping samples the takeover rule refuses"),
        "{gw_a}"
    );
    let plant = &run.exits.iter().find(|e| e.0 == "plant").unwrap().2;
    assert!(!plant.contains("took over"), "{plant}");
    let mut applied: Vec<u64> = run.states.iter().map(|s| s.input_seq).collect();
    applied.dedup();
    let (p50, p99, missed) = run.tick_figures();
    eprintln!(
        "goal at t = {:.3} s, tip RMSE {:.6} m, {} inputs applied (last seq {last}); plant tick p50 {p50:.3} ms, p99 {p99:.3} ms, {missed} states missed by the recorder",
        run.states.last().unwrap().sim_time,
        run.rmse(0.1),
        applied.len()
    );
}

#[test]
fn link_loss_makes_the_plant_safe_and_control_resumes() {
    let (run, _d) = goal_run("gw-loss", true, Some(1.0));
    let r = run.report();
    assert!(run.loss.killed_at.is_some(), "gateway never killed\n{r}");
    assert!(run.loss.went_safe, "plant never went safe\n{r}");
    assert!(run.loss.resumed, "control never resumed\n{r}");
    run.assert_goal();
    // Both gateways logged the link going down and coming back.
    let gw_a = &run.exits.iter().find(|e| e.0 == "gateway-a").unwrap().2;
    assert!(gw_a.matches("link up").count() >= 2, "{gw_a}");
    assert!(gw_a.contains("link down"), "{gw_a}");
    // The controller logged that it lost the plant.
    let ctrl = &run.exits.iter().find(|e| e.0 == "controller").unwrap().2;
    assert!(ctrl.contains("no fresh plant state"), "{ctrl}");
    // Nothing from before the loss was replayed: every input that reached
    // the plant's domain after the restart answers a state published after
    // the kill.
    let answered = &run.loss.answered_after_restart;
    assert!(!answered.is_empty(), "no input after the restart\n{r}");
    assert!(
        answered.iter().all(|&s| s > run.loss.kill_seq),
        "an input answering a state from before the kill (seq ≤ {}) arrived after the restart: {answered:?}\n{r}",
        run.loss.kill_seq
    );
    // The watchdog flag was raised while the link was down.
    let stale = run
        .states
        .iter()
        .filter(|s| s.has(PlantFlags::STALE_INPUT))
        .count();
    assert!(stale > 0, "{r}");
    eprintln!(
        "gateway B killed at t = {:?} s, restarted at t = {:?} s, {stale} stale states, goal at t = {:.3} s\n{gw_a}",
        run.loss.killed_at,
        run.loss.restarted_at,
        run.states.last().unwrap().sim_time
    );
}
