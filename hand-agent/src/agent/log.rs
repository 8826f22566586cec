//! The agent's bounded event log: the last [`CAPACITY`] events, by `seq`, for `…/events?since=N`
//! queries (the orchestrator fills gaps in what it received, e.g. after a partition). Pure.

use std::collections::VecDeque;

use tasks::protocol::{AgentEvent, EventLog, VERSION};

/// Events kept. A bimanual transfer makes about a hundred per hand.
pub const CAPACITY: usize = 4096;

#[derive(Debug, Default)]
pub struct Log {
    events: VecDeque<AgentEvent>,
    last: u64,
}

impl Log {
    pub fn push(&mut self, ev: AgentEvent) {
        self.last = ev.seq;
        self.events.push_back(ev);
        while self.events.len() > CAPACITY {
            self.events.pop_front();
        }
    }

    pub fn last(&self) -> u64 {
        self.last
    }

    /// The kept events with `seq > since`.
    pub fn since(&self, hand: &str, since: u64) -> EventLog {
        EventLog {
            version: VERSION,
            hand: hand.into(),
            oldest: self
                .events
                .front()
                .map_or(self.last.saturating_add(1), |e| e.seq),
            last: self.last,
            events: self
                .events
                .iter()
                .filter(|e| e.seq > since)
                .cloned()
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tasks::protocol::Event;

    fn ev(seq: u64) -> AgentEvent {
        AgentEvent {
            version: VERSION,
            hand: "left".into(),
            t_s: seq as f64,
            seq,
            id: None,
            event: Event::Paused,
            clock_s: None,
        }
    }

    #[test]
    fn keeps_the_last_events_and_says_what_was_dropped() {
        let mut l = Log::default();
        assert_eq!(l.since("left", 0).oldest, 1);
        for s in 1..=(CAPACITY as u64 + 10) {
            l.push(ev(s));
        }
        let all = l.since("left", 0);
        assert_eq!(all.oldest, 11);
        assert_eq!(all.events.len(), CAPACITY);
        let tail = l.since("left", CAPACITY as u64 + 7);
        assert_eq!(
            tail.events.iter().map(|e| e.seq).collect::<Vec<_>>(),
            [
                CAPACITY as u64 + 8,
                CAPACITY as u64 + 9,
                CAPACITY as u64 + 10
            ]
        );
        assert_eq!(tail.last, CAPACITY as u64 + 10);
    }
}
