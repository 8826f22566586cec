//! Which agent events a run believes. The transport says who sent an event (the hand in its
//! key expression, which the deployment's access control lets only that hand's agent publish);
//! the body only says what. An event is believed only if
//! - its key names a hand (the name rule) and its body names the same hand;
//! - if its command id is one of this run's (`<run>/…`), this run sent that id, to that hand.
//!
//! Ids carry a random nonce that first leaves the orchestrator inside the token-protected
//! command ([`crate::exec`]), so a forger cannot name a node's command before its agent has
//! published an event of it, and even then only on that agent's own key. What fails a check is
//! recorded as `refused_event` with its reason, counted, and changes nothing.

use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use protocol::AgentEvent;
use tokio::sync::mpsc;

use crate::record::Record;

/// Each command a run sent, by id: the hand it went to, and where its events go (none for the
/// stop/pause/resume fan-out, whose events go only to the record).
pub type Routes = Arc<Mutex<HashMap<String, (String, Option<mpsc::UnboundedSender<AgentEvent>>)>>>;

pub use protocol::hand_of_key;

/// Why an event is not believed (the record's `refused_event` line says it).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Unbelieved {
    #[error("its key: {0}")]
    Key(tasks::name::NameError),
    #[error("its body names hand `{body}` but it was published on hand `{key}`'s key")]
    OtherHand { body: String, key: String },
    #[error("no command of this run has the id `{0}` (forged or guessed)")]
    UnknownId(String),
    #[error("command `{id}` went to hand `{to}`, not to `{key}`")]
    SentElsewhere { id: String, to: String, key: String },
}

/// Why an event on `key_hand`'s key is not believed (pure). `sent_to` says which hand this
/// run sent a command id to, if it sent it.
pub fn judge(
    run: &str,
    key_hand: &str,
    ev: &AgentEvent,
    sent_to: impl Fn(&str) -> Option<String>,
) -> Result<(), Unbelieved> {
    tasks::name::check("hand", key_hand).map_err(Unbelieved::Key)?;
    if ev.hand != key_hand {
        return Err(Unbelieved::OtherHand {
            body: shown(&ev.hand),
            key: key_hand.to_string(),
        });
    }
    let Some(id) = ev.id.as_deref() else {
        return Ok(());
    };
    if !id.starts_with(&format!("{run}/")) {
        return Ok(());
    }
    match sent_to(id) {
        None => Err(Unbelieved::UnknownId(shown(id))),
        Some(h) if h != key_hand => Err(Unbelieved::SentElsewhere {
            id: shown(id),
            to: h,
            key: key_hand.to_string(),
        }),
        Some(_) => Ok(()),
    }
}

/// Network text in a message: cut, and quoted where it is no name.
fn shown(s: &str) -> String {
    let cut: String = s.chars().take(80).collect();
    if tasks::name::is_name(&cut) {
        cut
    } else {
        format!("{cut:?}")
    }
}

/// The run's gate: [`judge`] over its routes, refusals into the record.
pub struct Gate {
    pub run: String,
    pub routes: Routes,
    pub record: Arc<Record>,
    refused: AtomicUsize,
}

impl Gate {
    pub fn new(run: &str, routes: Routes, record: Arc<Record>) -> Gate {
        Gate {
            run: run.to_string(),
            routes,
            record,
            refused: AtomicUsize::new(0),
        }
    }

    /// Whether to believe `ev`, published on `key_hand`'s key (a refusal is recorded).
    pub fn admit(&self, key_hand: &str, ev: &AgentEvent) -> bool {
        let routes = |id: &str| {
            self.routes
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .get(id)
                .map(|(h, _)| h.clone())
        };
        match judge(&self.run, key_hand, ev, routes) {
            Ok(()) => true,
            Err(why) => {
                self.refuse(key_hand, ev, &why.to_string());
                false
            }
        }
    }

    /// Records a refused event (its reason, what it claimed) and counts it.
    pub fn refuse(&self, key_hand: &str, ev: &AgentEvent, why: &str) {
        self.refused.fetch_add(1, Ordering::Relaxed);
        tracing::warn!("refused an event on hand `{key_hand}`'s key: {why}");
        self.record.log(
            "refused_event",
            &serde_json::json!({
                "key_hand": key_hand,
                "hand": ev.hand,
                "id": ev.id,
                "seq": ev.seq,
                "kind": serde_json::to_value(&ev.event).ok().and_then(|v| v.get("kind").cloned()),
                "why": why,
            }),
        );
    }

    /// Hands a believed event to the node waiting for it, if any.
    pub fn route(&self, ev: &AgentEvent) {
        let tx = ev.id.as_ref().and_then(|id| {
            self.routes
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .get(id)
                .and_then(|(_, tx)| tx.clone())
        });
        if let Some(tx) = tx {
            let _ = tx.send(ev.clone());
        }
    }

    /// Events refused so far.
    pub fn refused(&self) -> usize {
        self.refused.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{Event, VERSION};

    fn ev(hand: &str, id: Option<&str>) -> AgentEvent {
        AgentEvent {
            version: VERSION,
            hand: hand.into(),
            t_s: 0.0,
            seq: 1,
            id: id.map(str::to_string),
            event: Event::Finished {
                success: Some(true),
                reasons: vec![],
                hand_s: 1.0,
                readings: vec![],
            },
            clock_s: None,
        }
    }

    #[test]
    fn an_event_is_believed_only_from_the_hand_that_was_commanded() {
        let sent = |id: &str| (id == "r1/grasp/1/abcd").then(|| "right".to_string());
        let id = Some("r1/grasp/1/abcd");
        assert!(judge("r1", "right", &ev("right", id), sent).is_ok());
        // The other hand's key, with the body saying right.
        let e = judge("r1", "left", &ev("right", id), sent)
            .unwrap_err()
            .to_string();
        assert!(e.contains("published on hand `left`'s key"), "{e}");
        // The other hand's key and body.
        let e = judge("r1", "left", &ev("left", id), sent)
            .unwrap_err()
            .to_string();
        assert!(e.contains("went to hand `right`"), "{e}");
        // The right key, a guessed id (no nonce, or a wrong one).
        for guess in ["r1/grasp/1", "r1/grasp/1/0000"] {
            let e = judge("r1", "right", &ev("right", Some(guess)), sent)
                .unwrap_err()
                .to_string();
            assert!(e.contains("forged or guessed"), "{e}");
        }
        // A key that is no hand name, and markup in the body.
        assert!(judge("r1", "*", &ev("*", None), sent).is_err());
        let e = judge("r1", "left", &ev("<img src=x>", None), sent)
            .unwrap_err()
            .to_string();
        assert!(e.contains("`\"<img src=x>\"`"), "{e}");
        // Events of no command or of another run's command are believed (for the record).
        assert!(judge("r1", "left", &ev("left", None), sent).is_ok());
        assert!(judge("r1", "left", &ev("left", Some("r0/x/1/ff")), sent).is_ok());
        assert_eq!(
            hand_of_key("cartesian/v1/hand/left/event", "event"),
            Some("left")
        );
        assert_eq!(hand_of_key("cartesian/v1/hand/a/b/event", "event"), None);
        assert_eq!(
            hand_of_key("cartesian/v1/orchestrator/x/event", "event"),
            None
        );
    }
}
