//! Reads a run record (`events.jsonl`, `summary.json`) into what the report shows. Pure over the
//! text: every line that cannot be read becomes a [`Problem`] naming its file and line, and the
//! rest is still used, so a truncated or damaged record still renders what it can.

use std::collections::BTreeMap;

use protocol::{AgentEvent, AgentState, Event, NodeStatus, RunStage, RunStatus};
use serde_json::Value;

/// A part of the record that could not be read.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub file: String,
    pub line: Option<usize>,
    pub message: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.line {
            Some(l) => write!(f, "{}:{l}: {}", self.file, self.message),
            None => write!(f, "{}: {}", self.file, self.message),
        }
    }
}

/// One state sample of a hand, on the run's robot timeline.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Robot seconds since the run's executor started (the nodes' time 0).
    pub t_s: f64,
    pub q_mm: [f64; 7],
    pub effort: [u16; 7],
    pub load: [i32; 7],
    pub contact: [bool; 7],
    pub activity: String,
}

/// A measurement a hand reported.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    pub hand: String,
    pub node: String,
    pub name: String,
    pub value: f64,
}

/// A hand node's verdict from the world.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    pub hand: String,
    pub node: String,
    /// None: completed, not verified (no world).
    pub success: Option<bool>,
    pub reasons: Vec<String>,
}

/// Something an operator must see: an e-stop, a run control, a lost agent or router, an abort.
#[derive(Debug, Clone, PartialEq)]
pub struct Notice {
    pub t_s: f64,
    pub what: String,
    pub text: String,
}

/// Everything the report shows.
#[derive(Debug, Clone, Default)]
pub struct RunRecord {
    pub run: String,
    /// The last status snapshot (plan, node states), with later node lines applied.
    pub status: Option<RunStatus>,
    /// The summary's outcome and reason, if the run ended.
    pub outcome: Option<(String, Option<String>)>,
    pub time_scale: f64,
    pub hands: BTreeMap<String, Vec<Sample>>,
    pub measurements: Vec<Measurement>,
    pub verdicts: Vec<Verdict>,
    pub notices: Vec<Notice>,
    pub problems: Vec<Problem>,
    pub lines: usize,
}

/// The node of a command id `<run>/<node>/<attempt>`.
/// The node of a command id `<run>/<node>/<attempt>/<nonce>` (or `<run>/<node>/<attempt>`).
fn node_of(id: &str) -> String {
    id.split('/').nth(1).unwrap_or(id).to_string()
}

fn text(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        Value::Null => String::new(),
        v => v.to_string(),
    }
}

