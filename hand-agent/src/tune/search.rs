//! The tuner's search, sans-IO: a pattern search (compass search with step doubling and
//! halving) over a procedure's scalar parameters, each within its bounds. It proposes a point,
//! is told the point's [`Score`], and proposes the next ([`Search::propose`], [`Search::report`]); it never runs anything itself, so it
//! is tested here against plain functions.

use std::cmp::Ordering;

/// One parameter the search moves.
#[derive(Debug, Clone, PartialEq)]
pub struct Dim {
    pub name: String,
    pub lo: f64,
    pub hi: f64,
    /// First step, and the step below which this coordinate counts as settled.
    pub step: f64,
    pub min_step: f64,
    /// Whole numbers only (an effort register).
    pub integer: bool,
}

impl Dim {
    fn clamp(&self, v: f64) -> f64 {
        let v = v.clamp(self.lo, self.hi);
        if self.integer {
            v.round().clamp(self.lo.ceil(), self.hi.floor())
        } else {
            v
        }
    }
}

/// How a point did under perturbation: successes of trials, then the mean margin by which the
/// criteria were met (negative when they were missed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    pub successes: usize,
    pub trials: usize,
    pub margin: f64,
}

impl Score {
    pub fn rate(&self) -> f64 {
        self.successes as f64 / self.trials.max(1) as f64
    }

    /// Better by more than noise: a higher rate, or the same rate and a margin larger by `eps`.
    pub fn beats(&self, o: &Score, eps: f64) -> bool {
        match self.rate().total_cmp(&o.rate()) {
            Ordering::Greater => true,
            Ordering::Less => false,
            Ordering::Equal => self.margin > o.margin + eps,
        }
    }
}

/// The search's state.
#[derive(Debug, Clone)]
pub struct Search {
    pub dims: Vec<Dim>,
    best: Vec<f64>,
    best_score: Option<Score>,
    steps: Vec<f64>,
    /// Coordinate being polled, and the direction of the pending probe (+1 / -1).
    coord: usize,
    dir: f64,
    /// Coordinates polled in a row without improvement.
    idle: usize,
    pending: Option<Vec<f64>>,
    /// Times each coordinate's step was widened on a plateau (a probe that scored the same).
    widened: Vec<u8>,
    /// Margin improvements smaller than this are noise.
    pub eps: f64,
}

/// A plateau (the same score both ways) widens a coordinate's step at most this many times,
/// so a parameter that only matters past a threshold (a child-safe cap's press) is found.
const WIDEN: u8 = 4;

impl Search {
    /// A search from `start` (clamped into the bounds).
    pub fn new(dims: Vec<Dim>, start: &[f64]) -> Search {
        let best = dims.iter().zip(start).map(|(d, &v)| d.clamp(v)).collect();
        let steps = dims.iter().map(|d| d.step).collect();
        let n = dims.len();
        Search {
            dims,
            best,
            best_score: None,
            steps,
            coord: 0,
            dir: 1.0,
            idle: 0,
            pending: None,
            widened: vec![0; n],
            eps: 1e-3,
        }
    }

    pub fn best(&self) -> (&[f64], Option<Score>) {
        (&self.best, self.best_score)
    }

    /// True when every coordinate's step is below its minimum: nothing left to try.
    pub fn settled(&self) -> bool {
        self.steps
            .iter()
            .zip(&self.dims)
            .all(|(s, d)| *s < d.min_step)
    }

    /// Puts a coordinate first (the binding cause names it): its step is restored if it had
    /// shrunk, so it is polled again.
    pub fn focus(&mut self, coord: usize) {
        if coord < self.dims.len() && self.pending.is_none() {
            self.coord = coord;
            self.dir = 1.0;
            self.steps[coord] = self.steps[coord].max(self.dims[coord].step);
        }
    }

    /// The next point to score, or None when settled. The first point is the start.
    pub fn propose(&mut self) -> Option<Vec<f64>> {
        if let Some(p) = &self.pending {
            return Some(p.clone());
        }
        if self.best_score.is_none() {
            self.pending = Some(self.best.clone());
            return self.pending.clone();
        }
        // Find a coordinate whose probe moves the point.
        for _ in 0..(2 * self.dims.len() + 1) {
            if self.settled() {
                return None;
            }
            let i = self.coord;
            let d = &self.dims[i];
            if self.steps[i] >= d.min_step {
                let mut x = self.best.clone();
                x[i] = d.clamp(x[i] + self.dir * self.steps[i]);
                if (x[i] - self.best[i]).abs() > 1e-12 {
                    self.pending = Some(x);
                    return self.pending.clone();
                }
                // At a bound: this direction is done, as if probed and no better.
                self.advance(true);
                continue;
            }
            self.advance(false);
        }
        None
    }

