//! Executing a validated protocol over zenoh: the I/O around the [`Scheduler`].
//!
//! The executor declares the run's liveliness token and publishes its heartbeat (the agents'
//! deadman) at the deployment's rate, waits until every agent of the run is *ready* (saying which
//! one it waits for), then feeds the scheduler: node tasks' ends (and panics), lost agents,
//! deadlines, run-control requests on `…/orchestrator/<run>/control` and e-stops on
//! `cartesian/v1/estop`. It carries out what the scheduler says: hand nodes become commands whose
//! progress and verdict come back as events, arm and pair nodes move the simulated arms on robot
//! time (wall time x the time scale, stopping at their next waypoint while paused), a stop goes
//! to every agent still there (they keep their grasps). If this process itself was frozen for
//! longer than the deadman (its heartbeat task sees the gap), the run aborts: the agents have
//! stopped, and nothing resumes. Everything is written to the run record.
//!
//! The I/O shell is split by what it touches: [`mod@discover`] (agents before anything moves),
//! `watch` (subscriptions turned into scheduler inputs), `node` (one node's commands and
//! events), `drive` (the loop that feeds the scheduler and carries out its outputs), `finish`
//! (the record's end and the summary), `pace` (the scheduler's clock). Every decision about the
//! run is the scheduler's ([`crate::scheduler`]) or the verdict's ([`crate::verdict`]).

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::{Duration, Instant};

use arm_adapters::Embodiment;
use cell_world::bench::{Bench, ObjectPose};
use protocol::{self, RunStage};
use serde::Serialize;
use zenoh::Session;

use crate::fill::Shared;
use crate::gate::{Gate, Routes};
use crate::plan::{Action, Protocol};
use crate::record::Record;
use crate::scheduler::{NodeStatus, Outcome, Scheduler};
use crate::status::{self, Board};

pub mod discover;
mod drive;
mod finish;
mod node;
mod pace;
mod watch;

pub use discover::{command_clocked, discover, wait_ready};
pub use hand_agent::commander::{command, CommandError};
pub use node::TipReport;

#[derive(Debug, Clone)]
pub struct RunOptions {
    pub run_id: String,
    /// Robot seconds per wall second (the agents' time scale).
    pub time_scale: f64,
    pub discovery_timeout: Duration,
    /// Print live progress.
    pub live: bool,
    /// The deployment's token, sent with every command.
    pub token: Option<protocol::secret::Secret>,
    /// Run-control requests must carry a tag under this key (the deployment's token, where
    /// the run has a deployment); without one, only their freshness is checked.
    pub control_key: Option<protocol::secret::Secret>,
    pub heartbeat_hz: f64,
    pub deadman: Duration,
    /// Per hand, the configuration fingerprint the orchestrator predicted with: an agent that
    /// reports another is refused at discovery. Empty: not checked.
    pub fingerprints: BTreeMap<String, BTreeMap<String, String>>,
    /// At the end, how long to keep trying to read event logs of agents that do not answer.
    pub fill_patience: Duration,
    /// This session is a client of a router (losing it cuts every agent off).
    pub client: bool,
    /// The bench world at the start (objects in their holders, arms at home).
    pub bench: Bench,
    /// Who sends this run's commands (a certificate's common name, or user@host): every
    /// command line of the record names it.
    pub subject: String,
    /// Pressed from outside the run's messages (SIGINT, SIGTERM): the run aborts to a hold.
    pub interrupt: Interrupt,
    /// The cell's bodies, for the 3D views and the record (None: no 3D).
    pub geometry: Option<protocol::cell::CellGeometry>,
}

/// A request to end the run that does not come over the network (the process got SIGINT or
/// SIGTERM): the run is aborted to a hold, as for an operator's abort, and ends as usual.
/// Injected, so a test (or a simulation) can press it.
#[derive(Debug, Clone)]
pub struct Interrupt(Arc<tokio::sync::watch::Sender<Option<String>>>);

impl Default for Interrupt {
    fn default() -> Interrupt {
        Interrupt(Arc::new(tokio::sync::watch::Sender::new(None)))
    }
}

