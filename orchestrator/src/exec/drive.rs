//! The run's loop: it turns what happened (a node task's end or panic, a request from outside, a
//! deadline, a freeze its heartbeat thread saw, a record that cannot be written) into one
//! scheduler [`Input`], and carries out each [`Output`] as messages, record lines and node tasks.
//! It decides nothing itself.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use protocol::arm::ArmCommand;
use protocol::{Command, RunPhase, RunStage};
use tokio::task::JoinSet;

use super::node::Exec;
use super::pace::CellClock;
use super::watch::outside_input;
use super::{arm_agent_id, progress, results, Run, DEADLINE_WALL_MARGIN};
use crate::scheduler::{Completion, Input, NodeError, NodeSpec, NodeStatus, Output, Scheduler};

type NodeEnd = (usize, u32, Result<Completion, NodeError>);

/// What the loop leaves for the run's end.
pub(super) struct Driven {
    pub(super) sched: Scheduler,
    /// Wall time from the failure being seen to every agent told to stop.
    pub(super) abort_ms: Option<f64>,
}

pub(super) struct Driver<'r, 'a> {
    run: &'r mut Run<'a>,
    exec: Arc<Exec>,
    sched: Scheduler,
    clock: CellClock,
    running: JoinSet<NodeEnd>,
    tasks: HashMap<tokio::task::Id, (usize, u32)>,
    paused_tx: tokio::sync::watch::Sender<bool>,
    abort_ms: Option<f64>,
    record_abort: bool,
}

impl<'r, 'a> Driver<'r, 'a> {
    pub(super) fn new(
        run: &'r mut Run<'a>,
        exec: Arc<Exec>,
        paused_tx: tokio::sync::watch::Sender<bool>,
    ) -> Self {
        let sched = Scheduler::new(specs(run, &exec));
        Driver {
            run,
            exec,
            sched,
            clock: CellClock::new(),
            running: JoinSet::new(),
            tasks: HashMap::new(),
            paused_tx,
            abort_ms: None,
            record_abort: false,
        }
    }

    fn feed(&mut self, input: Input) -> Vec<Output> {
        let now = self
            .clock
            .tick(&self.run.watch.paces, self.run.opts.time_scale);
        self.sched.handle(input, now)
    }

    pub(super) async fn run(mut self) -> Driven {
        let first = match self.run.fail.clone() {
            Some(why) => Input::Abort(why),
            None => Input::Start,
        };
        let mut outputs = self.feed(first);
        loop {
            // The heartbeat thread watches that this loop keeps turning (see LOOP_STALL).
            if let Some(h) = &self.run.hb {
                h.turned();
            }
            // A run never goes on unrecorded.
            if let Some(why) = self.run.record.failed().filter(|_| !self.record_abort) {
                self.record_abort = true;
                self.exec.say(format!("RECORD FAILED: {why}"));
                outputs.extend(self.feed(Input::RecordFailed(why)));
            }
            let mut queue: std::collections::VecDeque<Output> = outputs.drain(..).collect();
            while let Some(o) = queue.pop_front() {
                queue.extend(self.apply(o).await);
            }
            if self.sched.outcome().is_some() {
                break;
            }
            let Some(input) = self.next_input().await else {
                continue;
            };
            // Before handling what woke the loop: was this process frozen (its heartbeat
            // thread saw a gap longer than the deadman, or has not beaten since)? Then the
            // agents have stopped. A loop that was merely slow is not a freeze.
            let frozen = self.run.hb.as_ref().and_then(|h| h.frozen());
            outputs = self.feed(frozen.map_or(input, Input::Frozen));
        }
        Driven {
            sched: self.sched,
            abort_ms: self.abort_ms,
        }
    }