    /// Scores the pending point.
    pub fn report(&mut self, score: Score) {
        let Some(x) = self.pending.take() else {
            return;
        };
        let Some(best) = self.best_score else {
            self.best_score = Some(score);
            return;
        };
        let flat = !best.beats(&score, self.eps);
        if score.beats(&best, self.eps) {
            let i = self.coord;
            self.best = x;
            self.best_score = Some(score);
            // Keep going this way, faster.
            let span = self.dims[i].hi - self.dims[i].lo;
            self.steps[i] = (self.steps[i] * 2.0).min(span / 2.0);
            self.idle = 0;
        } else if flat && self.widened[self.coord] < WIDEN {
            // The same score: look further this way before giving the direction up.
            let i = self.coord;
            let span = self.dims[i].hi - self.dims[i].lo;
            self.steps[i] = (self.steps[i] * 2.0).min(span);
            self.widened[i] += 1;
        } else {
            self.advance(true);
        }
    }

    /// After a probe that did not help: try the other direction, or shrink this coordinate's
    /// step and move to the next coordinate.
    fn advance(&mut self, probed: bool) {
        if probed && self.dir > 0.0 {
            self.dir = -1.0;
            return;
        }
        if probed {
            self.steps[self.coord] /= 2.0;
        }
        self.dir = 1.0;
        self.coord = (self.coord + 1) % self.dims.len().max(1);
        self.idle += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dim(name: &str, lo: f64, hi: f64, step: f64) -> Dim {
        Dim {
            name: name.into(),
            lo,
            hi,
            step,
            min_step: step / 16.0,
            integer: false,
        }
    }

    /// Runs the search on `f` (higher is better) and returns the best point and evaluations.
    fn run(mut s: Search, f: impl Fn(&[f64]) -> Score, budget: usize) -> (Vec<f64>, usize) {
        let mut n = 0;
        while let Some(x) = s.propose() {
            if n == budget {
                break;
            }
            n += 1;
            s.report(f(&x));
        }
        (s.best().0.to_vec(), n)
    }

    #[test]
    fn climbs_a_smooth_margin_to_its_peak_within_bounds() {
        let dims = vec![dim("a", 0.0, 50.0, 4.0), dim("b", 100.0, 800.0, 50.0)];
        let f = |x: &[f64]| Score {
            successes: 10,
            trials: 10,
            margin: -((x[0] - 31.0).powi(2)) - ((x[1] - 520.0) / 10.0).powi(2),
        };
        let (best, n) = run(Search::new(dims, &[10.0, 300.0]), f, 500);
        assert!((best[0] - 31.0).abs() < 0.5, "{best:?}");
        assert!((best[1] - 520.0).abs() < 5.0, "{best:?}");
        assert!(n < 200, "{n} evaluations");
    }

    #[test]
    fn success_rate_outranks_margin_and_plateaus_are_crossed_by_doubling() {
        // Success only beyond a = 40; the margin elsewhere is flat.
        let dims = vec![dim("a", 0.0, 60.0, 2.0)];
        let f = |x: &[f64]| Score {
            successes: if x[0] >= 40.0 { 10 } else { 0 },
            trials: 10,
            margin: if x[0] >= 40.0 {
                -(x[0] - 45.0).abs()
            } else {
                -1.0 + x[0] / 100.0
            },
        };
        let (best, _) = run(Search::new(dims, &[5.0]), f, 200);
        assert!(best[0] >= 40.0, "{best:?}");
    }

    #[test]
    fn integers_stay_whole_and_bounds_hold() {
        let mut d = dim("effort", 150.0, 800.0, 50.0);
        d.integer = true;
        let f = |x: &[f64]| Score {
            successes: 1,
            trials: 1,
            margin: x[0],
        };
        let mut s = Search::new(vec![d], &[333.3]);
        let mut seen = vec![];
        while let Some(x) = s.propose() {
            seen.push(x[0]);
            s.report(f(&x));
            if seen.len() > 100 {
                break;
            }
        }
        assert!(
            seen.iter()
                .all(|v| v.fract() == 0.0 && (150.0..=800.0).contains(v)),
            "{seen:?}"
        );
        assert_eq!(s.best().0[0], 800.0);
        assert!(s.settled() || seen.len() <= 100);
    }

    #[test]
    fn a_plateau_widens_the_step_until_the_threshold_is_found() {
        // Nothing changes until p > 9 (a press that only counts past a depth); then it succeeds.
        let dims = vec![dim("p", 0.0, 12.0, 1.0)];
        let f = |x: &[f64]| Score {
            successes: if x[0] > 9.0 { 10 } else { 0 },
            trials: 10,
            margin: if x[0] > 9.0 { 0.5 } else { -1.0 },
        };
        let (best, n) = run(Search::new(dims, &[0.0]), f, 200);
        assert!(best[0] > 9.0, "{best:?} after {n}");
    }

    #[test]
    fn a_settled_search_proposes_nothing() {
        let f = |_: &[f64]| Score {
            successes: 0,
            trials: 10,
            margin: 0.0,
        };
        let (best, n) = run(Search::new(vec![dim("a", 0.0, 10.0, 1.0)], &[5.0]), f, 1000);
        assert_eq!(best, vec![5.0]);
        assert!(n < 40, "{n}");
        // Started at a bound, it settles too (it used to poll the clamped side for ever).
        let (best, n) = run(Search::new(vec![dim("a", 0.0, 10.0, 1.0)], &[0.0]), f, 1000);
        assert_eq!(best, vec![0.0]);
        assert!(n < 40, "{n}");
    }
}
