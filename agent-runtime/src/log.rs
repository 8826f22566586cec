//! The agent's bounded event log: the last [`CAPACITY`] events, by `seq`, for `…/events?since=N`
//! queries (the orchestrator fills gaps in what it received, e.g. after a partition). Pure, and
//! generic over the body's event message (a hand's or an arm's).

use std::collections::VecDeque;

/// Events kept. A bimanual transfer makes about a hundred per hand.
pub const CAPACITY: usize = 4096;

#[derive(Debug)]
pub struct Log<E> {
    events: VecDeque<(u64, E)>,
    last: u64,
}

impl<E> Default for Log<E> {
    fn default() -> Self {
        Log {
            events: VecDeque::new(),
            last: 0,
        }
    }
}

/// What a `since=N` query gets.
#[derive(Debug, Clone, PartialEq)]
pub struct Since<E> {
    /// The oldest `seq` still kept (events before it were dropped).
    pub oldest: u64,
    /// The last `seq` published.
    pub last: u64,
    pub events: Vec<E>,
}

impl<E: Clone> Log<E> {
    pub fn push(&mut self, seq: u64, ev: E) {
        self.last = seq;
        self.events.push_back((seq, ev));
        while self.events.len() > CAPACITY {
            self.events.pop_front();
        }
    }

    pub fn last(&self) -> u64 {
        self.last
    }

    /// The kept events with `seq > since`.
    pub fn since(&self, since: u64) -> Since<E> {
        Since {
            oldest: self
                .events
                .front()
                .map_or(self.last.saturating_add(1), |(s, _)| *s),
            last: self.last,
            events: self
                .events
                .iter()
                .filter(|(s, _)| *s > since)
                .map(|(_, e)| e.clone())
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_last_events_and_says_what_was_dropped() {
        let mut l = Log::default();
        assert_eq!(l.since(0).oldest, 1);
        for s in 1..=(CAPACITY as u64 + 10) {
            l.push(s, s);
        }
        let all = l.since(0);
        assert_eq!(all.oldest, 11);
        assert_eq!(all.events.len(), CAPACITY);
        let tail = l.since(CAPACITY as u64 + 7);
        assert_eq!(
            tail.events,
            [
                CAPACITY as u64 + 8,
                CAPACITY as u64 + 9,
                CAPACITY as u64 + 10
            ]
        );
        assert_eq!(tail.last, CAPACITY as u64 + 10);
    }
}
