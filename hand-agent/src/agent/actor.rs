//! The agent's control thread: one actor. It owns the hand, the [`Supervisor`](agent_runtime::supervisor::Supervisor) and the
//! simulated world (if any); everything reaches it as a [`Msg`] in one mailbox, and everything it
//! says leaves as an [`Out`] (state every tick, events, and its own end).
//!
//! The mailbox is drained inside every control tick (the [`Monitor`] hook between the tick's
//! read and its write), so a stop, an e-stop or a lost deadman is written to the servos in the
//! same tick it is seen, whether the hand is idle, homing, or in the middle of a move. Commands
//! are answered from there too (`busy: homing` at once while homing).
//!
//! Panics and errors end in a hold at the servos: a panic in a job or a tick is caught, the hold
//! is written, and what went wrong goes to the supervisor as a [`Trouble`], which decides: a
//! fault (motion refused until `reset`; the thread ticks on, publishing a live `t_s`), or the end
//! (three panics in a row, a bus dead for longer than `dead_bus_s`), said in [`Out::Ended`]; the
//! process exits non-zero. An agent started with a kept e-stop latch does not home.

use std::any::Any;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use agent_runtime::actor::{panic_text, Core, JobOutcome, Mailbox, Out as RuntimeOut};
use agent_runtime::supervisor::{
    AfterDone, AgentCommand, Clean, HomingPhase, Input, Settings, StepGate, Trouble,
};
use protocol::{AgentState, Command, Event, GripState, ToAgent, VERSION};
use tasks::object::Library;
use tasks::{HandConfig, JOINT_COUNT};

use crate::backend::{self, AnyHand};
use crate::control::{ControlError, Gate, JointMove, Monitor, Snapshot, Verdict};
use crate::procedure::Progress;
use crate::request::{execute_procedure, ExecError};
use crate::sim::ServoBank;

/// A hand's mailbox message.
pub type Msg = agent_runtime::actor::Msg<Command, AgentState>;
/// What a hand's control thread says.
pub type Out = RuntimeOut<AgentState>;

/// A fault to inject into the control thread, for tests of its supervision.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultInjection {
    /// Panic once, 20 ticks into the first command (as an overflowing parameter did).
    PanicInJob,
    /// Panic on every tick once a command has started (the thread cannot go on).
    PanicAlways,
    /// Hang forever 20 ticks into the first command (a stuck driver).
    HangInJob,
}

impl std::str::FromStr for FaultInjection {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "panic-in-job" => Ok(Self::PanicInJob),
            "panic-always" => Ok(Self::PanicAlways),
            "hang-in-job" => Ok(Self::HangInJob),
            _ => Err(format!(
                "unknown fault `{s}` (panic-in-job, panic-always, hang-in-job)"
            )),
        }
    }
}

/// What the control thread needs besides its hand.
pub struct ActorConfig {
    pub cfg: HandConfig,
    pub lib: Library,
    pub settings: Settings,
    pub home_on_start: bool,
    pub inject: Option<FaultInjection>,
    /// Wall time (the deadman's clock), injected.
    pub wall: Box<dyn Fn() -> Duration + Send>,
}

/// The runtime's core and what only a hand knows, living inside the hand as its [`Monitor`].
struct AgentMonitor {
    core: Core<Command, AgentState>,
    world: Option<Arc<Mutex<ServoBank>>>,
    first_id: u8,
    hand: String,
    loaded_jaws: Vec<String>,
    inject: Option<FaultInjection>,
    injected: bool,
    job_ticks: u64,
    last_q: [f64; JOINT_COUNT],
}

impl AgentMonitor {
    fn grip(&self) -> Option<GripState> {
        let bank = self
            .world
            .as_ref()?
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        let w = bank.world(self.first_id)?;
        let (capacity_n, weight_n) = w.support();
        Some(GripState {
            object: w.spec.name.clone(),
            capacity_n,
            weight_n,
            lifted: w.lifted,
            dropped: w.dropped,
        })
    }

