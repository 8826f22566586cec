//! `protocol`: what the processes of a cell say to each other, and how they are deployed.
//!
//! - this module: the wire protocol between the orchestrator and the agents, versioned JSON
//!   payloads, and the key expressions (built here and nowhere else); [`arm`]: the arm agents'
//!   messages; [`cell`]: the cell's 3D state; [`schema`]: their JSON Schemas (`docs/schema/`);
//! - [`deploy`]: deployment files (endpoints, router, TLS files, access control by role), with
//!   certificate checking behind the `tls` feature ([`deploy::tls`]);
//! - [`secret`]: tokens that never print, and the HMAC tags that authenticate heartbeats and
//!   run control.
//!
//! Pure data (serde) on top of `tasks`' model; the zenoh plumbing lives in the binaries.
//!
//! Messages are named by direction, as in dora-rs: [`ToAgent`] (commands, sent as a zenoh query
//! to `…/hand/<name>/cmd`), [`FromAgent`] (the query's reply), [`AgentState`] (published on
//! `…/hand/<name>/state` at the control rate) and [`AgentEvent`] (published on
//! `…/hand/<name>/event`). Every message carries [`VERSION`]; a peer speaking another version is
//! refused with an error that says both versions.

#![forbid(unsafe_code)]

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use tasks::object::Criterion;
use tasks::JOINT_COUNT;

pub mod arm;
pub mod cell;
pub mod deploy;
pub mod schema;
pub mod secret;
mod status;
pub use status::{ArmView, NodeStatus, NodeView, RunStage, RunStatus};

/// Protocol version of every message.
pub const VERSION: u32 = 1;

/// Root of every key expression.
pub const ROOT: &str = "cartesian/v1";

/// Liveliness token of a hand agent.
pub fn hand_alive(hand: &str) -> String {
    format!("{ROOT}/hand/{hand}/alive")
}
/// Queryable serving a hand's commands.
pub fn hand_cmd(hand: &str) -> String {
    format!("{ROOT}/hand/{hand}/cmd")
}
/// A bare ping queryable (empty reply): the raw round-trip baseline for benchmarks and probes.
pub fn hand_ping(hand: &str) -> String {
    format!("{ROOT}/hand/{hand}/ping")
}
/// A hand's state stream.
pub fn hand_state(hand: &str) -> String {
    format!("{ROOT}/hand/{hand}/state")
}
/// A hand's events.
pub fn hand_event(hand: &str) -> String {
    format!("{ROOT}/hand/{hand}/event")
}
/// A hand's bounded event log: a query with parameters `since=N` gets an [`EventLog`] of the
/// events with `seq > N` it still keeps (how the orchestrator fills gaps after a partition).
pub fn hand_events(hand: &str) -> String {
    format!("{ROOT}/hand/{hand}/events")
}
/// The key a hand's command replies are published under in a record's MCAP (`…/cmd/reply`).
pub fn hand_cmd_reply(hand: &str) -> String {
    format!("{ROOT}/hand/{hand}/cmd/reply")
}
/// A record line that has no wire message of its own, in a record's MCAP.
pub fn run_record(run: &str) -> String {
    format!("{ROOT}/orchestrator/{run}/record")
}
/// Every hand's state stream.
pub const ALL_HAND_STATES: &str = "cartesian/v1/hand/*/state";
/// Every hand's events.
pub const ALL_HAND_EVENTS: &str = "cartesian/v1/hand/*/event";
/// Every hand agent's liveliness token.
pub const ALL_HANDS_ALIVE: &str = "cartesian/v1/hand/*/alive";
/// Liveliness token of an orchestrator run.
pub fn orchestrator_alive(run: &str) -> String {
    format!("{ROOT}/orchestrator/{run}/alive")
}
/// A run's heartbeat (the agents' deadman), published by its orchestrator.
pub fn orchestrator_heartbeat(run: &str) -> String {
    format!("{ROOT}/orchestrator/{run}/heartbeat")
}
/// Every run's liveliness token.
pub const ALL_RUNS_ALIVE: &str = "cartesian/v1/orchestrator/*/alive";
/// Every run's heartbeat.
pub const ALL_HEARTBEATS: &str = "cartesian/v1/orchestrator/*/heartbeat";
/// Run control for one run, one key per action (`…/control/pause`, `…/resume`, `…/abort`), so
/// the deployment's access control can grant each by role: a [`RunControl`] put here asks for
/// that action.
pub fn run_control(run: &str, action: RunAction) -> String {
    let a = match action {
        RunAction::Pause => "pause",
        RunAction::Resume => "resume",
        RunAction::Abort => "abort",
    };
    format!("{ROOT}/orchestrator/{run}/control/{a}")
}
/// Every run-control key of one run.
pub fn run_control_all(run: &str) -> String {
    format!("{ROOT}/orchestrator/{run}/control/*")
}
/// A run's status snapshots ([`RunStatus`]), published by its orchestrator.
pub fn run_status(run: &str) -> String {
    format!("{ROOT}/orchestrator/{run}/status")
}
/// Every run's status.
pub const ALL_RUN_STATUS: &str = "cartesian/v1/orchestrator/*/status";
/// A run's cell geometry ([`cell::CellGeometry`]), every 2 s.
pub fn run_geometry(run: &str) -> String {
    format!("{ROOT}/orchestrator/{run}/geometry")
}
/// A run's moving frames ([`cell::CellPose`]).
pub fn run_cell(run: &str) -> String {
    format!("{ROOT}/orchestrator/{run}/cell")
}
/// Every run's cell geometry.
pub const ALL_RUN_GEOMETRY: &str = "cartesian/v1/orchestrator/*/geometry";
/// Every run's moving frames.
pub const ALL_RUN_CELL: &str = "cartesian/v1/orchestrator/*/cell";
/// The emergency stop: a put of [`EStop`] here stops every agent (latched until `reset`).
pub const ESTOP: &str = "cartesian/v1/estop";

