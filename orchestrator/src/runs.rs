//! The runs folder as a lab keeps it: each run directory checked ([`verify_dir`]: the hash
//! chain, the summary, the snapshot), listed ([`list`]), and pruned by a rule that never deletes
//! a record that fails verification unless forced ([`plan_prune`], pure).

use std::path::{Path, PathBuf};

use crate::record::chain;

/// A record that verified.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Verified {
    pub lines: u64,
    pub head: String,
    pub snapshot_files: usize,
    /// Who signed its head, if anyone (see [`crate::record::sign`]).
    pub signed: Signed,
}

/// Whether a record's head is signed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Signed {
    /// Signed by this key (its id); `trusted`: it is the key the reader gave.
    By { key_id: String, trusted: bool },
    /// No `signature.json`: the chain detects accidents and truncation, not a rewrite.
    Unsigned,
}

impl std::fmt::Display for Signed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Signed::By { key_id, trusted: true } => {
                write!(f, "signed by {key_id}, the key you trust")
            }
            Signed::By { key_id, trusted: false } => write!(
                f,
                "signed by {key_id} (give --key to check it is the key you trust: anyone can sign with a key of their own)"
            ),
            Signed::Unsigned => write!(
                f,
                "UNSIGNED: its hash chain detects accidents and truncation, not a rewrite by someone who can write the runs folder (sign records with a record key: `orchestrator certs --record-key`)"
            ),
        }
    }
}

/// The record's signature, checked against the head `summary` names (and `trusted`, if given).
fn check_signature(
    run_dir: &Path,
    summary: &serde_json::Value,
    trusted: Option<&str>,
) -> Result<Signed, Unverified> {
    let at = run_dir.display();
    let file = run_dir.join("signature.json");
    let broken = |e: String| Unverified::Broken(format!("{at}: BROKEN: {e}"));
    let bytes = match std::fs::read(&file) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return match trusted {
                Some(_) => Err(broken(
                    "no signature.json, and you asked for a record signed by your key".into(),
                )),
                None => Ok(Signed::Unsigned),
            }
        }
        Err(e) => return Err(broken(format!("{}: {e}", file.display()))),
    };
    let sig: crate::record::sign::Signature = serde_json::from_slice(&bytes)
        .map_err(|e| broken(format!("signature.json does not parse: {e}")))?;
    let head: crate::record::ChainHead = summary
        .get("record_chain")
        .and_then(|c| serde_json::from_value(c.clone()).ok())
        .ok_or_else(|| broken("summary.json names no chain head".into()))?;
    let run = run_dir
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    crate::record::sign::check(&sig, &run, &head, trusted)
        .map(|key_id| Signed::By {
            key_id,
            trusted: trusted.is_some(),
        })
        .map_err(|e| broken(e.to_string()))
}

/// Why a run directory does not verify. Each says which file and what.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Unverified {
    /// Edited, cut, swapped or unreadable: it is not the true record.
    #[error("{0}")]
    Broken(String),
    /// Intact as far as it goes, but the run did not end (its orchestrator stopped, or it is
    /// still running): there is no final summary to judge.
    #[error("{0}")]
    Unended(String),
    /// Written by an orchestrator of another protocol version: not judged.
    #[error("{0}")]
    Foreign(String),
}

impl Unverified {
    /// One word for listings.
    pub fn word(&self) -> &'static str {
        match self {
            Unverified::Broken(_) => "BROKEN",
            Unverified::Unended(_) => "unended",
            Unverified::Foreign(_) => "foreign",
        }
    }
}

/// The record's `snapshot` line, if it has one.
pub fn snapshot_line(events: &str) -> Option<serde_json::Value> {
    events
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|l| l["what"] == "snapshot")
}

