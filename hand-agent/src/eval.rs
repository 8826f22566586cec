//! The paper's evaluation: every object of the library, N trials each, from its prescribed
//! initial configuration with fixed parameters, judged from the simulated world's state.
//!
//! A trial powers up a fresh simulated hand, homes it, opens both grippers for the arm's
//! approach, places the object, runs the object's procedure, and asks the world whether the
//! operation happened. Every trial draws seeded variation ([`Perturb::HOLDER`] by default):
//! where the holder puts the object, how it leans, how big each part came out of the mould,
//! and the servos' sensor jitter; [`Perturb::EXACT`] replays the nominal trial.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tasks::config::BackendKind;
use tasks::object::{Library, ObjectSpec};
use tasks::HandConfig;

use crate::backend::{self, AnyHand};
use crate::clock::Clock;
use crate::control::ControlError;
use crate::emulator::EmulatorThread;
use crate::sim::world::{ObjectWorld, Pads};
use crate::sim::ServoBank;

/// Seeded variation added to each trial's initial configuration (`Default`: none).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Perturb {
    /// Object placement error, uniform in a disc of this radius in the x-z plane.
    pub pose_mm: f64,
    /// Object size error: each part's diameter scaled by its own draw within +-this percent.
    pub size_pct: f64,
    /// The object's axis leans by up to +-this many degrees in the x-z plane, about its seat.
    #[serde(default)]
    pub tilt_deg: f64,
    /// Each position read of each servo is off by a whole count in [-n, n].
    #[serde(default)]
    pub noise_counts: u8,
}

impl Perturb {
    /// No variation: the nominal trial, replayed exactly (`eval --exact`).
    pub const EXACT: Perturb = Perturb {
        pose_mm: 0.0,
        size_pct: 0.0,
        tilt_deg: 0.0,
        noise_counts: 0,
    };

    /// What varies between real trials on a bench (the `eval` default), chosen as: a holder
    /// puts the object within +-0.5 mm and +-1 degree of its seat; moulded lab plastics and glass
    /// come within about +-1 % of their nominal diameter; the HLS servos' 12-bit magnetic
    /// encoders jitter by about one count.
    pub const HOLDER: Perturb = Perturb {
        pose_mm: 0.5,
        size_pct: 1.0,
        tilt_deg: 1.0,
        noise_counts: 1,
    };

    /// True if nothing varies.
    pub fn is_exact(&self) -> bool {
        *self == Perturb::EXACT
    }
}

/// Which bus the hand talks over. In a report: "sim", "pty", or "pty_wire".
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalBus {
    /// In-memory bus, virtual time.
    Sim,
    /// The emulator on a real pseudo-terminal, wall-clock time, answering at this pace.
    Pty(crate::emulator::Pace),
}

impl Serialize for EvalBus {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(match self {
            EvalBus::Sim => "sim",
            EvalBus::Pty(crate::emulator::Pace::Instant) => "pty",
            EvalBus::Pty(crate::emulator::Pace::Wire) => "pty_wire",
        })
    }
}

#[derive(Debug, Clone)]
pub struct EvalOptions {
    pub trials: usize,
    pub perturb: Perturb,
    pub seed: u64,
    pub bus: EvalBus,
    /// Only these objects (by name), if not empty.
    pub only: Vec<String>,
    /// Home every trial (true), or trust the calibration's zeros (a hand that kept power).
    pub home: bool,
    /// Trials run at once, each on its own thread (0: one per core; a pty bus runs one at a
    /// time unless told). Each trial is seeded on its own: the report does not depend on it.
    pub jobs: usize,
}

impl EvalOptions {
    /// The varied evaluation (`eval`'s defaults): the holder's variation, seed 1, the in-memory
    /// bus, homing every trial, every object, one trial per core at once.
    pub fn new(trials: usize) -> EvalOptions {
        EvalOptions {
            trials,
            perturb: Perturb::HOLDER,
            seed: 1,
            bus: EvalBus::Sim,
            only: vec![],
            home: true,
            jobs: 0,
        }
    }

    /// How many trials run at once.
    pub fn workers(&self) -> usize {
        match (self.jobs, self.bus) {
            (0, EvalBus::Sim) => std::thread::available_parallelism().map_or(1, |n| n.get()),
            (0, EvalBus::Pty(_)) => 1,
            (n, _) => n,
        }
    }
}