/// The hand inside a `…/hand/<hand>/<what>` key expression.
pub fn hand_of_key<'a>(key: &'a str, what: &str) -> Option<&'a str> {
    key.strip_prefix(ROOT)?
        .strip_prefix("/hand/")?
        .strip_suffix(what)?
        .strip_suffix('/')
        .filter(|h| !h.is_empty() && !h.contains('/'))
}

/// The run id inside a `…/orchestrator/<run>/<what>` key expression.
pub fn run_of_key<'a>(key: &'a str, what: &str) -> Option<&'a str> {
    key.strip_prefix(ROOT)?
        .strip_prefix("/orchestrator/")?
        .strip_suffix(what)?
        .strip_suffix('/')
        .filter(|r| !r.is_empty() && !r.contains('/'))
}

/// A command to an agent: a hand's ([`Command`], the default) or an arm's
/// ([`arm::ArmCommand`], as [`arm::ToArm`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ToAgent<C = Command> {
    pub version: u32,
    /// Chosen by the sender; echoed in the reply and in the events it causes.
    pub id: String,
    /// The orchestrator run that sends it (its liveliness is watched while the command runs).
    #[serde(default)]
    pub run: Option<String>,
    /// The deployment's shared token, when it has one (agents drop commands without it).
    #[serde(default)]
    pub token: Option<String>,
    /// The run's secret (with `run`): the key of its heartbeats' tags. Sent only inside
    /// commands, never published, logged or recorded (the record writes `<redacted>`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_secret: Option<String>,
    /// `home`, `move` and `release` on a hand that holds something are refused without it.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub force: bool,
    pub command: C,
}

impl<C: Clone> ToAgent<C> {
    /// A command with no run, token, secret or force.
    pub fn new(id: impl Into<String>, command: C) -> ToAgent<C> {
        ToAgent {
            version: VERSION,
            id: id.into(),
            run: None,
            token: None,
            run_secret: None,
            force: false,
            command,
        }
    }

