//! The hand agent: one hand as a zenoh peer (`hand-agent run`).
//!
//! A control thread owns the hand (any backend) and ticks it at the control rate all the time,
//! so standing orders, and with them every grasp, are kept whatever the network does. The async
//! side serves commands on `…/hand/<name>/cmd`, publishes `…/state` after every tick and
//! `…/event` as things happen, declares the agent's liveliness token, and watches the
//! liveliness of the orchestrator run that commanded it.
//!
//! Safety: a stop, or the commanding orchestrator's liveliness token going away, sets the abort
//! flag; the move in progress ends, the hand goes to its safe hold (closing jaws keep squeezing)
//! and no further step runs. Only an explicit `release` opens a gripper; a procedure on another
//! object while one is held is refused. A second agent for the same hand is refused at start.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::Duration;

use tasks::config::BackendKind;
use tasks::object::{Library, ObjectSpec, Operation};
pub use tasks::protocol::ProcedureRequest;
use tasks::protocol::{
    self, AgentEvent, AgentState, Command, Event, FromAgent, ToAgent, WireError, VERSION,
};
use tasks::{HandConfig, JOINT_COUNT};
use zenoh::sample::SampleKind;

use crate::backend::{self, AnyHand};
use crate::bus::{FeetechBus, MemoryLink};
use crate::clock::{PacedClock, SimClock};
use crate::control::{Hand, JointMove, Snapshot};
use crate::emulator::EmulatorThread;
use crate::eval::pads;
use crate::procedure::{self, Progress};
use crate::sim::world::ObjectWorld;
use crate::sim::ServoBank;

/// Which hardware the agent drives.
#[derive(Debug, Clone, PartialEq)]
pub enum Backend {
    /// In-memory simulated bus, paced to `time_scale` x real time.
    Sim,
    /// The servo emulator on a pseudo-terminal in this process (wall clock).
    Pty,
    /// A real serial device.
    Serial(PathBuf),
}

/// Zenoh session settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ZenohOptions {
    /// "peer" (default) or "client" (of a router).
    pub mode: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub multicast: bool,
}

impl Default for ZenohOptions {
    fn default() -> Self {
        ZenohOptions {
            mode: "peer".into(),
            listen: vec![],
            connect: vec![],
            multicast: false,
        }
    }
}

impl ZenohOptions {
    pub fn config(&self) -> anyhow::Result<zenoh::Config> {
        let mut c = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, k: &str, v: String| {
            c.insert_json5(k, &v)
                .map_err(|e| anyhow::anyhow!("zenoh config `{k}` = {v}: {e}"))
        };
        set(&mut c, "mode", serde_json::to_string(&self.mode)?)?;
        set(
            &mut c,
            "listen/endpoints",
            serde_json::to_string(&self.listen)?,
        )?;
        set(
            &mut c,
            "connect/endpoints",
            serde_json::to_string(&self.connect)?,
        )?;
        set(
            &mut c,
            "scouting/multicast/enabled",
            self.multicast.to_string(),
        )?;
        Ok(c)
    }
}

#[derive(Debug, Clone)]
pub struct AgentOptions {
    pub hand_file: PathBuf,
    /// Folder with procedures/ and objects/.
    pub config_dir: PathBuf,
    pub backend: Backend,
    pub time_scale: f64,
    pub zenoh: ZenohOptions,
    pub home_on_start: bool,
    /// If set, commands must carry this token; others are dropped and logged.
    pub token: Option<String>,
}

/// How a procedure ended: the world's verdict (None without a simulated world), the reasons,
/// and the hand time it took.
#[derive(Debug, Clone)]
pub struct Done {
    pub success: Option<bool>,
    pub reasons: Vec<String>,
    pub hand_s: f64,
}

