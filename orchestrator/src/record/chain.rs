//! Checks a run record against itself, pure (text in, verdict out): every line of
//! `events.jsonl` names the hash of the line before it, the summary names the last line's hash
//! and the number of lines, and the summary is the record's own `run_ended` line. The first
//! thing that does not hold is reported with its line, and what it means.

use super::{sha256_hex, ChainHead, GENESIS};

/// An intact record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Verified {
    pub lines: u64,
    pub head: String,
    /// The summary is the interim one written with this line: the run did not end (its
    /// orchestrator stopped, or it is still running).
    pub interim_at: Option<u64>,
    /// With an interim summary: this last line was cut off as it was written (the
    /// orchestrator stopped then); the record is the lines before it.
    pub torn: Option<u64>,
}

/// The first thing in a record that does not hold.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Broken {
    #[error("events.jsonl is empty: the run wrote nothing")]
    Empty,
    #[error("events.jsonl line {line} does not end with a newline: the file was cut short")]
    Unterminated { line: u64 },
    #[error("events.jsonl line {line} is not a JSON object ({why}): it was edited or cut")]
    NotJson { line: u64, why: String },
    #[error("events.jsonl line {line} has no `prev` hash: a record written before hash chains cannot be verified")]
    NoPrev { line: u64 },
    #[error("events.jsonl line 1 does not start a chain: lines were removed from the start")]
    NotFirst,
    #[error("events.jsonl line {line}: its `prev` is not the hash of line {before}: line {before} was edited, or lines were removed or inserted between them")]
    Mismatch { line: u64, before: u64 },
    #[error("summary.json has no `record_chain`: it was not written by a chaining orchestrator, or was edited")]
    NoChain,
    #[error("events.jsonl has {lines} lines but summary.json's chain has {expected}: lines were removed from or added to the end")]
    Count { lines: u64, expected: u64 },
    #[error(
        "events.jsonl's last line (line {line}) is not the one summary.json names: it was edited"
    )]
    Head { line: u64 },
    #[error("summary.json is not the record's `run_ended` line (field `{field}` differs): summary.json was edited")]
    SummaryEdited { field: String },
    #[error(
        "events.jsonl has no `run_ended` line: the run did not end, yet summary.json says it did"
    )]
    NoEnd,
    #[error("summary.json is not the record's `progress` line {line}, which it names (field `{field}` differs): summary.json was edited")]
    InterimEdited { line: u64, field: String },
    #[error("summary.json is an interim summary, but events.jsonl line {line}, which it names, is not a `progress` line: summary.json was edited")]
    NotProgress { line: u64 },
    #[error("the run ended at line {ended}, but summary.json is still the interim summary of line {line}: the final one was never written (disk full?) or was replaced")]
    InterimAfterEnd { line: u64, ended: u64 },
    #[error("events.jsonl has no `snapshot` line: the record does not say what the run was planned from")]
    NoSnapshot,
    #[error("snapshot/{file} is not the file the run recorded ({why}): it was swapped or edited")]
    Snapshot { file: String, why: String },
}

/// Checks each file the record's `snapshot` line names against its copy, read by `read`
/// (`snapshot/<name>` of the run directory; None if missing). The number of files checked.
pub fn verify_snapshot(
    events: &str,
    read: impl Fn(&str) -> Option<Vec<u8>>,
) -> Result<usize, Broken> {
    let snap = events
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|l| l["what"] == "snapshot")
        .ok_or(Broken::NoSnapshot)?;
    let files = snap["data"]["files"]
        .as_object()
        .ok_or(Broken::NoSnapshot)?;
    for (name, sha) in files {
        let why = match read(name) {
            None => Some("missing".to_string()),
            Some(b) if Some(sha256_hex(&b).as_str()) != sha.as_str() => {
                Some("its hash differs".to_string())
            }
            Some(_) => None,
        };
        if let Some(why) = why {
            return Err(Broken::Snapshot {
                file: name.clone(),
                why,
            });
        }
    }
    Ok(files.len())
}

