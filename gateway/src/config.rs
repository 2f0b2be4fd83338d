//! What one gateway does ([`Options`]) and the zenoh configuration built
//! from it: endpoints, discovery off, TLS with mutual authentication and
//! the access rules, a lab's own zenoh file underneath.

use std::net::IpAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use sprout_ipc::msg::{Instance, Topic};

use crate::tls::Tls;

/// What one gateway does.
#[derive(Debug, Clone)]
pub struct Options {
    /// The instance whose topics are forwarded.
    pub instance: Instance,
    /// zenoh endpoints to connect to (`tls/robot-pc:7447`, `tcp/127.0.0.1:7447`).
    pub connect: Vec<String>,
    /// zenoh endpoints to listen on.
    pub listen: Vec<String>,
    /// Topics forwarded iceoryx2 → zenoh.
    pub export: Vec<Topic>,
    /// Topics forwarded zenoh → iceoryx2.
    pub import: Vec<Topic>,
    /// Also publish exported messages as JSON.
    pub json: bool,
    /// Inputs older than this (aged by the state they answer) are never forwarded.
    pub max_input_age: Duration,
    /// zenoh lease: a silent peer is declared lost after this long.
    pub lease: Duration,
    /// Mutually authenticated TLS links and the access rules that go with
    /// them; `None`: plain TCP.
    pub tls: Option<Tls>,
    /// A zenoh JSON5 configuration the gateway's own settings go on top of.
    pub zenoh_config: Option<PathBuf>,
    /// Plain TCP beyond loopback allowed (nobody is authenticated).
    pub insecure: bool,
    /// Samples per second admitted per imported topic; the excess is
    /// dropped and counted.
    pub rate_limit: RateLimits,
}

/// The most samples per second each imported topic takes in: 4× its
/// expected rate, so a burst after a network stall passes and a flood does
/// not reach the local processes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RateLimits {
    /// The state (the plant's rate).
    pub state_hz: f64,
    /// Every other topic (the controller's rate).
    pub other_hz: f64,
}

impl RateLimits {
    /// Headroom over the expected rate.
    pub const FACTOR: f64 = 4.0;
    /// Without a scenario: 4× a 1 kHz loop.
    pub const DEFAULT_HZ: f64 = 4000.0;

    /// 4× the plant's and the controller's rates.
    pub fn for_rates(plant_hz: f64, controller_hz: f64) -> Self {
        Self {
            state_hz: Self::FACTOR * plant_hz,
            other_hz: Self::FACTOR * controller_hz,
        }
    }

    /// One limit for every topic.
    pub fn uniform(hz: f64) -> Self {
        Self {
            state_hz: hz,
            other_hz: hz,
        }
    }

    /// The limit of `topic`.
    pub fn of(&self, topic: Topic) -> f64 {
        match topic {
            Topic::State => self.state_hz,
            _ => self.other_hz,
        }
    }
}

/// `state,input,reference` (or `all`, or empty) as topics
/// ([`Topic::as_str`] names them).
pub fn parse_topics(s: &str) -> Result<Vec<Topic>> {
    let mut out = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        if part == "all" {
            for t in Topic::ALL {
                if !out.contains(&t) {
                    out.push(t);
                }
            }
            continue;
        }
        let t = Topic::ALL
            .into_iter()
            .find(|t| t.as_str() == part)
            .ok_or_else(|| {
                anyhow!(
                    "unknown topic `{part}` (state, input, reference, plan, growth_plan, goal or all)"
                )
            })?;
        if !out.contains(&t) {
            out.push(t);
        }
    }
    Ok(out)
}

/// An endpoint's transport and host (`tcp/10.0.0.2:7447` → `tcp`,
/// `10.0.0.2`; `tcp/[::1]:7447` → `tcp`, `::1`).
fn split_endpoint(e: &str) -> Option<(&str, &str)> {
    let (proto, addr) = e.split_once('/')?;
    // Options after `#` or `?` (zenoh endpoint syntax) are not the address.
    let addr = addr.split(['#', '?']).next().unwrap_or(addr);
    let host = match addr.strip_prefix('[') {
        Some(rest) => rest.split_once(']')?.0,
        None => addr.rsplit_once(':')?.0,
    };
    Some((proto, host))
}