/// Checks a request against the library and the hand: the object, the procedure, parameter
/// overrides (kinds and ranges), reversibility and every measurement-free target. Nothing moves.
pub fn prepare(
    cfg: &HandConfig,
    lib: &Library,
    req: &ProcedureRequest,
) -> Result<(ObjectSpec, tasks::procedure::Procedure), String> {
    let mut obj: ObjectSpec = lib
        .objects
        .iter()
        .find(|o| o.name == req.object)
        .cloned()
        .ok_or_else(|| format!("unknown object `{}`", req.object))?;
    let pname = req
        .procedure
        .clone()
        .unwrap_or_else(|| obj.procedure.clone());
    let proc = lib
        .procedures
        .get(&pname)
        .cloned()
        .ok_or_else(|| format!("unknown procedure `{pname}`"))?;
    for (k, v) in &req.params {
        let kind = proc
            .params
            .get(k)
            .ok_or_else(|| format!("procedure `{pname}` has no parameter `{k}`"))?;
        kind.check(*v, &cfg.spec)
            .map_err(|m| format!("parameter `{k}`: {m}"))?;
        obj.params.insert(k.clone(), *v);
    }
    if let Some(k) = proc.params.keys().find(|k| !obj.params.contains_key(*k)) {
        return Err(format!(
            "object `{}` lacks parameter `{k}` of procedure `{pname}`",
            req.object
        ));
    }
    if req.reverse {
        if !proc.reversible {
            return Err(format!("procedure `{pname}` is not reversible"));
        }
        obj.operation = Operation::Reverse;
    }
    procedure::precheck(&proc, &obj, &cfg.spec).map_err(|e| e.to_string())?;
    Ok((obj, proc))
}

/// Runs a request on a homed hand: on a simulated backend the object is put in the world first
/// (once: the arm has presented it), and the world judges the result.
pub fn execute_procedure<B: crate::bus::ServoBus, C: crate::clock::Clock>(
    hand: &mut Hand<B, C>,
    bank: Option<&Arc<Mutex<ServoBank>>>,
    cfg: &HandConfig,
    lib: &Library,
    req: &ProcedureRequest,
    observe: &mut dyn FnMut(Progress, &str),
) -> Result<Done, String> {
    let (obj, proc) = prepare(cfg, lib, req)?;
    let t0 = hand.clock().now();
    if let Some(bank) = bank {
        let (placed, other_held) = {
            let b = bank.lock().unwrap();
            match b.world(cfg.spec.first_id) {
                Some(w) if w.spec.name == obj.name => (true, None),
                Some(w) if w.lifted && !w.dropped => (false, Some(w.spec.name.clone())),
                _ => (false, None),
            }
        };
        if let Some(held) = other_held {
            // Never let go of one object to take another: that takes an explicit release.
            return Err(format!("hand holds `{held}`: release it first"));
        }
        if !placed {
            let s = &cfg.spec;
            hand.execute(&[
                JointMove::free(0, s.joints[0].max_mm, 40.0, 300),
                JointMove::free(4, s.joints[4].max_mm, 40.0, 300),
            ])
            .map_err(|e| e.to_string())?;
            bank.lock()
                .unwrap()
                .place_object(s.first_id, ObjectWorld::new(obj.clone(), pads(cfg)));
        }
    }
    let file = proc.file.display().to_string();
    let outcome = procedure::run_observed(hand, &proc, &obj, &mut |p| observe(p, &file));
    if let Some(e) = outcome.error {
        return Err(e.to_string());
    }
    // Let the grasp settle, then ask the world.
    hand.hold(Duration::from_millis(300))
        .map_err(|e| e.to_string())?;
    let hand_s = (hand.clock().now() - t0).as_secs_f64();
    let (success, reasons) = match bank {
        Some(bank) => {
            let b = bank.lock().unwrap();
            match b.world(cfg.spec.first_id) {
                Some(w) => {
                    let why = w.judge_with(req.success.as_deref().unwrap_or(&obj.success));
                    (Some(why.is_empty()), why)
                }
                None => (Some(false), vec!["no object in the simulated world".into()]),
            }
        }
        None => (None, vec![]),
    };
    Ok(Done {
        success,
        reasons,
        hand_s,
    })
}

/// Shared between the control thread and the async side.
struct Shared {
    hand: String,
    state: Mutex<AgentState>,
    abort: Arc<AtomicBool>,
    abort_reason: Arc<Mutex<String>>,
    busy: AtomicBool,
    /// The orchestrator run whose command is running.
    run: Mutex<Option<String>>,
    seq: Mutex<u64>,
}

impl Shared {
    fn stop(&self, why: &str) {
        *self.abort_reason.lock().unwrap() = why.to_string();
        self.abort.store(true, Ordering::SeqCst);
    }
}

/// Publishes an event with the next sequence number and the current hand time.
fn emit(
    shared: &Shared,
    out: &tokio::sync::mpsc::UnboundedSender<Out>,
    id: Option<&str>,
    event: Event,
) {
    let seq = {
        let mut s = shared.seq.lock().unwrap();
        *s += 1;
        *s
    };
    let t_s = shared.state.lock().unwrap().t_s;
    let _ = out.send(Out::Event(AgentEvent {
        version: VERSION,
        hand: shared.hand.clone(),
        t_s,
        seq,
        id: id.map(str::to_string),
        event,
    }));
}

