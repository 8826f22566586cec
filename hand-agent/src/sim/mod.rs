//! The simulated hand: joint physics ([`physics`]) behind a bank of emulated HLS servos that
//! speaks the real protocol bytes ([`bank`]), and the object in the hand with its mechanisms
//! ([`world`]). Shared by the in-memory bus and the pty emulator.

pub mod bank;
pub mod physics;
pub mod world;

pub use bank::{Noise, ServoBank, SimHandParams};
