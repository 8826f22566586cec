//! [`SimulatedHand`]: one simulated Cartesian Hand behind one API, for anything that needs a hand
//! without an agent process (the orchestrator's predictor, tools, tests). It is the agent's sim
//! backend (the emulated servo bank on the real protocol, virtual time) with the agent's own
//! request path (`execute_procedure`) and moves (`release_moves`): nothing here is a copy.

use std::sync::{Arc, Mutex};

use protocol::{Jaws, ProcedureRequest};
use tasks::object::Library;
use tasks::HandConfig;

use crate::backend::{self, AnyHand};
use crate::clock::Clock;
use crate::control::{release_moves, ControlError};
use crate::request::{execute_procedure, Done, ExecError};
use crate::sim::ServoBank;

/// What a procedure came to: the world's verdict and the hand time it took.
pub type Verdict = Done;

/// Why a simulated hand could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SimHandError {
    #[error(transparent)]
    Config(#[from] tasks::ConfigError),
    #[error(transparent)]
    Control(#[from] ControlError),
}

/// A simulated hand on virtual time.
pub struct SimulatedHand {
    cfg: HandConfig,
    hand: AnyHand,
    bank: Arc<Mutex<ServoBank>>,
}

impl SimulatedHand {
    /// The hand of `cfg` (its calibration if it has one), powered but not homed.
    pub fn new(cfg: &HandConfig) -> Result<SimulatedHand, SimHandError> {
        let cal = backend::calibration(cfg)?;
        let bank = Arc::new(Mutex::new(backend::sim_bank(cfg, cal.as_ref())));
        let hand = backend::connect_sim(cfg, bank.clone())?;
        Ok(SimulatedHand {
            cfg: cfg.clone(),
            hand,
            bank,
        })
    }

    pub fn home(&mut self) -> Result<(), ControlError> {
        self.hand.home().map(|_| ())
    }

    /// Runs a procedure as an agent would (the object placed in the world the first time) and
    /// judges it from the world.
    pub fn run(&mut self, lib: &Library, req: &ProcedureRequest) -> Result<Verdict, ExecError> {
        execute_procedure(
            &mut self.hand,
            Some(&self.bank),
            &self.cfg,
            lib,
            req,
            &mut |_, _| {},
        )
    }

    /// Opens a gripper's jaws (or both): the only way to let go.
    pub fn release(&mut self, gripper: Jaws) -> Result<(), ControlError> {
        self.hand
            .execute(&release_moves(&self.cfg.spec, gripper))
            .map(|_| ())
    }

    /// The object the world says is held (lifted and not dropped).
    pub fn holding(&self) -> Option<String> {
        let b = self.bank.lock().unwrap_or_else(|e| e.into_inner());
        b.world(self.cfg.spec.first_id)
            .filter(|w| w.lifted && !w.dropped)
            .map(|w| w.spec.name.clone())
    }

    /// Hand time so far (s).
    pub fn now_s(&self) -> f64 {
        self.hand.clock().now().as_secs_f64()
    }
}
