//! Two run records of one protocol, compared (pure: their `events.jsonl` text in, the
//! differences out): `orchestrator rerun` runs a record's snapshot again on simulated agents and
//! uses this to say whether the world came out the same.
//!
//! What is compared, and how closely ([`tolerance`]):
//! - the outcome (succeeded, failed, aborted, unverified);
//! - every node's verdict and number of attempts;
//! - node order: the order of the nodes on each hand and each arm exactly, and across them
//!   every pair the record started further apart than [`order_slack_s`] (closer starts are
//!   concurrent branches whose order is timing);
//! - every measurement a procedure took, and every reading the simulated world gave at the end
//!   of a hand node (by node and attempt);
//! - the world at the end: the liquid (each vessel and pipette, what was spilled, what is
//!   closed), each pipette tip the run put into a mouth, and every object out of its holder.
//!
//! Durations are not compared: they follow this computer's load (robot time is wall time times
//! the time scale). [`Comparison::timing`] gives them beside each other.

use std::collections::BTreeMap;

use serde_json::Value;

/// Two nodes on different hands and arms whose record started closer than this (robot s) are
/// not an order: 1 s, or a quarter of the later start, whichever is more. Robot time is wall
/// time times the time scale, so a loaded computer stretches each branch differently (in a CI
/// run a rerun's `open_tube` took 23.2 s against the record's 16.6 s at 10x, and a tenth of the
/// later start called the branches' order a difference); the order on each hand and arm is
/// compared exactly anyway.
pub fn order_slack_s(later_start_s: f64) -> f64 {
    (0.25 * later_start_s).max(1.0)
}

/// How far a rerun's number may be from the record's: `abs + rel × |recorded|`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    pub abs: f64,
    pub rel: f64,
    pub unit: &'static str,
}

/// The tolerance for a number named `key` (the last name on its path).
pub fn tolerance(key: &str) -> Tolerance {
    let t = |abs, rel, unit| Tolerance { abs, rel, unit };
    match key {
        // Liquid volumes: each vessel and pipette.
        k if k.ends_with("_ul") || k == "vessels" => t(1.0, 0.005, "uL"),
        k if k.ends_with("_deg") => t(1.0, 0.0, "deg"),
        k if k.ends_with("_m") => t(0.002, 0.0, "m"),
        k if k.ends_with("_mm") || k.ends_with("radius") => t(0.2, 0.01, "mm"),
        k if k.ends_with("turns") => t(0.02, 0.02, "turns"),
        _ => t(1e-6, 0.01, ""),
    }
}

/// One way the rerun differs from the record.
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    /// Where: "outcome", "node dispense", "measurement open_tube/1 cap_radius", "liquid …".
    pub what: String,
    pub recorded: String,
    pub rerun: String,
    /// The tolerance it is outside of, for numbers.
    pub tolerance: Option<String>,
}

impl std::fmt::Display for Difference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: recorded {}, rerun {}",
            self.what, self.recorded, self.rerun
        )?;
        if let Some(t) = &self.tolerance {
            write!(f, " (tolerance {t})")?;
        }
        Ok(())
    }
}

/// What one record says, as compared.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trace {
    pub outcome: String,
    /// Per node: verdict, attempts, robot start and end (s), in protocol order.
    pub nodes: Vec<NodeTrace>,
    /// The order `node_started` lines came in.
    pub started: Vec<String>,
    /// Per node, the hands and arms it uses (from the record's first run status).
    pub resources: BTreeMap<String, Vec<String>>,
    /// "node/attempt" → measurement name → value.
    pub measurements: BTreeMap<String, BTreeMap<String, f64>>,
    /// "node/attempt" → the world's verdict and readings at the end of a hand node.
    pub finished: BTreeMap<String, Value>,
    /// The end of the run: liquid, tips (by node), objects (by name).
    pub world: Value,
    pub makespan_s: Option<f64>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct NodeTrace {
    pub id: String,
    pub status: String,
    pub attempts: u64,
    pub start_s: Option<f64>,
    pub end_s: Option<f64>,
}

