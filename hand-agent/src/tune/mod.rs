//! `hand-agent tune --object NAME`: finds an object's procedure parameters in simulation.
//!
//! It starts from the category's neutral [`template`] (never from the shipped file's values),
//! places the separations from the object's geometry, and runs a pattern [`search`] over the
//! parameters the template names, each within its kind's range and the hand's limits. Every
//! candidate is scored on the same seeded perturbed trials (placement, size, lean, sensor
//! noise; default ±2 mm, ±5 %): success rate first, then the mean margin by which the world's
//! criteria were met. A candidate that fails its first trials while the best one does not is
//! dropped early. The result is checked on fresh seeds the search never saw, and failures are
//! reported with the world's causes (the binding one first). A budget of trials bounds it.

pub mod search;
pub mod template;
pub mod write;

use std::collections::BTreeMap;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tasks::object::{Criterion, Library, Mechanism, ObjectSpec, Quantity};
use tasks::HandConfig;

use crate::eval::{perturbed, run_trial_with, EvalBus, EvalError, Perturb, TrialResult};
use crate::sim::world::ObjectWorld;
use search::{Score, Search};
use template::{Template, TemplateError};

/// How hard to look.
#[derive(Debug, Clone, Copy)]
pub struct TuneOptions {
    pub perturb: Perturb,
    /// Trials per candidate (and for the final check on fresh seeds).
    pub trials: usize,
    /// Simulated trials the search may spend in all (the final check not counted).
    pub budget: usize,
    pub seed: u64,
    /// Worker threads for a candidate's trials.
    pub threads: usize,
    /// Place the grasp height from the geometry where the template names the part the base
    /// pads hold (setup keeps the grasp the live object file has: its trials run that file).
    pub place_grasp: bool,
}

impl Default for TuneOptions {
    fn default() -> Self {
        TuneOptions {
            perturb: Perturb {
                pose_mm: 2.0,
                size_pct: 5.0,
                ..Perturb::HOLDER
            },
            trials: 10,
            budget: 1500,
            seed: 1,
            threads: 2,
            place_grasp: true,
        }
    }
}

/// What the tuner found.
#[derive(Debug, Clone, Serialize)]
pub struct TuneReport {
    pub object: String,
    pub procedure: String,
    pub template: String,
    pub start: BTreeMap<String, f64>,
    pub params: BTreeMap<String, f64>,
    /// How far the grasp raised the object in the hand (mm; 0: the file's grasp).
    pub grasp_shift_mm: f64,
    /// The best candidate's score on the search's seeds.
    pub search_successes: usize,
    pub search_trials: usize,
    pub margin: f64,
    /// The check on fresh seeds.
    pub check_successes: usize,
    pub check_trials: usize,
    /// Simulated trials spent: the search's, then the check's.
    pub trials_spent: usize,
    pub candidates: usize,
    pub wall_s: f64,
    /// Why it stopped: settled, or the budget ran out.
    pub settled: bool,
    /// The world's causes of the best candidate's failed trials, most frequent first.
    pub causes: Vec<(String, usize)>,
}

