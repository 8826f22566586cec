//! A run's heartbeat on an OS thread of its own (as ros2_control keeps its control loop apart):
//! its own publisher, zenoh's blocking API (no async runtime), no lock shared with the run's
//! other work, and a raised priority where the system allows ([`raise_priority`]). The thread
//! measures its own gaps between heartbeats: a gap longer than the agents' deadman is the only
//! evidence that this process was frozen (the agents have stopped), and a busy async runtime
//! elsewhere in the process never looks like one.
//!
//! The orchestrator's run and `hand-agent setup` use it; the agents' deadman is its other end.

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use protocol::secret::Secret;
use protocol::{self, Heartbeat, RunPhase};
use zenoh::{Session, Wait};

/// How a thread's priority was raised, if it was.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Priority {
    /// Real-time, first in first out, at this priority (1..99).
    Fifo(i32),
    /// A lower nice value than the process's.
    Nice(i32),
    /// Left as it was: the system's limits (RLIMIT_RTPRIO, RLIMIT_NICE) allow no more.
    Normal(String),
}

impl std::fmt::Display for Priority {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Priority::Fifo(p) => write!(f, "SCHED_FIFO priority {p}"),
            Priority::Nice(n) => write!(f, "nice {n}"),
            Priority::Normal(why) => write!(f, "normal priority ({why})"),
        }
    }
}

/// Raises the calling thread's priority: SCHED_FIFO at `fifo` (if given), else nice `nice`,
/// else leaves it (saying why). Linux only; elsewhere it says so.
pub fn raise_priority(fifo: Option<i32>, nice: i32) -> Priority {
    #[cfg(target_os = "linux")]
    {
        let fifo_err = match fifo {
            Some(fifo) => {
                let param = libc::sched_param {
                    sched_priority: fifo,
                };
                // SAFETY: sched_setscheduler with pid 0 changes the calling thread only;
                // `param` is a valid, initialised struct for the call's duration.
                if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
                    return Priority::Fifo(fifo);
                }
                std::io::Error::last_os_error().to_string()
            }
            None => "not asked".to_string(),
        };
        // SAFETY: gettid has no preconditions.
        let tid = unsafe { libc::syscall(libc::SYS_gettid) } as libc::id_t;
        // SAFETY: setpriority on this thread's id changes only this thread's nice value.
        if unsafe { libc::setpriority(libc::PRIO_PROCESS, tid, nice) } == 0 {
            return Priority::Nice(nice);
        }
        let nice_err = std::io::Error::last_os_error();
        Priority::Normal(format!(
            "SCHED_FIFO: {fifo_err}; nice {nice}: {nice_err}: raise RLIMIT_RTPRIO or RLIMIT_NICE \
             (limits.conf) to allow it"
        ))
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = (fifo, nice);
        Priority::Normal("not Linux".into())
    }
}

const PHASES: [RunPhase; 3] = [RunPhase::Running, RunPhase::Paused, RunPhase::Ended];

fn phase_code(p: RunPhase) -> u8 {
    PHASES.iter().position(|x| *x == p).unwrap_or(0) as u8
}

/// What the heartbeat thread saw.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct GapStats {
    pub beats: u64,
    /// Wall time between consecutive heartbeats (ms): p50, p99, max.
    pub gap_p50_ms: f64,
    pub gap_p99_ms: f64,
    pub gap_max_ms: f64,
    /// The thread's priority.
    pub priority: String,
}

struct Shared {
    phase: AtomicU8,
    /// Nanoseconds since `t0` of the last heartbeat published.
    last_beat_ns: AtomicU64,
    /// Set by the thread when it saw a gap longer than the deadman.
    frozen: Mutex<Option<String>>,
    ended: AtomicBool,
    /// Dropped without `end`: stop beating, and say nothing (the agents' deadman takes over).
    quit: AtomicBool,
    gaps_ms: Mutex<Vec<f64>>,
    priority: Mutex<String>,
    /// Nanoseconds since `t0` (plus one) of the run loop's last turn; 0: not watched.
    turned_ns: AtomicU64,
}

/// How long the run loop may go without a turn while it is watched ([`HeartbeatThread::turned`])
/// before the heartbeat stops: longer than anything the loop legitimately waits for (a command
/// fan-out's 2 s reply timeout), far shorter than a stall that leaves hands moving under an
/// orchestrator that cannot pause or abort them.
pub const LOOP_STALL: Duration = Duration::from_secs(5);

/// A run's heartbeat thread.
pub struct HeartbeatThread {
    shared: Arc<Shared>,
    t0: Instant,
    deadman: Duration,
    wake: std::sync::mpsc::Sender<()>,
    join: Option<std::thread::JoinHandle<()>>,
}

/// Why the heartbeat could not start.
#[derive(Debug, thiserror::Error)]
#[error("the heartbeat of run `{run}` could not start: {why}")]
pub struct StartError {
    pub run: String,
    pub why: String,
}