    /// This command as the record keeps it: the token and the run's secret replaced by
    /// `<redacted>`.
    pub fn redacted(&self) -> ToAgent<C> {
        let r = |s: &Option<String>| s.as_ref().map(|_| REDACTED.to_string());
        ToAgent {
            token: r(&self.token),
            run_secret: r(&self.run_secret),
            ..self.clone()
        }
    }
}

/// What a record, a log or a report writes instead of a secret.
pub const REDACTED: &str = "<redacted>";

/// A procedure to run on a hand: the payload of [`Command::RunProcedure`], and what the
/// orchestrator's hand nodes and its predictor hold.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ProcedureRequest {
    pub object: String,
    /// Another procedure of the object's category (default: the object's own).
    #[serde(default)]
    pub procedure: Option<String>,
    #[serde(default)]
    pub reverse: bool,
    /// Criteria judged from the world afterwards (default: the object's own).
    #[serde(default)]
    pub success: Option<Vec<Criterion>>,
    /// Scalar parameter overrides (checked against the procedure's kinds and the hand).
    #[serde(default)]
    pub params: std::collections::BTreeMap<String, f64>,
    /// A new unit of the object is presented (a setup trial): a simulated backend places a
    /// fresh one instead of going on with the last. Refused while the hand holds an object.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub fresh: bool,
}

/// What a hand agent can be asked to do.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Command {
    /// Run an object's procedure (or another procedure of the same category) to the end.
    /// Replies when it is accepted; progress and the verdict come as events.
    RunProcedure(ProcedureRequest),
    /// Move one joint (mm, mm/s, effort 0..1000).
    Move {
        joint: usize,
        target_mm: f64,
        speed_mm_s: f64,
        effort: u16,
        /// Stop on contact before the target (a grasp): the joint keeps a bounded bite.
        #[serde(default)]
        probe: bool,
    },
    Home,
    /// Keep every standing order (the default when idle).
    Hold,
    /// Open a gripper's jaw to its maximum: the only command that lets go of an object.
    Release {
        gripper: Jaws,
    },
    /// Finish no further steps; keep every grasp.
    Stop,
    Status,
    /// Finish the current primitive step, then hold until `resume` (grasps kept).
    Pause,
    /// Go on after a `pause`.
    Resume,
    /// Clear a latched e-stop, a fault or a stop, after the operator has checked the cell. Refused
    /// while the e-stop is still being published. Moves nothing.
    Reset,
}

impl Command {
    /// Whether the command moves the hand (refused while stopped by an e-stop or a fault).
    pub fn moves(&self) -> bool {
        matches!(
            self,
            Command::RunProcedure(_)
                | Command::Move { .. }
                | Command::Home
                | Command::Release { .. }
        )
    }
}

/// Which jaws a `release` opens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Jaws {
    Base,
    Aux,
    Both,
}

impl Jaws {
    /// The jaw joints (q0 base, q4 aux).
    pub fn joints(self) -> &'static [usize] {
        match self {
            Jaws::Base => &[0],
            Jaws::Aux => &[4],
            Jaws::Both => &[0, 4],
        }
    }
}

/// What a hand agent is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Activity {
    /// Connecting to the servos; not ready for commands.
    Starting,
    /// Homing at start or on command; not ready for commands.
    Homing,
    /// Ready; standing orders kept.
    Idle,
    /// Executing a command (`command` names it).
    Running,
    /// Holding at a step boundary until `resume`.
    Paused,
    /// Stopped (a stop, a lost run, a deadman, an abort); `reason` says why. Grasps kept.
    Stopped,
    /// Latched emergency stop: every motion command is refused until `reset`.
    Estop,
    /// A servo or control fault: motion refused until `reset`.
    Fault,
}

impl Activity {
    /// Whether the agent takes commands in this state (starting and homing answer `busy`).
    pub fn ready(self) -> bool {
        !matches!(self, Activity::Starting | Activity::Homing)
    }
}

