//! The simulated bus: Feetech's [`FeetechBus`] over an in-memory link into a [`ServoBank`]
//! stepped to a virtual clock, so the driver's real protocol code runs against the simulated
//! hand with no device and no wall clock.

use std::io;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use feetech::{FeetechBus, Link};

use crate::clock::{Clock, SimClock};
use crate::sim::ServoBank;

/// The simulated bus: in memory, virtual time.
pub type SimBus = FeetechBus<MemoryLink>;

/// The in-memory link: bytes go straight into a [`ServoBank`] stepped to the virtual clock.
pub struct MemoryLink {
    bank: Arc<Mutex<ServoBank>>,
    clock: SimClock,
    pending: Vec<u8>,
}

impl MemoryLink {
    pub fn new(bank: Arc<Mutex<ServoBank>>, clock: SimClock) -> Self {
        MemoryLink {
            bank,
            clock,
            pending: Vec::new(),
        }
    }
}

impl Link for MemoryLink {
    fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
        let mut bank = self.bank.lock().expect("bank lock");
        bank.advance_to(self.clock.now().as_secs_f64());
        let out = bank.handle_bytes(bytes);
        self.pending.extend_from_slice(&out);
        Ok(())
    }
    fn recv(&mut self, buf: &mut [u8], _timeout: Duration) -> io::Result<usize> {
        let n = self.pending.len().min(buf.len());
        buf[..n].copy_from_slice(&self.pending[..n]);
        self.pending.drain(..n);
        Ok(n)
    }
    fn flush_input(&mut self) -> io::Result<()> {
        self.pending.clear();
        Ok(())
    }
    fn name(&self) -> String {
        "memory".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{Noise, SimHandParams};
    use feetech::{addr, BusError, FeetechBus, ServoBus};
    use std::time::Duration;

    fn sim(noise: Noise) -> (SimBus, Arc<Mutex<ServoBank>>) {
        let spec = tasks::HandConfig::load(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/hands/left.toml"
        ))
        .unwrap()
        .spec;
        let mut bank = ServoBank::new();
        bank.add_hand(&SimHandParams::from_spec(&spec, [2048; 7]));
        bank.noise = noise;
        let bank = Arc::new(Mutex::new(bank));
        let bus = FeetechBus::new(
            MemoryLink::new(bank.clone(), SimClock::new()),
            Duration::from_millis(10),
            2,
        );
        (bus, bank)
    }

    #[test]
    fn garbage_and_bad_checksums_are_dropped_and_retried() {
        let (mut bus, _) = sim(Noise {
            corrupt_every: 3,
            garbage_every: 2,
            ..Default::default()
        });
        let ids: Vec<u8> = (0..7).collect();
        for _ in 0..20 {
            let r = bus.sync_read(addr::PRESENT_POSITION, 6, &ids).unwrap();
            assert!(r.iter().all(Option::is_some));
        }
        let s = bus.stats();
        assert!(
            s.retries > 0 && s.bad_checksums > 0 && s.garbage_bytes > 0,
            "{s:?}"
        );
    }

    #[test]
    fn a_silent_servo_is_reported_by_id() {
        let (mut bus, bank) = sim(Noise::default());
        bank.lock().unwrap().servo_mut(4).unwrap().silent = true;
        match bus.ping(4) {
            Err(BusError::Silent { ids, attempts }) => assert_eq!((ids, attempts), (vec![4], 3)),
            other => panic!("{other:?}"),
        }
        let r = bus
            .sync_read(addr::PRESENT_POSITION, 6, &[3, 4, 5])
            .unwrap();
        assert!(r[0].is_some() && r[1].is_none() && r[2].is_some());
        assert!(!bus.probe(4).unwrap() && bus.probe(5).unwrap());
    }
}
