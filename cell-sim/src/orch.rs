//! The orchestrator's process in the simulation. Its decisions are the real ones: the
//! [`Scheduler`] (dispatch, retries, deadlines, losses, pause, abort, e-stop, freeze, the agents'
//! check at the end), [`orchestrator::verdict`] (a node's end from its agent's events),
//! [`orchestrator::gate::judge`] (which events it believes), [`orchestrator::control::judge`]
//! (which run-control requests it obeys) and [`orchestrator::seqs::Seqs`] (what its record is
//! missing). Around them it does what `exec` does over zenoh, on the simulated network: commands
//! as queries with timeouts, the signed heartbeat, arm segments planned from the arms' reported
//! joints, gap filling from the agents' logs at the end.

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

    fn fan_out(&mut self, now: Duration, hand: Command, arm: ArmCommand, what: &str) {
        let lost: Vec<String> = self.sched.lost().to_vec();
        for p in self.agents() {
            if lost.contains(&self.agent_id(p)) {
                continue;
            }
            let id = self.nonce(what);
            self.routes.insert(id.clone(), p);
            let bytes = match p {
                Proc::Hand(_) => self.hand_msg(id, hand.clone()),
                _ => self.arm_msg(id, arm.clone()),
            };
            self.query(now, p, Query::FanOut, bytes);
        }
    }

    fn dispatch(&mut self, now: Duration, node: usize, attempt: u32) {
        let nd = self.proto.nodes[node].clone();
        let hand_cmd = |hand: &str, cmd: Command, me: &mut Orch| {
            let Some(h) = me.hands.iter().position(|x| x == hand) else {
                me.finished(now, node, attempt, Err(format!("no hand `{hand}`").into()));
                return;
            };
            let id = me.nonce(&format!("{}/{attempt}", nd.id));
            me.routes.insert(id.clone(), Proc::Hand(h));
            let bytes = me.hand_msg(id.clone(), cmd);
            let qid = me.query(now, Proc::Hand(h), Query::Node(node, attempt), bytes);
            me.jobs.insert(
                node,
                (
                    attempt,
                    Job::Hand {
                        id,
                        qid: Some(qid),
                        deadline: Duration::MAX,
                    },
                ),
            );
        };
        match &nd.action {
            Action::Hand { hand, request } => {
                hand_cmd(hand, Command::RunProcedure(request.clone()), self)
            }
            Action::Release { hand } => hand_cmd(
                hand,
                Command::Release {
                    gripper: protocol::Jaws::Both,
                },
                self,
            ),
            Action::Wait { seconds } => {
                self.jobs.insert(
                    node,
                    (
                        attempt,
                        Job::Wait {
                            until: now.saturating_add(crate::secs(*seconds)),
                        },
                    ),
                );
            }
            Action::Arm { .. } | Action::Pair { .. } | Action::Dip { .. } => {
                self.jobs.insert(
                    node,
                    (
                        attempt,
                        Job::Arm {
                            k: 0,
                            moving: vec![],
                        },
                    ),
                );
                self.segment(now, node, attempt, 0);
            }
        }
    }

    /// Segment `k` of arm node `node`: every arm of it to its `k`-th target, planned from
    /// where its agent last said it stands.
    fn segment(&mut self, now: Duration, node: usize, attempt: u32, k: usize) {
        let nd = self.proto.nodes[node].clone();
        let segments = nd
            .arm_targets
            .iter()
            .map(|(_, t)| t.len())
            .max()
            .unwrap_or(0);
        if k >= segments {
            self.finished(now, node, attempt, Ok(Completion::Verified));
            return;
        }
        if self.sched.paused() {
            // A pause takes effect at the next waypoint: the segment starts on resume.
            if let Some((_, Job::Arm { k: kk, .. })) = self.jobs.get_mut(&node) {
                *kk = k;
            }
            return;
        }
        let mut moving = vec![];
        for (arm, targets) in &nd.arm_targets {
            let Some(q) = targets.get(k) else { continue };
            let (Some(a), Some(ai)) = (self.emb.arm(arm), self.arms.iter().position(|x| x == arm))
            else {
                self.finished(now, node, attempt, Err(format!("no arm `{arm}`").into()));
                return;
            };
            let Some(from) = self.arm_latest[ai].as_ref().map(|s| s.q.clone()) else {
                self.finished(
                    now,
                    node,
                    attempt,
                    Err(format!("arm `{arm}`: no state from its agent").into()),
                );
                return;
            };
            let plan = JointTrajectory::plan(&a.chain, &from, q, a.speed_scale);
            let timeout = crate::secs(plan.duration_s * 2.0 + 5.0);
            let id = self.nonce(&format!("{}/{attempt}/{k}", nd.id));
            self.routes.insert(id.clone(), Proc::Arm(ai));
            let bytes = self.arm_msg(
                id.clone(),
                ArmCommand::Follow {
                    trajectory: arm_adapters::trajectory::of_plan(&plan),
                },
            );
            self.query(now, Proc::Arm(ai), Query::Segment(node, attempt), bytes);
            moving.push((ai, id, now.saturating_add(timeout)));
        }
        self.jobs.insert(node, (attempt, Job::Arm { k, moving }));
    }

    /// Arm segments held by a pause start again on resume.
    fn restart_held_segments(&mut self, now: Duration) {
        let held: Vec<(usize, u32, usize)> = self
            .jobs
            .iter()
            .filter_map(|(&n, (a, j))| match j {
                Job::Arm { k, moving, .. } if moving.is_empty() => Some((n, *a, *k)),
                _ => None,
            })
            .collect();
        for (n, a, k) in held {
            self.segment(now, n, a, k);
        }
    }

    /// A packet reached the orchestrator.
    pub fn receive(&mut self, now: Duration, from: Proc, payload: Payload) {
        if self.done_at.is_some() {
            return;
        }
        if self.left_at.is_some() {
            // Gone from the run: only the logs it reads at the end reach it.
            if let Payload::EventsReply { qid, bytes } = payload {
                self.log_reply(now, from, qid, &bytes);
            }
            return;
        }
        match payload {
            Payload::Reply { qid, bytes } => self.reply(now, from, qid, &bytes),
            Payload::Event(bytes) => self.event(now, from, &bytes),
            Payload::State(bytes) => self.state(from, &bytes),
            Payload::EventsReply { qid, bytes } => self.log_reply(now, from, qid, &bytes),
            Payload::Control { key, bytes } => self.control(now, &key, &bytes),
            Payload::EStop(bytes) => {
                if let Ok(e) = protocol::decode::<protocol::EStop>(&bytes) {
                    self.feed(now, Input::EStop(e.reason));
                }
            }
            Payload::AgentGone(_) if self.bug == Some(crate::Bug::IgnoreLosses) => {}
            Payload::AgentGone(p) => {
                self.gone.insert(p);
                let id = self.agent_id(p);
                self.note(now, format!("lost agent `{id}`"));
                self.feed(now, Input::AgentLost(id));
            }
            _ => {}
        }
        if self.started && !self.sched.paused() {
            self.restart_held_segments(now);
        }
    }

    fn reply(&mut self, now: Duration, from: Proc, qid: u64, bytes: &[u8]) {
        let Some((q, _)) = self.queries.remove(&qid) else {
            return;
        };
        let (ok, error, state_ready, event_seq) = match from {
            Proc::Hand(_) => match protocol::decode::<FromAgent>(bytes) {
                Ok(r) => (
                    r.ok,
                    r.error,
                    r.state.as_ref().map(|s| s.ready),
                    r.state.map(|s| s.event_seq),
                ),
                Err(e) => (false, Some(e.to_string()), None, None),
            },
            _ => match protocol::decode::<FromArm>(bytes) {
                Ok(r) => {
                    if let (Proc::Arm(a), Some(s)) = (from, &r.state) {
                        self.arm_latest[a] = Some(s.clone());
                    }
                    (
                        r.ok,
                        r.error,
                        r.state.as_ref().map(|s| s.ready),
                        r.state.map(|s| s.event_seq),
                    )
                }
                Err(e) => (false, Some(e.to_string()), None, None),
            },
        };
        match q {
            Query::Ready(p) => {
                if ok && state_ready == Some(true) {
                    self.seqs
                        .baseline(&self.agent_id(p), event_seq.unwrap_or(0));
                    self.baselines.insert(p, event_seq.unwrap_or(0));
                    self.ready.insert(p);
                }
            }
            Query::Node(n, a) => {
                if !ok {
                    let id = self.agent_id(from);
                    self.finished(
                        now,
                        n,
                        a,
                        Err(format!("agent `{id}` refused: {}", error.unwrap_or_default()).into()),
                    );
                } else if let Some((
                    _,
                    Job::Hand {
                        qid: q, deadline, ..
                    },
                )) = self.jobs.get_mut(&n)
                {
                    *q = None;
                    // The node's own deadline bounds it; this only ends a node whose agent
                    // went silent without the scheduler hearing of it.
                    *deadline = Duration::MAX;
                }
            }
            Query::Segment(n, a) => {
                if !ok {
                    let id = self.agent_id(from);
                    self.finished(
                        now,
                        n,
                        a,
                        Err(
                            format!("arm agent `{id}` refused: {}", error.unwrap_or_default())
                                .into(),
                        ),
                    );
                }
            }
            Query::FanOut | Query::Log(_) => {}
        }
    }

    /// What a hand's world holds, on the bench (as `exec`'s `bench_holding`).
    fn bench_holding(&mut self, hand: &str, holding: Option<&str>) {
        let Some(arm) = self
            .emb
            .arms
            .iter()
            .find(|a| a.hand == hand)
            .map(|a| a.name.clone())
        else {
            return;
        };
        let held = self.bench.held_by(&arm).map(|o| o.name.clone());
        if held.as_deref() == holding {
            return;
        }
        if held.is_some() {
            self.bench.let_go(&arm);
        }
        if let Some(o) = holding {
            let _ = self.bench.take(&arm, o);
        }
    }

    fn state(&mut self, from: Proc, bytes: &[u8]) {
        match from {
            Proc::Hand(h) => {
                if let Ok(s) = protocol::decode::<AgentState>(bytes) {
                    if s.hand == self.hands[h] {
                        self.seqs.advertise(&s.hand, s.event_seq);
                        let before = self.hand_latest[h].as_ref().map(|x| x.holding.clone());
                        if before.as_ref() != Some(&s.holding) {
                            self.bench_holding(&s.hand, s.holding.as_deref());
                        }
                        self.hand_latest[h] = Some(s);
                    }
                }
            }
            Proc::Arm(a) => {
                if let Ok(s) = protocol::decode::<ArmState>(bytes) {
                    if s.arm == self.arms[a] {
                        self.seqs.advertise(&self.agent_id(from), s.event_seq);
                        self.arm_latest[a] = Some(s);
                    }
                }
            }
            _ => {}
        }
    }

    /// An agent's name on its keys (a hand's, or an arm's).
    fn key_name(&self, p: Proc) -> String {
        match p {
            Proc::Hand(h) => self.hands[h].clone(),
            Proc::Arm(a) => self.arms[a].clone(),
            _ => "mallory".into(),
        }
    }

    /// Checks an event in to the record (the gate first: its body must name the agent of its
    /// key, and a command id of this run must have gone to that agent); true if it is new.
    fn check_in(&mut self, from: Proc, ev: &AgentEvent) -> bool {
        let key = self.key_name(from);
        let routes = &self.routes;
        let sent_to = |id: &str| {
            routes.get(id).map(|p| {
                if *p == from {
                    key.clone()
                } else {
                    format!("{p:?}")
                }
            })
        };
        if orchestrator::gate::judge(&self.spec.run, &key, ev, sent_to).is_err() {
            self.refused += 1;
            return false;
        }
        if !self.seqs.observe(&self.agent_id(from), ev.seq) {
            return false;
        }
        if !(self.bug == Some(crate::Bug::DropEvents) && ev.seq.is_multiple_of(10)) {
            self.record.entry(from).or_default().insert(ev.seq);
        }
        true
    }

    fn event(&mut self, now: Duration, from: Proc, bytes: &[u8]) {
        let (ev, agent) = match from {
            Proc::Hand(_) => match protocol::decode::<AgentEvent>(bytes) {
                Ok(e) => {
                    let a = e.hand.clone();
                    (e, a)
                }
                Err(_) => {
                    self.refused += 1;
                    return;
                }
            },
            Proc::Arm(_) => match protocol::decode::<ArmEvent>(bytes) {
                // The gate judges an arm's event as a hand's: its body names its agent.
                Ok(e) => {
                    let id = e.arm.clone();
                    (as_agent_event(e), id)
                }
                Err(_) => {
                    self.refused += 1;
                    return;
                }
            },
            _ => return,
        };
        let _ = agent;
        if !self.check_in(from, &ev) {
            return;
        }
        self.route(now, from, &ev);
    }

    /// An event believed and new: to the node that caused it.
    fn route(&mut self, now: Duration, from: Proc, ev: &AgentEvent) {
        let Some(id) = ev.id.as_deref() else { return };
        let target = self.jobs.iter().find_map(|(&n, (a, j))| match j {
            Job::Hand { id: jid, .. } if jid == id => Some((n, *a, None)),
            Job::Arm { moving, .. } => moving
                .iter()
                .position(|m| m.1 == id)
                .map(|i| (n, *a, Some(i))),
            _ => None,
        });
        let Some((node, attempt, arm)) = target else {
            return;
        };
        let nd = self.proto.nodes[node].clone();
        match arm {
            None => {
                if let (Event::Finished { readings, .. }, Action::Hand { request, .. }) =
                    (&ev.event, &nd.action)
                {
                    let _ = self.bench.report(&request.object, readings);
                }
                let bench = &self.bench;
                let liquid = || {
                    nd.expect_liquid
                        .as_ref()
                        .and_then(|x| x.judge(&bench.liquid))
                };
                if let Some(end) = orchestrator::verdict::hand_node(&ev.event, nd.verify, liquid) {
                    self.finished(now, node, attempt, end);
                }
            }
            Some(i) => {
                let Proc::Arm(ai) = from else { return };
                let name = self.arms[ai].clone();
                match orchestrator::verdict::arm_motion(&name, &ev.event) {
                    None => {}
                    Some(Err(e)) => self.finished(now, node, attempt, Err(e)),
                    Some(Ok(())) => {
                        // The bench follows the arm to where it says it arrived.
                        if let Some(q) = self.arm_latest[ai].as_ref().map(|s| s.q.clone()) {
                            let _ = self.bench.set_arm(&name, &q);
                        }
                        let next = if let Some((_, Job::Arm { moving, k, .. })) =
                            self.jobs.get_mut(&node)
                        {
                            moving.remove(i);
                            moving.is_empty().then_some(*k + 1)
                        } else {
                            None
                        };
                        if let Some(k) = next {
                            self.segment(now, node, attempt, k);
                        }
                    }
                }
            }
        }
    }

    fn control(&mut self, now: Duration, key: &str, bytes: &[u8]) {
        let verdict = protocol::decode::<RunControl>(bytes)
            .map_err(|e| e.to_string())
            .and_then(|c| {
                orchestrator::control::judge(
                    &self.spec.run,
                    key,
                    &c,
                    Some(&self.spec.token),
                    crate::unix_s(now),
                    &mut self.fresh,
                )
                .map(|()| c)
                .map_err(|e| e.to_string())
            });
        match verdict {
            Ok(c) => {
                let by = c.by.clone().unwrap_or_else(|| "someone".into());
                self.note(now, format!("run control: {:?} by {by}", c.action));
                let why = format!("{:?} by {by}", c.action);
                self.feed(
                    now,
                    match c.action {
                        RunAction::Pause => Input::Pause(why),
                        RunAction::Resume => Input::Resume(why),
                        RunAction::Abort => Input::Abort(format!("aborted by {by}")),
                    },
                );
            }
            Err(why) => {
                self.refused += 1;
                self.note(now, format!("refused run control: {why}"));
            }
        }
    }

    /// After the outcome: heartbeats say `ended` while the agents settle (500 ms), then the
    /// orchestrator's liveliness goes, then (as `exec`'s end) every agent's log is read until
    /// each answered with nothing missing or the patience ran out; what is left is a gap.
    fn end(&mut self, now: Duration) {
        let Some(ended) = self.ended_at else { return };
        let settle = ended + Duration::from_millis(500);
        if now < settle || self.done_at.is_some() {
            return;
        }
        if self.left_at.is_none() {
            self.left_at = Some(now);
            self.note(now, "left (liveliness gone)".into());
            for p in self.agents() {
                self.outbox
                    .push((p, Payload::RunGone(self.spec.run.clone())));
            }
            self.todo = self.agents().into_iter().collect();
        }
        let patience = settle + self.spec.fill_patience;
        if self.todo.is_empty() || now >= patience {
            for p in self.agents() {
                let id = self.agent_id(p);
                for (a, b) in self.seqs.missing(&id) {
                    self.record_gaps.push(format!("{id} seq {a}..{b}"));
                }
                if let Some(after) = self.seqs.restarted_after(&id) {
                    self.record_gaps.push(format!(
                        "{id}: restarted; its events after seq {after} are lost"
                    ));
                }
                if self.todo.contains(&p) && self.seqs.missing(&id).is_empty() {
                    self.record_gaps
                        .push(format!("{id}: its log could not be read"));
                }
            }
            self.done_at = Some(now);
            self.note(
                now,
                format!("record closed ({} gap(s))", self.record_gaps.len()),
            );
            return;
        }
        if self.filling.is_empty() && now >= self.next_fill {
            for p in self.todo.clone() {
                let since = self.seqs.contiguous(&self.agent_id(p));
                let qid = self.next_qid;
                self.next_qid += 1;
                self.queries
                    .insert(qid, (Query::Log(p), now + Duration::from_millis(800)));
                self.filling.insert(p);
                self.outbox.push((p, Payload::Events { qid, since }));
            }
            self.next_fill = now + Duration::from_millis(200);
        }
    }

    fn log_reply(&mut self, _now: Duration, from: Proc, qid: u64, bytes: &[u8]) {
        if self.queries.remove(&qid).is_none() {
            return;
        }
        self.filling.remove(&from);
        let id = self.agent_id(from);
        let last = match from {
            Proc::Hand(_) => protocol::decode::<EventLog>(bytes).map(|l| l.last).ok(),
            _ => protocol::decode::<ArmEventLog>(bytes).map(|l| l.last).ok(),
        };
        if let Some(last) = last {
            self.seqs.log_says(&id, last);
        }
        let events: Vec<AgentEvent> = match from {
            Proc::Hand(_) => protocol::decode::<EventLog>(bytes)
                .map(|l| l.events)
                .unwrap_or_default(),
            Proc::Arm(_) => protocol::decode::<ArmEventLog>(bytes)
                .map(|l| l.events.into_iter().map(as_agent_event).collect())
                .unwrap_or_default(),
            _ => vec![],
        };
        let answered = last.is_some();
        for ev in events {
            self.check_in(from, &ev);
        }
        if answered && self.seqs.missing(&id).is_empty() {
            self.todo.remove(&from);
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
