//! `runs/<id>/report.html`: a self-contained page of one run (no network, inline SVG, no
//! script): the protocol and embodiment, a Gantt chart of the nodes (predicted vs actual, the
//! critical path, failures with their reasons), each hand's joints over robot time, the
//! measurements and verdicts, and any abort, e-stop or loss. Written at the end of every run and
//! by `orchestrator report runs/<id>`, from the record alone.
//!
//! - [`read`]: the record's text into a [`read::RunRecord`] (pure; damaged lines become problems);
//! - [`svg`]: the charts.

pub mod read;
pub mod svg;

use std::fmt::Write;
use std::path::Path;

use svg::esc;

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
    let mut h = String::new();
    let s = r.status.as_ref();
    let title = format!(
        "run {} — {}",
        r.run,
        s.map(|s| s.protocol.as_str()).unwrap_or("?")
    );
    let _ = write!(
        h,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{STYLE}</style></head><body>",
        esc(&title)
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
    let _ = write!(
        h,
        "<h1>{}</h1><p>protocol <b id=\"protocol\">{}</b> · embodiment <b id=\"embodiment\">{}</b> · \
         hands {} · outcome <span id=\"outcome\" class=\"badge\" style=\"background:{colour}\">{}</span>{}</p>",
        esc(&r.run),
        esc(s.map(|s| s.protocol.as_str()).unwrap_or("?")),
        esc(s.map(|s| s.embodiment.as_str()).unwrap_or("?")),
        esc(&s.map(|s| s.hands.join(", ")).unwrap_or_default()),
        esc(&outcome),
        reason
            .map(|w| format!(" <span id=\"outcome-reason\">{}</span>", esc(&w)))
            .unwrap_or_default()
    );
    if !r.problems.is_empty() {
        h.push_str("<div class=\"problems\" id=\"problems\"><b>This record is damaged or incomplete; the report shows what could be read.</b><ul>");
        for p in &r.problems {
            let _ = write!(h, "<li>{}</li>", esc(&p.to_string()));
        }
        h.push_str("</ul></div>");
    }
    for n in &r.notices {
        let _ = write!(
            h,
            "<div class=\"notice\"><b>{}</b> at {:.1} s: {}</div>",
            esc(&n.what),
            n.t_s,
            esc(&n.text)
        );
    }
    let last_sample = r
        .hands
        .values()
        .flat_map(|v| v.last().map(|s| s.t_s))
        .fold(0.0, f64::max);
    let t_max = svg::span(s, last_sample);
    h.push_str("<h2>Nodes</h2>");
    if let Some(s) = s {
        h.push_str("<p class=\"legend\"><span>grey: predicted</span><span>coloured: actual (green succeeded, red failed, orange aborted, yellow unverified, blue running)</span><span>★ critical path</span></p>");
        h.push_str(&svg::gantt(s, t_max));
        h.push_str("<table id=\"nodes\"><tr><th>node</th><th>what</th><th>status</th><th>start s</th><th>end s</th><th>predicted s</th><th>reason</th></tr>");
        for n in &s.nodes {
            let f = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
            let _ = write!(
                h,
                "<tr id=\"row-{}\"><td>{}{}</td><td>{}</td><td style=\"color:{}\">{}</td><td>{}</td><td>{}</td><td>{:.1}</td><td>{}</td></tr>",
                esc(&n.id),
                if n.critical { "★ " } else { "" },
                esc(&n.id),
                esc(&n.what),
                svg::status_colour(n.status),
                n.status,
                f(n.start_s),
                f(n.end_s),
                n.predicted_s,
                esc(n.reason.as_deref().unwrap_or(""))
            );
        }
        h.push_str("</table>");
    } else {
        h.push_str("<p>No plan in the record.</p>");
    }
    h.push_str("<h2>Verdicts (judged by the simulated world)</h2><table id=\"verdicts\"><tr><th>node</th><th>hand</th><th>verdict</th><th>reasons</th></tr>");
    for v in &r.verdicts {
        let (word, c) = match v.success {
            Some(true) => ("success", "#16a34a"),
            Some(false) => ("FAILURE", "#dc2626"),
            None => ("completed, NOT VERIFIED", "#ca8a04"),
        };
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td style=\"color:{c}\">{word}</td><td>{}</td></tr>",
            esc(&v.node),
            esc(&v.hand),
            esc(&v.reasons.join("; "))
        );
    }
    h.push_str("</table><h2>Measurements</h2><table id=\"measurements\"><tr><th>node</th><th>hand</th><th>measurement</th><th>value</th></tr>");
    for m in &r.measurements {
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{:.2} mm</td></tr>",
            esc(&m.node),
            esc(&m.hand),
            esc(&m.name),
            m.value
        );
    }
    h.push_str("</table>");
    for (hand, samples) in &r.hands {
        let _ = write!(
            h,
            "<h2 id=\"hand-{}\">Hand {} ({} samples)</h2>",
            esc(hand),
            esc(hand),
            samples.len()
        );
        h.push_str(&svg::hand_plots(hand, samples, t_max));
    }
    let _ = write!(
        h,
        "<p style=\"color:#6b7280;font-size:.8em\">{} record lines · written by orchestrator {}</p></body></html>",
        r.lines,
        env!("CARGO_PKG_VERSION")
    );
    h
}
