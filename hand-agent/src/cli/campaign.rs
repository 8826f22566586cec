//! Fault campaigns run in one process on the simulated hand (virtual time, seeded):
//!
//! - **R6**: an e-stop at a random moment of a procedure. The agent's own [`Supervisor`] takes
//!   it; the hand writes the hold in that tick. Measured: hand time from arrival to the tick that
//!   wrote the hold, whether any goal register changed afterwards (it must not), whether a motion
//!   command is refused until reset, whether any jaw opened, and how far any *free* joint (one
//!   that no object pushed back on at arrival) travelled after arrival, all from the servos'
//!   physics, not from the controller. A second case ([`R6Case::Closing`]) makes the e-stop
//!   arrive while a jaw closes through free space.
//! - **R4**: a servo fault injected mid-procedure (overload latch, overheat, silence, input
//!   voltage) on a random joint. Measured: ticks from injection to the typed fault, goal writes
//!   to the faulted servo afterwards (must be 0), and whether the other joints held.

use std::any::Any;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use protocol::{Command, EStop, ProcedureRequest, ToAgent, VERSION};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tasks::object::Library;
use tasks::{HandConfig, JOINT_COUNT};

use agent_runtime::supervisor::{Action, HomingPhase, Input, Settings, Supervisor};
use hand_agent::backend::{self, AnyHand};
use hand_agent::control::{ControlError, Monitor, Snapshot, Verdict};
use hand_agent::request::execute_procedure;
use hand_agent::sim::ServoBank;

/// A monitor that delivers one scripted input at a hand time.
struct Script {
    sup: Supervisor,
    at: Duration,
    /// What to do when the time comes: an e-stop to the supervisor, or a fault into the bank.
    kind: Inject,
    bank: Arc<Mutex<ServoBank>>,
    first_id: u8,
    /// Hand time of the tick that acted on it.
    acted: Option<Duration>,
    ticks_after: u64,
    /// Each joint's position at arrival (from the physics) and whether it was free then.
    at_arrival: Option<([f64; JOINT_COUNT], [bool; JOINT_COUNT])>,
    /// The largest distance of a free joint from its position at arrival, so far (mm).
    free_travel_mm: f64,
    /// The joint that travelled it.
    free_travel_joint: Option<usize>,
    /// The jaws' positions at the previous tick (for [`Inject::EStopClosing`]).
    last_jaws: Option<[f64; 2]>,
    /// For [`Inject::EStopClosing`]: the e-stop arrives this long after the tick that saw a
    /// jaw closing through free space (drawn within a tick).
    offset: Duration,
    /// The moment of arrival is known (always for [`Inject::EStop`]).
    armed: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Inject {
    EStop,
    /// An e-stop at the first tick from `at` on at which a jaw closes through free space.
    EStopClosing,
    Fault(ServoFault, usize),
}

/// Which moments R6 draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum R6Case {
    /// Any moment of the procedure.
    Any,
    /// A moment at which a jaw is closing through free space (nothing between its pads yet).
    Closing,
}

/// Every servo's physics: position (mm), velocity (mm/s), whether an object (a part, a
/// mechanism's stop, a fixture) pushes back on it.
fn physics(bank: &Arc<Mutex<ServoBank>>, first: u8) -> [(f64, f64, bool); JOINT_COUNT] {
    let b = bank.lock().unwrap_or_else(|e| e.into_inner());
    std::array::from_fn(|j| {
        b.servo(first + j as u8).map_or((0.0, 0.0, false), |s| {
            let st = &s.joint.state;
            let pressed = matches!(
                st.held.barrier,
                Some((k, _)) if k != hand_agent::sim::physics::BarrierKind::Travel
            );
            (st.x_mm, st.v_mm_s, pressed)
        })
    })
}

impl Script {
    /// After arrival: the free joints' travel so far.
    fn track(&mut self) {
        let Some((x0, free)) = self.at_arrival else {
            return;
        };
        let now = physics(&self.bank, self.first_id);
        for j in (0..JOINT_COUNT).filter(|&j| free[j]) {
            let d = (now[j].0 - x0[j]).abs();
            if d > self.free_travel_mm {
                self.free_travel_mm = d;
                self.free_travel_joint = Some(j);
            }
        }
    }

    /// Whether a jaw closes through free space now (for [`Inject::EStopClosing`]).
    fn jaw_closing_free(&mut self, snap: &Snapshot) -> bool {
        let Some(q) = snap.q_mm else { return false };
        let jaws = [q[0], q[4]];
        let before = self.last_jaws.replace(jaws);
        let p = physics(&self.bank, self.first_id);
        let tick = 1.0 / 50.0;
        before.is_some_and(|b| {
            (0..2).any(|k| {
                let j = [0usize, 4][k];
                // Closing faster than 2 mm/s, nothing between the pads pushing back.
                (b[k] - jaws[k]) / tick > 2.0 && !p[j].2 && !snap.contact[j]
            })
        })
    }
}

