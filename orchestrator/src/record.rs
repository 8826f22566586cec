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
//! - **Durable, off the run loop.** [`Record::log`] chains a line and queues it; the record's
//!   own writer thread writes them in order. Lines of the sampled streams ([`BATCHED`]: agent
//!   states, object poses, liquid, strokes) are flushed to the kernel. Every other line (node
//!   changes, commands, replies, agent events, the run's start and end) is also synced to the
//!   disk (`fdatasync`, gathered while lines keep coming) before any summary naming it is
//!   written. `summary.json` is written to a temporary file, synced and renamed. Nothing that
//!   moves a robot waits on the disk: on a busy disk one fsync can take seconds.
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
use std::sync::{mpsc, Arc, Mutex};
use std::time::Instant;

use serde::Serialize;
use sha2::{Digest, Sha256};

pub mod chain;
pub mod compare;
pub mod sign;

/// Record kinds written at a sampled rate: flushed, not synced, line by line.
pub const BATCHED: [&str; 5] = ["state", "objects", "liquid", "stroke", "cell"];

/// The hash before the first line.
pub const GENESIS: &str = "0000000000000000000000000000000000000000000000000000000000000000";

pub struct Record {
    pub dir: PathBuf,
    /// The run's id (the record folder's name).
    pub run: String,
    inner: Mutex<Inner>,
    /// Why the record stopped being written, if it did (set by the writer thread).
    failed: Arc<Mutex<Option<String>>>,
    writer: Mutex<Option<std::thread::JoinHandle<()>>>,
    start: Instant,
    /// This computer's clock at `start` (UNIX s).
    pub start_unix: f64,
}

/// The caller's side of the chain: the hash of the last line queued.
struct Inner {
    head: String,
    /// The writer thread's mailbox (gone once the record is dropped).
    jobs: Option<mpsc::Sender<Job>>,
    /// The summary has been written: the chain is closed, later lines are dropped.
    closed: bool,
}

