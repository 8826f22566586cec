//! `orchestrator certs`: one CA and one certificate per role, for mutual TLS between the
//! processes of a deployment. Each certificate's common name is its role (`router`,
//! `orchestrator`, `operator`, `agent-<hand>`), which is what access control matches. Files:
//! `ca.pem`, `ca-key.pem`, and `<name>.pem` + `<name>-key.pem` per name; keys are written
//! owner-only. An existing CA in the folder is reused, so a role can be added or renewed
//! without re-issuing the others.

use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};
use thiserror::Error;
use time::{Duration, OffsetDateTime};

#[derive(Debug, Error)]
pub enum CertError {
    #[error("{0}: {1}")]
    Io(PathBuf, std::io::Error),
    #[error("certificate generation: {0}")]
    Gen(#[from] rcgen::Error),
    #[error("`{0}` is not a usable name (letters, digits, - and _ only)")]
    BadName(String),
    #[error("{0}: exists but {1} is missing: delete both or neither")]
    HalfCa(PathBuf, PathBuf),
    #[error("--days {0}: must be between -{MAX_DAYS} and {MAX_DAYS}, and not 0")]
    BadDays(i64),
    #[error("record key: {0}")]
    Key(String),
}

/// Longest validity accepted (about 100 years), either way.
pub const MAX_DAYS: i64 = 36_500;

/// What to issue.
#[derive(Debug, Clone)]
pub struct Request {
    pub out: PathBuf,
    pub names: Vec<String>,
    /// Validity from now, in days. Negative: already expired (for tests of refusal).
    pub days: i64,
}

/// Writes a file; a secret one (a private key) is made owner-only from its first byte (an old
/// one is removed first: its mode would be kept), and synced.
fn write(path: &Path, text: &str, secret: bool) -> Result<(), CertError> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let io = |e| CertError::Io(path.to_path_buf(), e);
    if !secret {
        return std::fs::write(path, text).map_err(io);
    }
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(io(e)),
        _ => {}
    }
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .map_err(io)?;
    f.write_all(text.as_bytes()).map_err(io)?;
    f.sync_all().map_err(io)
}

/// Makes the Ed25519 key that signs run records: `record-key.pem` (owner-only) and
/// `record-key.pub` (its public key, hex, for `orchestrator verify --key`). An existing key
/// is kept (records signed with it still verify against it).
pub fn record_key(out: &Path) -> Result<Vec<PathBuf>, CertError> {
    std::fs::create_dir_all(out).map_err(|e| CertError::Io(out.to_path_buf(), e))?;
    let (key, public) = (out.join("record-key.pem"), out.join("record-key.pub"));
    let signer = if key.exists() {
        crate::record::sign::Signer::load(&key).map_err(|e| CertError::Key(e.to_string()))?
    } else {
        let s =
            crate::record::sign::Signer::generate().map_err(|e| CertError::Key(e.to_string()))?;
        write(&key, &s.pem(), true)?;
        s
    };
    write(&public, &format!("{}\n", signer.public_hex()), false)?;
    Ok(vec![key, public])
}

fn dn(cn: &str) -> DistinguishedName {
    let mut d = DistinguishedName::new();
    d.push(DnType::CommonName, cn);
    d.push(DnType::OrganizationName, "Cartesian Hand deployment");
    d
}

