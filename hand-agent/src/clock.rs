//! Injected time. The controller asks a [`Clock`] for the time and to wait; [`SimClock`] is
//! virtual (waiting just moves time forward, so simulated runs go as fast as the CPU allows),
//! [`WallClock`] is real time for the emulator and real hardware.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

pub trait Clock: Send {
    /// Time since the clock's origin.
    fn now(&self) -> Duration;
    /// Blocks (or, for virtual time, jumps) until `t`.
    fn sleep_until(&mut self, t: Duration);
}

/// Virtual time, shared by clones (the controller and the simulated bus read the same clock).
#[derive(Debug, Clone, Default)]
pub struct SimClock(Arc<AtomicU64>);

impl SimClock {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn advance(&self, d: Duration) {
        self.0.fetch_add(d.as_nanos() as u64, Ordering::SeqCst);
    }
}

impl Clock for SimClock {
    fn now(&self) -> Duration {
        Duration::from_nanos(self.0.load(Ordering::SeqCst))
    }
    fn sleep_until(&mut self, t: Duration) {
        self.0.fetch_max(t.as_nanos() as u64, Ordering::SeqCst);
    }
}

/// Real time from the moment of creation.
#[derive(Debug, Clone)]
pub struct WallClock(Instant);

impl WallClock {
    pub fn new() -> Self {
        WallClock(Instant::now())
    }
}

impl Default for WallClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for WallClock {
    fn now(&self) -> Duration {
        self.0.elapsed()
    }
    fn sleep_until(&mut self, t: Duration) {
        let now = self.now();
        if t > now {
            std::thread::sleep(t - now);
        }
    }
}

/// Virtual time paced against the wall clock at `scale` x real time (infinity: unpaced). The
/// simulated bus reads the inner [`SimClock`], so physics and control share one timeline, and a
/// remote observer sees hand time advance at `scale` x its own.
#[derive(Debug, Clone)]
pub struct PacedClock {
    pub inner: SimClock,
    start: Instant,
    scale: f64,
}

impl PacedClock {
    pub fn new(inner: SimClock, scale: f64) -> Self {
        PacedClock {
            inner,
            start: Instant::now(),
            scale,
        }
    }
}

impl Clock for PacedClock {
    fn now(&self) -> Duration {
        self.inner.now()
    }
    fn sleep_until(&mut self, t: Duration) {
        if self.scale.is_finite() && self.scale > 0.0 {
            let wall = self.start + Duration::from_secs_f64(t.as_secs_f64() / self.scale);
            let now = Instant::now();
            if wall > now {
                std::thread::sleep(wall - now);
            }
        }
        self.inner.sleep_until(t);
    }
}
