//! The agent's supervisor: a pure state machine (no I/O, no clock, no threads) that decides what
//! an agent (a hand's or an arm's) does with each input, in the quinn-proto style: the control
//! thread feeds it [`Input`]s with the current wall time and carries out the [`Action`]s it
//! returns. It is generic over the body's commands ([`AgentCommand`]): what it needs to know of
//! one is its [`Class`], and what the body refuses while it holds an object.
//!
//! It owns the agent's safety rules:
//! - a motion command is refused while starting or homing (`busy: homing`), while another
//!   command runs, under a latched e-stop or a fault, for a run that was stopped, for another run
//!   while a live run holds the body, and (a hand) for another object while one is held;
//! - a run whose heartbeat is silent for the deadman, or whose liveliness goes away, stops the
//!   hand (grasps kept) and is never served again: nothing resumes when heartbeats come back;
//! - an e-stop latches: motion is refused until `reset`, and `reset` is refused while the e-stop
//!   is still being published;
//! - a stop of any kind is a hold at the servos (the control thread writes it within the tick):
//!   only an explicit `release` command opens a jaw;
//! - a run's command is obeyed once (a replayed copy is refused), and a run whose heartbeat says
//!   it ended stops the command of it that still runs;
//! - a body's [`Trouble`] is a fault, except hardware silent for `dead_after` or [`MAX_PANICS`]
//!   panics in a row, which end the control thread ([`Action::End`]: the process exits);
//! - where nothing measures the grasp (hardware), a command run to its end says what is held
//!   ([`AgentCommand::after_done`]).

use std::collections::VecDeque;
use std::time::Duration;

use protocol::arm::ArmCommand;
use protocol::{Activity, Command, EStop, Event, Heartbeat, RunPhase, StopCause, ToAgent};

/// What the supervisor needs to know of a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Class {
    Status,
    Hold,
    Stop,
    Pause,
    Resume,
    Reset,
    /// Anything that moves the body (refused under an e-stop, a fault, another run's hold).
    Motion,
}

/// What a command that ran to its end did to what the body holds, where nothing measures it
/// (hardware has no world to ask).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AfterDone {
    /// Nothing changed.
    Keeps,
    /// It opened every jaw: the body holds nothing.
    Opens,
    /// It ends holding this object (every procedure ends holding).
    Holds(String),
}

/// A body's commands, as the supervisor sees them.
pub trait AgentCommand: Clone + PartialEq + std::fmt::Debug {
    fn class(&self) -> Class;
    /// Why this motion is refused while the body holds `held` (`force`: the sender means it).
    fn refuse_holding(&self, body: &str, held: &str, force: bool) -> Option<String>;
    /// What this command, run to its end, did to the grasp (see [`Settings::infer_holding`]).
    fn after_done(&self) -> AfterDone {
        AfterDone::Keeps
    }
}

impl AgentCommand for Command {
    fn class(&self) -> Class {
        match self {
            Command::Status => Class::Status,
            Command::Hold => Class::Hold,
            Command::Stop => Class::Stop,
            Command::Pause => Class::Pause,
            Command::Resume => Class::Resume,
            Command::Reset => Class::Reset,
            Command::RunProcedure(_)
            | Command::Move { .. }
            | Command::Home
            | Command::Release { .. } => Class::Motion,
        }
    }

    fn refuse_holding(&self, hand: &str, held: &str, force: bool) -> Option<String> {
        let what = match self {
            Command::Home => Some("home (it opens and moves every joint)"),
            Command::Move { .. } => Some("move"),
            Command::Release { .. } => Some("release (it opens the jaws)"),
            _ => None,
        };
        if let (Some(what), false) = (what, force) {
            return Some(format!(
                "refused: hand `{hand}` holds `{held}`: a {what} could drop it; send it with \
                 \"force\": true if that is what you mean"
            ));
        }
        match self {
            Command::RunProcedure(req) if held != req.object || req.fresh => {
                Some(format!("hand holds `{held}`: release it first"))
            }
            _ => None,
        }
    }

    fn after_done(&self) -> AfterDone {
        match self {
            Command::Home
            | Command::Release {
                gripper: protocol::Jaws::Both,
            } => AfterDone::Opens,
            Command::RunProcedure(req) => AfterDone::Holds(req.object.clone()),
            _ => AfterDone::Keeps,
        }
    }
}

impl AgentCommand for ArmCommand {
    fn class(&self) -> Class {
        match self {
            ArmCommand::Status => Class::Status,
            ArmCommand::Hold => Class::Hold,
            ArmCommand::Stop => Class::Stop,
            ArmCommand::Pause => Class::Pause,
            ArmCommand::Resume => Class::Resume,
            ArmCommand::Reset => Class::Reset,
            ArmCommand::Follow { .. } | ArmCommand::Home => Class::Motion,
        }
    }

    /// An arm holds nothing itself: what its hand holds is the hand agent's to keep.
    fn refuse_holding(&self, _: &str, _: &str, _: bool) -> Option<String> {
        None
    }
}

/// The supervisor's fixed settings.
#[derive(Debug, Clone)]
pub struct Settings {
    /// "hand" or "arm": the word its refusals use.
    pub kind: &'static str,
    pub name: String,
    /// Stop this long after the served run's last heartbeat.
    pub deadman: Duration,
    /// A `reset` is refused until the e-stop has been silent this long.
    pub estop_clear: Duration,
    /// Hardware silent this long (body time) ends the control thread: the process exits.
    pub dead_after: Duration,
    /// Whether the grasp is inferred from the commands that ran to their end (hardware, with no
    /// world to ask): see [`AgentCommand::after_done`]. Otherwise the body sets
    /// [`Supervisor::holding`] from what it measures.
    pub infer_holding: bool,
    /// An e-stop latched before this process started (kept across a restart in the agent's
    /// latch file, see [`Action::Latch`]): the agent starts latched, motion refused until a
    /// `reset`.
    pub latched: Option<String>,
    /// A known bug to have (the cell simulator's tests of its rules; never set by an agent).
    #[cfg(feature = "sim-bugs")]
    pub bug: Option<SupervisorBug>,
}

/// A known bug the supervisor can be told to have, so that the cell simulator shows that the
/// rule it breaks catches it (feature `sim-bugs`, for `cell-sim` only).
#[cfg(feature = "sim-bugs")]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SupervisorBug {
    /// A run's command replayed later is obeyed again (the simulator's `once`).
    ObeyReplays,
    /// A paused run resumes by itself on every 20th heartbeat (about each second), without a
    /// `resume` (the simulator's `no-resume`).
    ResumeOnHeartbeat,
}

