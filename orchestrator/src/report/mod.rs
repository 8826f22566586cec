//! `runs/<id>/report.html`: a self-contained page of one run (no network, inline SVG, no
//! script): the protocol and embodiment, a Gantt chart of the nodes (predicted vs actual, the
//! critical path, failures with their reasons), each hand's joints over robot time, the
//! measurements and verdicts, and any abort, e-stop or loss. Written at the end of every run and
//! by `orchestrator report runs/<id>`, from the record alone.
//!
//! - [`read`]: the record's text into a [`read::RunRecord`] (pure; damaged lines become problems);
//! - [`svg`]: the charts;
//! - [`mod@html`]: markup whose every interpolated text is escaped ([`crate::html!`]).

pub mod html;
pub mod read;
pub mod svg;

use std::path::Path;

use crate::html;
use html::Html;

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{0}: no such run record (no events.jsonl)")]
    NoRecord(String),
    #[error("{file}: {source}")]
    Io {
        file: String,
        source: std::io::Error,
    },
}

/// What `write` made.
#[derive(Debug)]
pub struct Written {
    pub file: std::path::PathBuf,
    /// What could not be read from the record (file:line: why).
    pub problems: Vec<read::Problem>,
}

/// Reads the record in `dir` and writes `dir/report.html`.
pub fn write(dir: &Path) -> Result<Written, ReportError> {
    let ev = dir.join("events.jsonl");
    let bytes = std::fs::read(&ev).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => ReportError::NoRecord(dir.display().to_string()),
        _ => ReportError::Io {
            file: ev.display().to_string(),
            source: e,
        },
    })?;
    let events = String::from_utf8_lossy(&bytes);
    let summary = std::fs::read_to_string(dir.join("summary.json")).ok();
    let run = dir
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let rec = read::read(&events, summary.as_deref(), &run);
    let html = render(&rec);
    let file = dir.join("report.html");
    let tmp = dir.join("report.html.tmp");
    std::fs::write(&tmp, html)
        .and_then(|_| std::fs::rename(&tmp, &file))
        .map_err(|e| ReportError::Io {
            file: file.display().to_string(),
            source: e,
        })?;
    Ok(Written {
        file,
        problems: rec.problems,
    })
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;margin:1.5em;color:#111827;max-width:1100px}\
h1{font-size:1.4em}h2{font-size:1.15em;margin-top:1.6em}table{border-collapse:collapse;margin:.4em 0}\
td,th{border:1px solid #d1d5db;padding:3px 8px;text-align:left;font-size:.9em}\
.badge{display:inline-block;padding:2px 10px;border-radius:4px;color:white;font-weight:bold}\
.problems{background:#fef3c7;border:1px solid #f59e0b;padding:.5em 1em}\
.notice{background:#fee2e2;border:1px solid #ef4444;padding:.3em 1em;margin:.3em 0}\
.legend span{display:inline-block;margin-right:1em;font-size:.85em}";

/// The page (pure).
pub fn render(r: &read::RunRecord) -> String {
    let mut h = Html::new();
    let s = r.status.as_ref();
    let title = format!(
        "run {} — {}",
        r.run,
        s.map(|s| s.protocol.as_str()).unwrap_or("?")
    );
    html!(
        h,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{STYLE}</style></head><body>",
        title
    );
    let (outcome, reason) = r
        .outcome
        .clone()
        .unwrap_or(("unknown (the run did not end)".into(), None));
    let colour = match outcome.as_str() {
        "succeeded" => "#16a34a",
        "unverified" => "#ca8a04",
        _ => "#dc2626",
    };
    html!(
        h,
        "<h1>{}</h1><p>protocol <b id=\"protocol\">{}</b> · embodiment <b id=\"embodiment\">{}</b> · \
         hands {} · outcome <span id=\"outcome\" class=\"badge\" style=\"background:{}\">{}</span>",
        r.run,
        s.map(|s| s.protocol.as_str()).unwrap_or("?"),
        s.map(|s| s.embodiment.as_str()).unwrap_or("?"),
        s.map(|s| s.hands.join(", ")).unwrap_or_default(),
        colour,
        outcome
    );
    if let Some(w) = reason {
        html!(h, " <span id=\"outcome-reason\">{}</span>", w);
    }
    h.lit("</p>");
    if !r.problems.is_empty() {
        h.lit("<div class=\"problems\" id=\"problems\"><b>This record is damaged or incomplete; the report shows what could be read.</b><ul>");
        for p in &r.problems {
            html!(h, "<li>{}</li>", p.to_string());
        }
        h.lit("</ul></div>");
    }
    for n in &r.notices {
        html!(
            h,
            "<div class=\"notice\"><b>{}</b> at {:.1} s: {}</div>",
            n.what,
            n.t_s,
            n.text
        );
    }
    let last_sample = r
        .hands
        .values()
        .flat_map(|v| v.last().map(|s| s.t_s))
        .fold(0.0, f64::max);
    let t_max = svg::span(s, last_sample);
    h.lit("<h2>Nodes</h2>");
    if let Some(s) = s {
        h.lit("<p class=\"legend\"><span>grey: predicted</span><span>coloured: actual (green succeeded, red failed, orange aborted, yellow unverified, blue running)</span><span>★ critical path</span></p>");
        h.push(&svg::gantt(s, t_max));
        h.lit("<table id=\"nodes\"><tr><th>node</th><th>what</th><th>status</th><th>start s</th><th>end s</th><th>predicted s</th><th>reason</th></tr>");
        for n in &s.nodes {
            let f = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
            html!(
                h,
                "<tr id=\"row-{}\"><td>{}{}</td><td>{}</td><td style=\"color:{}\">{}</td><td>{}</td><td>{}</td><td>{:.1}</td><td>{}</td></tr>",
                n.id,
                if n.critical { "★ " } else { "" },
                n.id,
                n.what,
                svg::status_colour(n.status),
                n.status,
                f(n.start_s),
                f(n.end_s),
                n.predicted_s,
                n.reason.as_deref().unwrap_or("")
            );
        }
        h.lit("</table>");
    } else {
        h.lit("<p>No plan in the record.</p>");
    }
    h.lit("<h2>Verdicts (judged by the simulated world)</h2><table id=\"verdicts\"><tr><th>node</th><th>hand</th><th>verdict</th><th>reasons</th></tr>");
    for v in &r.verdicts {
        let (word, c) = match v.success {
            Some(true) => ("success", "#16a34a"),
            Some(false) => ("FAILURE", "#dc2626"),
            None => ("completed, NOT VERIFIED", "#ca8a04"),
        };
        html!(
            h,
            "<tr><td>{}</td><td>{}</td><td style=\"color:{}\">{}</td><td>{}</td></tr>",
            v.node,
            v.hand,
            c,
            word,
            v.reasons.join("; ")
        );
    }
    h.lit("</table><h2>Measurements</h2><table id=\"measurements\"><tr><th>node</th><th>hand</th><th>measurement</th><th>value</th></tr>");
    for m in &r.measurements {
        html!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{:.2} mm</td></tr>",
            m.node,
            m.hand,
            m.name,
            m.value
        );
    }
    h.lit("</table>");
    for (hand, samples) in &r.hands {
        html!(
            h,
            "<h2 id=\"hand-{}\">Hand {} ({} samples)</h2>",
            hand,
            hand,
            samples.len()
        );
        h.push(&svg::hand_plots(hand, samples, t_max));
    }
    html!(
        h,
        "<p style=\"color:#6b7280;font-size:.8em\">{} record lines · written by orchestrator {}</p></body></html>",
        r.lines,
        env!("CARGO_PKG_VERSION")
    );
    h.into_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{ArmView, NodeStatus, NodeView, RunStage, RunStatus};

    /// Markup an attacker would put in a name (a hand's certificate may publish its own
    /// state; a record may be edited).
    const EVIL: [&str; 2] = [
        "<script>alert(1)</script>",
        "\"'><img id=\"pwned\" src=x onerror=alert(1)>",
    ];

    #[test]
    fn markup_in_every_name_field_of_a_record_is_text_in_the_report() {
        for evil in EVIL {
            let node = NodeView {
                id: evil.into(),
                after: vec![evil.into()],
                what: evil.into(),
                hands: vec![evil.into()],
                arms: vec![evil.into()],
                status: NodeStatus::Failed,
                attempt: 1,
                reason: Some(evil.into()),
                start_s: Some(0.0),
                end_s: Some(1.0),
                predicted_start_s: 0.0,
                predicted_s: 1.0,
                critical: true,
            };
            let status = RunStatus {
                version: 1,
                run: evil.into(),
                protocol: evil.into(),
                embodiment: evil.into(),
                t_s: 1.0,
                time_scale: 1.0,
                stage: RunStage::Failed,
                reason: Some(evil.into()),
                hands: vec![evil.into()],
                nodes: vec![node],
                arms: vec![ArmView {
                    name: evil.into(),
                    node: Some(evil.into()),
                    fraction: 1.0,
                }],
                seq: 1,
            };
            let id = format!("{evil}/{evil}/1/ab");
            let (z7, e7, c7) = ([0.0; 7], [0u16; 7], [true; 7]);
            let state = serde_json::json!({"version":1,"hand":evil,"t_s":0.5,"homed":true,
                "q_mm":z7,"speed_mm_s":z7,"effort":e7,"contact":c7,"activity":"running"});
            let ev = |e: serde_json::Value| serde_json::json!({"version":1,"hand":evil,"t_s":0.5,"seq":1,"id":id,"event":e});
            let lines = [
                serde_json::json!({"t_wall_s": 0.0, "what": "run_started", "data": {}}),
                serde_json::json!({"t_wall_s": 0.1, "what": "status", "data": status}),
                serde_json::json!({"t_wall_s": 0.2, "what": "state", "data": state}),
                serde_json::json!({"t_wall_s": 0.3, "what": "event", "data": ev(serde_json::json!({"kind":"measurement","name":evil,"value":1.0}))}),
                serde_json::json!({"t_wall_s": 0.4, "what": "event", "data": ev(serde_json::json!({"kind":"finished","success":false,"reasons":[evil],"hand_s":1.0}))}),
                serde_json::json!({"t_wall_s": 0.5, "what": "event", "data": ev(serde_json::json!({"kind":"fault","reason":evil}))}),
                serde_json::json!({"t_wall_s": 0.6, "what": "estop", "data": {"version":1,"reason":evil,"by":evil}}),
                serde_json::json!({"t_wall_s": 0.7, "what": "run_control", "data": {"action":evil,"reason":evil}}),
                serde_json::json!({"t_wall_s": 0.8, "what": "agent_lost", "data": evil}),
                serde_json::json!({"t_wall_s": 0.9, "what": evil, "data": evil}),
                serde_json::json!({"t_wall_s": 1.0, "what": "run_ended", "data": {"outcome":evil,"reason":evil}}),
            ];
            let text: String = lines.iter().map(|l| format!("{l}\n")).collect::<String>() + evil;
            let rec = read::read(&text, Some(evil), evil);
            assert!(rec.hands.contains_key(evil) && !rec.verdicts.is_empty());
            let page = render(&rec);
            for bad in ["<script", "<img", "onerror=alert(1)>", "'>"] {
                assert!(!page.contains(bad), "{bad} in the report of {evil}");
            }
            // It is all there, as text.
            assert!(
                page.contains("&lt;script&gt;alert(1)&lt;/script&gt;")
                    || page.contains("&lt;img id=&quot;pwned&quot;")
            );
        }
    }
}