/// Whether `host` names this machine only (127.0.0.0/8, ::1, localhost).
pub fn is_loopback(host: &str) -> bool {
    host.eq_ignore_ascii_case("localhost")
        || host.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

/// How to make the certificates, for refusals that need them.
pub const CERTS_HINT: &str = "`sprout-gateway certs DIR --host HOST` writes a CA, two gateway \
     certificates and a read-only viewer's (docs/gateway.md, \"Security\")";

impl Options {
    /// Every endpoint: the flags' and, with `--zenoh-config`, the file's.
    fn all_endpoints(&self, file: Option<&zenoh::Config>) -> Result<Vec<String>> {
        let mut all: Vec<String> = self.connect.iter().chain(&self.listen).cloned().collect();
        if let Some(c) = file {
            for key in ["connect/endpoints", "listen/endpoints"] {
                all.extend(file_endpoints(c, key)?);
            }
        }
        Ok(all)
    }

    /// Refuse what cannot work or would be unsafe: no endpoint, nothing to
    /// forward, a topic both ways (it would echo), a zero input age, an
    /// unknown transport, plain TCP beyond loopback without `--insecure`,
    /// TLS files that do not make a valid identity.
    pub fn validate(&self) -> Result<()> {
        if self.export.is_empty() && self.import.is_empty() {
            bail!("nothing to forward: give --export and/or --import TOPICS");
        }
        if let Some(t) = self.export.iter().find(|t| self.import.contains(t)) {
            bail!("topic `{t}` is both exported and imported: it would echo between the gateways");
        }
        if self.max_input_age.is_zero() {
            bail!("--max-input-age must be > 0");
        }
        for hz in [self.rate_limit.state_hz, self.rate_limit.other_hz] {
            if !(hz.is_finite() && hz > 0.0) {
                bail!("the rate limit must be > 0 samples/s, got {hz}");
            }
        }
        let file = self.load_file()?;
        let endpoints = self.all_endpoints(file.as_ref())?;
        if endpoints.is_empty() {
            bail!("give --connect ENDPOINT or --listen ENDPOINT");
        }
        let want = if self.tls.is_some() { "tls" } else { "tcp" };
        for e in &endpoints {
            let Some((proto, host)) = split_endpoint(e) else {
                bail!("endpoint `{e}`: expected {want}/HOST:PORT");
            };
            match (proto, &self.tls) {
                ("tcp", None) if !is_loopback(host) && !self.insecure => bail!(
                    "endpoint `{e}`: plain TCP beyond this machine authenticates nobody — anyone \
                     who reaches the port can command the robot. Use TLS: --tls-cert, --tls-key \
                     and --tls-ca with tls/HOST:PORT endpoints ({CERTS_HINT}); or pass --insecure \
                     on a network you trust"
                ),
                ("tcp", None) | ("tls", Some(_)) => {}
                ("tcp", Some(_)) => bail!(
                    "endpoint `{e}`: with --tls-cert every endpoint is tls/HOST:PORT (a plain TCP \
                     endpoint beside it would let unauthenticated peers in)"
                ),
                ("tls", None) if file_has_mtls(file.as_ref())? => {}
                ("tls", None) => bail!(
                    "endpoint `{e}`: a TLS endpoint needs --tls-cert, --tls-key and --tls-ca \
                     ({CERTS_HINT})"
                ),
                _ => bail!(
                    "endpoint `{e}`: this build speaks TCP and TLS only (tcp/HOST:PORT, tls/HOST:PORT)"
                ),
            }
        }
        if let Some(tls) = &self.tls {
            tls.check()?;
            if !self.import.is_empty() && tls.peers.is_empty() && !file_has_acl(file.as_ref())? {
                bail!(
                    "--import with TLS: name the peer gateway's certificate with --tls-peer \
                     COMMON_NAME (only it may publish what this gateway imports)"
                );
            }
        }
        Ok(())
    }

    fn load_file(&self) -> Result<Option<zenoh::Config>> {
        let Some(path) = &self.zenoh_config else {
            return Ok(None);
        };
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("--zenoh-config {}: cannot read it", path.display()))?;
        zenoh::Config::from_json5(&text)
            .map(Some)
            .map_err(|e| anyhow!("--zenoh-config {}: {e}", path.display()))
    }

    /// The zenoh configuration: the `--zenoh-config` file if any, then the
    /// gateway's settings on top. Endpoints and TLS from the flags replace
    /// the file's; a peer in `peer` mode, no multicast or gossip discovery
    /// (nothing is announced beyond the endpoints), the lease and the
    /// connect retries apply where the file keeps zenoh's default; with TLS
    /// the gateway's access rules apply unless the file has its own.
    pub fn zenoh_config(&self) -> Result<zenoh::Config> {
        let file = self.load_file()?;
        let has_acl = file_has_acl(file.as_ref())?;
        let from_file = file.is_some();
        let mut c = file.unwrap_or_default();
        let defaults = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(|e| anyhow!("zenoh config {key} = {value}: {e}"))
        };
        let set_default = |c: &mut zenoh::Config, key: &str, value: String| {
            if from_file && c.get_json(key).ok() != defaults.get_json(key).ok() {
                return Ok(()); // the lab's file chose this one
            }
            set(c, key, value)
        };
        set_default(&mut c, "mode", "\"peer\"".into())?;
        for (key, flags) in [
            ("connect/endpoints", &self.connect),
            ("listen/endpoints", &self.listen),
        ] {
            // zenoh's default listens on every interface: never kept.
            if !flags.is_empty() || file_endpoints(&c, key)?.is_empty() {
                set(&mut c, key, serde_json::to_string(flags)?)?;
            }
        }
        set_default(&mut c, "scouting/multicast/enabled", "false".into())?;
        set_default(&mut c, "scouting/gossip/enabled", "false".into())?;
        set_default(
            &mut c,
            "transport/link/tx/lease",
            self.lease.as_millis().max(100).to_string(),
        )?;
        // A connecting gateway keeps retrying until its peer is up.
        set_default(&mut c, "connect/exit_on_failure", "false".into())?;
        set_default(&mut c, "connect/timeout_ms", "-1".into())?;
        if let Some(tls) = &self.tls {
            set(&mut c, "transport/link/tls", tls.zenoh_json())?;
            if !has_acl {
                set(
                    &mut c,
                    "access_control",
                    tls.access_rules(&self.instance, &self.import),
                )?;
            }
        }
        Ok(c)
    }
}