impl Settings {
    /// A body's settings with the runtime's defaults: an e-stop must be silent 1 s before a
    /// `reset`, hardware silent 1 s ends the thread, the grasp is measured.
    pub fn new(kind: &'static str, name: impl Into<String>, deadman: Duration) -> Settings {
        Settings {
            kind,
            name: name.into(),
            deadman,
            estop_clear: Duration::from_secs(1),
            dead_after: Duration::from_secs(1),
            infer_holding: false,
            latched: None,
            #[cfg(feature = "sim-bugs")]
            bug: None,
        }
    }
}

/// Panics in a row after which a control thread gives up (the process exits non-zero).
pub const MAX_PANICS: u32 = 3;

/// What went wrong in a control tick, as the body classified it.
#[derive(Debug, Clone, PartialEq)]
pub enum Trouble {
    /// The hardware did not answer at all (a dead bus, a silent backend), at body time `at`.
    Silent { error: String, at: Duration },
    /// The hardware answered with a fault (a servo's fault, a robot error, a bus error).
    Hardware(String),
    /// The control code panicked (the body has written a hold).
    Panic(String),
}

/// What went right in a control tick (it ends a run of troubles).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clean {
    /// The tick ran without a panic.
    Tick,
    /// The hardware answered.
    Answer,
}

/// Everything that can happen to the supervisor.
#[derive(Debug, Clone, PartialEq)]
pub enum Input<C = Command> {
    /// A command that passed the static checks (version, token, object, limits).
    Command(ToAgent<C>),
    Heartbeat(Heartbeat),
    /// An orchestrator run's liveliness token went away.
    RunGone(String),
    EStop(EStop),
    /// A control tick happened (deadman check).
    Tick,
    /// Homing at start begins or ends (`Ok(true)`: done; `Ok(false)`: skipped because a jaw
    /// was found loaded; `Err`: it failed).
    Homing(HomingPhase),
    /// The command being executed ended.
    JobEnded(JobEnd),
    /// The hand reported a fault (a servo fault, a silent servo, a bus error, a panic).
    Fault(String),
    /// A control tick went wrong: a fault, or (silent too long, panics in a row) the end.
    Trouble(Trouble),
    /// A control tick went right.
    Clean(Clean),
}

#[derive(Debug, Clone, PartialEq)]
pub enum HomingPhase {
    Started,
    Done,
    /// Skipped: the hand holds something (a restart found loaded jaws).
    SkippedLoaded,
}

/// How a job ended, as the control thread saw it.
#[derive(Debug, Clone, PartialEq)]
pub enum JobEnd {
    Finished,
    Failed(String),
    /// It stopped because the supervisor asked it to.
    Stopped,
}

/// What the control thread must do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// The reply to the command just handled (with the agent's state, by the control thread).
    Reply {
        id: String,
        result: Result<(), String>,
    },
    /// Hold now: moving joints get their present position as goal, squeezes are kept. The move
    /// in progress, if any, ends with this reason.
    Hold(String),
    /// Publish this event (the command id, if it concerns one).
    Event(Option<String>, Event),
    /// The control thread cannot go on (hardware silent too long, panics in a row): hold, end,
    /// and the process exits non-zero with this reason.
    End(String),
    /// The e-stop latch changed (latched, with why; or cleared by a `reset`): the agent keeps
    /// it where a restarted process finds it.
    Latch(Option<String>),
}

/// What the hand should do at a procedure step boundary.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StepGate {
    Go,
    Hold,
}

#[derive(Debug, Clone)]
struct Link {
    run: String,
    last_heartbeat: Duration,
    phase: RunPhase,
    /// The run's secret, from its first command: the key of its heartbeats' tags.
    secret: protocol::secret::Secret,
    /// The highest heartbeat `seq` counted (0: none yet).
    last_seq: u64,
}

/// The shortest run secret accepted (hex characters: 128 bits).
pub const MIN_SECRET_LEN: usize = 32;

#[derive(Debug, Clone)]
struct Latch {
    reason: String,
    last_seen: Duration,
}

/// How many commands of runs are remembered (a replay of one is refused).
const OBEYED: usize = 256;

/// How many stopped runs are remembered (their commands refused).
const STOPPED_RUNS: usize = 64;

/// The agent's one status, owned by the control thread.
#[derive(Debug, Clone)]
pub struct Supervisor<C = Command> {
    s: Settings,
    activity: Activity,
    reason: Option<String>,
    /// The command being executed (or accepted and about to start).
    job: Option<ToAgent<C>>,
    started: bool,
    /// Why the running job must stop, and what stopped it (set once).
    stop: Option<(StopCause, String)>,
    link: Option<Link>,
    stopped_runs: VecDeque<(String, String)>,
    estop: Option<Latch>,
    fault: Option<String>,
    /// Paused by this run (a job of that run holds at its next step boundary).
    paused: Option<Option<String>>,
    gate_holding: bool,
    /// The object the hand holds, as the world (or a restart) says.
    pub holding: Option<String>,
    /// Whether a `reset` was accepted and the hand must re-enable its servos.
    reset_pending: bool,
    /// The last [`OBEYED`] commands of runs it obeyed (run, id): a replay is refused.
    obeyed: VecDeque<(String, String)>,
    /// Heartbeats for the served run that were not counted (a tag that does not verify, or a
    /// `seq` not above the last one counted): forgeries and replays.
    pub refused_heartbeats: u64,
    /// Panics in a row.
    panics: u32,
    /// Since when (body time) the hardware has not answered.
    silent_since: Option<Duration>,
}

impl<C: AgentCommand> Supervisor<C> {
    pub fn new(s: Settings) -> Self {
        let estop = s.latched.as_ref().map(|why| Latch {
            reason: format!("{why} (latched before this process started)"),
            last_seen: Duration::ZERO,
        });
        Supervisor {
            activity: if estop.is_some() {
                Activity::Estop
            } else {
                Activity::Starting
            },
            reason: estop.as_ref().map(|l| l.reason.clone()),
            s,
            job: None,
            started: false,
            stop: None,
            link: None,
            stopped_runs: VecDeque::new(),
            estop,
            fault: None,
            paused: None,
            gate_holding: false,
            holding: None,
            reset_pending: false,
            obeyed: VecDeque::new(),
            refused_heartbeats: 0,
            panics: 0,
            silent_since: None,
        }
    }

