//! Following one timed trajectory: where the arm must be at each tick, which waypoint it has
//! reached, and whether it arrived. Pure (time is an argument).

use arm_adapters::trajectory::{Motion, Trajectory};

/// How long (arm time, s) a backend may go on moving past the trajectory's end before the
/// motion counts as failed: this plus [`FINISH_GRACE_SHARE`] of the trajectory's duration. A
/// Franka plays the trajectory on the robot's own clock, which may run behind the agent's (a
/// simulator slower than real time: franka-sim's clock ran at 0.80x–0.95x on this 2-core
/// machine, and at 0.74x with two simulators).
pub const FINISH_GRACE_S: f64 = 1.0;
/// See [`FINISH_GRACE_S`].
pub const FINISH_GRACE_SHARE: f64 = 0.5;

/// How far (rad, any joint) the first waypoint may be from where the arm stands.
pub const START_TOLERANCE_RAD: f64 = 0.01;
/// How far (rad, any joint) the arm may be from the last waypoint for the motion to count as
/// arrived.
pub const ARRIVAL_TOLERANCE_RAD: f64 = 0.01;

/// A trajectory being followed since `t0` (the arm's time, s).
#[derive(Debug, Clone)]
pub struct Following {
    pub id: String,
    pub trajectory: Trajectory,
    pub t0: f64,
}

/// The largest joint difference between two configurations (rad).
pub fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Why a trajectory cannot start from where the arm stands (its first waypoint elsewhere).
pub fn refuse_start(trajectory: &Trajectory, q: &[f64]) -> Option<String> {
    let first = trajectory.waypoints.first()?;
    let d = max_diff(&first.q, q);
    (d > START_TOLERANCE_RAD).then(|| {
        format!(
            "waypoints[0].q: {d:.4} rad from where the arm stands (at most \
             {START_TOLERANCE_RAD} rad): plan from the arm's reported state"
        )
    })
}

impl Following {
    /// The last waypoint reached at arm time `t`.
    pub fn waypoint(&self, t: f64) -> usize {
        self.trajectory.waypoint_at(t - self.t0)
    }

    /// How long past the trajectory's end arm time `t` is (s; negative before its end).
    pub fn past_end(&self, t: f64) -> f64 {
        t - self.t0 - self.trajectory.duration_s()
    }

    /// How long past its end a backend may still be moving.
    pub fn grace_s(&self) -> f64 {
        FINISH_GRACE_S + FINISH_GRACE_SHARE * self.trajectory.duration_s()
    }

    /// Whether the arm, read at `q`, is at the last waypoint (the world's verdict, from the
    /// arm's own joint readings): `Err` says how far off it is.
    pub fn arrived(&self, q: &[f64]) -> Result<(), String> {
        let Some(last) = self.trajectory.waypoints.last() else {
            return Err("no waypoints".into());
        };
        let d = max_diff(&last.q, q);
        if d <= ARRIVAL_TOLERANCE_RAD {
            Ok(())
        } else {
            Err(format!(
                "the arm ended {d:.4} rad from the last waypoint (at most \
                 {ARRIVAL_TOLERANCE_RAD} rad)"
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arm_adapters::trajectory::Waypoint;

    fn traj() -> Trajectory {
        Trajectory {
            waypoints: vec![
                Waypoint {
                    t_s: 0.0,
                    q: vec![0.0, 0.0],
                },
                Waypoint {
                    t_s: 1.0,
                    q: vec![0.5, -0.5],
                },
                Waypoint {
                    t_s: 2.0,
                    q: vec![1.0, -1.0],
                },
            ],
        }
    }

    #[test]
    fn follows_from_where_the_arm_stands_to_its_last_waypoint() {
        let t = traj();
        assert!(refuse_start(&t, &[0.0, 0.005]).is_none());
        let e = refuse_start(&t, &[0.2, 0.0]).unwrap();
        assert!(e.starts_with("waypoints[0].q: 0.2000 rad"), "{e}");
        let f = Following {
            id: "x".into(),
            trajectory: t,
            t0: 10.0,
        };
        assert_eq!(f.waypoint(11.0), 1);
        assert!(f.past_end(11.0) < 0.0);
        assert!((f.past_end(12.5) - 0.5).abs() < 1e-12);
        assert!(f.arrived(&[1.0, -0.995]).is_ok());
        assert!(f.arrived(&[0.9, -1.0]).unwrap_err().contains("0.1000 rad"));
    }
}
