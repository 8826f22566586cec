//! The arm controller interface and the simulated arm.
//!
//! Time is passed in, never read: a caller steps the arm with the current time of whatever clock
//! it runs on (virtual in tests, wall clock on a robot). Between steps the caller keeps doing
//! its own work, which is how the hand's last command keeps being sent while the arm moves
//! (the facts file: on hardware the hand's standing orders were re-sent during arm moves).

use crate::embodiment::Arm;
use crate::kinematics::JointTrajectory;

/// Joint state of an arm.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmState {
    pub q: Vec<f64>,
    pub dq: Vec<f64>,
    /// No motion in progress.
    pub settled: bool,
}

/// Why the arm refused a motion.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ArmError {
    #[error("arm `{arm}`: joint `{joint}` target {value:.4} rad is outside [{min}, {max}]")]
    OutOfLimits {
        arm: String,
        joint: String,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("arm `{0}` is already moving")]
    Busy(String),
}

/// What the orchestrator needs from any arm, simulated or real.
pub trait ArmController {
    /// Starts a joint-space move to `target` at time `now_s`; returns its duration.
    fn move_to(&mut self, target: &[f64], now_s: f64) -> Result<f64, ArmError>;
    /// The joint state at `now_s` (advancing a simulated arm).
    fn state(&mut self, now_s: f64) -> ArmState;
}

/// A simulated arm: exact quintic joint motion at the arm's speed scale.
#[derive(Debug, Clone)]
pub struct SimArm {
    pub arm: Arm,
    q: Vec<f64>,
    motion: Option<(f64, JointTrajectory)>,
}

impl SimArm {
    /// An arm standing at its home configuration.
    pub fn new(arm: Arm) -> Self {
        SimArm {
            q: arm.home.clone(),
            arm,
            motion: None,
        }
    }
}

impl ArmController for SimArm {
    fn move_to(&mut self, target: &[f64], now_s: f64) -> Result<f64, ArmError> {
        let st = self.state(now_s);
        if !st.settled {
            return Err(ArmError::Busy(self.arm.name.clone()));
        }
        for (j, &v) in self.arm.chain.joints.iter().zip(target) {
            if v < j.min || v > j.max {
                return Err(ArmError::OutOfLimits {
                    arm: self.arm.name.clone(),
                    joint: j.name.clone(),
                    value: v,
                    min: j.min,
                    max: j.max,
                });
            }
        }
        let t = JointTrajectory::plan(&self.arm.chain, &self.q, target, self.arm.speed_scale);
        let d = t.duration_s;
        self.motion = Some((now_s, t));
        Ok(d)
    }

    fn state(&mut self, now_s: f64) -> ArmState {
        match &self.motion {
            Some((t0, traj)) => {
                let (q, dq) = traj.sample(now_s - t0);
                let done = now_s - t0 >= traj.duration_s;
                self.q = q.clone();
                if done {
                    self.motion = None;
                }
                ArmState {
                    q,
                    dq,
                    settled: done,
                }
            }
            None => ArmState {
                q: self.q.clone(),
                dq: vec![0.0; self.q.len()],
                settled: true,
            },
        }
    }
}