    pub fn activity(&self) -> Activity {
        self.activity
    }
    pub fn reason(&self) -> Option<&str> {
        self.reason.as_deref()
    }
    pub fn fault(&self) -> Option<&str> {
        self.fault.as_deref()
    }
    /// The command being executed.
    pub fn job(&self) -> Option<&ToAgent<C>> {
        self.job.as_ref()
    }
    /// The run the agent executes or holds for.
    pub fn run(&self) -> Option<&str> {
        self.link.as_ref().map(|l| l.run.as_str())
    }
    /// The last run this hand stopped serving (stopped, e-stopped, faulted), if any.
    pub fn last_stopped_run(&self) -> Option<&str> {
        self.stopped_runs.back().map(|(r, _)| r.as_str())
    }
    /// Wall time since the served run's last heartbeat.
    pub fn heartbeat_age(&self, now: Duration) -> Option<Duration> {
        self.link
            .as_ref()
            .map(|l| now.saturating_sub(l.last_heartbeat))
    }
    pub fn estop_latched(&self) -> bool {
        self.estop.is_some()
    }

    /// The accepted command the control thread should start now, once.
    pub fn take_job_to_start(&mut self) -> Option<ToAgent<C>> {
        if self.started {
            return None;
        }
        let j = self.job.clone()?;
        self.started = true;
        Some(j)
    }

    /// Whether a reset was accepted (once).
    pub fn take_reset(&mut self) -> bool {
        std::mem::take(&mut self.reset_pending)
    }

    /// Why the running job was asked to stop, if it was.
    pub fn stop_reason(&self) -> Option<&str> {
        self.stop.as_ref().map(|(_, w)| w.as_str())
    }

    /// What asked the running job to stop, if something did.
    pub fn stop_cause(&self) -> Option<StopCause> {
        self.stop.as_ref().map(|(c, _)| *c)
    }

    /// At a step boundary: hold while paused.
    pub fn gate(&mut self) -> (StepGate, Vec<Action>) {
        let mut out = vec![];
        let id = self.job.as_ref().map(|j| j.id.clone());
        let job_run = self.job.as_ref().map(|j| j.run.clone());
        let paused = self.paused.is_some() && self.paused == job_run;
        if paused && self.stop.is_none() {
            if !self.gate_holding {
                self.gate_holding = true;
                self.activity = Activity::Paused;
                out.push(Action::Event(id, Event::Paused));
            }
            return (StepGate::Hold, out);
        }
        if self.gate_holding {
            self.gate_holding = false;
            if self.activity == Activity::Paused {
                self.activity = Activity::Running;
            }
            out.push(Action::Event(id, Event::Resumed));
        }
        (StepGate::Go, out)
    }

    /// Handles one input at wall time `now`.
    pub fn handle(&mut self, input: Input<C>, now: Duration) -> Vec<Action> {
        match input {
            Input::Command(m) => self.command(m, now),
            Input::Heartbeat(hb) => {
                if let Some(l) = self.link.as_mut().filter(|l| l.run == hb.run) {
                    // Only the run's owner knows its secret; a seq not above the last is a
                    // replay. Neither keeps the deadman quiet, nor does a forged `ended`.
                    if hb.seq <= l.last_seq || !hb.verifies(l.secret.expose()) {
                        self.refused_heartbeats += 1;
                        return vec![];
                    }
                    l.last_seq = hb.seq;
                    l.last_heartbeat = now;
                    l.phase = hb.phase;
                    #[cfg(feature = "sim-bugs")]
                    if self.s.bug == Some(SupervisorBug::ResumeOnHeartbeat)
                        && hb.seq.is_multiple_of(20)
                        && self
                            .paused
                            .as_ref()
                            .is_some_and(|p| p.as_ref() == Some(&hb.run))
                    {
                        self.paused = None;
                    }
                    if hb.phase == RunPhase::Ended {
                        if self.job.is_none() {
                            self.link = None;
                        } else {
                            // The run is over but its command still runs (the stop it sent
                            // was lost): stop now, as for a run that went away.
                            let why = format!("run `{}` ended while its command ran", hb.run);
                            return self.trip(StopCause::RunGone, why);
                        }
                    }
                }
                vec![]
            }
            Input::RunGone(run) => {
                if self.run() == Some(run.as_str()) {
                    self.trip(
                        StopCause::RunGone,
                        format!("orchestrator run `{run}` went away"),
                    )
                } else {
                    vec![]
                }
            }
            Input::EStop(e) => {
                let why = format!("e-stop: {}", e.reason);
                let first = self.estop.is_none();
                self.estop = Some(Latch {
                    reason: why.clone(),
                    last_seen: now,
                });
                self.activity = Activity::Estop;
                self.reason = Some(why.clone());
                self.paused = None;
                self.forget_run(&why);
                if !first {
                    return vec![];
                }
                let mut out = vec![Action::Hold(why.clone()), Action::Latch(Some(why.clone()))];
                if self.job.is_some() {
                    self.stop.get_or_insert((StopCause::Estop, why));
                } else {
                    out.push(Action::Event(
                        None,
                        Event::Stopped {
                            reason: why,
                            cause: StopCause::Estop,
                        },
                    ));
                }
                out
            }
            Input::Tick => {
                let Some(l) = &self.link else { return vec![] };
                let age = now.saturating_sub(l.last_heartbeat);
                if l.phase != RunPhase::Ended && age > self.s.deadman {
                    let why = format!(
                        "deadman: no heartbeat from run `{}` for {} ms (limit {} ms)",
                        l.run,
                        age.as_millis(),
                        self.s.deadman.as_millis()
                    );
                    self.trip(StopCause::Deadman, why)
                } else {
                    vec![]
                }
            }
            Input::Homing(HomingPhase::Started) => {
                if self.activity == Activity::Starting || self.activity == Activity::Idle {
                    self.activity = Activity::Homing;
                }
                vec![]
            }
            Input::Homing(HomingPhase::Done) => {
                if self.activity == Activity::Homing || self.activity == Activity::Starting {
                    self.activity = Activity::Idle;
                }
                vec![]
            }
            Input::Homing(HomingPhase::SkippedLoaded) => {
                self.holding = Some("unknown".into());
                if self.activity == Activity::Homing || self.activity == Activity::Starting {
                    self.activity = Activity::Idle;
                    self.reason = Some(
                        "a jaw was squeezing at start: not homed, holding kept; home on command"
                            .into(),
                    );
                }
                vec![]
            }
            Input::JobEnded(end) => {
                let stop = self.stop.take();
                if let (true, JobEnd::Finished, Some(j)) = (self.s.infer_holding, &end, &self.job) {
                    match j.command.after_done() {
                        AfterDone::Keeps => {}
                        AfterDone::Opens => self.holding = None,
                        AfterDone::Holds(o) => self.holding = Some(o),
                    }
                }
                self.job = None;
                self.started = false;
                self.gate_holding = false;
                if let Some(l) = &self.link {
                    if l.phase == RunPhase::Ended {
                        self.link = None;
                    }
                }
                self.activity = if self.estop.is_some() {
                    Activity::Estop
                } else if self.fault.is_some() {
                    Activity::Fault
                } else if let Some((_, why)) = stop {
                    self.reason = Some(why);
                    Activity::Stopped
                } else {
                    if let JobEnd::Stopped = end {
                        self.reason = Some("stopped".into());
                        Activity::Stopped
                    } else {
                        Activity::Idle
                    }
                };
                vec![]
            }
            Input::Fault(why) => self.fault_in(why),
            Input::Trouble(t) => self.trouble(t),
            Input::Clean(Clean::Tick) => {
                self.panics = 0;
                vec![]
            }
            Input::Clean(Clean::Answer) => {
                self.silent_since = None;
                vec![]
            }
        }
    }

