//! The zenoh side of the agent (`hand-agent run`). It serves `…/hand/<name>/cmd` (static
//! checks here; what depends on state goes to the actor, which answers within a tick), publishes
//! `…/state` and `…/event`, declares the claim token `…/alive` before homing (a second agent for
//! the hand is refused), forwards heartbeats, run liveliness and e-stops to the actor, and watches
//! the control thread: if its state stream stops for a second or the thread ends, the agent
//! withdraws its token and exits non-zero. It is never a zombie that looks alive. Events are kept
//! in a bounded [`log`](super::log) served at `…/events?since=N`; replies carry this computer's
//! clock, and `status` replies the configuration [fingerprint](tasks::fingerprint).

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tasks::config::BackendKind;
use tasks::object::Library;
use tasks::protocol::{
    self, AgentEvent, AgentState, Command, EStop, FromAgent, Heartbeat, ToAgent, WireError, VERSION,
};
use tasks::HandConfig;
use zenoh::sample::SampleKind;
use zenoh::Wait;

pub use super::actor::FaultInjection;
use super::actor::{ActorConfig, Built, Msg, Out};
use super::{actor, log, prepare, supervisor};
use crate::backend;
use crate::bus::{FeetechBus, MemoryLink};
use crate::clock::{PacedClock, SimClock};
use crate::control::Hand;
use crate::emulator::EmulatorThread;
pub use crate::net::ZenohOptions;

/// How long the actor may take to answer a command before the agent calls it stalled.
const ACTOR_REPLY: Duration = Duration::from_secs(2);
/// The watchdog: the state stream may pause this long before the agent gives up.
const WATCHDOG: Duration = Duration::from_secs(1);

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
    pub token: Option<tasks::secret::Secret>,
    /// Stop (grasps kept) this long after the served run's last heartbeat.
    pub deadman_ms: u64,
    /// For tests of the supervision: a fault injected into the control thread.
    pub inject: Option<FaultInjection>,
}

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
            (hand, Some(bank), Box::new(()))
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
            (hand, Some(bank), Box::new(emu))
        }
        Backend::Serial(port) => (
            backend::connect_serial(cfg, port, BackendKind::Hardware)?,
            None,
            Box::new(()),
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
        clock_s: None,
        fingerprint: None,
        agent: None,
    }
}

/// The id field of a payload that did not parse, for the error reply.
fn id_of(bytes: &[u8]) -> String {
    serde_json::from_slice::<serde_json::Value>(bytes)
        .ok()
        .and_then(|v| v.get("id").and_then(|i| i.as_str()).map(str::to_string))
        .unwrap_or_default()
}

/// Refuses what cannot run before it reaches the hand (nothing changes).
fn static_check(cfg: &HandConfig, lib: &Library, cmd: &Command) -> Option<String> {
    match cmd {
        Command::RunProcedure(req) => prepare(cfg, lib, req).err().map(|e| e.to_string()),
        Command::Move {
            joint,
            target_mm,
            speed_mm_s,
            effort,
            ..
        } => cfg
            .spec
            .check_move(*joint, *target_mm, *speed_mm_s, *effort)
            .err()
            .map(|e| e.to_string()),
        _ => None,
    }
}

