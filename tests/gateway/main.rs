//! `sprout-gateway`: two machines simulated on one host. The plant, the
//! reference and this test's recorder live in the default iceoryx2 domain
//! ("machine A"), the controller in a domain of its own
//! (`SPROUT_IOX2_DOMAIN`, "machine B"); two gateways join them over zenoh
//! on 127.0.0.1 only.
//!
//! - [`split_run`]: goal runs local and split across the pair, and a link
//!   loss mid-run;
//! - [`python`]: the Python zenoh subscriber of `examples/python/`;
//! - [`config`]: refused configurations and `sprout bench latency`'s
//!   gateway rows;
//! - [`tls`]: mutually authenticated links: rogues without a certificate
//!   of the CA refused, a viewer's certificate that may watch but whose
//!   inputs never reach the plant, bad certificate files.

#[path = "../support/mod.rs"]
mod support;

mod config;
mod flood;
mod python;
mod split_run;
mod tls;

use std::net::TcpListener;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use sprout_ipc::link::DOMAIN_ENV;
use sprout_ipc::msg::PlantState;
use support::{GOAL, Guard, bin};

static GATEWAY: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| bin("sprout-gateway"));

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub(crate) fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Machine B's iceoryx2 domain for instance `inst` (one per test).
fn domain_b(inst: &str) -> String {
    let mut d = format!("B{inst}");
    d.truncate(32);
    d
}

/// Wait (bounded) until `guard`'s stderr contains `needle` `times` times.
fn wait_for_log(guard: &Guard, needle: &str, times: usize, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    loop {
        let text = guard.stderr_text();
        if text.matches(needle).count() >= times {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "{}: no {times}× {needle:?} within {timeout:?}\n{text}",
            guard.name
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// How the gateway pair is linked: plain TCP on loopback, or mutually
/// authenticated TLS with the certificates `sprout-gateway certs` wrote
/// into a directory (gateway A is `gateway-a`, B `gateway-b`).
#[derive(Clone, Copy)]
pub(crate) enum Net<'a> {
    Plain,
    Tls(&'a Path),
}

impl Net<'_> {
    fn endpoint(&self, port: u16) -> String {
        match self {
            Net::Plain => format!("tcp/127.0.0.1:{port}"),
            Net::Tls(_) => format!("tls/127.0.0.1:{port}"),
        }
    }

    /// `me`'s identity and the peer whose inputs or states it imports.
    fn args(&self, me: &str, peer: &str) -> Vec<String> {
        let Net::Tls(certs) = self else {
            return Vec::new();
        };
        let f = |name: String| certs.join(name).to_str().unwrap().to_string();
        vec![
            "--tls-cert".into(),
            f(format!("{me}.pem")),
            "--tls-key".into(),
            f(format!("{me}-key.pem")),
            "--tls-ca".into(),
            f("ca.pem".into()),
            "--tls-peer".into(),
            peer.into(),
        ]
    }
}

/// `sprout-gateway certs DIR`: a CA, gateway-a, gateway-b and viewer.
pub(crate) fn write_certs(dir: &Path) {
    let out = Command::new(&*GATEWAY)
        .arg("certs")
        .arg(dir)
        .output()
        .expect("sprout-gateway certs");
    assert!(
        out.status.success(),
        "sprout-gateway certs: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The plant-side gateway (domain A): listens, exports state and
/// reference, imports input.
fn gateway_a(dir: &Path, inst: &str, port: u16, scenario: &Path, extra: &[&str]) -> Guard {
    gateway_a_on(Net::Plain, dir, inst, port, scenario, extra)
}

/// [`gateway_a`] on a plain or TLS link.
fn gateway_a_on(
    net: Net,
    dir: &Path,
    inst: &str,
    port: u16,
    scenario: &Path,
    extra: &[&str],
) -> Guard {
    Guard::spawn(
        "gateway-a",
        Command::new(&*GATEWAY)
            .env_remove(DOMAIN_ENV)
            .args(["--instance", inst, "--listen"])
            .arg(net.endpoint(port))
            .args(["--export", "state,reference", "--import", "input"])
            .args(["--scenario", scenario.to_str().unwrap()])
            .args(net.args("gateway-a", "gateway-b"))
            .args(extra),
        dir,
    )
}

/// The controller-side gateway (domain B): connects, exports input,
/// imports state and reference.
fn gateway_b(net: Net, dir: &Path, inst: &str, port: u16, scenario: &Path) -> Guard {
    Guard::spawn(
        "gateway-b",
        Command::new(&*GATEWAY)
            .env(DOMAIN_ENV, domain_b(inst))
            .args(["--instance", inst, "--connect"])
            .arg(net.endpoint(port))
            .args(["--export", "input", "--import", "state,reference"])
            .args(["--scenario", scenario.to_str().unwrap()])
            .args(net.args("gateway-b", "gateway-a")),
        dir,
    )
}

/// Realtime flags of the three processes, with a shared epoch.
fn role_args(inst: &str, scenario: &Path, epoch_ns: u64) -> Vec<String> {
    let mut a = support::process_args(inst, scenario);
    a.extend(["--epoch-ns".to_string(), epoch_ns.to_string()]);
    a
}

fn tip_error(s: &PlantState) -> f64 {
    s.p.iter()
        .zip(GOAL)
        .map(|(p, g)| (p - g).powi(2))
        .sum::<f64>()
        .sqrt()
}