impl HeartbeatThread {
    /// Publishes run `run`'s heartbeat every `period` (and at once on a phase change) until the
    /// phase is `Ended`, which is published too. Each carries a rising `seq` and its tag under
    /// the run's `secret`. `deadman`: a gap longer than it means this process was frozen.
    pub fn spawn(
        session: &Session,
        run: &str,
        secret: Secret,
        period: Duration,
        deadman: Duration,
    ) -> Result<HeartbeatThread, StartError> {
        let err = |why: String| StartError {
            run: run.to_string(),
            why,
        };
        let publisher = session
            .declare_publisher(protocol::orchestrator_heartbeat(run))
            .wait()
            .map_err(|e| err(format!("zenoh: {e}")))?;
        let t0 = Instant::now();
        let shared = Arc::new(Shared {
            phase: AtomicU8::new(phase_code(RunPhase::Running)),
            last_beat_ns: AtomicU64::new(0),
            frozen: Mutex::new(None),
            ended: AtomicBool::new(false),
            quit: AtomicBool::new(false),
            gaps_ms: Mutex::new(vec![]),
            priority: Mutex::new(String::new()),
            turned_ns: AtomicU64::new(0),
        });
        let (wake, woken) = std::sync::mpsc::channel::<()>();
        let (sh, run_s) = (shared.clone(), run.to_string());
        let join = std::thread::Builder::new()
            .name(format!("heartbeat-{run}"))
            .spawn(move || {
                let prio = raise_priority(Some(10), -10);
                if let Priority::Normal(why) = &prio {
                    tracing::warn!("the heartbeat thread runs at normal priority: {why}");
                }
                *sh.priority.lock().unwrap_or_else(|e| e.into_inner()) = prio.to_string();
                let mut seq = 1u64;
                let mut last: Option<Instant> = None;
                loop {
                    if sh.quit.load(Ordering::SeqCst) {
                        return;
                    }
                    let p = PHASES[usize::from(sh.phase.load(Ordering::SeqCst)).min(2)];
                    // The gap is judged before this heartbeat goes out, and before the time of
                    // the last beat moves: whoever asks `frozen` after a freeze sees it.
                    let now = Instant::now();
                    if let Some(l) = last {
                        let gap = now - l;
                        sh.gaps_ms
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .push(gap.as_secs_f64() * 1000.0);
                        if gap > deadman {
                            sh.frozen
                                .lock()
                                .unwrap_or_else(|e| e.into_inner())
                                .get_or_insert(frozen_why(gap, deadman));
                        }
                    }
                    // A run loop that has stopped turning (a stall in this process: this
                    // thread itself runs) cannot pause or abort anything: the heartbeat stops,
                    // the agents' deadman holds the hands, and the loop aborts when it turns.
                    let turned = sh.turned_ns.load(Ordering::SeqCst);
                    if turned != 0 && p != RunPhase::Ended {
                        let since = now
                            .duration_since(t0)
                            .saturating_sub(Duration::from_nanos(turned - 1));
                        if since > LOOP_STALL {
                            let why = stalled_why(since);
                            tracing::error!("{why}");
                            sh.frozen
                                .lock()
                                .unwrap_or_else(|e| e.into_inner())
                                .get_or_insert(why);
                            return;
                        }
                    }
                    let hb = Heartbeat::signed(&run_s, seq, p, secret.expose());
                    seq += 1;
                    if let Err(e) = publisher.put(protocol::encode(&hb)).wait() {
                        tracing::warn!("heartbeat: {e}");
                    }
                    sh.last_beat_ns
                        .store(now.duration_since(t0).as_nanos() as u64, Ordering::SeqCst);
                    last = Some(now);
                    if p == RunPhase::Ended {
                        sh.ended.store(true, Ordering::SeqCst);
                        return;
                    }
                    // A phase change wakes the thread at once.
                    let _ = woken.recv_timeout(period);
                }
            })
            .map_err(|e| err(e.to_string()))?;
        Ok(HeartbeatThread {
            shared,
            t0,
            deadman,
            wake,
            join: Some(join),
        })
    }

    /// The run loop turned: from the first call on, a loop that does not turn for
    /// [`LOOP_STALL`] stops the heartbeat (see [`HeartbeatThread::frozen`]).
    pub fn turned(&self) {
        let ns = self.t0.elapsed().as_nanos() as u64 + 1;
        self.shared.turned_ns.store(ns, Ordering::SeqCst);
    }

    /// The run loop has ended: it is no longer watched.
    pub fn unwatch(&self) {
        self.shared.turned_ns.store(0, Ordering::SeqCst);
    }

    /// Sets the phase the next heartbeat says (at once).
    pub fn set_phase(&self, p: RunPhase) {
        self.shared.phase.store(phase_code(p), Ordering::SeqCst);
        let _ = self.wake.send(());
    }

    /// Why this process must be taken for frozen, if it must: the heartbeat thread saw a gap
    /// longer than the deadman, or has not beaten for longer than it (it has not run since a
    /// freeze), or it stopped because the watched run loop stalled for [`LOOP_STALL`]. A busy
    /// async runtime elsewhere in the process is none of these.
    pub fn frozen(&self) -> Option<String> {
        if let Some(w) = self
            .shared
            .frozen
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
        {
            return Some(w);
        }
        if self.shared.ended.load(Ordering::SeqCst) {
            return None;
        }
        let last = Duration::from_nanos(self.shared.last_beat_ns.load(Ordering::SeqCst));
        let silent = self.t0.elapsed().saturating_sub(last);
        (last > Duration::ZERO && silent > self.deadman).then(|| frozen_why(silent, self.deadman))
    }

