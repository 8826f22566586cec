//! Timed joint trajectories as an arm follows them: waypoints with times, the motion between
//! them, and the check against an arm's limits that comes before anything moves. Pure.
//!
//! **The motion is defined here, once**, so what is checked is what moves: between waypoints
//! the joints follow cubic Hermite segments, with each waypoint's velocity the central
//! difference of its neighbours (limited so that no segment overshoots its waypoints), and
//! zero at the first and the last waypoint (a trajectory starts and ends at rest). On each segment the acceleration is linear and the jerk constant,
//! so the check finds the exact extremes of position, velocity, acceleration and jerk, not
//! samples of them.

use crate::kinematics::Joint;

pub use protocol::arm::{Trajectory, Waypoint};

/// The quantity a limit bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    Position,
    Velocity,
    Acceleration,
    Jerk,
}

impl Quantity {
    fn unit(self) -> &'static str {
        match self {
            Quantity::Position => "rad",
            Quantity::Velocity => "rad/s",
            Quantity::Acceleration => "rad/s²",
            Quantity::Jerk => "rad/s³",
        }
    }
}

impl std::fmt::Display for Quantity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Quantity::Position => "position",
            Quantity::Velocity => "velocity",
            Quantity::Acceleration => "acceleration",
            Quantity::Jerk => "jerk",
        })
    }
}

/// Why a trajectory is refused; each names the waypoint (index into `waypoints`) and, where it
/// is about one, the joint.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajectoryError {
    #[error("waypoints: a trajectory needs at least one")]
    Empty,
    #[error("waypoints[{index}].q: {got} joint values, the arm has {want}")]
    Arity {
        index: usize,
        got: usize,
        want: usize,
    },
    #[error("waypoints[{index}].t_s: {value} is not a number of seconds")]
    TimeNotFinite { index: usize, value: f64 },
    #[error("waypoints[0].t_s: {value} s; the first waypoint is at 0")]
    FirstTime { value: f64 },
    #[error("waypoints[{index}].t_s: {value} s is not after the waypoint before ({previous} s)")]
    NotIncreasing {
        index: usize,
        value: f64,
        previous: f64,
    },
    #[error("waypoints[{index}].q[{joint_index}] (`{joint}`): {value} is not a number")]
    NotFinite {
        index: usize,
        joint_index: usize,
        joint: String,
        value: f64,
    },
    #[error(
        "waypoints[{index}], joint `{joint}`: {quantity} {value:.4} {} is outside its limit \
         [{min}, {max}] {}",
        .quantity.unit(),
        .quantity.unit()
    )]
    Limit {
        /// The waypoint at which the segment breaking the limit starts (or the waypoint itself).
        index: usize,
        joint: String,
        quantity: Quantity,
        value: f64,
        min: f64,
        max: f64,
    },
}

/// A cubic on one segment of one joint, in time from its start: `c0 + c1 τ + c2 τ² + c3 τ³`.
#[derive(Debug, Clone, Copy)]
struct Cubic {
    c: [f64; 4],
    h: f64,
}

impl Cubic {
    /// From positions and velocities at both ends of a segment `h` seconds long.
    fn hermite(p0: f64, p1: f64, v0: f64, v1: f64, h: f64) -> Cubic {
        let d = (p1 - p0) / h;
        Cubic {
            c: [
                p0,
                v0,
                (3.0 * d - 2.0 * v0 - v1) / h,
                (v0 + v1 - 2.0 * d) / (h * h),
            ],
            h,
        }
    }
    fn p(&self, t: f64) -> f64 {
        let c = &self.c;
        c[0] + t * (c[1] + t * (c[2] + t * c[3]))
    }
    fn v(&self, t: f64) -> f64 {
        let c = &self.c;
        c[1] + t * (2.0 * c[2] + 3.0 * t * c[3])
    }
    fn a(&self, t: f64) -> f64 {
        2.0 * self.c[2] + 6.0 * self.c[3] * t
    }
    fn jerk(&self) -> f64 {
        6.0 * self.c[3]
    }
    /// The times in (0, h) where `v` is zero (position extremes).
    fn v_roots(&self) -> Vec<f64> {
        let (a, b, c) = (3.0 * self.c[3], 2.0 * self.c[2], self.c[1]);
        let inside = |t: &f64| *t > 0.0 && *t < self.h;
        if a.abs() < 1e-300 {
            return if b.abs() < 1e-300 {
                vec![]
            } else {
                [-c / b].into_iter().filter(inside).collect()
            };
        }
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            return vec![];
        }
        let s = disc.sqrt();
        [(-b - s) / (2.0 * a), (-b + s) / (2.0 * a)]
            .into_iter()
            .filter(inside)
            .collect()
    }
    /// The time in (0, h) where `a` is zero (a velocity extreme), if any.
    fn a_root(&self) -> Option<f64> {
        (self.c[3].abs() > 1e-300)
            .then(|| -self.c[2] / (3.0 * self.c[3]))
            .filter(|t| *t > 0.0 && *t < self.h)
    }
}