impl TuneReport {
    /// Succeeded in at least 9 of 10 on fresh seeds.
    pub fn good(&self) -> bool {
        self.check_successes * 10 >= self.check_trials * 9 && self.check_trials > 0
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    #[error("no object named `{0}`")]
    NoObject(String),
    #[error(transparent)]
    Template(#[from] TemplateError),
    #[error(transparent)]
    Eval(#[from] EvalError),
    #[error("{0}")]
    Invalid(String),
}

/// How far one criterion was met (positive) or missed (negative), relative to its bound. A
/// part that came off counts by how far past freeing it was driven: a thread by its spare
/// turns over its engaged turns, a press fit by its travel past the release point.
fn slack(c: &Criterion, w: &ObjectWorld) -> f64 {
    let Some(v) = w.quantity(&c.part, c.quantity) else {
        return -1.0;
    };
    let Ok((min, max)) = c.bounds(&w.spec.figures) else {
        return -1.0;
    };
    if c.quantity == Quantity::Detached && min.is_some_and(|m| m > 0.0) {
        let Some(i) = w.spec.parts.iter().position(|p| p.name == c.part) else {
            return -1.0;
        };
        let st = &w.parts[i];
        if !st.detached {
            // Graded, so the search can tell a near miss: the share of the way to freeing it.
            return match w.spec.parts[i].mechanism {
                Some(Mechanism::Thread { engaged_turns, .. }) if engaged_turns > 0.0 => {
                    (st.turns / engaged_turns - 1.0).clamp(-1.0, 0.0) - 1e-3
                }
                Some(Mechanism::Linear {
                    release_mm: Some(r),
                    ..
                }) if r.abs() > 0.0 => (st.max_disp_mm / r - 1.0).clamp(-1.0, 0.0) - 1e-3,
                _ => -1.0,
            };
        }
        return match w.spec.parts[i].mechanism {
            Some(Mechanism::Thread { engaged_turns, .. }) if engaged_turns > 0.0 => {
                (st.spare_turns / engaged_turns).min(1.0)
            }
            Some(Mechanism::Linear {
                release_mm: Some(r),
                ..
            }) if r.abs() > 0.0 => ((st.max_disp_mm - r) / r.abs()).clamp(0.0, 1.0),
            _ => 0.0,
        };
    }
    let scale = |b: f64| match c.quantity {
        Quantity::Detached => 1.0,
        _ => b.abs().max(1.0),
    };
    let lo = min.map(|m| (v - m) / scale(m));
    let hi = max.map(|m| (m - v) / scale(m));
    match (lo, hi) {
        (Some(a), Some(b)) => a.min(b),
        (Some(a), None) | (None, Some(a)) => a,
        (None, None) => -1.0,
    }
    .clamp(-1.0, 1.0)
}

/// A trial's margin in [-2, 1]: when every criterion is met, the tightest one's slack; when
/// not, the criteria's mean slack less 1 (so a failure ranks below any success but still says
/// which failure came closer); -2 if the object was never lifted or was dropped.
fn margin(t: &TrialResult) -> f64 {
    let Some(w) = &t.world else { return -2.0 };
    if !w.lifted || w.dropped {
        return -2.0;
    }
    let s: Vec<f64> = w.spec.success.iter().map(|c| slack(c, w)).collect();
    if s.iter().all(|v| *v >= 0.0) {
        s.iter().copied().fold(1.0, f64::min)
    } else {
        s.iter().sum::<f64>() / s.len().max(1) as f64 - 1.0
    }
}

fn seed_of(base: u64, k: usize) -> u64 {
    base ^ (k as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15)
}

/// Runs trials `ks` of `obj` across `threads` workers.
fn trials(
    cfg: &HandConfig,
    lib: &Library,
    obj: &ObjectSpec,
    opt: &TuneOptions,
    base: u64,
    ks: std::ops::Range<usize>,
) -> Result<Vec<TrialResult>, EvalError> {
    let run = |k: usize| -> Result<TrialResult, EvalError> {
        let seed = seed_of(base, k);
        let o = perturbed(obj, opt.perturb, &mut ChaCha8Rng::seed_from_u64(seed));
        run_trial_with(
            cfg,
            lib,
            &o,
            EvalBus::Sim,
            true,
            (opt.perturb.noise_counts, seed),
        )
    };
    let ks: Vec<usize> = ks.collect();
    let threads = opt.threads.clamp(1, ks.len().max(1));
    if threads == 1 {
        return ks.into_iter().map(run).collect();
    }
    let chunks: Vec<Vec<usize>> = (0..threads)
        .map(|t| ks.iter().copied().skip(t).step_by(threads).collect())
        .collect();
    let mut out: Vec<(usize, TrialResult)> = vec![];
    let results: Vec<Result<Vec<(usize, TrialResult)>, EvalError>> = std::thread::scope(|s| {
        let handles: Vec<_> = chunks
            .iter()
            .map(|c| s.spawn(|| c.iter().map(|&k| run(k).map(|r| (k, r))).collect()))
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(EvalError::Harness("a trial thread panicked".into())))
            })
            .collect()
    });
    for r in results {
        out.extend(r?);
    }
    out.sort_by_key(|(k, _)| *k);
    Ok(out.into_iter().map(|(_, r)| r).collect())
}

fn score(ts: &[TrialResult]) -> Score {
    Score {
        successes: ts.iter().filter(|t| t.success).count(),
        trials: ts.len(),
        margin: ts.iter().map(margin).sum::<f64>() / ts.len().max(1) as f64,
    }
}