    /// What the thread saw so far.
    pub fn stats(&self) -> GapStats {
        let mut g = self
            .shared
            .gaps_ms
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone();
        g.sort_by(f64::total_cmp);
        // No gap yet: 0 ms (the figure is a gap, and none was seen).
        let q = |p: f64| -> f64 {
            match g.is_empty() {
                true => 0.0,
                false => tasks::stats::percentile(&g, p),
            }
        };
        GapStats {
            beats: g.len() as u64 + 1,
            gap_p50_ms: q(50.0),
            gap_p99_ms: q(99.0),
            gap_max_ms: g.last().copied().unwrap_or(0.0),
            priority: self
                .shared
                .priority
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .clone(),
        }
    }

    /// Publishes `ended` and waits (at most `within`) for the thread to finish.
    pub fn end(mut self, within: Duration) -> GapStats {
        self.set_phase(RunPhase::Ended);
        let t = Instant::now();
        while !self.shared.ended.load(Ordering::SeqCst) && t.elapsed() < within {
            std::thread::sleep(Duration::from_millis(5));
        }
        if self.shared.ended.load(Ordering::SeqCst) {
            if let Some(j) = self.join.take() {
                let _ = j.join();
            }
        }
        self.stats()
    }
}

impl Drop for HeartbeatThread {
    fn drop(&mut self) {
        // A run that goes away without `end` (an unwinding panic) stops beating and never says
        // `ended`: the agents' deadman takes over, and they hold.
        self.shared.quit.store(true, Ordering::SeqCst);
        let _ = self.wake.send(());
    }
}

fn stalled_why(since: Duration) -> String {
    format!(
        "this orchestrator's run loop has not turned for {} ms (a stall in this process: its \
         heartbeat thread ran on time): the heartbeat has stopped, so the agents' deadman holds \
         every hand; the run cannot go on",
        since.as_millis()
    )
}

fn frozen_why(gap: Duration, deadman: Duration) -> String {
    format!(
        "this orchestrator's heartbeat thread did not run for {} ms (the process was frozen, \
         or the computer starved even a raised-priority thread), longer than the agents' \
         deadman ({} ms): they have stopped; the run cannot go on",
        gap.as_millis(),
        deadman.as_millis()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A zenoh session of its own: no scouting, no listener.
    fn session() -> Session {
        let c = zenoh::Config::from_json5(
            r#"{mode: "peer", listen: {endpoints: []}, scouting: {multicast: {enabled: false}}}"#,
        )
        .unwrap();
        zenoh::open(c).wait().unwrap()
    }

    #[test]
    fn a_run_loop_that_stops_turning_stops_the_heartbeat_and_is_named() {
        let s = session();
        let beats = Arc::new(AtomicU64::new(0));
        let b = beats.clone();
        let _sub = s
            .declare_subscriber(protocol::orchestrator_heartbeat("r1"))
            .callback(move |_| {
                b.fetch_add(1, Ordering::SeqCst);
            })
            .wait()
            .unwrap();
        let period = Duration::from_millis(20);
        let hb = HeartbeatThread::spawn(
            &s,
            "r1",
            Secret::new("k"),
            period,
            Duration::from_millis(300),
        )
        .unwrap();
        // A loop that turns every 50 ms is never taken for stalled.
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(1) {
            hb.turned();
            std::thread::sleep(Duration::from_millis(50));
        }
        assert_eq!(hb.frozen(), None);
        // Then it stops turning: within LOOP_STALL and a beat the heartbeat stops, and says why.
        hb.turned();
        let stalled = Instant::now();
        while hb.frozen().is_none() && stalled.elapsed() < LOOP_STALL * 2 {
            std::thread::sleep(Duration::from_millis(10));
        }
        let took = stalled.elapsed();
        let why = hb.frozen().expect("the stall is named");
        assert!(why.contains("run loop has not turned"), "{why}");
        assert!(
            took >= LOOP_STALL && took < LOOP_STALL + Duration::from_millis(500),
            "{took:?}"
        );
        let n = beats.load(Ordering::SeqCst);
        std::thread::sleep(period * 10);
        assert_eq!(
            beats.load(Ordering::SeqCst),
            n,
            "no heartbeat after the stall"
        );
        // A loop that is not watched (before its first turn, after unwatch) never stalls.
        let hb2 = HeartbeatThread::spawn(
            &s,
            "r2",
            Secret::new("k"),
            period,
            Duration::from_millis(300),
        )
        .unwrap();
        hb2.turned();
        hb2.unwatch();
        std::thread::sleep(LOOP_STALL + Duration::from_millis(300));
        assert_eq!(hb2.frozen(), None);
        let st = hb2.end(Duration::from_millis(500));
        assert!(st.beats > 100, "{st:?}");
    }
}
