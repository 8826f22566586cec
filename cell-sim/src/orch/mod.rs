//! The orchestrator's process in the simulation. Its decisions are the real ones: the
//! [`Scheduler`] (dispatch, retries, deadlines, losses, pause, abort, e-stop, freeze, the agents'
//! check at the end), [`orchestrator::verdict`] (a node's end from its agent's events),
//! [`orchestrator::gate::judge`] (which events it believes), [`orchestrator::control::judge`]
//! (which run-control requests it obeys) and [`orchestrator::seqs::Seqs`] (what its record is
//! missing). Around them it does what `exec` does over zenoh, on the simulated network: commands
//! as queries with timeouts, the signed heartbeat, arm segments planned from the arms' reported
//! joints, gap filling from the agents' logs at the end.
//!
//! Here: its state, its tick, timers and inputs to the scheduler, the run's end. `dispatch`: a
//! node's commands sent out; `receive`: what reaches it.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::Arc;
use std::time::Duration;

use arm_adapters::{Embodiment, JointTrajectory};
use orchestrator::plan::{Action, Protocol};
use orchestrator::scheduler::{
    Completion, Input, NodeError, NodeSpec, NodeStatus, Outcome, Output, Scheduler,
};
use protocol::arm::{ArmCommand, ArmEvent, ArmEventLog, ArmState, FromArm, ToArm};
use protocol::{
    self, AgentEvent, AgentState, Command, Event, EventLog, FromAgent, Heartbeat, RunAction,
    RunControl, RunPhase, ToAgent,
};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use crate::net::{Payload, Proc};

mod dispatch;
mod receive;

/// How long the orchestrator waits for every agent to be ready.
const DISCOVERY: Duration = Duration::from_secs(30);

/// The orchestrator's fixed settings.
#[derive(Debug, Clone)]
pub struct OrchSpec {
    pub run: String,
    pub token: protocol::secret::Secret,
    pub secret: protocol::secret::Secret,
    pub heartbeat: Duration,
    /// How long a command's reply may take.
    pub reply_timeout: Duration,
    /// How long the end waits for the agents' logs.
    pub fill_patience: Duration,
}

/// One thing the orchestrator did or saw, for the trace.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Note {
    pub t_ms: u64,
    pub what: String,
}

enum Job {
    /// A hand command: waiting for its reply, then its events.
    Hand {
        id: String,
        qid: Option<u64>,
        deadline: Duration,
    },
    Wait {
        until: Duration,
    },
    /// Segment `k` of an arm node: the arms still moving (arm, command id, deadline).
    Arm {
        k: usize,
        moving: Vec<(usize, String, Duration)>,
    },
}

/// A query waiting for its reply.
enum Query {
    Ready(Proc),
    Node(usize, u32),
    Segment(usize, u32),
    /// Stop, pause, resume, the fan-outs: only recorded.
    FanOut,
    Log(Proc),
}

/// The orchestrator process.
pub struct Orch {
    pub spec: OrchSpec,
    proto: Arc<Protocol>,
    emb: Arc<Embodiment>,
    pub hands: Vec<String>,
    pub arms: Vec<String>,
    pub sched: Scheduler,
    rng: ChaCha8Rng,
    hb_seq: u64,
    next_hb: Duration,
    pub phase: RunPhase,
    jobs: BTreeMap<usize, (u32, Job)>,
    /// Every command id this run sent, and to whom.
    routes: HashMap<String, Proc>,
    queries: BTreeMap<u64, (Query, Duration)>,
    next_qid: u64,
    pub seqs: orchestrator::seqs::Seqs,
    fresh: orchestrator::control::Freshness,
    /// Agents the orchestrator saw go (liveliness).
    gone: BTreeSet<Proc>,
    /// Frozen (this process does nothing) until then.
    pub frozen_until: Option<Duration>,
    arm_latest: Vec<Option<ArmState>>,
    hand_latest: Vec<Option<AgentState>>,
    ready: BTreeSet<Proc>,
    started: bool,
    bench: cell_world::bench::Bench,
    pub outbox: Vec<(Proc, Payload)>,
    pub notes: Vec<Note>,
    /// Agent events checked in (the record), by agent.
    pub record: BTreeMap<Proc, BTreeSet<u64>>,
    /// Refused messages (events, run control) the record counts.
    pub refused: u64,
    /// When the run ended (the scheduler's outcome), and when the orchestrator left.
    pub ended_at: Option<Duration>,
    pub left_at: Option<Duration>,
    /// What the record could not get at the end (its summary's `record_complete` is false).
    pub record_gaps: Vec<String>,
    pub dispatched: Vec<(Duration, usize, u32)>,
    filling: BTreeSet<Proc>,
    pub bug: Option<crate::Bug>,
    baselines: BTreeMap<Proc, u64>,
    /// Agents whose logs the end still has to read.
    todo: BTreeSet<Proc>,
    next_fill: Duration,
    /// When the record was closed (the orchestrator process is done).
    pub done_at: Option<Duration>,
}

