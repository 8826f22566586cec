//! Secrets and proofs on the wire: constant-time comparison, HMAC-SHA256 tags over a message's
//! fields, and fresh random secrets.
//!
//! A tag is computed over the fields joined by a NUL byte, after a domain label that says what
//! the message is (`cartesian/v1 heartbeat`), so a tag for one kind of message never verifies
//! another. Nothing here logs or formats a secret: [`Secret`]'s `Debug` says `<redacted>`.

use hmac::{Hmac, Mac};
use sha2::Sha256;

type HmacSha256 = Hmac<Sha256>;

/// A secret string (a deployment token, a run's secret). Its `Debug` never shows it.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(String);

impl Secret {
    pub fn new(s: impl Into<String>) -> Secret {
        Secret(s.into())
    }
    /// The secret itself: only for sending it inside a protected message or keying a MAC.
    pub fn expose(&self) -> &str {
        &self.0
    }
    /// Whether `given` is this secret (constant time in the secret's length).
    pub fn matches(&self, given: &str) -> bool {
        ct_eq(self.0.as_bytes(), given.as_bytes())
    }
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Secret(<redacted>)")
    }
}

/// Constant-time equality: the time taken depends on the lengths only, never on where the
/// first difference is.
pub fn ct_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    let mut d = 0u8;
    for (x, y) in a.iter().zip(b) {
        d |= x ^ y;
    }
    // `black_box` keeps the optimiser from turning the fold into an early exit.
    std::hint::black_box(d) == 0
}

/// HMAC-SHA256 of `label` and `fields` (NUL-separated) keyed with `key`, as lowercase hex.
pub fn tag(key: &str, label: &str, fields: &[&str]) -> String {
    hex(&raw_tag(key, label, fields))
}

fn raw_tag(key: &str, label: &str, fields: &[&str]) -> Vec<u8> {
    // HMAC takes keys of any length: new_from_slice cannot fail.
    let mut m = match HmacSha256::new_from_slice(key.as_bytes()) {
        Ok(m) => m,
        Err(_) => return vec![],
    };
    m.update(label.as_bytes());
    for f in fields {
        m.update(&[0]);
        m.update(f.as_bytes());
    }
    m.finalize().into_bytes().to_vec()
}

/// Whether `given` (hex) is the tag of `label` and `fields` under `key`, in constant time.
pub fn verify(key: &str, label: &str, fields: &[&str], given: &str) -> bool {
    let want = tag(key, label, fields);
    ct_eq(want.as_bytes(), given.as_bytes())
}

/// Lowercase hex of `b`.
pub fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// `n` random bytes from the operating system, as hex (a run's secret, a view's token).
pub fn random_hex(n: usize) -> std::io::Result<String> {
    use std::io::Read;
    let mut b = vec![0u8; n];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut b)?;
    Ok(hex(&b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_verify_only_their_own_fields_key_and_label() {
        let t = tag("k", "hb", &["run", "7", "running"]);
        assert_eq!(t.len(), 64);
        assert!(verify("k", "hb", &["run", "7", "running"], &t));
        assert!(!verify("k2", "hb", &["run", "7", "running"], &t));
        assert!(!verify("k", "rc", &["run", "7", "running"], &t));
        assert!(!verify("k", "hb", &["run", "8", "running"], &t));
        // Fields cannot be shifted across the separator.
        assert!(!verify("k", "hb", &["run7", "", "running"], &t));
        assert!(!verify("k", "hb", &["run", "7", "running"], &t[..63]));
        assert!(!verify("k", "hb", &["run", "7", "running"], ""));
        // RFC 4231 test case 2.
        let mut m = HmacSha256::new_from_slice(b"Jefe").unwrap();
        m.update(b"what do ya want for nothing?");
        assert_eq!(
            hex(&m.finalize().into_bytes()),
            "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843"
        );
    }

    #[test]
    fn secrets_compare_in_constant_time_and_never_print() {
        assert!(ct_eq(b"abc", b"abc"));
        assert!(!ct_eq(b"abc", b"abd"));
        assert!(!ct_eq(b"abc", b"ab"));
        let s = Secret::new("hunter2");
        assert!(s.matches("hunter2") && !s.matches("hunter3") && !s.matches(""));
        assert!(!format!("{s:?}").contains("hunter2"));
        let r = random_hex(32).unwrap();
        assert_eq!(r.len(), 64);
        assert_ne!(r, random_hex(32).unwrap());
    }
}
