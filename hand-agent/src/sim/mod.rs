//! The simulated hand: joint physics ([`physics`]) behind a bank of emulated HLS servos that
//! speaks the real protocol bytes ([`bank`]), and the object in the hand with its mechanisms
//! ([`world`]), which says why a part did not get where the task needed it ([`diagnosis`]).
//! Shared by the in-memory bus and the pty emulator.

pub mod bank;
pub mod diagnosis;
pub mod physics;
pub mod world;

pub use bank::{Noise, ServoBank, SimHandParams};