/// The servo faults R4 injects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServoFault {
    Overload,
    Overheat,
    Silent,
    Voltage,
}

impl Monitor for Script {
    fn after_read(&mut self, snap: &Snapshot) -> Verdict {
        if self.acted.is_some() {
            self.ticks_after += 1;
            self.track();
            return Verdict::Continue;
        }
        if snap.t < self.at {
            return Verdict::Continue;
        }
        if !self.armed {
            // A jaw closing through free space: the e-stop arrives within the next tick.
            if self.jaw_closing_free(snap) {
                self.at = snap.t + self.offset;
                self.armed = true;
            }
            return Verdict::Continue;
        }
        // The e-stop arrived at `at`, between the last read and this one (the wait between
        // ticks ended early for it): the positions at arrival are the physics' now less what
        // each joint moved since, at its present velocity.
        let back = (snap.t.saturating_sub(self.at)).as_secs_f64();
        let p = physics(&self.bank, self.first_id);
        self.at_arrival = Some((
            std::array::from_fn(|j| p[j].0 - p[j].1 * back),
            std::array::from_fn(|j| !p[j].2),
        ));
        self.track();
        self.acted = Some(snap.t);
        match self.kind {
            Inject::EStop | Inject::EStopClosing => {
                let acts = self.sup.handle(
                    Input::EStop(EStop {
                        version: VERSION,
                        reason: "campaign".into(),
                        by: None,
                    }),
                    snap.t,
                );
                match acts.into_iter().find_map(|a| match a {
                    Action::Hold(w) => Some(w),
                    _ => None,
                }) {
                    Some(w) => Verdict::Stop(w),
                    None => Verdict::Continue,
                }
            }
            Inject::Fault(f, j) => {
                let mut b = self.bank.lock().unwrap_or_else(|e| e.into_inner());
                if let Some(s) = b.servo_mut(self.first_id + j as u8) {
                    match f {
                        ServoFault::Overload => s.trip_overload(),
                        ServoFault::Overheat => s.heat_to(200.0),
                        ServoFault::Silent => s.silent = true,
                        ServoFault::Voltage => s.injected |= feetech::Faults::VOLTAGE,
                    }
                }
                Verdict::Continue
            }
        }
    }
    fn urgent(&mut self, now: Duration) -> bool {
        // An e-stop reaches the agent's mailbox at `at`; its control thread sees it then.
        matches!(self.kind, Inject::EStop | Inject::EStopClosing)
            && self.armed
            && self.acted.is_none()
            && now >= self.at
    }

    fn as_any(&mut self) -> &mut dyn Any {
        self
    }
}

fn goals(bank: &Arc<Mutex<ServoBank>>, first: u8) -> [[u8; 2]; JOINT_COUNT] {
    let b = bank.lock().unwrap_or_else(|e| e.into_inner());
    std::array::from_fn(|j| {
        let r = &b.servo(first + j as u8).map(|s| s.regs).unwrap_or([0; 72]);
        let g = feetech::table::addr::GOAL_POSITION as usize;
        [r[g], r[g + 1]]
    })
}

fn jaw_mm(bank: &Arc<Mutex<ServoBank>>, first: u8) -> [f64; 2] {
    let b = bank.lock().unwrap_or_else(|e| e.into_inner());
    [0u8, 4].map(|j| b.servo(first + j).map_or(0.0, |s| s.joint.state.x_mm))
}

/// One homed simulated hand with the object's procedure ready.
fn setup(cfg: &HandConfig) -> anyhow::Result<(AnyHand, Arc<Mutex<ServoBank>>)> {
    let cal = backend::calibration(cfg)?;
    let bank = Arc::new(Mutex::new(backend::sim_bank(cfg, cal.as_ref())));
    let mut hand = backend::connect_sim(cfg, bank.clone())?;
    hand.home()?;
    Ok((hand, bank))
}

fn settings() -> Settings {
    Settings::new("hand", "left", Duration::from_millis(300))
}

/// R6 figures.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct R6 {
    pub trials: usize,
    /// Hand ms from arrival to the tick that wrote the hold, sorted.
    pub latency_ms: Vec<f64>,
    pub tick_ms: f64,
    /// Trials where a goal register changed after the hold was written.
    pub goal_changed_after: usize,
    /// Trials where a motion command was accepted while latched.
    pub accepted_while_latched: usize,
    /// Trials where a jaw opened by more than 0.2 mm after the e-stop.
    pub jaw_opened: usize,
    /// Trials where the world held the object before and not after.
    pub released: usize,
    /// Which moments were drawn.
    pub case: Option<R6Case>,
    /// Per trial, the largest travel of any free joint after arrival (mm), sorted.
    pub free_travel_mm: Vec<f64>,
    /// The joint of the largest of them.
    pub free_travel_joint: Option<usize>,
    /// Trials whose e-stop arrived while a jaw was closing through free space.
    pub while_closing: usize,
}

