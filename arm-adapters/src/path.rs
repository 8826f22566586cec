//! Collision-free joint paths for one arm against the fixed world: the straight joint path when
//! it is free, else RRT-Connect (two trees grown towards random configurations and towards each
//! other) in the arm's joint box, then shortcut (vertices skipped wherever the straight segment
//! between their neighbours is free). Each resulting segment is then a rest-to-rest planned
//! move, so the path is timed within the arm's limits as every move is. Deterministic: the
//! random configurations come from a fixed seed.
//!
//! What is free is the caller's: [`arm_is_clear`] is the usual test (the arm, its hand and what
//! it carries against the bench top and the embodiment's fixed bodies, with a clearance).

use crate::collision::{arm_bodies, contacts, ArmGeometry, Capsule, Scene};
use crate::kinematics::SeedGen;
use crate::Arm;

/// How a path is searched.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathOptions {
    /// The longest step a tree grows by (rad, the largest joint change).
    pub step_rad: f64,
    /// How finely a segment is checked (rad, the largest joint change between checks).
    pub check_rad: f64,
    /// Tree growths before giving up.
    pub max_iters: usize,
    /// Shortcut attempts on a found path.
    pub shortcuts: usize,
    pub seed: u64,
}

impl Default for PathOptions {
    fn default() -> Self {
        PathOptions {
            step_rad: 0.15,
            // At a reach of about 1 m, no point moves more than about 2 mm between checks (the
            // sweep's resolution).
            check_rad: 0.002,
            max_iters: 4000,
            shortcuts: 200,
            seed: 0x005e_ed0f_0a75,
        }
    }
}

/// Why no path was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PathError {
    #[error("the start configuration is not clear")]
    StartBlocked,
    #[error("the goal configuration is not clear")]
    GoalBlocked,
    #[error("no collision-free path found in {0} tree growths")]
    NotFound(usize),
}

/// A path found: its configurations from the start to the goal (both included), and how it
/// was found.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    pub waypoints: Vec<Vec<f64>>,
    /// The straight path was free (no search).
    pub straight: bool,
    /// Tree growths the search took (0 when straight).
    pub iterations: usize,
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

/// Whether the straight joint segment from `a` to `b` is free, checked every `check_rad`.
pub fn segment_free(a: &[f64], b: &[f64], check_rad: f64, free: &dyn Fn(&[f64]) -> bool) -> bool {
    let n = (dist(a, b) / check_rad.max(1e-6)).ceil().max(1.0) as usize;
    (0..=n).all(|i| {
        let s = i as f64 / n as f64;
        let q: Vec<f64> = a.iter().zip(b).map(|(x, y)| x + (y - x) * s).collect();
        free(&q)
    })
}

/// A tree of configurations, each with its parent.
struct Tree {
    nodes: Vec<Vec<f64>>,
    parent: Vec<usize>,
}

impl Tree {
    fn new(root: Vec<f64>) -> Tree {
        Tree {
            nodes: vec![root],
            parent: vec![0],
        }
    }

    fn nearest(&self, q: &[f64]) -> usize {
        let mut best = (0, f64::INFINITY);
        for (i, n) in self.nodes.iter().enumerate() {
            let d = dist(n, q);
            if d < best.1 {
                best = (i, d);
            }
        }
        best.0
    }

    /// Grows one step from the nearest node towards `q`: the new node's index, and whether it
    /// reached `q`; `None` if the step is blocked.
    fn extend(
        &mut self,
        q: &[f64],
        opts: &PathOptions,
        free: &dyn Fn(&[f64]) -> bool,
    ) -> Option<(usize, bool)> {
        let near = self.nearest(q);
        let from = &self.nodes[near];
        let d = dist(from, q);
        let (to, reached) = if d <= opts.step_rad {
            (q.to_vec(), true)
        } else {
            let s = opts.step_rad / d;
            (
                from.iter().zip(q).map(|(a, b)| a + (b - a) * s).collect(),
                false,
            )
        };
        if !segment_free(from, &to, opts.check_rad, free) {
            return None;
        }
        self.nodes.push(to);
        self.parent.push(near);
        Some((self.nodes.len() - 1, reached))
    }

    /// Root to node `i`.
    fn branch(&self, mut i: usize) -> Vec<Vec<f64>> {
        let mut out = vec![self.nodes[i].clone()];
        while i != 0 {
            i = self.parent[i];
            out.push(self.nodes[i].clone());
        }
        out.reverse();
        out
    }
}

