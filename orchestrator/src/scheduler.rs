//! The run's scheduler: a pure state machine (no I/O, no clock, no tasks), mini-redis style. The
//! executor feeds it [`Input`]s with the scheduler's clock and carries out the [`Output`]s:
//! dispatching nodes, stopping or pausing every agent, checking the agents at the end, ending
//! the run. It owns the one copy of each node's status ([`NodeRecord`]): the run's results, its
//! live status and its summary are read from it.
//!
//! Rules: a node is dispatched when all its dependencies succeeded, never twice at once, and
//! again only as a retry after it failed (up to its `retries`). Every dispatch has a deadline;
//! a node past it, a failed node without retries left, a lost agent, a panicked node task, an
//! abort, an e-stop (broadcast, or seen first by an agent of a node), a frozen orchestrator or a
//! record that cannot be written end the run: running nodes are marked, pending ones cancelled,
//! and every agent is told to stop (grasps kept). A run succeeds only if every agent of it is
//! still there at its end: the last node's completion waits for [`Input::AgentsPresent`]. While
//! paused nothing is dispatched and deadlines do not run; resume continues the DAG where it
//! stood.

use std::time::Duration;

use serde::Serialize;

/// What the scheduler needs to know of a node.
#[derive(Debug, Clone)]
pub struct NodeSpec {
    /// For messages.
    pub id: String,
    pub after: Vec<usize>,
    pub retries: u32,
    /// Agents the node commands (a lost agent fails it).
    pub hands: Vec<String>,
    /// Time a dispatch may take (the scheduler's clock).
    pub deadline: Duration,
}

/// How a node's work ended when it ended well.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Completion {
    /// Judged done (by the simulated world, or a simulated arm).
    Verified,
    /// Completed, but nothing could judge it (hardware without a world).
    Unverified,
}

/// Why a node's work did not complete.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NodeError {
    Failed(String),
    /// An agent of the node stopped for an e-stop (it may have seen it before this run did):
    /// the run is aborted, as for any e-stop.
    EStopped(String),
}

impl From<String> for NodeError {
    fn from(s: String) -> Self {
        NodeError::Failed(s)
    }
}

impl From<&str> for NodeError {
    fn from(s: &str) -> Self {
        NodeError::Failed(s.to_string())
    }
}

impl std::fmt::Display for NodeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NodeError::Failed(w) => f.write_str(w),
            NodeError::EStopped(w) => write!(f, "stopped: e-stop: {w}"),
        }
    }
}

pub use protocol::NodeStatus;

/// How a run ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(tag = "outcome", content = "reason", rename_all = "snake_case")]
pub enum Outcome {
    Succeeded,
    /// Every node completed, but some were not verified (hardware).
    Unverified,
    Failed(String),
    Aborted(String),
}