    /// A tick went wrong: a fault, or the end of the control thread.
    fn trouble(&mut self, t: Trouble) -> Vec<Action> {
        match t {
            Trouble::Silent { error, at } => {
                let since = *self.silent_since.get_or_insert(at);
                if at.saturating_sub(since) >= self.s.dead_after {
                    let why = format!(
                        "the {}'s hardware is silent: {error} (for {} ms, limit {} ms); the \
                         control thread cannot go on",
                        self.s.kind,
                        at.saturating_sub(since).as_millis(),
                        self.s.dead_after.as_millis()
                    );
                    return self.end(why);
                }
                self.fault_in(error)
            }
            Trouble::Hardware(why) => self.fault_in(why),
            Trouble::Panic(msg) => {
                self.panics += 1;
                if self.panics >= MAX_PANICS {
                    let why = format!(
                        "control thread panicked {} times in a row: {msg}",
                        self.panics
                    );
                    return self.end(why);
                }
                self.fault_in(format!("control thread panicked: {msg}"))
            }
        }
    }

    /// The control thread cannot go on: a fault (hold, motion refused) and the end.
    fn end(&mut self, why: String) -> Vec<Action> {
        let mut out = self.fault_in(why.clone());
        out.push(Action::Hold(why.clone()));
        out.push(Action::End(why));
        out
    }

    /// The body reported a fault: hold, refuse motion until `reset`, stop serving the run.
    fn fault_in(&mut self, why: String) -> Vec<Action> {
        let first = self.fault.is_none();
        self.fault = Some(why.clone());
        if self.estop.is_none() {
            self.activity = Activity::Fault;
            self.reason = Some(why.clone());
        }
        if !first {
            return vec![];
        }
        self.forget_run(&format!("fault: {why}"));
        if self.job.is_some() {
            self.stop
                .get_or_insert((StopCause::Fault, format!("fault: {why}")));
        }
        vec![
            Action::Hold(format!("fault: {why}")),
            Action::Event(
                self.job.as_ref().map(|j| j.id.clone()),
                Event::Fault { reason: why },
            ),
        ]
    }

    /// The served run is over for this hand (stopped, e-stopped, faulted): its commands are
    /// refused from now on.
    fn forget_run(&mut self, why: &str) -> bool {
        let Some(l) = self.link.take() else {
            return false;
        };
        self.stopped_runs.push_back((l.run, why.to_string()));
        while self.stopped_runs.len() > STOPPED_RUNS {
            self.stopped_runs.pop_front();
        }
        true
    }

    /// The served run is lost: stop, keep grasps, and never serve it again.
    fn trip(&mut self, cause: StopCause, why: String) -> Vec<Action> {
        if !self.forget_run(&why) {
            return vec![];
        }
        self.paused = None;
        let mut out = vec![Action::Hold(why.clone())];
        if self.job.is_some() {
            self.stop.get_or_insert((cause, why));
        } else {
            if self.estop.is_none() && self.fault.is_none() {
                self.activity = Activity::Stopped;
                self.reason = Some(why.clone());
            }
            out.push(Action::Event(None, Event::Stopped { reason: why, cause }));
        }
        out
    }

    fn reply(&self, id: &str, result: Result<(), String>) -> Action {
        Action::Reply {
            id: id.into(),
            result,
        }
    }

    fn command(&mut self, m: ToAgent<C>, now: Duration) -> Vec<Action> {
        let id = m.id.clone();
        let class = m.command.class();
        // A run's command is obeyed once: a copy replayed later (it carries the run's token and
        // secret) changes nothing.
        let once = matches!(
            class,
            Class::Motion | Class::Pause | Class::Resume | Class::Reset
        );
        #[cfg(feature = "sim-bugs")]
        let once = once && self.s.bug != Some(SupervisorBug::ObeyReplays);
        if let (true, Some(run)) = (once, &m.run) {
            if self.obeyed.iter().any(|(r, i)| r == run && *i == id) {
                return vec![self.reply(
                    &id,
                    Err(format!(
                        "refused: command `{id}` of run `{run}` was already obeyed (a replay)"
                    )),
                )];
            }
        }
        let key = m.run.clone().filter(|_| once).map(|r| (r, id.clone()));
        let out = self.command_inner(m, class, now);
        if let Some(k) = key {
            let accepted = out
                .iter()
                .any(|a| matches!(a, Action::Reply { result: Ok(()), .. }));
            if accepted {
                self.obeyed.push_back(k);
                while self.obeyed.len() > OBEYED {
                    self.obeyed.pop_front();
                }
            }
        }
        out
    }