/// Why a record cannot be compared.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Unreadable {
    #[error("events.jsonl line {line} is not JSON")]
    NotJson { line: usize },
    #[error("events.jsonl has no `run_ended` line: the run did not end")]
    NoEnd,
}

/// "<run>/<node>/<attempt>/<nonce>" (or, in older records, without the nonce) →
/// "node/attempt". Run and node ids are names: they hold no `/`.
fn node_attempt(id: &str) -> Option<String> {
    let mut it = id.split('/');
    let (_run, node, attempt) = (it.next()?, it.next()?, it.next()?);
    attempt.parse::<u32>().ok()?;
    Some(format!("{node}/{attempt}"))
}

impl Trace {
    /// Reads a record (the text of its `events.jsonl`).
    pub fn of(events: &str) -> Result<Trace, Unreadable> {
        let mut t = Trace::default();
        let mut ended = None;
        for (i, line) in events.lines().enumerate() {
            let v: Value =
                serde_json::from_str(line).map_err(|_| Unreadable::NotJson { line: i + 1 })?;
            let data = &v["data"];
            match v["what"].as_str().unwrap_or("") {
                "node_started" => {
                    if let Some(n) = data["node"].as_str() {
                        t.started.push(n.to_string());
                    }
                }
                "status" if t.resources.is_empty() => {
                    for n in data["nodes"].as_array().into_iter().flatten() {
                        let mut r: Vec<String> = ["hands", "arms"]
                            .iter()
                            .flat_map(|k| n[*k].as_array().into_iter().flatten())
                            .filter_map(|x| x.as_str().map(str::to_string))
                            .collect();
                        r.sort();
                        r.dedup();
                        if let Some(id) = n["id"].as_str() {
                            t.resources.insert(id.to_string(), r);
                        }
                    }
                }
                "event" => {
                    let Some(key) = data["id"].as_str().and_then(node_attempt) else {
                        continue;
                    };
                    let e = &data["event"];
                    match e["kind"].as_str() {
                        Some("measurement") => {
                            if let (Some(name), Some(x)) = (e["name"].as_str(), e["value"].as_f64())
                            {
                                t.measurements
                                    .entry(key)
                                    .or_default()
                                    .insert(name.to_string(), x);
                            }
                        }
                        Some("finished") => {
                            let readings: serde_json::Map<String, Value> = e["readings"]
                                .as_array()
                                .into_iter()
                                .flatten()
                                .map(|r| {
                                    (
                                        format!(
                                            "{}.{}",
                                            r["part"].as_str().unwrap_or("?"),
                                            r["quantity"].as_str().unwrap_or("?")
                                        ),
                                        r["value"].clone(),
                                    )
                                })
                                .collect();
                            t.finished.insert(
                                key,
                                serde_json::json!({"success": e["success"], "readings": readings}),
                            );
                        }
                        _ => {}
                    }
                }
                "run_ended" => ended = Some(data.clone()),
                _ => {}
            }
        }
        let end = ended.ok_or(Unreadable::NoEnd)?;
        t.outcome = end["outcome"].as_str().unwrap_or("?").to_string();
        t.makespan_s = end["makespan_s"].as_f64();
        t.nodes = end["nodes"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|n| NodeTrace {
                id: n["id"].as_str().unwrap_or("?").to_string(),
                status: n["status"].as_str().unwrap_or("?").to_string(),
                attempts: n["attempts"].as_u64().unwrap_or(0),
                start_s: n["start_s"].as_f64(),
                end_s: n["end_s"].as_f64(),
            })
            .collect();
        let keyed = |list: &Value, key: &str| -> Value {
            Value::Object(
                list.as_array()
                    .into_iter()
                    .flatten()
                    .map(|x| {
                        let mut x = x.clone();
                        let k = x
                            .as_object_mut()
                            .and_then(|o| o.remove(key))
                            .and_then(|k| k.as_str().map(str::to_string))
                            .unwrap_or_else(|| "?".into());
                        (k, x)
                    })
                    .collect(),
            )
        };
        t.world = serde_json::json!({
            "liquid": end["liquid"],
            "tips": keyed(&end["tips"], "node"),
            "objects": keyed(&end["objects"], "object"),
        });
        Ok(t)
    }
}

