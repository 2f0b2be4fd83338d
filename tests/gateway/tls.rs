//! Mutually authenticated TLS links: who may connect to a TLS gateway,
//! who may publish through it, and the certificate files it refuses.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use sprout_ipc::link::DOMAIN_ENV;

use crate::split_run::{Setup, goal_run_with};
use crate::support::{self, Guard, instance, logs, tmp, write_goal_scenario};
use crate::{GATEWAY, Net, free_port, gateway_a_on, gateway_b, wait_for_log, write_certs};

/// A zenoh client, not a gateway: opens a session to `argv[1]` with the
/// CA `argv[2]` and, unless `argv[3]` is `-`, the certificate `argv[3]`
/// and key `argv[4]`; prints `connected` or `refused: <error>`. Scouting
/// off: loopback only.
const PROBE_PY: &str = r#"
import json, sys, zenoh
endpoint, ca, crt, key = sys.argv[1:5]
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("connect/endpoints", json.dumps([endpoint]))
c.insert_json5("scouting/multicast/enabled", "false")
tls = {"root_ca_certificate": ca}
if crt != "-":
    tls.update({"enable_mtls": True, "connect_certificate": crt, "connect_private_key": key})
c.insert_json5("transport/link/tls", json.dumps(tls))
try:
    s = zenoh.open(c)
except Exception as e:
    print("refused:", e, flush=True)
    sys.exit(0)
print("connected", flush=True)
s.close()
"#;

fn have_python_zenoh() -> bool {
    support::require_tool(
        "python3 with the eclipse-zenoh package (python3 -m pip install eclipse-zenoh==1.10.2)",
        || support::runs("python3", &["-c", "import zenoh"]),
    )
}