/// Work for the writer thread, done in order.
enum Job {
    /// A line (its text ends in `\n`), synced unless it is of a [`BATCHED`] kind.
    Line {
        text: String,
        /// The line's hash (its text without the `\n`).
        hash: String,
        what: String,
        sync: bool,
    },
    /// `summary.json` from this value, with `record_chain` (the lines written so far) added;
    /// the result goes to `done` if there is one.
    Summary {
        value: serde_json::Value,
        done: Option<mpsc::Sender<std::io::Result<()>>>,
    },
    /// Answers once everything before it is written (and synced).
    Flush(mpsc::Sender<()>),
    /// A line for the terminal, printed once everything before it is on disk.
    Say(String),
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

/// The writer thread's side: the file, the chain as written, and the signer.
struct Writer {
    dir: PathBuf,
    run: String,
    file: BufWriter<File>,
    /// The lines written (flushed, and synced where asked), and the hash of the last.
    written: ChainHead,
    unsynced: bool,
    failed: Arc<Mutex<Option<String>>>,
    signer: Option<sign::Signer>,
}

impl Writer {
    fn failed(&self) -> Option<String> {
        self.failed
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    fn fail(&self, why: String) {
        let _ = writeln!(std::io::stderr(), "orchestrator: RUN RECORD FAILED: {why}");
        let mut f = self.failed.lock().unwrap_or_else(|e| e.into_inner());
        f.get_or_insert(why);
    }

    /// Does the jobs in order until the record is dropped. Syncs of lines that ask for it are
    /// gathered: one `fdatasync` once the mailbox is empty, and always before a summary (which
    /// names those lines) or a flush answer.
    fn run(mut self, jobs: mpsc::Receiver<Job>) {
        loop {
            let job = match jobs.try_recv() {
                Ok(j) => j,
                Err(mpsc::TryRecvError::Empty) => {
                    self.sync();
                    match jobs.recv() {
                        Ok(j) => j,
                        Err(_) => break,
                    }
                }
                Err(mpsc::TryRecvError::Disconnected) => break,
            };
            match job {
                Job::Line {
                    text,
                    hash,
                    what,
                    sync,
                } => self.line(&text, hash, &what, sync),
                Job::Summary { value, done } => {
                    self.sync();
                    let r = self.summary(value);
                    if let Err(e) = &r {
                        self.fail(format!(
                            "{}: the summary could not be written: {e}",
                            self.dir.join("summary.json").display()
                        ));
                    }
                    if let Some(done) = done {
                        let _ = done.send(r);
                    }
                }
                Job::Flush(done) => {
                    self.sync();
                    let _ = done.send(());
                }
                Job::Say(text) => {
                    self.sync();
                    // A closed stdout (a dropped terminal, a reader gone) must not end the run.
                    let _ = writeln!(std::io::stdout().lock(), "{text}");
                }
            }
        }
        self.sync();
    }

    fn line(&mut self, text: &str, hash: String, what: &str, sync: bool) {
        if self.failed().is_some() {
            return;
        }
        // One write of the whole line: a crash leaves it whole or not at all, as far as the
        // kernel can (a line torn anyway is named by `verify`).
        let written = self
            .file
            .write_all(text.as_bytes())
            .and_then(|()| self.file.flush());
        match written {
            Ok(()) => {
                self.written.head = hash;
                self.written.lines += 1;
                self.unsynced |= sync;
            }
            Err(e) => self.fail(format!(
                "{}: line {} (`{what}`) could not be written: {e}",
                self.dir.join("events.jsonl").display(),
                self.written.lines + 1
            )),
        }
    }

    fn sync(&mut self) {
        if !self.unsynced || self.failed().is_some() {
            return;
        }
        self.unsynced = false;
        if let Err(e) = self.file.get_ref().sync_data() {
            self.fail(format!(
                "{}: syncing line {}: {e}",
                self.dir.join("events.jsonl").display(),
                self.written.lines
            ));
        }
    }

    fn summary(&self, mut v: serde_json::Value) -> std::io::Result<()> {
        if let Some(o) = v.as_object_mut() {
            o.insert("record_chain".into(), serde_json::to_value(&self.written)?);
            if let Some(f) = self.failed() {
                o.insert("record_failed".into(), serde_json::json!(f));
            }
        }
        write_atomic(&self.dir, "summary.json", &serde_json::to_vec_pretty(&v)?)?;
        if let Some(signer) = &self.signer {
            let sig = signer
                .sign(&self.run, &self.written)
                .map_err(std::io::Error::other)?;
            write_atomic(
                &self.dir,
                "signature.json",
                &serde_json::to_vec_pretty(&sig)?,
            )?;
        }
        Ok(())
    }
}

/// Writes `name` in `dir`: a temporary file, synced, then renamed.
fn write_atomic(dir: &Path, name: &str, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = dir.join(format!(".{name}.tmp"));
    let written = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, dir.join(name))
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

impl Record {
    pub fn create(root: &Path, run: &str) -> std::io::Result<Record> {
        Record::create_signed(root, run, None)
    }

    /// [`Record::create`], signing every summary's chain head with `signer` (see [`sign`]).
    pub fn create_signed(
        root: &Path,
        run: &str,
        signer: Option<sign::Signer>,
    ) -> std::io::Result<Record> {
        let dir = root.join(run);
        std::fs::create_dir_all(&dir)?;
        let file = File::create(dir.join("events.jsonl"))?;
        let failed = Arc::new(Mutex::new(None));
        let (tx, rx) = mpsc::channel();
        let writer = Writer {
            dir: dir.clone(),
            run: run.to_string(),
            file: BufWriter::new(file),
            written: ChainHead {
                lines: 0,
                head: GENESIS.to_string(),
            },
            unsynced: false,
            failed: failed.clone(),
            signer,
        };
        let handle = std::thread::Builder::new()
            .name("record".into())
            .spawn(move || writer.run(rx))?;
        Ok(Record {
            dir,
            run: run.to_string(),
            inner: Mutex::new(Inner {
                head: GENESIS.to_string(),
                jobs: Some(tx),
                closed: false,
            }),
            failed,
            writer: Mutex::new(Some(handle)),
            start: Instant::now(),
            start_unix: hand_agent::agent::clock_s(),
        })
    }

