//! `arm-adapters`: the arms that carry Cartesian Hands, swapped by config.
//!
//! - [`embodiment`]: arms from `config/embodiments/*.toml` (modified DH or joint lists, limits,
//!   base, flange-to-hand mount, home, the hand agent on each arm);
//! - [`kinematics`]: forward kinematics, Jacobian, joint-limit-aware multi-seed IK, reach checks,
//!   velocity-limited joint trajectories (nalgebra);
//! - [`workstation`]: holders in the workstation frame, approach plans (pre-grasp, grasp, lift)
//!   and two-hand relative poses;
//! - [`collision`]: capsule models, contacts with the bench, fixed bodies and the other arm, and a
//!   conservative sweep along timed trajectories;
//! - [`path`]: collision-free joint paths around the fixed world (straight when free, else
//!   RRT-Connect and shortcutting);
//! - [`pose`]: poses in config files and in output; [`shape`]: capsules and an arm's geometry;
//! - [`trajectory`]: timed joint trajectories (waypoints with times) as an arm follows them,
//!   checked against the arm's position, velocity, acceleration and jerk limits.
//!
//! The world these arms work in (objects, holdings, liquid, the 3D scene) is the sibling crate
//! `cell-world`. Pure computation plus file loading: no tokio, zenoh or serial port here. The arm agent (what
//! runs on an arm's computer: its backends and its zenoh side) is the sibling package
//! `arm-agent` in `arm-adapters/agent/`.

#![forbid(unsafe_code)]

pub mod collision;
pub mod embodiment;
pub mod kinematics;
pub mod path;
pub mod pose;
pub mod shape;
pub mod trajectory;
pub mod workstation;

pub use embodiment::{Arm, Embodiment};
pub use kinematics::{Chain, IkError, IkOptions, IkSolution, JointTrajectory};
