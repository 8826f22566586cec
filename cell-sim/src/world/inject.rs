//! What a run's seed injects, at its time: the faults (partitions, crashes and restarts,
//! freezes), the operators (pause, resume, abort, the e-stop button, the probe after a run) and
//! the rogue peer's messages; and what each scheduled for later.

use super::*;

impl Cell<'_> {
    pub(super) fn fault(&mut self, f: Fault) {
        self.note(format!("FAULT {:?}", f.kind));
        self.mix_digest(f.at_ms);
        match f.kind {
            Kind::Partition { who, ms } => {
                let len = Duration::from_millis(ms);
                self.net.partitions.push(Partition {
                    who,
                    from: self.now,
                    len,
                });
                if len > LEASE {
                    // Past the lease each side declares the other gone.
                    let at = self.now + LEASE;
                    let run = self.orch.spec.run.clone();
                    let agents = self.orch.agents();
                    let cut: Vec<Proc> = if who == Proc::Orch { agents } else { vec![who] };
                    for a in cut {
                        self.net.send_at(
                            at,
                            Packet {
                                at,
                                from: a,
                                to: Proc::Orch,
                                payload: Payload::AgentGone(a),
                            },
                        );
                        self.net.send_at(
                            at,
                            Packet {
                                at,
                                from: Proc::Orch,
                                to: a,
                                payload: Payload::RunGone(run.clone()),
                            },
                        );
                    }
                }
            }
            Kind::Crash { who, restart_ms } => {
                match who {
                    Proc::Hand(h) if self.hands[h].alive => {
                        self.hands[h].crash();
                        self.gone(who);
                    }
                    Proc::Arm(a) if self.arms[a].alive => {
                        self.arms[a].alive = false;
                        self.gone(who);
                    }
                    _ => return,
                }
                if let Some(ms) = restart_ms {
                    self.later(self.now + Duration::from_millis(ms), Later::Restart(who));
                }
            }
            Kind::Freeze { ms } => {
                self.orch
                    .freeze(self.now, Duration::from_millis(ms), self.setup.deadman)
            }
            Kind::Pause { resume_ms } => {
                self.control(RunAction::Pause);
                self.later(self.now + Duration::from_millis(resume_ms), Later::Resume);
            }
            Kind::Abort => self.control(RunAction::Abort),
            Kind::EStop => self.estop(0),
            Kind::Rogue { what, to } => self.rogue(what, to),
        }
    }

    pub(super) fn control(&mut self, action: RunAction) {
        let run = self.orch.spec.run.clone();
        let c = RunControl::new(
            &run,
            action,
            None,
            Some("operator".into()),
            crate::unix_s(self.now),
            Some(self.orch.spec.token.expose()),
        );
        let key = protocol::run_control(&run, action);
        let bytes = protocol::encode(&c);
        self.last_control = Some((key.clone(), bytes.clone()));
        self.net.send(
            self.now,
            Proc::Rogue,
            Proc::Orch,
            Payload::Control { key, bytes },
        );
    }

    /// The e-stop button: published to everyone, again every 100 ms for a second.
    pub(super) fn estop(&mut self, k: u32) {
        let e = protocol::EStop {
            version: protocol::VERSION,
            reason: "button".into(),
            by: Some("operator".into()),
        };
        let bytes = protocol::encode(&e);
        for p in self.orch.agents().into_iter().chain([Proc::Orch]) {
            self.net
                .send(self.now, Proc::Rogue, p, Payload::EStop(bytes.clone()));
        }
        if k < 10 {
            self.later(self.now + Duration::from_millis(100), Later::EStop(k + 1));
        }
    }

    pub(super) fn rogue(&mut self, what: Rogue, to: Proc) {
        let run = self.orch.spec.run.clone();
        let now = self.now;
        self.rogue_qid += 1;
        let qid = (1 << 48) + self.rogue_qid;
        let send = |me: &mut Self, to: Proc, p: Payload| me.net.send(now, Proc::Rogue, to, p);
        match what {
            Rogue::ForgedHeartbeat => {
                let hb = protocol::Heartbeat::signed(
                    &run,
                    1 << 40,
                    RunPhase::Running,
                    "not the run's secret, guessed",
                );
                send(self, to, Payload::Heartbeat(protocol::encode(&hb)));
            }
            Rogue::ReplayedHeartbeat => {
                if let Some(b) = self.last_hb.get(&to).cloned() {
                    send(self, to, Payload::Heartbeat(b));
                }
            }
            Rogue::GuessedToken => {
                let m = protocol::ToAgent {
                    token: Some("0123456789abcdef".into()),
                    run: Some(run),
                    ..protocol::ToAgent::new("rogue/home", protocol::Command::Home)
                };
                send(
                    self,
                    to,
                    Payload::Cmd {
                        qid,
                        bytes: protocol::encode(&m),
                    },
                );
            }
            Rogue::ReplayedCommand => {
                if let Some(b) = self.last_cmd.get(&to).cloned() {
                    send(self, to, Payload::Cmd { qid, bytes: b });
                }
            }
            Rogue::ForgedEvent => {
                // On its own key (the access control keeps it off the agents' keys), naming an
                // agent in its body.
                let ev = protocol::AgentEvent {
                    version: protocol::VERSION,
                    hand: "mallory".into(),
                    t_s: 0.0,
                    seq: 1,
                    id: Some(format!("{run}/forged/0")),
                    event: protocol::Event::Finished {
                        success: Some(true),
                        reasons: vec![],
                        hand_s: 0.0,
                        readings: vec![],
                    },
                    clock_s: None,
                };
                self.net.send(
                    now,
                    Proc::Rogue,
                    Proc::Orch,
                    Payload::Event(protocol::encode(&ev)),
                );
            }
            Rogue::UnsignedControl => {
                let c = RunControl::new(
                    &run,
                    RunAction::Abort,
                    None,
                    Some("mallory".into()),
                    crate::unix_s(now),
                    None,
                );
                let key = protocol::run_control(&run, RunAction::Abort);
                send(
                    self,
                    Proc::Orch,
                    Payload::Control {
                        key,
                        bytes: protocol::encode(&c),
                    },
                );
            }
            Rogue::ReplayedControl => {
                if let Some((key, bytes)) = self.last_control.clone() {
                    send(self, Proc::Orch, Payload::Control { key, bytes });
                }
            }
            Rogue::Garbage => {
                let junk: Vec<u8> = (0..self.rng.random_range(0..64usize))
                    .map(|_| self.rng.random::<u8>())
                    .collect();
                send(
                    self,
                    to,
                    Payload::Cmd {
                        qid,
                        bytes: junk.clone(),
                    },
                );
                send(self, to, Payload::Heartbeat(junk.clone()));
                send(self, Proc::Orch, Payload::Event(junk));
            }
        }
    }

    pub(super) fn later_due(&mut self, what: Later) {
        match what {
            Later::Probe => {
                for who in self.check.estopped() {
                    self.rogue_qid += 1;
                    let qid = (1 << 48) + self.rogue_qid;
                    let token = Some(self.setup.token.expose().to_string());
                    let bytes = match who {
                        Proc::Hand(_) => protocol::encode(&protocol::ToAgent {
                            token,
                            run: Some(PROBE_RUN.into()),
                            run_secret: Some(PROBE_SECRET.into()),
                            force: true,
                            ..protocol::ToAgent::new("probe/home", protocol::Command::Home)
                        }),
                        _ => protocol::encode(&protocol::arm::ToArm {
                            token,
                            run: Some(PROBE_RUN.into()),
                            run_secret: Some(PROBE_SECRET.into()),
                            ..protocol::arm::ToArm::new(
                                "probe/home",
                                protocol::arm::ArmCommand::Home,
                            )
                        }),
                    };
                    self.net
                        .send(self.now, Proc::Rogue, who, Payload::Cmd { qid, bytes });
                }
            }
            Later::Resume => {
                self.control(RunAction::Resume);
                self.later(
                    self.now + RESUME_AGAIN.0,
                    Later::ResumeAgain(RESUME_AGAIN.1),
                );
            }
            Later::ResumeAgain(left) => {
                if left > 0 && self.orch.sched.paused() && self.orch.ended_at.is_none() {
                    self.note("the run still says paused: resume again".into());
                    self.control(RunAction::Resume);
                    self.later(self.now + RESUME_AGAIN.0, Later::ResumeAgain(left - 1));
                }
            }
            Later::EStop(k) => self.estop(k),
            Later::Restart(who) => {
                self.note(format!("restart {who:?}"));
                match who {
                    Proc::Hand(h) => {
                        let bank = self.hands[h].bank.clone();
                        let name = self.hands[h].name.clone();
                        let cfg = &self.setup.hands[&name];
                        let hp = HandProc::start(
                            cfg,
                            &self.setup.lib,
                            &self.setup.token,
                            supervision(self.setup, self.bug),
                            Kept {
                                bank,
                                latched: self.hands[h].shell.latch.clone(),
                            },
                            self.now,
                            self.setup.quantum,
                        );
                        let old = std::mem::replace(&mut self.hands[h], hp);
                        self.dead.push(old);
                    }
                    Proc::Arm(a) => {
                        let name = self.arms[a].name.clone();
                        if let Some(arm) = self.setup.emb.arm(&name) {
                            let q = self.arms[a].shell.latest.q.clone();
                            let mut arm = arm.clone();
                            arm.home = q;
                            let latched = self.arms[a].shell.latch.clone();
                            self.arms[a] = ArmProc::start(
                                &arm,
                                &self.setup.token,
                                supervision(self.setup, self.bug),
                                self.now,
                                latched,
                            );
                        }
                    }
                    _ => {}
                }
            }
        }
    }
}