impl std::fmt::Display for Activity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = serde_json::to_value(self).ok();
        write!(f, "{}", s.as_ref().and_then(|v| v.as_str()).unwrap_or("?"))
    }
}

/// How a simulated world holds the object in the hand (from the world, not from the controller).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GripState {
    pub object: String,
    /// Friction capacity of the grippers on attached parts (N).
    pub capacity_n: f64,
    /// The object's weight (N).
    pub weight_n: f64,
    pub lifted: bool,
    pub dropped: bool,
}

/// What a run's heartbeat says about the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunPhase {
    Running,
    Paused,
    /// The run is over: agents holding for it need no more heartbeats.
    Ended,
}

/// Published by a run's orchestrator on `…/orchestrator/<run>/heartbeat` (default 20 Hz).
/// `seq` rises strictly; `mac` is the HMAC-SHA256 of run, seq and phase under the run's secret
/// (sent to the agents only inside its commands): an agent counts a heartbeat only if its tag
/// verifies and its `seq` is higher than any it counted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Heartbeat {
    pub version: u32,
    pub run: String,
    pub seq: u64,
    pub phase: RunPhase,
    /// Hex HMAC-SHA256 tag (see [`Heartbeat::signed`]).
    #[serde(default)]
    pub mac: String,
}

/// The label of heartbeat tags.
const HEARTBEAT_TAG: &str = "cartesian/v1 heartbeat";
/// The label of run-control tags.
const RUN_CONTROL_TAG: &str = "cartesian/v1 run_control";

impl Heartbeat {
    fn fields(run: &str, seq: u64, phase: RunPhase) -> [String; 3] {
        [run.to_string(), seq.to_string(), format!("{phase:?}")]
    }

    /// A heartbeat tagged with the run's secret.
    pub fn signed(run: &str, seq: u64, phase: RunPhase, secret: &str) -> Heartbeat {
        let f = Self::fields(run, seq, phase);
        let f: Vec<&str> = f.iter().map(String::as_str).collect();
        Heartbeat {
            version: VERSION,
            run: run.to_string(),
            seq,
            phase,
            mac: crate::secret::tag(secret, HEARTBEAT_TAG, &f),
        }
    }

    /// Whether its tag verifies under `secret` (constant time).
    pub fn verifies(&self, secret: &str) -> bool {
        let f = Self::fields(&self.run, self.seq, self.phase);
        let f: Vec<&str> = f.iter().map(String::as_str).collect();
        crate::secret::verify(secret, HEARTBEAT_TAG, &f, &self.mac)
    }
}

/// A run-control request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunAction {
    Pause,
    Resume,
    Abort,
}

/// Put on `…/orchestrator/<run>/control` by the CLI, the live view or any zenoh client allowed
/// to. The orchestrator refuses one whose `seq` it has seen from that sender (a replay), or whose
/// `sent_unix_ms` is more than 5 s from its own clock, and, where the deployment has a token, one
/// whose `mac` (HMAC-SHA256 of every other field under the token) does not verify.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RunControl {
    pub version: u32,
    pub run: String,
    pub action: RunAction,
    #[serde(default)]
    pub reason: Option<String>,
    /// Who asked (free text: user@host, a certificate name).
    #[serde(default)]
    pub by: Option<String>,
    /// Rises with every request of one sender (its clock in microseconds is one such number).
    pub seq: u64,
    /// The sender's clock when it sent this (UNIX milliseconds: an integer, so the tag covers
    /// exactly what was sent; a float may not come back from JSON to the last bit).
    pub sent_unix_ms: u64,
    /// Hex HMAC-SHA256 tag under the deployment's token (empty without a token).
    #[serde(default)]
    pub mac: String,
}

