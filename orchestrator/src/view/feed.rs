//! What fills the hub: zenoh (every hand's state, events and liveliness, every run's status
//! snapshots, cell geometry and poses), or a run record played back at a chosen speed.

use std::sync::Arc;
use std::time::{Duration, Instant};

use protocol::cell::{CellGeometry, CellPose};
use protocol::{self, AgentEvent, AgentState, RunStatus};
use zenoh::sample::SampleKind;
use zenoh::Session;

use agent_runtime::sub::{Decoded, Drops};

use super::hub::{Hub, ViewMsg};

fn hand_of(key: &str, what: &str) -> String {
    crate::gate::hand_of_key(key, what)
        .unwrap_or(key)
        .to_string()
}

/// Why a message on `key` is not believed: its key's hand (or run) is no name, or its body
/// names another than its key, or a name inside breaks the name rule.
fn check(key: &str, m: &ViewMsg) -> Result<(), String> {
    let same = |what: &str, body: &str, of_key: Option<&str>| -> Result<(), String> {
        let of_key = of_key.ok_or_else(|| format!("its key names no {what}"))?;
        tasks::name::check(what, of_key).map_err(|e| e.to_string())?;
        if body != of_key {
            return Err(format!(
                "its body names {what} {:?}, its key {what} `{of_key}`",
                body.chars().take(80).collect::<String>()
            ));
        }
        Ok(())
    };
    match m {
        ViewMsg::State(s) => same("hand", &s.hand, crate::gate::hand_of_key(key, "state")),
        ViewMsg::Event(e) => same("hand", &e.hand, crate::gate::hand_of_key(key, "event")),
        ViewMsg::Status(s) => {
            same("run", &s.run, protocol::run_of_key(key, "status"))?;
            s.check_names().map_err(|e| e.to_string())
        }
        ViewMsg::Geometry(g) => {
            same("run", &g.run, protocol::run_of_key(key, "geometry"))?;
            g.check().map_err(|e| e.to_string())
        }
        ViewMsg::Cell(p) => {
            same("run", &p.run, protocol::run_of_key(key, "cell"))?;
            p.check().map_err(|e| e.to_string())
        }
        ViewMsg::Alive { hand } | ViewMsg::Lost { hand } => {
            tasks::name::check("hand", hand).map_err(|e| e.to_string())
        }
        _ => Ok(()),
    }
}

/// Subscribes on `session` and feeds the hub until the session closes. What does not decode
/// is shown on the page as malformed (and counted and logged by the subscriber's drops); what
/// decodes but is not believed (`check`) is refused and counted on the page.
pub async fn zenoh(session: Session, hub: Arc<Hub>) -> Result<(), zenoh::Error> {
    let t0 = Instant::now();
    // A payload that does not decode becomes a `Malformed` note on the page.
    let shown = |what: &'static str| {
        let hub = hub.clone();
        Drops::with_sink(
            what,
            Box::new(move |key, why| {
                let msg = ViewMsg::Malformed {
                    key: key.to_string(),
                    error: why.to_string(),
                };
                hub.publish(msg, t0.elapsed());
            }),
        )
    };
    let states = Decoded::<AgentState>::declare(
        &session,
        protocol::ALL_HAND_STATES,
        shown("an agent state"),
    )
    .await?;
    let events = Decoded::<AgentEvent>::declare(
        &session,
        protocol::ALL_HAND_EVENTS,
        shown("an agent event"),
    )
    .await?;
    let status =
        Decoded::<RunStatus>::declare(&session, protocol::ALL_RUN_STATUS, shown("a run status"))
            .await?;
    let geometry = Decoded::<CellGeometry>::declare(
        &session,
        protocol::ALL_RUN_GEOMETRY,
        shown("a cell geometry"),
    )
    .await?;
    let cell = Decoded::<CellPose>::declare(&session, protocol::ALL_RUN_CELL, shown("a cell pose"))
        .await?;
    let alive = session
        .liveliness()
        .declare_subscriber(protocol::ALL_HANDS_ALIVE)
        .history(true)
        .await?;
    loop {
        let (key, msg) = tokio::select! {
            m = states.recv() => {
                let Some((k, st)) = m else { break };
                (k, ViewMsg::State(Box::new(st)))
            }
            m = events.recv() => {
                let Some((k, e)) = m else { break };
                (k, ViewMsg::Event(e))
            }
            m = status.recv() => {
                let Some((k, st)) = m else { break };
                (k, ViewMsg::Status(st))
            }
            m = geometry.recv() => {
                let Some((k, g)) = m else { break };
                (k, ViewMsg::Geometry(Box::new(g)))
            }
            m = cell.recv() => {
                let Some((k, p)) = m else { break };
                (k, ViewMsg::Cell(Box::new(p)))
            }
            s = alive.recv_async() => {
                let Ok(s) = s else { break };
                let key = s.key_expr().to_string();
                let hand = hand_of(&key, "alive");
                match s.kind() {
                    SampleKind::Put => (key, ViewMsg::Alive { hand }),
                    SampleKind::Delete => (key, ViewMsg::Lost { hand }),
                }
            }
        };
        match check(&key, &msg) {
            Ok(()) => {
                hub.publish(msg, t0.elapsed());
            }
            Err(why) => hub.refuse(&key, why, t0.elapsed()),
        }
    }
    Ok(())
}