impl Interrupt {
    /// Ends the run (the first reason wins).
    pub fn raise(&self, why: &str) {
        self.0.send_if_modified(|v| {
            let first = v.is_none();
            if first {
                *v = Some(why.to_string());
            }
            first
        });
    }

    /// Why the run was interrupted, once it is.
    pub async fn raised(&self) -> String {
        let mut rx = self.0.subscribe();
        let why = rx
            .wait_for(Option::is_some)
            .await
            .map(|v| v.clone().unwrap_or_default());
        match why {
            Ok(why) => why,
            Err(_) => std::future::pending().await,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct NodeResult {
    pub id: String,
    pub status: NodeStatus,
    /// Robot time from the run's start (s).
    pub start_s: Option<f64>,
    pub end_s: Option<f64>,
    pub predicted_start_s: f64,
    pub predicted_s: f64,
    pub deadline_s: f64,
    pub attempts: u32,
    pub reason: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub run: String,
    pub protocol: String,
    pub embodiment: String,
    pub succeeded: bool,
    #[serde(flatten)]
    pub outcome: Outcome,
    pub nodes: Vec<NodeResult>,
    /// Robot time from the first start to the last end.
    pub makespan_s: f64,
    /// The bench world at the end: the objects out of their holders, with poses.
    pub objects: Vec<ObjectPose>,
    /// The liquid at the end: each vessel's volume, each pipette's, what was spilled.
    pub liquid: cell_world::bench::Liquid,
    /// Each tip the run put into a mouth, as the world measured it after the motion.
    pub tips: Vec<TipReport>,
    pub predicted_makespan_s: f64,
    pub critical_path: Vec<String>,
    pub makespan_over_critical_path: f64,
    /// Running every node one after another (predicted).
    pub serial_s: f64,
    pub wall_s: f64,
    pub time_scale: f64,
    /// Wall time from the failure (node or agent loss) being seen to every agent told to stop.
    pub abort_ms: Option<f64>,
    /// Each agent's clock offset from this computer's (ms, ± uncertainty): the record's
    /// `t_run_s` of agent events uses them.
    pub clocks: BTreeMap<String, crate::clocks::Offset>,
    /// Agent events in the record, and how many of them were fetched from agents' logs.
    pub events: usize,
    pub events_recovered: usize,
    /// True if the record has every event of every agent of the run.
    pub record_complete: bool,
    /// What the record is missing, and why.
    pub record_gaps: Vec<crate::seqs::Gap>,
    /// Messages this run did not believe and ignored (each is a `refused_*` line of the
    /// record): agent events that failed the gate, run-control requests that failed theirs.
    pub refused_events: usize,
    pub refused_run_controls: usize,
    /// What the heartbeat thread saw: gaps between heartbeats (p50, p99, max) and its priority.
    pub heartbeat: Option<agent_runtime::heartbeat::GapStats>,
    /// Per hand, the time scale its simulation achieved (hand seconds per wall second): a
    /// computer too busy for the one asked runs slower, and says so.
    pub time_scale_achieved: BTreeMap<String, f64>,
    /// Per hand, the largest control-tick jitter it reported (p99 − p50 of its tick intervals,
    /// wall ms).
    pub tick_jitter_ms: BTreeMap<String, f64>,
}

impl Summary {
    pub fn reason(&self) -> Option<&str> {
        match &self.outcome {
            Outcome::Succeeded => None,
            Outcome::Unverified => Some("completed, but not verified: nothing could judge it"),
            Outcome::Failed(w) | Outcome::Aborted(w) => Some(w),
        }
    }
}

/// Why the agents of a run could not be had.
#[derive(Debug, Clone, thiserror::Error)]
pub enum DiscoveryError {
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("agent(s) not found after {timeout_s:.1} s: {missing}")]
    NotFound { timeout_s: f64, missing: String },
    #[error("agent `{hand}` not ready after {timeout_s:.1} s: {why}")]
    NotReady {
        hand: String,
        timeout_s: f64,
        why: String,
    },
    #[error(
        "agent `{hand}` runs another configuration than this orchestrator planned with: {files}"
    )]
    ConfigMismatch { hand: String, files: String },
}

