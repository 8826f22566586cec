//! The run's sense of time: each hand's pace against this computer's clock (from its state
//! stream), the scheduler's clock that slows with the slowest simulated hand, and the wait for
//! the hands to settle after the end.

use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// How fast a hand's clock ran against this computer's, from its state stream.
#[derive(Debug, Clone, Default)]
pub(super) struct Pace {
    first: Option<(Instant, f64)>,
    last: Option<(Instant, f64)>,
    pub(super) jitter_ms: f64,
    /// The last seconds of (wall, hand time), for the recent rate.
    recent: std::collections::VecDeque<(Instant, f64)>,
}

/// The window over which a hand's recent pace is measured.
const PACE_WINDOW: Duration = Duration::from_secs(2);

impl Pace {
    pub(super) fn see(&mut self, at: Instant, t_s: f64, jitter_ms: f64) {
        self.first.get_or_insert((at, t_s));
        self.last = Some((at, t_s));
        self.jitter_ms = self.jitter_ms.max(jitter_ms);
        self.recent.push_back((at, t_s));
        while self
            .recent
            .front()
            .is_some_and(|(w, _)| at.duration_since(*w) > PACE_WINDOW)
        {
            self.recent.pop_front();
        }
    }

    /// Hand seconds per wall second over the last [`PACE_WINDOW`] (none over less than half).
    pub(super) fn recent_rate(&self) -> Option<f64> {
        let ((w0, t0), (w1, t1)) = (*self.recent.front()?, *self.recent.back()?);
        let wall = w1.duration_since(w0).as_secs_f64();
        (wall >= PACE_WINDOW.as_secs_f64() / 2.0).then(|| (t1 - t0) / wall)
    }

    /// Hand seconds per wall second over what was seen (none over less than a second).
    pub(super) fn achieved(&self) -> Option<f64> {
        let ((w0, t0), (w1, t1)) = (self.first?, self.last?);
        let wall = w1.duration_since(w0).as_secs_f64();
        (wall >= 1.0).then(|| (t1 - t0) / wall)
    }
}

/// The scheduler's clock: wall time, slowed to the slowest simulated hand's pace. Deadlines are
/// robot time; a simulation that cannot keep up with the time scale asked runs slower, and its
/// nodes' deadlines stretch with it (simulated time yields). Real hands and the wall clock keep
/// their pace (rate 1), and the deadman does not use this clock at all.
pub(super) struct CellClock {
    last: Instant,
    now: Duration,
}

impl CellClock {
    pub(super) fn new() -> CellClock {
        CellClock {
            last: Instant::now(),
            now: Duration::ZERO,
        }
    }

    /// Advances by the wall time since the last call × the slowest hand's recent pace against
    /// the time scale (at most 1).
    pub(super) fn tick(&mut self, paces: &Mutex<BTreeMap<String, Pace>>, scale: f64) -> Duration {
        let wall = self.last.elapsed();
        self.last = Instant::now();
        let rate = paces
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .values()
            .filter_map(Pace::recent_rate)
            .map(|r| r / scale)
            .fold(1.0f64, f64::min)
            .clamp(0.05, 1.0);
        self.now += wall.mul_f64(rate);
        self.now
    }
}

/// Waits (at most `patience`) until no hand of the run is still running a command and, with
/// `latch` (an e-stop reached the run), every hand shows `estop`, so the record ends with each
/// hand's state after the run.
pub(super) async fn settle(
    acts: &Mutex<HashMap<String, protocol::Activity>>,
    hands: &[String],
    latch: bool,
    patience: Duration,
) {
    use protocol::Activity;
    let t0 = Instant::now();
    while t0.elapsed() < patience {
        let busy = {
            let a = acts.lock().unwrap_or_else(|e| e.into_inner());
            hands.iter().any(|h| {
                let now = a.get(h);
                now == Some(&Activity::Running) || (latch && now != Some(&Activity::Estop))
            })
        };
        if !busy {
            return;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}
