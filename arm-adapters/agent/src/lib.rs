//! `arm-agent`: one arm as a zenoh peer on the shared agent runtime (`agent-runtime`), beside
//! the hand agents, under `cartesian/v1/arm/<name>/…`. The kinematics stay in the pure
//! `arm-adapters`; this package holds what runs on the arm's computer.
//!
//! - [`backend`]: the trait a vendor backend implements (read, follow, hold, recover) and the
//!   simulated arm;
//! - [`franka`]: the Franka FR3/Panda backend (franka-rs, the FCI's 1 kHz loop on its own
//!   thread);
//! - [`check`]: `arm-agent check`, a robot's mode, errors and joints before anything moves;
//! - [`follow`]: following one timed trajectory (pure);
//! - [`actor`]: the control thread (the runtime's core, the arm's rules, the backend);
//! - [`peer`]: the static checks and `run_agent`;
//! - [`cli`]: `arm-agent run` and `check`'s command lines (also `orchestrator arm-agent run`).

#![forbid(unsafe_code)]

pub mod actor;
pub mod backend;
pub mod check;
pub mod cli;
pub mod follow;
pub mod franka;
pub mod peer;