/// Checks the chain of `events` (the text of `events.jsonl`).
pub fn verify_lines(events: &str) -> Result<Verified, Broken> {
    if events.is_empty() {
        return Err(Broken::Empty);
    }
    let mut head = GENESIS.to_string();
    let mut n = 0u64;
    let mut rest = events;
    while !rest.is_empty() {
        n += 1;
        let Some(end) = rest.find('\n') else {
            return Err(Broken::Unterminated { line: n });
        };
        let line = &rest[..end];
        rest = &rest[end + 1..];
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| Broken::NotJson {
            line: n,
            why: e.to_string(),
        })?;
        let Some(prev) = v.get("prev").and_then(|p| p.as_str()) else {
            return Err(Broken::NoPrev { line: n });
        };
        if prev != head {
            return Err(if n == 1 {
                Broken::NotFirst
            } else {
                Broken::Mismatch {
                    line: n,
                    before: n - 1,
                }
            });
        }
        head = sha256_hex(line.as_bytes());
    }
    Ok(Verified {
        lines: n,
        head,
        interim_at: None,
        torn: None,
    })
}

/// Checks `events` and `summary` (summary.json) against it. A final summary closes the chain
/// and is its `run_ended` line. An interim one (`"outcome": "running"`, written at a node
/// change) names the `progress` line it was written with, and the record must not have ended
/// after it: [`Verified::interim_at`] says which line it is.
pub fn verify(events: &str, summary: &serde_json::Value) -> Result<Verified, Broken> {
    let chain: ChainHead = summary
        .get("record_chain")
        .and_then(|c| serde_json::from_value(c.clone()).ok())
        .ok_or(Broken::NoChain)?;
    let interim = summary.get("outcome").and_then(|o| o.as_str()) == Some("running");
    let (mut v, events) = match verify_lines(events) {
        // A run that did not end may have been stopped in the middle of writing a line: the
        // record is what came before it.
        Err(Broken::Unterminated { line }) if interim && line > chain.lines => {
            let whole = &events[..events.rfind('\n').map_or(0, |i| i + 1)];
            let mut v = verify_lines(whole)?;
            v.torn = Some(line);
            (v, whole)
        }
        r => (r?, events),
    };
    let parsed = || {
        events
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
    };
    if interim {
        let k = chain.lines;
        let line = usize::try_from(k)
            .ok()
            .and_then(|k| k.checked_sub(1))
            .and_then(|i| events.lines().nth(i))
            .ok_or(Broken::Count {
                lines: v.lines,
                expected: k,
            })?;
        if sha256_hex(line.as_bytes()) != chain.head {
            return Err(Broken::Head { line: k });
        }
        let said: serde_json::Value = serde_json::from_str(line).map_err(|e| Broken::NotJson {
            line: k,
            why: e.to_string(),
        })?;
        if said["what"] != "progress" {
            return Err(Broken::NotProgress { line: k });
        }
        same_fields(&said["data"], summary).map_err(|e| match e {
            Broken::SummaryEdited { field } => Broken::InterimEdited { line: k, field },
            e => e,
        })?;
        if let Some(end) = parsed().position(|l| l["what"] == "run_ended") {
            return Err(Broken::InterimAfterEnd {
                line: k,
                ended: end as u64 + 1,
            });
        }
        v.interim_at = Some(k);
        return Ok(v);
    }
    if chain.lines != v.lines {
        return Err(Broken::Count {
            lines: v.lines,
            expected: chain.lines,
        });
    }
    if chain.head != v.head {
        return Err(Broken::Head { line: v.lines });
    }
    let ended = parsed()
        .rev()
        .find(|l| l["what"] == "run_ended")
        .ok_or(Broken::NoEnd)?;
    same_fields(&ended["data"], summary)?;
    Ok(v)
}

