//! An agent's control thread as a coroutine on the simulation's virtual clock. The real control
//! loop (the hand agent's actor, unchanged) runs on an OS thread of its own, but only while the
//! simulator hands it the baton: its clock's `sleep_until` gives the baton back and blocks until
//! the simulator resumes it at that virtual time. Exactly one thread of a simulated run is ever
//! running, so a run is a function of its seed, whatever the machine's scheduling.
//!
//! A sleep that ends within [`Baton::quantum`] of the last resume, and before the next delivery
//! already known for this agent, does not give the baton back: the control loop's sub-tick
//! polling (it wakes ten times a tick while moving) then costs no thread switch. What that
//! changes is bounded and deterministic: a message created while the agent runs ahead is seen at
//! most one quantum late.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;
use std::time::Duration;

use hand_agent::clock::{Clock, SimClock};

/// What the simulator tells a parked thread.
enum Resume {
    /// Go on at this virtual time.
    At(Duration),
    /// The process is dead: unwind and end.
    Die,
}

/// The payload a killed thread unwinds with.
pub struct Killed;

/// The thread's side: its clock.
pub struct BatonClock {
    inner: SimClock,
    yield_tx: Sender<Duration>,
    resume_rx: Receiver<Resume>,
    resumed_at: Duration,
    quantum: Duration,
    /// The next delivery already known for this agent (nanoseconds; set by the simulator).
    horizon: Arc<AtomicU64>,
}

impl BatonClock {
    fn park(&mut self, t: Duration) {
        if self.yield_tx.send(t).is_err() {
            std::panic::resume_unwind(Box::new(Killed));
        }
        match self.resume_rx.recv() {
            Ok(Resume::At(now)) => {
                self.inner.sleep_until(now);
                self.resumed_at = now;
            }
            Ok(Resume::Die) | Err(_) => std::panic::resume_unwind(Box::new(Killed)),
        }
    }
}

impl Clock for BatonClock {
    fn now(&self) -> Duration {
        self.inner.now()
    }
    fn sleep_until(&mut self, t: Duration) {
        let horizon = Duration::from_nanos(self.horizon.load(Ordering::SeqCst));
        if t < self.resumed_at + self.quantum && t < horizon {
            self.inner.sleep_until(t);
            return;
        }
        self.park(t);
    }
}

/// The simulator's side of one thread.
pub struct Baton {
    resume_tx: Sender<Resume>,
    yield_rx: Receiver<Duration>,
    handle: Option<std::thread::JoinHandle<()>>,
    horizon: Arc<AtomicU64>,
    /// When the thread asked to be resumed (None: it has ended).
    pub wake: Option<Duration>,
}

impl Baton {
    /// Starts `body` on a parked thread whose clock is `clock` (the one its simulated bus
    /// reads too); it first runs when [`Baton::resume`] is called.
    pub fn spawn(
        name: &str,
        clock: SimClock,
        quantum: Duration,
        body: impl FnOnce(BatonClock) + Send + 'static,
    ) -> std::io::Result<Baton> {
        let (yield_tx, yield_rx) = channel();
        let (resume_tx, resume_rx) = channel();
        let horizon = Arc::new(AtomicU64::new(u64::MAX));
        let bc = BatonClock {
            inner: clock.clone(),
            yield_tx,
            resume_rx,
            resumed_at: clock.now(),
            quantum,
            horizon: horizon.clone(),
        };
        let handle = std::thread::Builder::new()
            .name(format!("sim-{name}"))
            .stack_size(1 << 20)
            .spawn(move || {
                let mut bc = bc;
                // Wait for the first baton.
                match bc.resume_rx.recv() {
                    Ok(Resume::At(now)) => {
                        bc.inner.sleep_until(now);
                        bc.resumed_at = now;
                    }
                    _ => return,
                }
                let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| body(bc)));
            })?;
        Ok(Baton {
            resume_tx,
            yield_rx,
            handle: Some(handle),
            horizon,
            wake: Some(clock.now()),
        })
    }

    /// Runs the thread from virtual time `now` until it sleeps again (its next wake is
    /// [`Baton::wake`]) or ends. `horizon`: the next delivery already known for it.
    pub fn resume(&mut self, now: Duration, horizon: Option<Duration>) {
        if self.wake.is_none() {
            return;
        }
        let h = horizon.map_or(u64::MAX, |h| h.as_nanos().min(u128::from(u64::MAX)) as u64);
        self.horizon.store(h, Ordering::SeqCst);
        if self.resume_tx.send(Resume::At(now)).is_err() {
            self.wake = None;
            return;
        }
        self.wake = self.yield_rx.recv().ok();
    }

    /// Ends the thread (a dead process: it unwinds and never touches its hardware model again
    /// in this run) and waits for it.
    pub fn kill(&mut self) {
        let _ = self.resume_tx.send(Resume::Die);
        // It may park again while unwinding through its own panic handlers: keep saying die.
        while self.yield_rx.recv().is_ok() {
            let _ = self.resume_tx.send(Resume::Die);
        }
        self.wake = None;
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl Drop for Baton {
    fn drop(&mut self) {
        self.kill();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thread_runs_only_between_resume_and_its_next_sleep() {
        let clock = SimClock::new();
        let log = Arc::new(std::sync::Mutex::new(vec![]));
        let l = log.clone();
        let mut b = Baton::spawn("t", clock.clone(), Duration::ZERO, move |mut c| {
            for k in 1..=3u64 {
                l.lock().unwrap().push(c.now());
                c.sleep_until(Duration::from_millis(20 * k));
            }
        })
        .unwrap();
        for _ in 0..3 {
            let t = b.wake.unwrap();
            b.resume(t, None);
        }
        assert_eq!(b.wake, Some(Duration::from_millis(60)));
        b.resume(Duration::from_millis(60), None);
        assert_eq!(b.wake, None, "the body returned");
        let l = log.lock().unwrap();
        assert_eq!(
            *l,
            [0, 20, 40].map(Duration::from_millis).to_vec(),
            "each step saw the virtual time it was resumed at"
        );
    }

    #[test]
    fn a_killed_thread_ends() {
        let mut b = Baton::spawn("t", SimClock::new(), Duration::ZERO, |mut c| loop {
            let t = c.now() + Duration::from_millis(1);
            c.sleep_until(t);
        })
        .unwrap();
        b.resume(Duration::ZERO, None);
        assert!(b.wake.is_some());
        b.kill();
        assert!(b.wake.is_none());
    }
}