pub fn hands_of(p: &Protocol) -> BTreeSet<String> {
    p.nodes
        .iter()
        .flat_map(|n| n.holds.iter())
        .filter_map(|r| r.hand().map(str::to_string))
        .collect()
}

/// The agents a node needs (the scheduler's `hands`): its hand, or its arms as
/// [`arm_agent_id`]s.
pub fn hands_of_node(n: &crate::plan::Node) -> Vec<String> {
    match &n.action {
        Action::Hand { hand, .. } | Action::Release { hand } => vec![hand.to_string()],
        _ => n.arm_targets.iter().map(|(a, _)| arm_agent_id(a)).collect(),
    }
}

/// The arms the protocol moves.
pub fn arms_of(p: &Protocol) -> BTreeSet<String> {
    p.nodes
        .iter()
        .flat_map(|n| n.arm_targets.iter().map(|(a, _)| a.clone()))
        .collect()
}

/// An arm agent as the scheduler names it (`arm:<name>`: arms and hands may share names).
pub fn arm_agent_id(arm: &str) -> String {
    format!("arm:{arm}")
}

/// A default node deadline is at least the predicted duration plus this much wall time.
pub const DEADLINE_WALL_MARGIN: Duration = Duration::from_secs(2);

/// The run's bench world follows moving arms at this period of robot time (s).
pub const BENCH_TICK_S: f64 = 0.1;

/// The record keeps each hand's state stream at this rate of hand time (plus every change of
/// activity, object held or fault).
pub const STATE_RECORD_HZ: f64 = 10.0;

/// The run so far, as `summary.json` holds it between node changes (`"outcome": "running"`).
fn progress(
    proto: &Protocol,
    emb: &str,
    nodes: &[NodeResult],
    opts: &RunOptions,
) -> serde_json::Value {
    serde_json::json!({
        "run": opts.run_id,
        "protocol": proto.name,
        "embodiment": emb,
        "succeeded": false,
        "outcome": "running",
        "nodes": nodes,
        "predicted_makespan_s": proto.predicted_makespan_s,
        "critical_path": proto.critical_path,
        "time_scale": opts.time_scale,
    })
}

/// Each node's result, read from the scheduler's one copy (its clock x the time scale is
/// robot time).
fn results(sched: &Scheduler, proto: &Protocol, scale: f64) -> Vec<NodeResult> {
    let robot = |d: Option<Duration>| d.map(|d| d.as_secs_f64() * scale);
    proto
        .nodes
        .iter()
        .enumerate()
        .map(|(i, nd)| {
            let r = sched.record(i);
            NodeResult {
                id: nd.id.clone(),
                status: r.status,
                start_s: robot(r.started),
                end_s: robot(r.ended),
                predicted_start_s: proto.predicted_start[i],
                predicted_s: nd.predicted_s,
                deadline_s: nd.deadline_s,
                attempts: r.attempts,
                reason: r.reason.clone(),
            }
        })
        .collect()
}

/// Everything a run holds while it runs: what it was given, what it opened, what it watches.
struct Run<'a> {
    session: &'a Session,
    proto: Arc<Protocol>,
    emb: &'a Embodiment,
    record: Arc<Record>,
    opts: &'a RunOptions,
    hands: BTreeSet<String>,
    arms_used: BTreeSet<String>,
    /// Why the run cannot start (it is then aborted before anything moves).
    fail: Option<String>,
    board: Board,
    status_pub: tokio::task::JoinHandle<()>,
    watch: watch::Watch,
    /// The run's liveliness token, and the same said to this process's own agents (simulated
    /// arms served on this session, which a router does not tell of it).
    token: Option<(
        zenoh::liveliness::LivelinessToken,
        agent_runtime::peer::LocalRun,
    )>,
    secret: protocol::secret::Secret,
    hb: Option<agent_runtime::heartbeat::HeartbeatThread>,
    routes: Routes,
    books: Shared,
    gate: Arc<Gate>,
    arms: Arc<crate::arms::Arms>,
    bench: node::SharedBench,
    tips: node::Tips,
}

