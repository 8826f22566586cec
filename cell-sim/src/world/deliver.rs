//! The processes and the packets between them: a packet delivered to the orchestrator or to an
//! agent's shell (with what the rules learn from it), the replies, the agents' control steps and
//! the states they publish.

use super::*;

impl Cell<'_> {
    pub(super) fn deliver(&mut self, p: Packet) {
        self.mix_digest(p.at.as_nanos() as u64);
        match p.to {
            Proc::Orch => {
                if self.orch.frozen_until.is_some_and(|f| self.now < f) {
                    // A frozen process reads its sockets when it wakes.
                    let at = self.orch.frozen_until.unwrap_or(self.now);
                    self.net.send_at(at, p);
                    return;
                }
                self.orch.receive(self.now, p.from, p.payload);
                self.send_out();
            }
            Proc::Hand(_) | Proc::Arm(_) => self.deliver_agent(p.to, p),
            Proc::Rogue => {}
        }
    }

    /// Whether a run's orchestrator liveliness can be seen from `who` now.
    pub(super) fn run_live(&self, who: Proc) -> impl Fn(&str) -> bool {
        let run = self.orch.spec.run.clone();
        let live = self.orch.left_at.is_none()
            && !self.net.cut_off(who, self.now)
            && !self.net.cut_off(Proc::Orch, self.now);
        move |r: &str| r == PROBE_RUN || (r == run && live)
    }

    /// A packet for an agent, through its shell (the same for a hand and an arm).
    pub(super) fn deliver_agent(&mut self, who: Proc, p: Packet) {
        let run_live = self.run_live(who);
        let bug_estops = self.bug == Some(crate::Bug::IgnoreEstops);
        if let Payload::Cmd { qid, .. } = &p.payload {
            self.asker.entry(*qid).or_insert(p.from);
        }
        let (now, from) = (self.now, p.from);
        let mut heard: Option<u64> = None;
        let mut estop_reached = None;
        let mut reply = None;
        let mut log = None;
        let with = |shell: &mut dyn AgentShell| match p.payload {
            Payload::Cmd { qid, bytes } => reply = shell.command(qid, &bytes, &run_live),
            Payload::Heartbeat(b) => {
                shell.heartbeat(&b);
                if from == Proc::Orch {
                    heard = protocol::decode::<protocol::Heartbeat>(&b)
                        .ok()
                        .filter(|hb| hb.phase != RunPhase::Ended)
                        .map(|hb| hb.seq);
                }
            }
            Payload::EStop(b) => {
                // The rule is judged from what reached the agent, whatever it does with it.
                estop_reached = Some(shell.mseq() + 1);
                if !bug_estops {
                    shell.estop(&b);
                }
            }
            Payload::RunGone(run) => shell.run_gone(&run),
            Payload::Events { qid, since } => log = Some((qid, shell.events(since))),
            _ => {}
        };
        match who {
            Proc::Hand(h) => match self.hands.get_mut(h).filter(|x| x.alive) {
                Some(x) => with(&mut x.shell),
                None => return,
            },
            Proc::Arm(a) => match self.arms.get_mut(a).filter(|x| x.alive) {
                Some(x) => with(&mut x.shell),
                None => return,
            },
            _ => return,
        }
        if let Some(seq) = heard {
            self.check.heartbeat_delivered(who, now, seq);
        }
        if let Some(pos) = estop_reached {
            self.check.estop_delivered(who, now, pos);
        }
        if let Some(r) = reply {
            self.reply(who, r);
        }
        if let Some((qid, bytes)) = log {
            self.net
                .send(now, who, from, Payload::EventsReply { qid, bytes });
        }
    }

    pub(super) fn reply(&mut self, who: Proc, r: Reply) {
        if r.id.starts_with("probe/") {
            let said = protocol::decode::<serde_json::Value>(&r.bytes)
                .ok()
                .and_then(|v| v.get("error").and_then(|e| e.as_str()).map(str::to_string));
            self.note(format!(
                "probe of {who:?}: {}",
                said.unwrap_or_else(|| "accepted".into())
            ));
        }
        self.check
            .replied(self.now, who, r.class, &r.id, r.mpos, r.ok);
        let to = self.asker.remove(&r.qid).unwrap_or(Proc::Rogue);
        self.net.send(
            self.now,
            who,
            to,
            Payload::Reply {
                qid: r.qid,
                bytes: r.bytes,
            },
        );
    }

    pub(super) fn step_hand(&mut self, h: usize) {
        let horizon = self.net.next_for(Proc::Hand(h));
        let said = self.hands[h].step(self.now, horizon);
        let who = Proc::Hand(h);
        let activity = self.hands[h].shell.latest.activity;
        let ended = self.heard(who, said, HAND_TICK);
        // The world: what this hand holds.
        let (held, dropped) = {
            let b = self.hands[h].bank.lock().unwrap_or_else(|e| e.into_inner());
            match b.world(self.hands[h].first_id) {
                Some(w) => (
                    (w.lifted && !w.dropped).then(|| w.spec.name.clone()),
                    w.dropped,
                ),
                None => (None, false),
            }
        };
        let over = self.orch.ended_at.is_some();
        self.check
            .grip(self.now, who, held, dropped, activity, over);
        if let Some((fatal, why)) = ended {
            self.note(format!(
                "hand {h} process ended ({}): {why}",
                if fatal { "error" } else { "shut down" }
            ));
            self.gone(who);
        }
    }

    pub(super) fn step_arm(&mut self, a: usize) {
        let said = self.arms[a].step(self.now);
        let who = Proc::Arm(a);
        if let Some((_, why)) = self.heard(who, said, arm_agent::actor::PERIOD) {
            self.note(format!("arm {a} process ended: {why}"));
            self.gone(who);
        }
    }

    /// What an agent said in one step: its replies (a command is answered in the tick that
    /// starts it: before that tick's state), its states (checked), its events (published), its
    /// state to the orchestrator. Returns how it ended, if it did.
    pub(super) fn heard<W: agent_runtime::wire::Wire>(
        &mut self,
        who: Proc,
        said: crate::shell::Said<W>,
        tick: Duration,
    ) -> Option<(bool, String)> {
        for r in said.replies {
            self.reply(who, r);
        }
        for s in &said.states {
            let activity = W::view(s).1;
            self.check
                .state(self.now, who, activity, self.setup.deadman, tick);
        }
        for (seq, ev) in &said.events {
            self.mix_digest(*seq ^ self.now.as_nanos() as u64);
            // The run's events: those published while it was live (its liveliness not gone).
            if self.orch.left_at.is_none() {
                self.published.entry(who).or_default().push(*seq);
            }
            self.net.send(
                self.now,
                who,
                Proc::Orch,
                Payload::Event(protocol::encode(ev)),
            );
        }
        self.send_state(who);
        said.ended
    }

    pub(super) fn send_state(&mut self, who: Proc) {
        let due = self
            .last_state_sent
            .get(&who)
            .is_none_or(|t| self.now >= *t + STATE_PERIOD);
        if due {
            let b = match who {
                Proc::Hand(h) => protocol::encode(&self.hands[h].shell.latest),
                Proc::Arm(a) => protocol::encode(&self.arms[a].shell.latest),
                _ => return,
            };
            self.last_state_sent.insert(who, self.now);
            self.net.send(self.now, who, Proc::Orch, Payload::State(b));
        }
    }

    /// A process is gone: its liveliness ends (the orchestrator sees it at once: its session
    /// closed).
    pub(super) fn gone(&mut self, who: Proc) {
        self.net
            .send(self.now, who, Proc::Orch, Payload::AgentGone(who));
    }
}
