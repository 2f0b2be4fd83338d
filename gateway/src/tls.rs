//! Mutually authenticated TLS for the gateway's links: the PEM files
//! checked before zenoh starts (so a bad file is a configuration error that
//! names the file and the reason, not a link that never comes up), the
//! zenoh TLS settings, and the access rules that let only the peer
//! gateway publish what this gateway imports.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Result, anyhow, bail};
use rustls::RootCertStore;
use rustls::crypto::CryptoProvider;
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer, UnixTime};
use rustls::server::WebPkiClientVerifier;
use rustls::sign::CertifiedKey;
use serde_json::json;
use sprout_ipc::msg::{Instance, Topic};

/// This gateway's identity and whom it trusts.
#[derive(Debug, Clone)]
pub struct Tls {
    /// This gateway's certificate chain (PEM), sent to its peers.
    pub cert: PathBuf,
    /// The certificate's private key (PEM: PKCS#8, SEC1 or RSA).
    pub key: PathBuf,
    /// The CA whose certificates this gateway accepts (PEM).
    pub ca: PathBuf,
    /// Common names of the certificates that may publish the imported
    /// topics (the peer gateway's); every certificate of the CA may
    /// subscribe.
    pub peers: Vec<String>,
}

fn read_certs(flag: &str, path: &Path) -> Result<Vec<CertificateDer<'static>>> {
    std::fs::metadata(path).map_err(|e| anyhow!("{flag} {}: {e}", path.display()))?;
    let certs = CertificateDer::pem_file_iter(path)
        .and_then(|it| it.collect::<Result<Vec<_>, _>>())
        .map_err(|e| anyhow!("{flag} {}: not a PEM certificate file: {e}", path.display()))?;
    if certs.is_empty() {
        bail!(
            "{flag} {}: no CERTIFICATE block in it (PEM expected)",
            path.display()
        );
    }
    Ok(certs)
}

/// The ring provider zenoh's TLS links use. Its deprecation concerns key
/// exchange (no post-quantum groups); here it only loads keys and checks
/// signatures.
#[allow(deprecated)]
fn provider() -> Arc<CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

impl Tls {
    /// The files make a valid identity now: readable PEM, the key matches
    /// the certificate, the certificate is signed by the CA and within its
    /// validity period (and allowed for client authentication, which mutual
    /// TLS asks of both ends).
    pub fn check(&self) -> Result<()> {
        let certs = read_certs("--tls-cert", &self.cert)?;
        let cas = read_certs("--tls-ca", &self.ca)?;
        std::fs::metadata(&self.key)
            .map_err(|e| anyhow!("--tls-key {}: {e}", self.key.display()))?;
        let key = PrivateKeyDer::from_pem_file(&self.key).map_err(|e| {
            anyhow!(
                "--tls-key {}: not a PEM private key: {e}",
                self.key.display()
            )
        })?;
        let provider = provider();
        CertifiedKey::from_der(certs.clone(), key, &provider).map_err(|e| match e {
            rustls::Error::InconsistentKeys(_) => anyhow!(
                "--tls-key {} does not match the certificate in --tls-cert {}",
                self.key.display(),
                self.cert.display()
            ),
            e => anyhow!("--tls-key {}: {e}", self.key.display()),
        })?;
        let mut roots = RootCertStore::empty();
        for ca in cas {
            roots
                .add(ca)
                .map_err(|e| anyhow!("--tls-ca {}: {e}", self.ca.display()))?;
        }
        let verifier = WebPkiClientVerifier::builder_with_provider(Arc::new(roots), provider)
            .build()
            .map_err(|e| anyhow!("--tls-ca {}: {e}", self.ca.display()))?;
        verifier
            .verify_client_cert(&certs[0], &certs[1..], UnixTime::now())
            .map_err(|e| match e {
                rustls::Error::InvalidCertificate(
                    rustls::CertificateError::UnknownIssuer
                    | rustls::CertificateError::BadSignature,
                ) => {
                    anyhow!(
                        "--tls-cert {} is not signed by the CA in --tls-ca {}",
                        self.cert.display(),
                        self.ca.display()
                    )
                }
                e => anyhow!("--tls-cert {}: {e}", self.cert.display()),
            })?;
        for p in &self.peers {
            if p.is_empty() {
                bail!("--tls-peer: an empty common name");
            }
        }
        Ok(())
    }

    /// zenoh's `transport/link/tls` section: one identity for listening
    /// and connecting, the peer's certificate required both ways, a link
    /// closed when a certificate expires.
    pub fn zenoh_json(&self) -> String {
        json!({
            "root_ca_certificate": self.ca,
            "listen_certificate": self.cert,
            "listen_private_key": self.key,
            "connect_certificate": self.cert,
            "connect_private_key": self.key,
            "enable_mtls": true,
            "close_link_on_expiration": true,
        })
        .to_string()
    }

    /// zenoh's `access_control` section. Everything is denied unless a
    /// rule allows it: a peer with a certificate of the CA (every link is
    /// TLS) may subscribe to the instance's keys, declare and query
    /// liveliness tokens and receive what is published; only the
    /// `--tls-peer` certificates may publish the imported keys. A
    /// read-only viewer's inputs are dropped at this gateway, before any
    /// Sprout code sees them.
    pub fn access_rules(&self, inst: &Instance, import: &[Topic]) -> String {
        let all = format!("sprout/{inst}/**");
        let mut rules = vec![
            json!({ "id": "observe", "permission": "allow", "flows": ["ingress", "egress"],
                    "messages": ["declare_subscriber", "liveliness_token",
                                 "declare_liveliness_subscriber", "liveliness_query", "reply"],
                    "key_exprs": [all] }),
            json!({ "id": "receive", "permission": "allow", "flows": ["egress"],
                    "messages": ["put"], "key_exprs": [all] }),
        ];
        let mut subjects = vec![json!({ "id": "certified", "link_protocols": ["tls"] })];
        let mut policies =
            vec![json!({ "rules": ["observe", "receive"], "subjects": ["certified"] })];
        if !import.is_empty() && !self.peers.is_empty() {
            let keys: Vec<String> = import
                .iter()
                .map(|t| format!("sprout/{inst}/{}", t.as_str()))
                .collect();
            rules.push(
                json!({ "id": "publish", "permission": "allow", "flows": ["ingress"],
                               "messages": ["put"], "key_exprs": keys }),
            );
            subjects.push(json!({ "id": "peers", "cert_common_names": self.peers }));
            policies.push(json!({ "rules": ["publish"], "subjects": ["peers"] }));
        }
        json!({ "enabled": true, "default_permission": "deny",
                "rules": rules, "subjects": subjects, "policies": policies })
        .to_string()
    }
}