/// The protocol version a record was written with (its snapshot line), checked against this
/// orchestrator's: a record of another version is not judged by this one's rules.
pub fn check_version(events: &str, at: &str) -> Result<(), Unverified> {
    let snap = snapshot_line(events).ok_or_else(|| {
        Unverified::Broken(format!("{at}: BROKEN: {}", chain::Broken::NoSnapshot))
    })?;
    match snap["data"]["orchestrator"]["protocol_version"].as_u64() {
        Some(v) if v == u64::from(protocol::VERSION) => Ok(()),
        Some(v) => Err(Unverified::Foreign(format!(
            "{at}: recorded with protocol version {v} (orchestrator {}); this orchestrator reads version {}: it cannot judge or rerun the record; use an orchestrator that reads protocol version {v}",
            snap["data"]["orchestrator"]["version"].as_str().unwrap_or("?"),
            protocol::VERSION
        ))),
        None => Err(Unverified::Broken(format!(
            "{at}: BROKEN: the snapshot line has no `orchestrator.protocol_version`: the record does not say which protocol it was written with"
        ))),
    }
}

/// Who ran a record, with what, on which agents, as `runs show` prints it: (label, text) from
/// its `snapshot` and `agents` lines. Pure.
pub fn provenance(events: &str) -> Vec<(String, String)> {
    let mut out = vec![];
    let lines: Vec<serde_json::Value> = events
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    if let Some(snap) = lines.iter().find(|l| l["what"] == "snapshot") {
        let d = &snap["data"];
        if let Some(by) = d["by"].as_str() {
            out.push(("by".into(), by.to_string()));
        }
        if let Some(c) = d["command_line"].as_array() {
            let words: Vec<&str> = c.iter().filter_map(|w| w.as_str()).collect();
            out.push(("command".into(), words.join(" ")));
        }
        out.push((
            "software".into(),
            format!(
                "orchestrator {}, protocol version {}",
                d["orchestrator"]["version"].as_str().unwrap_or("?"),
                d["orchestrator"]["protocol_version"]
            ),
        ));
        if let Some(files) = d["files"].as_object() {
            out.push(("snapshot".into(), format!("{} files", files.len())));
        }
        if let Some(r) = d["rerun_of"].as_object() {
            out.push((
                "rerun of".into(),
                format!(
                    "{} (chain head {})",
                    r.get("run").and_then(|x| x.as_str()).unwrap_or("?"),
                    r.get("chain_head").and_then(|x| x.as_str()).unwrap_or("?")
                ),
            ));
        }
    }
    if let Some(agents) = lines
        .iter()
        .find(|l| l["what"] == "agents")
        .and_then(|l| l["data"].as_object())
    {
        for (hand, a) in agents {
            out.push((
                format!("agent {hand}"),
                format!(
                    "{}, backend {}",
                    a["software"].as_str().unwrap_or("(did not say)"),
                    a["backend"].as_str().unwrap_or("(did not say)")
                ),
            ));
        }
    }
    out
}

/// Checks a run directory: `events.jsonl`'s chain, `summary.json` against it, the protocol
/// version, the snapshot's copies against the hashes the record holds. The error says which
/// file and what broke; a record intact as far as it goes, whose run did not end, is
/// [`Unverified::Unended`].
pub fn verify_dir(run_dir: &Path) -> Result<Verified, Unverified> {
    verify_dir_with(run_dir, None)
}

