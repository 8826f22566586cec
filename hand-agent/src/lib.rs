//! `hand-agent`: everything that runs one Cartesian Hand.
//!
//! The servo driver is the `feetech` crate (codec, control table, bus, serial link, scan); this
//! crate builds the hand on it:
//! - [`sim`]: the simulated hand (servo control tables and joint physics), the object world, and
//!   the in-memory link the driver runs over in simulation;
//! - [`emulator`]: the servo-bus emulator on a pseudo-terminal;
//! - [`control`]: contact-aware joint control, standing orders and homing;
//! - [`clock`]: injected time (virtual or wall clock);
//! - [`demo`]: the home-and-grasp demo sequence;
//! - [`backend`]: building a connected hand from a config (simulated or serial);
//! - [`procedure`]: running a procedure file's primitives on a hand;
//! - [`request`]: one procedure request's checks and its run to the world's verdict (below
//!   [`agent`], used by it, by [`simulated`] and by the campaigns);
//! - [`eval`]: the 35-object, N-trial evaluation judged from the simulated world;
//! - [`tune`]: finding a new object's procedure parameters in simulation from a template;
//! - [`assign`], [`jog`]: bring-up (the guided ID assignment, the jog tool's decisions);
//! - [`simulated`]: [`simulated::SimulatedHand`], one simulated hand behind one API (the sim
//!   backend with the agent's own request path) for code without an agent process;
//! - [`agent`]: the hand as a body of the shared agent runtime (`agent-runtime`).
//!
//! The feature `net` (default) brings zenoh: the agent's zenoh side and the CLI. Without it the
//! library is the hand alone; the fuzz targets build it so.

// No `unsafe`: the system calls on serial ports are the `feetech` crate's.
#![forbid(unsafe_code)]

/// `println!` that never panics, for the binaries: a closed stdout (`| head`, a dropped
/// terminal) loses the text, not the process.
#[macro_export]
macro_rules! out {
    () => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout());
    }};
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

/// [`out!`] without the newline.
#[macro_export]
macro_rules! out_part {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($t)*);
        let _ = std::io::stdout().flush();
    }};
}

/// Where the binaries look for `config/` when no `--config-dir` is given (the repository's).
pub const DEFAULT_CONFIG_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../config");

pub mod agent;
pub mod assign;
pub mod backend;

pub mod clock;
#[cfg(feature = "net")]
pub mod commander;
pub mod control;
pub mod demo;
pub mod emulator;
pub mod eval;
pub mod jog;
pub mod procedure;
pub mod progress;
pub mod request;
pub mod setup;
pub mod sim;
pub mod simulated;
pub mod tune;