    fn command_inner(&mut self, m: ToAgent<C>, class: Class, now: Duration) -> Vec<Action> {
        let id = m.id.clone();
        match class {
            Class::Status | Class::Hold => vec![self.reply(&id, Ok(()))],
            Class::Stop => {
                let why = match &m.run {
                    Some(r) => format!("stop command from run `{r}`"),
                    None => "stop command".to_string(),
                };
                self.forget_run(&why);
                let mut out = vec![self.reply(&id, Ok(())), Action::Hold(why.clone())];
                if self.job.is_some() {
                    self.stop.get_or_insert((StopCause::Command, why));
                } else if self.activity.ready() && self.estop.is_none() && self.fault.is_none() {
                    self.activity = Activity::Stopped;
                    self.reason = Some(why.clone());
                    out.push(Action::Event(
                        Some(id),
                        Event::Stopped {
                            reason: why,
                            cause: StopCause::Command,
                        },
                    ));
                }
                out
            }
            Class::Pause | Class::Resume => {
                if let Some(r) = self.refuse_run(&m).or_else(|| self.refuse_secret(&m)) {
                    return vec![self.reply(&id, Err(r))];
                }
                self.paused = (class == Class::Pause).then(|| m.run.clone());
                vec![self.reply(&id, Ok(()))]
            }
            Class::Reset => {
                if self.job.is_some() {
                    return vec![self.reply(&id, Err(self.busy()))];
                }
                if let Some(l) = &self.estop {
                    let quiet = now.saturating_sub(l.last_seen);
                    if quiet < self.s.estop_clear {
                        return vec![self.reply(
                            &id,
                            Err(format!(
                                "refused: the e-stop is still being published (last {} ms ago; \
                                 reset needs {} ms of silence)",
                                quiet.as_millis(),
                                self.s.estop_clear.as_millis()
                            )),
                        )];
                    }
                }
                let was_latched = self.estop.take().is_some();
                self.fault = None;
                self.reason = None;
                self.paused = None;
                self.reset_pending = true;
                if self.activity.ready() {
                    self.activity = Activity::Idle;
                }
                let mut out = vec![
                    self.reply(&id, Ok(())),
                    Action::Event(Some(id), Event::Reset),
                ];
                if was_latched {
                    out.push(Action::Latch(None));
                }
                out
            }
            Class::Motion => match self.refuse_motion(&m) {
                Some(why) => vec![self.reply(&id, Err(why))],
                None => {
                    if let (Some(run), Some(secret)) = (&m.run, &m.run_secret) {
                        if self.run() != Some(run.as_str()) {
                            self.link = Some(Link {
                                run: run.clone(),
                                last_heartbeat: now,
                                phase: RunPhase::Running,
                                secret: protocol::secret::Secret::new(secret.clone()),
                                last_seq: 0,
                            });
                        }
                    }
                    if self.paused.as_ref().is_some_and(|p| *p != m.run) {
                        self.paused = None;
                    }
                    self.job = Some(m);
                    self.started = false;
                    self.stop = None;
                    self.activity = Activity::Running;
                    self.reason = None;
                    vec![self.reply(&id, Ok(()))]
                }
            },
        }
    }

    fn busy(&self) -> String {
        match &self.job {
            Some(j) => format!("busy: running `{}`", j.id),
            None => format!("busy: {}", self.activity),
        }
    }

    /// A run this agent stopped, or another run while a live one holds the hand.
    fn refuse_run(&self, m: &ToAgent<C>) -> Option<String> {
        let run = m.run.as_deref()?;
        if let Some((_, why)) = self.stopped_runs.iter().find(|(r, _)| r == run) {
            return Some(format!(
                "refused: run `{run}` was stopped ({why}); nothing resumes: start a new run"
            ));
        }
        match &self.link {
            Some(l) if l.run != run && l.phase != RunPhase::Ended => Some(format!(
                "refused: {} `{}` serves run `{}`",
                self.s.kind, self.s.name, l.run
            )),
            _ => None,
        }
    }

    /// A command of a run must carry the run's secret (its first command sets it; later ones
    /// must repeat it): whoever sends a run's commands is whoever keeps its heartbeat.
    fn refuse_secret(&self, m: &ToAgent<C>) -> Option<String> {
        let run = m.run.as_deref()?;
        let Some(given) = m
            .run_secret
            .as_deref()
            .filter(|s| s.len() >= MIN_SECRET_LEN)
        else {
            return Some(format!(
                "refused: a command of run `{run}` must carry the run's secret \
                 (at least {MIN_SECRET_LEN} characters)"
            ));
        };
        match &self.link {
            Some(l) if l.run == run && !l.secret.matches(given) => Some(format!(
                "refused: the secret does not match the one run `{run}` started with"
            )),
            _ => None,
        }
    }

