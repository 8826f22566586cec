//! Keeping the run record complete: every agent event is checked in to [`Seqs`] (duplicates
//! dropped), placed on this computer's clock by [`Clocks`], and what is missing is fetched from
//! the agent's bounded log (`…/hand/<h>/events?since=N`), during the run and at its end. Gaps
//! that cannot be filled are returned for the summary. Every event, live or fetched, passes the
//! run's [`Gate`] first.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use protocol::{self, AgentEvent, EventLog};
use zenoh::Session;

use crate::clocks::Clocks;
use crate::gate::Gate;
use crate::record::Record;
use crate::seqs::{Gap, Seqs};

/// What the run knows about its agents' events and clocks.
#[derive(Debug, Default)]
pub struct Books {
    pub seqs: Seqs,
    pub clocks: Clocks,
    /// Events fetched from agents' logs (not received live).
    pub recovered: usize,
    /// Per hand: why its log could not be read, if it could not.
    pub unreachable: std::collections::BTreeMap<String, String>,
    /// Per hand: the oldest seq its log still had when last read.
    pub oldest: std::collections::BTreeMap<String, u64>,
}

pub type Shared = Arc<Mutex<Books>>;

pub fn lock(b: &Shared) -> std::sync::MutexGuard<'_, Books> {
    b.lock().unwrap_or_else(|e| e.into_inner())
}

/// Checks an event in; logs it (as `what`) if the record did not have it. True if new.
pub fn check_in(books: &Shared, record: &Record, ev: &AgentEvent, what: &str) -> bool {
    let at = {
        let mut b = lock(books);
        if !b.seqs.observe(&ev.hand, ev.seq) {
            return false;
        }
        ev.clock_s.and_then(|c| b.clocks.to_local(&ev.hand, c))
    };
    record.log_at(what, ev, at);
    true
}

/// Why an agent's event log could not be read.
#[derive(Debug, thiserror::Error)]
pub enum FetchError {
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("its event log did not answer")]
    NoReply,
    #[error("error reply: {0}")]
    ErrorReply(String),
    #[error(transparent)]
    Decode(#[from] protocol::WireError),
}

/// Reads an agent's event log (`key`, a hand's or an arm's `…/events`) after `since`.
pub async fn fetch_log<T: serde::de::DeserializeOwned>(
    session: &Session,
    key: &str,
    since: u64,
) -> Result<T, FetchError> {
    let replies = session
        .get(format!("{key}?since={since}"))
        .timeout(Duration::from_millis(800))
        .await
        .map_err(|e| FetchError::Zenoh(e.to_string()))?;
    let r = replies
        .recv_async()
        .await
        .map_err(|_| FetchError::NoReply)?;
    match r.result() {
        Ok(s) => Ok(protocol::decode::<T>(&s.payload().to_bytes())?),
        Err(e) => Err(FetchError::ErrorReply(
            String::from_utf8_lossy(&e.payload().to_bytes()).to_string(),
        )),
    }
}

/// Reads one hand agent's log after `since`.
pub async fn fetch(session: &Session, hand: &str, since: u64) -> Result<EventLog, FetchError> {
    fetch_log(session, &protocol::hand_events(hand), since).await
}

/// Fetches what `hand` is missing; each new event the run's [`Gate`] believes is logged as
/// `event_recovered` and, with `route`, handed to its node. Returns whether the log could be
/// read.
pub async fn fill_hand(
    session: &Session,
    books: &Shared,
    gate: &Gate,
    hand: &str,
    route: bool,
) -> bool {
    let record = &gate.record;
    let since = lock(books).seqs.contiguous(hand);
    match fetch(session, hand, since).await {
        Ok(log) => {
            {
                let mut b = lock(books);
                b.seqs.log_says(hand, log.last);
                b.unreachable.remove(hand);
                b.oldest.insert(hand.to_string(), log.oldest);
            }
            for ev in &log.events {
                // The log is the hand's own: every event in it must say so.
                if !gate.admit(hand, ev) {
                    continue;
                }
                if check_in(books, record, ev, "event_recovered") {
                    lock(books).recovered += 1;
                    if route {
                        gate.route(ev);
                    }
                }
            }
            true
        }
        Err(e) => {
            lock(books)
                .unreachable
                .insert(hand.to_string(), e.to_string());
            false
        }
    }
}

/// During the run: every 250 ms, fills the hands that have gaps.
pub async fn fill_loop(session: Session, books: Shared, gate: Arc<Gate>) {
    loop {
        tokio::time::sleep(Duration::from_millis(250)).await;
        let gappy: Vec<String> = {
            let b = lock(&books);
            b.seqs
                .hands()
                .into_iter()
                .filter(|h| !b.seqs.missing(h).is_empty())
                .collect()
        };
        for h in gappy {
            fill_hand(&session, &books, &gate, &h, true).await;
        }
    }
}

/// At the run's end: reads every hand's log tail until each answered or `patience` ran out
/// (an agent behind a partition may come back), then returns the gaps left.
pub async fn finish(
    session: &Session,
    books: &Shared,
    gate: &Gate,
    hands: &[String],
    patience: Duration,
) -> Vec<Gap> {
    let t0 = Instant::now();
    let mut todo: Vec<String> = hands.to_vec();
    loop {
        let mut left = vec![];
        for h in todo {
            let ok = fill_hand(session, books, gate, &h, false).await;
            if !ok || !lock(books).seqs.missing(&h).is_empty() {
                left.push(h);
            }
        }
        todo = left;
        if todo.is_empty() || t0.elapsed() >= patience {
            break;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let b = lock(books);
    let mut gaps = b
        .seqs
        .gaps(|h| match (b.unreachable.get(h), b.oldest.get(h)) {
            (Some(e), _) => format!("the agent's event log could not be read: {e}"),
            (None, Some(o)) => {
                format!("dropped from the agent's bounded log (it keeps from seq {o})")
            }
            (None, None) => "never fetched".into(),
        });
    // A hand whose log never answered may have published events nobody saw.
    for h in &todo {
        let Some(e) = b.unreachable.get(h) else {
            continue;
        };
        if !gaps.iter().any(|g| &g.hand == h) {
            let after = b.seqs.contiguous(h);
            gaps.push(Gap {
                hand: h.clone(),
                from_seq: after.saturating_add(1),
                to_seq: u64::MAX,
                why: format!(
                    "unknown: the agent's event log could not be read after seq {after}: {e}"
                ),
            });
        }
    }
    gaps
}