    /// The next thing that happened; `None`: nothing for the scheduler (a cancelled task).
    async fn next_input(&mut self) -> Option<Input> {
        // Wake at least every 50 ms.
        let now = self
            .clock
            .tick(&self.run.watch.paces, self.run.opts.time_scale);
        let sleep_for = self
            .sched
            .next_deadline()
            .map(|d| d.saturating_sub(now))
            .unwrap_or(Duration::from_secs(3600))
            .min(Duration::from_millis(50));
        tokio::select! {
            done = self.running.join_next_with_id(), if !self.running.is_empty() => match done {
                Some(Ok((_, (node, attempt, result)))) => Some(Input::Finished { node, attempt, result }),
                Some(Err(e)) => {
                    let &(node, attempt) = self.tasks.get(&e.id())?;
                    if e.is_cancelled() {
                        return None;
                    }
                    let message = e
                        .try_into_panic()
                        .ok()
                        .and_then(|p| {
                            p.downcast_ref::<&str>()
                                .map(|s| s.to_string())
                                .or_else(|| p.downcast_ref::<String>().cloned())
                        })
                        .unwrap_or_else(|| "a panic".into());
                    Some(Input::Panicked { node, attempt, message })
                }
                None => Some(Input::Tick),
            },
            Some(o) = self.run.watch.rx.recv() => Some(outside_input(o, &self.exec)),
            _ = tokio::time::sleep(sleep_for) => Some(Input::Tick),
        }
    }

    /// Carries out one output; returns the scheduler's answer to what it learnt doing so.
    async fn apply(&mut self, o: Output) -> Vec<Output> {
        match o {
            Output::Dispatch { node, attempt } => self.dispatch(node, attempt),
            Output::Status { node, status, .. } => self.status(node, status),
            Output::Retry { node, reason } => {
                let id = &self.run.proto.nodes[node].id;
                self.exec.say(format!("retry  {id:<16} {reason}"));
                self.run.record.log(
                    "node_retry",
                    &serde_json::json!({"node": id, "reason": reason}),
                );
            }
            Output::CheckAgents => {
                let input =
                    match super::discover::missing_agent(self.run.session, &self.run.hands).await {
                        Some(h) => {
                            self.exec.say(format!(
                                "LOST   agent `{h}` (not there at the end of the run)"
                            ));
                            Input::AgentLost(h)
                        }
                        None => Input::AgentsPresent,
                    };
                return self.feed(input);
            }
            Output::StopAll(why) => self.stop_all(&why).await,
            Output::PauseAll => self.pause(true).await,
            Output::ResumeAll => self.pause(false).await,
            Output::Done(_) => {}
        }
        vec![]
    }

    fn dispatch(&mut self, node: usize, attempt: u32) {
        let nd = &self.run.proto.nodes[node];
        self.run.record.log(
            "node_started",
            &serde_json::json!({"node": nd.id, "attempt": attempt}),
        );
        self.exec
            .say(format!("start  {:<16} {}", nd.id, nd.action.describe()));
        let e = self.exec.clone();
        let h = self
            .running
            .spawn(async move { (node, attempt, e.run_node(node, attempt).await) });
        self.tasks.insert(h.id(), (node, attempt));
    }

    /// A node's status changed: the live board and the record follow the scheduler's record.
    fn status(&mut self, node: usize, status: NodeStatus) {
        let (run, exec) = (&*self.run, &self.exec);
        let scale = run.opts.time_scale;
        let r = self.sched.record(node).clone();
        let robot = |d: Option<Duration>| d.map(|d| d.as_secs_f64() * scale);
        run.board.node(exec.robot_now(), node, |n| {
            n.status = r.status;
            n.attempt = r.attempts;
            n.start_s = robot(r.started);
            n.end_s = robot(r.ended);
            n.reason = r.reason.clone();
        });
        let nd = &run.proto.nodes[node];
        let progress_now = || {
            progress(
                &run.proto,
                &run.emb.name,
                &results(&self.sched, &run.proto, scale),
                run.opts,
            )
        };
        run.record.log("status", &run.board.snapshot());
        if status == NodeStatus::Running {
            run.record.progress(&progress_now());
            return;
        }
        // In the record (synced) before the operator is told.
        run.record.log(
            &format!("node_{}", status.to_string().replace('-', "_")),
            &serde_json::json!({"node": nd.id, "reason": r.reason}),
        );
        run.record.progress(&progress_now());
        let id = &nd.id;
        match status {
            NodeStatus::Succeeded => {
                let d = robot(r.ended).unwrap_or(0.0) - robot(r.started).unwrap_or(0.0);
                exec.say(format!(
                    "done   {id:<16} {d:.1} s (predicted {:.1} s)",
                    nd.predicted_s
                ));
            }
            NodeStatus::Unverified => exec.say(format!(
                "done?  {id:<16} completed, NOT VERIFIED (no world to judge it)"
            )),
            NodeStatus::Failed => exec.say(format!(
                "FAILED {id:<16} {}",
                r.reason.clone().unwrap_or_default()
            )),
            _ => {}
        }
    }