impl Orch {
    pub fn new(
        spec: OrchSpec,
        proto: Arc<Protocol>,
        emb: Arc<Embodiment>,
        bench: cell_world::bench::Bench,
        rng: ChaCha8Rng,
    ) -> Orch {
        let hands: Vec<String> = orchestrator::exec::hands_of(&proto).into_iter().collect();
        let arms: Vec<String> = orchestrator::exec::arms_of(&proto).into_iter().collect();
        let by_id: HashMap<&str, usize> = proto
            .nodes
            .iter()
            .enumerate()
            .map(|(i, n)| (n.id.as_str(), i))
            .collect();
        let specs = proto
            .nodes
            .iter()
            .map(|nd| NodeSpec {
                id: nd.id.clone(),
                after: nd
                    .after
                    .iter()
                    .filter_map(|d| by_id.get(d.as_str()).copied())
                    .collect(),
                retries: nd.retries,
                hands: orchestrator::exec::hands_of_node(nd),
                deadline: crate::secs(nd.deadline_s.max(nd.predicted_s + 2.0)),
            })
            .collect();
        Orch {
            hand_latest: vec![None; hands.len()],
            arm_latest: vec![None; arms.len()],
            hands,
            arms,
            sched: Scheduler::new(specs),
            rng,
            hb_seq: 0,
            next_hb: Duration::ZERO,
            phase: RunPhase::Running,
            jobs: BTreeMap::new(),
            routes: HashMap::new(),
            queries: BTreeMap::new(),
            next_qid: 1,
            seqs: Default::default(),
            fresh: Default::default(),
            gone: BTreeSet::new(),
            frozen_until: None,
            ready: BTreeSet::new(),
            started: false,
            bench,
            outbox: vec![],
            notes: vec![],
            record: BTreeMap::new(),
            refused: 0,
            ended_at: None,
            left_at: None,
            record_gaps: vec![],
            dispatched: vec![],
            filling: BTreeSet::new(),
            bug: None,
            baselines: BTreeMap::new(),
            todo: BTreeSet::new(),
            next_fill: Duration::ZERO,
            done_at: None,
            spec,
            proto,
            emb,
        }
    }

    pub fn agents(&self) -> Vec<Proc> {
        (0..self.hands.len())
            .map(Proc::Hand)
            .chain((0..self.arms.len()).map(Proc::Arm))
            .collect()
    }

    fn note(&mut self, now: Duration, what: String) {
        self.notes.push(Note {
            t_ms: now.as_millis() as u64,
            what,
        });
    }

    fn agent_id(&self, p: Proc) -> String {
        match p {
            Proc::Hand(h) => self.hands[h].clone(),
            Proc::Arm(a) => orchestrator::exec::arm_agent_id(&self.arms[a]),
            _ => "?".into(),
        }
    }

    fn proc_of_agent(&self, id: &str) -> Option<Proc> {
        if let Some(a) = id.strip_prefix("arm:") {
            return self.arms.iter().position(|x| x == a).map(Proc::Arm);
        }
        self.hands.iter().position(|x| x == id).map(Proc::Hand)
    }

    fn nonce(&mut self, what: &str) -> String {
        format!("{}/{what}/{:016x}", self.spec.run, self.rng.random::<u64>())
    }

    fn query(&mut self, now: Duration, to: Proc, q: Query, bytes: Vec<u8>) -> u64 {
        let qid = self.next_qid;
        self.next_qid += 1;
        self.queries.insert(qid, (q, now + self.spec.reply_timeout));
        self.outbox.push((to, Payload::Cmd { qid, bytes }));
        qid
    }

    fn hand_msg(&self, id: String, command: Command) -> Vec<u8> {
        protocol::encode(&ToAgent {
            run: Some(self.spec.run.clone()),
            token: Some(self.spec.token.expose().to_string()),
            run_secret: Some(self.spec.secret.expose().to_string()),
            force: matches!(command, Command::Release { .. }),
            ..ToAgent::new(id, command)
        })
    }

    fn arm_msg(&self, id: String, command: ArmCommand) -> Vec<u8> {
        protocol::encode(&ToArm {
            run: Some(self.spec.run.clone()),
            token: Some(self.spec.token.expose().to_string()),
            run_secret: Some(self.spec.secret.expose().to_string()),
            ..ToArm::new(id, command)
        })
    }

    /// When it next wants to act on its own (heartbeat, a deadline, a job's timer).
    pub fn wake(&self) -> Option<Duration> {
        let t = self.wake_unfrozen()?;
        Some(self.frozen_until.map_or(t, |f| t.max(f)))
    }

