//! One simulated run of the whole cell on one virtual clock: the orchestrator, every hand and arm
//! agent, the network between them, the operators and a rogue peer, each fault at its time, and
//! the invariants checked at every step. Everything it draws comes from the run's seed, in an
//! order that does not depend on the machine: a run is a function of its seed and its faults.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use protocol::{self, Activity, RunAction, RunControl, RunPhase};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::arm::ArmProc;
use crate::faults::{Fault, Kind, Mix, Rogue};
use crate::hand::{HandProc, Kept};
use crate::invariants::{Checker, Violation};
use crate::net::{Net, NetSpec, Packet, Partition, Payload, Proc};
use crate::orch::{Note, Orch, OrchSpec};
use crate::setup::Setup;
use crate::shell::{AgentShell, Reply};

/// The hands' control period (a state every tick).
const HAND_TICK: Duration = Duration::from_millis(20);
/// How long a vanished peer's liveliness lasts (zenoh's lease).
const LEASE: Duration = Duration::from_millis(1000);
/// Agents' states reach the orchestrator at this period (it needs them for readiness, the
/// arms' joints and the advertised event counts; the rest of the stream is the record's).
const STATE_PERIOD: Duration = Duration::from_millis(100);

/// The operator's run that probes the latch after an e-stop (its liveliness is there).
const PROBE_RUN: &str = "operator-after-estop";

/// The secret of the operator's run that probes the latch after an e-stop.
const PROBE_SECRET: &str = "0123456789abcdef0123456789abcdef-probe";

/// What a run is asked to be.
#[derive(Debug, Clone)]
pub struct RunSpec {
    pub seed: u64,
    pub mix: Mix,
    /// The faults to inject instead of drawing them (a replay, or a shrink).
    pub faults: Option<Vec<Fault>>,
    /// Let the bug named here happen (to show the simulator catches it).
    pub bug: Option<crate::Bug>,
}

/// How a run went.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunResult {
    pub seed: u64,
    pub outcome: String,
    pub faults: Vec<Fault>,
    pub violations: Vec<Violation>,
    pub checks: u64,
    pub virtual_s: f64,
    pub net: NetCounts,
    /// The orchestrator's notes and the faults, in time order: the run's trace.
    pub trace: Vec<Note>,
    /// A hash of everything the run did, to show a replay does the same.
    pub digest: u64,
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct NetCounts {
    pub sent: u64,
    pub lost: u64,
    pub duplicated: u64,
    pub cut: u64,
}

struct Cell<'s> {
    setup: &'s Setup,
    now: Duration,
    net: Net,
    orch: Orch,
    hands: Vec<HandProc>,
    /// Processes that crashed: kept parked until the run ends.
    dead: Vec<HandProc>,
    arms: Vec<ArmProc>,
    rng: ChaCha8Rng,
    faults: Vec<Fault>,
    next_fault: usize,
    /// Things due later: restarts, resumes, e-stop repeats (time, order, what).
    later: BTreeMap<(Duration, u64), Later>,
    later_seq: u64,
    check: Checker,
    last_state_sent: BTreeMap<Proc, Duration>,
    /// Captured for the rogue's replays.
    last_cmd: BTreeMap<Proc, Vec<u8>>,
    last_hb: BTreeMap<Proc, Vec<u8>>,
    last_control: Option<(String, Vec<u8>)>,
    /// Who each query came from, to send its reply back.
    asker: BTreeMap<u64, Proc>,
    rogue_qid: u64,
    trace: Vec<Note>,
    digest: u64,
    bug: Option<crate::Bug>,
    /// Events each agent published (the record's truth).
    published: BTreeMap<Proc, Vec<u64>>,
}

enum Later {
    /// After the run: an operator's new command to every agent an e-stop reached (it must be
    /// refused: the latch holds until a reset).
    Probe,
    Restart(Proc),
    Resume,
    /// The operator, watching the run's status, presses resume again while it still says
    /// paused (a resume lost on the network leaves a run paused: nothing resumes on its own).
    /// The count is how many more times.
    ResumeAgain(u32),
    EStop(u32),
}