/// The endpoints a lab's file sets under `key` (a list, or a list per mode:
/// `{ router: [...], peer: [...] }`); none where it keeps zenoh's default.
fn file_endpoints(c: &zenoh::Config, key: &str) -> Result<Vec<String>> {
    let json = c.get_json(key).map_err(|e| anyhow!("{key}: {e}"))?;
    if zenoh::Config::default().get_json(key).ok().as_ref() == Some(&json) {
        return Ok(Vec::new());
    }
    let v: serde_json::Value = serde_json::from_str(&json)?;
    let mut out = Vec::new();
    let mut push = |v: &serde_json::Value| {
        if let Some(list) = v.as_array() {
            out.extend(list.iter().filter_map(|e| e.as_str().map(str::to_string)));
        }
    };
    match &v {
        serde_json::Value::Object(per_mode) => per_mode.values().for_each(&mut push),
        other => push(other),
    }
    Ok(out)
}

/// Whether the lab's file sets `key` to `true`.
fn file_says_true(file: Option<&zenoh::Config>, key: &str) -> Result<bool> {
    let Some(c) = file else {
        return Ok(false);
    };
    let json = c.get_json(key).map_err(|e| anyhow!("{key}: {e}"))?;
    Ok(json.trim() == "true")
}

/// Whether the lab's file enables its own access control.
fn file_has_acl(file: Option<&zenoh::Config>) -> Result<bool> {
    file_says_true(file, "access_control/enabled")
}