impl Outcome {
    /// The reason of a run that did not succeed.
    pub fn reason(&self) -> Option<&str> {
        match self {
            Outcome::Failed(w) | Outcome::Aborted(w) => Some(w),
            Outcome::Succeeded | Outcome::Unverified => None,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    Start,
    /// A node's task ended.
    Finished {
        node: usize,
        attempt: u32,
        result: Result<Completion, NodeError>,
    },
    /// A node's task panicked.
    Panicked {
        node: usize,
        attempt: u32,
        message: String,
    },
    AgentLost(String),
    /// The answer to [`Output::CheckAgents`]: every agent of the run is there.
    AgentsPresent,
    /// Time passed (deadlines are checked).
    Tick,
    Pause(String),
    Resume(String),
    Abort(String),
    EStop(String),
    /// This process was frozen longer than the deadman (the agents have stopped).
    Frozen(String),
    /// The run record cannot be written.
    RecordFailed(String),
}

#[derive(Debug, Clone, PartialEq)]
pub enum Output {
    Dispatch {
        node: usize,
        attempt: u32,
    },
    /// A node's status changed (its [`NodeRecord`] says the rest).
    Status {
        node: usize,
        status: NodeStatus,
        reason: Option<String>,
    },
    /// A failed node will be dispatched again.
    Retry {
        node: usize,
        reason: String,
    },
    /// Ask whether every agent of the run is still there (answer [`Input::AgentsPresent`] or
    /// [`Input::AgentLost`]): the run's last node completed.
    CheckAgents,
    /// Tell every remaining agent to stop (grasps kept); abandon running nodes.
    StopAll(String),
    PauseAll,
    ResumeAll,
    Done(Outcome),
}

/// What the run knows of one node: the one copy.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeRecord {
    pub status: NodeStatus,
    pub attempts: u32,
    /// The scheduler's time of its first dispatch.
    pub started: Option<Duration>,
    /// When it ended (not for a cancelled node).
    pub ended: Option<Duration>,
    /// Why it failed, was aborted or cancelled (or why it is unverified).
    pub reason: Option<String>,
}

#[derive(Debug, Clone)]
pub struct Scheduler {
    nodes: Vec<NodeSpec>,
    rec: Vec<NodeRecord>,
    deadline_at: Vec<Option<Duration>>,
    paused_at: Option<Duration>,
    lost: Vec<String>,
    /// The last node's completion, waiting for the agents' check.
    confirming: Option<(usize, Completion)>,
    outcome: Option<Outcome>,
}

impl Scheduler {
    pub fn new(nodes: Vec<NodeSpec>) -> Self {
        let n = nodes.len();
        let blank = NodeRecord {
            status: NodeStatus::NotRun,
            attempts: 0,
            started: None,
            ended: None,
            reason: None,
        };
        Scheduler {
            nodes,
            rec: vec![blank; n],
            deadline_at: vec![None; n],
            paused_at: None,
            lost: vec![],
            confirming: None,
            outcome: None,
        }
    }

    pub fn len(&self) -> usize {
        self.nodes.len()
    }
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }
    pub fn spec(&self, i: usize) -> &NodeSpec {
        &self.nodes[i]
    }
    pub fn status(&self, i: usize) -> NodeStatus {
        self.rec[i].status
    }
    pub fn attempts(&self, i: usize) -> u32 {
        self.rec[i].attempts
    }
    /// Node `i`'s record.
    pub fn record(&self, i: usize) -> &NodeRecord {
        &self.rec[i]
    }
    pub fn records(&self) -> &[NodeRecord] {
        &self.rec
    }
    pub fn outcome(&self) -> Option<&Outcome> {
        self.outcome.as_ref()
    }
    pub fn paused(&self) -> bool {
        self.paused_at.is_some()
    }
    /// Agents seen lost (not told to stop).
    pub fn lost(&self) -> &[String] {
        &self.lost
    }

    /// The earliest deadline of a running node (the executor wakes then with [`Input::Tick`]).
    pub fn next_deadline(&self) -> Option<Duration> {
        if self.paused_at.is_some() || self.outcome.is_some() {
            return None;
        }
        self.deadline_at.iter().flatten().min().copied()
    }

    fn set(&mut self, node: usize, status: NodeStatus, reason: Option<String>, now: Duration) {
        let r = &mut self.rec[node];
        r.status = status;
        match status {
            NodeStatus::Running => {
                r.started.get_or_insert(now);
                r.ended = None;
                r.reason = None;
            }
            NodeStatus::Cancelled => r.reason = reason.clone(),
            NodeStatus::NotRun => {}
            _ => {
                r.ended = Some(now);
                r.reason = reason.clone();
            }
        }
    }

    fn status_out(
        &mut self,
        node: usize,
        status: NodeStatus,
        reason: Option<String>,
        now: Duration,
        out: &mut Vec<Output>,
    ) {
        self.set(node, status, reason.clone(), now);
        out.push(Output::Status {
            node,
            status,
            reason,
        });
    }

