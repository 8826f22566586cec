//! An agent's control thread as a coroutine on the simulation's virtual clock. The real control
//! loop (the hand agent's actor, unchanged) runs on a stack of its own (a stackful coroutine,
//! the `generator` crate), on the simulator's own OS thread, but only while the simulator hands
//! it the baton: its clock's `sleep_until` gives the baton back (a user-space stack switch, no
//! system call) and the simulator resumes it at that virtual time. Exactly one piece of a
//! simulated run is ever running, so a run is a function of its seed, whatever the machine.
//!
//! It was an OS thread per agent, parked on channels: 20 000 thread switches a run, 38 % of the
//! CPU in the kernel. The loop's code did not change: a blocking control loop (a procedure runs
//! to its end inside one call) cannot be a step function without rewriting the procedure runner
//! as a state machine; a coroutine gives the same interleaving without that.
//!
//! A sleep that ends within the quantum (`--quantum-ms`) of the last resume, and before the next
//! delivery already known for this agent, does not give the baton back: the control loop's
//! sub-tick polling (it wakes ten times a tick while moving) then costs no switch. What that changes is
//! bounded and deterministic: a message created while the agent runs ahead is seen at most one
//! quantum late.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use generator::{Generator, Gn};
use hand_agent::clock::{Clock, SimClock};

/// What the simulator tells a parked control loop.
enum Resume {
    /// Go on at this virtual time.
    At(Duration),
    /// The process is dead: unwind and end.
    Die,
}

/// The payload a killed control loop unwinds with.
pub struct Killed;

/// Its stack, in machine words (1 MiB: what its OS thread had).
const STACK_WORDS: usize = (1 << 20) / std::mem::size_of::<usize>();

/// Gives the baton back, asking to be resumed at `t`; what the simulator says when it does.
fn park(t: Duration) -> Option<Resume> {
    // The crate's scoped `yield_` needs its scope, which a `Send` clock cannot hold; this one
    // finds the running coroutine itself (and panics outside one: a baton clock only ever runs
    // inside its coroutine).
    #[allow(deprecated)]
    generator::yield_::<Resume, Duration>(t)
}

/// The control loop's side: its clock.
pub struct BatonClock {
    inner: SimClock,
    resumed_at: Duration,
    quantum: Duration,
    /// The next delivery already known for this agent (nanoseconds; set by the simulator).
    horizon: Arc<AtomicU64>,
}

impl BatonClock {
    fn go_on(&mut self, r: Option<Resume>) {
        match r {
            Some(Resume::At(now)) => {
                self.inner.sleep_until(now);
                self.resumed_at = now;
            }
            Some(Resume::Die) | None => std::panic::resume_unwind(Box::new(Killed)),
        }
    }
}

impl Clock for BatonClock {
    fn now(&self) -> Duration {
        self.inner.now()
    }
    fn sleep_until(&mut self, t: Duration) {
        let horizon = Duration::from_nanos(self.horizon.load(Ordering::Relaxed));
        if t < self.resumed_at + self.quantum && t < horizon {
            self.inner.sleep_until(t);
            return;
        }
        let r = park(t);
        self.go_on(r);
    }
}

/// The simulator's side of one control loop.
pub struct Baton {
    co: Generator<'static, Resume, Duration>,
    horizon: Arc<AtomicU64>,
    /// When the loop asked to be resumed (None: it has ended).
    pub wake: Option<Duration>,
}