    fn refuse_motion(&self, m: &ToAgent<C>) -> Option<String> {
        if let Some(l) = &self.estop {
            return Some(format!("refused: {} is latched: reset first", l.reason));
        }
        if let Some(f) = &self.fault {
            return Some(format!("refused: fault ({f}): reset first"));
        }
        if !self.activity.ready() || self.job.is_some() {
            return Some(self.busy());
        }
        if let Some(r) = self.refuse_run(m).or_else(|| self.refuse_secret(m)) {
            return Some(r);
        }
        if let Some(h) = self.holding.as_deref() {
            if let Some(why) = m.command.refuse_holding(&self.s.name, h, m.force) {
                return Some(why);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use protocol::{ProcedureRequest, VERSION};

    const MS: Duration = Duration::from_millis(1);

    fn sup() -> Supervisor<Command> {
        let mut s = Supervisor::new(Settings::new("hand", "left", 300 * MS));
        s.handle(Input::Homing(HomingPhase::Started), Duration::ZERO);
        s.handle(Input::Homing(HomingPhase::Done), Duration::ZERO);
        s
    }

    /// Each test run's secret (what its orchestrator would draw at random).
    fn secret(run: &str) -> String {
        format!("{run:-<8}-0123456789abcdef0123456789abcdef")
    }

    fn cmd(id: &str, run: Option<&str>, command: Command) -> Input {
        Input::Command(ToAgent {
            run: run.map(str::to_string),
            run_secret: run.map(secret),
            ..ToAgent::new(id, command)
        })
    }

    fn proc_cmd(id: &str, run: &str) -> Input {
        cmd(
            id,
            Some(run),
            Command::RunProcedure(ProcedureRequest {
                object: "centrifuge_tube_50ml".into(),
                ..Default::default()
            }),
        )
    }

    struct Reply {
        ok: bool,
        error: Option<String>,
    }

    fn reply(a: &[Action]) -> Reply {
        a.iter()
            .find_map(|a| match a {
                Action::Reply { result, .. } => Some(Reply {
                    ok: result.is_ok(),
                    error: result.clone().err(),
                }),
                _ => None,
            })
            .expect("a reply")
    }

    /// A heartbeat of `run` from its owner: tagged with its secret, with a rising seq.
    fn hb(run: &str, phase: RunPhase) -> Input {
        static SEQ: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
        let seq = SEQ.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        Input::Heartbeat(Heartbeat::signed(run, seq, phase, &secret(run)))
    }

    #[test]
    fn only_the_runs_owner_keeps_the_deadman_quiet() {
        let mut s = sup();
        assert!(reply(&s.handle(proc_cmd("a", "r"), Duration::ZERO)).ok);
        // Forgeries every 50 ms: no tag, a guessed secret, a forged `ended`, and a replay of a
        // real heartbeat. None counts: the deadman trips on time.
        let real = Heartbeat::signed("r", 1_000_000, RunPhase::Running, &secret("r"));
        assert!(s.handle(Input::Heartbeat(real.clone()), 10 * MS).is_empty());
        let forged = [
            Heartbeat {
                mac: String::new(),
                seq: 2_000_000,
                ..real.clone()
            },
            Heartbeat::signed("r", 2_000_001, RunPhase::Running, &secret("guess")),
            Heartbeat::signed("r", 2_000_002, RunPhase::Ended, "a forged ending"),
            real.clone(),
        ];
        let mut t = 10 * MS;
        for k in 0..12 {
            t += 50 * MS;
            let f = forged[k % forged.len()].clone();
            let a = s.handle(Input::Heartbeat(f), t);
            assert!(a.is_empty());
            let a = s.handle(Input::Tick, t);
            if t > 310 * MS {
                assert!(
                    a.iter()
                        .any(|a| matches!(a, Action::Hold(w) if w.contains("deadman"))),
                    "{t:?}: {a:?}"
                );
                break;
            }
            assert!(a.is_empty(), "{t:?}: {a:?}");
        }
        assert!(s.stop_reason().is_some_and(|w| w.contains("deadman")));
        assert!(s.refused_heartbeats >= 6, "{}", s.refused_heartbeats);
    }

    #[test]
    fn a_runs_commands_carry_its_secret_and_a_held_object_needs_force() {
        let mut s = sup();
        let no_secret = Input::Command(ToAgent {
            run: Some("r".into()),
            ..ToAgent::new("a", Command::Home)
        });
        let a = s.handle(no_secret, Duration::ZERO);
        assert!(
            reply(&a).error.as_deref().unwrap().contains("secret"),
            "{a:?}"
        );
        assert!(reply(&s.handle(proc_cmd("a", "r"), MS)).ok);
        s.handle(Input::JobEnded(JobEnd::Finished), 2 * MS);
        // Another secret for the same run: refused, the run keeps its own.
        let other = Input::Command(ToAgent {
            run: Some("r".into()),
            run_secret: Some(secret("x")),
            ..ToAgent::new("b", Command::Resume)
        });
        let a = s.handle(other, 3 * MS);
        assert!(reply(&a)
            .error
            .as_deref()
            .unwrap()
            .contains("does not match"));
        // Holding: home, move and release need force, and the refusal says what is held.
        s.holding = Some("centrifuge_tube_50ml".into());
        for (k, c) in [
            Command::Home,
            Command::Release {
                gripper: protocol::Jaws::Base,
            },
            Command::Move {
                joint: 1,
                target_mm: 10.0,
                speed_mm_s: 5.0,
                effort: 300,
                probe: false,
            },
        ]
        .into_iter()
        .enumerate()
        {
            let a = s.handle(cmd("c", Some("r"), c.clone()), 4 * MS);
            let e = reply(&a).error.clone().unwrap();
            assert!(
                e.contains("holds `centrifuge_tube_50ml`") && e.contains("force"),
                "{e}"
            );
            let forced = Input::Command(ToAgent {
                force: true,
                run: Some("r".into()),
                run_secret: Some(secret("r")),
                ..ToAgent::new(format!("d{k}"), c)
            });
            assert!(reply(&s.handle(forced, 5 * MS)).ok);
            s.handle(Input::JobEnded(JobEnd::Finished), 6 * MS);
        }
    }

    #[test]
    fn homing_answers_busy_and_ready_accepts() {
        let mut s = Supervisor::new(Settings::new("hand", "left", 300 * MS));
        s.handle(Input::Homing(HomingPhase::Started), Duration::ZERO);
        let a = s.handle(proc_cmd("a", "r"), MS);
        assert_eq!(reply(&a).error.as_deref(), Some("busy: homing"));
        s.handle(Input::Homing(HomingPhase::Done), MS);
        assert!(reply(&s.handle(proc_cmd("a", "r"), MS)).ok);
        assert_eq!(s.activity(), Activity::Running);
        assert_eq!(s.take_job_to_start().unwrap().id, "a");
        assert!(s.take_job_to_start().is_none());
    }

    #[test]
    fn the_deadman_stops_a_job_and_the_run_is_never_served_again() {
        let mut s = sup();
        assert!(reply(&s.handle(proc_cmd("a", "r"), Duration::ZERO)).ok);
        s.handle(hb("r", RunPhase::Running), 100 * MS);
        assert!(s.handle(Input::Tick, 390 * MS).is_empty());
        let a = s.handle(Input::Tick, 401 * MS);
        assert!(
            matches!(&a[0], Action::Hold(w) if w.contains("deadman")),
            "{a:?}"
        );
        assert!(s.stop_reason().unwrap().contains("deadman"));
        s.handle(Input::JobEnded(JobEnd::Stopped), 420 * MS);
        assert_eq!(s.activity(), Activity::Stopped);
        assert!(s.reason().unwrap().contains("run `r`"));
        // Heartbeats come back: nothing resumes, and the run's commands are refused.
        s.handle(hb("r", RunPhase::Running), 500 * MS);
        assert_eq!(s.activity(), Activity::Stopped);
        let a = s.handle(proc_cmd("b", "r"), 510 * MS);
        assert!(reply(&a)
            .error
            .as_deref()
            .unwrap()
            .contains("start a new run"));
        // A new run may command the hand.
        assert!(reply(&s.handle(proc_cmd("c", "r2"), 520 * MS)).ok);
    }

    #[test]
    fn holding_for_a_run_trips_the_deadman_too_but_an_ended_run_does_not() {
        let mut s = sup();
        s.handle(proc_cmd("a", "r"), Duration::ZERO);
        s.handle(Input::JobEnded(JobEnd::Finished), 50 * MS);
        assert_eq!(s.activity(), Activity::Idle);
        let a = s.handle(Input::Tick, 400 * MS);
        assert!(matches!(&a[0], Action::Hold(_)));
        assert_eq!(s.activity(), Activity::Stopped);
        let mut s = sup();
        s.handle(proc_cmd("a", "r"), Duration::ZERO);
        s.handle(Input::JobEnded(JobEnd::Finished), 50 * MS);
        s.handle(hb("r", RunPhase::Ended), 60 * MS);
        assert!(s.handle(Input::Tick, 10_000 * MS).is_empty());
        assert_eq!(s.activity(), Activity::Idle);
    }

    /// Found by the cell simulator (seed 11 of `cell-sim --bug ignore-losses run --mix all`): a
    /// command of a live run, captured and replayed to its idle hand, ran again.
    #[test]
    fn a_replayed_command_of_a_run_is_refused() {
        let mut s = sup();
        assert!(reply(&s.handle(proc_cmd("a", "r"), Duration::ZERO)).ok);
        s.take_job_to_start();
        s.handle(Input::JobEnded(JobEnd::Finished), 50 * MS);
        let a = s.handle(proc_cmd("a", "r"), 60 * MS);
        assert!(reply(&a).error.as_deref().unwrap().contains("replay"));
        assert_eq!(s.activity(), Activity::Idle, "nothing ran");
        assert!(
            reply(&s.handle(proc_cmd("b", "r"), 70 * MS)).ok,
            "a new command of the run runs"
        );
    }

    /// Found by the cell simulator (seed 34 of `cell-sim run --mix all`): an aborted run's stop
    /// was lost on the network, and its `ended` heartbeats kept the deadman quiet while the arm
    /// went on with its motion.
    #[test]
    fn a_run_that_ends_while_its_command_runs_stops_it() {
        let mut s = sup();
        s.take_job_to_start();
        s.handle(proc_cmd("a", "r"), Duration::ZERO);
        assert_eq!(s.activity(), Activity::Running);
        let a = s.handle(hb("r", RunPhase::Ended), 60 * MS);
        assert!(matches!(&a[0], Action::Hold(w) if w.contains("ended")));
        assert_eq!(s.stop_cause(), Some(StopCause::RunGone));
        s.handle(Input::JobEnded(JobEnd::Stopped), 80 * MS);
        assert_eq!(s.activity(), Activity::Stopped);
        assert!(
            !reply(&s.handle(proc_cmd("b", "r"), 90 * MS)).ok,
            "nothing resumes"
        );
    }

    #[test]
    fn an_estop_latches_until_a_reset_after_it_went_quiet() {
        let mut s = sup();
        s.handle(proc_cmd("a", "r"), Duration::ZERO);
        let e = Input::EStop(EStop {
            version: VERSION,
            reason: "operator".into(),
            by: None,
        });
        let a = s.handle(e.clone(), 10 * MS);
        assert!(matches!(&a[0], Action::Hold(w) if w.contains("e-stop")));
        s.handle(Input::JobEnded(JobEnd::Stopped), 20 * MS);
        assert_eq!(s.activity(), Activity::Estop);
        let a = s.handle(proc_cmd("b", "r2"), 30 * MS);
        assert!(reply(&a).error.as_deref().unwrap().contains("latched"));
        s.handle(e, 500 * MS);
        let a = s.handle(cmd("x", None, Command::Reset), 900 * MS);
        assert!(reply(&a)
            .error
            .as_deref()
            .unwrap()
            .contains("still being published"));
        assert_eq!(s.activity(), Activity::Estop);
        let a = s.handle(cmd("x", None, Command::Reset), 1600 * MS);
        assert!(reply(&a).ok);
        assert!(s.take_reset());
        assert_eq!(s.activity(), Activity::Idle);
        assert!(reply(&s.handle(proc_cmd("b", "r2"), 1700 * MS)).ok);
    }

    #[test]
    fn pause_holds_at_the_step_boundary_and_resume_goes_on() {
        let mut s = sup();
        s.handle(proc_cmd("a", "r"), Duration::ZERO);
        assert_eq!(s.gate().0, StepGate::Go);
        s.handle(cmd("p", Some("r"), Command::Pause), MS);
        assert_eq!(s.gate().0, StepGate::Hold);
        assert_eq!(s.activity(), Activity::Paused);
        s.handle(cmd("q", Some("r"), Command::Resume), 2 * MS);
        assert_eq!(s.gate().0, StepGate::Go);
        assert_eq!(s.activity(), Activity::Running);
    }

    #[test]
    fn another_object_while_one_is_held_is_refused() {
        let mut s = sup();
        s.holding = Some("pipette_single".into());
        let a = s.handle(proc_cmd("a", "r"), Duration::ZERO);
        assert!(reply(&a)
            .error
            .as_deref()
            .unwrap()
            .contains("release it first"));
    }

    #[test]
    fn a_fault_refuses_motion_until_reset() {
        let mut s = sup();
        s.handle(proc_cmd("a", "r"), Duration::ZERO);
        let a = s.handle(Input::Fault("joint 0 reports overload".into()), MS);
        assert!(matches!(&a[0], Action::Hold(_)));
        s.handle(Input::JobEnded(JobEnd::Failed("x".into())), 2 * MS);
        assert_eq!(s.activity(), Activity::Fault);
        let a = s.handle(proc_cmd("b", "r2"), 3 * MS);
        assert!(reply(&a).error.as_deref().unwrap().contains("reset first"));
        assert!(reply(&s.handle(cmd("x", None, Command::Reset), 4 * MS)).ok);
        assert_eq!(s.activity(), Activity::Idle);
    }

    fn any_input() -> impl Strategy<Value = (u8, u64)> {
        (0u8..9, 0u64..400)
    }

    fn ends(a: &[Action]) -> Option<&str> {
        a.iter().find_map(|a| match a {
            Action::End(w) => Some(w.as_str()),
            _ => None,
        })
    }

    #[test]
    fn silent_hardware_is_a_fault_until_the_dead_limit_then_the_end() {
        let mut s = sup();
        let silent = |ms: u64| {
            Input::Trouble(Trouble::Silent {
                error: "no servo answered".into(),
                at: Duration::from_millis(ms),
            })
        };
        let a = s.handle(silent(0), Duration::ZERO);
        assert!(a.iter().any(|a| matches!(a, Action::Hold(_))));
        assert!(ends(&a).is_none());
        assert_eq!(s.activity(), Activity::Fault);
        assert!(ends(&s.handle(silent(999), MS)).is_none());
        // An answer in between starts the silence over.
        s.handle(Input::Clean(Clean::Answer), MS);
        assert!(ends(&s.handle(silent(1500), MS)).is_none());
        let a = s.handle(silent(2500), MS);
        let why = ends(&a).expect("the end");
        assert!(
            why.contains("silent") && why.contains("cannot go on"),
            "{why}"
        );
        assert!(a.iter().any(|a| matches!(a, Action::Hold(_))));
    }

    #[test]
    fn three_panics_in_a_row_end_the_thread_and_a_clean_tick_forgives() {
        let mut s = sup();
        let panic = || Input::Trouble(Trouble::Panic("index out of bounds".into()));
        assert!(ends(&s.handle(panic(), MS)).is_none());
        assert_eq!(s.activity(), Activity::Fault);
        assert!(ends(&s.handle(panic(), MS)).is_none());
        s.handle(Input::Clean(Clean::Tick), MS);
        assert!(ends(&s.handle(panic(), MS)).is_none());
        assert!(ends(&s.handle(panic(), MS)).is_none());
        let a = s.handle(panic(), MS);
        assert!(ends(&a).expect("the end").contains("3 times in a row"));
        // A hardware fault is a fault, never the end.
        let mut s = sup();
        for _ in 0..10 {
            assert!(
                ends(&s.handle(Input::Trouble(Trouble::Hardware("overload".into())), MS)).is_none()
            );
        }
        assert_eq!(s.fault(), Some("overload"));
    }

    #[test]
    fn where_nothing_measures_the_grasp_a_finished_command_says_what_is_held() {
        for infer in [true, false] {
            let mut settings = Settings::new("hand", "left", 300 * MS);
            settings.infer_holding = infer;
            let mut s = Supervisor::new(settings);
            s.handle(Input::Homing(HomingPhase::Done), Duration::ZERO);
            assert!(reply(&s.handle(proc_cmd("a", "r"), MS)).ok);
            s.handle(Input::JobEnded(JobEnd::Finished), 2 * MS);
            let held = infer.then(|| "centrifuge_tube_50ml".to_string());
            assert_eq!(s.holding, held, "infer {infer}");
            // A failed procedure changes nothing.
            s.holding = None;
            assert!(reply(&s.handle(proc_cmd("b", "r"), 3 * MS)).ok);
            s.handle(Input::JobEnded(JobEnd::Failed("slipped".into())), 4 * MS);
            assert_eq!(s.holding, None);
            // A release of both jaws, run to its end, leaves nothing held.
            s.holding = Some("centrifuge_tube_50ml".into());
            let release = cmd(
                "c",
                Some("r"),
                Command::Release {
                    gripper: protocol::Jaws::Both,
                },
            );
            let Input::Command(mut m) = release else {
                unreachable!()
            };
            m.force = true;
            assert!(reply(&s.handle(Input::Command(m), 5 * MS)).ok);
            s.handle(Input::JobEnded(JobEnd::Finished), 6 * MS);
            let held = (!infer).then(|| "centrifuge_tube_50ml".to_string());
            assert_eq!(s.holding, held, "infer {infer}");
        }
    }

    #[test]
    fn an_estop_latched_before_a_restart_holds_until_a_reset() {
        // The first e-stop says to keep the latch; a repeat does not.
        let mut s = sup();
        let e = || {
            Input::EStop(EStop {
                version: VERSION,
                reason: "operator".into(),
                by: None,
            })
        };
        let a = s.handle(e(), MS);
        assert!(
            a.contains(&Action::Latch(Some("e-stop: operator".into()))),
            "{a:?}"
        );
        assert!(!s
            .handle(e(), 2 * MS)
            .iter()
            .any(|a| matches!(a, Action::Latch(_))));
        // A process started with the kept latch is e-stopped at once, refuses motion, and a
        // reset (after the e-stop's silence) clears the kept latch.
        let mut s = Supervisor::new(Settings {
            latched: Some("e-stop: operator".into()),
            ..Settings::new("hand", "left", 300 * MS)
        });
        assert!(s.estop_latched());
        assert_eq!(s.activity(), Activity::Estop);
        s.handle(Input::Homing(HomingPhase::Done), MS);
        assert_eq!(s.activity(), Activity::Estop);
        let r = reply(&s.handle(proc_cmd("a", "r"), 2 * MS));
        assert!(!r.ok, "motion under a kept latch");
        let a = s.handle(cmd("x", None, Command::Reset), 1500 * MS);
        assert!(reply(&a).ok, "{a:?}");
        assert!(a.contains(&Action::Latch(None)));
        assert!(!s.estop_latched());
        assert!(reply(&s.handle(proc_cmd("b", "r"), 1600 * MS)).ok);
    }

    proptest! {
        /// Over random input sequences: after an e-stop no motion command is accepted until a
        /// reset is; a lost heartbeat always ends in a hold within the deadman (checked at the
        /// next tick); nothing but a command starts a job.
        #[test]
        fn safety_invariants_hold(seq in proptest::collection::vec(any_input(), 1..80)) {
            let mut s = sup();
            let mut now = Duration::ZERO;
            let mut latched = false;
            for (k, dt) in seq {
                now += Duration::from_millis(dt);
                let input = match k {
                    0 => proc_cmd("a", "r"),
                    1 => proc_cmd("b", "r2"),
                    2 => hb("r", RunPhase::Running),
                    3 => Input::Tick,
                    4 => Input::EStop(EStop { version: VERSION, reason: "t".into(), by: None }),
                    5 => cmd("x", None, Command::Reset),
                    6 => Input::JobEnded(JobEnd::Finished),
                    7 => cmd("s", None, Command::Stop),
                    _ => Input::RunGone("r".into()),
                };
                let is_motion = matches!(&input, Input::Command(m) if m.command.moves());
                let is_reset = matches!(&input, Input::Command(m) if m.command == Command::Reset);
                let had_link_age = s.heartbeat_age(now);
                let is_tick = input == Input::Tick;
                let out = s.handle(input, now);
                if matches!(k, 4) { latched = true; }
                if is_reset && out.iter().any(|a| matches!(a, Action::Reply { result: Ok(()), .. })) {
                    latched = false;
                }
                if is_motion && latched {
                    let accepted = out.iter().any(|a| matches!(a, Action::Reply { result: Ok(()), .. }));
                    prop_assert!(!accepted);
                }
                if is_tick {
                    if let Some(age) = had_link_age {
                        if age > Duration::from_millis(300) {
                            prop_assert!(out.iter().any(|a| matches!(a, Action::Hold(_)))
                                || s.run().is_none());
                            prop_assert!(s.run().is_none());
                        }
                    }
                }
                if s.estop_latched() {
                    prop_assert_eq!(s.activity(), Activity::Estop);
                }
            }
        }
    }
}