    pub fn handle(&mut self, input: Input, now: Duration) -> Vec<Output> {
        let mut out = vec![];
        if self.outcome.is_some() {
            return out;
        }
        match input {
            Input::Start => self.dispatch(now, &mut out),
            Input::Finished {
                node,
                attempt,
                result,
            } => {
                if self.rec[node].status != NodeStatus::Running
                    || self.rec[node].attempts != attempt
                    || self.confirming.is_some_and(|(n, _)| n == node)
                {
                    return out; // a stale attempt
                }
                match result {
                    Ok(c) => {
                        let last =
                            (0..self.nodes.len()).all(|i| i == node || self.rec[i].status.done());
                        if last {
                            // A run succeeds only if every agent of it is still there.
                            self.confirming = Some((node, c));
                            out.push(Output::CheckAgents);
                        } else {
                            self.complete(node, c, now, &mut out);
                        }
                    }
                    Err(NodeError::EStopped(why)) => {
                        self.deadline_at[node] = None;
                        self.end(Outcome::Aborted(format!("e-stop: {why}")), now, &mut out)
                    }
                    Err(NodeError::Failed(why)) if attempt <= self.nodes[node].retries => {
                        self.deadline_at[node] = None;
                        self.set(node, NodeStatus::NotRun, None, now);
                        out.push(Output::Retry { node, reason: why });
                        self.dispatch(now, &mut out);
                    }
                    Err(NodeError::Failed(why)) => self.fail(node, why, now, &mut out),
                }
            }
            Input::AgentsPresent => {
                if let Some((node, c)) = self.confirming.take() {
                    self.complete(node, c, now, &mut out);
                }
            }
            Input::Panicked {
                node,
                attempt,
                message,
            } => {
                if self.rec[node].status == NodeStatus::Running
                    && self.rec[node].attempts == attempt
                {
                    self.fail(
                        node,
                        format!("node task panicked: {message}"),
                        now,
                        &mut out,
                    );
                }
            }
            Input::AgentLost(hand) => {
                let involved = self.nodes.iter().any(|n| n.hands.contains(&hand));
                if !involved {
                    if let Some((node, c)) = self.confirming.take() {
                        self.complete(node, c, now, &mut out);
                    }
                    return out;
                }
                self.lost.push(hand.clone());
                let why = format!("agent `{hand}` lost");
                let confirming = self.confirming.take().map(|(n, _)| n);
                for i in 0..self.nodes.len() {
                    if self.rec[i].status == NodeStatus::Running
                        && (self.nodes[i].hands.contains(&hand) || confirming == Some(i))
                    {
                        self.deadline_at[i] = None;
                        self.status_out(i, NodeStatus::Failed, Some(why.clone()), now, &mut out);
                    }
                }
                self.end(Outcome::Failed(why), now, &mut out);
            }
            Input::Tick => {
                if self.paused_at.is_some() {
                    return out;
                }
                let late =
                    (0..self.nodes.len()).find(|&i| self.deadline_at[i].is_some_and(|d| d <= now));
                if let Some(i) = late {
                    let why = format!(
                        "past its deadline of {:.1} s (wall)",
                        self.nodes[i].deadline.as_secs_f64()
                    );
                    self.deadline_at[i] = None;
                    self.status_out(i, NodeStatus::Failed, Some(why.clone()), now, &mut out);
                    let id = self.nodes[i].id.clone();
                    self.end(
                        Outcome::Aborted(format!("node `{id}` {why}")),
                        now,
                        &mut out,
                    );
                }
            }
            Input::Pause(_) => {
                if self.paused_at.is_none() {
                    self.paused_at = Some(now);
                    out.push(Output::PauseAll);
                }
            }
            Input::Resume(_) => {
                if let Some(p) = self.paused_at.take() {
                    let d = now.saturating_sub(p);
                    for dl in self.deadline_at.iter_mut().flatten() {
                        *dl = dl.saturating_add(d);
                    }
                    out.push(Output::ResumeAll);
                    self.dispatch(now, &mut out);
                }
            }
            Input::Abort(why) | Input::Frozen(why) => {
                self.end(Outcome::Aborted(why), now, &mut out)
            }
            Input::EStop(why) => {
                self.end(Outcome::Aborted(format!("e-stop: {why}")), now, &mut out)
            }
            Input::RecordFailed(why) => self.end(
                Outcome::Aborted(format!(
                    "the run record cannot be written, and a run never goes on unrecorded: {why}"
                )),
                now,
                &mut out,
            ),
        }
        out
    }