    /// Builds and publishes the state for this snapshot.
    fn publish(&mut self, snap: &Snapshot) {
        let grip = self.grip();
        let sup = &mut self.core.sup;
        if self.world.is_some() {
            sup.holding = grip
                .as_ref()
                .filter(|g| g.lifted && !g.dropped)
                .map(|g| g.object.clone());
        }
        if let Some(q) = snap.q_mm {
            self.last_q = q;
        }
        if sup.job().is_none() {
            self.core.step = None;
        }
        let sup = &self.core.sup;
        let state = AgentState {
            version: VERSION,
            hand: self.hand.clone(),
            t_s: snap.t.as_secs_f64(),
            ticks: snap.ticks,
            ready: sup.activity().ready(),
            homed: snap.q_mm.is_some(),
            q_mm: self.last_q,
            speed_mm_s: snap.speed_mm_s,
            effort: std::array::from_fn(|j| snap.orders[j].effort),
            load: snap.load,
            contact: snap.contact,
            disabled: snap.disabled,
            activity: sup.activity(),
            command: sup.job().map(|j| j.id.clone()),
            run: self.core.state_run(),
            reason: sup.reason().map(str::to_string),
            step: self.core.step.clone(),
            holding: sup.holding.clone(),
            loaded_jaws: self.loaded_jaws.clone(),
            grip,
            fault: sup.fault().map(str::to_string),
            heartbeat_age_ms: self.core.heartbeat_age_ms(),
            // Stamped by the publisher, which numbers the events.
            event_seq: 0,
            tick_jitter_ms: self.core.jitter_ms(),
        };
        self.core.publish(state);
    }

    fn inject(&mut self) {
        if self.core.sup.job().is_none()
            && !(self.injected && self.inject == Some(FaultInjection::PanicAlways))
        {
            return;
        }
        self.job_ticks += 1;
        match self.inject {
            Some(FaultInjection::PanicAlways) => {
                self.injected = true;
                panic!("injected fault: panic on every tick")
            }
            Some(FaultInjection::PanicInJob) if !self.injected && self.job_ticks >= 20 => {
                self.injected = true;
                panic!("injected fault: panic in a command");
            }
            Some(FaultInjection::HangInJob) if self.job_ticks >= 20 => loop {
                std::thread::sleep(Duration::from_secs(3600));
            },
            _ => {}
        }
    }
}

impl Monitor for AgentMonitor {
    fn after_read(&mut self, snap: &Snapshot) -> Verdict {
        self.core.tick();
        self.publish(snap);
        self.inject();
        match self.core.take_hold() {
            Some(why) => Verdict::Stop(why),
            None => Verdict::Continue,
        }
    }

    fn urgent(&mut self, _now: Duration) -> bool {
        self.core.urgent()
    }

    fn gate(&mut self) -> Gate {
        match self.core.gate() {
            StepGate::Go => Gate::Go,
            StepGate::Hold => Gate::Hold,
        }
    }

    fn as_any(&mut self) -> &mut dyn Any {
        self
    }
}

fn mon(hand: &mut AnyHand) -> &mut AgentMonitor {
    hand.monitor_mut::<AgentMonitor>()
        .expect("the control thread installs its monitor before anything else")
}

/// What an error says of the hardware (or its model), if it is in trouble and not the command:
/// the supervisor decides what that trouble does (a fault, or the end).
fn trouble_of(e: &ControlError, at: Duration) -> Option<Trouble> {
    match e {
        ControlError::DeadBus { .. } => Some(Trouble::Silent {
            error: e.to_string(),
            at,
        }),
        ControlError::ServoFault { .. }
        | ControlError::ServoSilent { .. }
        | ControlError::Bus(_) => Some(Trouble::Hardware(e.to_string())),
        _ => None,
    }
}

/// A connected hand, the simulated bank behind it (if any) and what keeps the backend alive.
pub type Built = (AnyHand, Option<Arc<Mutex<ServoBank>>>, Box<dyn Any + Send>);