/// How often (and how many times at most) the simulated operator presses resume again.
const RESUME_AGAIN: (Duration, u32) = (Duration::from_secs(1), 30);

impl Cell<'_> {
    fn note(&mut self, what: String) {
        self.trace.push(Note {
            t_ms: self.now.as_millis() as u64,
            what,
        });
    }

    fn mix_digest(&mut self, x: u64) {
        self.digest = (self.digest ^ x).wrapping_mul(0x100_0000_01b3);
    }

    fn later(&mut self, at: Duration, what: Later) {
        self.later_seq += 1;
        self.later.insert((at, self.later_seq), what);
    }

    fn send_out(&mut self) {
        for (to, p) in std::mem::take(&mut self.orch.outbox) {
            if let Payload::Cmd { qid, bytes } = &p {
                self.asker.insert(*qid, Proc::Orch);
                self.last_cmd.insert(to, bytes.clone());
            }
            if let Payload::Events { qid, .. } = &p {
                self.asker.insert(*qid, Proc::Orch);
            }
            if let Payload::Heartbeat(b) = &p {
                self.last_hb.insert(to, b.clone());
            }
            self.net.send(self.now, Proc::Orch, to, p);
        }
    }

    /// The earliest thing due.
    fn next_time(&self) -> Option<Duration> {
        let mut t: Option<Duration> = None;
        let mut m = |x: Option<Duration>| {
            if let Some(x) = x {
                t = Some(t.map_or(x, |t| t.min(x)));
            }
        };
        m(self.net.next_at());
        m(self.orch.wake());
        for h in &self.hands {
            m(h.wake());
        }
        for a in &self.arms {
            m(a.wake());
        }
        m(self
            .faults
            .get(self.next_fault)
            .map(|f| Duration::from_millis(f.at_ms)));
        m(self.later.keys().next().map(|k| k.0));
        t
    }

    fn deliver(&mut self, p: Packet) {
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
    fn run_live(&self, who: Proc) -> impl Fn(&str) -> bool {
        let run = self.orch.spec.run.clone();
        let live = self.orch.left_at.is_none()
            && !self.net.cut_off(who, self.now)
            && !self.net.cut_off(Proc::Orch, self.now);
        move |r: &str| r == PROBE_RUN || (r == run && live)
    }

    /// A packet for an agent, through its shell (the same for a hand and an arm).
    fn deliver_agent(&mut self, who: Proc, p: Packet) {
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

    fn reply(&mut self, who: Proc, r: Reply) {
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

    fn step_hand(&mut self, h: usize) {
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

    fn step_arm(&mut self, a: usize) {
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
    fn heard<W: agent_runtime::wire::Wire>(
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

    fn send_state(&mut self, who: Proc) {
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
    fn gone(&mut self, who: Proc) {
        self.net
            .send(self.now, who, Proc::Orch, Payload::AgentGone(who));
    }

    fn fault(&mut self, f: Fault) {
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

    fn control(&mut self, action: RunAction) {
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
    fn estop(&mut self, k: u32) {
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

    fn rogue(&mut self, what: Rogue, to: Proc) {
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

    fn later_due(&mut self, what: Later) {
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

/// How the agents are supervised: the setup's deadman, and the run's bug.
fn supervision(setup: &Setup, bug: Option<crate::Bug>) -> crate::Supervision {
    crate::Supervision {
        deadman: setup.deadman,
        bug,
    }
}

/// Runs one seeded run to its end (or its deadline).
pub fn run(setup: &Setup, spec: &RunSpec) -> RunResult {
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let mut fault_rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0x5eed_fa17);
    let net_rng = ChaCha8Rng::seed_from_u64(spec.seed ^ 0x0e7_0e7);
    let span = crate::secs(setup.proto.predicted_makespan_s + 10.0);
    let hands_n = setup.hand_names.len();
    let arms_n = setup.arm_names.len();
    let faults = spec
        .faults
        .clone()
        .unwrap_or_else(|| crate::faults::draw(spec.mix, &mut fault_rng, span, hands_n, arms_n));
    let net_spec = match spec.mix {
        Mix::None => NetSpec::clean(),
        _ => NetSpec {
            base: Duration::from_micros(fault_rng.random_range(100..3000)),
            jitter: Duration::from_micros(fault_rng.random_range(10..5000)),
            loss: if fault_rng.random_bool(0.5) {
                fault_rng.random_range(0.0..0.02)
            } else {
                0.0
            },
            dup: if fault_rng.random_bool(0.5) {
                fault_rng.random_range(0.0..0.02)
            } else {
                0.0
            },
        },
    };
    let run_id = format!("sim-{:016x}", spec.seed);
    let secret = protocol::secret::Secret::new(format!(
        "{:016x}{:016x}",
        rng.random::<u64>(),
        rng.random::<u64>()
    ));
    let orch = Orch::new(
        OrchSpec {
            run: run_id,
            token: setup.token.clone(),
            secret,
            heartbeat: Duration::from_millis(50),
            reply_timeout: Duration::from_secs(5),
            fill_patience: Duration::from_secs(2),
        },
        setup.proto.clone(),
        setup.emb.clone(),
        setup.bench.clone(),
        ChaCha8Rng::seed_from_u64(spec.seed ^ 0x0c4),
    );
    let mut orch = orch;
    orch.bug = spec.bug;
    let mut hands = vec![];
    for name in &orch.hands {
        let cfg = &setup.hands[name];
        let cal = hand_agent::backend::calibration(cfg).ok().flatten();
        let bank = Arc::new(Mutex::new(hand_agent::backend::sim_bank(cfg, cal.as_ref())));
        hands.push(HandProc::start(
            cfg,
            &setup.lib,
            &setup.token,
            supervision(setup, spec.bug),
            Kept {
                bank,
                latched: None,
            },
            Duration::ZERO,
            setup.quantum,
        ));
    }
    let arms = orch
        .arms
        .iter()
        .filter_map(|a| setup.emb.arm(a))
        .map(|a| {
            ArmProc::start(
                a,
                &setup.token,
                supervision(setup, spec.bug),
                Duration::ZERO,
                None,
            )
        })
        .collect();
    let mut c = Cell {
        setup,
        now: Duration::ZERO,
        net: Net::new(net_spec, net_rng),
        orch,
        hands,
        dead: vec![],
        arms,
        rng,
        faults: faults.clone(),
        next_fault: 0,
        later: BTreeMap::new(),
        later_seq: 0,
        check: Checker::default(),
        last_state_sent: BTreeMap::new(),
        last_cmd: BTreeMap::new(),
        last_hb: BTreeMap::new(),
        last_control: None,
        asker: BTreeMap::new(),
        rogue_qid: 0,
        trace: vec![],
        digest: 0xcbf2_9ce4_8422_2325,
        bug: spec.bug,
        published: BTreeMap::new(),
    };
    let pauses: u64 = faults
        .iter()
        .map(|f| match f.kind {
            Kind::Pause { resume_ms } => resume_ms,
            _ => 0,
        })
        .sum();
    let deadline = crate::secs(setup.proto.predicted_makespan_s * 2.0 + 60.0)
        .saturating_add(Duration::from_millis(pauses));
    let mut ended_at = None;
    let (mut last_t, mut same) = (Duration::ZERO, 0u32);
    while let Some(t) = c.next_time().map(|t| t.max(c.now)) {
        // Time must move: a process that keeps asking to run at the same instant is a livelock.
        if t == last_t {
            same += 1;
            if same > 100_000 {
                let who = format!(
                    "net {:?}, orchestrator {:?}, hands {:?}, arms {:?}",
                    c.net.next_at(),
                    c.orch.wake(),
                    c.hands.iter().map(|h| h.wake()).collect::<Vec<_>>(),
                    c.arms.iter().map(|a| a.wake()).collect::<Vec<_>>()
                );
                c.check.never_ended(
                    t,
                    format!(
                        "livelock: the cell made no progress at {} ms ({who})",
                        t.as_millis()
                    ),
                );
                break;
            }
        } else {
            (last_t, same) = (t, 0);
        }
        if t > deadline {
            c.now = deadline;
            let why = format!(
                "the run did not end within its virtual deadline of {:.0} s",
                deadline.as_secs_f64()
            );
            c.check.never_ended(deadline, why);
            break;
        }
        c.now = t;
        while c
            .faults
            .get(c.next_fault)
            .is_some_and(|f| Duration::from_millis(f.at_ms) <= c.now)
        {
            let f = c.faults[c.next_fault].clone();
            c.next_fault += 1;
            c.fault(f);
        }
        while let Some(k) = c.later.keys().next().copied().filter(|k| k.0 <= c.now) {
            if let Some(w) = c.later.remove(&k) {
                c.later_due(w);
            }
        }
        while let Some(p) = c.net.pop_due(c.now) {
            c.deliver(p);
        }
        if c.orch.wake().is_some_and(|w| w <= c.now) {
            let before = c.orch.dispatched.len();
            c.orch.tick(c.now);
            c.send_out();
            let _ = before;
        }
        for a in 0..c.arms.len() {
            if c.arms[a].wake().is_some_and(|w| w <= c.now) {
                c.step_arm(a);
            }
        }
        for h in 0..c.hands.len() {
            if c.hands[h].wake().is_some_and(|w| w <= c.now) {
                c.step_hand(h);
            }
        }
        check_dispatches(&mut c);
        if c.orch.done_at.is_some() && ended_at.is_none() {
            ended_at = Some(c.now);
            c.later(c.now + Duration::from_millis(500), Later::Probe);
        }
        if ended_at.is_some_and(|e| c.now >= e + Duration::from_secs(2)) {
            break;
        }
    }
    finish(c, spec, faults)
}

/// Every dispatch the scheduler made since the last check, against the rule.
fn check_dispatches(c: &mut Cell) {
    let n = c.orch.sched.len();
    for i in 0..n {
        if c.orch.sched.status(i).done() || c.orch.sched.status(i) != protocol::NodeStatus::Running
        {
            c.check.node_ended(i);
        }
    }
    for (t, node, _attempt) in std::mem::take(&mut c.orch.dispatched) {
        let deps = c.orch.sched.spec(node).after.clone();
        let ok = deps.iter().all(|&d| c.orch.sched.status(d).done());
        let id = c.orch.sched.spec(node).id.clone();
        c.check.dispatched(t, node, &id, ok);
    }
}

fn finish(mut c: Cell, spec: &RunSpec, faults: Vec<Fault>) -> RunResult {
    let now = c.now;
    // The record: every event any agent published after the run's baseline (the agents' own
    // logs are the truth; the orchestrator's books are not asked).
    let complete = c.orch.record_gaps.is_empty() && c.orch.done_at.is_some();
    let mut missing = vec![];
    for (who, seqs) in &c.published {
        let base = c.orch.baseline(*who);
        let have = c.orch.record.get(who);
        let lacks: Vec<u64> = seqs
            .iter()
            .copied()
            .filter(|s| *s > base && !have.is_some_and(|h| h.contains(s)))
            .collect();
        if !lacks.is_empty() {
            missing.push(format!("{who:?} seq {lacks:?}"));
        }
    }
    c.check.record(now, complete, missing);
    let outcome = c.orch.outcome().cloned();
    let all_ok =
        (0..c.orch.sched.len()).all(|i| c.orch.sched.status(i) == protocol::NodeStatus::Succeeded);
    c.check.summary(
        now,
        outcome == Some(orchestrator::scheduler::Outcome::Succeeded),
        all_ok,
    );
    let outcome = match &outcome {
        Some(o) => format!("{o:?}"),
        None => "did not end".into(),
    };
    let mut trace: Vec<Note> = c.trace.clone();
    trace.extend(c.orch.notes.iter().cloned());
    trace.sort_by_key(|n| n.t_ms);
    let digest = c.digest ^ c.check.checks;
    let r = RunResult {
        seed: spec.seed,
        outcome,
        faults,
        violations: c.check.violations.clone(),
        checks: c.check.checks,
        virtual_s: now.as_secs_f64(),
        net: NetCounts {
            sent: c.net.sent,
            lost: c.net.lost,
            duplicated: c.net.duplicated,
            cut: c.net.cut,
        },
        trace,
        digest,
    };
    for h in c.hands.iter_mut().chain(c.dead.iter_mut()) {
        h.reap();
    }
    let _ = Activity::Idle;
    r
}