    fn complete(&mut self, node: usize, c: Completion, now: Duration, out: &mut Vec<Output>) {
        self.deadline_at[node] = None;
        let status = match c {
            Completion::Verified => NodeStatus::Succeeded,
            Completion::Unverified => NodeStatus::Unverified,
        };
        let reason = (c == Completion::Unverified)
            .then(|| "completed, not verified (no world to judge it)".to_string());
        self.status_out(node, status, reason, now, out);
        if self.rec.iter().all(|r| r.status.done()) {
            let o = if self.rec.iter().any(|r| r.status == NodeStatus::Unverified) {
                Outcome::Unverified
            } else {
                Outcome::Succeeded
            };
            self.outcome = Some(o.clone());
            out.push(Output::Done(o));
        } else {
            self.dispatch(now, out);
        }
    }

    fn dispatch(&mut self, now: Duration, out: &mut Vec<Output>) {
        if self.paused_at.is_some() {
            return;
        }
        for i in 0..self.nodes.len() {
            let ready = self.rec[i].status == NodeStatus::NotRun
                && self.nodes[i]
                    .after
                    .iter()
                    .all(|&d| self.rec[d].status.done());
            if ready {
                self.rec[i].attempts += 1;
                self.deadline_at[i] = Some(now.saturating_add(self.nodes[i].deadline));
                self.status_out(i, NodeStatus::Running, None, now, out);
                out.push(Output::Dispatch {
                    node: i,
                    attempt: self.rec[i].attempts,
                });
            }
        }
    }

    fn fail(&mut self, node: usize, why: String, now: Duration, out: &mut Vec<Output>) {
        self.deadline_at[node] = None;
        self.status_out(node, NodeStatus::Failed, Some(why.clone()), now, out);
        let id = self.nodes[node].id.clone();
        self.end(
            Outcome::Failed(format!("node `{id}` failed: {why}")),
            now,
            out,
        );
    }

