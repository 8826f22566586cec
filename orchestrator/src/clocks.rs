//! One time base for a run across computers. Each agent's replies carry its clock (UNIX
//! seconds); from a command's round trip (sent at `t0`, answered at `t1` on the orchestrator's
//! clock) the agent's offset is `clock - (t0 + t1) / 2`, within ±(t1 - t0)/2 (NTP's estimate
//! with a symmetric path). The sample with the shortest round trip is kept. Events are placed
//! on the orchestrator's clock by subtracting their agent's offset. Pure.

use std::collections::BTreeMap;

use serde::Serialize;

/// One agent's offset estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Offset {
    /// Agent clock minus orchestrator clock (ms).
    pub offset_ms: f64,
    /// Half the best round trip (ms): the true offset is within ± this.
    pub uncertainty_ms: f64,
    pub samples: u32,
}

#[derive(Debug, Default, Clone)]
pub struct Clocks {
    best: BTreeMap<String, Offset>,
}

impl Clocks {
    /// A round trip to `hand`: sent at `t0`, answered at `t1` (orchestrator clock, s) with the
    /// agent's `clock` (s).
    pub fn sample(&mut self, hand: &str, t0: f64, t1: f64, clock: f64) {
        if !(t0.is_finite() && t1.is_finite() && clock.is_finite()) || t1 < t0 {
            return;
        }
        let offset_ms = (clock - (t0 + t1) / 2.0) * 1000.0;
        let uncertainty_ms = (t1 - t0) / 2.0 * 1000.0;
        let e = self.best.entry(hand.to_string()).or_insert(Offset {
            offset_ms,
            uncertainty_ms,
            samples: 0,
        });
        e.samples += 1;
        if uncertainty_ms < e.uncertainty_ms {
            e.offset_ms = offset_ms;
            e.uncertainty_ms = uncertainty_ms;
        }
    }

    pub fn offset(&self, hand: &str) -> Option<Offset> {
        self.best.get(hand).copied()
    }

    /// An agent's clock reading on the orchestrator's clock (s), if its offset is known.
    pub fn to_local(&self, hand: &str, clock: f64) -> Option<f64> {
        self.offset(hand).map(|o| clock - o.offset_ms / 1000.0)
    }

    pub fn all(&self) -> BTreeMap<String, Offset> {
        self.best.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shortest_round_trip_wins_and_events_map_back() {
        let mut c = Clocks::default();
        // The agent's clock is 2.5 s ahead; round trips of 10 ms and 2 ms.
        c.sample("left", 100.0, 100.010, 102.505);
        c.sample("left", 200.0, 200.002, 202.501);
        let o = c.offset("left").unwrap();
        assert!((o.offset_ms - 2500.0).abs() < 1e-6, "{o:?}");
        assert!((o.uncertainty_ms - 1.0).abs() < 1e-6);
        assert_eq!(o.samples, 2);
        let t = c.to_local("left", 302.5).unwrap();
        assert!((t - 300.0).abs() < 1e-6);
        c.sample("left", 5.0, 4.0, 1.0);
        c.sample("left", f64::NAN, 4.0, 1.0);
        assert_eq!(c.offset("left").unwrap().samples, 2, "bad samples ignored");
        assert!(c.to_local("right", 1.0).is_none());
    }
}
