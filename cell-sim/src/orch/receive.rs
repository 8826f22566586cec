//! What reaches the orchestrator: replies, states, events (checked in by `seq`, routed to the
//! scheduler as typed inputs), run control (judged), and the agents' event logs at the run's end.

use super::*;

impl Orch {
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

    pub(super) fn reply(&mut self, now: Duration, from: Proc, qid: u64, bytes: &[u8]) {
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
    pub(super) fn bench_holding(&mut self, hand: &str, holding: Option<&str>) {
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

    pub(super) fn state(&mut self, from: Proc, bytes: &[u8]) {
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
    pub(super) fn key_name(&self, p: Proc) -> String {
        match p {
            Proc::Hand(h) => self.hands[h].clone(),
            Proc::Arm(a) => self.arms[a].clone(),
            _ => "mallory".into(),
        }
    }

    /// Checks an event in to the record (the gate first: its body must name the agent of its
    /// key, and a command id of this run must have gone to that agent); true if it is new.
    pub(super) fn check_in(&mut self, from: Proc, ev: &AgentEvent) -> bool {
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

    pub(super) fn event(&mut self, now: Duration, from: Proc, bytes: &[u8]) {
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
    pub(super) fn route(&mut self, now: Duration, from: Proc, ev: &AgentEvent) {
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

    pub(super) fn control(&mut self, now: Duration, key: &str, bytes: &[u8]) {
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
    pub(super) fn end(&mut self, now: Duration) {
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

    pub(super) fn log_reply(&mut self, _now: Duration, from: Proc, qid: u64, bytes: &[u8]) {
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
}