    fn end(&mut self, outcome: Outcome, now: Duration, out: &mut Vec<Output>) {
        let why = outcome.reason().unwrap_or_default().to_string();
        self.confirming = None;
        for i in 0..self.nodes.len() {
            let (status, reason) = match self.rec[i].status {
                NodeStatus::Running => (NodeStatus::Aborted, format!("aborted: {why}")),
                NodeStatus::NotRun => (NodeStatus::Cancelled, format!("not started: {why}")),
                _ => continue,
            };
            self.deadline_at[i] = None;
            self.status_out(i, status, Some(reason), now, out);
        }
        out.push(Output::StopAll(why));
        self.outcome = Some(outcome.clone());
        out.push(Output::Done(outcome));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const S: Duration = Duration::from_secs(1);

    /// a -> c, b -> c (c after both); a and b on hands left and right.
    fn sched(retries: u32) -> Scheduler {
        let n = |after: Vec<usize>, hand: &str| NodeSpec {
            id: format!("after{after:?}"),
            after,
            retries,
            hands: vec![hand.into()],
            deadline: 10 * S,
        };
        Scheduler::new(vec![
            n(vec![], "left"),
            n(vec![], "right"),
            n(vec![0, 1], "left"),
        ])
    }

    fn dispatched(o: &[Output]) -> Vec<usize> {
        o.iter()
            .filter_map(|o| match o {
                Output::Dispatch { node, .. } => Some(*node),
                _ => None,
            })
            .collect()
    }

    fn done(o: &[Output]) -> Option<&Outcome> {
        o.iter().find_map(|o| match o {
            Output::Done(d) => Some(d),
            _ => None,
        })
    }

    fn fin(node: usize, attempt: u32, ok: bool) -> Input {
        Input::Finished {
            node,
            attempt,
            result: if ok {
                Ok(Completion::Verified)
            } else {
                Err("no".into())
            },
        }
    }

    #[test]
    fn ready_nodes_run_concurrently_and_the_run_succeeds() {
        let mut s = sched(0);
        assert_eq!(dispatched(&s.handle(Input::Start, Duration::ZERO)), [0, 1]);
        assert!(dispatched(&s.handle(fin(0, 1, true), S)).is_empty());
        assert_eq!(dispatched(&s.handle(fin(1, 1, true), S)), [2]);
        // The last node's completion waits for the agents' check.
        assert_eq!(s.handle(fin(2, 1, true), 2 * S), [Output::CheckAgents]);
        assert_eq!(s.status(2), NodeStatus::Running);
        assert!(s.handle(fin(2, 1, true), 2 * S).is_empty(), "reported once");
        assert_eq!(
            done(&s.handle(Input::AgentsPresent, 3 * S)),
            Some(&Outcome::Succeeded)
        );
        let r = s.record(2);
        assert_eq!((r.started, r.ended, r.attempts), (Some(S), Some(3 * S), 1));
    }

    #[test]
    fn an_agent_missing_at_the_end_fails_the_run() {
        let mut s = sched(0);
        s.handle(Input::Start, Duration::ZERO);
        s.handle(fin(0, 1, true), S);
        s.handle(fin(1, 1, true), S);
        assert_eq!(s.handle(fin(2, 1, true), S), [Output::CheckAgents]);
        let o = s.handle(Input::AgentLost("right".into()), S);
        assert!(matches!(done(&o), Some(Outcome::Failed(w)) if w.contains("right")));
        assert_eq!(s.status(2), NodeStatus::Failed);
    }

    #[test]
    fn an_agent_that_saw_the_estop_first_aborts_the_run_without_a_retry() {
        let mut s = sched(3);
        s.handle(Input::Start, Duration::ZERO);
        let o = s.handle(
            Input::Finished {
                node: 0,
                attempt: 1,
                result: Err(NodeError::EStopped("button".into())),
            },
            S,
        );
        assert!(!o.iter().any(|o| matches!(o, Output::Retry { .. })));
        assert_eq!(done(&o), Some(&Outcome::Aborted("e-stop: button".into())));
        assert_eq!(s.status(0), NodeStatus::Aborted);
    }

    #[test]
    fn a_freeze_and_a_record_that_fails_abort_the_run() {
        for input in [
            Input::Frozen("frozen 900 ms".into()),
            Input::RecordFailed("disk full".into()),
        ] {
            let mut s = sched(0);
            s.handle(Input::Start, Duration::ZERO);
            let o = s.handle(input, S);
            assert!(matches!(done(&o), Some(Outcome::Aborted(_))));
            assert!(o.iter().any(|o| matches!(o, Output::StopAll(_))));
            assert_eq!(
                s.record(2)
                    .reason
                    .as_deref()
                    .map(|r| r.starts_with("not started")),
                Some(true)
            );
        }
    }

    #[test]
    fn unverified_completions_let_dependents_run_but_the_run_is_not_a_success() {
        let mut s = sched(0);
        s.handle(Input::Start, Duration::ZERO);
        let unverified = |node| Input::Finished {
            node,
            attempt: 1,
            result: Ok(Completion::Unverified),
        };
        s.handle(unverified(0), S);
        assert_eq!(dispatched(&s.handle(fin(1, 1, true), S)), [2]);
        s.handle(fin(2, 1, true), S);
        let o = s.handle(Input::AgentsPresent, S);
        assert_eq!(done(&o), Some(&Outcome::Unverified));
        assert_eq!(s.status(0), NodeStatus::Unverified);
    }

    #[test]
    fn a_failure_is_retried_then_ends_the_run() {
        let mut s = sched(1);
        s.handle(Input::Start, Duration::ZERO);
        let o = s.handle(fin(0, 1, false), S);
        assert!(o.iter().any(|o| matches!(o, Output::Retry { node: 0, .. })));
        assert_eq!(dispatched(&o), [0]);
        assert_eq!(s.attempts(0), 2);
        // A stale report of the first attempt changes nothing.
        assert!(s.handle(fin(0, 1, true), S).is_empty());
        let o = s.handle(fin(0, 2, false), S);
        assert!(matches!(done(&o), Some(Outcome::Failed(_))));
        assert!(o.iter().any(|o| matches!(o, Output::StopAll(_))));
        assert_eq!(s.status(1), NodeStatus::Aborted);
        assert_eq!(s.status(2), NodeStatus::Cancelled);
    }

    #[test]
    fn a_lost_agent_fails_its_nodes_and_stops_the_others() {
        let mut s = sched(3);
        s.handle(Input::Start, Duration::ZERO);
        let o = s.handle(Input::AgentLost("left".into()), S);
        assert_eq!(s.status(0), NodeStatus::Failed);
        assert_eq!(s.status(1), NodeStatus::Aborted);
        assert!(o.iter().any(|o| matches!(o, Output::StopAll(_))));
        assert_eq!(s.lost(), ["left".to_string()]);
        assert!(s.handle(Input::AgentLost("nobody".into()), S).is_empty());
    }

    #[test]
    fn a_node_past_its_deadline_aborts_the_run() {
        let mut s = sched(0);
        s.handle(Input::Start, Duration::ZERO);
        assert_eq!(s.next_deadline(), Some(10 * S));
        assert!(s.handle(Input::Tick, 9 * S).is_empty());
        let o = s.handle(Input::Tick, 10 * S);
        assert!(matches!(done(&o), Some(Outcome::Aborted(w)) if w.contains("deadline")));
        assert_eq!(s.status(0), NodeStatus::Failed);
    }

    #[test]
    fn pause_holds_dispatch_and_deadlines_and_resume_continues() {
        let mut s = sched(0);
        s.handle(Input::Start, Duration::ZERO);
        assert_eq!(s.handle(Input::Pause("op".into()), S), [Output::PauseAll]);
        assert!(dispatched(&s.handle(fin(0, 1, true), 2 * S)).is_empty());
        assert!(dispatched(&s.handle(fin(1, 1, true), 2 * S)).is_empty());
        assert!(
            s.handle(Input::Tick, 60 * S).is_empty(),
            "no deadline while paused"
        );
        let o = s.handle(Input::Resume("op".into()), 61 * S);
        assert_eq!(o[0], Output::ResumeAll);
        assert_eq!(dispatched(&o), [2]);
        assert_eq!(s.next_deadline(), Some(71 * S));
    }

    #[test]
    fn abort_and_estop_end_the_run_aborted() {
        let mut s = sched(0);
        s.handle(Input::Start, Duration::ZERO);
        let o = s.handle(Input::Abort("operator".into()), S);
        assert_eq!(done(&o), Some(&Outcome::Aborted("operator".into())));
        assert!(
            s.handle(fin(0, 1, true), S).is_empty(),
            "nothing after the end"
        );
        let mut s = sched(0);
        s.handle(Input::Start, Duration::ZERO);
        let o = s.handle(Input::EStop("button".into()), S);
        assert!(matches!(done(&o), Some(Outcome::Aborted(w)) if w.starts_with("e-stop")));
    }

    #[test]
    fn a_panicked_node_task_fails_the_run_instead_of_staying_running() {
        let mut s = sched(5);
        s.handle(Input::Start, Duration::ZERO);
        let o = s.handle(
            Input::Panicked {
                node: 1,
                attempt: 1,
                message: "boom".into(),
            },
            S,
        );
        assert_eq!(s.status(1), NodeStatus::Failed);
        assert!(matches!(done(&o), Some(Outcome::Failed(w)) if w.contains("panicked")));
    }

    proptest! {
        /// A node is never dispatched while it runs, and only after its dependencies succeeded;
        /// once the run ends nothing is dispatched.
        #[test]
        fn never_dispatched_twice(seq in proptest::collection::vec((0u8..7, 0usize..3, any::<bool>()), 1..60)) {
            let mut s = sched(2);
            let mut now = Duration::ZERO;
            let mut running = [false; 3];
            let out = s.handle(Input::Start, now);
            for n in dispatched(&out) { running[n] = true; }
            for (k, node, ok) in seq {
                now += S;
                let ended = s.outcome().is_some();
                let input = match k {
                    0..=2 => fin(node, s.attempts(node), ok),
                    3 => Input::Tick,
                    4 => Input::Pause("p".into()),
                    5 if ok => Input::AgentsPresent,
                    5 => Input::Resume("p".into()),
                    _ => Input::AgentLost(if ok { "left".into() } else { "x".into() }),
                };
                if let Input::Finished { node, .. } = &input {
                    if s.status(*node) == NodeStatus::Running { running[*node] = false; }
                }
                let out = s.handle(input, now);
                for n in dispatched(&out) {
                    prop_assert!(!ended);
                    prop_assert!(!running[n], "node {} dispatched twice", n);
                    running[n] = true;
                    if n == 2 {
                        prop_assert_eq!(s.status(0), NodeStatus::Succeeded);
                        prop_assert_eq!(s.status(1), NodeStatus::Succeeded);
                    }
                }
            }
        }
    }
}