impl Baton {
    /// Makes `body` a parked coroutine whose clock is `clock` (the one its simulated bus reads
    /// too); it first runs when [`Baton::resume`] is called.
    pub fn spawn(
        clock: SimClock,
        quantum: Duration,
        body: impl FnOnce(BatonClock) + Send + 'static,
    ) -> Baton {
        let horizon = Arc::new(AtomicU64::new(u64::MAX));
        let mut bc = BatonClock {
            inner: clock.clone(),
            resumed_at: clock.now(),
            quantum,
            horizon: horizon.clone(),
        };
        let co = Gn::<Resume>::new_opt(STACK_WORDS, move || {
            // What the first resume said.
            #[allow(deprecated)]
            let first = generator::get_yield::<Resume>();
            if matches!(first, Some(Resume::At(_))) {
                bc.go_on(first);
                let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| body(bc)));
            }
            Duration::ZERO
        });
        Baton {
            co,
            horizon,
            wake: Some(clock.now()),
        }
    }

    /// Runs the loop from virtual time `now` until it sleeps again (its next wake is
    /// [`Baton::wake`]) or ends. `horizon`: the next delivery already known for it.
    pub fn resume(&mut self, now: Duration, horizon: Option<Duration>) {
        if self.wake.is_none() {
            return;
        }
        let h = horizon.map_or(u64::MAX, |h| h.as_nanos().min(u128::from(u64::MAX)) as u64);
        self.horizon.store(h, Ordering::Relaxed);
        let asked = self.co.raw_send(Some(Resume::At(now)));
        self.wake = asked.filter(|_| !self.co.is_done());
    }

    /// Ends the loop (a dead process: it unwinds and never touches its hardware model again in
    /// this run).
    pub fn kill(&mut self) {
        // It may park again while unwinding through its own panic handlers: keep saying die.
        while !self.co.is_done() {
            self.co.raw_send(Some(Resume::Die));
        }
        self.wake = None;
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
    fn a_loop_runs_only_between_resume_and_its_next_sleep() {
        let clock = SimClock::new();
        let log = Arc::new(std::sync::Mutex::new(vec![]));
        let l = log.clone();
        let mut b = Baton::spawn(clock.clone(), Duration::ZERO, move |mut c| {
            for k in 1..=3u64 {
                l.lock().unwrap().push(c.now());
                c.sleep_until(Duration::from_millis(20 * k));
            }
        });
        assert!(
            log.lock().unwrap().is_empty(),
            "nothing runs before the first resume"
        );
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
    fn a_killed_loop_ends_and_unwinds_what_it_held() {
        struct Dropped(Arc<std::sync::atomic::AtomicBool>);
        impl Drop for Dropped {
            fn drop(&mut self) {
                self.0.store(true, Ordering::SeqCst);
            }
        }
        let dropped = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let d = Dropped(dropped.clone());
        let mut b = Baton::spawn(SimClock::new(), Duration::ZERO, move |mut c| {
            let _held = d;
            loop {
                let t = c.now() + Duration::from_millis(1);
                c.sleep_until(t);
            }
        });
        b.resume(Duration::ZERO, None);
        assert!(b.wake.is_some());
        b.kill();
        assert!(b.wake.is_none());
        assert!(dropped.load(Ordering::SeqCst), "its stack was unwound");
    }

    #[test]
    fn a_loop_that_catches_its_death_and_sleeps_again_is_told_again() {
        let mut b = Baton::spawn(SimClock::new(), Duration::ZERO, move |mut c| {
            for _ in 0..3 {
                let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    let t = c.now() + Duration::from_millis(1);
                    c.sleep_until(t);
                }));
            }
        });
        b.resume(Duration::ZERO, None);
        b.kill();
        assert!(b.wake.is_none());
    }

    #[test]
    fn a_loop_that_panics_ends_and_the_simulator_goes_on() {
        // With RUST_BACKTRACE set, the panic hook walks the coroutine's own stack.
        let mut b = Baton::spawn(SimClock::new(), Duration::ZERO, move |mut c| {
            c.sleep_until(Duration::from_millis(1));
            panic!("a bug in a control loop");
        });
        b.resume(Duration::ZERO, None);
        assert_eq!(b.wake, Some(Duration::from_millis(1)));
        b.resume(Duration::from_millis(1), None);
        assert_eq!(b.wake, None, "the loop ended");
    }

    #[test]
    fn a_loop_never_resumed_is_dropped_without_running() {
        let ran = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let r = ran.clone();
        let b = Baton::spawn(SimClock::new(), Duration::ZERO, move |_| {
            r.store(true, Ordering::SeqCst);
        });
        drop(b);
        assert!(!ran.load(Ordering::SeqCst));
    }
}