impl RunControl {
    fn fields(&self) -> Vec<String> {
        vec![
            self.run.clone(),
            format!("{:?}", self.action),
            self.reason.clone().unwrap_or_default(),
            self.by.clone().unwrap_or_default(),
            self.seq.to_string(),
            self.sent_unix_ms.to_string(),
        ]
    }

    /// A request sent now (`now_unix_s`, whose microseconds are its `seq`), tagged with the
    /// deployment's token if there is one.
    pub fn new(
        run: &str,
        action: RunAction,
        reason: Option<String>,
        by: Option<String>,
        now_unix_s: f64,
        token: Option<&str>,
    ) -> RunControl {
        let mut c = RunControl {
            version: VERSION,
            run: run.to_string(),
            action,
            reason,
            by,
            seq: (now_unix_s * 1e6).max(0.0) as u64,
            sent_unix_ms: (now_unix_s * 1e3).max(0.0) as u64,
            mac: String::new(),
        };
        if let Some(t) = token {
            let f = c.fields();
            let f: Vec<&str> = f.iter().map(String::as_str).collect();
            c.mac = crate::secret::tag(t, RUN_CONTROL_TAG, &f);
        }
        c
    }

    /// Whether its tag verifies under the deployment's token (constant time).
    pub fn verifies(&self, token: &str) -> bool {
        let f = self.fields();
        let f: Vec<&str> = f.iter().map(String::as_str).collect();
        crate::secret::verify(token, RUN_CONTROL_TAG, &f, &self.mac)
    }
}

/// Put on `cartesian/v1/estop` by anyone allowed to stop the cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct EStop {
    pub version: u32,
    pub reason: String,
    #[serde(default)]
    pub by: Option<String>,
}

/// The reply to a command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FromAgent {
    pub version: u32,
    pub id: String,
    pub hand: String,
    pub ok: bool,
    #[serde(default)]
    pub error: Option<String>,
    #[serde(default)]
    pub state: Option<AgentState>,
    /// The agent computer's clock when it replied (UNIX seconds): with the round trip, the
    /// orchestrator estimates each agent's clock offset.
    #[serde(default)]
    pub clock_s: Option<f64>,
    /// With a `status` reply: sha256 of each configuration file the agent loaded (its hand file
    /// and the object/procedure library), by path relative to the config folder.
    #[serde(default)]
    pub fingerprint: Option<std::collections::BTreeMap<String, String>>,
    /// With a `status` reply: what the agent is (its software and backend), for the record.
    #[serde(default)]
    pub agent: Option<AgentInfo>,
}

/// What an agent says it is, in its `status` reply.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct AgentInfo {
    /// `hand-agent` and its version, e.g. "hand-agent 0.1.0".
    pub software: String,
    /// `"sim"`, `"pty"` (the servo emulator) or `"serial:<device>"` (a real hand).
    pub backend: String,
}