    fn wake_unfrozen(&self) -> Option<Duration> {
        if self.done_at.is_some() {
            return None;
        }
        if let (Some(_), Some(ended)) = (self.left_at, self.ended_at) {
            // Reading the agents' logs: the next read, or the end of its patience.
            let patience = ended + Duration::from_millis(500) + self.spec.fill_patience;
            let q = self
                .queries
                .values()
                .filter(|(q, _)| matches!(q, Query::Log(_)))
                .map(|(_, d)| *d)
                .min();
            let next = if self.filling.is_empty() {
                self.next_fill
            } else {
                q.unwrap_or(patience)
            };
            return Some(next.min(patience));
        }
        Some(self.next_hb)
    }

    fn frozen(&self, now: Duration) -> bool {
        self.frozen_until.is_some_and(|f| now < f)
    }

    /// Its own timers at `now`: the heartbeat, readiness polling, deadlines, job timers, the end.
    pub fn tick(&mut self, now: Duration) {
        if self.frozen(now) || self.done_at.is_some() {
            return;
        }
        if now >= self.next_hb && self.left_at.is_none() {
            self.hb_seq += 1;
            let hb = Heartbeat::signed(
                &self.spec.run,
                self.hb_seq,
                self.phase,
                self.spec.secret.expose(),
            );
            let bytes = protocol::encode(&hb);
            for p in self.agents() {
                self.outbox.push((p, Payload::Heartbeat(bytes.clone())));
            }
            self.next_hb = now + self.spec.heartbeat;
        }
        if let Some(f) = self.frozen_until.take() {
            // The heartbeat thread saw the gap: the agents have stopped.
            let why = format!(
                "this process was frozen for {} ms, longer than the deadman: the agents have stopped",
                (now.saturating_sub(f.saturating_sub(Duration::ZERO))).as_millis()
            );
            let _ = why;
            self.feed(
                now,
                Input::Frozen("this process was frozen longer than the deadman".into()),
            );
        }
        self.expire(now);
        if self.ended_at.is_some() {
            self.end(now);
            return;
        }
        if !self.started {
            if now >= DISCOVERY {
                self.feed(
                    now,
                    Input::Abort(format!("agents not ready after {} s", DISCOVERY.as_secs())),
                );
                return;
            }
            self.poll_ready(now);
            return;
        }
        self.timers(now);
    }

    /// Freezes the process for `len` (a stop-the-world pause of the orchestrator's computer).
    pub fn freeze(&mut self, now: Duration, len: Duration, deadman: Duration) {
        self.note(now, format!("frozen for {} ms", len.as_millis()));
        if len > deadman {
            self.frozen_until = Some(now + len);
        } else {
            // Shorter than the deadman: only the heartbeat is late.
            self.next_hb = self.next_hb.max(now + len);
        }
    }

    fn poll_ready(&mut self, now: Duration) {
        let waiting: Vec<Proc> = self
            .agents()
            .into_iter()
            .filter(|p| !self.ready.contains(p))
            .collect();
        if waiting.is_empty() {
            self.started = true;
            self.note(now, "every agent ready: start".into());
            self.feed(now, Input::Start);
            return;
        }
        if self
            .queries
            .values()
            .any(|(q, _)| matches!(q, Query::Ready(_)))
        {
            return;
        }
        // Each status query waits 2 s for its reply, as `wait_ready`'s.
        for p in waiting {
            let bytes = match p {
                Proc::Hand(_) => protocol::encode(&ToAgent {
                    token: Some(self.spec.token.expose().to_string()),
                    ..ToAgent::new("ready?", Command::Status)
                }),
                _ => protocol::encode(&ToArm {
                    token: Some(self.spec.token.expose().to_string()),
                    ..ToArm::new("ready?", ArmCommand::Status)
                }),
            };
            let qid = self.query(now, p, Query::Ready(p), bytes);
            if let Some(q) = self.queries.get_mut(&qid) {
                q.1 = now + Duration::from_secs(2);
            }
        }
    }

    /// Queries whose replies did not come in time.
    fn expire(&mut self, now: Duration) {
        if self.bug == Some(crate::Bug::IgnoreLosses) {
            return;
        }
        let late: Vec<u64> = self
            .queries
            .iter()
            .filter(|(_, (_, d))| *d <= now)
            .map(|(q, _)| *q)
            .collect();
        for qid in late {
            let Some((q, _)) = self.queries.remove(&qid) else {
                continue;
            };
            match q {
                Query::Node(n, a) => self.finished(now, n, a, Err("no reply within 5 s".into())),
                Query::Segment(n, a) => {
                    self.finished(now, n, a, Err("no reply from an arm".into()))
                }
                Query::Log(p) => {
                    self.filling.remove(&p);
                }
                Query::Ready(_) | Query::FanOut => {}
            }
        }
    }

