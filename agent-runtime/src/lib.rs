//! `agent-runtime`: what every agent of the cell runs, whatever its body (a hand, an arm).
//!
//! - [`supervisor`]: the pure state machine that owns an agent's safety rules (what is refused,
//!   the deadman, the e-stop latch, pause, faults, run ownership), generic over the body's
//!   commands;
//! - [`actor`]: the control thread's mailbox and [`actor::Core`] (the supervisor plus the
//!   tick's bookkeeping), which a body's control loop drives;
//! - [`log`]: the bounded event log served at `…/events?since=N`;
//! - [`latch`]: the e-stop latch kept in a file across a restart;
//! - [`wire`]: what differs between the bodies' messages ([`wire::HandWire`], [`wire::ArmWire`]);
//! - `peer` (feature `net`): the zenoh side of an agent, [`peer::serve`];
//! - `net` (feature `net`): zenoh session settings of a deployment's roles (TLS, access control);
//! - `client` (feature `net`): one command to any agent and its reply;
//! - `settings` (feature `net`): an agent's zenoh flags, and its settings from the flags and
//!   its deployment;
//! - `sub` (feature `net`): the one way to take wire messages off a subscriber, counting and
//!   logging what is dropped;
//! - `process` (feature `net`): an agent process's runtime and the signals that end it;
//! - `heartbeat` (feature `net`): a run's heartbeat on its own thread, and raising a thread's
//!   priority.
//!
//! A body implements its control loop and its job runner; everything a body does not decide is
//! here once. See ARCHITECTURE.md, "One agent runtime, two bodies".

// `unsafe` only in the modules allowed it below (system calls), each block with a SAFETY line.
#![deny(unsafe_code)]

pub mod actor;
pub mod latch;
pub mod log;
pub mod supervisor;
pub mod wire;

#[cfg(feature = "net")]
pub mod client;
#[cfg(feature = "net")]
#[allow(unsafe_code)]
pub mod heartbeat;
#[cfg(feature = "net")]
pub mod net;
#[cfg(feature = "net")]
pub mod peer;
#[cfg(feature = "net")]
pub mod process;
#[cfg(feature = "net")]
pub mod settings;
#[cfg(feature = "net")]
pub mod sub;
