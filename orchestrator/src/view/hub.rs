//! The live view's data: what the page is told ([`ViewMsg`], one closed enum), the latest of
//! everything for a page that connects late ([`Hub::snapshot`]), and the throttle that keeps a
//! browser at about 20 state updates a second per hand while no change of activity, object held
//! or fault is ever dropped. Pure except for the broadcast channel the server reads.

use std::collections::{BTreeMap, VecDeque};
use std::sync::Mutex;
use std::time::Duration;

use serde::Serialize;
use tasks::protocol::{AgentEvent, AgentState, RunStatus};
use tokio::sync::broadcast;

/// What the page is sent (one JSON object per Server-Sent Event).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ViewMsg {
    Status(RunStatus),
    State(Box<AgentState>),
    Event(AgentEvent),
    /// A hand's liveliness token appeared.
    Alive {
        hand: String,
    },
    /// A hand's liveliness token went away (process gone, or cut off).
    Lost {
        hand: String,
    },
    /// A message that did not parse: shown, and dropped.
    Malformed {
        key: String,
        error: String,
    },
    /// A message that parsed but was not believed (its body names another hand or run than
    /// its key, a name breaks the name rule, a status of another run): shown, counted, dropped.
    Refused {
        key: String,
        why: String,
        /// Refused so far by this view.
        count: u64,
    },
    /// What an operator did from a page (or was refused).
    Control {
        action: String,
        ok: bool,
        detail: String,
    },
    /// A replay reached the end of its record.
    ReplayEnded {
        run: String,
    },
}

/// Events kept for a page that connects late.
const EVENTS_KEPT: usize = 200;
/// At most one state per hand this often, unless something that matters changed.
pub const STATE_PERIOD: Duration = Duration::from_millis(50);

#[derive(Default)]
struct Latest {
    status: Option<RunStatus>,
    states: BTreeMap<String, AgentState>,
    /// When each hand's last state was forwarded, and what mattered in it.
    sent: BTreeMap<String, (Duration, String)>,
    alive: BTreeMap<String, bool>,
    events: VecDeque<ViewMsg>,
    notes: VecDeque<ViewMsg>,
    /// The run this view shows: the one it was started for, or the first it heard of.
    run: Option<String>,
    refused: u64,
}

/// What a state carries that must never be throttled away.
fn key_of(s: &AgentState) -> String {
    format!(
        "{}|{:?}|{:?}|{:?}|{:?}|{:?}",
        s.activity, s.holding, s.fault, s.reason, s.contact, s.disabled
    )
}

/// The hub between the feeds (zenoh, a replay) and the pages.
pub struct Hub {
    latest: Mutex<Latest>,
    tx: broadcast::Sender<ViewMsg>,
}

impl Default for Hub {
    fn default() -> Self {
        Hub {
            latest: Mutex::default(),
            tx: broadcast::channel(1024).0,
        }
    }
}

impl Hub {
    /// A hub that shows only run `run`.
    pub fn for_run(run: &str) -> Hub {
        let h = Hub::default();
        h.latest.lock().unwrap_or_else(|e| e.into_inner()).run = Some(run.to_string());
        h
    }

    /// Counts a refused message and tells the pages why.
    pub fn refuse(&self, key: &str, why: String, now: Duration) {
        let count = {
            let mut l = self.latest.lock().unwrap_or_else(|e| e.into_inner());
            l.refused += 1;
            l.refused
        };
        let key: String = key.chars().take(120).collect();
        self.publish(ViewMsg::Refused { key, why, count }, now);
    }

    /// Messages refused so far.
    pub fn refused(&self) -> u64 {
        self.latest
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .refused
    }

    /// Takes a message in at `now` (any monotonic clock); returns whether it went to the pages.
    pub fn publish(&self, msg: ViewMsg, now: Duration) -> bool {
        let mut l = self.latest.lock().unwrap_or_else(|e| e.into_inner());
        match &msg {
            ViewMsg::Status(s) => {
                // A view stays on its run (the one it was started for, or the first it heard
                // of); an older snapshot of it is ignored.
                match &l.run {
                    Some(r) if *r != s.run => return false,
                    Some(_) => {}
                    None => l.run = Some(s.run.clone()),
                }
                if let Some(old) = &l.status {
                    if s.seq < old.seq {
                        return false;
                    }
                }
                l.status = Some(s.clone());
            }
            ViewMsg::State(s) => {
                let k = key_of(s);
                let due = match l.sent.get(&s.hand) {
                    None => true,
                    Some((t, old)) => *old != k || now.saturating_sub(*t) >= STATE_PERIOD,
                };
                l.states.insert(s.hand.clone(), (**s).clone());
                l.alive.insert(s.hand.clone(), true);
                if !due {
                    return false;
                }
                l.sent.insert(s.hand.clone(), (now, k));
            }
            ViewMsg::Event(_) => {
                l.events.push_back(msg.clone());
                if l.events.len() > EVENTS_KEPT {
                    l.events.pop_front();
                }
            }
            ViewMsg::Alive { hand } => {
                l.alive.insert(hand.clone(), true);
            }
            ViewMsg::Lost { hand } => {
                l.alive.insert(hand.clone(), false);
            }
            ViewMsg::Malformed { .. }
            | ViewMsg::Refused { .. }
            | ViewMsg::Control { .. }
            | ViewMsg::ReplayEnded { .. } => {
                l.notes.push_back(msg.clone());
                if l.notes.len() > 50 {
                    l.notes.pop_front();
                }
            }
        }
        drop(l);
        let _ = self.tx.send(msg);
        true
    }

