//! Which of each agent's events the run record has. Agents number their events (`seq`, one
//! more per event); the record should hold every event from the run's start (the `seq` the
//! agent reported at discovery) to the last one the agent says it published (its state's
//! `event_seq`). Missing ranges are fetched from the agent's log (`…/events?since=N`); what
//! cannot be fetched is named in the summary. Pure: the I/O is in `exec`.

use std::collections::{BTreeMap, BTreeSet};

use serde::Serialize;

#[derive(Debug, Default, Clone)]
struct Hand {
    /// Events up to this one predate the run.
    base: u64,
    seen: BTreeSet<u64>,
    /// The highest seq known to exist (seen or advertised).
    high: u64,
    /// The agent's log said it had published less than the record holds from it: it is another
    /// process (a restart numbers from the start again), and what the previous one published
    /// after this seq is lost with it.
    restarted_after: Option<u64>,
}

/// A range of events the record does not have.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Gap {
    pub hand: String,
    pub from_seq: u64,
    pub to_seq: u64,
    pub why: String,
}

#[derive(Debug, Default, Clone)]
pub struct Seqs {
    hands: BTreeMap<String, Hand>,
}

impl Seqs {
    /// The agent's last event before the run started.
    pub fn baseline(&mut self, hand: &str, last: u64) {
        let h = self.hands.entry(hand.to_string()).or_default();
        h.base = last;
        h.seen.retain(|s| *s > last);
        h.high = h.high.max(last);
    }

    /// An event arrived; true if the record does not have it yet (and it belongs to the run).
    pub fn observe(&mut self, hand: &str, seq: u64) -> bool {
        let h = self.hands.entry(hand.to_string()).or_default();
        if seq <= h.base {
            return false;
        }
        h.high = h.high.max(seq);
        h.seen.insert(seq)
    }

    /// The agent says it has published up to `seq`.
    pub fn advertise(&mut self, hand: &str, seq: u64) {
        let h = self.hands.entry(hand.to_string()).or_default();
        h.high = h.high.max(seq);
    }

    /// The agent's log says it has published up to `last`. Below an event the record holds from
    /// it, that is a new process (see [`Seqs::restarted_after`]): its numbering is not the
    /// run's, and nothing of it is advertised.
    pub fn log_says(&mut self, hand: &str, last: u64) {
        let h = self.hands.entry(hand.to_string()).or_default();
        match h.seen.last().copied() {
            Some(held) if last < held => {
                h.restarted_after.get_or_insert(held);
            }
            _ if h.restarted_after.is_none() => h.high = h.high.max(last),
            _ => {}
        }
    }

    /// If the agent restarted after the run began (its log numbered from the start again): the
    /// last seq of its previous process that the record holds. What that process published
    /// after it cannot be fetched: the record is not complete.
    pub fn restarted_after(&self, hand: &str) -> Option<u64> {
        self.hands.get(hand).and_then(|h| h.restarted_after)
    }

    /// Missing ranges (inclusive) of one hand.
    pub fn missing(&self, hand: &str) -> Vec<(u64, u64)> {
        let Some(h) = self.hands.get(hand) else {
            return vec![];
        };
        let mut out = vec![];
        // Seqs come off the wire: saturate rather than overflow at u64::MAX.
        let mut next = h.base.saturating_add(1);
        for &s in h
            .seen
            .iter()
            .chain(std::iter::once(&h.high.saturating_add(1)))
        {
            if s > next {
                out.push((next, s - 1));
            }
            next = next.max(s.saturating_add(1));
        }
        out
    }

    /// The last seq before the first gap (ask the agent's log for what follows).
    pub fn contiguous(&self, hand: &str) -> u64 {
        match self.missing(hand).first() {
            Some((from, _)) => from.saturating_sub(1),
            None => self.hands.get(hand).map_or(0, |h| h.high),
        }
    }

    pub fn hands(&self) -> Vec<String> {
        self.hands.keys().cloned().collect()
    }

    /// Events of the run in the record, per hand.
    pub fn count(&self, hand: &str) -> usize {
        self.hands.get(hand).map_or(0, |h| h.seen.len())
    }

