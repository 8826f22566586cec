//! What a vendor backend implements to be an arm here: read the joints, take a setpoint on the
//! trajectory being followed, hold where the arm is, recover on an explicit reset. Everything
//! else (the trajectory check, following, pause, the deadman, e-stop, faults, the network) is
//! the agent's, the same for every backend.
//!
//! [`SimArm`] is the simulated arm (ideal position tracking), the default.

/// The joints as the backend read them.
#[derive(Debug, Clone, PartialEq)]
pub struct Joints {
    /// Positions (rad), in the chain's order.
    pub q: Vec<f64>,
    /// Velocities (rad/s).
    pub dq: Vec<f64>,
}

/// A backend that cannot do what it was asked (the arm faults and holds).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BackendError {
    /// The robot refused or aborted (a Franka reflex or control exception, with its text).
    #[error("{0}")]
    Robot(String),
    /// No answer from the robot.
    #[error("no answer from the robot: {0}")]
    Silent(String),
}

/// An arm's hardware (or its simulation), driven by the agent's control thread at its tick.
pub trait ArmBackend: Send {
    /// What it is, for `status` replies and the record ("sim", "franka:<host>").
    fn describe(&self) -> String;
    /// Reads the joints now.
    fn read(&mut self) -> Result<Joints, BackendError>;
    /// The setpoint of the trajectory being followed at this tick.
    fn command(&mut self, q: &[f64], dq: &[f64]) -> Result<(), BackendError>;
    /// Stops where the arm is and holds there (a Franka: the motion generator stops, brakes
    /// stay off, position held). Never opens or releases anything.
    fn hold(&mut self) -> Result<(), BackendError>;
    /// Clears a fault, on an explicit `reset` only (a Franka: its automatic error recovery).
    fn recover(&mut self) -> Result<(), BackendError>;
}

/// The simulated arm: it is where it was last told to be.
#[derive(Debug, Clone)]
pub struct SimArm {
    q: Vec<f64>,
    dq: Vec<f64>,
}

impl SimArm {
    /// An arm standing at `q` (its home, for a fresh simulation).
    pub fn new(q: Vec<f64>) -> SimArm {
        SimArm {
            dq: vec![0.0; q.len()],
            q,
        }
    }
}

impl ArmBackend for SimArm {
    fn describe(&self) -> String {
        "sim".into()
    }
    fn read(&mut self) -> Result<Joints, BackendError> {
        Ok(Joints {
            q: self.q.clone(),
            dq: self.dq.clone(),
        })
    }
    fn command(&mut self, q: &[f64], dq: &[f64]) -> Result<(), BackendError> {
        self.q = q.to_vec();
        self.dq = dq.to_vec();
        Ok(())
    }
    fn hold(&mut self) -> Result<(), BackendError> {
        self.dq.iter_mut().for_each(|v| *v = 0.0);
        Ok(())
    }
    fn recover(&mut self) -> Result<(), BackendError> {
        Ok(())
    }
}