/// One trial's result.
#[derive(Debug, Clone, Serialize)]
pub struct TrialResult {
    pub success: bool,
    pub reasons: Vec<String>,
    /// Measurements the procedure took (e.g. cap_radius) and derived values.
    pub measured: std::collections::BTreeMap<String, f64>,
    pub sim_s: f64,
    /// The world at the end of the trial (for tests and inspection).
    #[serde(skip)]
    pub world: Option<ObjectWorld>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ObjectResult {
    pub name: String,
    pub label: String,
    pub domain: String,
    pub category: String,
    pub trials: usize,
    pub successes: usize,
    /// Distinct failure reasons with how many trials gave them.
    pub failure_reasons: Vec<(String, usize)>,
    /// Every trial: success, reasons, what the procedure measured, simulated seconds.
    pub results: Vec<TrialResult>,
}

#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub objects: Vec<ObjectResult>,
    pub total_trials: usize,
    pub total_successes: usize,
    pub wall_s: f64,
    pub sim_s: f64,
    pub perturb: Perturb,
    pub seed: u64,
    pub bus: EvalBus,
}

/// The hand's pads as the world sees them.
pub fn pads(cfg: &HandConfig) -> Pads {
    Pads {
        length_mm: cfg.spec.fingertip.length_mm,
        height_mm: cfg.spec.fingertip.height_mm,
    }
}

/// Applies seeded pose, lean and size error to an object (the sensor noise is the bank's).
pub fn perturbed(obj: &ObjectSpec, p: Perturb, rng: &mut ChaCha8Rng) -> ObjectSpec {
    let mut o = obj.clone();
    if p.pose_mm > 0.0 {
        // Uniform in a disc: radius sqrt(u) * R.
        let r = p.pose_mm * rng.random_range(0.0..1.0f64).sqrt();
        let a = rng.random_range(0.0..std::f64::consts::TAU);
        let (dx, dz) = (r * a.cos(), r * a.sin());
        for part in &mut o.parts {
            part.x_mm += dx;
            part.z_mm = [part.z_mm[0] + dz, part.z_mm[1] + dz];
        }
    }
    if p.tilt_deg > 0.0 {
        // A lean about the seat (the object frame's origin, grasp_xyz_mm[2] below the base pads):
        // each part's centre moves along x by its height above the seat times tan(lean).
        let lean = rng
            .random_range(-p.tilt_deg..=p.tilt_deg)
            .to_radians()
            .tan();
        let seat_z = -o.approach.grasp_xyz_mm[2];
        for part in &mut o.parts {
            let zc = 0.5 * (part.z_mm[0] + part.z_mm[1]);
            part.x_mm += (zc - seat_z) * lean;
        }
    }
    if p.size_pct > 0.0 {
        for part in &mut o.parts {
            part.diameter_mm *= 1.0 + rng.random_range(-1.0..1.0f64) * p.size_pct / 100.0;
        }
    }
    o
}

