//! `cell-world`: the world of one cell, as the predictor and the orchestrator step it.
//!
//! - [`mod@bench`]: the bench world: the workstation's objects with their poses, each arm's joints
//!   (its links and hand frame by forward kinematics), which hand holds what (an object taken
//!   rides with its hand), and the liquid in every vessel and pipette;
//! - [`scene`]: the cell's 3D state from that world (frames, bodies, labels) for the live page,
//!   the run record's `/tf` and `/scene`, and a refusal's picture.
//!
//! Pure computation on `arm-adapters`' kinematics and collision models and `tasks`' objects: no
//! tokio, zenoh or serial port here.

#![forbid(unsafe_code)]

pub mod bench;
pub mod scene;