impl<'a> Run<'a> {
    /// Declares the run's liveliness, draws its secret, starts its heartbeat and its watchers.
    async fn open(
        session: &'a Session,
        proto: Protocol,
        emb: &'a Embodiment,
        record: Arc<Record>,
        opts: &'a RunOptions,
    ) -> Run<'a> {
        let proto = Arc::new(proto);
        let mut fail = None;
        let arm_names: Vec<String> = emb.arms.iter().map(|a| a.name.clone()).collect();
        let board = Board::new(status::initial(
            &opts.run_id,
            &proto,
            &emb.name,
            &arm_names,
            opts.time_scale,
        ));
        let status_pub = tokio::spawn(board.clone().publish(session.clone()));
        let token = match session
            .liveliness()
            .declare_token(protocol::orchestrator_alive(&opts.run_id))
            .await
        {
            Ok(t) => Some((t, agent_runtime::peer::LocalRun::declare(&opts.run_id))),
            Err(e) => {
                fail = Some(format!("zenoh: {e}"));
                None
            }
        };
        // The run's secret: 256 random bits, or no run at all.
        let secret = match protocol::secret::random_hex(32) {
            Ok(s) => protocol::secret::Secret::new(s),
            Err(e) => {
                fail = Some(format!("no randomness for the run's secret: {e}"));
                protocol::secret::Secret::new(String::new())
            }
        };
        // The heartbeat on a thread of its own: the run's other work cannot starve it, and
        // only a gap it saw itself counts as a freeze.
        let hb = match agent_runtime::heartbeat::HeartbeatThread::spawn(
            session,
            &opts.run_id,
            secret.clone(),
            Duration::from_secs_f64(1.0 / opts.heartbeat_hz),
            opts.deadman,
        ) {
            Ok(h) => Some(h),
            Err(e) => {
                fail = fail.or(Some(e.to_string()));
                None
            }
        };
        let routes: Routes = Arc::default();
        let books: Shared = Arc::default();
        let gate = Arc::new(Gate::new(&opts.run_id, routes.clone(), record.clone()));
        let bench: node::SharedBench = Arc::new(std::sync::Mutex::new(opts.bench.clone()));
        let mut watch = watch::Watch::new(opts.interrupt.clone());
        let arm_of = emb
            .arms
            .iter()
            .map(|a| (a.hand.clone(), a.name.clone()))
            .collect();
        if let Err(e) = watch
            .start(
                session,
                &opts.run_id,
                opts.control_key.clone(),
                opts.client,
                gate.clone(),
                books.clone(),
                record.clone(),
                bench.clone(),
                arm_of,
            )
            .await
        {
            fail = fail.or(Some(format!("zenoh: {e}")));
        }
        // The arms: their agents' states and events (an arm lost aborts the run as a hand
        // lost does).
        let arms = match crate::arms::Arms::start(session, record.clone()).await {
            Ok(a) => Arc::new(a),
            Err(e) => {
                fail = fail.or(Some(format!("zenoh: {e}")));
                Arc::new(crate::arms::Arms::none(session))
            }
        };
        Run {
            session,
            hands: hands_of(&proto),
            arms_used: arms_of(&proto),
            proto,
            emb,
            record,
            opts,
            fail,
            board,
            status_pub,
            watch,
            token,
            secret,
            hb,
            routes,
            books,
            gate,
            arms,
            bench,
            tips: Arc::default(),
        }
    }

    /// Before anything moves: every agent found and ready, and a warning if this computer's
    /// scheduling cannot hold the deadman.
    async fn prepare(&mut self) {
        if self.fail.is_some() {
            return;
        }
        let (session, opts) = (self.session, self.opts);
        let t0 = Instant::now();
        if let Err(e) = discover(session, &self.hands, opts.discovery_timeout).await {
            self.fail = Some(e.to_string());
            return;
        }
        match wait_ready(session, &self.hands, t0, opts, &self.books).await {
            // Before anything moves: what each agent said it is.
            Ok(seen) => self.record.log("agents", &seen),
            Err(e) => {
                self.fail = Some(e.to_string());
                return;
            }
        }
        let status = || protocol::arm::ToArm {
            token: opts.token.as_ref().map(|t| t.expose().to_string()),
            ..protocol::arm::ToArm::new("ready?", protocol::arm::ArmCommand::Status)
        };
        match self
            .arms
            .wait_ready(
                &self.arms_used,
                status,
                t0,
                opts.discovery_timeout,
                opts.live,
            )
            .await
        {
            Ok(seen) => self.record.log("arm_agents", &seen),
            Err(e) => {
                self.fail = Some(e);
                return;
            }
        }
        self.warn_if_deadman_unheld();
    }

    /// A deadman this computer's scheduling cannot hold: said before anything moves.
    fn warn_if_deadman_unheld(&self) {
        let Some(st) = self
            .hb
            .as_ref()
            .map(|h| h.stats())
            .filter(|st| st.beats >= 10)
        else {
            return;
        };
        let deadman_ms = self.opts.deadman.as_secs_f64() * 1000.0;
        if st.gap_p99_ms > deadman_ms / 3.0 {
            let why = format!(
                "the heartbeat thread's gap p99 is {:.0} ms over its first {} beats, more than \
                 a third of the deadman ({deadman_ms:.0} ms): on this computer the agents may \
                 stop for a late heartbeat; raise deadman_ms or give the heartbeat thread a \
                 real-time priority ({})",
                st.gap_p99_ms, st.beats, st.priority
            );
            tracing::warn!("{why}");
            self.record.log("warning", &why);
            if self.opts.live {
                use std::io::Write;
                let _ = writeln!(std::io::stdout(), "WARNING: {why}");
            }
        }
    }

    /// The node runner's view of the run.
    fn exec(&self, paused: tokio::sync::watch::Receiver<bool>) -> Arc<node::Exec> {
        let opts = self.opts;
        Arc::new(node::Exec {
            session: self.session.clone(),
            proto: self.proto.clone(),
            record: self.record.clone(),
            routes: self.routes.clone(),
            arms: self.arms.clone(),
            emb: Arc::new(self.emb.clone()),
            start: Instant::now(),
            scale: opts.time_scale,
            run: opts.run_id.clone(),
            live: opts.live,
            token: opts.token.clone(),
            secret: self.secret.clone(),
            subject: opts.subject.clone(),
            paused,
            books: self.books.clone(),
            board: self.board.clone(),
            bench: self.bench.clone(),
            tips: self.tips.clone(),
        })
    }
}