    fn timers(&mut self, now: Duration) {
        if self.bug == Some(crate::Bug::IgnoreLosses) {
            return;
        }
        let mut ends = vec![];
        for (&n, (attempt, job)) in &self.jobs {
            match job {
                Job::Wait { until } if *until <= now && !self.sched.paused() => {
                    ends.push((n, *attempt, Ok(Completion::Verified)))
                }
                Job::Hand {
                    deadline,
                    qid: None,
                    ..
                } if *deadline <= now => {
                    ends.push((n, *attempt, Err(NodeError::from("the event stream ended"))))
                }
                Job::Arm { moving, .. } if moving.iter().any(|m| m.2 <= now) => ends.push((
                    n,
                    *attempt,
                    Err(NodeError::from("an arm did not end its motion in time")),
                )),
                _ => {}
            }
        }
        for (n, a, r) in ends {
            self.finished(now, n, a, r);
        }
        self.feed(now, Input::Tick);
    }

    fn finished(
        &mut self,
        now: Duration,
        node: usize,
        attempt: u32,
        result: Result<Completion, NodeError>,
    ) {
        if self.jobs.get(&node).is_some_and(|(a, _)| *a == attempt) {
            self.jobs.remove(&node);
        }
        self.feed(
            now,
            Input::Finished {
                node,
                attempt,
                result,
            },
        );
    }

    /// Feeds the scheduler and carries out what it says.
    pub fn feed(&mut self, now: Duration, input: Input) {
        let mut queue: std::collections::VecDeque<Output> = self.sched.handle(input, now).into();
        while let Some(o) = queue.pop_front() {
            match o {
                Output::Dispatch { node, attempt } => {
                    self.dispatched.push((now, node, attempt));
                    self.dispatch(now, node, attempt);
                    if self.bug == Some(crate::Bug::DispatchEarly) {
                        let next = node + 1;
                        if next < self.sched.len()
                            && self.sched.status(next) == NodeStatus::NotRun
                            && !self.jobs.contains_key(&next)
                        {
                            self.dispatched.push((now, next, 1));
                            self.dispatch(now, next, 1);
                        }
                    }
                }
                Output::Status {
                    node,
                    status,
                    reason,
                } => {
                    if status != NodeStatus::Running {
                        let id = self.proto.nodes[node].id.clone();
                        self.note(
                            now,
                            format!(
                                "{id} {status}{}",
                                reason.map(|r| format!(": {r}")).unwrap_or_default()
                            ),
                        );
                    }
                }
                Output::Retry { .. } => {}
                Output::CheckAgents => {
                    let missing = self.agents().into_iter().find(|p| self.gone.contains(p));
                    let input = match missing {
                        Some(p) => Input::AgentLost(self.agent_id(p)),
                        None => Input::AgentsPresent,
                    };
                    queue.extend(self.sched.handle(input, now));
                }
                Output::StopAll(why) => {
                    self.note(now, format!("stop all: {why}"));
                    self.jobs.clear();
                    let hand = if self.bug == Some(crate::Bug::ReleaseOnStop) {
                        Command::Release {
                            gripper: protocol::Jaws::Both,
                        }
                    } else {
                        Command::Stop
                    };
                    self.fan_out(now, hand, ArmCommand::Stop, "stop");
                }
                Output::PauseAll => {
                    self.phase = RunPhase::Paused;
                    self.fan_out(now, Command::Pause, ArmCommand::Pause, "pause");
                }
                Output::ResumeAll => {
                    self.phase = RunPhase::Running;
                    self.fan_out(now, Command::Resume, ArmCommand::Resume, "resume");
                }
                Output::Done(o) => {
                    self.note(now, format!("run ended: {o:?}"));
                    self.ended_at = Some(now);
                    self.phase = RunPhase::Ended;
                }
            }
        }
    }

    pub fn outcome(&self) -> Option<&Outcome> {
        self.sched.outcome()
    }

    pub fn proc_of(&self, agent: &str) -> Option<Proc> {
        self.proc_of_agent(agent)
    }

    /// The event baseline each agent had when the run started.
    pub fn baseline(&self, p: Proc) -> u64 {
        self.baselines.get(&p).copied().unwrap_or(0)
    }
}

/// An arm's event as the gate and the books see a hand's (its body names its arm).
fn as_agent_event(e: ArmEvent) -> AgentEvent {
    AgentEvent {
        version: e.version,
        hand: e.arm,
        t_s: e.t_s,
        seq: e.seq,
        id: e.id,
        event: e.event,
        clock_s: e.clock_s,
    }
}