enum Out {
    State(AgentState),
    Event(AgentEvent),
}

struct Job {
    msg: ToAgent,
}

fn idle_state(hand: &str) -> AgentState {
    AgentState {
        version: VERSION,
        hand: hand.into(),
        t_s: 0.0,
        homed: false,
        q_mm: [0.0; JOINT_COUNT],
        speed_mm_s: [0.0; JOINT_COUNT],
        effort: [0; JOINT_COUNT],
        contact: [false; JOINT_COUNT],
        activity: "starting".into(),
        step: None,
        holding: None,
        fault: None,
    }
}

/// The hand and what it needs, living on the control thread.
struct Control {
    shared: Arc<Shared>,
    hand: AnyHand,
    bank: Option<Arc<Mutex<ServoBank>>>,
    _emu: Option<EmulatorThread>,
    cfg: HandConfig,
    lib: Library,
    out: tokio::sync::mpsc::UnboundedSender<Out>,
}

impl Control {
    fn event(&self, id: Option<&str>, event: Event) {
        emit(&self.shared, &self.out, id, event);
    }

    fn set_activity(&self, a: &str, step: Option<String>) {
        let mut s = self.shared.state.lock().unwrap();
        s.activity = a.into();
        s.step = step;
    }

    fn world_holding(&self) -> Option<String> {
        let bank = self.bank.as_ref()?.lock().unwrap();
        let w = bank.world(self.cfg.spec.first_id)?;
        (w.lifted && !w.dropped).then(|| w.spec.name.clone())
    }

    /// Runs one accepted job to its end (events report how it went).
    fn run_job(&mut self, job: Job) {
        let id = job.msg.id.clone();
        let res = match job.msg.command.clone() {
            Command::RunProcedure(req) => self.run_procedure(&id, &req),
            Command::Home => self.hand.home().map(|_| ()).map_err(|e| e.to_string()),
            Command::Move {
                joint,
                target_mm,
                speed_mm_s,
                effort,
            } => self
                .hand
                .execute(&[JointMove::free(joint, target_mm, speed_mm_s, effort)])
                .map(|_| ())
                .map_err(|e| e.to_string()),
            Command::Release { gripper } => {
                let joints: &[usize] = match gripper.as_str() {
                    "base" => &[0],
                    "aux" => &[4],
                    _ => &[0, 4],
                };
                let moves: Vec<JointMove> = joints
                    .iter()
                    .map(|&j| JointMove::free(j, self.cfg.spec.joints[j].max_mm, 30.0, 300))
                    .collect();
                let r = self
                    .hand
                    .execute(&moves)
                    .map(|_| ())
                    .map_err(|e| e.to_string());
                self.shared.state.lock().unwrap().holding = self.world_holding();
                r
            }
            Command::Hold | Command::Stop | Command::Status => Ok(()),
        };
        let aborted = self.shared.abort.load(Ordering::SeqCst);
        match res {
            Ok(()) if !aborted => {
                if !matches!(job.msg.command, Command::RunProcedure(_)) {
                    self.event(
                        Some(&id),
                        Event::Finished {
                            success: Some(true),
                            reasons: vec![],
                            hand_s: 0.0,
                        },
                    );
                }
            }
            Ok(()) | Err(_) if aborted => {
                let why = self.shared.abort_reason.lock().unwrap().clone();
                self.event(Some(&id), Event::Stopped { reason: why });
            }
            Err(e) => self.event(Some(&id), Event::Failed { reason: e }),
            Ok(()) => {}
        }
        self.shared.busy.store(false, Ordering::SeqCst);
        *self.shared.run.lock().unwrap() = None;
        let act = if aborted { "stopped" } else { "idle" };
        self.set_activity(act, None);
    }