/// Reads a record from its two files' text (`summary` None: absent).
pub fn read(events: &str, summary: Option<&str>, run: &str) -> RunRecord {
    let mut r = RunRecord {
        run: run.to_string(),
        time_scale: 1.0,
        ..Default::default()
    };
    let ev_file = "events.jsonl".to_string();
    let ends_cleanly = events.is_empty() || events.ends_with('\n');
    let n_lines = events.lines().count();
    // Robot time 0 of the nodes: when the executor started (the `run_started` line).
    let mut origin = 0.0;
    for (i, line) in events.lines().enumerate() {
        let ln = i + 1;
        r.lines = ln;
        if line.trim().is_empty() {
            continue;
        }
        let v: Value = match serde_json::from_str(line) {
            Ok(v) => v,
            Err(e) => {
                let truncated = ln == n_lines && !ends_cleanly;
                r.problems.push(Problem {
                    file: ev_file.clone(),
                    line: Some(ln),
                    message: if truncated {
                        format!("the last line is cut off ({e}): the record ends here")
                    } else {
                        format!("not JSON: {e}")
                    },
                });
                continue;
            }
        };
        let what = v["what"].as_str().unwrap_or("");
        // Wall seconds for now: put on the run's robot timeline once the whole record is read.
        let t = v["t_wall_s"].as_f64().unwrap_or(0.0);
        let data = &v["data"];
        let bad = |r: &mut RunRecord, e: serde_json::Error| {
            r.problems.push(Problem {
                file: ev_file.clone(),
                line: Some(ln),
                message: format!("a `{what}` line that does not parse: {e}"),
            })
        };
        match what {
            "run_started" => origin = t,
            "status" => match serde_json::from_value::<RunStatus>(data.clone()) {
                Ok(s) => {
                    r.time_scale = s.time_scale;
                    r.status = Some(s);
                }
                Err(e) => bad(&mut r, e),
            },
            "state" | "agent_state" => match serde_json::from_value::<AgentState>(data.clone()) {
                Ok(st) => r.hands.entry(st.hand.clone()).or_default().push(Sample {
                    t_s: t,
                    q_mm: st.q_mm,
                    effort: st.effort,
                    load: st.load,
                    contact: st.contact,
                    activity: st.activity.to_string(),
                }),
                Err(e) => bad(&mut r, e),
            },
            "event" | "event_recovered" => match serde_json::from_value::<AgentEvent>(data.clone())
            {
                Ok(ev) => {
                    let node = ev.id.as_deref().map(node_of).unwrap_or_default();
                    let at = v["t_run_s"].as_f64().unwrap_or(t);
                    match ev.event {
                        Event::Measurement { name, value } => r.measurements.push(Measurement {
                            hand: ev.hand,
                            node,
                            name,
                            value,
                        }),
                        Event::Finished {
                            success, reasons, ..
                        } => r.verdicts.push(Verdict {
                            hand: ev.hand,
                            node,
                            success,
                            reasons,
                        }),
                        Event::Fault { reason } => r.notices.push(Notice {
                            t_s: at,
                            what: format!("fault on {}", ev.hand),
                            text: reason,
                        }),
                        Event::Stopped { reason, .. } => r.notices.push(Notice {
                            t_s: at,
                            what: format!("{} stopped", ev.hand),
                            text: reason,
                        }),
                        _ => {}
                    }
                }
                Err(e) => bad(&mut r, e),
            },
            "estop" => r.notices.push(Notice {
                t_s: t,
                what: "E-STOP".into(),
                text: format!(
                    "{}{}",
                    text(&data["reason"]),
                    data["by"]
                        .as_str()
                        .map(|b| format!(" (by {b})"))
                        .unwrap_or_default()
                ),
            }),
            "run_control" => r.notices.push(Notice {
                t_s: t,
                what: format!("run control: {}", text(&data["action"])),
                text: text(&data["reason"]),
            }),
            "agent_lost" | "router_lost" => r.notices.push(Notice {
                t_s: t,
                what: what.replace('_', " "),
                text: text(data),
            }),
            w if w.starts_with("node_") && w != "node_started" => {
                // A node change after the last snapshot (a record cut short before the end).
                let id = data["node"].as_str().unwrap_or("");
                let status: Option<NodeStatus> =
                    serde_json::from_value(Value::String(w["node_".len()..].replace('_', "-")))
                        .ok();
                if let (Some(s), Some(st)) = (r.status.as_mut(), status) {
                    if let Some(n) = s.nodes.iter_mut().find(|n| n.id == id) {
                        n.status = st;
                        n.reason = data["reason"].as_str().map(str::to_string);
                    }
                }
            }
            "run_ended" => {
                r.outcome = Some((
                    text(&data["outcome"]),
                    data["reason"].as_str().map(str::to_string),
                ))
            }
            _ => {}
        }
    }
    let to_robot = |t: f64| (t - origin) * r.time_scale;
    for samples in r.hands.values_mut() {
        for x in samples.iter_mut() {
            x.t_s = to_robot(x.t_s);
        }
    }
    for n in r.notices.iter_mut() {
        n.t_s = to_robot(n.t_s);
    }
    if r.status.is_none() {
        r.problems.push(Problem {
            file: ev_file.clone(),
            line: None,
            message: "no status line: the plan and the node states are unknown".into(),
        });
    }
    match summary {
        None => r.problems.push(Problem {
            file: "summary.json".into(),
            line: None,
            message: "missing: the run did not end (crashed or still running)".into(),
        }),
        Some(text) => match serde_json::from_str::<Value>(text) {
            Ok(v) => {
                if v["outcome"] == "running" {
                    r.problems.push(Problem {
                        file: "summary.json".into(),
                        line: None,
                        message: "an interim summary: the run did not end (crashed or still running); it is the run as of its last node change".into(),
                    });
                }
                if r.outcome.is_none() {
                    r.outcome = v["outcome"]
                        .as_str()
                        .map(|o| (o.to_string(), v["reason"].as_str().map(str::to_string)));
                }
            }
            Err(e) => r.problems.push(Problem {
                file: "summary.json".into(),
                line: Some(e.line()),
                message: format!("does not parse: {e}"),
            }),
        },
    }
    if r.outcome.is_none() {
        if let Some(s) = &r.status {
            if s.stage.over() || s.stage == RunStage::Paused {
                r.outcome = Some((format!("{:?}", s.stage).to_lowercase(), s.reason.clone()));
            }
        }
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cut_off_last_line_and_a_garbage_line_are_named_and_the_rest_is_read() {
        let ev =
            "{\"t_wall_s\":0.1,\"what\":\"estop\",\"data\":{\"version\":1,\"reason\":\"r\"}}\n\
                  not json\n\
                  {\"t_wall_s\":0.2,\"what\":\"estop\",\"data\":{\"ver";
        let r = read(ev, None, "x");
        assert_eq!(r.notices.len(), 1);
        let p: Vec<String> = r.problems.iter().map(|p| p.to_string()).collect();
        assert!(p[0].starts_with("events.jsonl:2: not JSON"), "{p:?}");
        assert!(
            p[1].starts_with("events.jsonl:3: the last line is cut off"),
            "{p:?}"
        );
        assert!(
            p.iter().any(|x| x.starts_with("summary.json: missing")),
            "{p:?}"
        );
        assert!(p.iter().any(|x| x.contains("no status line")), "{p:?}");
    }

    #[test]
    fn a_command_id_names_its_node() {
        assert_eq!(node_of("run-1/open_tube/2"), "open_tube");
        assert_eq!(node_of("run-1/open_tube/2/9f3a"), "open_tube");
        assert_eq!(node_of("odd"), "odd");
    }
}