/// How a record line becomes a view message (None: the view has nothing to show for it).
pub fn from_record_line(what: &str, data: &serde_json::Value) -> Option<ViewMsg> {
    let v = data.clone();
    match what {
        "status" => serde_json::from_value(v).ok().map(ViewMsg::Status),
        "state" | "agent_state" => serde_json::from_value(v)
            .ok()
            .map(|s| ViewMsg::State(Box::new(s))),
        "event" | "event_recovered" => serde_json::from_value(v).ok().map(ViewMsg::Event),
        "cell_geometry" => serde_json::from_value::<CellGeometry>(v)
            .ok()
            .filter(|g| g.check().is_ok())
            .map(|g| ViewMsg::Geometry(Box::new(g))),
        "cell" => serde_json::from_value::<CellPose>(v)
            .ok()
            .filter(|p| p.check().is_ok())
            .map(|p| ViewMsg::Cell(Box::new(p))),
        "agent_lost" => data.as_str().map(|k| ViewMsg::Lost {
            hand: hand_of(k, "alive"),
        }),
        _ => None,
    }
}

/// Plays `events.jsonl` text into the hub at `speed` times the recorded pace. Lines that do not
/// parse are shown as malformed (file:line) and skipped.
pub async fn replay(text: String, run: String, hub: Arc<Hub>, speed: f64) {
    let t0 = Instant::now();
    let mut last_t = 0.0;
    for (i, line) in text.lines().enumerate() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            hub.publish(
                ViewMsg::Malformed {
                    key: format!("events.jsonl:{}", i + 1),
                    error: "not JSON (skipped)".into(),
                },
                t0.elapsed(),
            );
            continue;
        };
        let t = v["t_wall_s"].as_f64().unwrap_or(last_t).max(last_t);
        let due = Duration::try_from_secs_f64(t / speed).unwrap_or(Duration::ZERO);
        if let Some(wait) = due.checked_sub(t0.elapsed()) {
            tokio::time::sleep(wait).await;
        }
        last_t = t;
        if let Some(m) = from_record_line(v["what"].as_str().unwrap_or(""), &v["data"]) {
            // Replayed at the record's own pace: the throttle runs on record time.
            hub.publish(m, Duration::try_from_secs_f64(t).unwrap_or_default());
        }
    }
    hub.publish(ViewMsg::ReplayEnded { run }, t0.elapsed());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_body_that_names_another_hand_or_run_than_its_key_is_refused() {
        let mut st = crate::view::hub::tests::blank("left");
        let key = "cartesian/v1/hand/left/state";
        assert!(check(key, &ViewMsg::State(Box::new(st.clone()))).is_ok());
        st.hand = "x\"><img src=x onerror=alert(1)>".into();
        let e = check(key, &ViewMsg::State(Box::new(st.clone()))).unwrap_err();
        assert!(e.contains("its body names hand"), "{e}");
        st.hand = "right".into();
        assert!(check(key, &ViewMsg::State(Box::new(st.clone()))).is_err());
        // A key that is no hand name.
        assert!(check("cartesian/v1/hand/*/state", &ViewMsg::State(Box::new(st))).is_err());
        assert!(check(
            "cartesian/v1/hand/<b>/alive",
            &ViewMsg::Alive { hand: "<b>".into() }
        )
        .is_err());
    }
}