/// This computer's clock, UNIX seconds.
pub fn clock_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn zerr(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// Runs the agent until `shutdown` resolves. Refuses to start if another agent serves the hand.
/// Returns an error (the process exits non-zero) if the control thread cannot go on.
pub async fn run_agent(
    opts: AgentOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let cfg = HandConfig::load(&opts.hand_file)?;
    let lib = Library::load(&opts.config_dir, &cfg.spec)?;
    let fingerprint = tasks::fingerprint::fingerprint(&opts.config_dir, &opts.hand_file)?;
    let info = protocol::AgentInfo {
        software: format!("hand-agent {}", env!("CARGO_PKG_VERSION")),
        backend: match &opts.backend {
            Backend::Sim => "sim".into(),
            Backend::Pty => "pty".into(),
            Backend::Serial(p) => format!("serial:{}", p.display()),
        },
    };
    let name = cfg.spec.name.clone();
    let session = zenoh::open(opts.zenoh.config()?).await.map_err(zerr)?;
    // A second process claiming the same hand is refused.
    let existing = session
        .liveliness()
        .get(protocol::hand_alive(&name))
        .timeout(Duration::from_millis(500))
        .await
        .map_err(zerr)?;
    if let Ok(r) = existing.recv_async().await {
        if r.result().is_ok() {
            anyhow::bail!(
                "hand `{name}` is already served by another agent: refusing to claim it twice"
            );
        }
    }
    let token = session
        .liveliness()
        .declare_token(protocol::hand_alive(&name))
        .await
        .map_err(zerr)?;

    // The actor's mailbox and its output.
    let (msg_tx, msg_rx) = std::sync::mpsc::channel::<Msg>();
    let (out_tx, out_rx) = std::sync::mpsc::channel::<Out>();
    let latest = Arc::new(Mutex::new(super::initial_state(&name)));
    let wall0 = Instant::now();
    let ac = ActorConfig {
        cfg: cfg.clone(),
        lib: lib.clone(),
        settings: supervisor::Settings {
            hand: name.clone(),
            deadman: Duration::from_millis(opts.deadman_ms),
            estop_clear: Duration::from_millis(1000),
        },
        home_on_start: opts.home_on_start,
        inject: opts.inject,
        wall: Box::new(move || wall0.elapsed()),
    };
    {
        let (opts, cfg, tx) = (opts.clone(), cfg.clone(), msg_tx.clone());
        std::thread::Builder::new()
            .name(format!("hand-{name}"))
            .spawn(move || {
                // A real hand's control tick is light and must be on time: real-time priority
                // where allowed. A simulated one does the simulation's work in its tick, which
                // at real-time priority could starve the computer: only a lower nice value.
                let fifo = matches!(opts.backend, Backend::Serial(_)).then_some(20);
                let prio = crate::heartbeat::raise_priority(fifo, -5);
                tracing::info!("the control thread runs at {prio}");
                actor::run(ac, (tx, msg_rx), out_tx, || build_hand(&opts, &cfg))
            })?;
    }

    // The publisher: states and events out, sequence numbers stamped here, in order.
    let state_pub = session
        .declare_publisher(protocol::hand_state(&name))
        .await
        .map_err(zerr)?;
    let event_pub = session
        .declare_publisher(protocol::hand_event(&name))
        .await
        .map_err(zerr)?;
    let (ended_tx, mut ended_rx) = tokio::sync::mpsc::unbounded_channel::<(bool, String)>();
    let (ready_tx, ready_rx) = tokio::sync::oneshot::channel::<()>();
    let last_state = Arc::new(Mutex::new(None::<Instant>));
    // Set when the agent leaves: publishing into the closing session is then no news.
    let closing = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let events = Arc::new(Mutex::new(log::Log::default()));
    {
        let (latest, last_state, name) = (latest.clone(), last_state.clone(), name.clone());
        let (events, closing) = (events.clone(), closing.clone());
        let warn = move |e: &dyn std::fmt::Display| {
            if !closing.load(std::sync::atomic::Ordering::Relaxed) {
                tracing::warn!("publish: {e}");
            }
        };
        // The actor's output is published from an OS thread of its own, with zenoh's blocking
        // API: the state stream never waits behind the async runtime's other work.
        std::thread::Builder::new()
            .name(format!("out-{name}"))
            .spawn(move || {
                let _ = crate::heartbeat::raise_priority(None, -5);
                let mut seq = 0u64;
                let mut ready = Some(ready_tx);
                while let Ok(m) = out_rx.recv() {
                    match m {
                        Out::State(mut s) => {
                            *last_state.lock().unwrap_or_else(|e| e.into_inner()) =
                                Some(Instant::now());
                            s.event_seq = seq;
                            if s.ready {
                                if let Some(tx) = ready.take() {
                                    let _ = tx.send(());
                                }
                            }
                            let bytes = protocol::encode(&*s);
                            *latest.lock().unwrap_or_else(|e| e.into_inner()) = *s;
                            if let Err(e) = state_pub.put(bytes).wait() {
                                warn(&e);
                            }
                        }
                        Out::Event { id, event } => {
                            seq += 1;
                            let t_s = latest.lock().unwrap_or_else(|e| e.into_inner()).t_s;
                            tracing::info!(event = ?event, id = ?id, "event");
                            let ev = AgentEvent {
                                version: VERSION,
                                hand: name.clone(),
                                t_s,
                                seq,
                                id,
                                event,
                                clock_s: Some(clock_s()),
                            };
                            let bytes = protocol::encode(&ev);
                            events.lock().unwrap_or_else(|e| e.into_inner()).push(ev);
                            if let Err(e) = event_pub.put(bytes).wait() {
                                warn(&e);
                            }
                        }
                        Out::Ended { fatal, why } => {
                            let _ = ended_tx.send((fatal, why));
                            return;
                        }
                    }
                }
                let _ = ended_tx.send((true, "the control thread is gone".into()));
            })?;
    }

    // Orchestrator runs going away, heartbeats and e-stops: straight into the mailbox.
    let _watch = {
        let tx = msg_tx.clone();
        session
            .liveliness()
            .declare_subscriber(format!("{}/orchestrator/*/alive", protocol::ROOT))
            .callback(move |s| {
                if s.kind() != SampleKind::Delete {
                    return;
                }
                if let Some(run) = protocol::run_of_key(s.key_expr().as_str(), "alive") {
                    let _ = tx.send(Msg::RunGone(run.to_string()));
                }
            })
            .await
            .map_err(zerr)?
    };
    // Heartbeats and e-stops go straight from zenoh's own threads into the control thread's
    // mailbox (callbacks, no async runtime between): nothing else this process does can delay
    // them.
    let _hbs = {
        let tx = msg_tx.clone();
        let warned = std::sync::atomic::AtomicU32::new(0);
        session
            .declare_subscriber(protocol::ALL_HEARTBEATS)
            .callback(move |s| {
                let key = s.key_expr().as_str();
                let r = protocol::decode::<Heartbeat>(&s.payload().to_bytes())
                    .map_err(|e| e.to_string())
                    .and_then(|h| match protocol::run_of_key(key, "heartbeat") {
                        Some(r) if r == h.run => Ok(h),
                        _ => Err(format!("run `{}` does not match its key", h.run)),
                    });
                match r {
                    Ok(h) => {
                        let _ = tx.send(Msg::Heartbeat(h));
                    }
                    Err(e) => {
                        if warned.fetch_add(1, std::sync::atomic::Ordering::Relaxed) < 20 {
                            tracing::warn!("refused a heartbeat on {key}: {e}");
                        }
                    }
                }
            })
            .await
            .map_err(zerr)?
    };
    let _estops = {
        let tx = msg_tx.clone();
        session
            .declare_subscriber(protocol::ESTOP)
            .callback(
                move |s| match protocol::decode::<EStop>(&s.payload().to_bytes()) {
                    Ok(e) => {
                        tracing::warn!("E-STOP: {} (by {:?})", e.reason, e.by);
                        let _ = tx.send(Msg::EStop(e));
                    }
                    Err(e) => tracing::warn!("refused an e-stop message: {e}"),
                },
            )
            .await
            .map_err(zerr)?
    };
    let ping = session
        .declare_queryable(protocol::hand_ping(&name))
        .await
        .map_err(zerr)?;
    tokio::spawn(async move {
        while let Ok(q) = ping.recv_async().await {
            let _ = q.reply(q.key_expr().clone(), Vec::<u8>::new()).await;
        }
    });
    let log_q = session
        .declare_queryable(protocol::hand_events(&name))
        .await
        .map_err(zerr)?;
    {
        let (events, name) = (events.clone(), name.clone());
        tokio::spawn(async move {
            while let Ok(q) = log_q.recv_async().await {
                let since = protocol::since_of(q.parameters().as_str()).unwrap_or(0);
                let l = events
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .since(&name, since);
                let _ = q.reply(q.key_expr().clone(), protocol::encode(&l)).await;
            }
        });
    }
    let queryable = session
        .declare_queryable(protocol::hand_cmd(&name))
        .await
        .map_err(zerr)?;
    let serve = {
        let (latest, tx, name) = (latest.clone(), msg_tx.clone(), name.clone());
        async move {
            while let Ok(q) = queryable.recv_async().await {
                let bytes = q
                    .payload()
                    .map(|p| p.to_bytes().to_vec())
                    .unwrap_or_default();
                let mut r = handle_query(&bytes, &opts, &cfg, &lib, &name, &latest, &tx).await;
                if r.ok && r.fingerprint.is_some() {
                    r.fingerprint = Some(fingerprint.clone());
                    r.agent = Some(info.clone());
                }
                r.clock_s = Some(clock_s());
                if let Err(e) = q.reply(q.key_expr().clone(), protocol::encode(&r)).await {
                    tracing::warn!("reply: {e}");
                }
            }
        }
    };
    let serve = tokio::spawn(serve);
    // The watchdog: a state stream that stops while the token lives is a defect.
    let watchdog = {
        let last_state = last_state.clone();
        async move {
            loop {
                tokio::time::sleep(Duration::from_millis(100)).await;
                let last = *last_state.lock().unwrap_or_else(|e| e.into_inner());
                if let Some(t) = last {
                    if t.elapsed() > WATCHDOG {
                        return t.elapsed();
                    }
                }
            }
        }
    };
    let ready = async {
        if ready_rx.await.is_ok() {
            // A closed stdout (nobody waiting for the word) must not end the agent.
            use std::io::Write;
            let _ = writeln!(std::io::stdout(), "hand-agent `{name}` ready");
        }
        std::future::pending::<()>().await
    };
    let outcome: anyhow::Result<()> = tokio::select! {
        _ = shutdown => Ok(()),
        _ = ready => Ok(()),
        Some((fatal, why)) = ended_rx.recv() => {
            if fatal { Err(anyhow::anyhow!("control thread ended: {why}")) } else { Ok(()) }
        }
        stalled = watchdog => Err(anyhow::anyhow!(
            "control thread stalled: no control tick for {:.1} s; withdrawing from the network",
            stalled.as_secs_f64()
        )),
    };
    if let Err(e) = &outcome {
        tracing::error!("hand `{name}`: {e:#}");
        eprintln!("hand-agent `{name}`: FATAL: {e:#}");
    }
    // Leaving: stop (grasps kept), withdraw the token, close.
    closing.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = msg_tx.send(Msg::Shutdown);
    serve.abort();
    drop(token);
    let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
    outcome
}

/// One command query: parsed and checked here, decided by the actor.
async fn handle_query(
    bytes: &[u8],
    opts: &AgentOptions,
    cfg: &HandConfig,
    lib: &Library,
    name: &str,
    latest: &Mutex<AgentState>,
    tx: &std::sync::mpsc::Sender<Msg>,
) -> FromAgent {
    let msg: ToAgent = match protocol::decode(bytes) {
        Ok(m) => m,
        Err(e) => {
            tracing::warn!("dropped a command: {e}");
            let why = match &e {
                WireError::Version { .. } => format!("refused: {e}"),
                WireError::Malformed(_) => format!("dropped: {e}"),
            };
            return reply(name, &id_of(bytes), Err(why), None);
        }
    };
    if let Some(t) = &opts.token {
        if !msg.token.as_deref().is_some_and(|g| t.matches(g)) {
            tracing::warn!("dropped an unauthenticated command `{}`", msg.id);
            return reply(
                name,
                &msg.id,
                Err("dropped: unauthenticated (no or wrong token)".into()),
                None,
            );
        }
    }
    if let Some(why) = static_check(cfg, lib, &msg.command) {
        return reply(name, &msg.id, Err(why), None);
    }
    let state = latest.lock().unwrap_or_else(|e| e.into_inner()).clone();
    match &msg.command {
        Command::Status => {
            // The serving loop fills in the fingerprint.
            let mut r = reply(name, &msg.id, Ok(()), Some(state));
            r.fingerprint = Some(Default::default());
            return r;
        }
        c if !state.activity.ready() && !matches!(c, Command::Stop) => {
            return reply(
                name,
                &msg.id,
                Err(format!("busy: {}", state.activity)),
                Some(state),
            )
        }
        _ => {}
    }
    let id = msg.id.clone();
    let (rtx, rrx) = tokio::sync::oneshot::channel();
    if tx.send(Msg::Command { msg, reply: rtx }).is_err() {
        return reply(name, &id, Err("control thread gone".into()), None);
    }
    match tokio::time::timeout(ACTOR_REPLY, rrx).await {
        Ok(Ok(r)) => r,
        _ => reply(
            name,
            &id,
            Err("control thread did not answer: the agent is failing".into()),
            None,
        ),
    }
}
