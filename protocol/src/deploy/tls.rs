//! Certificate checks made before any session opens: the files exist and parse, the key is the
//! certificate's, the certificate was issued by the deployment's CA, it names the role as its
//! common name, and it is valid now. zenoh would refuse most of these at the handshake, but
//! late and with a message about a socket; here each is one line naming the file.

//!
//! Behind the `tls` feature (x509-parser, rcgen, ring): the pure crates built alone go without.

use std::path::{Path, PathBuf};

use thiserror::Error;
use x509_parser::certificate::X509Certificate;
use x509_parser::pem::Pem;

pub use super::TlsFiles;

#[derive(Debug, Error, PartialEq)]
pub enum TlsError {
    #[error("{0}: cannot read: {1}")]
    Read(PathBuf, String),
    #[error("{0}: not a PEM certificate: {1}")]
    NotACertificate(PathBuf, String),
    #[error("{0}: not a PEM private key: {1}")]
    NotAKey(PathBuf, String),
    #[error("{key}: this key does not match the certificate {cert}")]
    KeyMismatch { key: PathBuf, cert: PathBuf },
    #[error("{cert}: not issued by the deployment's CA {ca}")]
    WrongCa { cert: PathBuf, ca: PathBuf },
    #[error("{cert}: common name is `{found}`, but this process's role needs `{want}`")]
    WrongName {
        cert: PathBuf,
        found: String,
        want: String,
    },
    #[error("{cert}: not valid now (valid from {from} to {to})")]
    NotValidNow {
        cert: PathBuf,
        from: String,
        to: String,
    },
}

fn read(p: &Path) -> Result<Vec<u8>, TlsError> {
    std::fs::read(p).map_err(|e| TlsError::Read(p.to_path_buf(), e.to_string()))
}

fn pem_cert(p: &Path) -> Result<Pem, TlsError> {
    let bytes = read(p)?;
    let (_, pem) = x509_parser::pem::parse_x509_pem(&bytes)
        .map_err(|e| TlsError::NotACertificate(p.to_path_buf(), e.to_string()))?;
    if pem.label != "CERTIFICATE" {
        return Err(TlsError::NotACertificate(
            p.to_path_buf(),
            format!("PEM block is `{}`", pem.label),
        ));
    }
    Ok(pem)
}

fn parse<'a>(p: &Path, pem: &'a Pem) -> Result<X509Certificate<'a>, TlsError> {
    pem.parse_x509()
        .map_err(|e| TlsError::NotACertificate(p.to_path_buf(), e.to_string()))
}

/// The common name of a certificate, if it has one.
pub fn common_name(cert: &X509Certificate<'_>) -> Option<String> {
    cert.subject()
        .iter_common_name()
        .next()
        .and_then(|cn| cn.as_str().ok())
        .map(str::to_string)
}

/// Checks one process's files for the common name `want`.
/// The common name of the certificate in `files`: who this process is on the network.
pub fn subject(files: &TlsFiles) -> Result<String, TlsError> {
    let pem = pem_cert(&files.cert)?;
    let cert = parse(&files.cert, &pem)?;
    common_name(&cert)
        .ok_or_else(|| TlsError::NotACertificate(files.cert.clone(), "no common name".into()))
}

/// Checks a role's files: the CA and the certificate parse, the key is the certificate's, the
/// certificate names `want`, and both are valid at `now_unix` (seconds since 1970; the caller's
/// clock: this crate reads none).
pub fn check(files: &TlsFiles, want: &str, now_unix: i64) -> Result<(), TlsError> {
    let ca_pem = pem_cert(&files.ca)?;
    let ca = parse(&files.ca, &ca_pem)?;
    let pem = pem_cert(&files.cert)?;
    let cert = parse(&files.cert, &pem)?;
    let key_text = String::from_utf8(read(&files.key)?)
        .map_err(|_| TlsError::NotAKey(files.key.clone(), "not text".into()))?;
    let key = rcgen::KeyPair::from_pem(&key_text)
        .map_err(|e| TlsError::NotAKey(files.key.clone(), e.to_string()))?;
    use rcgen::PublicKeyData;
    if key.der_bytes() != cert.public_key().subject_public_key.data.as_ref() {
        return Err(TlsError::KeyMismatch {
            key: files.key.clone(),
            cert: files.cert.clone(),
        });
    }
    if cert.verify_signature(Some(ca.public_key())).is_err() {
        return Err(TlsError::WrongCa {
            cert: files.cert.clone(),
            ca: files.ca.clone(),
        });
    }
    let found = common_name(&cert).unwrap_or_default();
    if found != want {
        return Err(TlsError::WrongName {
            cert: files.cert.clone(),
            found,
            want: want.into(),
        });
    }
    for (c, p) in [(&cert, &files.cert), (&ca, &files.ca)] {
        let v = c.validity();
        let valid = x509_parser::time::ASN1Time::from_timestamp(now_unix)
            .is_ok_and(|now| v.is_valid_at(now));
        if !valid {
            return Err(TlsError::NotValidNow {
                cert: p.clone(),
                from: v.not_before.to_string(),
                to: v.not_after.to_string(),
            });
        }
    }
    Ok(())
}
