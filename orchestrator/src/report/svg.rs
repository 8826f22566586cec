//! Inline SVG for the report: the Gantt chart of the nodes and the joint plots. Hand-written
//! SVG (no fonts, no scripts): browsers and file viewers render it as is. Built with
//! [`crate::html!`], so every name and reason in it is escaped; only numbers are captured by
//! name in its format strings.

use protocol::{NodeStatus, RunStatus};

use super::html::Html;
use super::read::Sample;
use crate::html;

/// The seven joints, in the paper's order.
pub const JOINTS: [&str; 7] = [
    "q0 base jaw",
    "q1 base tip L",
    "q2 base tip R",
    "q3 separation",
    "q4 aux jaw",
    "q5 aux tip L",
    "q6 aux tip R",
];
const COLOURS: [&str; 7] = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
];

pub fn status_colour(s: NodeStatus) -> &'static str {
    match s {
        NodeStatus::Succeeded => "#16a34a",
        NodeStatus::Unverified => "#ca8a04",
        NodeStatus::Failed => "#dc2626",
        NodeStatus::Aborted => "#ea580c",
        NodeStatus::Running => "#2563eb",
        NodeStatus::Cancelled | NodeStatus::NotRun => "#9ca3af",
    }
}

/// A tick step of about `span / 8`: 1, 2 or 5 times a power of ten.
fn nice_step(span: f64) -> f64 {
    let raw = (span / 8.0).max(1e-9);
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * p)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * p)
}

const W: f64 = 1000.0;
const LEFT: f64 = 190.0;
const RIGHT: f64 = 20.0;

fn x_axis(out: &mut Html, t_max: f64, y: f64, height: f64) {
    let step = nice_step(t_max);
    let mut t = 0.0;
    while t <= t_max + 1e-9 {
        let x = LEFT + t / t_max * (W - LEFT - RIGHT);
        html!(
            out,
            r##"<line x1="{x:.1}" y1="0" x2="{x:.1}" y2="{y:.1}" stroke="#e5e7eb"/><text x="{x:.1}" y="{:.1}" font-size="11" text-anchor="middle" fill="#374151">{t}</text>"##,
            y + 14.0
        );
        t += step;
    }
    html!(
        out,
        r##"<text x="{:.1}" y="{:.1}" font-size="11" text-anchor="end" fill="#374151">robot time (s)</text>"##,
        W - RIGHT,
        height - 2.0
    );
}

/// The time axis of every chart of a run: its last moment, and a little room.
pub fn span(s: Option<&RunStatus>, last_sample_s: f64) -> f64 {
    s.into_iter()
        .flat_map(|s| {
            s.nodes.iter().flat_map(|n| {
                [
                    n.predicted_start_s + n.predicted_s,
                    n.end_s.unwrap_or(0.0),
                    n.start_s.unwrap_or(0.0),
                ]
            })
        })
        .fold(last_sample_s, f64::max)
        .max(1.0)
        * 1.05
}

/// The nodes, predicted (thin grey) against actual (coloured by outcome), the critical path
/// marked ★, failures and cancellations labelled with their reasons.
pub fn gantt(s: &RunStatus, t_max: f64) -> Html {
    let row = 30.0;
    let top = 6.0;
    let h = top + row * s.nodes.len() as f64 + 34.0;
    let t_max = t_max.max(1.0);
    let px = |t: f64| LEFT + t.clamp(0.0, t_max) / t_max * (W - LEFT - RIGHT);
    let mut out = Html::new();
    html!(
        out,
        r#"<svg id="gantt" xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {W} {h:.0}" width="100%" role="img" aria-label="Gantt chart of the nodes">"#
    );
    x_axis(&mut out, t_max, h - 34.0, h);
    for (i, n) in s.nodes.iter().enumerate() {
        let y = top + row * i as f64;
        let label = if n.critical {
            format!("★ {}", n.id)
        } else {
            n.id.clone()
        };
        let weight = if n.critical { "bold" } else { "normal" };
        let why = n
            .reason
            .as_deref()
            .map(|r| format!(": {r}"))
            .unwrap_or_default();
        html!(
            out,
            r##"<g class="node" id="gantt-{}" data-node="{}" data-status="{}"><title>{}: {} — {}{}</title><text x="4" y="{:.1}" font-size="12" font-weight="{}" fill="#111827">{}</text><rect x="{:.1}" y="{:.1}" width="{:.1}" height="7" fill="#cbd5e1"/>"##,
            n.id,
            n.id,
            n.status,
            n.id,
            n.what,
            n.status,
            why,
            y + 17.0,
            weight,
            label,
            px(n.predicted_start_s),
            y + 3.0,
            (px(n.predicted_start_s + n.predicted_s) - px(n.predicted_start_s)).max(1.0),
        );
        if let Some(a) = n.start_s {
            let b = n.end_s.unwrap_or(s.t_s.max(a));
            let (stroke, width) = if n.critical {
                ("#111827", 1.5)
            } else {
                ("none", 0.0)
            };
            html!(
                out,
                r#"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="13" fill="{}" stroke="{}" stroke-width="{}"/>"#,
                px(a),
                y + 11.0,
                (px(b) - px(a)).max(2.0),
                status_colour(n.status),
                stroke,
                width
            );
        }
        let note = match n.status {
            NodeStatus::Failed | NodeStatus::Aborted | NodeStatus::Cancelled => Some(format!(
                "{}{}",
                n.status,
                n.reason
                    .as_deref()
                    .map(|r| format!(": {r}"))
                    .unwrap_or_default()
            )),
            _ => None,
        };
        if let Some(note) = note {
            let x = n
                .end_s
                .or(n.start_s)
                .map(|t| px(t) + 6.0)
                .unwrap_or(px(n.predicted_start_s));
            let short: String = note.chars().take(110).collect();
            html!(
                out,
                r##"<text class="reason" x="{x:.1}" y="{:.1}" font-size="11" fill="#b91c1c">{}</text>"##,
                y + 22.0,
                short
            );
        }
        out.lit("</g>");
    }
    out.lit("</svg>");
    out
}

