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

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use arm_adapters::bench::{Bench, ObjectPose};
use arm_adapters::Embodiment;
use arm_adapters::JointTrajectory;
use serde::Serialize;
use tasks::protocol::arm::{ArmCommand, ToArm};
use tasks::protocol::{
    self, AgentEvent, AgentState, Command, EStop, Event, FromAgent, RunAction, RunControl,
    RunPhase, RunStage, ToAgent,
};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinSet;
use zenoh::sample::SampleKind;
use zenoh::Session;

use crate::arms::Arms;
use crate::dag::{Action, Protocol};
use crate::fill::{self, Shared};
use crate::record::Record;
use crate::scheduler::{Completion, Input, NodeSpec, NodeStatus, Outcome, Output, Scheduler};
use crate::status::{self, Board};

#[derive(Debug, Clone)]
pub struct RunOptions {
    pub run_id: String,
    /// Robot seconds per wall second (the agents' time scale).
    pub time_scale: f64,
    pub discovery_timeout: Duration,
    /// Print live progress.
    pub live: bool,
    /// The deployment's token, sent with every command.
    pub token: Option<tasks::secret::Secret>,
    /// Run-control requests must carry a tag under this key (the deployment's token, where
    /// the run has a deployment); without one, only their freshness is checked.
    pub control_key: Option<tasks::secret::Secret>,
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
    pub liquid: arm_adapters::bench::Liquid,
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

use crate::gate::{Gate, Routes};

pub use hand_agent::commander::{command, CommandError};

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

fn hands_of(p: &Protocol) -> BTreeSet<String> {
    p.nodes
        .iter()
        .flat_map(|n| n.holds.iter())
        .filter_map(|r| r.strip_prefix("hand:").map(str::to_string))
        .collect()
}

/// The agents a node needs (the scheduler's `hands`): its hand, or its arms as
/// [`arm_agent_id`]s.
fn hands_of_node(n: &crate::dag::Node) -> Vec<String> {
    match &n.action {
        Action::Hand { hand, .. } | Action::Release { hand } => vec![hand.clone()],
        _ => n.arm_targets.iter().map(|(a, _)| arm_agent_id(a)).collect(),
    }
}

/// Follows agents' liveliness tokens: a token gone is recorded and becomes
/// [`Outside::Lost`] of the agent `name_of` names for its key.
async fn watch_losses(
    watch: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    out: mpsc::UnboundedSender<Outside>,
    rec: Arc<Record>,
    name_of: impl Fn(&str) -> Option<String>,
) {
    while let Ok(s) = watch.recv_async().await {
        if s.kind() == SampleKind::Delete {
            let k = s.key_expr().as_str();
            rec.log("agent_lost", &k);
            if let Some(a) = name_of(k) {
                let _ = out.send(Outside::Lost(a));
            }
        }
    }
}

/// The arms the protocol moves.
fn arms_of(p: &Protocol) -> BTreeSet<String> {
    p.nodes
        .iter()
        .flat_map(|n| n.arm_targets.iter().map(|(a, _)| a.clone()))
        .collect()
}

/// An arm agent as the scheduler names it (`arm:<name>`: arms and hands may share names).
fn arm_agent_id(arm: &str) -> String {
    format!("arm:{arm}")
}

/// Waits until every hand's liveliness token is seen.
pub async fn discover(
    session: &Session,
    hands: &BTreeSet<String>,
    timeout: Duration,
) -> Result<(), DiscoveryError> {
    let t0 = Instant::now();
    let mut missing: BTreeSet<String> = hands.clone();
    while !missing.is_empty() {
        let replies = session
            .liveliness()
            .get(protocol::ALL_HANDS_ALIVE)
            .timeout(Duration::from_millis(300))
            .await
            .map_err(|e| DiscoveryError::Zenoh(e.to_string()))?;
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                let k = s.key_expr().as_str();
                missing.retain(|h| protocol::hand_alive(h) != k);
            }
        }
        if missing.is_empty() {
            break;
        }
        if t0.elapsed() > timeout {
            return Err(DiscoveryError::NotFound {
                timeout_s: timeout.as_secs_f64(),
                missing: missing.into_iter().collect::<Vec<_>>().join(", "),
            });
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Ok(())
}

/// Waits until every hand's agent says it is ready (not starting or homing), printing which one
/// it waits for; bounded by `timeout` from `t0`.
/// Also checks each agent's configuration fingerprint against `opts.fingerprints`, takes the
/// event baseline, and samples clock offsets. Returns what each agent said it is (software,
/// backend, fingerprint), for the record.
pub async fn wait_ready(
    session: &Session,
    hands: &BTreeSet<String>,
    t0: Instant,
    opts: &RunOptions,
    books: &Shared,
) -> Result<BTreeMap<String, serde_json::Value>, DiscoveryError> {
    let mut seen = BTreeMap::new();
    let (token, timeout, live, fingerprints) = (
        opts.token.clone(),
        opts.discovery_timeout,
        opts.live,
        &opts.fingerprints,
    );
    let mut said: BTreeMap<String, String> = BTreeMap::new();
    for h in hands {
        loop {
            let msg = ToAgent {
                token: token.as_ref().map(|t| t.expose().to_string()),
                ..ToAgent::new("ready?", Command::Status)
            };
            let why = match command_clocked(session, h, &msg, Duration::from_secs(2), books).await {
                Ok(r) => match r.state {
                    Some(s) if s.ready => {
                        if let (Some(want), Some(got)) = (fingerprints.get(h), &r.fingerprint) {
                            let d = tasks::fingerprint::differences(want, got);
                            if !d.is_empty() {
                                return Err(DiscoveryError::ConfigMismatch {
                                    hand: h.clone(),
                                    files: d
                                        .iter()
                                        .map(|(f, why)| format!("{f} ({why})"))
                                        .collect::<Vec<_>>()
                                        .join(", "),
                                });
                            }
                        }
                        seen.insert(
                            h.clone(),
                            serde_json::json!({
                                "software": r.agent.as_ref().map(|a| &a.software),
                                "backend": r.agent.as_ref().map(|a| &a.backend),
                                "fingerprint": r.fingerprint,
                            }),
                        );
                        fill::lock(books).seqs.baseline(h, s.event_seq);
                        // A few more round trips for the clock offset (the shortest wins).
                        for _ in 0..4 {
                            let _ =
                                command_clocked(session, h, &msg, Duration::from_secs(1), books)
                                    .await;
                        }
                        break;
                    }
                    Some(s) => s.activity.to_string(),
                    None => r.error.unwrap_or_else(|| "no state".into()),
                },
                Err(e) => e.to_string(),
            };
            if t0.elapsed() > timeout {
                return Err(DiscoveryError::NotReady {
                    hand: h.clone(),
                    timeout_s: timeout.as_secs_f64(),
                    why,
                });
            }
            if live && said.get(h) != Some(&why) {
                use std::io::Write;
                let _ = writeln!(std::io::stdout(), "waiting for agent `{h}` ({why}) ...");
                said.insert(h.clone(), why);
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
    Ok(seen)
}

/// [`command`], with the round trip and the agent's clock given to the run's clock estimate.
pub async fn command_clocked(
    session: &Session,
    hand: &str,
    msg: &ToAgent,
    timeout: Duration,
    books: &Shared,
) -> Result<FromAgent, CommandError> {
    let t0 = hand_agent::agent::clock_s();
    let r = command(session, hand, msg, timeout).await?;
    let t1 = hand_agent::agent::clock_s();
    if let Some(c) = r.clock_s {
        fill::lock(books).clocks.sample(hand, t0, t1, c);
    }
    Ok(r)
}

struct Exec {
    session: Session,
    proto: Arc<Protocol>,
    record: Arc<Record>,
    routes: Routes,
    /// The run's arm agents.
    arms: Arc<Arms>,
    /// The embodiment (each arm's chain, for planning its motions).
    emb: Arc<Embodiment>,
    start: Instant,
    scale: f64,
    run: String,
    live: bool,
    token: Option<tasks::secret::Secret>,
    /// The run's secret: sent inside its commands, the key of its heartbeats' tags; never
    /// published, logged or recorded.
    secret: tasks::secret::Secret,
    /// Who sends the commands (the record names it on each).
    subject: String,
    /// True while the run is paused: arms stop at their next waypoint.
    paused: watch::Receiver<bool>,
    books: Shared,
    /// The run's status snapshot (node states, arm progress) for live views.
    board: Board,
    /// The bench world: arms from their motions, objects riding with the hands that hold them.
    bench: SharedBench,
    /// Each tip the run put into a mouth, as the world measured it.
    tips: Tips,
}

type Tips = Arc<Mutex<Vec<(String, crate::dag::TipCheck, arm_adapters::bench::TipPlace)>>>;

/// A default node deadline is at least the predicted duration plus this much wall time.
pub const DEADLINE_WALL_MARGIN: Duration = Duration::from_secs(2);

/// The run's bench world follows moving arms at this period of robot time (s).
pub const BENCH_TICK_S: f64 = 0.1;

/// A tip in a mouth after a motion: how far off the axis, how deep, how tilted.
#[derive(Debug, Clone, Serialize)]
pub struct TipReport {
    pub node: String,
    pub pipette: String,
    pub vessel: String,
    pub lateral_mm: f64,
    pub depth_mm: f64,
    pub angle_deg: f64,
}

/// The bench world, shared by the arm motions and the agents' state stream.
type SharedBench = Arc<Mutex<Bench>>;

/// What a hand's world now holds, on the bench: taken by the arm that carries the hand, or let
/// go of. The record gets the change and the objects' poses; a hand that says it holds an
/// object its arm is not at is said loudly (the bench does not pretend it follows).
fn bench_holding(bench: &SharedBench, rec: &Record, arm: &str, holding: Option<&str>) {
    let mut b = bench.lock().unwrap_or_else(|e| e.into_inner());
    let held = b.held_by(arm).map(|o| o.name.clone());
    if held.as_deref() == holding {
        return;
    }
    if held.is_some() {
        if let Some((object, place)) = b.let_go(arm) {
            rec.log(
                "object_released",
                &serde_json::json!({"arm": arm, "object": object, "place": place}),
            );
        }
    }
    if let Some(o) = holding {
        match b.take(arm, o) {
            Ok(off) => rec.log(
                "object_taken",
                &serde_json::json!({"arm": arm, "object": o, "off_grasp_mm": off * 1000.0}),
            ),
            Err(e) => {
                tracing::error!("bench world: {e}");
                rec.log("bench_error", &e.to_string());
            }
        }
    }
    rec.log("objects", &b.moved());
}

impl Exec {
    fn robot_now(&self) -> f64 {
        self.start.elapsed().as_secs_f64() * self.scale
    }

    fn say(&self, msg: String) {
        if self.live {
            // Printed by the record's writer once what came before is on disk.
            self.record
                .say(format!("[{:>7.2} s] {msg}", self.robot_now()));
        }
    }

    fn wall(&self, robot_s: f64) -> Duration {
        Duration::try_from_secs_f64(robot_s / self.scale).unwrap_or(Duration::MAX)
    }

    /// Waits while the run is paused.
    async fn unpaused(&self) {
        let mut p = self.paused.clone();
        let _ = p.wait_for(|paused| !paused).await;
    }

    async fn run_node(self: Arc<Self>, i: usize, attempt: u32) -> Result<Completion, String> {
        let node = &self.proto.nodes[i];
        match &node.action {
            Action::Wait { seconds } => {
                tokio::time::sleep(self.wall(*seconds)).await;
                Ok(Completion::Verified)
            }
            Action::Arm { .. } | Action::Pair { .. } | Action::Dip { .. } => {
                // Waypoint by waypoint, every arm of the node at once, each planned from where
                // its agent says it stands; a pause takes effect at the next waypoint.
                let segments = node
                    .arm_targets
                    .iter()
                    .map(|(_, t)| t.len())
                    .max()
                    .unwrap_or(0);
                let t_node = self.robot_now();
                let arms_of: Vec<&String> = node.arm_targets.iter().map(|(a, _)| a).collect();
                for k in 0..segments {
                    for a in &arms_of {
                        let f = k as f64 / segments.max(1) as f64;
                        self.board.arm(self.robot_now(), a, Some(&node.id), f);
                    }
                    self.unpaused().await;
                    self.segment(i, attempt, k).await?;
                }
                self.record.log(
                    "objects",
                    &self.bench.lock().unwrap_or_else(|e| e.into_inner()).moved(),
                );
                // A tip the motion put into a mouth: the world checks where it really is.
                if let Some(check) = &node.tip_check {
                    let b = self.bench.lock().unwrap_or_else(|e| e.into_inner()).clone();
                    let got = crate::dag::verify_tip(&b, check);
                    let place = b.tip_in(&check.pipette, &check.vessel).ok();
                    self.record.log(
                        "tip",
                        &serde_json::json!({"node": node.id, "pipette": check.pipette, "vessel": check.vessel, "place": place, "ok": got.is_ok()}),
                    );
                    if let Some(t) = place {
                        self.tips.lock().unwrap_or_else(|e| e.into_inner()).push((
                            node.id.clone(),
                            check.clone(),
                            t,
                        ));
                    }
                    got?;
                }
                for a in &arms_of {
                    self.board.arm(self.robot_now(), a, None, 1.0);
                }
                self.record.log(
                    "arm_motion",
                    &serde_json::json!({"node": node.id, "robot_s": self.robot_now() - t_node}),
                );
                // Where the arms went is what their agents measured at the end of each motion
                // (each judged within its arrival tolerance of the planned waypoint).
                Ok(Completion::Verified)
            }
            Action::Release { hand } => {
                let cmd = Command::Release {
                    gripper: tasks::protocol::Jaws::Both,
                };
                self.command_and_wait(i, attempt, hand, cmd).await
            }
            Action::Hand { hand, request } => {
                let cmd = Command::RunProcedure(request.clone());
                self.command_and_wait(i, attempt, hand, cmd).await
            }
        }
    }

    /// Segment `k` of arm node `i`: every arm of the node to its `k`-th target at once, each
    /// as a trajectory planned from the arm's reported joints. The bench follows the arms'
    /// reported states on the way (what the hands hold rides along) and is where they arrived
    /// at the end.
    async fn segment(&self, i: usize, attempt: u32, k: usize) -> Result<(), String> {
        let node = &self.proto.nodes[i];
        let mut moves = vec![];
        for (arm, targets) in &node.arm_targets {
            let Some(q) = targets.get(k) else { continue };
            let a = self
                .emb
                .arm(arm)
                .ok_or_else(|| format!("no arm `{arm}` in the embodiment"))?;
            let from = self
                .arms
                .latest(arm)
                .ok_or_else(|| format!("arm `{arm}`: no state from its agent"))?
                .q;
            let plan = JointTrajectory::plan(&a.chain, &from, q, a.speed_scale);
            // A real arm plays the trajectory on its own clock, which may run behind this one
            // (a simulator slower than real time): twice as long, and 5 s (the arm agent itself
            // gives up 1.5x and 1 s after the plan's end).
            let timeout = self.wall(plan.duration_s * 2.0) + Duration::from_secs(5);
            let msg = ToArm {
                run: Some(self.run.clone()),
                token: self.token.as_ref().map(|t| t.expose().to_string()),
                run_secret: Some(self.secret.expose().to_string()),
                ..ToArm::new(
                    self.nonce_id(&format!("{}/{attempt}/{k}", node.id)),
                    ArmCommand::Follow {
                        trajectory: arm_adapters::trajectory::of_plan(&plan),
                    },
                )
            };
            let arms = self.arms.clone();
            let rec = self.record.clone();
            let arm = arm.clone();
            moves.push(async move {
                let r = arms.move_and_wait(&arm, msg, &rec, timeout).await;
                (arm, r)
            });
        }
        let names: Vec<String> = node.arm_targets.iter().map(|(a, _)| a.clone()).collect();
        let all = futures::future::join_all(moves);
        tokio::pin!(all);
        let results = loop {
            tokio::select! {
                r = &mut all => break r,
                _ = tokio::time::sleep(self.wall(BENCH_TICK_S)) => {
                    let mut b = self.bench.lock().unwrap_or_else(|e| e.into_inner());
                    for a in &names {
                        if let Some(s) = self.arms.latest(a) {
                            b.set_arm(a, &s.q).map_err(|e| e.to_string())?;
                        }
                    }
                }
            }
        };
        let mut b = self.bench.lock().unwrap_or_else(|e| e.into_inner());
        for (a, r) in results {
            let s = r?;
            b.set_arm(&a, &s.q).map_err(|e| e.to_string())?;
        }
        Ok(())
    }

    fn msg(&self, id: String, command: Command) -> ToAgent {
        ToAgent {
            run: Some(self.run.clone()),
            token: self.token.as_ref().map(|t| t.expose().to_string()),
            run_secret: Some(self.secret.expose().to_string()),
            // A release node puts an object back: letting go of it is what it is for.
            force: matches!(command, Command::Release { .. }),
            ..ToAgent::new(id, command)
        }
    }

    /// A fresh command id: `<run>/<what>/<nonce>`. The nonce is random and first leaves this
    /// process inside the (token-protected) command, so an id cannot be guessed from the run's
    /// status; the routes remember which hand each id went to.
    fn new_id(
        &self,
        what: &str,
        hand: &str,
        tx: Option<mpsc::UnboundedSender<AgentEvent>>,
    ) -> String {
        let id = self.nonce_id(what);
        self.routes
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(id.clone(), (hand.to_string(), tx));
        id
    }

    /// `<run>/<what>/<nonce>`, the nonce random.
    fn nonce_id(&self, what: &str) -> String {
        let nonce = tasks::secret::random_hex(8).unwrap_or_else(|_| {
            format!(
                "{:x}",
                Instant::now().elapsed().as_nanos() ^ u128::from(std::process::id())
            )
        });
        format!("{}/{what}/{nonce}", self.run)
    }

    /// Sends node `i`'s command to `hand` and follows its events to the verdict.
    async fn command_and_wait(
        &self,
        i: usize,
        attempt: u32,
        hand: &str,
        cmd: Command,
    ) -> Result<Completion, String> {
        let node = &self.proto.nodes[i];
        let (tx, mut rx) = mpsc::unbounded_channel();
        let id = self.new_id(&format!("{}/{attempt}", node.id), hand, Some(tx));
        let msg = self.msg(id, cmd);
        self.record.log(
            "command",
            &serde_json::json!({"hand": hand, "by": self.subject, "message": msg.redacted()}),
        );
        let reply = command_clocked(
            &self.session,
            hand,
            &msg,
            Duration::from_secs(5),
            &self.books,
        )
        .await
        .map_err(|e| e.to_string())?;
        self.record.log("reply", &reply);
        if !reply.ok {
            return Err(format!(
                "agent `{hand}` refused: {}",
                reply.error.unwrap_or_default()
            ));
        }
        while let Some(ev) = rx.recv().await {
            match ev.event {
                Event::Measurement { name, value } => {
                    self.say(format!("        {:<16} {name} = {value:.2} mm", node.id))
                }
                Event::Finished {
                    success,
                    reasons,
                    readings,
                    ..
                } => {
                    // What the hand's world did to its object, on the bench (liquid moved).
                    if let Action::Hand { request, .. } = &node.action {
                        let mut b = self.bench.lock().unwrap_or_else(|e| e.into_inner());
                        if let Some(stroke) = b.report(&request.object, &readings) {
                            self.record.log("stroke", &stroke);
                        }
                        self.record.log("liquid", &b.liquid);
                    }
                    if success == Some(true) {
                        if let Some(x) = &node.expect_liquid {
                            let b = self.bench.lock().unwrap_or_else(|e| e.into_inner());
                            if let Some(why) = x.judge(&b.liquid) {
                                return Err(format!("the bench world says no: {why}"));
                            }
                        }
                    }
                    return match success {
                        Some(true) => Ok(Completion::Verified),
                        None if node.verify => Err(
                            "completed but not verified, and this node must be verified (no \
                             world to judge it)"
                                .into(),
                        ),
                        None => Ok(Completion::Unverified),
                        Some(false) => Err(format!(
                            "the simulated world says no: {}",
                            reasons.join("; ")
                        )),
                    };
                }
                Event::Failed { reason } => return Err(reason),
                Event::Stopped { reason } => return Err(format!("stopped: {reason}")),
                Event::Paused => self.say(format!("paused {:<16} holding", node.id)),
                _ => {}
            }
        }
        Err("event stream ended".into())
    }

    /// Sends `cmd` to every arm in `arms` at once, as this run; logs each reply.
    async fn to_arms(&self, arms: &[String], what: &str, cmd: ArmCommand) {
        let msg = |_: &str| ToArm {
            run: Some(self.run.clone()),
            token: self.token.as_ref().map(|t| t.expose().to_string()),
            run_secret: Some(self.secret.expose().to_string()),
            ..ToArm::new(self.nonce_id(what), cmd.clone())
        };
        self.arms.to_all(arms, what, msg, &self.record).await;
    }

    /// Sends `cmd` to every hand in `hands` at once; logs each reply.
    async fn to_all(&self, hands: &[String], what: &str, cmd: Command) {
        let mut js = JoinSet::new();
        for h in hands {
            let (s, h) = (self.session.clone(), h.clone());
            let msg = self.msg(self.new_id(what, &h, None), cmd.clone());
            js.spawn(async move {
                let r = command(&s, &h, &msg, Duration::from_secs(2)).await;
                (h, r)
            });
        }
        while let Some(Ok((h, r))) = js.join_next().await {
            let (ok, error) = match &r {
                Ok(f) => (f.ok, f.error.clone()),
                Err(e) => (false, Some(e.to_string())),
            };
            self.record.log(
                &format!("{what}_sent"),
                &serde_json::json!({"hand": h, "ok": ok, "error": error}),
            );
        }
    }
}

/// How fast a hand's clock ran against this computer's, from its state stream.
#[derive(Debug, Clone, Default)]
struct Pace {
    first: Option<(Instant, f64)>,
    last: Option<(Instant, f64)>,
    jitter_ms: f64,
    /// The last seconds of (wall, hand time), for the recent rate.
    recent: std::collections::VecDeque<(Instant, f64)>,
}

/// The window over which a hand's recent pace is measured.
const PACE_WINDOW: Duration = Duration::from_secs(2);

impl Pace {
    fn see(&mut self, at: Instant, t_s: f64, jitter_ms: f64) {
        self.first.get_or_insert((at, t_s));
        self.last = Some((at, t_s));
        self.jitter_ms = self.jitter_ms.max(jitter_ms);
        self.recent.push_back((at, t_s));
        while self
            .recent
            .front()
            .is_some_and(|(w, _)| at.duration_since(*w) > PACE_WINDOW)
        {
            self.recent.pop_front();
        }
    }

    /// Hand seconds per wall second over the last [`PACE_WINDOW`] (none over less than half).
    fn recent_rate(&self) -> Option<f64> {
        let ((w0, t0), (w1, t1)) = (*self.recent.front()?, *self.recent.back()?);
        let wall = w1.duration_since(w0).as_secs_f64();
        (wall >= PACE_WINDOW.as_secs_f64() / 2.0).then(|| (t1 - t0) / wall)
    }

    /// Hand seconds per wall second over what was seen (none over less than a second).
    fn achieved(&self) -> Option<f64> {
        let ((w0, t0), (w1, t1)) = (self.first?, self.last?);
        let wall = w1.duration_since(w0).as_secs_f64();
        (wall >= 1.0).then(|| (t1 - t0) / wall)
    }
}

/// The scheduler's clock: wall time, slowed to the slowest simulated hand's pace. Deadlines are
/// robot time; a simulation that cannot keep up with the time scale asked runs slower, and its
/// nodes' deadlines stretch with it (simulated time yields). Real hands and the wall clock keep
/// their pace (rate 1), and the deadman does not use this clock at all.
struct CellClock {
    last: Instant,
    now: Duration,
}

impl CellClock {
    fn new() -> CellClock {
        CellClock {
            last: Instant::now(),
            now: Duration::ZERO,
        }
    }

    /// Advances by the wall time since the last call × the slowest hand's recent pace against
    /// the time scale (at most 1).
    fn tick(&mut self, paces: &Mutex<BTreeMap<String, Pace>>, scale: f64) -> Duration {
        let wall = self.last.elapsed();
        self.last = Instant::now();
        let rate = paces
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .values()
            .filter_map(Pace::recent_rate)
            .map(|r| r / scale)
            .fold(1.0f64, f64::min)
            .clamp(0.05, 1.0);
        self.now += wall.mul_f64(rate);
        self.now
    }
}

/// Outside requests to the scheduler (run control, e-stop, loss).
enum Outside {
    /// SIGINT or SIGTERM (see [`Interrupt`]).
    Interrupted(String),
    Control(RunControl),
    EStop(EStop),
    Lost(String),
    /// A client's router is gone: every agent is cut off.
    Cut(String),
}

/// The run so far, as `summary.json` holds it between node changes (`"outcome": "running"`).
fn progress(
    proto: &Protocol,
    emb: &Embodiment,
    nodes: &[NodeResult],
    opts: &RunOptions,
) -> serde_json::Value {
    serde_json::json!({
        "run": opts.run_id,
        "protocol": proto.name,
        "embodiment": emb.name,
        "succeeded": false,
        "outcome": "running",
        "nodes": nodes,
        "predicted_makespan_s": proto.predicted_makespan_s,
        "critical_path": proto.critical_path,
        "time_scale": opts.time_scale,
    })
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
    let proto = Arc::new(proto);
    let hands = hands_of(&proto);
    let mut results: Vec<NodeResult> = proto
        .nodes
        .iter()
        .enumerate()
        .map(|(i, nd)| NodeResult {
            id: nd.id.clone(),
            status: NodeStatus::NotRun,
            start_s: None,
            end_s: None,
            predicted_start_s: proto.predicted_start[i],
            predicted_s: nd.predicted_s,
            deadline_s: nd.deadline_s,
            attempts: 0,
            reason: None,
        })
        .collect();
    let mut fail: Option<String> = None;
    let arm_names: Vec<String> = emb.arms.iter().map(|a| a.name.clone()).collect();
    let board = Board::new(status::initial(
        &opts.run_id,
        &proto,
        &emb.name,
        &arm_names,
        opts.time_scale,
    ));
    let status_pub = tokio::spawn(board.clone().publish(session.clone()));
    let bench: SharedBench = Arc::new(Mutex::new(opts.bench.clone()));
    let tips: Tips = Arc::default();
    // The state recorder outlives the run by a little: each hand's state after the end (held,
    // stopped, latched) belongs in the record.
    let mut states_task: Option<tokio::task::JoinHandle<()>> = None;
    let activities: Arc<Mutex<HashMap<String, tasks::protocol::Activity>>> = Arc::default();
    // Each hand's pace: its clock against this computer's, and its control tick's jitter.
    let paces: Arc<Mutex<BTreeMap<String, Pace>>> = Arc::default();
    // Set when an e-stop reaches this run: the record then waits for every hand's latch.
    let estopped = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut bg = JoinSet::new();
    let (out_tx, mut out_rx) = mpsc::unbounded_channel::<Outside>();
    {
        let (o, interrupt) = (out_tx.clone(), opts.interrupt.clone());
        bg.spawn(async move {
            let why = interrupt.raised().await;
            let _ = o.send(Outside::Interrupted(why));
        });
    }
    let refused_controls = Arc::new(std::sync::atomic::AtomicUsize::new(0));

    let token = session
        .liveliness()
        .declare_token(protocol::orchestrator_alive(&opts.run_id))
        .await;
    if let Err(e) = &token {
        fail = Some(format!("zenoh: {e}"));
    }
    // The run's secret: 256 random bits, or no run at all.
    let secret = match tasks::secret::random_hex(32) {
        Ok(s) => tasks::secret::Secret::new(s),
        Err(e) => {
            fail = Some(format!("no randomness for the run's secret: {e}"));
            tasks::secret::Secret::new(String::new())
        }
    };
    // The heartbeat on a thread of its own: the run's other work cannot starve it, and only
    // a gap it saw itself counts as a freeze.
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
    // Events, believed only from the hand that was commanded (the gate), checked in to the
    // run's books and routed to the node that caused them (live or fetched from an agent's log
    // after a gap).
    let routes: Routes = Arc::new(Mutex::new(HashMap::new()));
    let books: Shared = Arc::default();
    let gate = Arc::new(Gate::new(&opts.run_id, routes.clone(), record.clone()));
    let subs = (
        session.declare_subscriber(protocol::ALL_HAND_EVENTS).await,
        session
            .liveliness()
            .declare_subscriber(protocol::ALL_HANDS_ALIVE)
            .await,
        session
            .declare_subscriber(protocol::run_control_all(&opts.run_id))
            .await,
        session.declare_subscriber(protocol::ESTOP).await,
        session.declare_subscriber(protocol::ALL_HAND_STATES).await,
    );
    match subs {
        (Ok(events), Ok(watch), Ok(control), Ok(estop), Ok(states)) => {
            let (g, rec, b) = (gate.clone(), record.clone(), books.clone());
            bg.spawn(async move {
                while let Ok(s) = events.recv_async().await {
                    let key = s.key_expr().as_str();
                    let key_hand = crate::gate::hand_of_key(key, "event").unwrap_or(key);
                    match protocol::decode::<AgentEvent>(&s.payload().to_bytes()) {
                        Ok(ev) => {
                            if g.admit(key_hand, &ev) && fill::check_in(&b, &rec, &ev, "event") {
                                g.route(&ev);
                            }
                        }
                        Err(e) => tracing::warn!("dropped an event on {key}: {e}"),
                    }
                }
            });
            bg.spawn(watch_losses(watch, out_tx.clone(), record.clone(), |k| {
                crate::gate::hand_of_key(k, "alive").map(str::to_string)
            }));
            let (o, rec, run) = (out_tx.clone(), record.clone(), opts.run_id.clone());
            let (key, refused) = (opts.control_key.clone(), refused_controls.clone());
            bg.spawn(async move {
                let mut fresh = crate::control::Freshness::default();
                while let Ok(s) = control.recv_async().await {
                    let now = hand_agent::agent::clock_s();
                    let verdict = protocol::decode::<RunControl>(&s.payload().to_bytes())
                        .map_err(|e| e.to_string())
                        .and_then(|c| {
                            crate::control::judge(
                                &run,
                                s.key_expr().as_str(),
                                &c,
                                key.as_ref(),
                                now,
                                &mut fresh,
                            )
                            .map(|()| c)
                        });
                    match verdict {
                        Ok(c) => {
                            rec.log("run_control", &c);
                            let _ = o.send(Outside::Control(c));
                        }
                        Err(why) => {
                            refused.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            tracing::warn!("refused a run-control request: {why}");
                            rec.log(
                                "refused_run_control",
                                &serde_json::json!({"key": s.key_expr().as_str(), "why": why}),
                            );
                        }
                    }
                }
            });
            let (o, rec, flag) = (out_tx.clone(), record.clone(), estopped.clone());
            bg.spawn(async move {
                while let Ok(s) = estop.recv_async().await {
                    match protocol::decode::<EStop>(&s.payload().to_bytes()) {
                        Ok(e) => {
                            flag.store(true, std::sync::atomic::Ordering::SeqCst);
                            rec.log("estop", &e);
                            let _ = o.send(Outside::EStop(e));
                        }
                        Err(e) => {
                            tracing::warn!("refused an e-stop message: {e}");
                            rec.log("refused_estop", &e.to_string());
                        }
                    }
                }
            });
            // A client reaches the agents only through its router: without one, every agent is
            // cut off (zenoh keeps their liveliness tokens until it reconnects).
            if opts.client {
                let (o, rec, s) = (out_tx.clone(), record.clone(), session.clone());
                bg.spawn(async move {
                    loop {
                        tokio::time::sleep(Duration::from_millis(50)).await;
                        if s.info().routers_zid().await.next().is_none() {
                            let why =
                                "the router is unreachable: every agent is cut off".to_string();
                            rec.log("router_lost", &why);
                            let _ = o.send(Outside::Cut(why));
                            return;
                        }
                    }
                });
            }
            bg.spawn(fill::fill_loop(
                session.clone(),
                books.clone(),
                gate.clone(),
            ));
            // Each agent's state changes (activity, object held, fault) go into the record, and
            // its state stream at STATE_RECORD_HZ of hand time (the report's joint plots).
            let (rec, b, acts) = (record.clone(), books.clone(), activities.clone());
            let paces = paces.clone();
            let bench = bench.clone();
            let arm_of: HashMap<String, String> = emb
                .arms
                .iter()
                .map(|a| (a.hand.clone(), a.name.clone()))
                .collect();
            states_task = Some(tokio::spawn(async move {
                type Key = (String, Option<String>, Option<String>);
                let mut last: HashMap<String, Key> = HashMap::new();
                let mut sampled: HashMap<String, f64> = HashMap::new();
                let mut refused = 0u64;
                while let Ok(s) = states.recv_async().await {
                    let Ok(st) = protocol::decode::<AgentState>(&s.payload().to_bytes()) else {
                        continue;
                    };
                    // A state is the hand's whose key it came on, or nobody's.
                    let key = s.key_expr().as_str();
                    if crate::gate::hand_of_key(key, "state") != Some(st.hand.as_str()) {
                        refused += 1;
                        if refused <= 20 {
                            rec.log(
                                "refused_state",
                                &serde_json::json!({"key": key, "hand": st.hand, "why": "its body names another hand than its key"}),
                            );
                        }
                        continue;
                    }
                    fill::lock(&b).seqs.advertise(&st.hand, st.event_seq);
                    paces
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .entry(st.hand.clone())
                        .or_default()
                        .see(Instant::now(), st.t_s, st.tick_jitter_ms);
                    acts.lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .insert(st.hand.clone(), st.activity);
                    let now = (
                        st.activity.to_string(),
                        st.holding.clone(),
                        st.fault.clone(),
                    );
                    if last.get(&st.hand) != Some(&now) {
                        rec.log("agent_state", &st);
                        let before = last.get(&st.hand).map(|k| &k.1);
                        if let Some(arm) = arm_of.get(&st.hand) {
                            if before != Some(&st.holding) {
                                bench_holding(&bench, &rec, arm, st.holding.as_deref());
                            }
                        }
                        last.insert(st.hand.clone(), now);
                        sampled.insert(st.hand.clone(), st.t_s);
                    } else {
                        let due = sampled.get(&st.hand).is_none_or(|t| {
                            st.t_s - t >= 1.0 / STATE_RECORD_HZ - 1e-9 || st.t_s < *t
                        });
                        if due {
                            rec.log("state", &st);
                            sampled.insert(st.hand.clone(), st.t_s);
                        }
                    }
                }
            }));
        }
        (Err(e), ..) | (_, Err(e), ..) | (.., Err(e), _, _) | (.., Err(e), _) | (.., Err(e)) => {
            fail = fail.or(Some(format!("zenoh: {e}")))
        }
    }
    // The arms: their agents' states and events, and their liveliness (an arm lost aborts the
    // run as a hand lost does).
    let arms_used = arms_of(&proto);
    let arms = match Arms::start(session, record.clone()).await {
        Ok(a) => Arc::new(a),
        Err(e) => {
            fail = fail.or(Some(e));
            Arc::new(Arms::none(session))
        }
    };
    match session
        .liveliness()
        .declare_subscriber(tasks::protocol::arm::ALL_ARMS_ALIVE)
        .await
    {
        Ok(watch) => {
            bg.spawn(watch_losses(watch, out_tx.clone(), record.clone(), |k| {
                tasks::protocol::arm::arm_of_key(k, "alive").map(arm_agent_id)
            }));
        }
        Err(e) => fail = fail.or(Some(format!("zenoh: {e}"))),
    }
    if fail.is_none() {
        let t0 = Instant::now();
        if let Err(e) = discover(session, &hands, opts.discovery_timeout).await {
            fail = Some(e.to_string());
        } else {
            match wait_ready(session, &hands, t0, opts, &books).await {
                // Before anything moves: what each agent said it is.
                Ok(seen) => record.log("agents", &seen),
                Err(e) => fail = Some(e.to_string()),
            }
            if fail.is_none() {
                let status = || ToArm {
                    token: opts.token.as_ref().map(|t| t.expose().to_string()),
                    ..ToArm::new("ready?", ArmCommand::Status)
                };
                match arms
                    .wait_ready(&arms_used, status, t0, opts.discovery_timeout, opts.live)
                    .await
                {
                    Ok(seen) => record.log("arm_agents", &seen),
                    Err(e) => fail = Some(e),
                }
            }
            // A deadman this computer's scheduling cannot hold: said before anything moves.
            if let Some(st) = hb.as_ref().map(|h| h.stats()).filter(|st| st.beats >= 10) {
                let deadman_ms = opts.deadman.as_secs_f64() * 1000.0;
                if st.gap_p99_ms > deadman_ms / 3.0 {
                    let why = format!(
                        "the heartbeat thread's gap p99 is {:.0} ms over its first {} beats, more \
                         than a third of the deadman ({deadman_ms:.0} ms): on this computer the \
                         agents may stop for a late heartbeat; raise deadman_ms or give the \
                         heartbeat thread a real-time priority ({})",
                        st.gap_p99_ms, st.beats, st.priority
                    );
                    tracing::warn!("{why}");
                    record.log("warning", &why);
                    if opts.live {
                        use std::io::Write;
                        let _ = writeln!(std::io::stdout(), "WARNING: {why}");
                    }
                }
            }
        }
    }
    let (paused_tx, paused_rx) = watch::channel(false);
    let exec = Arc::new(Exec {
        session: session.clone(),
        proto: proto.clone(),
        record: record.clone(),
        routes,
        arms: arms.clone(),
        emb: Arc::new(emb.clone()),
        start: Instant::now(),
        scale: opts.time_scale,
        run: opts.run_id.clone(),
        live: opts.live,
        token: opts.token.clone(),
        secret,
        subject: opts.subject.clone(),
        paused: paused_rx,
        books: books.clone(),
        board: board.clone(),
        bench: bench.clone(),
        tips: tips.clone(),
    });
    if fail.is_none() {
        board.update(0.0, |s| s.stage = RunStage::Running);
    }
    record.log("run_started", &serde_json::json!({"run": opts.run_id, "start_unix": record.start_unix, "protocol": proto.name, "embodiment": emb.name, "predicted_makespan_s": proto.predicted_makespan_s, "critical_path": proto.critical_path}));
    record.log("status", &board.snapshot());

    let specs: Vec<NodeSpec> = proto
        .nodes
        .iter()
        .map(|nd| {
            let by_id: HashMap<&str, usize> = proto
                .nodes
                .iter()
                .enumerate()
                .map(|(i, x)| (x.id.as_str(), i))
                .collect();
            NodeSpec {
                id: nd.id.clone(),
                after: nd.after.iter().map(|d| by_id[d.as_str()]).collect(),
                retries: nd.retries,
                hands: hands_of_node(nd),
                // A default deadline leaves at least DEADLINE_WALL_MARGIN of wall time past the
                // predicted duration: at 10x a robot margin is a fraction of a second, which a
                // busy computer's scheduling alone can use up. A node's own deadline is exact.
                deadline: if nd.deadline_explicit {
                    exec.wall(nd.deadline_s)
                } else {
                    exec.wall(nd.deadline_s)
                        .max(exec.wall(nd.predicted_s) + DEADLINE_WALL_MARGIN)
                },
            }
        })
        .collect();
    let mut sched = Scheduler::new(specs);
    let fail_before_start = fail.is_some();
    let mut clock = CellClock::new();
    let mut running: JoinSet<(usize, u32, Result<Completion, String>)> = JoinSet::new();
    let mut tasks: HashMap<tokio::task::Id, (usize, u32)> = HashMap::new();
    let mut abort_ms = None;
    let mut outputs: Vec<Output> = match &fail {
        Some(why) => sched.handle(
            Input::Abort(why.clone()),
            clock.tick(&paces, opts.time_scale),
        ),
        None => sched.handle(Input::Start, clock.tick(&paces, opts.time_scale)),
    };
    let mut record_abort = false;
    loop {
        // The heartbeat thread watches that this loop keeps turning (see LOOP_STALL).
        if let Some(h) = &hb {
            h.turned();
        }
        // A run never goes on unrecorded: a record that cannot be written aborts it to a hold.
        if let Some(why) = record.failed().filter(|_| !record_abort) {
            record_abort = true;
            exec.say(format!("RECORD FAILED: {why}"));
            outputs.extend(sched.handle(
                Input::Abort(format!(
                    "the run record cannot be written, and a run never goes on unrecorded: {why}"
                )),
                clock.tick(&paces, opts.time_scale),
            ));
        }
        // Carry out what the scheduler said.
        for o in std::mem::take(&mut outputs) {
            match o {
                Output::Dispatch { node, attempt } => {
                    let nd = &proto.nodes[node];
                    results[node].attempts = attempt;
                    results[node].start_s.get_or_insert(exec.robot_now());
                    let start = results[node].start_s;
                    board.node(exec.robot_now(), node, |n| {
                        n.status = NodeStatus::Running;
                        n.attempt = attempt;
                        n.start_s = start;
                        n.reason = None;
                    });
                    record.log(
                        "node_started",
                        &serde_json::json!({"node": nd.id, "attempt": attempt}),
                    );
                    record.progress(&progress(&proto, emb, &results, opts));
                    exec.say(format!("start  {:<16} {}", nd.id, describe(&nd.action)));
                    let e = exec.clone();
                    let h = running
                        .spawn(async move { (node, attempt, e.run_node(node, attempt).await) });
                    tasks.insert(h.id(), (node, attempt));
                }
                Output::Status {
                    node,
                    status,
                    reason,
                } => {
                    let id = proto.nodes[node].id.clone();
                    results[node].status = status;
                    if status != NodeStatus::Running {
                        if status != NodeStatus::Cancelled {
                            results[node].end_s = Some(exec.robot_now());
                        }
                        results[node].reason = reason.clone();
                    }
                    let (end, why) = (results[node].end_s, results[node].reason.clone());
                    board.node(exec.robot_now(), node, |n| {
                        n.status = status;
                        n.end_s = end;
                        n.reason = why;
                    });
                    record.log("status", &board.snapshot());
                    // In the record (synced) before the operator is told.
                    if status != NodeStatus::Running {
                        record.log(
                            &format!("node_{}", status.to_string().replace('-', "_")),
                            &serde_json::json!({"node": id, "reason": reason}),
                        );
                        record.progress(&progress(&proto, emb, &results, opts));
                    }
                    match status {
                        NodeStatus::Succeeded => {
                            let d = results[node].end_s.unwrap_or(0.0)
                                - results[node].start_s.unwrap_or(0.0);
                            exec.say(format!(
                                "done   {id:<16} {d:.1} s (predicted {:.1} s)",
                                proto.nodes[node].predicted_s
                            ));
                        }
                        NodeStatus::Unverified => exec.say(format!(
                            "done?  {id:<16} completed, NOT VERIFIED (no world to judge it)"
                        )),
                        NodeStatus::Failed => exec.say(format!(
                            "FAILED {id:<16} {}",
                            reason.clone().unwrap_or_default()
                        )),
                        _ => {}
                    }
                }
                Output::Retry { node, reason } => {
                    let id = &proto.nodes[node].id;
                    exec.say(format!("retry  {id:<16} {reason}"));
                    record.log(
                        "node_retry",
                        &serde_json::json!({"node": id, "reason": reason}),
                    );
                }
                Output::StopAll(why) => {
                    let t_abort = Instant::now();
                    running.abort_all();
                    let still: Vec<String> = hands
                        .iter()
                        .filter(|h| !sched.lost().contains(h))
                        .cloned()
                        .collect();
                    let arms_left: Vec<String> = arms_used
                        .iter()
                        .filter(|a| !sched.lost().contains(&arm_agent_id(a)))
                        .cloned()
                        .collect();
                    tokio::join!(
                        exec.to_all(&still, "stop", Command::Stop),
                        exec.to_arms(&arms_left, "arm_stop", ArmCommand::Stop),
                    );
                    abort_ms = Some(t_abort.elapsed().as_secs_f64() * 1000.0);
                    exec.say(format!(
                        "run stopped: {why}; every remaining hand told to hold"
                    ));
                }
                Output::PauseAll => {
                    let _ = paused_tx.send(true);
                    board.update(exec.robot_now(), |s| s.stage = RunStage::Paused);
                    if let Some(h) = &hb {
                        h.set_phase(RunPhase::Paused);
                    }
                    let all: Vec<String> = hands.iter().cloned().collect();
                    let arms_all: Vec<String> = arms_used.iter().cloned().collect();
                    tokio::join!(
                        exec.to_all(&all, "pause", Command::Pause),
                        exec.to_arms(&arms_all, "arm_pause", ArmCommand::Pause),
                    );
                    exec.say(
                        "PAUSED: hands hold after their current step, arms at their next waypoint"
                            .into(),
                    );
                }
                Output::ResumeAll => {
                    let _ = paused_tx.send(false);
                    board.update(exec.robot_now(), |s| s.stage = RunStage::Running);
                    if let Some(h) = &hb {
                        h.set_phase(RunPhase::Running);
                    }
                    let all: Vec<String> = hands.iter().cloned().collect();
                    let arms_all: Vec<String> = arms_used.iter().cloned().collect();
                    tokio::join!(
                        exec.to_all(&all, "resume", Command::Resume),
                        exec.to_arms(&arms_all, "arm_resume", ArmCommand::Resume),
                    );
                    exec.say("resumed".into());
                }
                Output::Done(_) => {}
            }
        }
        if sched.outcome().is_some() {
            break;
        }
        // Wake at least every 50 ms, and before handling what woke the loop, ask the heartbeat
        // thread whether this process was frozen (it saw a gap longer than the deadman, or has
        // not beaten since): then the agents have stopped, and nothing may be dispatched. A
        // loop that was merely slow (a busy computer) is not a freeze.
        let deadline = sched.next_deadline();
        let sleep_for = deadline
            .map(|d| d.saturating_sub(clock.tick(&paces, opts.time_scale)))
            .unwrap_or(Duration::from_secs(3600))
            .min(Duration::from_millis(50));
        let input = tokio::select! {
            done = running.join_next_with_id(), if !running.is_empty() => match done {
                Some(Ok((_, (_, _, Err(why))))) if why.starts_with("stopped: e-stop: ") => {
                    // The agent saw the e-stop first: the run is aborted, as for any e-stop.
                    Input::EStop(why.trim_start_matches("stopped: e-stop: ").to_string())
                }
                Some(Ok((_, (node, attempt, result)))) => Input::Finished { node, attempt, result },
                Some(Err(e)) => {
                    let Some(&(node, attempt)) = tasks.get(&e.id()) else { continue };
                    if e.is_cancelled() { continue }
                    let message = e.try_into_panic().ok()
                        .and_then(|p| p.downcast_ref::<&str>().map(|s| s.to_string())
                            .or_else(|| p.downcast_ref::<String>().cloned()))
                        .unwrap_or_else(|| "a panic".into());
                    Input::Panicked { node, attempt, message }
                }
                None => Input::Tick,
            },
            Some(o) = out_rx.recv() => outside_input(o, &exec),
            _ = tokio::time::sleep(sleep_for) => Input::Tick,
        };
        if let Some(why) = hb.as_ref().and_then(|h| h.frozen()) {
            outputs = sched.handle(Input::Abort(why), clock.tick(&paces, opts.time_scale));
            continue;
        }
        // A run succeeds only if every agent of it is still there at its end.
        if let Input::Finished {
            node,
            result: Ok(_),
            ..
        } = &input
        {
            if sched.last_one(*node) {
                if let Some(h) = missing_agent(session, &hands).await {
                    exec.say(format!(
                        "LOST   agent `{h}` (not there at the end of the run)"
                    ));
                    outputs =
                        sched.handle(Input::AgentLost(h), clock.tick(&paces, opts.time_scale));
                    continue;
                }
            }
        }
        outputs = sched.handle(input, clock.tick(&paces, opts.time_scale));
    }
    let outcome = sched
        .outcome()
        .cloned()
        .unwrap_or(Outcome::Aborted("no outcome".into()));
    if outcome != Outcome::Succeeded {
        if let Some(w) = match &outcome {
            Outcome::Failed(w) | Outcome::Aborted(w) => Some(w),
            _ => None,
        } {
            let kind = if matches!(outcome, Outcome::Aborted(_)) {
                "aborted"
            } else {
                "failed"
            };
            exec.say(format!("run {kind}: {w}"));
        }
    }
    if let Some(h) = &hb {
        h.unwatch();
    }
    running.abort_all();
    let heartbeat = match hb {
        Some(h) => tokio::task::spawn_blocking(move || h.end(Duration::from_millis(500)))
            .await
            .ok(),
        None => None,
    };
    bg.abort_all();
    // Each hand's state after the end (held, stopped, latched) belongs in the record: wait
    // until none is still running a command (and, after an e-stop, until every hand shows its
    // latch: an idle hand gets the e-stop as late as a busy one), then stop recording states.
    // Before the run's token goes: what the agents do because it went is not this run's record.
    let hand_list: Vec<String> = hands.iter().cloned().collect();
    let latch = estopped.load(std::sync::atomic::Ordering::SeqCst);
    settle(&activities, &hand_list, latch, Duration::from_secs(1)).await;
    if let Some(t) = states_task {
        t.abort();
    }
    drop(token);
    let record_gaps = if fail_before_start {
        vec![]
    } else {
        fill::finish(session, &books, &gate, &hand_list, opts.fill_patience).await
    };

    if !record_gaps.is_empty() {
        exec.say(format!(
            "the record is INCOMPLETE: {}",
            record_gaps
                .iter()
                .map(|g| format!("{} seq {}..{}: {}", g.hand, g.from_seq, g.to_seq, g.why))
                .collect::<Vec<_>>()
                .join("; ")
        ));
    }
    let (clocks, events, events_recovered) = {
        let b = fill::lock(&books);
        (
            b.clocks.all(),
            hand_list.iter().map(|h| b.seqs.count(h)).sum(),
            b.recovered,
        )
    };
    let starts = results
        .iter()
        .filter_map(|r| r.start_s)
        .fold(f64::INFINITY, f64::min);
    let ends = results.iter().filter_map(|r| r.end_s).fold(0.0, f64::max);
    let makespan = if starts.is_finite() {
        ends - starts
    } else {
        0.0
    };
    // Each hand's pace, read once (a guard held in the literal below would lock it twice).
    let (time_scale_achieved, tick_jitter_ms): (BTreeMap<String, f64>, BTreeMap<String, f64>) = {
        let p = paces.lock().unwrap_or_else(|e| e.into_inner());
        (
            p.iter()
                .filter_map(|(h, x)| x.achieved().map(|a| (h.clone(), a)))
                .collect(),
            p.iter().map(|(h, x)| (h.clone(), x.jitter_ms)).collect(),
        )
    };
    // One snapshot of the bench (a guard held in the literal below would lock it twice).
    let end_bench = bench.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let mut summary = Summary {
        run: opts.run_id.clone(),
        protocol: proto.name.clone(),
        embodiment: emb.name.clone(),
        succeeded: outcome == Outcome::Succeeded,
        outcome,
        nodes: results,
        makespan_s: makespan,
        objects: end_bench.moved(),
        liquid: end_bench.liquid.clone(),
        tips: tips
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .map(|(node, c, t)| TipReport {
                node: node.clone(),
                pipette: c.pipette.clone(),
                vessel: c.vessel.clone(),
                lateral_mm: t.lateral_mm,
                depth_mm: t.depth_mm,
                angle_deg: t.angle_deg,
            })
            .collect(),
        predicted_makespan_s: proto.predicted_makespan_s,
        critical_path: proto.critical_path.clone(),
        makespan_over_critical_path: makespan / proto.predicted_makespan_s.max(1e-9),
        serial_s: proto.serial_s,
        wall_s: t_wall.elapsed().as_secs_f64(),
        time_scale: opts.time_scale,
        abort_ms,
        clocks,
        events,
        events_recovered,
        record_complete: record_gaps.is_empty() && !fail_before_start,
        record_gaps,
        refused_events: gate.refused(),
        refused_run_controls: refused_controls.load(std::sync::atomic::Ordering::Relaxed),
        heartbeat,
        time_scale_achieved,
        tick_jitter_ms,
    };
    board.update(exec.robot_now(), |s| {
        (s.stage, s.reason) = match &summary.outcome {
            Outcome::Succeeded => (RunStage::Succeeded, None),
            Outcome::Unverified => (RunStage::Unverified, None),
            Outcome::Failed(w) => (RunStage::Failed, Some(w.clone())),
            Outcome::Aborted(w) => (RunStage::Aborted, Some(w.clone())),
        }
    });
    let _ = tokio::time::timeout(Duration::from_secs(2), status_pub).await;
    record.log("status", &board.snapshot());
    record.log("run_ended", &summary);
    if let Err(e) = record.summary(&summary) {
        // The record does not close: whatever happened, the run cannot count as a success.
        let why = format!(
            "{}: summary.json could not be written: {e}",
            record.dir.display()
        );
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), "orchestrator: RUN RECORD FAILED: {why}");
        summary.succeeded = false;
        summary.outcome = Outcome::Aborted(why);
    }
    // The report and the MCAP file are CPU work: on the blocking pool, off the runtime.
    let (dir, run) = (record.dir.clone(), opts.run_id.clone());
    let _ = tokio::task::spawn_blocking(move || {
        match crate::report::write(&dir) {
            Ok(w) if w.problems.is_empty() => {}
            Ok(w) => tracing::warn!(
                "{}: written from a damaged record: {}",
                w.file.display(),
                w.problems
                    .iter()
                    .map(|p| p.to_string())
                    .collect::<Vec<_>>()
                    .join("; ")
            ),
            Err(e) => tracing::warn!("no report: {e}"),
        }
        if let Err(e) = crate::mcap::write(&dir, &run) {
            tracing::warn!("no MCAP recording: {e}");
        }
    })
    .await;
    summary
}

/// Waits (at most `patience`) until no hand of the run is still running a command and, with
/// `latch` (an e-stop reached the run), every hand shows `estop`, so the record ends with each
/// hand's state after the run.
async fn settle(
    acts: &Mutex<HashMap<String, tasks::protocol::Activity>>,
    hands: &[String],
    latch: bool,
    patience: Duration,
) {
    use tasks::protocol::Activity;
    let t0 = Instant::now();
    while t0.elapsed() < patience {
        let busy = {
            let a = acts.lock().unwrap_or_else(|e| e.into_inner());
            hands.iter().any(|h| {
                let now = a.get(h);
                now == Some(&Activity::Running) || (latch && now != Some(&Activity::Estop))
            })
        };
        if !busy {
            return;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The record keeps each hand's state stream at this rate of hand time (plus every change of
/// activity, object held or fault).
pub const STATE_RECORD_HZ: f64 = 10.0;

/// A hand of the run whose liveliness token is gone, if any.
async fn missing_agent(session: &Session, hands: &BTreeSet<String>) -> Option<String> {
    let replies = session
        .liveliness()
        .get(protocol::ALL_HANDS_ALIVE)
        .timeout(Duration::from_millis(500))
        .await
        .ok()?;
    let mut alive = BTreeSet::new();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(s) = r.result() {
            alive.insert(s.key_expr().as_str().to_string());
        }
    }
    hands
        .iter()
        .find(|h| !alive.contains(&protocol::hand_alive(h)))
        .cloned()
}

fn outside_input(o: Outside, exec: &Exec) -> Input {
    match o {
        Outside::Control(c) => {
            let by = c.by.clone().unwrap_or_else(|| "someone".into());
            let why = c
                .reason
                .clone()
                .unwrap_or_else(|| format!("{:?} by {by}", c.action));
            exec.say(format!("run control: {:?} by {by}", c.action));
            match c.action {
                RunAction::Pause => Input::Pause(why),
                RunAction::Resume => Input::Resume(why),
                RunAction::Abort => Input::Abort(format!("aborted by {by}: {why}")),
            }
        }
        Outside::Interrupted(why) => {
            exec.say(format!("INTERRUPTED ({why}): stopping, every hand holding"));
            Input::Abort(format!("interrupted: {why}"))
        }
        Outside::EStop(e) => {
            exec.say(format!("E-STOP: {}", e.reason));
            Input::EStop(e.reason)
        }
        Outside::Lost(h) => {
            exec.say(format!("LOST   agent `{h}`"));
            Input::AgentLost(h)
        }
        Outside::Cut(w) => {
            exec.say(format!("LOST   {w}"));
            Input::Abort(w)
        }
    }
}

pub fn describe(a: &Action) -> String {
    match a {
        Action::Hand { hand, request: r } => format!(
            "hand {hand}: {}{}{}",
            r.procedure
                .as_ref()
                .map(|p| format!("{p} on "))
                .unwrap_or_default(),
            r.object,
            if r.reverse { " (reverse)" } else { "" }
        ),
        Action::Arm { arm, object, to } => format!("arm {arm}: {to} of {object}"),
        Action::Pair { pair, .. } => format!("both arms: {pair}"),
        Action::Dip {
            arm,
            object,
            vessel,
            ..
        } => format!("arm {arm}: {object}'s tip into {vessel}"),
        Action::Wait { seconds } => format!("wait {seconds} s"),
        Action::Release { hand } => format!("hand {hand}: release (put the object back)"),
    }
}