    /// Every remaining agent told to stop (grasps kept); running nodes abandoned.
    async fn stop_all(&mut self, why: &str) {
        let t_abort = Instant::now();
        self.running.abort_all();
        let lost = self.sched.lost();
        let hands: Vec<String> = self
            .run
            .hands
            .iter()
            .filter(|h| !lost.contains(h))
            .cloned()
            .collect();
        let arms: Vec<String> = self
            .run
            .arms_used
            .iter()
            .filter(|a| !lost.contains(&arm_agent_id(a)))
            .cloned()
            .collect();
        tokio::join!(
            self.exec.to_all(&hands, "stop", Command::Stop),
            self.exec.to_arms(&arms, "arm_stop", ArmCommand::Stop),
        );
        self.abort_ms = Some(t_abort.elapsed().as_secs_f64() * 1000.0);
        self.exec.say(format!(
            "run stopped: {why}; every remaining hand told to hold"
        ));
    }

    async fn pause(&mut self, paused: bool) {
        let _ = self.paused_tx.send(paused);
        let (stage, phase) = if paused {
            (RunStage::Paused, RunPhase::Paused)
        } else {
            (RunStage::Running, RunPhase::Running)
        };
        self.run
            .board
            .update(self.exec.robot_now(), |s| s.stage = stage);
        if let Some(h) = &self.run.hb {
            h.set_phase(phase);
        }
        let hands: Vec<String> = self.run.hands.iter().cloned().collect();
        let arms: Vec<String> = self.run.arms_used.iter().cloned().collect();
        let (cmd, arm_cmd, what) = if paused {
            (Command::Pause, ArmCommand::Pause, "pause")
        } else {
            (Command::Resume, ArmCommand::Resume, "resume")
        };
        let arm_what = format!("arm_{what}");
        tokio::join!(
            self.exec.to_all(&hands, what, cmd),
            self.exec.to_arms(&arms, &arm_what, arm_cmd),
        );
        self.exec.say(if paused {
            "PAUSED: hands hold after their current step, arms at their next waypoint".into()
        } else {
            "resumed".into()
        });
    }
}

/// The scheduler's view of each node.
fn specs(run: &Run, exec: &Exec) -> Vec<NodeSpec> {
    let by_id: HashMap<&str, usize> = run
        .proto
        .nodes
        .iter()
        .enumerate()
        .map(|(i, x)| (x.id.as_str(), i))
        .collect();
    run.proto
        .nodes
        .iter()
        .map(|nd| NodeSpec {
            id: nd.id.clone(),
            after: nd.after.iter().map(|d| by_id[d.as_str()]).collect(),
            retries: nd.retries,
            hands: super::hands_of_node(nd),
            // A default deadline leaves at least DEADLINE_WALL_MARGIN of wall time past the
            // predicted duration: at 10x a robot margin is a fraction of a second, which a
            // busy computer's scheduling alone can use up. A node's own deadline is exact.
            deadline: if nd.deadline_explicit {
                exec.wall(nd.deadline_s)
            } else {
                exec.wall(nd.deadline_s)
                    .max(exec.wall(nd.predicted_s) + DEADLINE_WALL_MARGIN)
            },
        })
        .collect()
}