/// The object's procedure in the library (an object loaded with the library always has one; a
/// caller's own object may not).
fn procedure_of<'a>(
    lib: &'a Library,
    obj: &ObjectSpec,
) -> Result<&'a tasks::procedure::Procedure, TuneError> {
    lib.procedures.get(&obj.procedure).ok_or_else(|| {
        TuneError::Invalid(format!(
            "object `{}` names procedure `{}`, which the library does not have",
            obj.name, obj.procedure
        ))
    })
}

/// The object with these parameters, checked against the procedure's kinds and the hand.
fn with_params(
    obj: &ObjectSpec,
    lib: &Library,
    cfg: &HandConfig,
    params: &BTreeMap<String, f64>,
) -> Result<ObjectSpec, TuneError> {
    let proc = procedure_of(lib, obj)?;
    for (k, v) in params {
        let kind = proc
            .params
            .get(k)
            .ok_or_else(|| TuneError::Invalid(format!("procedure has no parameter `{k}`")))?;
        kind.check(*v, &cfg.spec)
            .map_err(|e| TuneError::Invalid(format!("`{k}` = {v}: {e}")))?;
    }
    let mut o = obj.clone();
    o.params = params.clone();
    Ok(o)
}

/// Causes of the failed trials, counted, most frequent first. Figures differ trial to trial,
/// so a cause is counted by its words before the first digit, and shown by its first example.
fn causes(ts: &[TrialResult]) -> Vec<(String, usize)> {
    let mut n: BTreeMap<String, (String, usize)> = BTreeMap::new();
    for t in ts.iter().filter(|t| !t.success) {
        let mut seen = std::collections::BTreeSet::new();
        for r in &t.reasons {
            let key: String = r.chars().take_while(|c| !c.is_ascii_digit()).collect();
            if seen.insert(key.clone()) {
                n.entry(key).or_insert_with(|| (r.clone(), 0)).1 += 1;
            }
        }
    }
    let mut v: Vec<(String, usize)> = n.into_values().collect();
    v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    v.truncate(8);
    v
}

/// Tunes `name` from its category's template.
pub fn tune(
    cfg: &HandConfig,
    lib: &Library,
    config_dir: &std::path::Path,
    name: &str,
    opt: &TuneOptions,
) -> Result<TuneReport, TuneError> {
    let wall = Instant::now();
    let obj = lib
        .objects
        .iter()
        .find(|o| o.name == name)
        .ok_or_else(|| TuneError::NoObject(name.into()))?;
    let proc = procedure_of(lib, obj)?;
    let tpl = Template::load(config_dir, proc)?;
    tune_with(cfg, lib, obj, &tpl, opt, wall)
}

/// Tunes `obj` from `tpl` (the object's own parameters are never read).
pub fn tune_with(
    cfg: &HandConfig,
    lib: &Library,
    obj: &ObjectSpec,
    tpl: &Template,
    opt: &TuneOptions,
    wall: Instant,
) -> Result<TuneReport, TuneError> {
    let proc = procedure_of(lib, obj)?;
    let shift = match &tpl.grasp {
        Some(part) if opt.place_grasp => template::place_grasp(obj, part, &cfg.spec).unwrap_or(0.0),
        _ => 0.0,
    };
    let placed = template::shift_grasp(obj, shift);
    let start = tpl.start(&placed, proc, &cfg.spec);
    let mut r = tune_from(cfg, lib, &placed, tpl, start, opt, wall)?;
    r.grasp_shift_mm = shift;
    Ok(r)
}