    fn inner(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn send(&self, job: Job) -> bool {
        self.inner()
            .jobs
            .as_ref()
            .is_some_and(|j| j.send(job).is_ok())
    }

    /// Appends `{"t_wall_s": .., "what": .., "data": .., "prev": ..}`. The line is chained and
    /// queued here; the record's writer thread writes and flushes it, and syncs it unless
    /// `what` is [`BATCHED`]. The caller never waits on the disk (an fsync on a busy disk can
    /// take seconds, and the run loop must not).
    pub fn log<T: Serialize>(&self, what: &str, data: &T) {
        self.log_at(what, data, None)
    }

    /// [`Record::log`] with the time it happened on this computer's clock (UNIX s), if known.
    pub fn log_at<T: Serialize>(&self, what: &str, data: &T, at_unix: Option<f64>) {
        if self.failed().is_some() {
            return;
        }
        let mut inner = self.inner();
        if inner.closed {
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
        inner.head = sha256_hex(text.as_bytes());
        text.push('\n');
        let job = Job::Line {
            text,
            hash: inner.head.clone(),
            what: what.to_string(),
            sync: !BATCHED.contains(&what),
        };
        if let Some(j) = &inner.jobs {
            let _ = j.send(job);
        }
    }

    /// Why the record can no longer be written, if so: the run must not go on unrecorded.
    pub fn failed(&self) -> Option<String> {
        self.failed
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Prints `text` on stdout once every line queued before it is on disk: what the terminal
    /// says has happened, the record already holds (also when the record has failed: then at
    /// once). The caller does not wait.
    pub fn say(&self, text: String) {
        let unsent = match &self.inner().jobs {
            Some(j) => j.send(Job::Say(text)).err().map(|e| e.0),
            None => Some(Job::Say(text)),
        };
        if let Some(Job::Say(text)) = unsent {
            let _ = writeln!(std::io::stdout().lock(), "{text}");
        }
    }

    /// Waits until every line queued so far is written and synced (or the record failed).
    pub fn flush(&self) {
        let (tx, rx) = mpsc::channel();
        if self.send(Job::Flush(tx)) {
            let _ = rx.recv();
        }
    }

    /// The run so far, at a node change: logs it as a `progress` line and has it written as
    /// `summary.json` (with `record_chain` naming that line), so a crash leaves the last true
    /// summary, which `verify` checks against its line. A summary that cannot be written fails
    /// the record (the run aborts to a hold). Nothing once the chain is closed.
    pub fn progress<T: Serialize>(&self, s: &T) {
        if self.inner().closed {
            return;
        }
        self.log("progress", s);
        match serde_json::to_value(s) {
            Ok(value) => {
                self.send(Job::Summary { value, done: None });
            }
            Err(e) => {
                let mut f = self.failed.lock().unwrap_or_else(|e| e.into_inner());
                f.get_or_insert(format!("the interim summary could not be encoded: {e}"));
            }
        }
    }

    /// Writes `summary.json` (`s` with `record_chain` added, and `record_failed` if the record
    /// stopped) atomically: a temporary file, synced, then renamed over the old one, after
    /// every line before it. This closes the chain: later lines are not written. Waits for it.
    pub fn summary<T: Serialize>(&self, s: &T) -> std::io::Result<()> {
        self.inner().closed = true;
        let value = serde_json::to_value(s)?;
        let (tx, rx) = mpsc::channel();
        if !self.send(Job::Summary {
            value,
            done: Some(tx),
        }) {
            return Err(std::io::Error::other("the record's writer is gone"));
        }
        rx.recv()
            .unwrap_or_else(|_| Err(std::io::Error::other("the record's writer is gone")))
    }
}

impl Drop for Record {
    /// Everything queued is written before the record goes.
    fn drop(&mut self) {
        self.inner().jobs = None;
        if let Some(h) = self.writer.lock().unwrap_or_else(|e| e.into_inner()).take() {
            let _ = h.join();
        }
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
        self.flush();
        match self.failed() {
            Some(why) => Err(std::io::Error::other(why)),
            None => Ok(()),
        }
    }
}
