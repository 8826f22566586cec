//! `tasks`: the pure core of the Cartesian Hand stack.
//!
//! Everything here is plain data and arithmetic: the hand model (joints, travel, speed and effort
//! limits, the constant fingertip Jacobian of the paper), the primitive vocabulary of Table II,
//! procedures as data, the object library of Table I, and the configuration files with error
//! messages that name the file, line and field. This crate never touches tokio, zenoh or a
//! serial port; it may read a file when asked to load one. See `ARCHITECTURE.md`.

#![forbid(unsafe_code)]

pub mod config;
pub mod figure;
pub mod fingerprint;
pub mod formula;
pub mod hand;
pub mod liquid;
pub mod name;
pub mod object;
pub mod part;
pub mod primitive;
pub mod procedure;
pub mod stats;
pub mod urdf;

pub use config::{Calibration, ConfigError, HandConfig};
pub use hand::{HandError, HandSpec, Joint, JointRole, JOINT_COUNT};