/// Tunes `obj` from a given start point (setup trials go on from the last trial's parameters);
/// the template gives the searched parameters and their bounds.
pub fn tune_from(
    cfg: &HandConfig,
    lib: &Library,
    obj: &ObjectSpec,
    tpl: &Template,
    start: BTreeMap<String, f64>,
    opt: &TuneOptions,
    wall: Instant,
) -> Result<TuneReport, TuneError> {
    if opt.trials == 0 {
        return Err(TuneError::Invalid("--trials must be at least 1".into()));
    }
    let proc = procedure_of(lib, obj)?;
    if let Some(k) = proc.params.keys().find(|k| !start.contains_key(*k)) {
        return Err(TuneError::Invalid(format!(
            "{}: `{k}` is placed on `{}`, which `{}` does not have",
            tpl.file.display(),
            tpl.place.get(k).map_or("?", |r| r.as_str()),
            obj.name
        )));
    }
    let dims = tpl.dims(proc, &cfg.spec);
    let x0: Vec<f64> = dims
        .iter()
        .map(|d| start.get(&d.name).copied().unwrap_or(d.lo))
        .collect();
    let mut search = Search::new(dims.clone(), &x0);
    let point = |x: &[f64]| {
        let mut p = start.clone();
        for (d, v) in dims.iter().zip(x) {
            p.insert(d.name.clone(), *v);
        }
        p
    };
    let screen = opt.trials.min(3);
    let mut spent = 0;
    let mut candidates = 0;
    let mut best_trials: Vec<TrialResult> = vec![];
    let mut settled = false;
    let mut since_better = 0;
    while spent + opt.trials <= opt.budget.max(opt.trials) {
        // Every trial succeeds and a whole poll of every parameter both ways found no larger
        // margin: good enough, stop spending.
        let perfect = search.best().1.is_some_and(|b| b.successes == b.trials);
        if perfect && since_better >= 2 * dims.len() {
            settled = true;
            break;
        }
        let Some(x) = search.propose() else {
            settled = true;
            break;
        };
        candidates += 1;
        let o = with_params(obj, lib, cfg, &point(&x))?;
        // Screen on the first trials: a candidate that already fails where the best never did
        // cannot beat it.
        let mut ts = trials(cfg, lib, &o, opt, opt.seed, 0..screen)?;
        spent += ts.len();
        let best = search.best().1;
        let hopeless = best.is_some_and(|b| {
            let fails = ts.iter().filter(|t| !t.success).count();
            let worse_rate = (fails as f64) > (1.0 - b.rate()) * opt.trials as f64;
            // Nothing succeeds yet: a screen that fails throughout with a smaller margin than
            // the best's is not worth the rest of its trials.
            let worse_margin =
                b.successes == 0 && fails == ts.len() && score(&ts).margin < b.margin;
            worse_rate || worse_margin
        });
        if !hopeless && screen < opt.trials {
            ts.extend(trials(cfg, lib, &o, opt, opt.seed, screen..opt.trials)?);
            spent += opt.trials - screen;
        }
        let s = if hopeless {
            // Scored as if the rest went as the screen did: below the best's rate.
            Score {
                successes: ts.iter().filter(|t| t.success).count(),
                trials: ts.len(),
                margin: score(&ts).margin,
            }
        } else {
            score(&ts)
        };
        let improves = best.is_none_or(|b| s.beats(&b, search.eps)) && !hopeless;
        search.report(s);
        since_better = if improves { 0 } else { since_better + 1 };
        if improves {
            best_trials = ts;
            // The binding cause points at a parameter: poll it first.
            if let Some(i) = focus(&best_trials, &dims, proc) {
                search.focus(i);
            }
        }
    }
    let (bx, bs) = search.best();
    let params = point(bx);
    let best = bs.unwrap_or(Score {
        successes: 0,
        trials: 0,
        margin: -1.0,
    });
    // The check: fresh seeds the search never saw.
    let o = with_params(obj, lib, cfg, &params)?;
    let check = trials(
        cfg,
        lib,
        &o,
        opt,
        opt.seed ^ 0xC0FF_EE00_5EED,
        0..opt.trials,
    )?;
    let check_successes = check.iter().filter(|t| t.success).count();
    let mut why = causes(&check);
    if why.is_empty() {
        why = causes(&best_trials);
    }
    Ok(TuneReport {
        object: obj.name.clone(),
        procedure: obj.procedure.clone(),
        template: tpl.file.display().to_string(),
        start,
        params,
        grasp_shift_mm: 0.0,
        search_successes: best.successes,
        search_trials: best.trials,
        margin: best.margin,
        check_successes,
        check_trials: check.len(),
        trials_spent: spent + check.len(),
        candidates,
        wall_s: wall.elapsed().as_secs_f64(),
        settled,
        causes: why,
    })
}