/// The two records side by side.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    pub differences: Vec<Difference>,
    /// How many values were compared.
    pub compared: usize,
    /// Per node: recorded and rerun duration (robot s), not compared.
    pub timing: Vec<(String, Option<f64>, Option<f64>)>,
}

fn num(x: f64) -> String {
    format!("{x:.4}")
}

/// Compares `a` and `b` (JSON) under `path`, numbers within their key's tolerance.
fn values(path: &str, key: &str, a: &Value, b: &Value, c: &mut Comparison) {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            for k in keys {
                let p = format!("{path} {k}");
                match (x.get(k), y.get(k)) {
                    (Some(u), Some(v)) => {
                        // A map's entries take its name's tolerance (`vessels`: volumes).
                        let inner = if u.is_number() { key_or(k, key) } else { k };
                        values(&p, inner, u, v, c)
                    }
                    (u, v) => {
                        c.compared += 1;
                        c.differences.push(Difference {
                            what: p,
                            recorded: u.map_or("(none)".into(), |u| u.to_string()),
                            rerun: v.map_or("(none)".into(), |v| v.to_string()),
                            tolerance: None,
                        })
                    }
                }
            }
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            for (i, (u, v)) in x.iter().zip(y).enumerate() {
                values(&format!("{path}[{i}]"), key, u, v, c);
            }
        }
        (Value::Number(_), Value::Number(_)) => {
            c.compared += 1;
            let (u, v) = (
                a.as_f64().unwrap_or(f64::NAN),
                b.as_f64().unwrap_or(f64::NAN),
            );
            let t = tolerance(key);
            let within = (u - v).abs() <= t.abs + t.rel * u.abs();
            if !within {
                c.differences.push(Difference {
                    what: path.to_string(),
                    recorded: num(u),
                    rerun: num(v),
                    tolerance: Some(format!(
                        "±{}{}{}",
                        t.abs,
                        if t.rel > 0.0 {
                            format!(" + {}%", t.rel * 100.0)
                        } else {
                            String::new()
                        },
                        if t.unit.is_empty() {
                            String::new()
                        } else {
                            format!(" {}", t.unit)
                        }
                    )),
                });
            }
        }
        _ => {
            c.compared += 1;
            if a != b {
                c.differences.push(Difference {
                    what: path.to_string(),
                    recorded: a.to_string(),
                    rerun: b.to_string(),
                    tolerance: None,
                });
            }
        }
    }
}

/// The key whose tolerance a number under a map named `outer` takes: the map's, when the
/// entry's own name says nothing (a vessel's name under `vessels`).
fn key_or<'a>(k: &'a str, outer: &'a str) -> &'a str {
    if tolerance(k) == tolerance("") {
        outer
    } else {
        k
    }
}

/// The order of `started` restricted to the nodes that use resource `r`.
fn sequence(t: &Trace, r: &str) -> Vec<String> {
    t.started
        .iter()
        .filter(|n| {
            t.resources
                .get(*n)
                .is_some_and(|rs| rs.iter().any(|x| x == r))
        })
        .cloned()
        .collect()
}