    fn run_procedure(&mut self, id: &str, req: &ProcedureRequest) -> Result<(), String> {
        self.set_activity(&format!("running {id}"), None);
        let out = self.out.clone();
        let shared = self.shared.clone();
        let mut observe = |p: Progress, file: &str| {
            let ev = match p {
                Progress::StepStarted { line, primitive } => {
                    let step = format!("{file}:{line} {primitive}");
                    shared.state.lock().unwrap().step = Some(step.clone());
                    Event::StepStarted { step }
                }
                Progress::StepFinished { line } => Event::StepFinished {
                    step: format!("{file}:{line}"),
                },
                Progress::Measured { name, value } => Event::Measurement { name, value },
            };
            emit(&shared, &out, Some(id), ev);
        };
        let done = execute_procedure(
            &mut self.hand,
            self.bank.as_ref(),
            &self.cfg,
            &self.lib,
            req,
            &mut observe,
        )?;
        self.shared.state.lock().unwrap().holding = self.world_holding();
        self.event(
            Some(id),
            Event::Finished {
                success: done.success,
                reasons: done.reasons,
                hand_s: done.hand_s,
            },
        );
        Ok(())
    }

    /// The control loop: jobs when they come, standing orders always.
    fn serve(mut self, jobs: mpsc::Receiver<Job>) {
        loop {
            match jobs.try_recv() {
                Ok(job) => self.run_job(job),
                Err(mpsc::TryRecvError::Empty) => {
                    if let Err(e) = self.hand.tick() {
                        let msg = e.to_string();
                        self.shared.state.lock().unwrap().fault = Some(msg.clone());
                        self.event(None, Event::Fault { reason: msg });
                        std::thread::sleep(Duration::from_millis(200));
                    }
                }
                Err(mpsc::TryRecvError::Disconnected) => return,
            }
        }
    }
}

/// A connected hand, the simulated bank behind it (if any) and the emulator serving it (if any).
type Built = (
    AnyHand,
    Option<Arc<Mutex<ServoBank>>>,
    Option<EmulatorThread>,
);

fn build_hand(opts: &AgentOptions, cfg: &HandConfig) -> anyhow::Result<Built> {
    let cal = backend::calibration(cfg)?;
    Ok(match &opts.backend {
        Backend::Sim => {
            let bank = Arc::new(Mutex::new(backend::sim_bank(cfg, cal.as_ref())));
            let sim = SimClock::new();
            let b = &cfg.spec.bus;
            let bus = FeetechBus::new(
                MemoryLink::new(bank.clone(), sim.clone()),
                Duration::from_millis(b.timeout_ms),
                b.retries,
            );
            let hand = Hand::connect(
                cfg.spec.clone(),
                cal,
                Box::new(bus) as Box<dyn crate::bus::ServoBus>,
                Box::new(PacedClock::new(sim, opts.time_scale)) as Box<dyn crate::clock::Clock>,
            )?;
            (hand, Some(bank), None)
        }
        Backend::Pty => {
            let link = std::env::temp_dir().join(format!(
                "hand-{}-{}.pty",
                cfg.spec.name,
                std::process::id()
            ));
            let emu = EmulatorThread::spawn(&link, backend::sim_bank(cfg, cal.as_ref()))?;
            let hand = backend::connect_serial(cfg, &link, BackendKind::Emulated)?;
            let bank = emu.bank.clone();
            (hand, Some(bank), Some(emu))
        }
        Backend::Serial(port) => (
            backend::connect_serial(cfg, port, BackendKind::Hardware)?,
            None,
            None,
        ),
    })
}

fn reply(hand: &str, id: &str, r: Result<(), String>, state: Option<AgentState>) -> FromAgent {
    FromAgent {
        version: VERSION,
        id: id.into(),
        hand: hand.into(),
        ok: r.is_ok(),
        error: r.err(),
        state,
    }
}