/// A free path from `from` to `to` inside `limits` (each joint's (min, max)).
pub fn plan(
    from: &[f64],
    to: &[f64],
    limits: &[(f64, f64)],
    free: &dyn Fn(&[f64]) -> bool,
    opts: &PathOptions,
) -> Result<Path, PathError> {
    if !free(from) {
        return Err(PathError::StartBlocked);
    }
    if !free(to) {
        return Err(PathError::GoalBlocked);
    }
    if segment_free(from, to, opts.check_rad, free) {
        return Ok(Path {
            waypoints: vec![from.to_vec(), to.to_vec()],
            straight: true,
            iterations: 0,
        });
    }
    let mut rng = SeedGen(opts.seed);
    let mut a = Tree::new(from.to_vec());
    let mut b = Tree::new(to.to_vec());
    let mut a_is_start = true;
    for it in 1..=opts.max_iters {
        let sample: Vec<f64> = limits
            .iter()
            .map(|(lo, hi)| lo + (hi - lo) * rng.next())
            .collect();
        if let Some((new, _)) = a.extend(&sample, opts, free) {
            let target = a.nodes[new].clone();
            // Connect: grow the other tree towards the new node until it arrives or is blocked.
            loop {
                match b.extend(&target, opts, free) {
                    Some((reach, true)) => {
                        let mut first = a.branch(new);
                        let mut second = b.branch(reach);
                        second.pop(); // the meeting point, already in `first`
                        second.reverse();
                        first.extend(second);
                        if !a_is_start {
                            first.reverse();
                        }
                        let waypoints = shortcut(first, free, opts, &mut rng);
                        return Ok(Path {
                            waypoints,
                            straight: false,
                            iterations: it,
                        });
                    }
                    Some((_, false)) => continue,
                    None => break,
                }
            }
        }
        std::mem::swap(&mut a, &mut b);
        a_is_start = !a_is_start;
    }
    Err(PathError::NotFound(opts.max_iters))
}

/// Removes vertices while the straight segment that replaces them is free: first greedily from
/// the start (the farthest vertex reachable in one segment), then at random pairs.
fn shortcut(
    path: Vec<Vec<f64>>,
    free: &dyn Fn(&[f64]) -> bool,
    opts: &PathOptions,
    rng: &mut SeedGen,
) -> Vec<Vec<f64>> {
    let mut out = vec![path[0].clone()];
    let mut i = 0;
    while i + 1 < path.len() {
        let mut j = path.len() - 1;
        while j > i + 1 && !segment_free(&path[i], &path[j], opts.check_rad, free) {
            j -= 1;
        }
        out.push(path[j].clone());
        i = j;
    }
    for _ in 0..opts.shortcuts {
        if out.len() <= 2 {
            break;
        }
        let n = out.len();
        let i = ((rng.next() * n as f64) as usize).min(n - 1);
        let j = ((rng.next() * n as f64) as usize).min(n - 1);
        let (i, j) = (i.min(j), i.max(j));
        if j > i + 1 && segment_free(&out[i], &out[j], opts.check_rad, free) {
            out.drain(i + 1..j);
        }
    }
    out
}

/// `n` configurations spread over `limits` (each joint's (min, max)), the same for the same
/// `seed`: where to start a search for another solution (an IK seed).
pub fn seeds(limits: &[(f64, f64)], n: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = SeedGen(seed);
    (0..n)
        .map(|_| {
            limits
                .iter()
                .map(|(lo, hi)| lo + (hi - lo) * rng.next())
                .collect()
        })
        .collect()
}

/// Whether `arm` at `q`, its hand and what it carries (`held`, capsules in the hand frame) keep
/// `clearance_m` from the bench top and the fixed bodies.
pub fn arm_is_clear(
    scene: &Scene,
    arm: &Arm,
    geometry: &ArmGeometry,
    held: Option<(&str, &[Capsule])>,
    clearance_m: f64,
    q: &[f64],
) -> bool {
    contacts(scene, &[arm_bodies(arm, geometry, q, held)], &[clearance_m]).is_empty()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2-joint box with a wall across the middle, open only near the top.
    fn free(q: &[f64]) -> bool {
        !(q[0] > 0.4 && q[0] < 0.6 && q[1] < 0.8)
    }

    #[test]
    fn a_free_straight_path_is_kept_and_a_wall_is_gone_around() {
        let opts = PathOptions {
            check_rad: 0.01,
            ..PathOptions::default()
        };
        let limits = [(0.0, 1.0), (0.0, 1.0)];
        let p = plan(&[0.1, 0.9], &[0.9, 0.9], &limits, &free, &opts).unwrap();
        assert!(p.straight && p.waypoints.len() == 2);
        let p = plan(&[0.1, 0.1], &[0.9, 0.1], &limits, &free, &opts).unwrap();
        assert!(!p.straight);
        assert_eq!(p.waypoints.first().unwrap(), &vec![0.1, 0.1]);
        assert_eq!(p.waypoints.last().unwrap(), &vec![0.9, 0.1]);
        for w in p.waypoints.windows(2) {
            assert!(segment_free(&w[0], &w[1], 0.01, &free), "{w:?}");
        }
        // Shortcut: a handful of vertices over the wall, not the tree's many small steps.
        assert!(p.waypoints.len() <= 5, "{:?}", p.waypoints);
        // The same every time.
        assert_eq!(
            plan(&[0.1, 0.1], &[0.9, 0.1], &limits, &free, &opts).unwrap(),
            p
        );
        // Closed wall: none found, said so.
        let closed = |q: &[f64]| !(q[0] > 0.4 && q[0] < 0.6);
        let small = PathOptions {
            max_iters: 300,
            ..opts
        };
        assert_eq!(
            plan(&[0.1, 0.1], &[0.9, 0.1], &limits, &closed, &small),
            Err(PathError::NotFound(300))
        );
        assert_eq!(
            plan(&[0.5, 0.1], &[0.9, 0.1], &limits, &free, &opts),
            Err(PathError::StartBlocked)
        );
    }
}
