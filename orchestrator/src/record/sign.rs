//! Signed records: the chain head a summary names, signed with an Ed25519 key kept outside
//! `runs/` (made by `orchestrator certs --record-key`, or named by the deployment's
//! `record_key` or `--record-key`). Every time `summary.json` is written, `signature.json`
//! beside it says which key signed which head:
//!
//! `{"algorithm": "ed25519", "key": <hex public key>, "key_id": "ed25519:<first 16 hex of its
//! SHA-256>", "run": …, "lines": …, "head": …, "signature": <hex>}`
//!
//! over `cartesian/v1 record`, NUL, run, NUL, lines, NUL, head. A hash chain alone detects
//! accidents and truncation; only a signature by a key the writer of `runs/` does not hold
//! detects a rewrite, and only if the reader checks it against the key they trust
//! (`orchestrator verify --key`).

use std::path::Path;

use rcgen::{KeyPair, SigningKey, PKCS_ED25519};
use serde::{Deserialize, Serialize};

use super::ChainHead;

const LABEL: &str = "cartesian/v1 record";

/// What `signature.json` holds.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Signature {
    pub algorithm: String,
    pub key: String,
    pub key_id: String,
    pub run: String,
    pub lines: u64,
    pub head: String,
    pub signature: String,
}

/// Why a key could not be had or a signature does not hold.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SignError {
    #[error("{0}")]
    Key(String),
    #[error("{0}")]
    Bad(String),
}

/// The message signed for a head.
fn message(run: &str, head: &ChainHead) -> Vec<u8> {
    format!("{LABEL}\0{run}\0{}\0{}", head.lines, head.head).into_bytes()
}

/// A key's id: `ed25519:` and the first 16 hex digits of the SHA-256 of its public key.
pub fn key_id(public_hex: &str) -> String {
    let raw = unhex(public_hex).unwrap_or_default();
    format!("ed25519:{}", &super::sha256_hex(&raw)[..16])
}

fn unhex(s: &str) -> Option<Vec<u8>> {
    if !s.len().is_multiple_of(2) {
        return None;
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(s.get(i..i + 2)?, 16).ok())
        .collect()
}

/// An Ed25519 signing key.
pub struct Signer {
    key: KeyPair,
}

impl std::fmt::Debug for Signer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Signer({})", self.key_id())
    }
}

impl Signer {
    /// A new key.
    pub fn generate() -> Result<Signer, SignError> {
        KeyPair::generate_for(&PKCS_ED25519)
            .map(|key| Signer { key })
            .map_err(|e| SignError::Key(format!("making an Ed25519 key: {e}")))
    }

    /// Reads a PEM (PKCS#8) Ed25519 key. A key others may read is refused.
    pub fn load(file: &Path) -> Result<Signer, SignError> {
        use std::os::unix::fs::PermissionsExt;
        let shown = file.display();
        let meta = std::fs::metadata(file).map_err(|e| SignError::Key(format!("{shown}: {e}")))?;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(SignError::Key(format!(
                "{shown}: the record key may be read by others (mode {mode:o}): `chmod 600 {shown}`"
            )));
        }
        let pem =
            std::fs::read_to_string(file).map_err(|e| SignError::Key(format!("{shown}: {e}")))?;
        let key = KeyPair::from_pem(&pem)
            .map_err(|e| SignError::Key(format!("{shown}: not a PEM private key: {e}")))?;
        if !key.is_compatible(&PKCS_ED25519) {
            return Err(SignError::Key(format!("{shown}: not an Ed25519 key")));
        }
        Ok(Signer { key })
    }

    /// The private key as PEM (for `orchestrator certs`, written 0600).
    pub fn pem(&self) -> String {
        self.key.serialize_pem()
    }

    /// The public key, hex.
    pub fn public_hex(&self) -> String {
        protocol::secret::hex(self.key.public_key_raw())
    }

    pub fn key_id(&self) -> String {
        key_id(&self.public_hex())
    }

    /// Signs `head` of run `run`.
    pub fn sign(&self, run: &str, head: &ChainHead) -> Result<Signature, SignError> {
        let sig = self
            .key
            .sign(&message(run, head))
            .map_err(|e| SignError::Key(format!("signing: {e}")))?;
        Ok(Signature {
            algorithm: "ed25519".into(),
            key: self.public_hex(),
            key_id: self.key_id(),
            run: run.to_string(),
            lines: head.lines,
            head: head.head.clone(),
            signature: protocol::secret::hex(&sig),
        })
    }
}

