//! `cell-sim`: a deterministic simulation of the whole cell on one seeded virtual clock, in the
//! style of FoundationDB's simulation testing and TigerBeetle's VOPR, at this system's size.
//!
//! It runs the real decisions: the orchestrator's [`Scheduler`](orchestrator::scheduler),
//! verdicts, event gate, run-control judge and record books; each hand agent's real control
//! loop (its supervisor, procedure runner and simulated servos, unchanged, as a coroutine on a
//! [`baton`]); each arm agent's real control loop and simulated arm. Between them is a simulated
//! network; around them operators and a rogue peer; and every fault (partitions that heal,
//! crashes and restarts, freezes, pauses, aborts, e-stops, forged and replayed messages) at a
//! time drawn from the seed. The [`invariants`] are checked at every step; a run that breaks one
//! is shrunk to its fewest faults and printed with the command that replays it.
//!
//! - [`baton`]: a control loop as a stackful coroutine on the virtual clock (one OS thread a run);
//! - [`net`]: the network (delay, loss, duplication, reordering, partitions);
//! - [`hand`], [`arm`]: the agents' processes, each behind a [`shell`] (their zenoh side);
//!   [`orch`]: the orchestrator's;
//! - [`faults`]: what a seed injects; [`world`]: one run; [`invariants`]: the rules;
//! - [`campaign`]: many seeds in parallel, shrinking, the figures.

#![forbid(unsafe_code)]

pub mod arm;
pub mod baton;
pub mod campaign;
pub mod faults;
pub mod hand;
pub mod invariants;
pub mod net;
pub mod orch;
pub mod setup;
pub mod shell;
pub mod world;

/// A bug the simulator can be asked to let happen, to show that an invariant catches it (one per
/// rule). Each is a mutation of one decision, named by what it breaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Bug {
    /// The agents' supervisors ignore every e-stop (`estop-latch`).
    IgnoreEstops,
    /// The agents' supervisors keep a deadman of an hour (`deadman`).
    LongDeadman,
    /// The orchestrator's stop-all releases both jaws instead of holding (`grip-kept`).
    ReleaseOnStop,
    /// The orchestrator dispatches the next node with each dispatch (`dispatch-order`).
    DispatchEarly,
    /// The record drops every tenth event but still counts it (`record`).
    DropEvents,
    /// The orchestrator ignores lost agents, replies that never come and deadlines (`ends`).
    IgnoreLosses,
    /// The agents' supervisors obey a run's command replayed later (`once`).
    ObeyReplays,
    /// The agents' supervisors resume a paused run by themselves about each second (`no-resume`).
    ResumeOnHeartbeat,
}

impl Bug {
    pub const ALL: [Bug; 8] = [
        Bug::IgnoreEstops,
        Bug::LongDeadman,
        Bug::ReleaseOnStop,
        Bug::DispatchEarly,
        Bug::DropEvents,
        Bug::IgnoreLosses,
        Bug::ObeyReplays,
        Bug::ResumeOnHeartbeat,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Bug::IgnoreEstops => "ignore-estops",
            Bug::LongDeadman => "long-deadman",
            Bug::ReleaseOnStop => "release-on-stop",
            Bug::DispatchEarly => "dispatch-early",
            Bug::DropEvents => "drop-events",
            Bug::IgnoreLosses => "ignore-losses",
            Bug::ObeyReplays => "obey-replays",
            Bug::ResumeOnHeartbeat => "resume-on-heartbeat",
        }
    }

    /// The rule it breaks.
    pub fn rule(self) -> &'static str {
        match self {
            Bug::IgnoreEstops => "estop-latch",
            Bug::LongDeadman => "deadman",
            Bug::ReleaseOnStop => "grip-kept",
            Bug::DispatchEarly => "dispatch-order",
            Bug::DropEvents => "record",
            Bug::IgnoreLosses => "ends",
            Bug::ObeyReplays => "once",
            Bug::ResumeOnHeartbeat => "no-resume",
        }
    }

    /// The agents' supervisors' share of it, if it is theirs.
    pub fn supervisor(self) -> Option<agent_runtime::supervisor::SupervisorBug> {
        use agent_runtime::supervisor::SupervisorBug as S;
        match self {
            Bug::ObeyReplays => Some(S::ObeyReplays),
            Bug::ResumeOnHeartbeat => Some(S::ResumeOnHeartbeat),
            _ => None,
        }
    }
}

impl std::str::FromStr for Bug {
    type Err = String;
    fn from_str(s: &str) -> Result<Bug, String> {
        Bug::ALL.into_iter().find(|b| b.name() == s).ok_or_else(|| {
            let all: Vec<&str> = Bug::ALL.iter().map(|b| b.name()).collect();
            format!("unknown bug `{s}` ({})", all.join(", "))
        })
    }
}

/// How the agents are supervised in a run: their deadman, and the bug they are asked to have.
#[derive(Debug, Clone, Copy)]
pub struct Supervision {
    pub deadman: std::time::Duration,
    pub bug: Option<Bug>,
}

impl Supervision {
    /// A `kind` agent `name`'s supervisor settings (`latched`: the e-stop its process kept).
    pub fn settings(
        self,
        kind: &'static str,
        name: &str,
        latched: Option<String>,
    ) -> agent_runtime::supervisor::Settings {
        let deadman = if self.bug == Some(Bug::LongDeadman) {
            std::time::Duration::from_secs(3600)
        } else {
            self.deadman
        };
        agent_runtime::supervisor::Settings {
            latched,
            bug: self.bug.and_then(Bug::supervisor),
            ..agent_runtime::supervisor::Settings::new(kind, name, deadman)
        }
    }
}

/// Seconds from a protocol's or a plan's figure as a duration: a negative, NaN or huge figure
/// (a file the loader let through) is never a panic, it is "never" (the run's deadline then
/// catches it).
pub fn secs(s: f64) -> std::time::Duration {
    std::time::Duration::try_from_secs_f64(s).unwrap_or(std::time::Duration::MAX)
}

/// The virtual UNIX time of virtual time `t` (run control carries UNIX milliseconds).
pub fn unix_s(t: std::time::Duration) -> f64 {
    1_800_000_000.0 + t.as_secs_f64()
}
