//! The zenoh side of an agent, for any body ([`Wire`]): it serves `…/<kind>/<name>/cmd` (static
//! checks here; what depends on state goes to the control thread, which answers within a
//! tick), publishes `…/state` and `…/event`, declares the claim token `…/alive` before the body
//! starts (a second agent for the same name is refused), forwards heartbeats, run liveliness
//! and e-stops to the control thread, and watches it: if its state stream stops for a second or
//! the thread ends, the agent withdraws its token and returns an error (the process exits
//! non-zero). It is never a zombie that looks alive. Events are kept in a bounded
//! [`crate::log`] served at `…/events?since=N`; replies carry this computer's clock, and
//! `status` replies the configuration fingerprint and what the agent is.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use protocol::{self, AgentInfo, EStop, Heartbeat, ToAgent, WireError};
use zenoh::sample::SampleKind;
use zenoh::Wait;

use crate::actor::{Answer, Mailbox, Msg, Out};
use crate::log;
use crate::net::ZenohOptions;
use crate::supervisor::{AgentCommand, Class};
use crate::wire::Wire;

/// How long the control thread may take to answer a command before the agent calls it stalled.
const ACTOR_REPLY: Duration = Duration::from_secs(2);
/// How long a run's liveliness is looked for before its first command is refused.
const RUN_LIVE_TIMEOUT: Duration = Duration::from_millis(1000);

/// The watchdog: the state stream may pause this long before the agent gives up.
const WATCHDOG: Duration = Duration::from_secs(1);

