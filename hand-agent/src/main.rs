//! `hand-agent`: the command line of one Cartesian Hand.
//!
//! - `hand-agent demo [--bus sim|pty]`: home the hand, close both grippers on two objects and
//!   print what it felt (contact positions, widths, hold forces, bus figures);
//! - `hand-agent emulate --link PATH`: play seven HLS servos on a pseudo-terminal until killed;
//! - `hand-agent model`: print the hand model (joints, Jacobian, workspace, rack force).

// `unsafe` only in the modules allowed it below (system calls), each block with a SAFETY line.
#![deny(unsafe_code)]

#[macro_use]
extern crate hand_agent;

#[allow(unsafe_code)]
mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
