//! The arm agents' messages: the same conventions as the hands' (a command as a zenoh query, its
//! reply, a state stream, events and a bounded event log, every message versioned), under
//! `cartesian/v1/arm/<name>/{alive,cmd,ping,state,event,events}`.
//!
//! An arm agent is told where to go as a timed joint trajectory ([`ArmCommand::Follow`]); the
//! orchestrator plans it (IK, collision sweeps, timing) and the agent checks it against the arm's
//! limits before anything moves. Events are the hands' [`Event`]s: `finished` when the
//! trajectory's last waypoint is reached, `stopped`, `fault`, `reset`.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::{Activity, AgentInfo, Event, ToAgent, ROOT};

/// An arm agent's key expressions, by what they carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmKey {
    /// Its liveliness token.
    Alive,
    /// The queryable serving its commands.
    Cmd,
    /// A bare ping queryable (the raw round-trip baseline).
    Ping,
    /// Its state stream.
    State,
    /// Its events.
    Event,
    /// Its bounded event log (`since=N`, as the hands').
    Events,
}

/// `cartesian/v1/arm/<arm>/<what>`.
pub fn arm_key(arm: &str, what: ArmKey) -> String {
    let w = match what {
        ArmKey::Alive => "alive",
        ArmKey::Cmd => "cmd",
        ArmKey::Ping => "ping",
        ArmKey::State => "state",
        ArmKey::Event => "event",
        ArmKey::Events => "events",
    };
    format!("{ROOT}/arm/{arm}/{w}")
}
/// Every arm's state stream.
pub const ALL_ARM_STATES: &str = "cartesian/v1/arm/*/state";
/// Every arm's events.
pub const ALL_ARM_EVENTS: &str = "cartesian/v1/arm/*/event";
/// Every arm agent's liveliness token.
pub const ALL_ARMS_ALIVE: &str = "cartesian/v1/arm/*/alive";

/// One waypoint: where every joint is (rad, in the chain's order) `t_s` seconds after the
/// trajectory starts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    pub t_s: f64,
    pub q: Vec<f64>,
}

/// A timed joint trajectory. The first waypoint is at `t_s = 0` and is where the arm stands;
/// times rise strictly; the arm is at rest at both ends. Between waypoints the joints follow
/// cubic Hermite segments (`arm_adapters::trajectory`, where the motion and its check live).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Trajectory {
    pub waypoints: Vec<Waypoint>,
}

/// What an arm agent can be asked to do.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ArmCommand {
    /// Follow a timed trajectory from where the arm stands. Replies when it is accepted (checked
    /// against the arm's limits first); `finished` comes as an event at its last waypoint.
    Follow {
        trajectory: Trajectory,
    },
    /// Move to the embodiment's home configuration (a planned joint move).
    Home,
    /// Keep the present position (the default when idle).
    Hold,
    /// Stop where the arm is and hold there; the trajectory is not finished.
    Stop,
    Status,
    /// Finish the trajectory being followed, then hold until `resume`.
    Pause,
    Resume,
    /// Clear a latched e-stop, a fault or a stop after the operator has checked the cell (on a
    /// Franka: its automatic error recovery). Moves nothing.
    Reset,
}

/// The flange's pose in the workstation frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FlangePose {
    /// Position (m).
    pub xyz_m: [f64; 3],
    /// Orientation as a unit quaternion (w, x, y, z).
    pub quat_wxyz: [f64; 4],
}

/// Published by an arm agent at its state rate (50 Hz or more).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ArmState {
    pub version: u32,
    pub arm: String,
    /// Arm time (s) on the agent's clock.
    pub t_s: f64,
    /// Control ticks so far: increases every tick while the control thread lives.
    #[serde(default)]
    pub ticks: u64,
    #[serde(default)]
    pub ready: bool,
    /// Joint positions (rad) in the chain's order.
    pub q: Vec<f64>,
    /// Joint velocities (rad/s).
    pub dq: Vec<f64>,
    /// Where the flange is (forward kinematics of `q`).
    #[serde(default)]
    pub flange: Option<FlangePose>,
    pub activity: Activity,
    /// The command being executed (a `follow` or `home`), if any.
    #[serde(default)]
    pub command: Option<String>,
    #[serde(default)]
    pub run: Option<String>,
    #[serde(default)]
    pub reason: Option<String>,
    /// The trajectory being followed: the last waypoint reached, of how many.
    #[serde(default)]
    pub waypoint: Option<usize>,
    #[serde(default)]
    pub waypoints: Option<usize>,
    #[serde(default)]
    pub fault: Option<String>,
    #[serde(default)]
    pub heartbeat_age_ms: Option<f64>,
    #[serde(default)]
    pub event_seq: u64,
    #[serde(default)]
    pub tick_jitter_ms: f64,
}

/// The reply to an arm command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct FromArm {
    pub version: u32,
    pub id: String,
    pub arm: String,
    pub ok: bool,
    #[serde(default)]
    pub error: Option<String>,
    #[serde(default)]
    pub state: Option<ArmState>,
    #[serde(default)]
    pub clock_s: Option<f64>,
    /// With a `status` reply: sha256 of each configuration file the agent loaded.
    #[serde(default)]
    pub fingerprint: Option<std::collections::BTreeMap<String, String>>,
    #[serde(default)]
    pub agent: Option<AgentInfo>,
}

/// Something that happened on an arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ArmEvent {
    pub version: u32,
    pub arm: String,
    pub t_s: f64,
    pub seq: u64,
    #[serde(default)]
    pub id: Option<String>,
    pub event: Event,
    #[serde(default)]
    pub clock_s: Option<f64>,
}

/// The answer to a query on an arm's [`ArmKey::Events`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ArmEventLog {
    pub version: u32,
    pub arm: String,
    pub oldest: u64,
    pub last: u64,
    pub events: Vec<ArmEvent>,
}

/// A command to an arm agent.
pub type ToArm = ToAgent<ArmCommand>;

/// The arm's name inside a `…/arm/<name>/<what>` key expression.
pub fn arm_of_key<'a>(key: &'a str, what: &str) -> Option<&'a str> {
    key.strip_prefix(ROOT)?
        .strip_prefix("/arm/")?
        .strip_suffix(what)?
        .strip_suffix('/')
        .filter(|a| !a.is_empty() && !a.contains('/'))
}