/// Why a trial could not even start (the harness, not the hand).
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Control(#[from] ControlError),
    #[error(transparent)]
    Emulator(#[from] crate::emulator::EmulatorError),
    #[error(transparent)]
    Config(#[from] tasks::ConfigError),
    #[error("{0}")]
    Harness(String),
}

struct Rig {
    hand: AnyHand,
    bank: Arc<Mutex<ServoBank>>,
    _emu: Option<EmulatorThread>,
}

/// A number for each pty a trial opens: trials run at once never share one.
fn next_pty() -> u64 {
    static N: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    N.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}

fn rig(cfg: &HandConfig, bus: EvalBus, tag: &str, noise: (u8, u64)) -> Result<Rig, EvalError> {
    let cal = backend::calibration(cfg)?;
    let mut bank = backend::sim_bank(cfg, cal.as_ref());
    bank.set_sensor_noise(noise.0, noise.1);
    match bus {
        EvalBus::Sim => {
            let bank = Arc::new(Mutex::new(bank));
            let hand = backend::connect_sim(cfg, bank.clone())?;
            Ok(Rig {
                hand,
                bank,
                _emu: None,
            })
        }
        EvalBus::Pty(pace) => {
            let link: PathBuf = std::env::temp_dir().join(format!(
                "eval-{}-{tag}-{}.pty",
                std::process::id(),
                next_pty()
            ));
            let emu = EmulatorThread::spawn_paced(&link, bank, pace)?;
            let hand = backend::connect_serial(cfg, &link, BackendKind::Emulated)?;
            Ok(Rig {
                hand,
                bank: emu.bank.clone(),
                _emu: Some(emu),
            })
        }
    }
}

/// Runs one trial of `obj` (already perturbed) with exact sensors.
pub fn run_trial(
    cfg: &HandConfig,
    lib: &Library,
    obj: &ObjectSpec,
    bus: EvalBus,
    home: bool,
) -> Result<TrialResult, EvalError> {
    run_trial_with(cfg, lib, obj, bus, home, (0, 0))
}

/// Runs one trial of `obj` (already perturbed); `noise` is the sensors' (counts, seed).
pub fn run_trial_with(
    cfg: &HandConfig,
    lib: &Library,
    obj: &ObjectSpec,
    bus: EvalBus,
    home: bool,
    noise: (u8, u64),
) -> Result<TrialResult, EvalError> {
    let proc = lib.procedures.get(&obj.procedure).ok_or_else(|| {
        EvalError::Harness(format!(
            "object `{}` names procedure `{}`, which the library does not have",
            obj.name, obj.procedure
        ))
    })?;
    let mut rig = rig(cfg, bus, &obj.name, noise)?;
    let hand = &mut rig.hand;
    let t0 = hand.clock().now();
    let mut reasons = vec![];
    let mut measured = Default::default();
    let cal = backend::calibration(cfg)?;
    let setup = (|| -> Result<(), ControlError> {
        match (&cal, home) {
            (Some(c), false) => hand.set_zero(c.zero_counts),
            _ => {
                hand.home()?;
            }
        }
        // The arm's approach: both grippers wide open, then the object is between them.
        let s = hand.spec().clone();
        hand.execute(&crate::control::approach_moves(&s))?;
        Ok(())
    })();
    match setup {
        Err(e) => reasons.push(format!("setup: {e}")),
        Ok(()) => {
            rig.bank
                .lock()
                .expect("bank")
                .place_object(cfg.spec.first_id, ObjectWorld::new(obj.clone(), pads(cfg)));
            let out = crate::procedure::run(hand, proc, obj);
            measured = out.measured.values;
            if let Some(e) = out.error {
                reasons.push(format!("procedure stopped: {e}"));
            }
            // Keep holding a moment: a grasp that only lasts while moving is not a grasp.
            if let Err(e) = hand.hold(Duration::from_millis(500)) {
                reasons.push(format!("hold: {e}"));
            }
        }
    }
    let sim_s = (hand.clock().now() - t0).as_secs_f64();
    let world = rig
        .bank
        .lock()
        .expect("bank")
        .world(cfg.spec.first_id)
        .cloned();
    let judged = world
        .as_ref()
        .map(|w| w.judge())
        .unwrap_or_else(|| vec!["object never placed".into()]);
    let success = judged.is_empty();
    // The world decides; the procedure's own errors are context for a failure.
    let mut all = judged;
    if !success {
        all.extend(reasons);
    }
    Ok(TrialResult {
        success,
        reasons: all,
        measured,
        sim_s,
        world,
    })
}

fn object_seed(seed: u64, name: &str, trial: usize) -> u64 {
    // FNV-1a of the name, so each object's sequence does not depend on the others.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    seed ^ h ^ (trial as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

/// Runs the evaluation.
pub fn evaluate(
    cfg: &HandConfig,
    lib: &Library,
    opt: &EvalOptions,
) -> Result<EvalReport, EvalError> {
    let wall = Instant::now();
    let mut objects = vec![];
    let mut sim_s = 0.0;
    let chosen: Vec<_> = lib
        .objects
        .iter()
        .filter(|o| opt.only.is_empty() || opt.only.contains(&o.name))
        .collect();
    let bar = crate::progress::bar((chosen.len() * opt.trials) as u64, "evaluation");
    // Every (object, trial) is independent and seeded on its own: workers take the next one,
    // and the results are put back in order.
    let work: Vec<(usize, usize)> = (0..chosen.len())
        .flat_map(|o| (0..opt.trials).map(move |t| (o, t)))
        .collect();
    let slots: Vec<Mutex<Option<Result<TrialResult, EvalError>>>> =
        work.iter().map(|_| Mutex::new(None)).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let trial = |k: usize| {
        let (o, t) = work[k];
        let obj = chosen[o];
        let seed = object_seed(opt.seed, &obj.name, t);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let perturbed_obj = perturbed(obj, opt.perturb, &mut rng);
        let noise = (opt.perturb.noise_counts, seed);
        let r = run_trial_with(cfg, lib, &perturbed_obj, opt.bus, opt.home, noise);
        bar.inc(1);
        r
    };
    std::thread::scope(|sc| {
        for _ in 0..opt.workers().clamp(1, work.len().max(1)) {
            sc.spawn(|| loop {
                let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if k >= work.len() {
                    return;
                }
                let r = trial(k);
                *slots[k].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
            });
        }
    });
    let mut all = slots
        .into_iter()
        .map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner()));
    for obj in chosen.iter() {
        let mut results = vec![];
        for _ in 0..opt.trials {
            let r = all.next().flatten().ok_or_else(|| {
                EvalError::Harness("a trial's worker ended without a result".into())
            })??;
            sim_s += r.sim_s;
            results.push(r);
        }
        let mut reasons: Vec<(String, usize)> = vec![];
        for r in results.iter().filter(|r| !r.success) {
            let key = r.reasons.first().cloned().unwrap_or_default();
            match reasons.iter_mut().find(|(k, _)| *k == key) {
                Some((_, n)) => *n += 1,
                None => reasons.push((key, 1)),
            }
        }
        objects.push(ObjectResult {
            name: obj.name.clone(),
            label: obj.label.clone(),
            domain: obj.domain.label().to_string(),
            category: obj.category.label().to_string(),
            trials: results.len(),
            successes: results.iter().filter(|r| r.success).count(),
            failure_reasons: reasons,
            results,
        });
    }
    bar.finish_and_clear();
    Ok(EvalReport {
        total_trials: objects.iter().map(|o| o.trials).sum(),
        total_successes: objects.iter().map(|o| o.successes).sum(),
        objects,
        wall_s: wall.elapsed().as_secs_f64(),
        sim_s,
        perturb: opt.perturb,
        seed: opt.seed,
        bus: opt.bus,
    })
}

/// What varied between trials, in words.
pub fn describe(p: &Perturb) -> String {
    if p.is_exact() {
        return "exact replay (nothing varies between trials)".into();
    }
    format!(
        "varied trials: pose +-{} mm, lean +-{} deg, size +-{} %, sensor +-{} count",
        p.pose_mm, p.tilt_deg, p.size_pct, p.noise_counts
    )
}

/// The report as a table laid out like the paper's Table I.
pub fn table(r: &EvalReport) -> String {
    let mut s = format!(
        "{:<12} {:<14} {:<34} {:>9}\n",
        "Domain", "Category", "Object", "Success"
    );
    s.push_str(&"-".repeat(72));
    s.push('\n');
    let (mut last_d, mut last_c) = (String::new(), String::new());
    for o in &r.objects {
        let d = if o.domain != last_d {
            o.domain.as_str()
        } else {
            ""
        };
        let c = if o.domain != last_d || o.category != last_c {
            o.category.as_str()
        } else {
            ""
        };
        s.push_str(&format!(
            "{:<12} {:<14} {:<34} {:>4}/{:<4}\n",
            d, c, o.label, o.successes, o.trials
        ));
        for (why, n) in &o.failure_reasons {
            s.push_str(&format!("{:<28}   {n} x {why}\n", ""));
        }
        last_d = o.domain.clone();
        last_c = o.category.clone();
    }
    s.push_str(&"-".repeat(72));
    s.push('\n');
    s.push_str(&format!(
        "{:<62} {:>4}/{:<4}\n",
        "Total", r.total_successes, r.total_trials
    ));
    s.push_str(&format!(
        "wall {:.2} s, simulated {:.1} s ({:.0}x real time), bus {:?}, {}, seed {}\n",
        r.wall_s,
        r.sim_s,
        r.sim_s / r.wall_s.max(1e-9),
        r.bus,
        describe(&r.perturb),
        r.seed
    ));
    s
}
