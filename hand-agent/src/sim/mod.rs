//! The simulated hand: joint physics ([`physics`]) behind a bank of emulated HLS servos that
//! speaks the real protocol bytes ([`bank`]), and the object in the hand with its mechanisms
//! ([`world`]), which says why a part did not get where the task needed it ([`diagnosis`]);
//! [`wire`] times the bytes on a half-duplex bus for the emulator's `--pace wire`.
//! Shared by the in-memory bus ([`link`]) and the pty emulator. The one API over all of it for
//! code without an agent process is [`crate::simulated::SimulatedHand`], a layer above.

pub mod bank;
pub mod diagnosis;
pub mod link;
pub mod physics;
pub mod wire;
pub mod world;

pub use bank::{Noise, Reply, ServoBank, SimHandParams};
pub use link::{MemoryLink, SimBus};
