//! `hand-agent eval` and `hand-agent campaign`: the evaluation over the object library and the
//! in-process fault campaigns.

use super::*;

pub(super) struct EvalArgs {
    pub(super) config_dir: PathBuf,
    pub(super) hand: Option<PathBuf>,
    pub(super) trials: usize,
    pub(super) json: Option<PathBuf>,
    pub(super) perturb: Perturb,
    pub(super) seed: u64,
    pub(super) bus: BusKind,
    pub(super) pace: emulator::Pace,
    pub(super) only: Vec<String>,
    pub(super) sweep: bool,
    pub(super) no_home: bool,
    pub(super) jobs: usize,
}

/// The hand file (default `<config-dir>/hands/left.toml`) and the library under `config_dir`.
pub(crate) fn hand_and_library(
    config_dir: &Path,
    hand: Option<&Path>,
) -> Result<(HandConfig, tasks::object::Library)> {
    let hand_file = hand.map_or_else(|| config_dir.join("hands/left.toml"), Path::to_path_buf);
    let cfg = HandConfig::load(&hand_file)?;
    let lib = tasks::object::Library::load(config_dir, &cfg.spec)?;
    Ok((cfg, lib))
}

pub(super) fn eval(a: EvalArgs) -> Result<()> {
    let (cfg, lib) = hand_and_library(&a.config_dir, a.hand.as_deref())?;
    for o in &a.only {
        if !lib.objects.iter().any(|x| &x.name == o) {
            bail!(
                "no object named `{o}` in {}",
                a.config_dir.join("objects").display()
            );
        }
    }
    let bus = match (a.bus, a.pace) {
        (BusKind::Sim, emulator::Pace::Instant) => EvalBus::Sim,
        (BusKind::Sim, emulator::Pace::Wire) => {
            bail!("--pace wire paces the pty emulator: use it with --bus pty")
        }
        (BusKind::Pty, pace) => EvalBus::Pty(pace),
    };
    let opt = |perturb| EvalOptions {
        trials: a.trials,
        perturb,
        seed: a.seed,
        bus,
        only: a.only.clone(),
        home: !a.no_home,
        jobs: a.jobs,
    };
    if a.sweep {
        out!("{:>8} {:>8} {:>10}", "pose mm", "size %", "success");
        let mut rows = vec![];
        for mm in 0..=5 {
            let p = Perturb {
                pose_mm: f64::from(mm),
                ..a.perturb
            };
            let r = evaluation::evaluate(&cfg, &lib, &opt(p))?;
            out!(
                "{:>8} {:>8} {:>5}/{:<4} ({:.1} %)",
                mm,
                p.size_pct,
                r.total_successes,
                r.total_trials,
                100.0 * r.total_successes as f64 / r.total_trials.max(1) as f64
            );
            rows.push(r);
        }
        if let Some(path) = &a.json {
            std::fs::write(path, serde_json::to_string_pretty(&rows)?)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        return Ok(());
    }
    let r = evaluation::evaluate(&cfg, &lib, &opt(a.perturb))?;
    out_part!("{}", evaluation::table(&r));
    if let Some(path) = &a.json {
        std::fs::write(path, serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// R6's target for the travel of a free joint after an e-stop arrives (mm).
pub(super) const R6_FREE_TRAVEL_MM: f64 = 0.5;

/// An old campaign name: said to be deprecated, and the new one used.
pub(super) fn deprecated(old: &str, new: &'static str) -> &'static str {
    eprintln!("note: `campaign {old}` is deprecated: it is `campaign {new}`");
    new
}

pub(super) fn campaign(which: &str, trials: usize, seed: u64, config_dir: &Path) -> Result<()> {
    use super::campaign::{percentile, r4, r6};
    let cfg = HandConfig::load(config_dir.join("hands/left.toml"))?;
    let lib = tasks::object::Library::load(config_dir, &cfg.spec)?;
    let which = match which {
        "r6" => deprecated("r6", "estop"),
        "r4" => deprecated("r4", "servo-faults"),
        w => w,
    };
    match which {
        "estop" => {
            use super::campaign::R6Case;
            out!("R6: e-stop at random moments of `centrifuge_tube_50ml` (sim, seed {seed}); free: no object pushed back on the joint at arrival");
            out!("| moments | trials | arrival -> hold written p50 / p99 / max (hand ms) | control tick | free joint travel after arrival p50 / p99 / max (mm) | goal changed after | motion accepted while latched | jaw opened | released |");
            out!("|---|---|---|---|---|---|---|---|---|");
            let mut ok = true;
            for case in [R6Case::Any, R6Case::Closing] {
                let r = r6(&cfg, &lib, trials, seed, case)?;
                let (l, f) = (&r.latency_ms, &r.free_travel_mm);
                out!(
                    "| {} | {} | {:.1} / {:.1} / {:.1} | {:.0} ms | {:.3} / {:.3} / {:.3}{} | {} | {} | {} | {} |",
                    match case {
                        R6Case::Any => "any",
                        R6Case::Closing => "a jaw closing through free space",
                    },
                    r.trials,
                    percentile(l, 50.0),
                    percentile(l, 99.0),
                    l.last().copied().unwrap_or(f64::NAN),
                    r.tick_ms,
                    percentile(f, 50.0),
                    percentile(f, 99.0),
                    f.last().copied().unwrap_or(f64::NAN),
                    r.free_travel_joint
                        .map(|j| format!(" (q{j})"))
                        .unwrap_or_default(),
                    r.goal_changed_after,
                    r.accepted_while_latched,
                    r.jaw_opened,
                    r.released
                );
                ok &= r.trials > 0
                    && r.goal_changed_after == 0
                    && r.accepted_while_latched == 0
                    && r.jaw_opened == 0
                    && r.released == 0
                    && l.last().is_some_and(|m| *m <= r.tick_ms + 1e-6)
                    && f.last().is_some_and(|m| *m <= R6_FREE_TRAVEL_MM);
            }
            if !ok {
                bail!("R6 failed (targets: hold within one tick, free travel <= {R6_FREE_TRAVEL_MM} mm, nothing changed, accepted, opened or released)");
            }
        }
        "servo-faults" => {
            let rows = r4(&cfg, &lib, trials, seed)?;
            out!("R4: servo faults injected mid-procedure on random joints (sim, seed {seed})");
            out!("| fault | trials | typed fault naming the joint | complete ticks before the typed fault (0: the next read) | goal writes to it after | other joints moved | other jaw opened |");
            out!("|---|---|---|---|---|---|---|");
            let mut ok = true;
            for r in &rows {
                out!(
                    "| {} | {} | {} | {} | {} | {} | {} |",
                    r.fault,
                    r.trials,
                    r.typed,
                    r.max_ticks,
                    r.goal_writes_after,
                    r.others_moved,
                    r.jaw_opened
                );
                ok &= r.typed == r.trials
                    && r.max_ticks <= 1
                    && r.goal_writes_after == 0
                    && r.others_moved == 0
                    && r.jaw_opened == 0;
            }
            if !ok {
                bail!("R4 failed");
            }
        }
        other => {
            return Err(Refused(format!(
                "unknown campaign `{other}` (estop, servo-faults; kill-agent and \
                 freeze-orchestrator are `orchestrator campaign`)"
            ))
            .into())
        }
    }
    Ok(())
}