/// Whether the lab's file sets up mutually authenticated TLS itself.
fn file_has_mtls(file: Option<&zenoh::Config>) -> Result<bool> {
    file_says_true(file, "transport/link/tls/enable_mtls")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoint_hosts_and_loopback() {
        assert_eq!(
            split_endpoint("tcp/10.0.0.2:7447"),
            Some(("tcp", "10.0.0.2"))
        );
        assert_eq!(split_endpoint("tcp/[::1]:7447"), Some(("tcp", "::1")));
        assert_eq!(
            split_endpoint("tls/robot.lab:7447#iface=eth0"),
            Some(("tls", "robot.lab"))
        );
        assert_eq!(split_endpoint("nonsense"), None);
        for h in ["127.0.0.1", "127.8.0.3", "::1", "localhost", "LOCALHOST"] {
            assert!(is_loopback(h), "{h}");
        }
        for h in ["0.0.0.0", "10.0.0.2", "::", "robot.lab", "localhost.evil"] {
            assert!(!is_loopback(h), "{h}");
        }
    }

    fn opts(listen: &str) -> Options {
        Options {
            instance: Instance::new("cfg").unwrap(),
            connect: Vec::new(),
            listen: vec![listen.to_string()],
            export: vec![Topic::State],
            import: vec![Topic::Input],
            json: false,
            max_input_age: Duration::from_millis(300),
            lease: Duration::from_secs(1),
            tls: None,
            zenoh_config: None,
            insecure: false,
            rate_limit: RateLimits::for_rates(1000.0, 10.0),
        }
    }

    /// Plain TCP beyond loopback only with `--insecure`; loopback always.
    #[test]
    fn plain_tcp_beyond_loopback_needs_insecure() {
        assert!(opts("tcp/127.0.0.1:7447").validate().is_ok());
        let e = opts("tcp/0.0.0.0:7447").validate().unwrap_err().to_string();
        assert!(e.contains("--insecure") && e.contains("certs"), "{e}");
        let mut o = opts("tcp/0.0.0.0:7447");
        o.insecure = true;
        assert!(o.validate().is_ok());
        assert_eq!(o.rate_limit.of(Topic::State), 4000.0);
        assert_eq!(o.rate_limit.of(Topic::Input), 40.0);
    }

    /// A lab's file underneath: its choices stay where the gateway would
    /// only set a default, the flags' endpoints replace its own, and its
    /// access rules replace the gateway's.
    #[test]
    fn a_labs_file_goes_underneath_the_flags() {
        let dir = std::env::temp_dir().join(format!("sprout-zcfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("lab.json5");
        std::fs::write(
            &file,
            r#"{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:9000"] },
                 scouting: { multicast: { enabled: true } },
                 transport: { link: { tx: { lease: 5000 } } } }"#,
        )
        .unwrap();
        let mut o = opts("tcp/127.0.0.1:7447");
        o.zenoh_config = Some(file.clone());
        let c = o.zenoh_config().unwrap();
        let get = |k: &str| c.get_json(k).unwrap();
        assert_eq!(get("listen/endpoints"), r#"["tcp/127.0.0.1:7447"]"#);
        assert_eq!(get("scouting/multicast/enabled"), "true");
        assert_eq!(get("transport/link/tx/lease"), "5000");
        assert_eq!(get("scouting/gossip/enabled"), "false");
        // Without --listen the file's endpoints are the ones.
        o.listen.clear();
        assert!(o.validate().is_ok());
        let c = o.zenoh_config().unwrap();
        assert_eq!(
            c.get_json("listen/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:9000"]"#
        );
        std::fs::write(&file, "{ listen: { endpoints: [\"tcp/0.0.0.0:9000\"] } }").unwrap();
        let e = o.validate().unwrap_err().to_string();
        assert!(e.contains("tcp/0.0.0.0:9000"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
