//! The run record: `runs/<id>/events.jsonl` (every command, reply, event, node state change and
//! agent state change, one JSON object a line) and `summary.json`, rewritten at every node
//! change and at the end, also when the run fails. Agent events also carry `t_run_s`: when
//! they happened on this computer's clock (from the agent's clock and its estimated offset),
//! seconds since the record started, so one timeline spans every computer.
//!
//! The record proves itself ([`chain`] checks it, `orchestrator verify`):
//! - **Hash chain.** Each line carries `prev`, the SHA-256 (hex) of the previous line's bytes
//!   (the first line: 64 zeros). `summary.json` carries `record_chain`: the number of lines and
//!   the hash of the last one.
//! - **A summary at every node change.** [`Record::progress`] logs the run so far as a
//!   `progress` line and writes it as `summary.json` (`"outcome": "running"`), so a crashed
//!   orchestrator leaves the last true summary; the final one replaces it at the end.
//! - **Durable.** Lines of the sampled streams ([`BATCHED`]: agent states, object poses, liquid,
//!   strokes) are flushed to the kernel. Every other line (node changes, commands, replies,
//!   agent events, the run's start and end) is also synced to the disk (`fdatasync`) before
//!   [`Record::log`] returns. `summary.json` is written to a temporary file, synced and renamed.
//! - **Self-describing.** Before anything moves, [`Record::snapshot`] copies every file the run
//!   was planned from into `snapshot/` (the deployment with its token redacted) and logs a
//!   `snapshot` line (in the chain) with each copy's hash, the orchestrator's version, the
//!   command line, who ran it and the configuration fingerprints the agents were checked
//!   against.
//! - **Never a record with a hole.** A line that cannot be written (disk full, permission, I/O
//!   error) sets [`Record::failed`]. The run loop turns that into an abort to a safe hold, and
//!   no later line is written (a chain with a missing line would not verify anyway).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use serde::Serialize;
use sha2::{Digest, Sha256};

pub mod chain;
pub mod compare;
pub mod sign;

/// Record kinds written at a sampled rate: flushed, not synced, line by line.
pub const BATCHED: [&str; 4] = ["state", "objects", "liquid", "stroke"];

/// The hash before the first line.
pub const GENESIS: &str = "0000000000000000000000000000000000000000000000000000000000000000";

pub struct Record {
    pub dir: PathBuf,
    /// The run's id (the record folder's name).
    pub run: String,
    inner: Mutex<Inner>,
    /// Signs the chain head every summary names (`signature.json`), if the run has a key.
    signer: Option<sign::Signer>,
    start: Instant,
    /// This computer's clock at `start` (UNIX s).
    pub start_unix: f64,
}

struct Inner {
    file: BufWriter<File>,
    /// Hash of the last line written (hex).
    head: String,
    lines: u64,
    /// Why the record stopped being written, if it did.
    failed: Option<String>,
    /// The summary has been written: the chain is closed, later lines are dropped.
    closed: bool,
}

/// The chain's end, as the summary carries it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, serde::Deserialize)]
pub struct ChainHead {
    pub lines: u64,
    pub head: String,
}

/// SHA-256 of `bytes`, hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

impl Record {
    pub fn create(root: &Path, run: &str) -> std::io::Result<Record> {
        let dir = root.join(run);
        std::fs::create_dir_all(&dir)?;
        let file = File::create(dir.join("events.jsonl"))?;
        Ok(Record {
            dir,
            run: run.to_string(),
            signer: None,
            inner: Mutex::new(Inner {
                file: BufWriter::new(file),
                head: GENESIS.to_string(),
                lines: 0,
                failed: None,
                closed: false,
            }),
            start: Instant::now(),
            start_unix: hand_agent::agent::clock_s(),
        })
    }

    /// Signs every summary's chain head with `signer` (see [`sign`]).
    pub fn with_signer(mut self, signer: Option<sign::Signer>) -> Record {
        self.signer = signer;
        self
    }

