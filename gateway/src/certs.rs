//! `sprout-gateway certs DIR`: a private CA and the certificates one
//! robot setup needs — two gateways (robot side and controller side) and a
//! read-only viewer — so a lab runs TLS without an openssl recipe.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};

/// What to write.
#[derive(Debug, Clone)]
pub struct CertsRequest {
    /// The directory the files go to (created if missing).
    pub dir: PathBuf,
    /// Names and addresses the gateways are reached at (the certificates'
    /// subject alternative names; a connecting gateway checks the one in
    /// its endpoint).
    pub hosts: Vec<String>,
    /// Common names of the gateway certificates.
    pub gateways: Vec<String>,
    /// Common name of the viewer's certificate (may subscribe, never
    /// publish inputs).
    pub viewer: String,
    /// Validity of every certificate, from now.
    pub days: u32,
}

/// The files written, in order: CA certificate, CA key, then each
/// certificate and its key.
pub fn write_certs(req: &CertsRequest) -> Result<Vec<PathBuf>> {
    if req.hosts.is_empty() {
        bail!("give at least one --host (a name or address the gateways are reached at)");
    }
    if req.days == 0 {
        bail!("--days must be ≥ 1");
    }
    let mut names: Vec<&str> = req.gateways.iter().map(String::as_str).collect();
    names.push(&req.viewer);
    for (i, n) in names.iter().enumerate() {
        if n.is_empty()
            || !n
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        {
            bail!("certificate name `{n}`: use letters, digits, `-`, `_` or `.`");
        }
        if n == &"ca" || names[..i].contains(n) {
            bail!("certificate name `{n}` is used twice (or is `ca`)");
        }
    }
    std::fs::create_dir_all(&req.dir)
        .with_context(|| format!("cannot create {}", req.dir.display()))?;
    let path = |name: &str| req.dir.join(name);
    let mut files = vec![path("ca.pem"), path("ca-key.pem")];
    for n in &names {
        files.push(path(&format!("{n}.pem")));
        files.push(path(&format!("{n}-key.pem")));
    }
    if let Some(f) = files.iter().find(|f| f.exists()) {
        bail!(
            "{} exists: certificates are never overwritten (choose another directory)",
            f.display()
        );
    }
    let now = time::OffsetDateTime::now_utc();
    let until = now + time::Duration::days(i64::from(req.days));
    let rc = |e: rcgen::Error| anyhow!("certificate generation: {e}");

    let ca_key = KeyPair::generate().map_err(rc)?;
    let mut ca = CertificateParams::new(Vec::<String>::new()).map_err(rc)?;
    // A name of its own: two labs' CAs are never mistaken for each other
    // (a verifier looks the issuer up by name).
    let tag: String = ca_key.public_key_raw()[1..7]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    ca.distinguished_name
        .push(DnType::CommonName, format!("sprout-gateway CA {tag}"));
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    (ca.not_before, ca.not_after) = (now, until);
    let ca_cert = ca.self_signed(&ca_key).map_err(rc)?;
    write(&files[0], ca_cert.pem(), false)?;
    write(&files[1], ca_key.serialize_pem(), true)?;
    let issuer = Issuer::new(ca, ca_key);

    for (i, n) in names.iter().enumerate() {
        let key = KeyPair::generate().map_err(rc)?;
        let mut p = CertificateParams::new(req.hosts.clone()).map_err(rc)?;
        p.distinguished_name.push(DnType::CommonName, *n);
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        p.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        (p.not_before, p.not_after) = (now, until);
        let cert = p.signed_by(&key, &issuer).map_err(rc)?;
        write(&files[2 + 2 * i], cert.pem(), false)?;
        write(&files[3 + 2 * i], key.serialize_pem(), true)?;
    }
    Ok(files)
}

/// Write a new file; keys readable by their owner only.
fn write(path: &Path, text: String, secret: bool) -> Result<()> {
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(if secret { 0o600 } else { 0o644 })
        .open(path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    f.write_all(text.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tls::Tls;

    /// The helper's files make identities the gateway's own check accepts,
    /// and a gateway's key does not fit another's certificate.
    #[test]
    fn written_certificates_pass_the_gateways_check() {
        let dir = std::env::temp_dir().join(format!("sprout-certs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let req = CertsRequest {
            dir: dir.clone(),
            hosts: vec!["localhost".into(), "127.0.0.1".into()],
            gateways: vec!["gateway-a".into(), "gateway-b".into()],
            viewer: "viewer".into(),
            days: 30,
        };
        let files = write_certs(&req).unwrap();
        assert_eq!(files.len(), 8);
        let tls = |cert: &str, key: &str| Tls {
            cert: dir.join(cert),
            key: dir.join(key),
            ca: dir.join("ca.pem"),
            peers: vec!["gateway-b".into()],
        };
        for n in ["gateway-a", "gateway-b", "viewer"] {
            tls(&format!("{n}.pem"), &format!("{n}-key.pem"))
                .check()
                .unwrap();
        }
        let e = tls("gateway-a.pem", "gateway-b-key.pem")
            .check()
            .unwrap_err();
        assert!(e.to_string().contains("does not match"), "{e}");
        let e = write_certs(&req).unwrap_err();
        assert!(e.to_string().contains("never overwritten"), "{e}");
        let mode = std::os::unix::fs::PermissionsExt::mode(
            &std::fs::metadata(dir.join("viewer-key.pem"))
                .unwrap()
                .permissions(),
        );
        assert_eq!(mode & 0o777, 0o600);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
