//! The control thread's half of the runtime, shared by every body: its mailbox ([`Msg`]), what
//! it says ([`Out`]), and [`Core`], the supervisor with the mailbox and the tick's bookkeeping.
//!
//! A body's control loop (the hand's servo tick, the arm's trajectory tick) calls
//! [`Core::tick`] once per tick before it writes to its hardware: the mailbox is drained there,
//! the deadman checked, and [`Core::take_hold`] says whether the write must be a hold. Between
//! ticks, [`Core::urgent`] says whether something that must stop the body now has arrived (an
//! e-stop, a stop, a lost run, a shutdown). Commands are answered from the tick, with the state
//! last published. [`run_thread`] runs the loop so that a panic or an error ends in
//! [`Out::Ended`] (the process exits non-zero), never in silence.

use std::any::Any;
use std::collections::VecDeque;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::mpsc::{Receiver, Sender, TryRecvError};
use std::time::Duration;

use protocol::{EStop, Event, Heartbeat, ToAgent};

use crate::supervisor::{
    Action, AgentCommand, Class, Clean, Input, JobEnd, Settings, StepGate, Supervisor, Trouble,
};

/// Everything that reaches a control thread.
#[derive(Debug)]
pub enum Msg<C, S> {
    /// A command that passed the static checks; the answer goes back on `reply`.
    Command {
        msg: ToAgent<C>,
        reply: tokio::sync::oneshot::Sender<Answer<S>>,
    },
    Heartbeat(Heartbeat),
    /// An orchestrator run's liveliness token went away.
    RunGone(String),
    EStop(EStop),
    /// Progress of the job this thread is running (posted by its own runner).
    Progress {
        id: String,
        event: Event,
    },
    /// Stop (grasps kept), end the thread.
    Shutdown,
}

/// The control thread's answer to a command, with its state when it answered.
#[derive(Debug, Clone)]
pub struct Answer<S> {
    pub result: Result<(), String>,
    pub state: S,
}

/// Everything a control thread says.
#[derive(Debug, Clone)]
pub enum Out<S> {
    /// After every tick.
    State(Box<S>),
    /// Stamped with a sequence number and the body's time by the publisher.
    Event { id: Option<String>, event: Event },
    /// The thread has ended (the process must exit; non-zero unless asked to shut down).
    Ended { fatal: bool, why: String },
    /// The e-stop latch changed (see [`Action::Latch`]): keep it for a restarted process.
    Latch(Option<String>),
}

/// Ticks over which the control tick's jitter is reported.
const JITTER_WINDOW: usize = 500;

/// Panics in a row after which a control thread gives up (the process exits non-zero).
pub use crate::supervisor::MAX_PANICS;

/// A mailbox: the sender (for the zenoh side and the thread's own job runner) and the receiver.
pub type Mailbox<C, S> = (Sender<Msg<C, S>>, Receiver<Msg<C, S>>);

/// The supervisor, the mailbox and the tick's bookkeeping of one control thread.
pub struct Core<C, S> {
    pub sup: Supervisor<C>,
    inbox: Receiver<Msg<C, S>>,
    /// Messages taken from the inbox between ticks (to see whether one is urgent), handled at
    /// the next tick before the inbox.
    early: VecDeque<Msg<C, S>>,
    out: Sender<Out<S>>,
    wall: Box<dyn Fn() -> Duration + Send>,
    self_tx: Sender<Msg<C, S>>,
    /// The state last published (what replies carry).
    pub state: S,
    hold: Option<String>,
    /// Asked to end (a shutdown, or the mailbox closed): hold and return.
    pub shutdown: bool,
    /// Why the control thread cannot go on (the supervisor said so), once said.
    fatal: Option<String>,
    /// The job's current step (a procedure's `file:line`), from its progress.
    pub step: Option<String>,
    last_tick: Option<Duration>,
    intervals: VecDeque<f64>,
}

impl<C: AgentCommand, S: Clone> Core<C, S> {
    pub fn new(
        settings: Settings,
        (self_tx, inbox): Mailbox<C, S>,
        out: Sender<Out<S>>,
        wall: Box<dyn Fn() -> Duration + Send>,
        initial: S,
    ) -> Self {
        Core {
            sup: Supervisor::new(settings),
            inbox,
            early: VecDeque::new(),
            out,
            wall,
            self_tx,
            state: initial,
            hold: None,
            shutdown: false,
            fatal: None,
            step: None,
            last_tick: None,
            intervals: VecDeque::new(),
        }
    }