/// `written` (a summary, without its `record_chain` and `record_failed`) is `said` (the data of
/// the record line it claims to be), field by field.
fn same_fields(said: &serde_json::Value, written: &serde_json::Value) -> Result<(), Broken> {
    let (Some(said), Some(written)) = (said.as_object(), written.as_object()) else {
        return Err(Broken::SummaryEdited {
            field: "(the whole summary)".into(),
        });
    };
    for (k, w) in written {
        if k == "record_chain" || k == "record_failed" {
            continue;
        }
        if said.get(k) != Some(w) {
            return Err(Broken::SummaryEdited { field: k.clone() });
        }
    }
    if let Some(k) = said.keys().find(|k| !written.contains_key(*k)) {
        return Err(Broken::SummaryEdited { field: k.clone() });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A record of `n` lines as the writer makes them, ending in `run_ended`, and its summary.
    fn record(n: usize) -> (String, serde_json::Value) {
        let summary = serde_json::json!({"run": "r1", "succeeded": true});
        let lines: Vec<(&str, serde_json::Value)> = (0..n)
            .map(|i| match i + 1 == n {
                true => ("run_ended", summary.clone()),
                false => ("status", serde_json::json!({"i": i})),
            })
            .collect();
        let (text, heads) = chained(&lines);
        let mut s = summary;
        s["record_chain"] = serde_json::json!({"lines": n, "head": heads[n - 1]});
        (text, s)
    }

    /// `lines` (what, data) chained as the writer makes them: the text, and the head after
    /// each line.
    fn chained(lines: &[(&str, serde_json::Value)]) -> (String, Vec<String>) {
        let mut head = GENESIS.to_string();
        let mut text = String::new();
        let mut heads = vec![];
        for (i, (what, data)) in lines.iter().enumerate() {
            let line =
                serde_json::json!({"t_wall_s": i as f64, "what": what, "data": data, "prev": head})
                    .to_string();
            head = sha256_hex(line.as_bytes());
            heads.push(head.clone());
            text.push_str(&line);
            text.push('\n');
        }
        (text, heads)
    }

    fn lines(t: &str) -> Vec<String> {
        t.lines().map(str::to_string).collect()
    }

    fn join(l: &[String]) -> String {
        l.iter().map(|x| format!("{x}\n")).collect()
    }

    #[test]
    fn an_intact_record_verifies() {
        let (t, s) = record(5);
        let v = verify(&t, &s).unwrap();
        assert_eq!(v.lines, 5);
    }

    #[test]
    fn an_edited_line_breaks_the_next_ones_prev() {
        let (t, s) = record(5);
        let mut l = lines(&t);
        l[1] = l[1].replace("\"i\":1", "\"i\":7");
        assert_eq!(
            verify(&join(&l), &s),
            Err(Broken::Mismatch { line: 3, before: 2 })
        );
        // The last line edited: only the summary's head can tell.
        let mut l = lines(&t);
        l[4] = l[4].replace("\"t_wall_s\":4.0", "\"t_wall_s\":4.5");
        assert_eq!(verify(&join(&l), &s), Err(Broken::Head { line: 5 }));
    }

    #[test]
    fn deleted_lines_are_found_wherever_they_were() {
        let (t, s) = record(5);
        let mut l = lines(&t);
        l.remove(2);
        assert_eq!(
            verify(&join(&l), &s),
            Err(Broken::Mismatch { line: 3, before: 2 })
        );
        let mut l = lines(&t);
        l.remove(0);
        assert_eq!(verify(&join(&l), &s), Err(Broken::NotFirst));
        let mut l = lines(&t);
        l.pop();
        assert_eq!(
            verify(&join(&l), &s),
            Err(Broken::Count {
                lines: 4,
                expected: 5
            })
        );
    }

    #[test]
    fn a_truncated_file_and_an_old_record_are_named() {
        let (t, s) = record(5);
        let cut = &t[..t.len() - 10];
        assert!(matches!(
            verify(cut, &s),
            Err(Broken::Unterminated { line: 5 })
        ));
        let cut = &t[..t.len() - 1];
        assert!(matches!(
            verify(cut, &s),
            Err(Broken::Unterminated { line: 5 })
        ));
        assert!(matches!(
            verify("{\"what\":\"status\"}\n", &s),
            Err(Broken::NoPrev { line: 1 })
        ));
        assert_eq!(verify("", &s), Err(Broken::Empty));
    }

    #[test]
    fn an_edited_summary_is_found() {
        let (t, mut s) = record(5);
        s["succeeded"] = serde_json::json!(false);
        assert_eq!(
            verify(&t, &s),
            Err(Broken::SummaryEdited {
                field: "succeeded".into()
            })
        );
        let (t, mut s) = record(5);
        s.as_object_mut().unwrap().remove("record_chain");
        assert_eq!(verify(&t, &s), Err(Broken::NoChain));
    }

    /// Lines as the writer makes them, and the interim summary written with the `progress`
    /// line (the `k`th, 1-based) among them.
    fn interim(whats: &[&str], k: usize) -> (String, serde_json::Value) {
        let progress = serde_json::json!({"run": "r1", "outcome": "running", "nodes": [{"id": "a", "status": "running"}]});
        let lines: Vec<(&str, serde_json::Value)> = whats
            .iter()
            .enumerate()
            .map(|(i, w)| match *w == "progress" {
                true => (*w, progress.clone()),
                false => (*w, serde_json::json!({"i": i})),
            })
            .collect();
        let (text, heads) = chained(&lines);
        let mut summary = progress;
        summary["record_chain"] = serde_json::json!({"lines": k, "head": heads[k - 1]});
        (text, summary)
    }

    #[test]
    fn an_interim_summary_is_its_progress_line_and_says_the_run_did_not_end() {
        // The orchestrator died after line 4; the summary was written with line 3.
        let (t, s) = interim(&["snapshot", "status", "progress", "state"], 3);
        let v = verify(&t, &s).unwrap();
        assert_eq!((v.lines, v.interim_at), (4, Some(3)));
        // Edited: a field, or the line it names.
        let mut e = s.clone();
        e["nodes"][0]["status"] = serde_json::json!("succeeded");
        assert_eq!(
            verify(&t, &e),
            Err(Broken::InterimEdited {
                line: 3,
                field: "nodes".into()
            })
        );
        let mut e = s.clone();
        e["record_chain"]["lines"] = serde_json::json!(2);
        assert_eq!(verify(&t, &e), Err(Broken::Head { line: 2 }));
        let mut e = s.clone();
        e["record_chain"]["lines"] = serde_json::json!(9);
        assert!(matches!(verify(&t, &e), Err(Broken::Count { .. })));
        // A summary naming a line that is not a progress line.
        let (t2, s2) = interim(&["snapshot", "status", "state"], 2);
        let mut e = s2.clone();
        e["outcome"] = serde_json::json!("running");
        assert_eq!(verify(&t2, &e), Err(Broken::NotProgress { line: 2 }));
        // Stopped while writing line 5: the record is the four before it.
        let (t, s) = interim(&["snapshot", "status", "progress", "state"], 3);
        let torn = format!("{t}{{\"what\":\"sta");
        let v = verify(&torn, &s).unwrap();
        assert_eq!((v.lines, v.interim_at, v.torn), (4, Some(3), Some(5)));
        // A final summary does not excuse a cut line.
        let (t, s) = record(3);
        assert_eq!(
            verify(&format!("{t}{{\"wh"), &s),
            Err(Broken::Unterminated { line: 4 })
        );
        // The run ended after it, but the final summary is not there.
        let (t, s) = interim(&["snapshot", "progress", "status", "run_ended"], 2);
        assert_eq!(
            verify(&t, &s),
            Err(Broken::InterimAfterEnd { line: 2, ended: 4 })
        );
    }

    #[test]
    fn a_swapped_snapshot_file_is_named() {
        let line = serde_json::json!({"what": "snapshot", "data": {"files": {
            "protocol.toml": sha256_hex(b"a"), "hands/left.toml": sha256_hex(b"b")}}, "prev": GENESIS});
        let events = format!("{line}\n");
        let files = |p: &'static [u8], h: &'static [u8]| {
            move |name: &str| match name {
                "protocol.toml" => Some(p.to_vec()),
                "hands/left.toml" => Some(h.to_vec()),
                _ => None,
            }
        };
        assert_eq!(verify_snapshot(&events, files(b"a", b"b")), Ok(2));
        assert_eq!(
            verify_snapshot(&events, files(b"a", b"c")),
            Err(Broken::Snapshot {
                file: "hands/left.toml".into(),
                why: "its hash differs".into()
            })
        );
        assert_eq!(
            verify_snapshot(&events, |_| None),
            Err(Broken::Snapshot {
                file: "hands/left.toml".into(),
                why: "missing".into()
            })
        );
        assert_eq!(verify_snapshot("", |_| None), Err(Broken::NoSnapshot));
    }
}