/// Why an agent could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("{kind} `{name}` is already served by another agent: refusing to claim it twice")]
    Claimed { kind: &'static str, name: String },
    #[error("could not start the control thread: {0}")]
    Thread(#[from] std::io::Error),
    #[error("control thread ended: {0}")]
    Ended(String),
    #[error("control thread stalled: no control tick for {0:.1} s; withdrawing from the network")]
    Stalled(f64),
}

fn zerr(e: impl std::fmt::Display) -> AgentError {
    AgentError::Zenoh(e.to_string())
}

/// Refuses a command before it reaches the body (a procedure that does not load, a trajectory
/// out of limits); `None` lets it through.
pub type StaticCheck<C> = Box<dyn Fn(&C) -> Option<String> + Send + Sync>;

/// What the zenoh side of one agent needs.
pub struct PeerSpec<W: Wire> {
    pub name: String,
    pub zenoh: ZenohOptions,
    /// If set, commands must carry this token; others are dropped and logged.
    pub token: Option<protocol::secret::Secret>,
    /// sha256 of each configuration file the agent loaded (for `status` replies).
    pub fingerprint: BTreeMap<String, String>,
    pub info: AgentInfo,
    /// The state before the first tick.
    pub initial: W::State,
    pub check: StaticCheck<W::Command>,
    /// Where the e-stop latch is kept across a restart ([`crate::latch`]); none: in memory only.
    pub latch_file: Option<std::path::PathBuf>,
}

/// Starts a body's control thread, given its mailbox and its output.
pub trait StartControl<W: Wire>:
    FnOnce(Mailbox<W::Command, W::State>, std::sync::mpsc::Sender<Out<W::State>>) -> std::io::Result<()>
{
}

impl<W: Wire, F> StartControl<W> for F where
    F: FnOnce(
        Mailbox<W::Command, W::State>,
        std::sync::mpsc::Sender<Out<W::State>>,
    ) -> std::io::Result<()>
{
}

/// This computer's clock, UNIX seconds.
pub fn clock_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The id field of a payload that did not parse, for the error reply.
fn id_of(bytes: &[u8]) -> String {
    serde_json::from_slice::<serde_json::Value>(bytes)
        .ok()
        .and_then(|v| v.get("id").and_then(|i| i.as_str()).map(str::to_string))
        .unwrap_or_default()
}

type Shared<T> = Arc<Mutex<T>>;

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Runs an agent until `shutdown` resolves, on a session of its own (`spec.zenoh`): see
/// [`serve_on`]. It says ``<kind>-agent `<name>` ready`` on stdout once the body is ready.
pub async fn serve<W: Wire>(
    spec: PeerSpec<W>,
    start: impl FnOnce(
        Mailbox<W::Command, W::State>,
        std::sync::mpsc::Sender<Out<W::State>>,
    ) -> std::io::Result<()>,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), AgentError> {
    let config = spec.zenoh.config().map_err(zerr)?;
    let session = zenoh::open(config).await.map_err(zerr)?;
    let r = serve_on(&session, spec, start, shutdown, true).await;
    let _ = tokio::time::timeout(Duration::from_secs(2), session.close()).await;
    r
}

/// Runs an agent on `session` until `shutdown` resolves: claims the name, starts the control
/// thread with `start` (given its mailbox and its output), and serves. Refuses to start if
/// another agent serves the name; an error if the control thread cannot go on. The session
/// may be shared (a simulated arm served inside the orchestrator's process): what is declared
/// here is undeclared when it returns, and the session stays open.
pub async fn serve_on<W: Wire>(
    session: &zenoh::Session,
    spec: PeerSpec<W>,
    start: impl FnOnce(
        Mailbox<W::Command, W::State>,
        std::sync::mpsc::Sender<Out<W::State>>,
    ) -> std::io::Result<()>,
    shutdown: impl std::future::Future<Output = ()>,
    announce: bool,
) -> Result<(), AgentError> {
    let name = spec.name.clone();
    // A second process claiming the same body is refused.
    let existing = session
        .liveliness()
        .get(W::alive(&name))
        .timeout(Duration::from_millis(500))
        .await
        .map_err(zerr)?;
    if let Ok(r) = existing.recv_async().await {
        if r.result().is_ok() {
            return Err(AgentError::Claimed {
                kind: W::KIND,
                name,
            });
        }
    }
    let token = session
        .liveliness()
        .declare_token(W::alive(&name))
        .await
        .map_err(zerr)?;

    let (msg_tx, msg_rx) = std::sync::mpsc::channel::<Msg<W::Command, W::State>>();
    let (out_tx, out_rx) = std::sync::mpsc::channel::<Out<W::State>>();
    let latest: Shared<W::State> = Arc::new(Mutex::new(spec.initial.clone()));
    start((msg_tx.clone(), msg_rx), out_tx)?;

    let state_pub = session
        .declare_publisher(W::state(&name))
        .await
        .map_err(zerr)?;
    let event_pub = session
        .declare_publisher(W::event_key(&name))
        .await
        .map_err(zerr)?;
    let (ended_tx, mut ended_rx) = tokio::sync::mpsc::unbounded_channel::<(bool, String)>();
    let (ready_tx, ready_rx) = tokio::sync::oneshot::channel::<()>();
    let last_state: Shared<Option<Instant>> = Arc::new(Mutex::new(None));
    // Set when the agent leaves: publishing into the closing session is then no news.
    let closing = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let events: Shared<log::Log<W::Event>> = Arc::default();
    {
        let (latest, last_state, name) = (latest.clone(), last_state.clone(), name.clone());
        let (events, closing) = (events.clone(), closing.clone());
        let latch_file = spec.latch_file.clone();
        let warn = move |e: &dyn std::fmt::Display| {
            if !closing.load(std::sync::atomic::Ordering::Relaxed) {
                tracing::warn!("publish: {e}");
            }
        };
        // The control thread's output is published from an OS thread of its own, with zenoh's
        // blocking API: the state stream never waits behind the async runtime's other work.
        std::thread::Builder::new()
            .name(format!("out-{name}"))
            .spawn(move || {
                let _ = crate::heartbeat::raise_priority(None, -5);
                let mut seq = 0u64;
                let mut ready = Some(ready_tx);
                while let Ok(m) = out_rx.recv() {
                    match m {
                        Out::State(mut s) => {
                            *lock(&last_state) = Some(Instant::now());
                            W::set_event_seq(&mut s, seq);
                            if W::view(&s).2 {
                                if let Some(tx) = ready.take() {
                                    let _ = tx.send(());
                                }
                            }
                            let bytes = protocol::encode(&*s);
                            *lock(&latest) = *s;
                            if let Err(e) = state_pub.put(bytes).wait() {
                                warn(&e);
                            }
                        }
                        Out::Event { id, event } => {
                            seq += 1;
                            let t_s = W::view(&lock(&latest)).0;
                            tracing::info!(event = ?event, id = ?id, "event");
                            let ev = W::event(&name, t_s, seq, id, event, clock_s());
                            let bytes = protocol::encode(&ev);
                            lock(&events).push(seq, ev);
                            if let Err(e) = event_pub.put(bytes).wait() {
                                warn(&e);
                            }
                        }
                        Out::Latch(l) => {
                            if let Some(f) = &latch_file {
                                match crate::latch::store(f, l.as_deref()) {
                                    Ok(()) => tracing::info!(
                                        "e-stop latch {} in {}",
                                        if l.is_some() { "kept" } else { "cleared" },
                                        f.display()
                                    ),
                                    Err(e) => tracing::error!(
                                        "{e}: a restart will not know of this e-stop"
                                    ),
                                }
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

    // Orchestrator runs going away, heartbeats and e-stops go straight from zenoh's own
    // threads into the control thread's mailbox (callbacks, no async runtime between): nothing
    // else this process does can delay them.
    // Runs whose orchestrator was seen live (its liveliness token answered); a run gone is
    // forgotten, and a command of a run not known live is checked first (see `unknown_run`).
    let live: LiveRuns = Arc::default();
    let _watch = {
        let tx = msg_tx.clone();
        let live = live.clone();
        session
            .liveliness()
            .declare_subscriber(protocol::ALL_RUNS_ALIVE)
            .history(true)
            .callback(move |s| {
                let Some(run) = protocol::run_of_key(s.key_expr().as_str(), "alive") else {
                    return;
                };
                if s.kind() == SampleKind::Delete {
                    lock(&live).remove(run);
                    let _ = tx.send(Msg::RunGone(run.to_string()));
                } else {
                    lock(&live).insert(run.to_string());
                }
            })
            .await
            .map_err(zerr)?
    };
    let _hbs = {
        let tx = msg_tx.clone();
        let drops = crate::sub::Drops::new("a heartbeat");
        session
            .declare_subscriber(protocol::ALL_HEARTBEATS)
            .callback(move |s| {
                let Some(h) = crate::sub::decode::<Heartbeat>(&s, &drops) else {
                    return;
                };
                let key = s.key_expr().as_str();
                match protocol::run_of_key(key, "heartbeat") {
                    Some(r) if r == h.run => {
                        let _ = tx.send(Msg::Heartbeat(h));
                    }
                    _ => {
                        drops.note(key, &format!("run `{}` does not match its key", h.run));
                    }
                }
            })
            .await
            .map_err(zerr)?
    };
    let _estops = {
        let tx = msg_tx.clone();
        let drops = crate::sub::Drops::new("an e-stop message");
        session
            .declare_subscriber(protocol::ESTOP)
            .callback(move |s| {
                if let Some(e) = crate::sub::decode::<EStop>(&s, &drops) {
                    tracing::warn!("E-STOP: {} (by {:?})", e.reason, e.by);
                    let _ = tx.send(Msg::EStop(e));
                }
            })
            .await
            .map_err(zerr)?
    };
    let ping = session
        .declare_queryable(W::ping(&name))
        .await
        .map_err(zerr)?;
    let ping_task = tokio::spawn(async move {
        while let Ok(q) = ping.recv_async().await {
            let _ = q.reply(q.key_expr().clone(), Vec::<u8>::new()).await;
        }
    });
    let log_q = session
        .declare_queryable(W::events(&name))
        .await
        .map_err(zerr)?;
    let log_task = {
        let (events, name) = (events.clone(), name.clone());
        tokio::spawn(async move {
            while let Ok(q) = log_q.recv_async().await {
                let since = protocol::since_of(q.parameters().as_str()).unwrap_or(0);
                let l = W::log(&name, lock(&events).since(since));
                let _ = q.reply(q.key_expr().clone(), protocol::encode(&l)).await;
            }
        })
    };
    let queryable = session
        .declare_queryable(W::cmd(&name))
        .await
        .map_err(zerr)?;
    let spec = Arc::new(spec);
    let serve = {
        let (latest, tx, spec) = (latest.clone(), msg_tx.clone(), spec.clone());
        let (live, session) = (live.clone(), session.clone());
        async move {
            while let Ok(q) = queryable.recv_async().await {
                let bytes = q
                    .payload()
                    .map(|p| p.to_bytes().to_vec())
                    .unwrap_or_default();
                let r = handle_query::<W>(&bytes, &spec, &latest, &tx, (&session, &live)).await;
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
                if let Some(t) = *lock(&last_state) {
                    if t.elapsed() > WATCHDOG {
                        return t.elapsed();
                    }
                }
            }
        }
    };
    let ready = async {
        if ready_rx.await.is_ok() && announce {
            // A closed stdout (nobody waiting for the word) must not end the agent.
            use std::io::Write;
            let _ = writeln!(std::io::stdout(), "{}-agent `{name}` ready", W::KIND);
        }
        std::future::pending::<()>().await
    };
    let outcome: Result<(), AgentError> = tokio::select! {
        _ = shutdown => Ok(()),
        _ = ready => Ok(()),
        Some((fatal, why)) = ended_rx.recv() => {
            if fatal { Err(AgentError::Ended(why)) } else { Ok(()) }
        }
        stalled = watchdog => Err(AgentError::Stalled(stalled.as_secs_f64())),
    };
    if let Err(e) = &outcome {
        tracing::error!("{} `{name}`: {e}", W::KIND);
        eprintln!("{}-agent `{name}`: FATAL: {e}", W::KIND);
    }
    // Leaving: stop (grasps kept), withdraw the token, close.
    closing.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = msg_tx.send(Msg::Shutdown);
    serve.abort();
    ping_task.abort();
    log_task.abort();
    // Each aborted task drops its queryable on a worker thread: wait until it has, so that no
    // undeclaration races the session's close (zenoh 1.10.2 panics in its router then,
    // "Undefined face context": seen on CI when an agent left at the end of a campaign trial).
    for t in [serve, ping_task, log_task] {
        let _ = t.await;
    }
    drop(token);
    outcome
}

/// One command query: parsed and checked here, decided by the control thread.
async fn handle_query<W: Wire>(
    bytes: &[u8],
    spec: &PeerSpec<W>,
    latest: &Mutex<W::State>,
    tx: &std::sync::mpsc::Sender<Msg<W::Command, W::State>>,
    runs: (&zenoh::Session, &LiveRuns),
) -> W::Reply {
    let (mut r, status) = answer::<W>(bytes, spec, latest, tx, runs).await;
    W::stamp(
        &mut r,
        clock_s(),
        status.then_some((&spec.fingerprint, &spec.info)),
    );
    r
}

/// The reply, and whether it is an accepted `status` (which carries what the agent is).
/// What the zenoh side does with a command's bytes before the control thread sees it (pure).
#[derive(Debug)]
pub enum Screened<C, S> {
    /// Refused here (the reply, with the state when it is known).
    Refused {
        id: String,
        why: String,
        state: Option<S>,
    },
    /// A `status`: answered at once with the state last published.
    Status { id: String, state: S },
    /// For the control thread.
    ToActor(ToAgent<C>),
}

/// The static checks every command passes before the control thread: its version and shape,
/// the deployment's token, the body's own check (`check`: limits, objects), and readiness
/// (`state`: the state last published; only a stop reaches a body that is not ready).
pub fn screen<W: Wire>(
    bytes: &[u8],
    token: Option<&protocol::secret::Secret>,
    check: &(dyn Fn(&W::Command) -> Option<String> + Send + Sync),
    state: &W::State,
) -> Screened<W::Command, W::State> {
    let msg: ToAgent<W::Command> = match protocol::decode(bytes) {
        Ok(m) => m,
        Err(e) => {
            tracing::warn!("dropped a command: {e}");
            let why = match &e {
                WireError::Version { .. } => format!("refused: {e}"),
                WireError::Malformed(_) => format!("dropped: {e}"),
            };
            return Screened::Refused {
                id: id_of(bytes),
                why,
                state: None,
            };
        }
    };
    if let Some(t) = token {
        if !msg.token.as_deref().is_some_and(|g| t.matches(g)) {
            tracing::warn!("dropped an unauthenticated command `{}`", msg.id);
            return Screened::Refused {
                id: msg.id,
                why: "dropped: unauthenticated (no or wrong token)".into(),
                state: None,
            };
        }
    }
    if let Some(why) = check(&msg.command) {
        return Screened::Refused {
            id: msg.id,
            why,
            state: None,
        };
    }
    let class = msg.command.class();
    if class == Class::Status {
        return Screened::Status {
            id: msg.id,
            state: state.clone(),
        };
    }
    let activity = W::view(state).1;
    if !activity.ready() && class != Class::Stop {
        return Screened::Refused {
            id: msg.id,
            why: format!("busy: {activity}"),
            state: Some(state.clone()),
        };
    }
    Screened::ToActor(msg)
}

/// Runs whose orchestrator was seen live.
pub type LiveRuns = Arc<Mutex<std::collections::BTreeSet<String>>>;

/// The run whose liveliness must be checked before `msg` reaches the control thread, if any
/// (pure): a motion, pause, resume or reset of a run not known live. A restarted agent knows no
/// run: a command of a run that ended before it started (a captured one, replayed) is refused,
/// not obeyed. A stop is never held up.
pub fn unknown_run<'m, C: AgentCommand>(
    msg: &'m ToAgent<C>,
    live: &std::collections::BTreeSet<String>,
) -> Option<&'m str> {
    let class = msg.command.class();
    let guarded = matches!(
        class,
        Class::Motion | Class::Pause | Class::Resume | Class::Reset
    );
    msg.run.as_deref().filter(|r| guarded && !live.contains(*r))
}

/// Runs whose liveliness token this process declared (an orchestrator serving simulated arms
/// on its own session): a router does not send a session's own token back to its liveliness
/// query, so they are known here.
static LOCAL_RUNS: Mutex<std::collections::BTreeSet<String>> =
    Mutex::new(std::collections::BTreeSet::new());

/// A run declared live by this process, while it is held.
#[derive(Debug)]
pub struct LocalRun(String);

impl LocalRun {
    /// Says that this process declared `run`'s liveliness token (hold it as long as the token).
    pub fn declare(run: &str) -> LocalRun {
        lock(&LOCAL_RUNS).insert(run.to_string());
        LocalRun(run.to_string())
    }
}

impl Drop for LocalRun {
    fn drop(&mut self) {
        lock(&LOCAL_RUNS).remove(&self.0);
    }
}

/// Whether `run`'s orchestrator is live: declared by this process, seen by the liveliness
/// subscriber, or (its token not seen yet) answering a liveliness query within
/// [`RUN_LIVE_TIMEOUT`]; asked again until then.
async fn run_is_live(session: &zenoh::Session, live: &LiveRuns, run: &str) -> bool {
    let end = tokio::time::Instant::now() + RUN_LIVE_TIMEOUT;
    loop {
        if lock(&LOCAL_RUNS).contains(run) || lock(live).contains(run) {
            return true;
        }
        let left = end.saturating_duration_since(tokio::time::Instant::now());
        if left.is_zero() {
            return false;
        }
        let asked = session
            .liveliness()
            .get(protocol::orchestrator_alive(run))
            .timeout(left.min(Duration::from_millis(250)))
            .await;
        if let Ok(replies) = asked {
            let mut any = false;
            while let Ok(r) = replies.recv_async().await {
                any |= r.result().is_ok();
            }
            if any {
                lock(live).insert(run.to_string());
                return true;
            }
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The refusal of a command of a run that is not live.
pub fn not_live(run: &str) -> String {
    format!(
        "refused: run `{run}` is not live (its orchestrator's liveliness token is gone): nothing \
         of it runs"
    )
}

async fn answer<W: Wire>(
    bytes: &[u8],
    spec: &PeerSpec<W>,
    latest: &Mutex<W::State>,
    tx: &std::sync::mpsc::Sender<Msg<W::Command, W::State>>,
    (session, live): (&zenoh::Session, &LiveRuns),
) -> (W::Reply, bool) {
    let name = &spec.name;
    let state = lock(latest).clone();
    let msg = match screen::<W>(bytes, spec.token.as_ref(), &*spec.check, &state) {
        Screened::Refused { id, why, state } => {
            return (W::reply(name, &id, Err(why), state), false)
        }
        Screened::Status { id, state } => return (W::reply(name, &id, Ok(()), Some(state)), true),
        Screened::ToActor(m) => m,
    };
    let refuse = |id: &str, why: String| (W::reply(name, id, Err(why), None), false);
    let id = msg.id.clone();
    let unknown = unknown_run(&msg, &lock(live)).map(str::to_string);
    if let Some(run) = unknown {
        if !run_is_live(session, live, &run).await {
            tracing::warn!("refused `{id}`: run `{run}` is not live");
            return refuse(&id, not_live(&run));
        }
    }
    let (rtx, rrx) = tokio::sync::oneshot::channel::<Answer<W::State>>();
    if tx.send(Msg::Command { msg, reply: rtx }).is_err() {
        return refuse(&id, "control thread gone".into());
    }
    match tokio::time::timeout(ACTOR_REPLY, rrx).await {
        Ok(Ok(a)) => (W::reply(name, &id, a.result, Some(a.state)), false),
        _ => refuse(
            &id,
            "control thread did not answer: the agent is failing".into(),
        ),
    }
}