    /// Wall time (the deadman's clock), injected.
    pub fn now(&self) -> Duration {
        (self.wall)()
    }

    /// A sender into this thread's own mailbox, for its job runner's progress.
    pub fn sender(&self) -> Sender<Msg<C, S>> {
        self.self_tx.clone()
    }

    fn apply(
        &mut self,
        actions: Vec<Action>,
        reply: Option<tokio::sync::oneshot::Sender<Answer<S>>>,
    ) {
        let mut reply = reply;
        for a in actions {
            match a {
                Action::Reply { result, .. } => {
                    if let Some(tx) = reply.take() {
                        let _ = tx.send(Answer {
                            result,
                            state: self.state.clone(),
                        });
                    }
                }
                Action::Hold(why) => {
                    self.hold.get_or_insert(why);
                }
                Action::Event(id, event) => self.emit(id, event),
                Action::End(why) => {
                    self.hold.get_or_insert(why.clone());
                    self.fatal.get_or_insert(why);
                }
                Action::Latch(l) => {
                    let _ = self.out.send(Out::Latch(l));
                }
            }
        }
    }

    pub fn emit(&self, id: Option<String>, event: Event) {
        let _ = self.out.send(Out::Event { id, event });
    }

    /// Hands one input to the supervisor and carries out what it says.
    pub fn handle(&mut self, input: Input<C>) {
        let now = self.now();
        let acts = self.sup.handle(input, now);
        self.apply(acts, None);
    }

    /// A control tick went wrong: the supervisor decides. `Err` (with why): the control thread
    /// cannot go on; the body writes its hold and ends.
    pub fn trouble(&mut self, t: Trouble) -> Result<(), String> {
        self.handle(Input::Trouble(t));
        match &self.fatal {
            Some(why) => Err(why.clone()),
            None => Ok(()),
        }
    }

    /// A control tick went right.
    pub fn clean(&mut self, c: Clean) {
        self.handle(Input::Clean(c));
    }

    /// Between ticks: takes what arrived; true if any of it must stop the body now (an
    /// e-stop, a stop command, a run gone, a shutdown).
    pub fn urgent(&mut self) -> bool {
        while let Ok(m) = self.inbox.try_recv() {
            self.early.push_back(m);
        }
        self.early.iter().any(|m| match m {
            Msg::EStop(_) | Msg::RunGone(_) | Msg::Shutdown => true,
            Msg::Command { msg, .. } => msg.command.class() == Class::Stop,
            _ => false,
        })
    }