/// Issues the certificates; returns the files written.
pub fn issue(req: &Request) -> Result<Vec<PathBuf>, CertError> {
    if req.days == 0 || !(-MAX_DAYS..=MAX_DAYS).contains(&req.days) {
        return Err(CertError::BadDays(req.days));
    }
    for n in &req.names {
        if n.is_empty()
            || !n
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(CertError::BadName(n.clone()));
        }
    }
    std::fs::create_dir_all(&req.out).map_err(|e| CertError::Io(req.out.clone(), e))?;
    let (ca_cert, ca_key) = (req.out.join("ca.pem"), req.out.join("ca-key.pem"));
    let mut written = vec![];
    let now = OffsetDateTime::now_utc();
    let issuer = match (ca_cert.exists(), ca_key.exists()) {
        (true, true) => {
            let read = |p: &Path| {
                std::fs::read_to_string(p).map_err(|e| CertError::Io(p.to_path_buf(), e))
            };
            let key = KeyPair::from_pem(&read(&ca_key)?)?;
            Issuer::from_ca_cert_pem(&read(&ca_cert)?, key)?
        }
        (false, false) => {
            let key = KeyPair::generate()?;
            let mut p = CertificateParams::new(Vec::<String>::new())?;
            p.distinguished_name = dn("cartesian-hand-ca");
            p.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
            p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
            p.not_before = now - Duration::hours(1);
            p.not_after = now + Duration::days(3650);
            let cert = p.self_signed(&key)?;
            write(&ca_cert, &cert.pem(), false)?;
            write(&ca_key, &key.serialize_pem(), true)?;
            written.extend([ca_cert.clone(), ca_key.clone()]);
            Issuer::new(p, key)
        }
        (true, false) => return Err(CertError::HalfCa(ca_cert, ca_key)),
        (false, true) => return Err(CertError::HalfCa(ca_key, ca_cert)),
    };
    for n in &req.names {
        let key = KeyPair::generate()?;
        // The name doubles as a DNS name, for tools that verify names.
        let mut p = CertificateParams::new(vec![n.clone()])?;
        p.distinguished_name = dn(n);
        p.key_usages = vec![
            KeyUsagePurpose::DigitalSignature,
            KeyUsagePurpose::KeyEncipherment,
        ];
        p.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        if req.days >= 0 {
            p.not_before = now - Duration::hours(1);
            p.not_after = now + Duration::days(req.days);
        } else {
            p.not_before = now + Duration::days(req.days) - Duration::days(1);
            p.not_after = now + Duration::days(req.days);
        }
        let cert = p.signed_by(&key, &issuer)?;
        let (c, k) = (
            req.out.join(format!("{n}.pem")),
            req.out.join(format!("{n}-key.pem")),
        );
        write(&c, &cert.pem(), false)?;
        write(&k, &key.serialize_pem(), true)?;
        written.extend([c, k]);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    /// This computer's clock (seconds since 1970), for the checks.
    fn now() -> i64 {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs() as i64)
    }

    use super::*;
    use protocol::deploy::{tls, TlsError, TlsFiles};

    fn files(dir: &Path, n: &str) -> TlsFiles {
        TlsFiles {
            ca: dir.join("ca.pem"),
            cert: dir.join(format!("{n}.pem")),
            key: dir.join(format!("{n}-key.pem")),
        }
    }

    #[test]
    fn issued_certificates_pass_the_checks_and_bad_ones_are_named() {
        let d = std::env::temp_dir().join(format!("certs-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let other = d.join("other");
        let req = |out: &Path, names: &[&str], days| Request {
            out: out.to_path_buf(),
            names: names.iter().map(|s| s.to_string()).collect(),
            days,
        };
        issue(&req(&d, &["orchestrator", "agent-left"], 30)).unwrap();
        tls::check(&files(&d, "orchestrator"), "orchestrator", now()).unwrap();
        tls::check(&files(&d, "agent-left"), "agent-left", now()).unwrap();
        // The CA is reused: a later role is signed by the same CA.
        issue(&req(&d, &["operator"], 30)).unwrap();
        tls::check(&files(&d, "operator"), "operator", now()).unwrap();
        // Wrong common name for the role.
        let e = tls::check(&files(&d, "operator"), "orchestrator", now()).unwrap_err();
        assert!(matches!(e, TlsError::WrongName { .. }), "{e}");
        // A key that is not the certificate's.
        let mut f = files(&d, "operator");
        f.key = d.join("orchestrator-key.pem");
        let e = tls::check(&f, "operator", now()).unwrap_err();
        assert!(matches!(e, TlsError::KeyMismatch { .. }), "{e}");
        // Another CA.
        issue(&req(&other, &["orchestrator"], 30)).unwrap();
        let mut f = files(&other, "orchestrator");
        f.ca = d.join("ca.pem");
        let e = tls::check(&f, "orchestrator", now()).unwrap_err();
        assert!(matches!(e, TlsError::WrongCa { .. }), "{e}");
        // Expired.
        issue(&req(&d, &["agent-right"], -2)).unwrap();
        let e = tls::check(&files(&d, "agent-right"), "agent-right", now()).unwrap_err();
        assert!(matches!(e, TlsError::NotValidNow { .. }), "{e}");
        // Missing file, and a key where the certificate should be.
        let e = tls::check(&files(&d, "nobody"), "nobody", now()).unwrap_err();
        assert!(matches!(e, TlsError::Read(..)), "{e}");
        let mut f = files(&d, "operator");
        f.cert = d.join("operator-key.pem");
        let e = tls::check(&f, "operator", now()).unwrap_err();
        assert!(matches!(e, TlsError::NotACertificate(..)), "{e}");
        assert!(matches!(
            issue(&req(&d, &["a b"], 1)),
            Err(CertError::BadName(_))
        ));
        for days in [0, i64::MAX, i64::MIN, MAX_DAYS + 1, -MAX_DAYS - 1] {
            assert!(
                matches!(issue(&req(&d, &["ok"], days)), Err(CertError::BadDays(_))),
                "{days}"
            );
        }
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn private_keys_are_owner_only_from_their_first_byte() {
        use std::os::unix::fs::PermissionsExt;
        let d = std::env::temp_dir().join(format!("certs-mode-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        // An old key file that others could read is replaced, not rewritten in place.
        let old = d.join("operator-key.pem");
        std::fs::write(&old, "old").unwrap();
        std::fs::set_permissions(&old, std::fs::Permissions::from_mode(0o644)).unwrap();
        // The umask cannot widen it either.
        let files = issue(&Request {
            out: d.clone(),
            names: vec!["operator".into()],
            days: 30,
        })
        .unwrap();
        let mut keys = record_key(&d).unwrap();
        keys.extend(files);
        for f in keys {
            let mode = std::fs::metadata(&f).unwrap().permissions().mode() & 0o777;
            let name = f.file_name().unwrap().to_string_lossy().to_string();
            if name.ends_with("-key.pem") || name == "record-key.pem" {
                assert_eq!(mode, 0o600, "{name}");
            }
        }
        // The record key is kept on a second call, and its public half matches.
        let pubkey = std::fs::read_to_string(d.join("record-key.pub")).unwrap();
        record_key(&d).unwrap();
        assert_eq!(
            std::fs::read_to_string(d.join("record-key.pub")).unwrap(),
            pubkey
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
