//! The e-stop latch kept across a restart: one small file per agent,
//! `<state dir>/<kind>-<name>.estop`, holding why it latched. It is written when an e-stop
//! latches and removed by an accepted `reset` ([`crate::supervisor::Action::Latch`]); an agent
//! that finds it at start starts latched (`Settings::latched`), so a crash and a restart do not
//! undo an e-stop.

use std::path::{Path, PathBuf};

/// The most of a latch file's text that is kept as its reason.
const MAX_REASON: usize = 500;

/// A latch file that could not be read or written.
#[derive(Debug, thiserror::Error)]
#[error("{}: {source} (the e-stop latch file)", path.display())]
pub struct LatchError {
    pub path: PathBuf,
    pub source: std::io::Error,
}

/// The latch file of the `kind` agent `name` under `dir`.
pub fn file(dir: &Path, kind: &str, name: &str) -> PathBuf {
    dir.join(format!("{kind}-{name}.estop"))
}

/// The latch kept in `path`, if any (no file: none). A file that is there but cannot be read
/// is an error: the agent cannot tell whether it was e-stopped, and does not start.
pub fn load(path: &Path) -> Result<Option<String>, LatchError> {
    match std::fs::read(path) {
        Ok(bytes) => {
            let text = String::from_utf8_lossy(&bytes);
            let why: String = text.trim().chars().take(MAX_REASON).collect();
            Ok(Some(if why.is_empty() {
                "e-stop (no reason kept)".into()
            } else {
                why
            }))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(LatchError {
            path: path.to_path_buf(),
            source,
        }),
    }
}

/// Keeps `latch` in `path` (written whole, then renamed into place), or removes the file.
pub fn store(path: &Path, latch: Option<&str>) -> Result<(), LatchError> {
    let err = |source| LatchError {
        path: path.to_path_buf(),
        source,
    };
    match latch {
        Some(why) => {
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir).map_err(err)?;
            }
            let tmp = path.with_extension("estop.tmp");
            std::fs::write(&tmp, why.as_bytes()).map_err(err)?;
            std::fs::rename(&tmp, path).map_err(err)
        }
        None => match std::fs::remove_file(path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(err(e)),
            _ => Ok(()),
        },
    }
}

/// At an agent's start: its latch file under `state_dir` and the latch kept there. With no
/// state folder the latch lives in memory only, which the agent says at start.
pub fn at_start(
    state_dir: Option<&Path>,
    kind: &str,
    name: &str,
) -> Result<(Option<PathBuf>, Option<String>), LatchError> {
    let Some(dir) = state_dir else {
        tracing::info!(
            "{kind} `{name}`: no --state-dir: an e-stop's latch lives in this process only (a \
             restarted agent would not know of it)"
        );
        return Ok((None, None));
    };
    let f = file(dir, kind, name);
    let latched = load(&f)?;
    if let Some(why) = &latched {
        tracing::warn!(
            "{kind} `{name}`: starting e-stopped ({why}, kept in {}): motion is refused until a \
             reset",
            f.display()
        );
    }
    Ok((Some(f), latched))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_latch_is_kept_found_and_cleared() {
        let dir = std::env::temp_dir().join(format!("latch-test-{}", std::process::id()));
        let f = file(&dir, "hand", "left");
        assert_eq!(load(&f).unwrap(), None);
        store(&f, Some("e-stop: operator")).unwrap();
        assert_eq!(load(&f).unwrap().as_deref(), Some("e-stop: operator"));
        store(&f, None).unwrap();
        assert_eq!(load(&f).unwrap(), None);
        store(&f, None).unwrap();
        // An empty or odd file still latches.
        std::fs::write(&f, b"\xff\n").unwrap();
        assert!(load(&f).unwrap().is_some());
        std::fs::write(&f, b"").unwrap();
        assert_eq!(
            load(&f).unwrap().as_deref(),
            Some("e-stop (no reason kept)")
        );
        // A latch file that cannot be read (here: a folder) is an error, not "no latch".
        std::fs::remove_file(&f).unwrap();
        std::fs::create_dir_all(&f).unwrap();
        assert!(load(&f).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
