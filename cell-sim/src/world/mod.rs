//! One simulated run of the whole cell on one virtual clock: the orchestrator, every hand and arm
//! agent, the network between them, the operators and a rogue peer, each fault at its time, and
//! the invariants checked at every step. Everything it draws comes from the run's seed, in an
//! order that does not depend on the machine: a run is a function of its seed and its faults.
//!
//! Here: the cell, its start and its step (everything due at one instant, in a fixed order), the
//! run's end. `deliver`: packets to processes, their replies and control steps; `inject`:
//! faults, operators and the rogue peer.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use protocol::{self, RunAction, RunControl, RunPhase};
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

mod deliver;
mod inject;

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
}

/// How the agents are supervised: the setup's deadman, and the run's bug.
fn supervision(setup: &Setup, bug: Option<crate::Bug>) -> crate::Supervision {
    crate::Supervision {
        deadman: setup.deadman,
        bug,
    }
}

/// The network a run's seed draws: clean for `--mix none`, else a base delay, jitter, and loss
/// and duplication half the time each.
fn draw_net(mix: Mix, fault_rng: &mut ChaCha8Rng) -> NetSpec {
    match mix {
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
    }
}

/// A run's cell at virtual time zero: its faults drawn (or given), its network, the
/// orchestrator and every agent process started.
fn start<'a>(setup: &'a Setup, spec: &RunSpec) -> Cell<'a> {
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
    let net_spec = draw_net(spec.mix, &mut fault_rng);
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
    Cell {
        setup,
        now: Duration::ZERO,
        net: Net::new(net_spec, net_rng),
        orch,
        hands,
        dead: vec![],
        arms,
        rng,
        faults,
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
    }
}

/// Runs one seeded run to its end (or its deadline).
pub fn run(setup: &Setup, spec: &RunSpec) -> RunResult {
    let mut c = start(setup, spec);
    let faults = c.faults.clone();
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
        c.step(t);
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

impl Cell<'_> {
    /// Everything due at virtual time `t`, in a fixed order: the faults, what was scheduled for
    /// later, the packets, the orchestrator's tick, the arms' and the hands' control loops; then
    /// the dispatch rule.
    fn step(&mut self, t: Duration) {
        self.now = t;
        while self
            .faults
            .get(self.next_fault)
            .is_some_and(|f| Duration::from_millis(f.at_ms) <= self.now)
        {
            let f = self.faults[self.next_fault].clone();
            self.next_fault += 1;
            self.fault(f);
        }
        while let Some(k) = self
            .later
            .keys()
            .next()
            .copied()
            .filter(|k| k.0 <= self.now)
        {
            if let Some(w) = self.later.remove(&k) {
                self.later_due(w);
            }
        }
        while let Some(p) = self.net.pop_due(self.now) {
            self.deliver(p);
        }
        if self.orch.wake().is_some_and(|w| w <= self.now) {
            self.orch.tick(self.now);
            self.send_out();
        }
        for a in 0..self.arms.len() {
            if self.arms[a].wake().is_some_and(|w| w <= self.now) {
                self.step_arm(a);
            }
        }
        for h in 0..self.hands.len() {
            if self.hands[h].wake().is_some_and(|w| w <= self.now) {
                self.step_hand(h);
            }
        }
        check_dispatches(self);
    }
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
    r
}