/// Compares a rerun `b` with the record `a`.
pub fn compare(a: &Trace, b: &Trace) -> Comparison {
    let mut c = Comparison {
        differences: vec![],
        compared: 0,
        timing: vec![],
    };
    let differ = |what: String, recorded: String, rerun: String| Difference {
        what,
        recorded,
        rerun,
        tolerance: None,
    };
    c.compared += 1;
    if a.outcome != b.outcome {
        c.differences.push(differ(
            "outcome".into(),
            a.outcome.clone(),
            b.outcome.clone(),
        ));
    }
    // Verdicts.
    let by_id: BTreeMap<&str, &NodeTrace> = b.nodes.iter().map(|n| (n.id.as_str(), n)).collect();
    for n in &a.nodes {
        c.compared += 1;
        match by_id.get(n.id.as_str()) {
            None => c.differences.push(differ(
                format!("node {}", n.id),
                n.status.clone(),
                "(not in the rerun)".into(),
            )),
            Some(m) => {
                if (&n.status, n.attempts) != (&m.status, m.attempts) {
                    c.differences.push(differ(
                        format!("node {}", n.id),
                        format!("{} after {} attempt(s)", n.status, n.attempts),
                        format!("{} after {} attempt(s)", m.status, m.attempts),
                    ));
                }
                let d = |x: &NodeTrace| x.start_s.zip(x.end_s).map(|(s, e)| e - s);
                c.timing.push((n.id.clone(), d(n), d(m)));
            }
        }
    }
    for m in b
        .nodes
        .iter()
        .filter(|m| !a.nodes.iter().any(|n| n.id == m.id))
    {
        c.compared += 1;
        c.differences.push(differ(
            format!("node {}", m.id),
            "(not in the record)".into(),
            m.status.clone(),
        ));
    }
    // Order: on each hand and arm exactly; across them where the record is clear.
    let mut resources: Vec<&String> = a.resources.values().flatten().collect();
    resources.sort();
    resources.dedup();
    for r in resources {
        c.compared += 1;
        let (x, y) = (sequence(a, r), sequence(b, r));
        if x != y {
            c.differences.push(differ(
                format!("order on {r}"),
                x.join(" → "),
                y.join(" → "),
            ));
        }
    }
    let start = |t: &Trace, id: &str| t.nodes.iter().find(|n| n.id == id).and_then(|n| n.start_s);
    for (i, p) in a.started.iter().enumerate() {
        for q in &a.started[i + 1..] {
            let (Some(sp), Some(sq)) = (start(a, p), start(a, q)) else {
                continue;
            };
            if sq - sp <= order_slack_s(sq) {
                continue;
            }
            c.compared += 1;
            let pos = |n: &String| b.started.iter().position(|x| x == n);
            if let (Some(ip), Some(iq)) = (pos(p), pos(q)) {
                if ip > iq {
                    c.differences.push(differ(
                        "order".into(),
                        format!("{p} started {:.1} s before {q}", sq - sp),
                        format!("{q} started before {p}"),
                    ));
                }
            }
        }
    }
    // Measurements and readings.
    let measured = |t: &Trace| {
        Value::Object(
            t.measurements
                .iter()
                .map(|(k, m)| {
                    (
                        k.clone(),
                        Value::Object(m.iter().map(|(n, x)| (n.clone(), (*x).into())).collect()),
                    )
                })
                .collect(),
        )
    };
    values("measurement", "", &measured(a), &measured(b), &mut c);
    let finished = |t: &Trace| {
        Value::Object(
            t.finished
                .iter()
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect(),
        )
    };
    values("the world after", "", &finished(a), &finished(b), &mut c);
    values("end:", "", &a.world, &b.world, &mut c);
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(what: &str, data: Value) -> String {
        serde_json::json!({"what": what, "data": data, "prev": "x"}).to_string() + "\n"
    }

    /// A two-hand record: `a` then `b` on the left, `c` on the right.
    fn record(vessel_ul: f64, radius: f64, order: [&str; 3], status_c: &str) -> String {
        let mut t = line(
            "status",
            serde_json::json!({"nodes": [
                {"id": "a", "hands": ["left"], "arms": []},
                {"id": "b", "hands": ["left"], "arms": ["left"]},
                {"id": "c", "hands": ["right"], "arms": []}]}),
        );
        for n in order {
            t += &line("node_started", serde_json::json!({"node": n, "attempt": 1}));
        }
        t += &line(
            "event",
            serde_json::json!({"id": "run-1/a/1", "event": {"kind": "measurement", "name": "body_radius", "value": radius}}),
        );
        t += &line(
            "event",
            serde_json::json!({"id": "run-1/a/1", "event": {"kind": "finished", "success": true,
                "readings": [{"part": "cap", "quantity": "turns", "value": 1.0}]}}),
        );
        let start = |n: &str| match n {
            "a" => 0.0,
            "c" => 0.2,
            _ => 5.0,
        };
        let node = |n: &str, s: &str| serde_json::json!({"id": n, "status": s, "attempts": 1, "start_s": start(n), "end_s": start(n) + 2.0});
        t += &line(
            "run_ended",
            serde_json::json!({"outcome": if status_c == "succeeded" {"succeeded"} else {"failed"},
                "nodes": [node("a", "succeeded"), node("b", "succeeded"), node("c", status_c)],
                "makespan_s": 7.0,
                "liquid": {"vessels": {"tube": vessel_ul}, "spilled_ul": 0.0, "closed": ["tube"]},
                "tips": [{"node": "b", "lateral_mm": 0.1, "depth_mm": 15.0, "angle_deg": 0.0}],
                "objects": [{"object": "tube", "xyz_m": [0.27, 0.14, 0.04], "place": "held", "arm": "left"}]}),
        );
        t
    }

    fn diff(a: &str, b: &str) -> Vec<Difference> {
        compare(&Trace::of(a).unwrap(), &Trace::of(b).unwrap()).differences
    }

    #[test]
    fn the_same_world_within_tolerance_is_no_difference() {
        let a = record(647.4872, 13.8794, ["a", "c", "b"], "succeeded");
        // Concurrent starts 0.2 s apart may swap; volumes within 1 uL + 0.5 %.
        let b = record(647.4876, 13.8795, ["c", "a", "b"], "succeeded");
        assert_eq!(diff(&a, &b), vec![]);
        let c = compare(&Trace::of(&a).unwrap(), &Trace::of(&b).unwrap());
        assert!(c.compared > 10, "{}", c.compared);
        assert_eq!(c.timing.len(), 3);
    }

    #[test]
    fn a_verdict_an_order_a_measurement_and_a_volume_are_differences() {
        let a = record(647.5, 13.88, ["a", "c", "b"], "succeeded");
        let d = diff(&a, &record(647.5, 13.88, ["a", "c", "b"], "failed"));
        assert_eq!(d.len(), 2, "{d:?}");
        assert_eq!(d[0].what, "outcome");
        assert_eq!(d[1].what, "node c");
        // b before a on the left hand: a hand's order, and a start 5 s apart, reversed.
        let d = diff(&a, &record(647.5, 13.88, ["b", "c", "a"], "succeeded"));
        assert!(d.iter().any(|x| x.what == "order on left"), "{d:?}");
        assert!(d.iter().any(|x| x.what == "order"), "{d:?}");
        let d = diff(&a, &record(647.5, 14.5, ["a", "c", "b"], "succeeded"));
        assert_eq!(d.len(), 1, "{d:?}");
        assert_eq!(d[0].what, "measurement a/1 body_radius");
        assert!(
            d[0].to_string().contains("tolerance ±0.2 + 1% mm"),
            "{}",
            d[0]
        );
        let d = diff(&a, &record(640.0, 13.88, ["a", "c", "b"], "succeeded"));
        assert_eq!(d.len(), 1, "{d:?}");
        assert_eq!(d[0].what, "end: liquid vessels tube");
        assert!(d[0].to_string().contains("uL"), "{}", d[0]);
    }

    #[test]
    fn a_record_that_did_not_end_or_is_not_json_cannot_be_compared() {
        assert_eq!(
            Trace::of(&line("status", serde_json::json!({}))),
            Err(Unreadable::NoEnd)
        );
        assert_eq!(
            Trace::of("{\"what\":\n"),
            Err(Unreadable::NotJson { line: 1 })
        );
    }

    #[test]
    fn tolerances_follow_the_quantity() {
        assert_eq!(tolerance("spilled_ul").unit, "uL");
        assert_eq!(tolerance("depth_mm").unit, "mm");
        assert_eq!(tolerance("cap_radius").unit, "mm");
        assert_eq!(tolerance("angle_deg").unit, "deg");
        assert_eq!(tolerance("xyz_m").unit, "m");
        assert_eq!(key_or("tube", "vessels"), "vessels");
        assert_eq!(key_or("depth_mm", "tips"), "depth_mm");
    }
}