/// Runs the agent until `shutdown` resolves. Refuses to start if another agent serves the hand.
pub async fn run_agent(
    opts: AgentOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let cfg = HandConfig::load(&opts.hand_file)?;
    let lib = Library::load(&opts.config_dir, &cfg.spec)?;
    let name = cfg.spec.name.clone();
    // Kept on the async side to refuse bad commands before they reach the hand.
    let (check_cfg, check_lib) = (cfg.clone(), lib.clone());
    let session = zenoh::open(opts.zenoh.config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    // A second process claiming the same hand is refused.
    let existing = session
        .liveliness()
        .get(protocol::hand_alive(&name))
        .timeout(Duration::from_millis(500))
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    if let Ok(r) = existing.recv_async().await {
        if r.result().is_ok() {
            anyhow::bail!(
                "hand `{name}` is already served by another agent: refusing to claim it twice"
            );
        }
    }
    let _token = session
        .liveliness()
        .declare_token(protocol::hand_alive(&name))
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;

    let shared = Arc::new(Shared {
        hand: name.clone(),
        state: Mutex::new(idle_state(&name)),
        abort: Arc::new(AtomicBool::new(false)),
        abort_reason: Arc::new(Mutex::new(String::new())),
        busy: AtomicBool::new(false),
        run: Mutex::new(None),
        seq: Mutex::new(0),
    });
    let (out_tx, mut out_rx) = tokio::sync::mpsc::unbounded_channel::<Out>();
    let (job_tx, job_rx) = mpsc::channel::<Job>();

    // The control thread: build the hand there (it is not Send across await points).
    let (ready_tx, ready_rx) = tokio::sync::oneshot::channel::<Result<(), String>>();
    {
        let shared = shared.clone();
        let out = out_tx.clone();
        let opts = opts.clone();
        std::thread::Builder::new()
            .name(format!("hand-{name}"))
            .spawn(move || {
                let built = build_hand(&opts, &cfg);
                let (mut hand, bank, emu) = match built {
                    Ok(x) => x,
                    Err(e) => {
                        let _ = ready_tx.send(Err(format!("{e:#}")));
                        return;
                    }
                };
                hand.set_abort(shared.abort.clone(), shared.abort_reason.clone());
                let (sh, o, world) = (shared.clone(), out.clone(), bank.clone());
                let first_id = cfg.spec.first_id;
                hand.set_tick_hook(Box::new(move |s: &Snapshot| {
                    // What the simulated world says is held, every tick.
                    let holding = world.as_ref().and_then(|b| {
                        let b = b.lock().unwrap();
                        let w = b.world(first_id)?;
                        (w.lifted && !w.dropped).then(|| w.spec.name.clone())
                    });
                    let st = {
                        let mut st = sh.state.lock().unwrap();
                        st.t_s = s.t.as_secs_f64();
                        if let Some(q) = s.q_mm {
                            st.q_mm = q;
                            st.homed = true;
                        }
                        st.speed_mm_s = s.speed_mm_s;
                        st.effort = std::array::from_fn(|j| s.orders[j].effort);
                        st.contact = s.contact;
                        if world.is_some() {
                            st.holding = holding;
                        }
                        st.clone()
                    };
                    let _ = o.send(Out::State(st));
                }));
                if opts.home_on_start {
                    if let Err(e) = hand.home() {
                        let _ = ready_tx.send(Err(format!("homing: {e}")));
                        return;
                    }
                } else if let Some(c) = backend::calibration(&cfg).ok().flatten() {
                    hand.set_zero(c.zero_counts);
                }
                let ctl = Control {
                    shared: shared.clone(),
                    hand,
                    bank,
                    _emu: emu,
                    cfg,
                    lib,
                    out,
                };
                ctl.set_activity("idle", None);
                let _ = ready_tx.send(Ok(()));
                ctl.serve(job_rx);
            })?;
    }
    ready_rx
        .await
        .map_err(|_| anyhow::anyhow!("control thread ended"))?
        .map_err(anyhow::Error::msg)?;

    let state_pub = session
        .declare_publisher(protocol::hand_state(&name))
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let event_pub = session
        .declare_publisher(protocol::hand_event(&name))
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let publisher = tokio::spawn(async move {
        while let Some(m) = out_rx.recv().await {
            let r = match m {
                Out::State(s) => state_pub.put(protocol::encode(&s)).await,
                Out::Event(e) => {
                    tracing::info!(event = ?e.event, id = ?e.id, "event");
                    event_pub.put(protocol::encode(&e)).await
                }
            };
            if let Err(e) = r {
                tracing::warn!("publish: {e}");
            }
        }
    });

    // Watch orchestrator runs: the one commanding us going away stops us (grasps kept).
    let watch = session
        .liveliness()
        .declare_subscriber(format!("{}/orchestrator/*/alive", protocol::ROOT))
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    {
        let shared = shared.clone();
        tokio::spawn(async move {
            while let Ok(s) = watch.recv_async().await {
                if s.kind() != SampleKind::Delete {
                    continue;
                }
                let key = s.key_expr().as_str().to_string();
                let run = shared.run.lock().unwrap().clone();
                if let Some(r) = run {
                    if key == protocol::orchestrator_alive(&r) && shared.busy.load(Ordering::SeqCst)
                    {
                        tracing::warn!("orchestrator run `{r}` went away: stopping, grasps kept");
                        shared.stop(&format!("orchestrator run `{r}` went away"));
                    }
                }
            }
        });
    }

    let ping = session
        .declare_queryable(protocol::hand_ping(&name))
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    tokio::spawn(async move {
        while let Ok(q) = ping.recv_async().await {
            let _ = q.reply(q.key_expr().clone(), Vec::<u8>::new()).await;
        }
    });
    let queryable = session
        .declare_queryable(protocol::hand_cmd(&name))
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    println!("hand-agent `{name}` ready");
    let serve = async {
        while let Ok(q) = queryable.recv_async().await {
            let bytes = q
                .payload()
                .map(|p| p.to_bytes().to_vec())
                .unwrap_or_default();
            let msg: ToAgent = match protocol::decode(&bytes) {
                Ok(m) => m,
                Err(e) => {
                    tracing::warn!("dropped a command: {e}");
                    let id = serde_json::from_slice::<serde_json::Value>(&bytes)
                        .ok()
                        .and_then(|v| v.get("id").and_then(|i| i.as_str()).map(str::to_string))
                        .unwrap_or_default();
                    let msg = match &e {
                        WireError::Version { .. } => format!("refused: {e}"),
                        WireError::Malformed(_) => format!("dropped: {e}"),
                    };
                    let r = reply(&name, &id, Err(msg), None);
                    let _ = q.reply(q.key_expr().clone(), protocol::encode(&r)).await;
                    continue;
                }
            };
            if let Some(t) = &opts.token {
                if msg.token.as_deref() != Some(t.as_str()) {
                    tracing::warn!("dropped an unauthenticated command `{}`", msg.id);
                    let r = reply(
                        &name,
                        &msg.id,
                        Err("dropped: unauthenticated (no or wrong token)".into()),
                        None,
                    );
                    let _ = q.reply(q.key_expr().clone(), protocol::encode(&r)).await;
                    continue;
                }
            }
            // Refuse what cannot run before it reaches the hand: nothing changes.
            let refusal = match &msg.command {
                Command::RunProcedure(req) => prepare(&check_cfg, &check_lib, req).err(),
                Command::Move {
                    joint,
                    target_mm,
                    speed_mm_s,
                    effort,
                } => check_cfg
                    .spec
                    .check_move(*joint, *target_mm, *speed_mm_s, *effort)
                    .err()
                    .map(|e| e.to_string()),
                Command::Release { gripper }
                    if !["base", "aux", "both"].contains(&gripper.as_str()) =>
                {
                    Some(format!("unknown gripper `{gripper}` (base, aux, both)"))
                }
                _ => None,
            };
            let refusal = refusal.or_else(|| match &msg.command {
                Command::RunProcedure(req) => {
                    let held = shared.state.lock().unwrap().holding.clone();
                    held.filter(|h| *h != req.object)
                        .map(|h| format!("hand holds `{h}`: release it first"))
                }
                _ => None,
            });
            if let Some(why) = refusal {
                let r = reply(&name, &msg.id, Err(why), None);
                let _ = q.reply(q.key_expr().clone(), protocol::encode(&r)).await;
                continue;
            }
            let state = || Some(shared.state.lock().unwrap().clone());
            let r = match &msg.command {
                Command::Status => reply(&name, &msg.id, Ok(()), state()),
                Command::Stop => {
                    shared.stop("stop command");
                    reply(&name, &msg.id, Ok(()), state())
                }
                _ if shared.busy.load(Ordering::SeqCst) => {
                    let act = shared.state.lock().unwrap().activity.clone();
                    reply(&name, &msg.id, Err(format!("busy: {act}")), state())
                }
                _ => {
                    shared.busy.store(true, Ordering::SeqCst);
                    shared.abort.store(false, Ordering::SeqCst);
                    *shared.run.lock().unwrap() = msg.run.clone();
                    let id = msg.id.clone();
                    match job_tx.send(Job { msg }) {
                        Ok(()) => reply(&name, &id, Ok(()), None),
                        Err(_) => reply(&name, &id, Err("control thread gone".into()), None),
                    }
                }
            };
            if let Err(e) = q.reply(q.key_expr().clone(), protocol::encode(&r)).await {
                tracing::warn!("reply: {e}");
            }
        }
    };
    tokio::select! {
        _ = serve => {},
        _ = shutdown => {},
    }
    // Leaving: stop, keep grasps. The control thread ends with the job channel.
    shared.stop("agent shutting down");
    drop(job_tx);
    publisher.abort();
    let _ = session.close().await;
    Ok(())
}
