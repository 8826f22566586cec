//! A driver for Feetech serial-bus servos (the SCS/STS/HLS protocol family): the HL-3915 of the
//! Cartesian Hand and the STS3215 of common open-source arms.
//!
//! The layers, each usable alone:
//! - [`codec`]: packet framing and decoding, sans-IO (bytes in, frames out; never panics);
//! - [`table`]: the control table's addresses, sign-magnitude values, the status byte's faults;
//! - [`model`]: what differs between servo models, as data;
//! - [`bus`]: transactions with retries and per-ID silence over any [`Link`] that moves bytes
//!   ([`FeetechBus`], behind the [`ServoBus`] trait);
//! - [`serial`]: a serial device as a [`Link`] ([`SerialLink`]), and [`lowlat`]: lowering a
//!   USB adapter's latency (the FTDI timer, `ASYNC_LOW_LATENCY`);
//! - [`scan`]: who answers on a bus, and changing a servo's ID safely.
//!
//! ```no_run
//! use std::time::Duration;
//! use feetech::{FeetechBus, SerialLink};
//!
//! let link = SerialLink::open_adapter("/dev/ttyUSB0", 1_000_000)?;
//! let mut bus = FeetechBus::new(link, Duration::from_millis(10), 2);
//! for found in feetech::scan::scan(&mut bus, 0..=20, feetech::scan::LISTEN, None)? {
//!     println!("ID {}: {:?}", found.id, found.model);
//! }
//! # Ok::<(), feetech::BusError>(())
//! ```

// `unsafe` only in the modules allowed it below (system calls on the port), each block with a
// SAFETY line.
#![deny(unsafe_code)]

pub mod bus;
pub mod codec;
#[allow(unsafe_code)]
pub mod lowlat;
pub mod model;
pub mod scan;
#[allow(unsafe_code)]
pub mod serial;
pub mod table;

pub use bus::{BusError, BusStats, Census, FeetechBus, Link, SerialBus, ServoBus};
pub use codec::{Frame, FrameDecoder, Instruction, Status, BROADCAST};
pub use model::Model;
pub use serial::SerialLink;
pub use table::{addr, Fault, Faults, Feedback};

/// The README's examples compile (they are doc tests).
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
mod readme {}
