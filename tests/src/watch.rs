//! Watching a cell from a test: a hand's decoded state stream, waiting on it, and an
//! orchestrator's stdout (its run id, the rest of its lines).

use std::time::{Duration, Instant};

use protocol::{self, AgentState};

use crate::Lines;

/// A hand's decoded state stream (unbounded: the test reads it at its own pace).
pub struct Sub {
    _sub: zenoh::pubsub::Subscriber<()>,
    pub rx: std::sync::mpsc::Receiver<AgentState>,
}

pub fn states(rt: &tokio::runtime::Runtime, s: &zenoh::Session, hand: &str) -> Sub {
    let (tx, rx) = std::sync::mpsc::channel();
    let sub = rt
        .block_on(async {
            s.declare_subscriber(protocol::hand_state(hand))
                .callback(move |s| {
                    if let Ok(st) = protocol::decode::<AgentState>(&s.payload().to_bytes()) {
                        let _ = tx.send(st);
                    }
                })
                .await
        })
        .unwrap();
    Sub { _sub: sub, rx }
}

/// Reads states until `pred` holds (or `within` passes).
pub fn until(
    sub: &Sub,
    within: Duration,
    pred: impl Fn(&AgentState) -> bool,
) -> Option<AgentState> {
    let t0 = Instant::now();
    while t0.elapsed() < within {
        if let Ok(st) = sub.rx.recv_timeout(Duration::from_millis(100)) {
            if pred(&st) {
                return Some(st);
            }
        }
    }
    None
}

/// The latest state (drains what is queued, then waits for a fresh one).
pub fn latest(sub: &Sub) -> AgentState {
    while sub.rx.try_recv().is_ok() {}
    sub.rx
        .recv_timeout(Duration::from_secs(3))
        .expect("a state")
}

pub fn rest(lines: Lines) -> String {
    lines
        .map_while(Result::ok)
        .fold(String::new(), |a, l| a + &l + "\n")
}

pub fn run_id(lines: &mut Lines) -> String {
    loop {
        let l = lines.next().expect("orchestrator ended early").unwrap();
        if let Some(r) = l.strip_prefix("run `") {
            return r.split('`').next().unwrap().to_string();
        }
    }
}