    /// Every gap left, with the reason given for its hand; a restarted agent's lost tail too.
    pub fn gaps(&self, why: impl Fn(&str) -> String) -> Vec<Gap> {
        let mut gaps: Vec<Gap> = self
            .hands()
            .iter()
            .flat_map(|hand| {
                let w = why(hand);
                self.missing(hand).into_iter().map(move |(a, b)| Gap {
                    hand: hand.clone(),
                    from_seq: a,
                    to_seq: b,
                    why: w.clone(),
                })
            })
            .collect();
        for hand in self.hands() {
            if let Some(after) = self.restarted_after(&hand) {
                gaps.push(Gap {
                    hand,
                    from_seq: after.saturating_add(1),
                    to_seq: u64::MAX,
                    why: format!(
                        "unknown: the agent restarted; what its previous process published after \
                         seq {after} was lost with it"
                    ),
                });
            }
        }
        gaps
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn a_log_numbered_from_the_start_again_is_a_restart_and_a_gap() {
        let mut s = Seqs::default();
        s.baseline("left", 10);
        for q in 11..=35 {
            assert!(s.observe("left", q));
        }
        s.log_says("left", 35);
        assert!(s.gaps(|_| String::new()).is_empty(), "all there");
        // The restarted process has published 2 events of its own.
        s.log_says("left", 2);
        assert_eq!(s.restarted_after("left"), Some(35));
        let g = s.gaps(|_| String::new());
        assert_eq!((g.len(), g[0].from_seq, g[0].to_seq), (1, 36, u64::MAX));
        assert!(g[0].why.contains("restarted"), "{}", g[0].why);
        // Its later numbers are not the run's.
        s.log_says("left", 80);
        assert_eq!(s.contiguous("left"), 35);
    }

    #[test]
    fn gaps_are_found_filled_and_duplicates_refused() {
        let mut s = Seqs::default();
        s.baseline("left", 10);
        assert!(!s.observe("left", 9), "before the run");
        assert!(s.observe("left", 11));
        assert!(s.observe("left", 14));
        assert!(!s.observe("left", 14), "duplicate");
        assert_eq!(s.missing("left"), [(12, 13)]);
        assert_eq!(s.contiguous("left"), 11);
        s.advertise("left", 17);
        assert_eq!(s.missing("left"), [(12, 13), (15, 17)]);
        for q in [12, 13, 15, 16, 17] {
            assert!(s.observe("left", q));
        }
        assert!(s.missing("left").is_empty());
        assert_eq!(s.contiguous("left"), 17);
        assert_eq!(s.count("left"), 7);
        s.advertise("right", 3);
        let g = s.gaps(|h| format!("{h} unreachable"));
        assert_eq!(
            g,
            [Gap {
                hand: "right".into(),
                from_seq: 1,
                to_seq: 3,
                why: "right unreachable".into()
            }]
        );
    }

    #[test]
    fn extreme_seqs_from_the_wire_do_not_overflow() {
        let mut s = Seqs::default();
        s.baseline("h", u64::MAX);
        assert!(!s.observe("h", u64::MAX));
        assert!(s.missing("h").is_empty());
        let mut s = Seqs::default();
        s.baseline("h", 0);
        assert!(s.observe("h", u64::MAX));
        s.advertise("h", u64::MAX);
        assert_eq!(s.missing("h"), [(1, u64::MAX - 1)]);
        assert_eq!(s.contiguous("h"), 0);
    }

    proptest! {
        /// Whatever order and duplication the events arrive in, the record is complete exactly
        /// when every seq of the run was seen, and the missing ranges are exactly the unseen.
        #[test]
        fn missing_is_exactly_the_unseen(base in 0u64..50, n in 0u64..60, seen in proptest::collection::vec(any::<bool>(), 60), order in proptest::collection::vec(0usize..60, 0..120)) {
            let mut s = Seqs::default();
            s.baseline("h", base);
            for &i in &order {
                if (i as u64) < n && seen[i] {
                    s.observe("h", base + 1 + i as u64);
                }
            }
            s.advertise("h", base + n);
            let got: BTreeSet<u64> = s.missing("h").iter().flat_map(|&(a, b)| a..=b).collect();
            let observed: BTreeSet<u64> = order.iter().filter(|&&i| (i as u64) < n && seen[i]).map(|&i| base + 1 + i as u64).collect();
            let want: BTreeSet<u64> = (base + 1..=base + n).filter(|q| !observed.contains(q)).collect();
            prop_assert_eq!(got, want);
        }
    }
}