fn probe(dir: &Path, endpoint: &str, ca: &Path, cert: Option<(&Path, &Path)>) -> String {
    let script = dir.join("probe.py");
    std::fs::write(&script, PROBE_PY).unwrap();
    let mut c = Command::new("python3");
    c.arg(&script).arg(endpoint).arg(ca);
    match cert {
        Some((crt, key)) => c.arg(crt).arg(key),
        None => c.args(["-", "-"]),
    };
    let out = Guard::spawn("probe", &mut c, dir).output(Duration::from_secs(30));
    assert!(out.status.success(), "{}", logs(dir));
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A client without a certificate, or with one from another CA, cannot
/// open a session to a TLS gateway; the viewer's certificate (same CA)
/// and the peer gateway can.
#[test]
fn a_tls_gateway_admits_only_certificates_of_its_ca() {
    if !have_python_zenoh() {
        return;
    }
    let dir = tmp("gw-tls-admit");
    let inst = instance("gw-tls-admit");
    let (certs, other) = (dir.join("certs"), dir.join("other"));
    write_certs(&certs);
    write_certs(&other);
    let scenario = write_goal_scenario(&dir);
    let port = free_port();
    let net = Net::Tls(&certs);
    let a = gateway_a_on(net, &dir, &inst, port, &scenario, &[]);
    wait_for_log(&a, "listening on", 1, Duration::from_secs(20));
    let ep = format!("tls/127.0.0.1:{port}");
    let ca = certs.join("ca.pem");
    let none = probe(&dir, &ep, &ca, None);
    assert!(none.starts_with("refused"), "no certificate: {none}");
    let foreign = probe(
        &dir,
        &ep,
        &ca,
        Some((&other.join("viewer.pem"), &other.join("viewer-key.pem"))),
    );
    assert!(foreign.starts_with("refused"), "another CA: {foreign}");
    let viewer = probe(
        &dir,
        &ep,
        &ca,
        Some((&certs.join("viewer.pem"), &certs.join("viewer-key.pem"))),
    );
    assert_eq!(viewer.trim(), "connected");
    let b = gateway_b(net, &dir, &inst, port, &scenario);
    wait_for_log(&a, "link up", 1, Duration::from_secs(20));
    wait_for_log(&b, "link up", 1, Duration::from_secs(20));
}

/// A split goal run over TLS with a rogue that holds the viewer's
/// certificate: it connects and receives the controller's inputs, floods
/// forged ones through the whole run, and gateway A's access rules drop
/// every one before any Sprout code sees it (its takeover gate never
/// fires); the plant applies only the controller's inputs and reaches the
/// goal.
#[test]
fn a_viewers_inputs_never_reach_the_plant() {
    if !have_python_zenoh() {
        return;
    }
    let certs_dir = tmp("gw-tls-certs");
    let certs = certs_dir.join("certs");
    write_certs(&certs);
    let setup = Setup {
        rogue_s: Some(6.0),
        net: Some(Net::Tls(&certs)),
        rogue_cert: Some("viewer"),
        ..Setup::default()
    };
    let (run, _d) = goal_run_with("gw-tls-viewer", true, setup);
    let r = run.report();
    let rogue = &run.exits.iter().find(|e| e.0 == "rogue").unwrap().2;
    let count = |word: &str| -> u64 {
        rogue
            .split(word)
            .nth(1)
            .and_then(|s| s.split([' ', '\n', ',']).next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no `{word}` count from the rogue\n{r}"))
    };
    let (sent, received) = (count("sent "), count("received "));
    assert!(received > 0, "the viewer may subscribe: {rogue}\n{r}");
    assert!(sent >= 1000, "{sent} forged inputs\n{r}");
    run.assert_goal();
    for s in &run.states {
        assert!(
            s.input_seq < 1_000_000,
            "a forged input was applied: {s:?}\n{r}"
        );
    }
    let gw_a = &run.exits.iter().find(|e| e.0 == "gateway-a").unwrap().2;
    assert!(
        !gw_a.contains("takeover rule refuses"),
        "forged inputs reached gateway A's own gate: {gw_a}"
    );
    let plant = &run.exits.iter().find(|e| e.0 == "plant").unwrap().2;
    assert!(!plant.contains("took over"), "{plant}");
    let (p50, p99, missed) = run.tick_figures();
    eprintln!(
        "TLS: the viewer received {received} inputs and sent {sent} forged ones in 6 s, 0 applied; \
         tip RMSE {:.6} m; plant tick p50 {p50:.3} ms, p99 {p99:.3} ms, {missed} states missed",
        run.rmse(0.1)
    );
}

/// A CA and a leaf signed by it whose validity ended yesterday.
fn write_expired(dir: &Path) {
    use rcgen::{
        BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    };
    std::fs::create_dir_all(dir).unwrap();
    let now = time::OffsetDateTime::now_utc();
    let ca_key = KeyPair::generate().unwrap();
    let mut ca = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca.distinguished_name.push(DnType::CommonName, "old CA");
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca_cert = ca.self_signed(&ca_key).unwrap();
    let key = KeyPair::generate().unwrap();
    let mut p = CertificateParams::new(vec!["localhost".to_string()]).unwrap();
    p.distinguished_name.push(DnType::CommonName, "gateway-a");
    p.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    p.not_before = now - time::Duration::days(30);
    p.not_after = now - time::Duration::days(1);
    let cert = p.signed_by(&key, &Issuer::new(ca, ca_key)).unwrap();
    std::fs::write(dir.join("ca.pem"), ca_cert.pem()).unwrap();
    std::fs::write(dir.join("gateway-a.pem"), cert.pem()).unwrap();
    std::fs::write(dir.join("gateway-a-key.pem"), key.serialize_pem()).unwrap();
}

/// Certificate files that do not make a valid identity, and endpoints that
/// would be unsafe: exit 2, naming the file (or endpoint) and the reason,
/// before any link is opened.
#[test]
fn bad_tls_configurations_exit_2_naming_the_file() {
    let dir = tmp("gw-tls-bad");
    let inst = instance("gw-tls-bad");
    let (certs, other, old) = (dir.join("certs"), dir.join("other"), dir.join("old"));
    write_certs(&certs);
    write_certs(&other);
    write_expired(&old);
    let garbage = dir.join("garbage.pem");
    std::fs::write(&garbage, "not a certificate\n").unwrap();
    let bad_json = dir.join("zenoh.json5");
    std::fs::write(&bad_json, "{ mode: \"peer\", nonsense_key: 1 }").unwrap();
    let f = |d: &Path, n: &str| d.join(n).to_str().unwrap().to_string();
    let missing = f(&dir, "missing.pem");
    let tls = |cert: String, key: String, ca: String| {
        vec![
            "--listen".to_string(),
            "tls/127.0.0.1:1".into(),
            "--tls-cert".into(),
            cert,
            "--tls-key".into(),
            key,
            "--tls-ca".into(),
            ca,
        ]
    };
    let good = |me: &str| {
        tls(
            f(&certs, &format!("{me}.pem")),
            f(&certs, &format!("{me}-key.pem")),
            f(&certs, "ca.pem"),
        )
    };
    let a = |me: &str| {
        let mut v = good(me);
        v.extend(["--tls-peer".into(), "gateway-b".into()]);
        v
    };
    let cases: Vec<(Vec<String>, Vec<String>)> = vec![
        (
            tls(
                missing.clone(),
                f(&certs, "gateway-a-key.pem"),
                f(&certs, "ca.pem"),
            ),
            vec![missing.clone(), "No such file".into()],
        ),
        (
            tls(
                f(&certs, "gateway-a.pem"),
                missing.clone(),
                f(&certs, "ca.pem"),
            ),
            vec![missing.clone(), "No such file".into()],
        ),
        (
            tls(
                garbage.to_str().unwrap().into(),
                f(&certs, "gateway-a-key.pem"),
                f(&certs, "ca.pem"),
            ),
            vec![
                garbage.to_str().unwrap().into(),
                "no CERTIFICATE block".into(),
            ],
        ),
        (
            tls(
                f(&certs, "gateway-a.pem"),
                f(&certs, "gateway-b-key.pem"),
                f(&certs, "ca.pem"),
            ),
            vec![
                f(&certs, "gateway-b-key.pem"),
                "does not match the certificate".into(),
            ],
        ),
        (
            tls(
                f(&other, "gateway-a.pem"),
                f(&other, "gateway-a-key.pem"),
                f(&certs, "ca.pem"),
            ),
            vec![f(&other, "gateway-a.pem"), "is not signed by the CA".into()],
        ),
        (
            tls(
                f(&old, "gateway-a.pem"),
                f(&old, "gateway-a-key.pem"),
                f(&old, "ca.pem"),
            ),
            vec![f(&old, "gateway-a.pem"), "expired".into()],
        ),
        (
            good("gateway-a"),
            vec!["--tls-peer".into(), "only it may publish".into()],
        ),
        (
            {
                let mut v = a("gateway-a");
                v[1] = "tcp/127.0.0.1:1".into();
                v
            },
            vec!["tcp/127.0.0.1:1".into(), "every endpoint is tls/".into()],
        ),
        (
            vec!["--listen".into(), "tls/127.0.0.1:1".into()],
            vec!["needs --tls-cert".into(), "sprout-gateway certs".into()],
        ),
        (
            vec!["--listen".into(), "tcp/0.0.0.0:7447".into()],
            vec![
                "tcp/0.0.0.0:7447".into(),
                "authenticates nobody".into(),
                "--insecure".into(),
                "sprout-gateway certs".into(),
            ],
        ),
        (
            vec![
                "--connect".into(),
                "tcp/10.0.0.2:7447".into(),
                "--zenoh-config".into(),
                bad_json.to_str().unwrap().into(),
            ],
            vec![bad_json.to_str().unwrap().into(), "nonsense_key".into()],
        ),
        (
            vec!["--zenoh-config".into(), missing.clone()],
            vec![missing.clone(), "cannot read it".into()],
        ),
        (
            {
                let mut v = a("gateway-a");
                v.extend(["--tls-peer".into(), String::new()]);
                v
            },
            vec!["--tls-peer".into(), "empty common name".into()],
        ),
        (
            vec![
                "--listen".into(),
                "tcp/127.0.0.1:1".into(),
                "--rate-limit".into(),
                "0".into(),
            ],
            vec!["rate limit must be > 0".into()],
        ),
    ];
    for (extra, says) in cases {
        let out = Guard::spawn(
            "gateway",
            Command::new(&*GATEWAY)
                .env_remove(DOMAIN_ENV)
                .args(["--instance", &inst, "--max-input-age", "0.3"])
                .args(["--export", "state", "--import", "input"])
                .args(&extra),
            &dir,
        )
        .output(Duration::from_secs(20));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {err}");
        for s in says {
            assert!(err.contains(&s), "{extra:?}: no {s:?} in {err}");
        }
    }
    // The helper never overwrites: a second run into the same directory.
    let out = Command::new(&*GATEWAY)
        .arg("certs")
        .arg(&certs)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("never overwritten"), "{err}");
}
