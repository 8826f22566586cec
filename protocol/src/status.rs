//! What a run's orchestrator publishes about the run on `…/orchestrator/<run>/status`: a whole
//! snapshot each time ([`RunStatus`]), on every node change and at least once a second, so a view
//! that joins late, or misses a sample, is whole again at the next one.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A node's state in a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum NodeStatus {
    NotRun,
    Running,
    Succeeded,
    /// Completed on hardware; nobody verified it. Dependents may go on; the run is not called a
    /// success.
    Unverified,
    Failed,
    /// Running when the run was aborted (or e-stopped).
    Aborted,
    /// Never started: the run ended first.
    Cancelled,
}

impl NodeStatus {
    /// Completed (verified or not): dependents may start.
    pub fn done(self) -> bool {
        matches!(self, NodeStatus::Succeeded | NodeStatus::Unverified)
    }
}

impl std::fmt::Display for NodeStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = serde_json::to_value(self).ok();
        write!(f, "{}", s.as_ref().and_then(|v| v.as_str()).unwrap_or("?"))
    }
}

/// Where a run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunStage {
    /// Finding the agents and waiting until they are ready.
    Starting,
    Running,
    Paused,
    Succeeded,
    /// Completed on hardware; no world judged its hand nodes.
    Unverified,
    Failed,
    Aborted,
}

impl RunStage {
    pub fn over(self) -> bool {
        matches!(
            self,
            RunStage::Succeeded | RunStage::Unverified | RunStage::Failed | RunStage::Aborted
        )
    }
}

/// One node of the protocol DAG and how it is going. Times are robot seconds since the run
/// started.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct NodeView {
    pub id: String,
    /// The nodes it waits for.
    pub after: Vec<String>,
    /// What it does, in words ("hand left: cap on centrifuge_tube_50ml").
    pub what: String,
    pub hands: Vec<String>,
    pub arms: Vec<String>,
    pub status: NodeStatus,
    pub attempt: u32,
    #[serde(default)]
    pub reason: Option<String>,
    #[serde(default)]
    pub start_s: Option<f64>,
    #[serde(default)]
    pub end_s: Option<f64>,
    pub predicted_start_s: f64,
    pub predicted_s: f64,
    /// On the predicted critical path.
    pub critical: bool,
}

/// A simulated arm's progress through its node's waypoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ArmView {
    pub name: String,
    /// The node moving it, if any.
    #[serde(default)]
    pub node: Option<String>,
    /// Waypoints reached of the node's waypoints (0..1; 1 when idle after a motion).
    pub fraction: f64,
}

/// Published by a run's orchestrator on [`super::run_status`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RunStatus {
    pub version: u32,
    pub run: String,
    pub protocol: String,
    pub embodiment: String,
    /// Robot seconds since the run started.
    pub t_s: f64,
    /// Robot seconds per wall second.
    pub time_scale: f64,
    pub stage: RunStage,
    /// Why the run failed or was aborted.
    #[serde(default)]
    pub reason: Option<String>,
    pub hands: Vec<String>,
    pub nodes: Vec<NodeView>,
    pub arms: Vec<ArmView>,
    /// Increases with every snapshot of this run.
    pub seq: u64,
}

impl RunStatus {
    /// Checks every name it carries (the run, hands, nodes, arms) against the name rule: a
    /// status that fails is not shown (a page uses them as element ids and text).
    pub fn check_names(&self) -> Result<(), tasks::name::NameError> {
        use tasks::name::check;
        check("run", &self.run)?;
        check("protocol", &self.protocol)?;
        check("embodiment", &self.embodiment)?;
        for h in &self.hands {
            check("hand", h)?;
        }
        for n in &self.nodes {
            check("node", &n.id)?;
            for x in n.after.iter().chain(&n.hands) {
                check("node or hand", x)?;
            }
            for a in &n.arms {
                check("arm", a)?;
            }
        }
        for a in &self.arms {
            check("arm", &a.name)?;
            if let Some(n) = &a.node {
                check("node", n)?;
            }
        }
        Ok(())
    }
}