    fn inner(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Appends `{"t_wall_s": .., "what": .., "data": .., "prev": ..}`, flushed (and synced,
    /// unless `what` is [`BATCHED`]).
    pub fn log<T: Serialize>(&self, what: &str, data: &T) {
        self.log_at(what, data, None)
    }

    /// [`Record::log`] with the time it happened on this computer's clock (UNIX s), if known.
    pub fn log_at<T: Serialize>(&self, what: &str, data: &T, at_unix: Option<f64>) {
        let mut inner = self.inner();
        if inner.failed.is_some() || inner.closed {
            return;
        }
        let mut line = serde_json::json!({
            "t_wall_s": self.start.elapsed().as_secs_f64(),
            "what": what,
            "data": data,
        });
        if let Some(t) = at_unix {
            line["t_run_s"] = serde_json::json!(t - self.start_unix);
        }
        line["prev"] = serde_json::json!(inner.head);
        let mut text = line.to_string();
        text.push('\n');
        let sync = !BATCHED.contains(&what);
        let written = (|| {
            // One write of the whole line: a crash leaves it whole or not at all, as far as
            // the kernel can (a line torn anyway is named by `verify`).
            inner.file.write_all(text.as_bytes())?;
            inner.file.flush()?;
            if sync {
                inner.file.get_ref().sync_data()?;
            }
            std::io::Result::Ok(())
        })();
        match written {
            Ok(()) => {
                inner.head = sha256_hex(text.trim_end_matches('\n').as_bytes());
                inner.lines += 1;
            }
            Err(e) => {
                let why = format!(
                    "{}: line {} (`{what}`) could not be written: {e}",
                    self.dir.join("events.jsonl").display(),
                    inner.lines + 1
                );
                let _ = writeln!(std::io::stderr(), "orchestrator: RUN RECORD FAILED: {why}");
                inner.failed = Some(why);
            }
        }
    }

    /// Why the record can no longer be written, if so: the run must not go on unrecorded.
    pub fn failed(&self) -> Option<String> {
        self.inner().failed.clone()
    }

    /// The chain so far.
    pub fn head(&self) -> ChainHead {
        let i = self.inner();
        ChainHead {
            lines: i.lines,
            head: i.head.clone(),
        }
    }

    /// The run so far, at a node change: logs it as a `progress` line and writes it as
    /// `summary.json` (with `record_chain` naming that line), so a crash leaves the last true
    /// summary, which `verify` checks against its line. A summary that cannot be written fails
    /// the record (the run aborts to a hold). Nothing once the chain is closed.
    pub fn progress<T: Serialize>(&self, s: &T) {
        if self.inner().closed {
            return;
        }
        self.log("progress", s);
        if self.failed().is_some() {
            return;
        }
        if let Err(e) = self.write_summary(s) {
            let why = format!(
                "{}: the interim summary could not be written: {e}",
                self.dir.join("summary.json").display()
            );
            let _ = writeln!(std::io::stderr(), "orchestrator: RUN RECORD FAILED: {why}");
            self.inner().failed = Some(why);
        }
    }

    /// Writes `summary.json` (`s` with `record_chain` added, and `record_failed` if the record
    /// stopped) atomically: a temporary file, synced, then renamed over the old one. This
    /// closes the chain: later lines are not written.
    pub fn summary<T: Serialize>(&self, s: &T) -> std::io::Result<()> {
        self.inner().closed = true;
        self.write_summary(s)
    }

    fn write_summary<T: Serialize>(&self, s: &T) -> std::io::Result<()> {
        let mut v = serde_json::to_value(s)?;
        if let Some(o) = v.as_object_mut() {
            o.insert("record_chain".into(), serde_json::to_value(self.head())?);
            if let Some(f) = self.failed() {
                o.insert("record_failed".into(), serde_json::json!(f));
            }
        }
        self.write_atomic("summary.json", &serde_json::to_vec_pretty(&v)?)?;
        if let Some(signer) = &self.signer {
            let sig = signer
                .sign(&self.run, &self.head())
                .map_err(std::io::Error::other)?;
            self.write_atomic("signature.json", &serde_json::to_vec_pretty(&sig)?)?;
        }
        Ok(())
    }

    /// Writes `name` in the record's folder: a temporary file, synced, then renamed.
    fn write_atomic(&self, name: &str, bytes: &[u8]) -> std::io::Result<()> {
        let tmp = self.dir.join(format!(".{name}.tmp"));
        let written = (|| {
            let mut f = File::create(&tmp)?;
            f.write_all(bytes)?;
            f.sync_all()?;
            std::fs::rename(&tmp, self.dir.join(name))
        })();
        if written.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        written
    }
}

/// One file for the snapshot: the name it gets under `snapshot/`, where it is now, and whether
/// its secrets are redacted (a deployment's `token`).
#[derive(Debug, Clone)]
pub struct SnapshotFile {
    pub name: String,
    pub source: PathBuf,
    pub redact: bool,
}

/// A deployment file with its `token = "..."` replaced (the TLS files, the token file and the
/// record key are named by path only).
pub fn redact(text: &str) -> String {
    text.lines()
        .map(|l| {
            let key = l.split_once('=').map(|(k, _)| k.trim());
            if key == Some("token") {
                "token = \"<redacted>\"".to_string()
            } else {
                l.to_string()
            }
        })
        .map(|l| l + "\n")
        .collect()
}

impl Record {
    /// Copies `files` into `snapshot/` and logs the `snapshot` line: `{"files": {name: sha256},
    /// ..about}`. An unreadable or unwritable file is an error: a run must not start without
    /// the record of what it was planned from.
    pub fn snapshot(
        &self,
        files: &[SnapshotFile],
        about: serde_json::Value,
    ) -> std::io::Result<()> {
        let dir = self.dir.join("snapshot");
        std::fs::create_dir_all(&dir)?;
        let mut hashes = serde_json::Map::new();
        for f in files {
            let bytes = std::fs::read(&f.source).map_err(|e| {
                std::io::Error::new(e.kind(), format!("{}: {e}", f.source.display()))
            })?;
            let bytes = if f.redact {
                redact(&String::from_utf8_lossy(&bytes)).into_bytes()
            } else {
                bytes
            };
            let to = dir.join(&f.name);
            if let Some(parent) = to.parent() {
                std::fs::create_dir_all(parent)?;
            }
            std::fs::write(&to, &bytes)?;
            hashes.insert(f.name.clone(), serde_json::json!(sha256_hex(&bytes)));
        }
        let mut manifest = serde_json::json!({ "files": hashes });
        if let (Some(m), Some(a)) = (manifest.as_object_mut(), about.as_object()) {
            for (k, v) in a {
                m.insert(k.clone(), v.clone());
            }
        }
        self.log("snapshot", &manifest);
        match self.failed() {
            Some(why) => Err(std::io::Error::other(why)),
            None => Ok(()),
        }
    }
}
