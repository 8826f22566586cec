//! Building a connected [`Hand`] from a hand config: on the simulated bus (virtual time), or on a
//! serial device (the emulator's pty or the real hand's adapter, wall-clock time).

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tasks::config::BackendKind;
use tasks::{Calibration, HandConfig, JOINT_COUNT};

use crate::clock::{Clock, SimClock, WallClock};
use crate::control::{ControlError, Hand};
use crate::sim::MemoryLink;
use crate::sim::{ServoBank, SimHandParams};
use feetech::{FeetechBus, SerialLink, ServoBus};

/// A hand over whichever bus and clock the config chose.
pub type AnyHand = Hand<Box<dyn ServoBus>, Box<dyn Clock>>;

impl Clock for Box<dyn Clock> {
    fn now(&self) -> Duration {
        (**self).now()
    }
    fn sleep_until(&mut self, t: Duration) {
        (**self).sleep_until(t)
    }
}

/// The calibration of a hand config, if its file exists and parses.
pub fn calibration(cfg: &HandConfig) -> Result<Option<Calibration>, tasks::ConfigError> {
    if cfg.calibration_file.exists() {
        Calibration::load(&cfg.calibration_file).map(Some)
    } else {
        Ok(None)
    }
}

/// The simulated hand's true zeros: the calibration's, as if the real hand were copied.
pub fn sim_params(cfg: &HandConfig, cal: Option<&Calibration>) -> SimHandParams {
    let zero = cal.map_or([2048; JOINT_COUNT], |c| c.zero_counts);
    SimHandParams::from_spec(&cfg.spec, zero)
}

/// A bank holding one simulated copy of the configured hand.
pub fn sim_bank(cfg: &HandConfig, cal: Option<&Calibration>) -> ServoBank {
    let mut bank = ServoBank::new();
    bank.add_hand(&sim_params(cfg, cal));
    bank
}

/// Connects to a bank on the in-memory bus with a virtual clock.
pub fn connect_sim(cfg: &HandConfig, bank: Arc<Mutex<ServoBank>>) -> Result<AnyHand, ControlError> {
    let clock = SimClock::new();
    connect_sim_clocked(cfg, bank, clock.clone(), Box::new(clock))
}

/// Connects to a bank on the in-memory bus whose time is `sim`, with the controller waiting on
/// `clock` (which must keep `sim`'s time: a paced clock, or a simulator's coroutine clock).
pub fn connect_sim_clocked(
    cfg: &HandConfig,
    bank: Arc<Mutex<ServoBank>>,
    sim: SimClock,
    clock: Box<dyn Clock>,
) -> Result<AnyHand, ControlError> {
    let b = &cfg.spec.bus;
    let bus = FeetechBus::new(
        MemoryLink::new(bank, sim),
        Duration::from_millis(b.timeout_ms),
        b.retries,
    );
    let cal = calibration(cfg)?;
    Hand::connect(
        cfg.spec.clone(),
        cal,
        Box::new(bus),
        clock,
        BackendKind::Simulated,
    )
}

/// Connects over a serial device on the wall clock.
pub fn connect_serial(
    cfg: &HandConfig,
    port: &Path,
    backend: BackendKind,
) -> Result<AnyHand, ControlError> {
    let b = &cfg.spec.bus;
    let path = port.to_string_lossy();
    // Only a real adapter has latency to lower (the emulator's pty has none, and its sysfs is
    // not an adapter's).
    let link = match backend {
        BackendKind::Hardware => SerialLink::open_adapter(&path, b.baud)?,
        BackendKind::Emulated | BackendKind::Simulated => SerialLink::open(&path, b.baud)?,
    };
    let bus = FeetechBus::new(link, Duration::from_millis(b.timeout_ms), b.retries);
    let cal = calibration(cfg)?;
    Hand::connect(
        cfg.spec.clone(),
        cal,
        Box::new(bus),
        Box::new(WallClock::new()),
        backend,
    )
}
