//! What a vendor backend implements to be an arm here: read the joints, play a checked
//! trajectory, hold where the arm is, recover on an explicit reset. Everything else (the
//! trajectory check, when a motion may start, pause, the deadman, e-stop, faults, the verdict
//! of arrival, the network) is the agent's, the same for every backend.
//!
//! [`SimArm`] is the simulated arm (ideal tracking on the agent's clock), the default;
//! [`crate::franka::FrankaArm`] drives a Franka FR3 or Panda over the FCI.

use arm_adapters::trajectory::Motion;
use protocol::arm::Trajectory;

/// The joints as the backend read them.
#[derive(Debug, Clone, PartialEq)]
pub struct Joints {
    /// Positions (rad), in the chain's order.
    pub q: Vec<f64>,
    /// Velocities (rad/s).
    pub dq: Vec<f64>,
    /// Whether the backend is still playing the trajectory it was given.
    pub moving: bool,
}

/// A backend that cannot do what it was asked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BackendError {
    /// The robot refused or aborted (a Franka reflex or control exception, with its text): the
    /// arm faults and holds until `reset`.
    #[error("{0}")]
    Robot(String),
    /// No answer from the robot: the agent faults at once, and exits when it lasts.
    #[error("no answer from the robot: {0}")]
    Silent(String),
}

/// An arm's hardware (or its simulation). The agent's control thread calls it at its tick
/// (100 Hz); a backend with a faster loop of its own (a Franka's 1 kHz) runs it on its own
/// thread and hands the tick the latest reading.
pub trait ArmBackend: Send {
    /// What it is, for `status` replies and the record (`"sim"`, `"franka:<host>"`).
    fn describe(&self) -> String;
    /// The joints now; `t` is the arm's time (s), the clock [`ArmBackend::follow`] was given.
    fn read(&mut self, t: f64) -> Result<Joints, BackendError>;
    /// Starts playing `trajectory` (already checked against the arm's limits, starting where
    /// the arm stands) with its time 0 at arm time `t`. Returns at once; [`Joints::moving`]
    /// says when it is over.
    fn follow(&mut self, trajectory: &Trajectory, t: f64) -> Result<(), BackendError>;
    /// Stops where the arm is and holds there (a Franka: the motion generator stops, brakes
    /// stay off, position held). Never opens or releases anything.
    fn hold(&mut self) -> Result<(), BackendError>;
    /// Clears a fault, on an explicit `reset` only (a Franka: its automatic error recovery).
    fn recover(&mut self) -> Result<(), BackendError>;
}

/// The simulated arm: it is exactly where its trajectory says, on the agent's clock.
#[derive(Debug, Clone)]
pub struct SimArm {
    q: Vec<f64>,
    dq: Vec<f64>,
    playing: Option<(Trajectory, f64)>,
}

impl SimArm {
    /// An arm standing at `q` (its home, for a fresh simulation).
    pub fn new(q: Vec<f64>) -> SimArm {
        SimArm {
            dq: vec![0.0; q.len()],
            q,
            playing: None,
        }
    }
}

impl ArmBackend for SimArm {
    fn describe(&self) -> String {
        "sim".into()
    }
    fn read(&mut self, t: f64) -> Result<Joints, BackendError> {
        if let Some((traj, t0)) = &self.playing {
            let tau = (t - t0).max(0.0);
            if let Some((q, dq)) = traj.sample(tau.min(traj.duration_s())) {
                self.q = q;
                self.dq = dq;
            }
            if tau >= traj.duration_s() {
                self.playing = None;
                self.dq.iter_mut().for_each(|v| *v = 0.0);
            }
        }
        Ok(Joints {
            q: self.q.clone(),
            dq: self.dq.clone(),
            moving: self.playing.is_some(),
        })
    }
    fn follow(&mut self, trajectory: &Trajectory, t: f64) -> Result<(), BackendError> {
        self.playing = Some((trajectory.clone(), t));
        Ok(())
    }
    fn hold(&mut self) -> Result<(), BackendError> {
        self.playing = None;
        self.dq.iter_mut().for_each(|v| *v = 0.0);
        Ok(())
    }
    fn recover(&mut self) -> Result<(), BackendError> {
        Ok(())
    }
}