/// Published at the control rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct AgentState {
    pub version: u32,
    pub hand: String,
    /// Hand time (s) on the agent's clock.
    pub t_s: f64,
    /// Control ticks so far: increases every tick while the control thread lives.
    #[serde(default)]
    pub ticks: u64,
    /// Whether the agent takes commands (not starting or homing).
    #[serde(default)]
    pub ready: bool,
    pub homed: bool,
    pub q_mm: [f64; JOINT_COUNT],
    pub speed_mm_s: [f64; JOINT_COUNT],
    /// Effort limit of each joint's standing order (0..1000).
    pub effort: [u16; JOINT_COUNT],
    /// Each servo's present load from the last read (signed, 0.1 % of stall torque).
    #[serde(default)]
    pub load: [i32; JOINT_COUNT],
    /// Joints whose last move ended in contact (their standing order is a bounded bite).
    pub contact: [bool; JOINT_COUNT],
    /// Joints that get no goals (faulted or silent servos) until `reset`.
    #[serde(default)]
    pub disabled: [bool; JOINT_COUNT],
    pub activity: Activity,
    /// The command being executed, if any.
    #[serde(default)]
    pub command: Option<String>,
    /// The run this agent is executing or holding for, if any; while `stopped`, the run that
    /// was stopped (never served again).
    #[serde(default)]
    pub run: Option<String>,
    /// Why the agent is stopped, latched or faulted.
    #[serde(default)]
    pub reason: Option<String>,
    /// Current procedure step (file:line), if any.
    #[serde(default)]
    pub step: Option<String>,
    /// The object in the hand (simulated backends: whether the world says it is held;
    /// "unknown" after a restart found a loaded jaw).
    #[serde(default)]
    pub holding: Option<String>,
    /// Jaws found squeezing at start ("base", "aux"): the agent did not home.
    #[serde(default)]
    pub loaded_jaws: Vec<String>,
    /// The simulated world's grip on the object (sim and pty backends).
    #[serde(default)]
    pub grip: Option<GripState>,
    #[serde(default)]
    pub fault: Option<String>,
    /// Wall milliseconds since the served run's last heartbeat, if it has one.
    #[serde(default)]
    pub heartbeat_age_ms: Option<f64>,
    /// The `seq` of the last event this agent published (0: none yet).
    #[serde(default)]
    pub event_seq: u64,
    /// The control tick's jitter: p99 − p50 of the wall time between its last 500 ticks (ms).
    #[serde(default)]
    pub tick_jitter_ms: f64,
}

/// Something that happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct AgentEvent {
    pub version: u32,
    pub hand: String,
    pub t_s: f64,
    /// Increases by one per event of this agent.
    pub seq: u64,
    /// The command that caused it.
    #[serde(default)]
    pub id: Option<String>,
    pub event: Event,
    /// The agent computer's clock when it was published (UNIX seconds).
    #[serde(default)]
    pub clock_s: Option<f64>,
}

/// One quantity of one part, read from the simulated world (the names success criteria use).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Reading {
    pub part: String,
    pub quantity: tasks::object::Quantity,
    pub value: f64,
}

/// The answer to a query on [`hand_events`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EventLog {
    pub version: u32,
    pub hand: String,
    /// The oldest `seq` still kept (events before it were dropped from the bounded log).
    pub oldest: u64,
    /// The last `seq` published.
    pub last: u64,
    pub events: Vec<AgentEvent>,
}

/// The `since=N` of an event-log query's parameters (`None`: absent or not a number).
pub fn since_of(parameters: &str) -> Option<u64> {
    parameters
        .split(['&', ';'])
        .find_map(|kv| kv.strip_prefix("since="))
        .and_then(|v| v.parse().ok())
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Event {
    StepStarted {
        step: String,
    },
    StepFinished {
        step: String,
    },
    Measurement {
        name: String,
        value: f64,
    },
    /// The command's work is over. `success` is the simulated world's verdict where there is one
    /// (None on hardware: completed, not verified).
    Finished {
        success: Option<bool>,
        reasons: Vec<String>,
        hand_s: f64,
        /// The simulated world's state of each part at the end (none on hardware): what the
        /// orchestrator's bench world learns (a cap off, a knob's turns, a plunger's stroke).
        #[serde(default)]
        readings: Vec<Reading>,
    },
    Failed {
        reason: String,
    },
    Fault {
        reason: String,
    },
    /// Stopped (a stop command, an e-stop, a deadman, or the commanding orchestrator went
    /// away); grasps kept.
    Stopped {
        reason: String,
        /// What stopped it (typed: an orchestrator decides on this, never on the reason's text).
        #[serde(default)]
        cause: StopCause,
    },
    /// Holding at a step boundary (pause).
    Paused,
    Resumed,
    /// A latched e-stop, a fault or a stop was cleared by `reset`.
    Reset,
}

/// What stopped an agent's command (the [`Event::Stopped`] it says so with).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StopCause {
    /// A `stop` command.
    Command,
    /// An e-stop (latched until `reset`).
    Estop,
    /// The served run's heartbeat went silent for the deadman.
    Deadman,
    /// The served run's liveliness went away.
    RunGone,
    /// A fault of the body.
    Fault,
    /// Not said (an older peer).
    #[default]
    Other,
}