/// A parameter the best candidate's failures point at, from the most frequent failed criterion
/// or cause: a short turn points at a `revs` parameter, a short displacement at a length or a
/// separation, a short squeeze at a jaw position or effort, a slip at an effort; among those,
/// one named after the part comes first.
fn focus(
    ts: &[TrialResult],
    dims: &[search::Dim],
    proc: &tasks::procedure::Procedure,
) -> Option<usize> {
    use tasks::procedure::ParamKind as K;
    let (top, _) = causes(ts).into_iter().next()?;
    let kinds: &[K] = if top.contains("slipped")
        || top.contains("slid")
        || top.contains("dropped")
        || top.contains("never lifted")
    {
        &[K::Effort]
    } else if top.contains(" turns is ") || top.contains(" depth_mm is ") {
        &[K::Revs]
    } else if top.contains("displacement_mm is ") || top.contains(" angle_deg is ") {
        &[K::Mm, K::SeparationMm]
    } else if top.contains("travel_mm is ") {
        &[K::JawMm, K::Effort]
    } else if top.contains("detached is ") {
        // Which length or turn frees it depends on the mechanism: a press fit comes off by
        // a lift; a child-safe thread turns only while pressed; a thread by its turns.
        let part = top.split(' ').next().unwrap_or("");
        match mechanism_of(ts, part) {
            Some(Mechanism::Linear { .. }) => &[K::Mm],
            Some(Mechanism::Thread { press_n, .. })
                if *press_n > 0.0 && top.contains("turned 0.00") =>
            {
                &[K::Mm, K::Revs]
            }
            _ => &[K::Revs, K::Mm],
        }
    } else if top.contains("stalled") {
        &[K::Effort]
    } else if top.contains("overlapped")
        || top.contains("but reached")
        || top.contains("no gripper ever held")
    {
        &[K::SeparationMm, K::JawMm]
    } else {
        return None;
    };
    let part = top.split(' ').next().unwrap_or("").trim_matches('`');
    // In the order the kinds are listed; among one kind, a parameter named after the part first.
    kinds.iter().find_map(|kind| {
        let fits = |d: &search::Dim| proc.params.get(&d.name) == Some(kind);
        dims.iter()
            .position(|d| fits(d) && !part.is_empty() && d.name.starts_with(part))
            .or_else(|| dims.iter().position(fits))
    })
}

/// The mechanism of a part of the object these trials ran.
fn mechanism_of<'a>(ts: &'a [TrialResult], part: &str) -> Option<&'a Mechanism> {
    let w = ts.iter().find_map(|t| t.world.as_ref())?;
    w.spec
        .parts
        .iter()
        .find(|p| p.name == part)
        .and_then(|p| p.mechanism.as_ref())
}

/// The tune report as text.
pub fn text(r: &TuneReport) -> String {
    let mut s = format!(
        "{}: {}/{} on fresh seeds ({}/{} in the search, margin {:.3}); {} candidates, {} simulated trials, {:.1} s wall{}\n",
        r.object,
        r.check_successes,
        r.check_trials,
        r.search_successes,
        r.search_trials,
        r.margin,
        r.candidates,
        r.trials_spent,
        r.wall_s,
        if r.settled { "" } else { " (budget spent)" }
    );
    if r.grasp_shift_mm != 0.0 {
        s.push_str(&format!(
            "grasp: the object sits {} mm {} in the hand than its file has it (parts' z and the approach's grasp z move with it)\n",
            write::number(r.grasp_shift_mm.abs()),
            if r.grasp_shift_mm > 0.0 { "higher" } else { "lower" }
        ));
    }
    s.push_str("[params]\n");
    for (k, v) in &r.params {
        let was = r.start.get(k).copied().unwrap_or(f64::NAN);
        let note = if (was - v).abs() > 1e-9 {
            format!("   # template {}", write::number(was))
        } else {
            String::new()
        };
        s.push_str(&format!("{k} = {}{note}\n", write::number(*v)));
    }
    if !r.good() {
        s.push_str(&format!(
            "no parameter set found that succeeds in 9 of 10 under this perturbation; best margin {:.3}. Binding causes:\n",
            r.margin
        ));
    } else if !r.causes.is_empty() {
        s.push_str("causes of the failed trials:\n");
    }
    for (c, n) in &r.causes {
        s.push_str(&format!("  {n} x {c}\n"));
    }
    s
}