/// R6: `trials` e-stops at seeded random moments of the tube-opening procedure (with
/// [`R6Case::Closing`], the first moment from there on at which a jaw closes through free space).
pub fn r6(
    cfg: &HandConfig,
    lib: &Library,
    trials: usize,
    seed: u64,
    case: R6Case,
) -> anyhow::Result<R6> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let req = ProcedureRequest {
        object: "centrifuge_tube_50ml".into(),
        ..Default::default()
    };
    // How long the procedure takes, to draw arrival times within it.
    let (mut h, b) = setup(cfg)?;
    let t0 = hand_agent::clock::Clock::now(h.clock());
    execute_procedure(&mut h, Some(&b), cfg, lib, &req, &mut |_, _| {})?;
    let span = (hand_agent::clock::Clock::now(h.clock()) - t0).as_secs_f64();
    let tick = 1.0 / cfg.spec.control.rate_hz;
    let mut r = R6 {
        trials,
        tick_ms: tick * 1000.0,
        case: Some(case),
        ..Default::default()
    };
    let mut worst = 0.0;
    let first = cfg.spec.first_id;
    let bar = hand_agent::progress::bar(trials as u64, "R6 e-stops");
    for _ in 0..trials {
        bar.inc(1);
        let (mut hand, bank) = setup(cfg)?;
        let start = hand_agent::clock::Clock::now(hand.clock());
        // Arrival between two ticks, anywhere in the procedure.
        let at = start + Duration::from_secs_f64(rng.random_range(0.0..span));
        let mut sup = Supervisor::new(settings());
        sup.handle(Input::Homing(HomingPhase::Done), at);
        sup.handle(
            Input::Command(ToAgent {
                version: VERSION,
                id: "job".into(),
                run: Some("campaign".into()),
                token: None,
                run_secret: None,
                force: false,
                command: Command::RunProcedure(req.clone()),
            }),
            start,
        );
        hand.set_monitor(Box::new(Script {
            sup,
            at,
            kind: match case {
                R6Case::Any => Inject::EStop,
                R6Case::Closing => Inject::EStopClosing,
            },
            bank: bank.clone(),
            first_id: first,
            acted: None,
            ticks_after: 0,
            at_arrival: None,
            free_travel_mm: 0.0,
            free_travel_joint: None,
            last_jaws: None,
            offset: Duration::from_secs_f64(rng.random_range(0.0..tick)),
            armed: case == R6Case::Any,
        }));
        let res = execute_procedure(&mut hand, Some(&bank), cfg, lib, &req, &mut |_, _| {});
        let held_before = {
            let b = bank.lock().unwrap_or_else(|e| e.into_inner());
            b.world(first).is_some_and(|w| w.lifted && !w.dropped)
        };
        let stopped = matches!(
            res.as_ref().err().and_then(|e| e.control()),
            Some(ControlError::Aborted(_))
        );
        let now = hand_agent::clock::Clock::now(hand.clock());
        let script = hand.monitor_mut::<Script>().expect("installed");
        let (acted, arrived) = (script.acted, script.at);
        if let (true, Some(acted)) = (stopped, acted) {
            r.latency_ms.push((acted - arrived).as_secs_f64() * 1000.0);
        } else {
            // It finished before the arrival (drawn at the very end): not an e-stop trial.
            r.trials -= 1;
            continue;
        }
        // Latched: a motion command is refused.
        let acts = script.sup.handle(
            Input::JobEnded(agent_runtime::supervisor::JobEnd::Stopped),
            now,
        );
        drop(acts);
        let acts = script.sup.handle(
            Input::Command(ToAgent {
                version: VERSION,
                id: "again".into(),
                run: Some("campaign-2".into()),
                token: None,
                run_secret: None,
                force: false,
                command: Command::RunProcedure(req.clone()),
            }),
            now,
        );
        if acts
            .iter()
            .any(|a| matches!(a, Action::Reply { result: Ok(()), .. }))
        {
            r.accepted_while_latched += 1;
        }
        let g0 = goals(&bank, first);
        let j0 = jaw_mm(&bank, first);
        hand.hold(Duration::from_secs(1))?;
        if goals(&bank, first) != g0 {
            r.goal_changed_after += 1;
        }
        let j1 = jaw_mm(&bank, first);
        if (0..2).any(|k| j1[k] - j0[k] > 0.2) {
            r.jaw_opened += 1;
        }
        let held_after = {
            let b = bank.lock().unwrap_or_else(|e| e.into_inner());
            b.world(first).is_some_and(|w| w.lifted && !w.dropped)
        };
        if held_before && !held_after {
            r.released += 1;
        }
        let script = hand.monitor_mut::<Script>().expect("installed");
        if script.kind == Inject::EStopClosing {
            r.while_closing += 1;
        }
        r.free_travel_mm.push(script.free_travel_mm);
        if script.free_travel_mm > worst {
            worst = script.free_travel_mm;
            r.free_travel_joint = script.free_travel_joint;
        }
    }
    r.latency_ms.sort_by(f64::total_cmp);
    r.free_travel_mm.sort_by(f64::total_cmp);
    Ok(r)
}