    /// Between ticks, for up to `timeout` (wall): handles each message as it arrives (a command
    /// is answered at once, not at the next tick). Returns early, true, if one of them asks for
    /// a hold now (an e-stop, a stop, a lost run, a shutdown): the caller ticks at once.
    pub fn wait(&mut self, timeout: Duration) -> bool {
        let end = self.now() + timeout;
        loop {
            let left = end.saturating_sub(self.now());
            if left.is_zero() {
                return false;
            }
            match self.inbox.recv_timeout(left) {
                Ok(m) => {
                    self.early.push_back(m);
                    self.drain();
                    if self.hold.is_some() || self.shutdown {
                        return true;
                    }
                }
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => return false,
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                    self.shutdown = true;
                    self.hold.get_or_insert("agent shutting down".into());
                    return true;
                }
            }
        }
    }

    /// Handles everything in the mailbox.
    pub fn drain(&mut self) {
        loop {
            let m = match self
                .early
                .pop_front()
                .map(Ok)
                .unwrap_or_else(|| self.inbox.try_recv())
            {
                Ok(m) => m,
                Err(TryRecvError::Empty) => return,
                Err(TryRecvError::Disconnected) => {
                    self.shutdown = true;
                    self.hold.get_or_insert("agent shutting down".into());
                    return;
                }
            };
            match m {
                Msg::Command { msg, reply } => {
                    let now = self.now();
                    let acts = self.sup.handle(Input::Command(msg), now);
                    self.apply(acts, Some(reply));
                }
                Msg::Heartbeat(h) => self.handle(Input::Heartbeat(h)),
                Msg::RunGone(r) => self.handle(Input::RunGone(r)),
                Msg::EStop(e) => self.handle(Input::EStop(e)),
                Msg::Progress { id, event } => {
                    if let Event::StepStarted { step } = &event {
                        self.step = Some(step.clone());
                    }
                    self.emit(Some(id), event);
                }
                Msg::Shutdown => {
                    self.shutdown = true;
                    self.hold.get_or_insert("agent shutting down".into());
                }
            }
        }
    }

    /// The start of a control tick: measures its interval, drains the mailbox, checks the
    /// deadman. Then the body builds and [`publish`](Core::publish)es its state, and writes a
    /// hold if [`take_hold`](Core::take_hold) says so.
    pub fn tick(&mut self) {
        let now = self.now();
        if let Some(l) = self.last_tick.replace(now) {
            self.intervals
                .push_back(now.saturating_sub(l).as_secs_f64() * 1000.0);
            while self.intervals.len() > JITTER_WINDOW {
                self.intervals.pop_front();
            }
        }
        self.drain();
        self.handle(Input::Tick);
    }

    /// Whether the body must hold now (and why), once.
    pub fn take_hold(&mut self) -> Option<String> {
        self.hold.take()
    }

    /// At a step boundary: hold while paused.
    pub fn gate(&mut self) -> StepGate {
        let (g, acts) = self.sup.gate();
        self.apply(acts, None);
        g
    }

    /// Publishes the body's state (and keeps it for replies).
    pub fn publish(&mut self, state: S) {
        self.state = state.clone();
        let _ = self.out.send(Out::State(Box::new(state)));
    }

    /// The control tick's jitter: p99 − p50 of the wall time between its last ticks (ms).
    pub fn jitter_ms(&self) -> f64 {
        let v = &self.intervals;
        if v.len() < 10 {
            return 0.0;
        }
        let s: Vec<f64> = v.iter().copied().collect();
        let s = tasks::stats::sorted(&s);
        tasks::stats::percentile(&s, 99.0) - tasks::stats::percentile(&s, 50.0)
    }

    /// The run the state names: the one served, or while stopped the one that was stopped
    /// (it is never served again).
    pub fn state_run(&self) -> Option<String> {
        self.sup
            .run()
            .or(match self.sup.activity() {
                protocol::Activity::Stopped => self.sup.last_stopped_run(),
                _ => None,
            })
            .map(str::to_string)
    }

    /// Wall milliseconds since the served run's last heartbeat.
    pub fn heartbeat_age_ms(&self) -> Option<f64> {
        self.sup
            .heartbeat_age(self.now())
            .map(|d| d.as_secs_f64() * 1000.0)
    }

    /// A job ran (or was stopped before it began): says how it ended, and tells the supervisor.
    /// `r` is the job's own outcome: its final event, or why it failed.
    pub fn end_job(&mut self, id: String, r: JobOutcome) {
        let stop = self.sup.stop_reason().map(str::to_string);
        let cause = self.sup.stop_cause().unwrap_or_default();
        let (end, event) = match r {
            JobOutcome::Done(ev) => (JobEnd::Finished, ev),
            JobOutcome::Failed(why) => match stop {
                Some(s) => (JobEnd::Stopped, Event::Stopped { reason: s, cause }),
                None => (JobEnd::Failed(why.clone()), Event::Failed { reason: why }),
            },
            JobOutcome::Panicked(why) => {
                (JobEnd::Failed(why.clone()), Event::Failed { reason: why })
            }
        };
        self.emit(Some(id), event);
        self.handle(Input::JobEnded(end));
    }
}

/// How a job's own run ended, before the supervisor hears of it.
#[derive(Debug, Clone, PartialEq)]
pub enum JobOutcome {
    /// It ran to its end; its final event (`finished`).
    Done(Event),
    /// It stopped early (stopped on request, or an error).
    Failed(String),
    /// It panicked (the body has written a hold).
    Panicked(String),
}

/// The text of a caught panic.
pub fn panic_text(p: &(dyn Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic".into())
}

/// Runs a control thread's body: its end, an error or a panic becomes [`Out::Ended`].
pub fn run_thread<S, E: std::fmt::Display>(
    out: Sender<Out<S>>,
    body: impl FnOnce() -> Result<(), E>,
) {
    let (fatal, why) = match catch_unwind(AssertUnwindSafe(body)) {
        Ok(Ok(())) => (false, "shut down".to_string()),
        Ok(Err(e)) => (true, e.to_string()),
        Err(p) => (
            true,
            format!("control thread panicked: {}", panic_text(&*p)),
        ),
    };
    let _ = out.send(Out::Ended { fatal, why });
}