/// Why a payload was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("protocol version {got}, this peer speaks {VERSION}")]
    Version { got: u32 },
    #[error("malformed message: {0}")]
    Malformed(String),
}

/// Parses a message, checking the version before anything else.
pub fn decode<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, WireError> {
    #[derive(Deserialize)]
    struct V {
        version: Option<u32>,
    }
    let v: V = serde_json::from_slice(bytes).map_err(|e| WireError::Malformed(e.to_string()))?;
    match v.version {
        Some(VERSION) => {
            serde_json::from_slice(bytes).map_err(|e| WireError::Malformed(e.to_string()))
        }
        Some(got) => Err(WireError::Version { got }),
        None => Err(WireError::Malformed("no `version` field".into())),
    }
}

/// Encodes a message as JSON.
pub fn encode<T: Serialize>(m: &T) -> Vec<u8> {
    serde_json::to_vec(m).expect("protocol types always serialise")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_round_trip_and_other_versions_are_refused() {
        let m = ToAgent {
            run: Some("r".into()),
            ..ToAgent::new(
                "n1",
                Command::RunProcedure(ProcedureRequest {
                    object: "centrifuge_tube_50ml".into(),
                    ..Default::default()
                }),
            )
        };
        let b = encode(&m);
        assert_eq!(decode::<ToAgent>(&b).unwrap(), m);
        let s = String::from_utf8(b)
            .unwrap()
            .replace("\"version\":1", "\"version\":2");
        assert_eq!(
            decode::<ToAgent>(s.as_bytes()).unwrap_err(),
            WireError::Version { got: 2 }
        );
        assert!(matches!(
            decode::<ToAgent>(b"{]"),
            Err(WireError::Malformed(_))
        ));
        assert!(matches!(
            decode::<ToAgent>(br#"{"version":1,"id":"x","command":{"kind":"dance"}}"#),
            Err(WireError::Malformed(_))
        ));
    }

    #[test]
    fn heartbeats_and_run_control_carry_tags_that_only_their_secret_makes() {
        let hb = Heartbeat::signed("r1", 5, RunPhase::Running, "s3cret");
        assert!(hb.verifies("s3cret"));
        assert!(!hb.verifies("guess"));
        for forged in [
            Heartbeat {
                seq: 6,
                ..hb.clone()
            },
            Heartbeat {
                phase: RunPhase::Ended,
                ..hb.clone()
            },
            Heartbeat {
                run: "r2".into(),
                ..hb.clone()
            },
            Heartbeat {
                mac: String::new(),
                ..hb.clone()
            },
        ] {
            assert!(!forged.verifies("s3cret"), "{forged:?}");
        }
        let c = RunControl::new(
            "r1",
            RunAction::Resume,
            None,
            Some("me".into()),
            1.7e9,
            Some("tok"),
        );
        assert_eq!(c.seq, 1_700_000_000_000_000);
        assert!(c.verifies("tok") && !c.verifies("tok2"));
        assert!(!RunControl {
            action: RunAction::Abort,
            ..c.clone()
        }
        .verifies("tok"));
        assert!(!RunControl {
            seq: c.seq + 1,
            ..c.clone()
        }
        .verifies("tok"));
        // A run-control message without its sequence and time is refused.
        assert!(decode::<RunControl>(br#"{"version":1,"run":"r1","action":"resume"}"#).is_err());
        // The record's copy of a command has no secret in it.
        let m = ToAgent {
            token: Some("tok".into()),
            run_secret: Some("s3cret".into()),
            ..ToAgent::new("x", Command::Home)
        };
        let text = String::from_utf8(encode(&m.redacted())).unwrap();
        assert!(
            !text.contains("tok\"") && !text.contains("s3cret"),
            "{text}"
        );
        assert!(text.contains(REDACTED));
    }
}