/// One joint's value in a sample.
type Series<'a> = &'a dyn Fn(&Sample, usize) -> f64;

/// One hand's joints over robot time: positions (mm) with contact marks, and each servo's load
/// against its standing order's effort limit (% of stall torque).
pub fn hand_plots(hand: &str, samples: &[Sample], t_max: f64) -> Html {
    let t_max = t_max.max(1.0);
    let plot_w = W - LEFT - RIGHT;
    let px = |t: f64| LEFT + t.clamp(0.0, t_max) / t_max * plot_w;
    let chart = |id: &str,
                 title: &str,
                 lo: f64,
                 hi: f64,
                 unit: &str,
                 series: Series,
                 dashed: Option<Series>| {
        let (h, pad) = (240.0, 24.0);
        let py = |v: f64| pad + (1.0 - (v.clamp(lo, hi) - lo) / (hi - lo)) * (h - 2.0 * pad);
        let mut o = Html::new();
        html!(
            o,
            r##"<svg id="{}" class="plot" data-hand="{}" xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {W} {:.0}" width="100%" role="img" aria-label="{}"><text x="4" y="14" font-size="12" font-weight="bold">{}</text>"##,
            id,
            hand,
            h + 20.0,
            title,
            title,
        );
        x_axis(&mut o, t_max, h - pad, h + 20.0);
        let step = nice_step(hi - lo);
        let mut v = (lo / step).ceil() * step;
        while v <= hi + 1e-9 {
            let y = py(v);
            html!(
                o,
                r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#f3f4f6"/><text x="{:.1}" y="{:.1}" font-size="10" text-anchor="end">{v} {}</text>"##,
                W - RIGHT,
                LEFT - 4.0,
                py(v) + 3.0,
                unit
            );
            v += step;
        }
        for j in 0..7 {
            let pts: Vec<String> = samples
                .iter()
                .map(|s| format!("{:.1},{:.1}", px(s.t_s), py(series(s, j))))
                .collect();
            html!(
                o,
                r#"<polyline class="series" data-joint="q{j}" fill="none" stroke="{}" stroke-width="1.4" points="{}"><title>{}</title></polyline>"#,
                COLOURS[j],
                pts.join(" "),
                JOINTS[j]
            );
            if let Some(d) = dashed {
                let pts: Vec<String> = samples
                    .iter()
                    .map(|s| format!("{:.1},{:.1}", px(s.t_s), py(d(s, j))))
                    .collect();
                html!(
                    o,
                    r#"<polyline fill="none" stroke="{}" stroke-width="0.8" stroke-dasharray="3 3" points="{}"/>"#,
                    COLOURS[j],
                    pts.join(" ")
                );
            }
            html!(
                o,
                r#"<text x="8" y="{:.1}" font-size="11" fill="{}">{}</text>"#,
                40.0 + 16.0 * j as f64,
                COLOURS[j],
                JOINTS[j]
            );
        }
        o.lit("</svg>");
        o
    };
    let mut out = chart(
        &format!("plot-{hand}-position"),
        &format!("hand {hand}: joint positions (mm)"),
        0.0,
        70.0,
        "mm",
        &|s, j| s.q_mm[j],
        None,
    );
    out.push(&chart(
        &format!("plot-{hand}-effort"),
        &format!("hand {hand}: servo load, dashed: effort limit (% of stall torque)"),
        -100.0,
        100.0,
        "%",
        &|s, j| f64::from(s.load[j]) / 10.0,
        Some(&|s, j| f64::from(s.effort[j]) / 10.0),
    ));
    // Contact flags: one strip per joint, marked where its last move ended in contact.
    let strip = 12.0;
    let h = 10.0 + strip * 7.0 + 24.0;
    html!(
        out,
        r#"<svg id="plot-{}-contact" class="plot" data-hand="{}" xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {W} {h:.0}" width="100%" role="img" aria-label="contact flags">"#,
        hand,
        hand
    );
    x_axis(&mut out, t_max, 10.0 + strip * 7.0, h);
    for j in 0..7 {
        let y = 10.0 + strip * j as f64;
        html!(
            out,
            r#"<text x="4" y="{:.1}" font-size="10" fill="{}">contact {}</text>"#,
            y + 9.0,
            COLOURS[j],
            JOINTS[j]
        );
        let mut k = 0;
        while k < samples.len() {
            if !samples[k].contact[j] {
                k += 1;
                continue;
            }
            let a = samples[k].t_s;
            while k < samples.len() && samples[k].contact[j] {
                k += 1;
            }
            let b = samples.get(k).map(|s| s.t_s).unwrap_or(t_max);
            html!(
                out,
                r#"<rect class="contact" x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{}"/>"#,
                px(a),
                y + 1.0,
                (px(b) - px(a)).max(1.0),
                strip - 2.0,
                COLOURS[j]
            );
        }
    }
    out.lit("</svg>");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_are_round() {
        assert_eq!(nice_step(35.0), 5.0);
        assert_eq!(nice_step(200.0), 50.0);
        assert_eq!(nice_step(0.7), 0.1);
    }
}
