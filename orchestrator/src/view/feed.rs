//! What fills the hub: zenoh (every hand's state, events and liveliness, every run's status
//! snapshots), or a run record played back at a chosen speed.

use std::sync::Arc;
use std::time::{Duration, Instant};

use tasks::protocol::{self, AgentEvent, AgentState, RunStatus};
use zenoh::sample::SampleKind;
use zenoh::Session;

use super::hub::{Hub, ViewMsg};

fn hand_of(key: &str, what: &str) -> String {
    key.trim_start_matches(&format!("{}/hand/", protocol::ROOT))
        .trim_end_matches(what)
        .trim_end_matches('/')
        .to_string()
}

/// Subscribes on `session` and feeds the hub until the session closes.
pub async fn zenoh(session: Session, hub: Arc<Hub>) -> Result<(), zenoh::Error> {
    let t0 = Instant::now();
    let states = session
        .declare_subscriber(format!("{}/hand/*/state", protocol::ROOT))
        .await?;
    let events = session
        .declare_subscriber(format!("{}/hand/*/event", protocol::ROOT))
        .await?;
    let status = session.declare_subscriber(protocol::ALL_RUN_STATUS).await?;
    let alive = session
        .liveliness()
        .declare_subscriber(protocol::ALL_HANDS_ALIVE)
        .history(true)
        .await?;
    let malformed = |key: &str, e: &dyn std::fmt::Display| ViewMsg::Malformed {
        key: key.to_string(),
        error: e.to_string(),
    };
    loop {
        let msg = tokio::select! {
            s = states.recv_async() => {
                let Ok(s) = s else { break };
                match protocol::decode::<AgentState>(&s.payload().to_bytes()) {
                    Ok(st) => ViewMsg::State(Box::new(st)),
                    Err(e) => malformed(s.key_expr().as_str(), &e),
                }
            }
            s = events.recv_async() => {
                let Ok(s) = s else { break };
                match protocol::decode::<AgentEvent>(&s.payload().to_bytes()) {
                    Ok(ev) => ViewMsg::Event(ev),
                    Err(e) => malformed(s.key_expr().as_str(), &e),
                }
            }
            s = status.recv_async() => {
                let Ok(s) = s else { break };
                match protocol::decode::<RunStatus>(&s.payload().to_bytes()) {
                    Ok(st) => ViewMsg::Status(st),
                    Err(e) => malformed(s.key_expr().as_str(), &e),
                }
            }
            s = alive.recv_async() => {
                let Ok(s) = s else { break };
                let hand = hand_of(s.key_expr().as_str(), "alive");
                match s.kind() {
                    SampleKind::Put => ViewMsg::Alive { hand },
                    SampleKind::Delete => ViewMsg::Lost { hand },
                }
            }
        };
        hub.publish(msg, t0.elapsed());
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