/// Why the control thread ends (the agent says so and its process exits non-zero).
#[derive(Debug, thiserror::Error)]
pub enum EndError {
    #[error(transparent)]
    Config(#[from] tasks::ConfigError),
    /// The hand could not be connected.
    #[error(transparent)]
    Connect(#[from] ControlError),
    #[error(transparent)]
    Emulator(#[from] crate::emulator::EmulatorError),
    #[error("homing: {0}")]
    Homing(#[source] ControlError),
    /// The supervisor ended the agent: silence past the dead-bus limit, too many panics.
    #[error("{0}")]
    Supervisor(String),
}

/// The control thread's body. `build` connects the hand (it runs on this thread).
pub fn run(
    ac: ActorConfig,
    mailbox: Mailbox<Command, AgentState>,
    out: std::sync::mpsc::Sender<Out>,
    build: impl FnOnce() -> Result<Built, EndError>,
) {
    let out2 = out.clone();
    agent_runtime::actor::run_thread(out, move || {
        body(ac, mailbox, out2, build).map_err(|e| format!("{e:#}"))
    });
}

fn body(
    ac: ActorConfig,
    mailbox: Mailbox<Command, AgentState>,
    out: std::sync::mpsc::Sender<Out>,
    build: impl FnOnce() -> Result<Built, EndError>,
) -> Result<(), EndError> {
    let (mut hand, bank, _keep) = build()?;
    let name = ac.cfg.spec.name.clone();
    // The hand's own settings: its bus's dead limit, and whether a world measures the grasp.
    let mut settings = ac.settings.clone();
    settings.dead_after =
        Duration::try_from_secs_f64(ac.cfg.spec.control.dead_bus_s).unwrap_or(settings.dead_after);
    settings.infer_holding = bank.is_none();
    let loaded: Vec<String> = [(0usize, "base"), (4, "aux")]
        .into_iter()
        .filter(|&(j, _)| hand.inherited()[j].loaded)
        .map(|(_, g)| g.to_string())
        .collect();
    hand.set_monitor(Box::new(AgentMonitor {
        core: Core::new(settings, mailbox, out, ac.wall, super::initial_state(&name)),
        world: bank.clone(),
        first_id: ac.cfg.spec.first_id,
        hand: name.clone(),
        loaded_jaws: loaded.clone(),
        inject: ac.inject,
        injected: false,
        job_ticks: 0,
        last_q: [0.0; JOINT_COUNT],
    }));
    let cal_zero = backend::calibration(&ac.cfg)
        .ok()
        .flatten()
        .map(|c| c.zero_counts);
    if !loaded.is_empty() {
        tracing::warn!(
            "hand `{name}`: jaw(s) {loaded:?} are squeezing something at start: not homing, \
             holding kept (holding: unknown); home only on command"
        );
        if let Some(z) = cal_zero {
            hand.set_zero(z);
        }
        mon(&mut hand)
            .core
            .handle(Input::Homing(HomingPhase::SkippedLoaded));
    } else if mon(&mut hand).core.sup.estop_latched() {
        tracing::warn!(
            "hand `{name}`: e-stopped before this process started: not homing (home on command \
             after a reset)"
        );
        if let Some(z) = cal_zero {
            hand.set_zero(z);
        }
    } else if ac.home_on_start {
        mon(&mut hand)
            .core
            .handle(Input::Homing(HomingPhase::Started));
        match hand.home_at_start() {
            Ok(_) => {}
            Err(ControlError::Aborted(why)) => {
                tracing::warn!("homing at start stopped: {why}; the hand is not homed")
            }
            Err(e) => return Err(EndError::Homing(e)),
        }
        hand.take_stop();
        mon(&mut hand).core.handle(Input::Homing(HomingPhase::Done));
    } else {
        if let Some(z) = cal_zero {
            hand.set_zero(z);
        }
        mon(&mut hand).core.handle(Input::Homing(HomingPhase::Done));
    }
    let mut ctl = Control {
        cfg: ac.cfg,
        lib: ac.lib,
        bank,
    };
    loop {
        if mon(&mut hand).core.shutdown {
            let _ = hand.write_now();
            return Ok(());
        }
        match catch_unwind(AssertUnwindSafe(|| hand.tick())) {
            Ok(Ok(())) => {
                hand.take_stop();
                let core = &mut mon(&mut hand).core;
                core.clean(Clean::Tick);
                core.clean(Clean::Answer);
            }
            Ok(Err(e)) => ctl.on_error(&mut hand, e)?,
            Err(p) => ctl.on_panic(&mut hand, &panic_text(&*p))?,
        }
        if mon(&mut hand).core.sup.take_reset() {
            if let Err(e) = hand.reset() {
                mon(&mut hand)
                    .core
                    .handle(Input::Fault(format!("reset: {e}")));
            }
        }
        if let Some(job) = mon(&mut hand).core.sup.take_job_to_start() {
            ctl.run_job(&mut hand, job)?;
        }
    }
}

/// The job runner's own state.
struct Control {
    cfg: HandConfig,
    lib: Library,
    bank: Option<Arc<Mutex<ServoBank>>>,
}

impl Control {
    /// A tick failed: the supervisor says whether it is a fault (the hold is written) or the end.
    fn on_error(&mut self, hand: &mut AnyHand, e: ControlError) -> Result<(), EndError> {
        let now = hand.clock().now();
        tracing::error!("hand `{}`: {e}", self.cfg.spec.name);
        let trouble = trouble_of(&e, now).unwrap_or_else(|| Trouble::Hardware(e.to_string()));
        let m = &mut mon(hand).core;
        if let Err(why) = m.trouble(trouble) {
            let _ = hand.write_now();
            return Err(EndError::Supervisor(why));
        }
        m.drain();
        let snap = hand.snapshot();
        mon(hand).publish(&snap);
        hand.wait_period();
        Ok(())
    }

    /// A panic on the control thread: hold at the servos; the supervisor says whether it goes
    /// on (in `fault`) or ends.
    fn on_panic(&mut self, hand: &mut AnyHand, msg: &str) -> Result<(), EndError> {
        tracing::error!("control thread panicked: {msg}; holding");
        let held = catch_unwind(AssertUnwindSafe(|| {
            hand.hold_here();
            hand.write_now()
        }));
        if !matches!(held, Ok(Ok(()))) {
            tracing::error!("could not write the hold after a panic");
        }
        if let Err(why) = mon(hand).core.trouble(Trouble::Panic(msg.to_string())) {
            return Err(EndError::Supervisor(why));
        }
        let snap = hand.snapshot();
        mon(hand).publish(&snap);
        hand.wait_period();
        Ok(())
    }

    fn run_job(&mut self, hand: &mut AnyHand, job: ToAgent) -> Result<(), EndError> {
        let id = job.id.clone();
        mon(hand).job_ticks = 0;
        if let Some(why) = mon(hand).core.sup.stop_reason().map(str::to_string) {
            // Stopped before it started.
            mon(hand).core.end_job(id, JobOutcome::Failed(why));
            return Ok(());
        }
        let r = catch_unwind(AssertUnwindSafe(|| self.execute(hand, &job)));
        hand.take_stop();
        let outcome = match r {
            Ok(Ok(ev)) => JobOutcome::Done(ev),
            Ok(Err(e)) => {
                let now = hand.clock().now();
                if let Some(t) = e.control().and_then(|c| trouble_of(c, now)) {
                    if let Err(why) = mon(hand).core.trouble(t) {
                        mon(hand).core.end_job(id, JobOutcome::Failed(why.clone()));
                        return Err(EndError::Supervisor(why));
                    }
                }
                JobOutcome::Failed(e.to_string())
            }
            Err(p) => {
                let msg = panic_text(&*p);
                self.on_panic(hand, &msg)?;
                JobOutcome::Panicked(format!("control thread panicked: {msg}"))
            }
        };
        // A release of both jaws or a home, run to its end, leaves no jaw squeezing (the
        // supervisor infers the grasp itself where no world measures it).
        if matches!(outcome, JobOutcome::Done(_)) && job.command.after_done() == AfterDone::Opens {
            mon(hand).loaded_jaws.clear();
        }
        mon(hand).core.end_job(id, outcome);
        Ok(())
    }

    /// Runs one accepted command to its end.
    fn execute(&mut self, hand: &mut AnyHand, job: &ToAgent) -> Result<Event, ExecError> {
        // On simulated servos the joints' truth is known; on hardware nothing verified it.
        let ok = Event::Finished {
            success: self.bank.is_some().then_some(true),
            reasons: vec![],
            hand_s: 0.0,
            readings: vec![],
        };
        match &job.command {
            Command::RunProcedure(req) => {
                let tx = Some(mon(hand).core.sender());
                let id = job.id.clone();
                let mut observe = |p: Progress, file: &str| {
                    let event = match p {
                        Progress::StepStarted { line, primitive } => Event::StepStarted {
                            step: format!("{file}:{line} {primitive}"),
                        },
                        Progress::StepFinished { line } => Event::StepFinished {
                            step: format!("{file}:{line}"),
                        },
                        Progress::Measured { name, value } => Event::Measurement { name, value },
                    };
                    if let Some(tx) = &tx {
                        let _ = tx.send(Msg::Progress {
                            id: id.clone(),
                            event,
                        });
                    }
                };
                let done = execute_procedure(
                    hand,
                    self.bank.as_ref(),
                    &self.cfg,
                    &self.lib,
                    req,
                    &mut observe,
                )?;
                Ok(Event::Finished {
                    success: done.success,
                    reasons: done.reasons,
                    hand_s: done.hand_s,
                    readings: done.readings,
                })
            }
            Command::Home => {
                hand.home()?;
                Ok(ok)
            }
            m @ Command::Move { .. } => {
                if let Some(jm) = JointMove::of_command(m) {
                    hand.execute(&[jm])?;
                }
                Ok(ok)
            }
            Command::Release { gripper } => {
                hand.execute(&crate::control::release_moves(&self.cfg.spec, *gripper))?;
                Ok(ok)
            }
            _ => Ok(ok),
        }
    }
}