    /// Everything a page needs to draw the present: the run, each hand's last state and
    /// liveness, recent events and notes.
    pub fn snapshot(&self) -> Vec<ViewMsg> {
        let l = self.latest.lock().unwrap_or_else(|e| e.into_inner());
        let mut out: Vec<ViewMsg> = l.status.iter().cloned().map(ViewMsg::Status).collect();
        out.extend(
            l.states
                .values()
                .cloned()
                .map(|s| ViewMsg::State(Box::new(s))),
        );
        for (hand, alive) in &l.alive {
            if !alive {
                out.push(ViewMsg::Lost { hand: hand.clone() });
            }
        }
        out.extend(l.events.iter().cloned());
        out.extend(l.notes.iter().cloned());
        out
    }

    /// The run the view shows, if any yet.
    pub fn run(&self) -> Option<String> {
        let l = self.latest.lock().unwrap_or_else(|e| e.into_inner());
        l.run.clone()
    }

    pub fn subscribe(&self) -> broadcast::Receiver<ViewMsg> {
        self.tx.subscribe()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn state(hand: &str, t: f64) -> AgentState {
        let mut s = blank(hand);
        s.t_s = t;
        s
    }

    pub(crate) fn blank(hand: &str) -> AgentState {
        let (z, e, c) = ([0.0f64; 7], [0u16; 7], [false; 7]);
        serde_json::from_value(serde_json::json!({
            "version": 1, "hand": hand, "t_s": 0.0, "homed": true,
            "q_mm": z, "speed_mm_s": z, "effort": e, "contact": c,
            "activity": "idle"
        }))
        .unwrap()
    }

    #[test]
    fn states_are_throttled_but_a_change_of_activity_always_goes_out() {
        let hub = Hub::default();
        let ms = Duration::from_millis;
        assert!(hub.publish(ViewMsg::State(Box::new(state("left", 0.0))), ms(0)));
        assert!(!hub.publish(ViewMsg::State(Box::new(state("left", 0.02))), ms(10)));
        let mut e = state("left", 0.04);
        e.activity = tasks::protocol::Activity::Estop;
        assert!(
            hub.publish(ViewMsg::State(Box::new(e)), ms(20)),
            "a latch is never throttled"
        );
        assert!(!hub.publish(ViewMsg::State(Box::new(state_like_estop("left"))), ms(30)));
        assert!(hub.publish(ViewMsg::State(Box::new(state_like_estop("left"))), ms(80)));
        // The snapshot has the newest state even when it was not forwarded.
        assert!(hub.publish(
            ViewMsg::Lost {
                hand: "left".into()
            },
            ms(90)
        ));
        let snap = hub.snapshot();
        assert!(
            matches!(&snap[0], ViewMsg::State(s) if s.activity == tasks::protocol::Activity::Estop)
        );
        assert!(matches!(&snap[1], ViewMsg::Lost { hand } if hand == "left"));
    }

    #[test]
    fn a_view_stays_on_its_run_and_counts_what_it_refuses() {
        let status = |run: &str, seq: u64| {
            let mut s: RunStatus = serde_json::from_value(serde_json::json!({
                "version": 1, "run": run, "protocol": "p", "embodiment": "e", "t_s": 0.0,
                "time_scale": 1.0, "stage": "running", "hands": [], "nodes": [], "arms": [],
                "seq": seq
            }))
            .unwrap();
            s.seq = seq;
            s
        };
        let ms = Duration::from_millis;
        // Pinned to its run: another run's status is not shown.
        let hub = Hub::for_run("r1");
        assert!(!hub.publish(ViewMsg::Status(status("r2", 1)), ms(0)));
        assert!(hub.publish(ViewMsg::Status(status("r1", 1)), ms(1)));
        assert_eq!(hub.run().as_deref(), Some("r1"));
        // Unpinned: the first run it hears of, and only that one.
        let hub = Hub::default();
        assert!(hub.publish(ViewMsg::Status(status("r2", 5)), ms(0)));
        assert!(!hub.publish(ViewMsg::Status(status("r3", 9)), ms(1)));
        assert!(
            !hub.publish(ViewMsg::Status(status("r2", 4)), ms(2)),
            "older"
        );
        assert_eq!(hub.run().as_deref(), Some("r2"));
        hub.refuse("k", "why".into(), ms(3));
        hub.refuse("k", "why".into(), ms(4));
        assert_eq!(hub.refused(), 2);
        assert!(hub
            .snapshot()
            .iter()
            .any(|m| matches!(m, ViewMsg::Refused { count: 2, .. })));
    }

    fn state_like_estop(hand: &str) -> AgentState {
        let mut s = state(hand, 0.1);
        s.activity = tasks::protocol::Activity::Estop;
        s
    }
}