/// Each waypoint's velocities: zero at both ends; between, the central difference of its
/// neighbours, limited so that the motion never overshoots a waypoint (Fritsch–Carlson): zero
/// where the joint turns (or stands) on either side, and at most three times the slower side's
/// mean speed. A joint then moves monotonically between two waypoints, so no position between
/// them is beyond both, and a trajectory whose waypoints are within the limits stays within
/// them.
fn velocities(t: &Trajectory) -> Vec<Vec<f64>> {
    let w = &t.waypoints;
    let n = w.len();
    (0..n)
        .map(|i| {
            let dof = w[i].q.len();
            if i == 0 || i + 1 == n {
                return vec![0.0; dof];
            }
            let dt = w[i + 1].t_s - w[i - 1].t_s;
            let (h0, h1) = (w[i].t_s - w[i - 1].t_s, w[i + 1].t_s - w[i].t_s);
            (0..dof)
                .map(|j| {
                    let d0 = (w[i].q[j] - w[i - 1].q[j]) / h0;
                    let d1 = (w[i + 1].q[j] - w[i].q[j]) / h1;
                    if d0 * d1 <= 0.0 {
                        return 0.0;
                    }
                    let v = (w[i + 1].q[j] - w[i - 1].q[j]) / dt;
                    let cap = 3.0 * d0.abs().min(d1.abs());
                    v.clamp(-cap, cap)
                })
                .collect()
        })
        .collect()
}

fn segment(t: &Trajectory, vel: &[Vec<f64>], i: usize, j: usize) -> Cubic {
    let (a, b) = (&t.waypoints[i], &t.waypoints[i + 1]);
    Cubic::hermite(a.q[j], b.q[j], vel[i][j], vel[i + 1][j], b.t_s - a.t_s)
}

/// The rate at which a planned joint move is sampled into waypoints (Hz): fine enough that the
/// cubic segments between them stay within the limits the plan keeps.
pub const PLAN_RATE_HZ: f64 = 100.0;

/// A planned move has at least this many segments: a short one (bound by the acceleration and
/// jerk limits) needs them for the cubic segments to follow its quintic closely.
pub const PLAN_MIN_SEGMENTS: usize = 32;

/// A planned joint move (the orchestrator's quintic profile) as the waypoints an arm follows:
/// sampled at [`PLAN_RATE_HZ`] (at least [`PLAN_MIN_SEGMENTS`] segments), from its start to its
/// end, at rest at both.
pub fn of_plan(m: &crate::kinematics::JointTrajectory) -> Trajectory {
    if m.duration_s.is_nan() || m.duration_s <= 0.0 {
        // No motion: one waypoint, where the arm stands.
        return Trajectory {
            waypoints: vec![Waypoint {
                t_s: 0.0,
                q: m.to.clone(),
            }],
        };
    }
    let n = ((m.duration_s * PLAN_RATE_HZ).ceil() as usize).max(PLAN_MIN_SEGMENTS);
    Trajectory {
        waypoints: (0..=n)
            .map(|k| {
                let t = m.duration_s * k as f64 / n as f64;
                Waypoint {
                    t_s: t,
                    q: m.sample(t).0,
                }
            })
            .collect(),
    }
}

