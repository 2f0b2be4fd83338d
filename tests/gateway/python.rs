//! The gateway's JSON mirror read by `examples/python/zenoh_subscriber.py`.

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use sprout_ipc::link::DOMAIN_ENV;
use sprout_ipc::msg::now_ns;

use crate::support::{
    self, CONTROLLER, GOAL, Guard, PLANT, REFERENCE, instance, logs, require_tool, runs, tmp,
    write_goal_scenario,
};
use crate::{free_port, gateway_a, role_args, wait_for_log};

#[test]
fn python_zenoh_subscriber_prints_the_tip() {
    if !require_tool(
        "python3 with the eclipse-zenoh package (python3 -m pip install eclipse-zenoh==1.10.2)",
        || runs("python3", &["-c", "import zenoh"]),
    ) {
        return;
    }
    let dir = tmp("gw-python");
    let inst = instance("gw-python");
    let scenario = write_goal_scenario(&dir);
    let port = free_port();
    let gw = gateway_a(&dir, &inst, port, &scenario, &["--json"]);
    wait_for_log(&gw, "listening on", 1, Duration::from_secs(20));
    let script: PathBuf = [
        env!("CARGO_MANIFEST_DIR"),
        "examples/python/zenoh_subscriber.py",
    ]
    .iter()
    .collect();
    let py = Guard::spawn(
        "python-zenoh",
        Command::new("python3")
            .arg(&script)
            .arg(&inst)
            .arg(format!("tcp/127.0.0.1:{port}")),
        &dir,
    );
    // Subscribed before the run starts (the script says so first).
    let deadline = Instant::now() + Duration::from_secs(30);
    while !py.stdout_text().contains("subscribed") {
        assert!(
            Instant::now() < deadline,
            "python never subscribed\n{}",
            logs(&dir)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let epoch = now_ns() + 1_500_000_000;
    let args = role_args(&inst, &scenario, epoch);
    let mut roles = vec![
        Guard::spawn(
            "plant",
            Command::new(&*PLANT).env_remove(DOMAIN_ENV).args(&args),
            &dir,
        ),
        Guard::spawn(
            "reference",
            Command::new(&*REFERENCE).env_remove(DOMAIN_ENV).args(&args),
            &dir,
        ),
        Guard::spawn(
            "controller",
            Command::new(&*CONTROLLER)
                .env_remove(DOMAIN_ENV)
                .args(&args),
            &dir,
        ),
    ];
    // The script stops by itself at the FINAL state.
    let out = py.output(Duration::from_secs(60));
    for g in &mut roles {
        g.wait(Duration::from_secs(15));
    }
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "python failed\n{text}\n{}",
        logs(&dir)
    );
    let tips: Vec<[f64; 3]> = text
        .lines()
        .filter_map(|l| {
            let v: Vec<f64> = l
                .split_once("tip ")?
                .1
                .split_whitespace()
                .take(3)
                .map(|x| x.parse().ok())
                .collect::<Option<_>>()?;
            Some([v[0], v[1], v[2]])
        })
        .collect();
    assert!(tips.len() > 10, "too few tip lines\n{text}");
    let last = tips.last().unwrap();
    let e = last
        .iter()
        .zip(GOAL)
        .map(|(p, g)| (p - g).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        e < support::GOAL_TOLERANCE,
        "last printed tip {last:?}\n{text}"
    );
    assert!(text.contains("FINAL"), "{text}");
}