/// [`verify_dir`], and with `trusted` (a public key, hex), the record must be signed by it.
pub fn verify_dir_with(run_dir: &Path, trusted: Option<&str>) -> Result<Verified, Unverified> {
    let at = run_dir.display().to_string();
    let broken = |e: String| Unverified::Broken(e);
    if !run_dir.is_dir() {
        return Err(broken(format!("{at}: no such run directory")));
    }
    // The summary before the lines: a live run's summary is rewritten after the line it names
    // is on disk, so read in this order the text always holds that line (read the other way, a
    // summary newer than the text would look like a broken chain).
    let summary_file = run_dir.join("summary.json");
    let summary_bytes = std::fs::read(&summary_file);
    let events = run_dir.join("events.jsonl");
    let text = std::fs::read(&events).map_err(|e| broken(format!("{}: {e}", events.display())))?;
    let text = String::from_utf8(text).map_err(|_| {
        broken(format!(
            "{}: not UTF-8 text: edited or damaged",
            events.display()
        ))
    })?;
    let Ok(bytes) = summary_bytes else {
        let v = chain::verify_lines(&text).map_err(|e| broken(format!("{at}: BROKEN: {e}")))?;
        return Err(Unverified::Unended(format!(
            "{at}: no summary.json: the run did not end (the orchestrator was stopped?); its {} lines chain intact",
            v.lines
        )));
    };
    let summary: serde_json::Value = serde_json::from_slice(&bytes).map_err(|e| {
        broken(format!(
            "{}: not JSON ({e}): edited or damaged",
            summary_file.display()
        ))
    })?;
    let v = chain::verify(&text, &summary).map_err(|e| broken(format!("{at}: BROKEN: {e}")))?;
    check_version(&text, &at)?;
    let signed = check_signature(run_dir, &summary, trusted)?;
    let snap = run_dir.join("snapshot");
    let files = chain::verify_snapshot(&text, |name| {
        // A name from the record never leaves the snapshot folder.
        let safe = !name.split('/').any(|p| p == ".." || p.is_empty());
        safe.then(|| std::fs::read(snap.join(name)).ok()).flatten()
    })
    .map_err(|e| broken(format!("{at}: BROKEN: {e}")))?;
    if let Some(k) = v.interim_at {
        let nodes: Vec<String> = summary["nodes"]
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|n| {
                        format!(
                            "{} {}",
                            n["id"].as_str().unwrap_or("?"),
                            n["status"].as_str().unwrap_or("?")
                        )
                    })
                    .collect()
            })
            .unwrap_or_default();
        let torn = v.torn.map_or(String::new(), |t| {
            format!(" (line {t} was cut off as it was written)")
        });
        return Err(Unverified::Unended(format!(
            "{at}: the run did not end (its orchestrator stopped, or it is still running): its {} lines chain intact{torn} and its {files} snapshot files match; summary.json is the last interim summary, written with line {k} ({signed}): {}",
            v.lines,
            nodes.join(", ")
        )));
    }
    Ok(Verified {
        lines: v.lines,
        head: v.head,
        snapshot_files: files,
        signed,
    })
}

/// This computer's name (as records name the host of their orchestrator).
pub fn host_name() -> String {
    ["/proc/sys/kernel/hostname", "/etc/hostname"]
        .iter()
        .find_map(|f| {
            std::fs::read_to_string(f)
                .ok()
                .map(|h| h.trim().to_string())
                .filter(|h| !h.is_empty())
        })
        .unwrap_or_else(|| "unknown".into())
}

/// Whether the orchestrator that writes a record still runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Writer {
    /// It runs (on this computer, pid N): the record may still be being written.
    Alive(String),
    /// It is gone: the record will never end.
    Gone(String),
    /// It cannot be told (another computer, or an older record that does not say).
    Unknown(String),
}

/// The writer of a record (its snapshot line's `pid` and `host`), checked on this computer:
/// a live process with that pid whose command line names the orchestrator.
pub fn writer(events: &str) -> Writer {
    let Some(snap) = snapshot_line(events) else {
        return Writer::Unknown("the record has no snapshot line".into());
    };
    let d = &snap["data"];
    let (Some(pid), Some(host)) = (d["pid"].as_u64(), d["host"].as_str()) else {
        return Writer::Unknown("the record does not say which process writes it".into());
    };
    if host != host_name() {
        return Writer::Unknown(format!(
            "its orchestrator ran on `{host}`, not on this computer"
        ));
    }
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
    let cmdline = String::from_utf8_lossy(&cmdline);
    if cmdline.contains("orchestrator") {
        Writer::Alive(format!("its orchestrator (pid {pid}) is still running"))
    } else {
        Writer::Gone(format!("its orchestrator (pid {pid}) is gone"))
    }
}

/// One run directory as `runs list` shows it.
#[derive(Debug, Clone, PartialEq)]
pub struct RunInfo {
    pub id: String,
    pub dir: PathBuf,
    /// When it started (UNIX s), from its `run_started` line, else the directory's mtime.
    pub start_unix: f64,
    pub protocol: String,
    /// "succeeded", "failed: …", "aborted: …", "unverified", or "no summary".
    pub outcome: String,
    /// Ok, or why verification failed.
    pub verified: Result<(), Unverified>,
    /// For a record whose run did not end: whether its orchestrator still writes it.
    pub writer: Writer,
}

