//! `tasks`: the pure core of the Cartesian Hand stack.
//!
//! Everything here is plain data and arithmetic: the hand model (joints, travel, speed and effort
//! limits, the constant fingertip Jacobian of the paper), and the hand configuration files with
//! error messages that name the file, line and field. This crate never touches tokio, zenoh or a
//! serial port; it may read a file when asked to load one. See `ARCHITECTURE.md`.

pub mod config;
pub mod hand;

pub use config::{Calibration, ConfigError, HandConfig};
pub use hand::{HandError, HandSpec, Joint, JointRole, JOINT_COUNT};