/// Runs `proto` to its end. The summary says whether every node succeeded.
pub async fn execute(
    session: &Session,
    proto: Protocol,
    emb: &Embodiment,
    record: Arc<Record>,
    opts: &RunOptions,
) -> Summary {
    let t_wall = Instant::now();
    let mut run = Run::open(session, proto, emb, record, opts).await;
    run.prepare().await;
    let (paused_tx, paused_rx) = tokio::sync::watch::channel(false);
    let exec = run.exec(paused_rx);
    if run.fail.is_none() {
        run.board.update(0.0, |s| s.stage = RunStage::Running);
    }
    run.record.log("run_started", &serde_json::json!({"run": opts.run_id, "start_unix": run.record.start_unix, "protocol": run.proto.name, "embodiment": emb.name, "predicted_makespan_s": run.proto.predicted_makespan_s, "critical_path": run.proto.critical_path}));
    run.record.log("status", &run.board.snapshot());
    // The cell in 3D for the views and the record, until the run is driven to its end.
    let cell = opts.geometry.clone().map(|geometry| {
        let sources = Arc::new(crate::cell::Sources {
            geometry,
            emb: exec.emb.clone(),
            bench: run.bench.clone(),
            arms: run.arms.clone(),
            board: run.board.clone(),
            record: run.record.clone(),
            scale: opts.time_scale,
            start: exec.start,
        });
        let task = tokio::spawn(crate::cell::publish(session.clone(), sources.clone()));
        (sources, task)
    });
    let driven = drive::Driver::new(&mut run, exec.clone(), paused_tx)
        .run()
        .await;
    if let Some((sources, task)) = cell {
        task.abort();
        let _ = task.await;
        // Where everything ended, whatever the publisher last wrote.
        run.record.log("cell", &sources.pose(u64::MAX / 2));
    }
    finish::finish(run, &exec, driven, t_wall).await
}