/// Every run directory under `runs_dir`, oldest first.
pub fn list(runs_dir: &Path) -> Result<Vec<RunInfo>, String> {
    let rd = std::fs::read_dir(runs_dir).map_err(|e| format!("{}: {e}", runs_dir.display()))?;
    let mut out = vec![];
    for e in rd.flatten() {
        let dir = e.path();
        if !dir.join("events.jsonl").is_file() {
            continue;
        }
        let id = e.file_name().to_string_lossy().to_string();
        let first = std::fs::read_to_string(dir.join("events.jsonl"))
            .ok()
            .and_then(|t| {
                t.lines()
                    .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
                    .find(|v| v["what"] == "run_started")
            });
        let mtime = e
            .metadata()
            .ok()
            .and_then(|m| m.modified().ok())
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0.0, |d| d.as_secs_f64());
        let start_unix = first
            .as_ref()
            .and_then(|v| v["data"]["start_unix"].as_f64())
            .unwrap_or(mtime);
        let protocol = first
            .as_ref()
            .and_then(|v| v["data"]["protocol"].as_str().map(str::to_string))
            .unwrap_or_else(|| "?".into());
        let outcome = std::fs::read(dir.join("summary.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .map_or("no summary".to_string(), |s| outcome_of(&s));
        let verified = verify_dir(&dir).map(|_| ());
        let w = match &verified {
            Err(_) => {
                writer(&std::fs::read_to_string(dir.join("events.jsonl")).unwrap_or_default())
            }
            Ok(()) => Writer::Gone("the record ended".into()),
        };
        out.push(RunInfo {
            id,
            dir,
            start_unix,
            protocol,
            outcome,
            verified,
            writer: w,
        });
    }
    out.sort_by(|a, b| a.start_unix.total_cmp(&b.start_unix).then(a.id.cmp(&b.id)));
    Ok(out)
}

fn outcome_of(s: &serde_json::Value) -> String {
    let kind = s["outcome"].as_str().unwrap_or("?");
    match s["reason"].as_str() {
        Some(r) => format!("{kind}: {r}"),
        None => kind.to_string(),
    }
}

/// What `runs prune` may delete.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PruneRule {
    /// Keep the newest N runs.
    pub keep: Option<usize>,
    /// Delete runs that started more than this many seconds ago.
    pub older_than_s: Option<f64>,
    /// Also delete records that fail verification.
    pub force: bool,
}

/// Decides, without touching the disk, which runs `rule` deletes (by index into `runs`, oldest
/// first) and which it keeps although the rule picked them (index, why).
pub fn plan_prune(
    runs: &[RunInfo],
    rule: PruneRule,
    now_unix: f64,
) -> (Vec<usize>, Vec<(usize, String)>) {
    let n = runs.len();
    let mut delete = vec![];
    let mut spared = vec![];
    for (i, r) in runs.iter().enumerate() {
        let by_count = rule.keep.is_some_and(|k| i + k < n);
        let by_age = rule
            .older_than_s
            .is_some_and(|s| now_unix - r.start_unix > s);
        let picked = match (rule.keep, rule.older_than_s) {
            (Some(_), Some(_)) => by_count && by_age,
            _ => by_count || by_age,
        };
        if !picked {
            continue;
        }
        match (&r.verified, &r.writer) {
            // Never a record that is still being written, nor one whose writer cannot be
            // told, forced or not.
            (Err(Unverified::Unended(_)), Writer::Alive(w) | Writer::Unknown(w)) => spared.push((
                i,
                format!("kept: the run did not end and {w}: it may still be running (delete it by hand once it is not)"),
            )),
            // Nor one that fails verification while its orchestrator runs: it may only have
            // been read mid-write.
            (Err(_), Writer::Alive(w)) => spared.push((
                i,
                format!("kept: it does not verify now and {w}: it may be being written (delete it by hand once it is not)"),
            )),
            (Err(Unverified::Unended(why)), _) if !rule.force => spared.push((
                i,
                format!("kept: the run did not end: it may still be running, or its record is the evidence of a crash ({why}); --force deletes it"),
            )),
            (Err(why), _) if !rule.force => spared.push((
                i,
                format!("kept: it fails verification ({why}); --force deletes it"),
            )),
            _ => delete.push(i),
        }
    }
    (delete, spared)
}