/// The motion of a [`Trajectory`] (its data is the wire type, in `protocol::arm`): what
/// an arm follows and what is checked before it moves.
pub trait Motion {
    /// How long it runs (the last waypoint's time).
    fn duration_s(&self) -> f64;
    /// Checks the trajectory against the limits of `joints` (an arm's chain, in order): shape
    /// and numbers first, then the motion's exact extremes of position, velocity, acceleration
    /// and jerk (where the joint has those limits) on every segment. The first breach is the
    /// error; nothing should move on one.
    fn check(&self, joints: &[Joint]) -> Result<(), TrajectoryError>;
    /// Joint positions and velocities `t` seconds after the start (clamped to the trajectory:
    /// the first waypoint before it, the last after it, at rest). `None` for one that has no
    /// motion to sample: empty, waypoints of different lengths, or times that are not finite
    /// and strictly rising (what [`Motion::check`] refuses by field).
    fn sample(&self, t: f64) -> Option<(Vec<f64>, Vec<f64>)>;
    /// The index of the last waypoint reached at `t`.
    fn waypoint_at(&self, t: f64) -> usize;
}

impl Motion for Trajectory {
    fn duration_s(&self) -> f64 {
        self.waypoints.last().map_or(0.0, |w| w.t_s)
    }

    fn check(&self, joints: &[Joint]) -> Result<(), TrajectoryError> {
        let w = &self.waypoints;
        if w.is_empty() {
            return Err(TrajectoryError::Empty);
        }
        let want = joints.len();
        for (i, p) in w.iter().enumerate() {
            if p.q.len() != want {
                return Err(TrajectoryError::Arity {
                    index: i,
                    got: p.q.len(),
                    want,
                });
            }
            if !p.t_s.is_finite() {
                return Err(TrajectoryError::TimeNotFinite {
                    index: i,
                    value: p.t_s,
                });
            }
            if let Some((j, &value)) = p.q.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(TrajectoryError::NotFinite {
                    index: i,
                    joint_index: j,
                    joint: joints[j].name.clone(),
                    value,
                });
            }
            if i == 0 && p.t_s != 0.0 {
                return Err(TrajectoryError::FirstTime { value: p.t_s });
            }
            // Strictly after, by more than a microsecond: a zero-length segment has no speed.
            if i > 0 && p.t_s - w[i - 1].t_s < 1e-6 {
                return Err(TrajectoryError::NotIncreasing {
                    index: i,
                    value: p.t_s,
                    previous: w[i - 1].t_s,
                });
            }
        }
        let limit = |index: usize, l: &Joint, quantity, value: f64, min: f64, max: f64| {
            // A tolerance for rounding only.
            let tol = 1e-9 * max.abs().max(min.abs()).max(1.0);
            if value < min - tol || value > max + tol {
                Err(TrajectoryError::Limit {
                    index,
                    joint: l.name.clone(),
                    quantity,
                    value,
                    min,
                    max,
                })
            } else {
                Ok(())
            }
        };
        for (i, p) in w.iter().enumerate() {
            for (l, &q) in joints.iter().zip(&p.q) {
                limit(i, l, Quantity::Position, q, l.min, l.max)?;
            }
        }
        let vel = velocities(self);
        for i in 0..w.len().saturating_sub(1) {
            for (j, l) in joints.iter().enumerate() {
                let c = segment(self, &vel, i, j);
                for t in c.v_roots() {
                    limit(i, l, Quantity::Position, c.p(t), l.min, l.max)?;
                }
                let vmax = l.max_velocity;
                for t in [0.0, c.h].into_iter().chain(c.a_root()) {
                    limit(i, l, Quantity::Velocity, c.v(t), -vmax, vmax)?;
                }
                if let Some(amax) = l.max_acceleration {
                    for t in [0.0, c.h] {
                        limit(i, l, Quantity::Acceleration, c.a(t), -amax, amax)?;
                    }
                }
                if let Some(jmax) = l.max_jerk {
                    limit(i, l, Quantity::Jerk, c.jerk(), -jmax, jmax)?;
                }
            }
        }
        Ok(())
    }

    fn sample(&self, t: f64) -> Option<(Vec<f64>, Vec<f64>)> {
        let w = &self.waypoints;
        let last = w.last()?;
        let dof = last.q.len();
        let shaped = w.iter().all(|p| p.q.len() == dof && p.t_s.is_finite())
            && w.windows(2).all(|p| p[1].t_s > p[0].t_s);
        if !shaped {
            return None;
        }
        if w.len() == 1 || t >= last.t_s || t.is_nan() {
            return Some((last.q.clone(), vec![0.0; dof]));
        }
        if t <= 0.0 {
            return Some((w[0].q.clone(), vec![0.0; dof]));
        }
        // The segment holding t: the last waypoint at or before it.
        let i = w.partition_point(|p| p.t_s <= t).saturating_sub(1);
        let vel = velocities(self);
        let tau = t - w[i].t_s;
        let (q, dq) = (0..dof)
            .map(|j| {
                let c = segment(self, &vel, i, j);
                (c.p(tau), c.v(tau))
            })
            .unzip();
        Some((q, dq))
    }

    fn waypoint_at(&self, t: f64) -> usize {
        self.waypoints
            .partition_point(|p| p.t_s <= t)
            .saturating_sub(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Vec<Joint> {
        (0..2)
            .map(|i| Joint {
                name: format!("j{i}"),
                fixed: nalgebra::Isometry3::identity(),
                axis: nalgebra::Vector3::z_axis(),
                min: -1.0,
                max: 1.0,
                max_velocity: 1.0,
                max_acceleration: Some(4.0),
                max_jerk: Some(100.0),
            })
            .collect()
    }

    fn traj(points: &[(f64, [f64; 2])]) -> Trajectory {
        Trajectory {
            waypoints: points
                .iter()
                .map(|(t, q)| Waypoint {
                    t_s: *t,
                    q: q.to_vec(),
                })
                .collect(),
        }
    }

    #[test]
    fn a_slow_trajectory_passes_and_is_followed_through_its_waypoints() {
        let t = traj(&[(0.0, [0.0, 0.0]), (1.0, [0.2, -0.1]), (2.0, [0.4, 0.0])]);
        t.check(&limits()).unwrap();
        for (i, w) in t.waypoints.iter().enumerate() {
            let (q, _) = t.sample(w.t_s).unwrap();
            for (a, b) in q.iter().zip(&w.q) {
                assert!((a - b).abs() < 1e-12, "waypoint {i}: {q:?}");
            }
        }
        // It starts and ends at rest, and holds after its end.
        assert_eq!(t.sample(0.0).unwrap().1, vec![0.0, 0.0]);
        assert_eq!(t.sample(5.0).unwrap(), (vec![0.4, 0.0], vec![0.0, 0.0]));
        assert_eq!(t.waypoint_at(1.5), 1);
        // A trajectory no check would pass is not sampled (and does not panic).
        let ragged = Trajectory {
            waypoints: vec![
                Waypoint {
                    t_s: 0.0,
                    q: vec![0.0],
                },
                Waypoint {
                    t_s: 1.0,
                    q: vec![0.0, 0.0],
                },
            ],
        };
        assert_eq!(ragged.sample(0.5), None);
        let backwards = traj(&[(0.0, [0.0, 0.0]), (1.0, [0.1, 0.0]), (0.5, [0.2, 0.0])]);
        assert_eq!(backwards.sample(0.7), None);
    }

    #[test]
    fn a_breach_names_the_waypoint_the_joint_and_the_quantity() {
        // Too fast between waypoints 1 and 2 on j1.
        let t = traj(&[(0.0, [0.0, 0.0]), (1.0, [0.0, 0.0]), (1.2, [0.0, 0.9])]);
        match t.check(&limits()).unwrap_err() {
            TrajectoryError::Limit {
                joint, quantity, ..
            } => {
                assert_eq!(joint, "j1");
                assert!(matches!(
                    quantity,
                    Quantity::Velocity | Quantity::Acceleration | Quantity::Jerk
                ));
            }
            e => panic!("{e}"),
        }
        // Out of travel at a waypoint.
        let t = traj(&[(0.0, [0.0, 0.0]), (10.0, [1.5, 0.0])]);
        let e = t.check(&limits()).unwrap_err();
        assert!(
            matches!(&e, TrajectoryError::Limit { index: 1, joint, quantity: Quantity::Position, .. } if joint == "j0"),
            "{e}"
        );
        assert!(e
            .to_string()
            .starts_with("waypoints[1], joint `j0`: position 1.5000 rad"));
    }

    #[test]
    fn the_motion_never_overshoots_its_waypoints() {
        // Plain central differences would carry the joint past 0.99 between the two waypoints
        // there (and past a limit at 1.0 with a little more speed): the limited tangents keep it
        // monotone between waypoints, so waypoints within the limits keep the motion within.
        let t = traj(&[
            (0.0, [0.0, 0.0]),
            (1.0, [0.99, 0.0]),
            (2.0, [0.99, 0.0]),
            (3.0, [0.0, 0.0]),
        ]);
        let mut l = limits();
        for j in &mut l {
            (j.max_velocity, j.max_acceleration, j.max_jerk) = (10.0, None, None);
        }
        t.check(&l).unwrap();
        let top = (0..=3000)
            .map(|k| t.sample(k as f64 / 1000.0).unwrap().0[0])
            .fold(f64::MIN, f64::max);
        assert!(top <= 0.99 + 1e-12, "{top}");
        // A waypoint beyond a limit is refused, naming it.
        let over = traj(&[(0.0, [0.0, 0.0]), (1.0, [1.01, 0.0])]);
        assert!(matches!(
            over.check(&l).unwrap_err(),
            TrajectoryError::Limit {
                quantity: Quantity::Position,
                ..
            }
        ));
    }

    #[test]
    fn bad_shapes_and_numbers_are_refused_by_field() {
        let l = limits();
        assert_eq!(traj(&[]).check(&l), Err(TrajectoryError::Empty));
        let e = traj(&[(0.5, [0.0, 0.0])]).check(&l).unwrap_err();
        assert_eq!(e, TrajectoryError::FirstTime { value: 0.5 });
        let e = traj(&[(0.0, [0.0, 0.0]), (1.0, [0.0, 0.0]), (1.0, [0.0, 0.0])])
            .check(&l)
            .unwrap_err();
        assert!(
            e.to_string()
                .starts_with("waypoints[2].t_s: 1 s is not after the waypoint before"),
            "{e}"
        );
        let e = traj(&[(0.0, [0.0, f64::NAN])]).check(&l).unwrap_err();
        assert!(e.to_string().contains("waypoints[0].q[1] (`j1`)"), "{e}");
        let e = traj(&[(0.0, [0.0, 0.0]), (f64::INFINITY, [0.0, 0.0])])
            .check(&l)
            .unwrap_err();
        assert!(
            matches!(e, TrajectoryError::TimeNotFinite { index: 1, .. }),
            "{e}"
        );
        let bad = Trajectory {
            waypoints: vec![Waypoint {
                t_s: 0.0,
                q: vec![0.0],
            }],
        };
        assert_eq!(
            bad.check(&l),
            Err(TrajectoryError::Arity {
                index: 0,
                got: 1,
                want: 2
            })
        );
    }

    #[test]
    fn dense_samples_of_a_quintic_move_pass_within_the_limits_the_quintic_keeps() {
        // A quintic rest-to-rest move of 0.5 rad in 1.5 s: peak velocity 0.625 rad/s, peak
        // acceleration 0.5 × 5.77 / 1.5² = 1.28 rad/s². Sampled at 100 Hz.
        let n = 150;
        let pts: Vec<(f64, [f64; 2])> = (0..=n)
            .map(|k| {
                let s = k as f64 / n as f64;
                let p = 0.5 * (10.0 * s.powi(3) - 15.0 * s.powi(4) + 6.0 * s.powi(5));
                (1.5 * s, [p, -p])
            })
            .collect();
        let t = traj(&pts);
        t.check(&limits()).unwrap();
        // And the same move four times faster breaks the velocity limit.
        let fast = traj(&pts.iter().map(|(t, q)| (t / 4.0, *q)).collect::<Vec<_>>());
        assert!(fast.check(&limits()).is_err());
    }
}