/// One R4 row.
#[derive(Debug, Clone, serde::Serialize)]
pub struct R4Row {
    pub fault: String,
    pub trials: usize,
    /// Trials whose first error was the typed fault naming the injected joint.
    pub typed: usize,
    /// Worst ticks from injection to the error.
    pub max_ticks: u64,
    /// Goal writes to the faulted servo after the fault, summed over trials.
    pub goal_writes_after: u64,
    /// Trials where another joint's goal changed afterwards (it must hold).
    pub others_moved: usize,
    /// Trials where a jaw other than the faulted one opened more than 0.2 mm.
    pub jaw_opened: usize,
}

/// R4: each servo fault on seeded random joints at seeded random moments of the procedure.
pub fn r4(cfg: &HandConfig, lib: &Library, trials: usize, seed: u64) -> anyhow::Result<Vec<R4Row>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let req = ProcedureRequest {
        object: "centrifuge_tube_50ml".into(),
        ..Default::default()
    };
    let first = cfg.spec.first_id;
    let mut rows = vec![];
    let bar = hand_agent::progress::bar(4 * trials as u64, "R4 faults");
    for f in [
        ServoFault::Overload,
        ServoFault::Overheat,
        ServoFault::Silent,
        ServoFault::Voltage,
    ] {
        let mut row = R4Row {
            fault: format!("{f:?}").to_lowercase(),
            trials,
            typed: 0,
            max_ticks: 0,
            goal_writes_after: 0,
            others_moved: 0,
            jaw_opened: 0,
        };
        for _ in 0..trials {
            bar.inc(1);
            let (mut hand, bank) = setup(cfg)?;
            let start = hand_agent::clock::Clock::now(hand.clock());
            let at = start + Duration::from_secs_f64(rng.random_range(0.5..6.0));
            let joint = rng.random_range(0..JOINT_COUNT);
            hand.set_monitor(Box::new(Script {
                sup: Supervisor::new(settings()),
                at,
                kind: Inject::Fault(f, joint),
                bank: bank.clone(),
                first_id: first,
                acted: None,
                ticks_after: 0,
                at_arrival: None,
                free_travel_mm: 0.0,
                free_travel_joint: None,
                last_jaws: None,
                offset: Duration::ZERO,
                armed: true,
            }));
            let res = execute_procedure(&mut hand, Some(&bank), cfg, lib, &req, &mut |_, _| {});
            let ticks = hand.monitor_mut::<Script>().map_or(0, |s| s.ticks_after);
            let named = match res.as_ref().err().and_then(|e| e.control()) {
                Some(ControlError::ServoFault { joint: j, .. })
                | Some(ControlError::ServoSilent { joint: j, .. }) => *j == joint,
                _ => false,
            };
            if named {
                row.typed += 1;
            }
            row.max_ticks = row.max_ticks.max(ticks);
            let writes0 = bank
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .servo(first + joint as u8)
                .map_or(0, |s| s.goal_writes);
            let g0 = goals(&bank, first);
            let j0 = jaw_mm(&bank, first);
            // The agent ticks on with the servo disabled.
            for _ in 0..50 {
                let _ = hand.tick();
            }
            let b = bank.lock().unwrap_or_else(|e| e.into_inner());
            row.goal_writes_after +=
                b.servo(first + joint as u8).map_or(0, |s| s.goal_writes) - writes0;
            drop(b);
            let g1 = goals(&bank, first);
            if (0..JOINT_COUNT).any(|j| j != joint && g1[j] != g0[j]) {
                row.others_moved += 1;
            }
            let j1 = jaw_mm(&bank, first);
            let jaws = [0usize, 4];
            if (0..2).any(|k| jaws[k] != joint && j1[k] - j0[k] > 0.2) {
                row.jaw_opened += 1;
            }
        }
        rows.push(row);
    }
    Ok(rows)
}

pub use tasks::stats::percentile;