/// A UNIX time as "2026-12-15 13:20Z" (UTC; days to civil date by Howard Hinnant's method).
pub fn utc(t: f64) -> String {
    let secs = t.max(0.0) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02}Z",
        rem / 3_600,
        (rem % 3_600) / 60
    )
}

/// "30d", "12h", "45m", "90s" in seconds.
pub fn parse_age(s: &str) -> Result<f64, String> {
    let s = s.trim();
    let (num, unit) = s.split_at(s.len().saturating_sub(1));
    let k = match unit {
        "d" => 86_400.0,
        "h" => 3_600.0,
        "m" => 60.0,
        "s" => 1.0,
        _ => return Err(format!("`{s}`: give an age like 30d, 12h, 45m or 90s")),
    };
    let v: f64 = num
        .parse()
        .map_err(|_| format!("`{s}`: give an age like 30d, 12h, 45m or 90s"))?;
    if !(v.is_finite() && v >= 0.0) {
        return Err(format!("`{s}`: the age must be a positive number"));
    }
    Ok(v * k)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(i: usize, start: f64, ok: bool) -> RunInfo {
        RunInfo {
            id: format!("r{i}"),
            dir: PathBuf::from(format!("/runs/r{i}")),
            start_unix: start,
            protocol: "p".into(),
            outcome: "succeeded".into(),
            verified: if ok {
                Ok(())
            } else {
                Err(Unverified::Broken("BROKEN".into()))
            },
            writer: Writer::Gone("ended".into()),
        }
    }

    #[test]
    fn a_record_still_being_written_is_never_pruned_even_forced() {
        let unended = |i: usize, w: Writer| RunInfo {
            verified: Err(Unverified::Unended("unended".into())),
            writer: w,
            ..run(i, 0.0, true)
        };
        let runs = vec![
            unended(0, Writer::Alive("pid 7 runs".into())),
            unended(1, Writer::Unknown("another computer".into())),
            unended(2, Writer::Gone("pid 8 is gone".into())),
            run(3, 1.0, true),
        ];
        let all = PruneRule {
            keep: Some(0),
            older_than_s: None,
            force: true,
        };
        let (del, spared) = plan_prune(&runs, all, 1000.0);
        assert_eq!(del, vec![2, 3]);
        assert_eq!(spared.iter().map(|s| s.0).collect::<Vec<_>>(), vec![0, 1]);
        assert!(spared[0].1.contains("pid 7 runs"), "{spared:?}");
        // Unforced, even a gone writer's unended record is kept.
        let (del, _) = plan_prune(
            &runs,
            PruneRule {
                force: false,
                ..all
            },
            1000.0,
        );
        assert_eq!(del, vec![3]);
        // This process's own record names a live writer.
        let me = format!(
            "{{\"what\":\"snapshot\",\"data\":{{\"pid\":{},\"host\":\"{}\"}}}}",
            std::process::id(),
            host_name()
        );
        // (The test binary's command line holds "orchestrator": its crate's name.)
        assert!(matches!(writer(&me), Writer::Alive(_)), "{:?}", writer(&me));
        let other = me.replace(&host_name(), "elsewhere");
        assert!(matches!(writer(&other), Writer::Unknown(_)));
        let dead = "{\"what\":\"snapshot\",\"data\":{\"pid\":4000000,\"host\":\"HOST\"}}"
            .replace("HOST", &host_name());
        assert!(matches!(writer(&dead), Writer::Gone(_)));
    }

    #[test]
    fn prune_keeps_the_newest_and_never_a_broken_record_unless_forced() {
        let runs: Vec<RunInfo> = (0..5).map(|i| run(i, i as f64 * 100.0, i != 1)).collect();
        let keep2 = PruneRule {
            keep: Some(2),
            older_than_s: None,
            force: false,
        };
        let (del, spared) = plan_prune(&runs, keep2, 1000.0);
        assert_eq!(del, vec![0, 2]);
        assert_eq!(spared.len(), 1);
        assert_eq!(spared[0].0, 1);
        assert!(spared[0].1.contains("--force"));
        let (del, spared) = plan_prune(
            &runs,
            PruneRule {
                force: true,
                ..keep2
            },
            1000.0,
        );
        assert_eq!((del, spared.len()), (vec![0, 1, 2], 0));
        // By age: older than 250 s at t = 1000 is r0..r2 (start 0, 100, 200) — r1 spared.
        let old = PruneRule {
            keep: None,
            older_than_s: Some(750.0),
            force: false,
        };
        assert_eq!(plan_prune(&runs, old, 1000.0).0, vec![0, 2]);
        // Both: only runs that are old and beyond the newest N.
        let both = PruneRule {
            keep: Some(4),
            older_than_s: Some(750.0),
            force: false,
        };
        assert_eq!(plan_prune(&runs, both, 1000.0).0, vec![0]);
        // No rule: nothing.
        let none = PruneRule {
            keep: None,
            older_than_s: None,
            force: true,
        };
        assert!(plan_prune(&runs, none, 1000.0).0.is_empty());
        // A record that does not verify while its orchestrator still runs (read mid-write) is
        // kept even with --force.
        let mut live = runs.clone();
        live[1].writer = Writer::Alive("its orchestrator (pid 7) is still running".into());
        let forced = PruneRule {
            force: true,
            ..keep2
        };
        let (del, spared) = plan_prune(&live, forced, 1000.0);
        assert_eq!(del, vec![0, 2]);
        assert!(spared[0].1.contains("is still running"), "{}", spared[0].1);
    }

    #[test]
    fn provenance_names_who_what_and_the_agents() {
        let events = [
            serde_json::json!({"what": "snapshot", "data": {"by": "cn=orchestrator",
                "command_line": ["orchestrator", "run", "p.toml"],
                "orchestrator": {"version": "0.1.0", "protocol_version": 1},
                "files": {"protocol.toml": "ab"}}}),
            serde_json::json!({"what": "agents", "data": {"left": {"software": "hand-agent 0.1.0", "backend": "serial:/dev/ttyUSB0"}, "right": {}}}),
        ]
        .iter()
        .map(|l| format!("{l}\n"))
        .collect::<String>();
        let p = provenance(&events);
        let get = |k: &str| p.iter().find(|(l, _)| l == k).map(|(_, v)| v.as_str());
        assert_eq!(get("by"), Some("cn=orchestrator"));
        assert_eq!(get("command"), Some("orchestrator run p.toml"));
        assert_eq!(
            get("software"),
            Some("orchestrator 0.1.0, protocol version 1")
        );
        assert_eq!(
            get("agent left"),
            Some("hand-agent 0.1.0, backend serial:/dev/ttyUSB0")
        );
        assert_eq!(
            get("agent right"),
            Some("(did not say), backend (did not say)")
        );
        assert!(provenance("not json\n").is_empty());
    }

    #[test]
    fn times_print_as_utc_dates() {
        assert_eq!(utc(0.0), "1970-01-01 00:00Z");
        assert_eq!(utc(1_797_340_989.0), "2026-12-15 13:23Z");
        assert_eq!(utc(951_782_400.0), "2000-02-29 00:00Z");
    }

    #[test]
    fn ages_parse_with_their_unit() {
        assert_eq!(parse_age("30d"), Ok(30.0 * 86_400.0));
        assert_eq!(parse_age("12h"), Ok(12.0 * 3_600.0));
        assert!(parse_age("12").is_err());
        assert!(parse_age("-1d").is_err());
        assert!(parse_age("d").is_err());
        assert!(parse_age("").is_err());
    }
}