/// Reads a trusted public key: a `record-key.pub` (hex), or the private key's PEM.
pub fn trusted_key(file: &Path) -> Result<String, SignError> {
    let text = std::fs::read_to_string(file)
        .map_err(|e| SignError::Key(format!("{}: {e}", file.display())))?;
    let t = text.trim();
    if t.starts_with("-----BEGIN") {
        return KeyPair::from_pem(t)
            .map(|k| protocol::secret::hex(k.public_key_raw()))
            .map_err(|e| SignError::Key(format!("{}: {e}", file.display())));
    }
    match unhex(t) {
        Some(b) if b.len() == 32 => Ok(t.to_lowercase()),
        _ => Err(SignError::Key(format!(
            "{}: not an Ed25519 public key (64 hex digits) nor a PEM key",
            file.display()
        ))),
    }
}

/// Checks a signature (pure): that it signs `head` of `run` and that its signature holds under
/// its key, and, with `trusted`, that its key is that one. Returns the key's id.
pub fn check(
    sig: &Signature,
    run: &str,
    head: &ChainHead,
    trusted: Option<&str>,
) -> Result<String, SignError> {
    if sig.algorithm != "ed25519" {
        return Err(SignError::Bad(format!(
            "signature.json: unknown algorithm {:?}",
            sig.algorithm
        )));
    }
    if sig.run != run || sig.lines != head.lines || sig.head != head.head {
        return Err(SignError::Bad(format!(
            "signature.json signs run {:?} at line {} (head {}), but summary.json names line {} (head {})",
            sig.run, sig.lines, sig.head, head.lines, head.head
        )));
    }
    let (Some(key), Some(s)) = (unhex(&sig.key), unhex(&sig.signature)) else {
        return Err(SignError::Bad(
            "signature.json: key or signature is not hex".into(),
        ));
    };
    ring::signature::UnparsedPublicKey::new(&ring::signature::ED25519, &key)
        .verify(&message(run, head), &s)
        .map_err(|_| {
            SignError::Bad(format!(
                "signature.json: the signature does not hold under key {} (the record or the signature was edited)",
                key_id(&sig.key)
            ))
        })?;
    if let Some(t) = trusted {
        if !protocol::secret::ct_eq(t.as_bytes(), sig.key.to_lowercase().as_bytes()) {
            return Err(SignError::Bad(format!(
                "signed by key {}, not by the key you trust ({}): re-signed by someone else",
                key_id(&sig.key),
                key_id(t)
            )));
        }
    }
    Ok(key_id(&sig.key))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_signature_holds_only_for_its_head_and_its_key() {
        let k = Signer::generate().unwrap();
        let head = ChainHead {
            lines: 12,
            head: "ab".repeat(32),
        };
        let s = k.sign("r1", &head).unwrap();
        assert_eq!(check(&s, "r1", &head, None).unwrap(), k.key_id());
        assert!(check(&s, "r1", &head, Some(&k.public_hex())).is_ok());
        // Another head, run, or an edited signature.
        let other = ChainHead {
            lines: 13,
            ..head.clone()
        };
        assert!(check(&s, "r1", &other, None).is_err());
        assert!(check(&s, "r2", &head, None).is_err());
        let mut edited = s.clone();
        edited.lines = 13;
        assert!(check(&edited, "r1", &other, None)
            .unwrap_err()
            .to_string()
            .contains("does not hold"));
        // Re-signed with another key: holds, but not under the trusted one.
        let mallory = Signer::generate().unwrap().sign("r1", &head).unwrap();
        assert!(check(&mallory, "r1", &head, None).is_ok());
        let e = check(&mallory, "r1", &head, Some(&k.public_hex())).unwrap_err();
        assert!(e.to_string().contains("not by the key you trust"), "{e}");
        // The PEM round-trips.
        let dir = std::env::temp_dir().join(format!("sign-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("k.pem");
        std::fs::write(&f, k.pem()).unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert!(Signer::load(&f)
            .unwrap_err()
            .to_string()
            .contains("chmod 600"));
        std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(Signer::load(&f).unwrap().public_hex(), k.public_hex());
        assert_eq!(trusted_key(&f).unwrap(), k.public_hex());
        let _ = std::fs::remove_dir_all(dir);
    }
}
