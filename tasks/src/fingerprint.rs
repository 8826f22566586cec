//! Configuration fingerprints: sha256 of each file a process loaded to plan or run a hand (the
//! hand file, and every procedure and object file of the library). Agents report theirs at
//! discovery; the orchestrator refuses to run when one differs from what it predicted with,
//! naming the hand and the file.

use std::collections::BTreeMap;
use std::path::Path;

use sha2::{Digest, Sha256};

use crate::config::ConfigError;

/// The key of the hand file in a fingerprint (its path may differ between computers).
pub const HAND: &str = "hand";
/// The key of the embodiment file in an arm agent's fingerprint.
pub const EMBODIMENT: &str = "embodiment";

/// The sha256 of one file (hex).
pub fn hash(file: &Path) -> Result<String, ConfigError> {
    let bytes = std::fs::read(file).map_err(|source| ConfigError::Io {
        file: file.to_path_buf(),
        source,
    })?;
    Ok(format!("{:x}", Sha256::digest(&bytes)))
}

/// `{"hand": sha, "objects/x.toml": sha, "procedures/y.toml": sha, ...}`.
pub fn fingerprint(
    config_dir: &Path,
    hand_file: &Path,
) -> Result<BTreeMap<String, String>, ConfigError> {
    let mut m = BTreeMap::new();
    m.insert(HAND.to_string(), hash(hand_file)?);
    for sub in ["procedures", "objects"] {
        for f in crate::object::toml_files(&config_dir.join(sub))? {
            let name = f.file_name().map(|n| n.to_string_lossy().to_string());
            m.insert(format!("{sub}/{}", name.unwrap_or_default()), hash(&f)?);
        }
    }
    Ok(m)
}

/// The files whose hashes differ between `expected` (the orchestrator's) and `got` (an
/// agent's), with why: "differs", "only on the agent", "missing on the agent".
pub fn differences(
    expected: &BTreeMap<String, String>,
    got: &BTreeMap<String, String>,
) -> Vec<(String, &'static str)> {
    let mut d = vec![];
    for (k, v) in expected {
        match got.get(k) {
            Some(g) if g == v => {}
            Some(_) => d.push((k.clone(), "differs")),
            None => d.push((k.clone(), "missing on the agent")),
        }
    }
    for k in got.keys() {
        if !expected.contains_key(k) {
            d.push((k.clone(), "only on the agent"));
        }
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_library_fingerprints_and_a_change_is_named() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let a = fingerprint(&root, &root.join("hands/left.toml")).unwrap();
        assert!(a.len() > 30, "{}", a.len());
        assert!(differences(&a, &a).is_empty());
        let mut b = a.clone();
        let k = b
            .keys()
            .find(|k| k.starts_with("objects/"))
            .unwrap()
            .clone();
        b.insert(k.clone(), "0".into());
        b.remove(HAND);
        b.insert("objects/extra.toml".into(), "1".into());
        let d = differences(&a, &b);
        assert!(d.contains(&(k, "differs")), "{d:?}");
        assert!(
            d.contains(&(HAND.to_string(), "missing on the agent")),
            "{d:?}"
        );
        assert!(
            d.contains(&("objects/extra.toml".to_string(), "only on the agent")),
            "{d:?}"
        );
    }
}
