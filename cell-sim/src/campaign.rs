//! Many seeded runs: in parallel on worker threads (a run depends only on its seed, so the
//! figures do not depend on how many), the faults injected per kind, the invariant checks made,
//! and each failure shrunk to the fewest faults that still break the same rule, with the command
//! that replays it.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use crate::faults::{Fault, Mix};
use crate::setup::Setup;
use crate::world::{run, RunResult, RunSpec};

/// A campaign's figures.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Figures {
    pub runs: u64,
    pub wall_s: f64,
    pub runs_per_s: f64,
    pub virtual_s: f64,
    pub checks: u64,
    pub faults: BTreeMap<String, u64>,
    pub outcomes: BTreeMap<String, u64>,
    pub packets: u64,
    pub lost: u64,
    pub duplicated: u64,
    pub cut: u64,
    pub failures: Vec<Failure>,
}

/// A run that broke a rule, shrunk.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Failure {
    pub seed: u64,
    pub rule: String,
    pub what: String,
    /// The fewest faults that still break the rule.
    pub faults: Vec<Fault>,
    pub trace: Vec<crate::orch::Note>,
    pub replay: String,
}

/// The outcome's kind ("Succeeded", "Aborted", ...).
fn outcome_kind(o: &str) -> String {
    o.split(['(', ' ']).next().unwrap_or(o).to_string()
}

/// Runs `seeds` with `jobs` workers.
pub fn campaign(
    setup: &Setup,
    seeds: &[u64],
    mix: Mix,
    jobs: usize,
    bug: Option<crate::Bug>,
    replay_args: &str,
) -> Figures {
    let t0 = Instant::now();
    let next = AtomicU64::new(0);
    let results: Mutex<Vec<RunResult>> = Mutex::new(Vec::with_capacity(seeds.len()));
    std::thread::scope(|s| {
        for _ in 0..jobs.max(1) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::SeqCst) as usize;
                let Some(&seed) = seeds.get(i) else { return };
                let r = run(
                    setup,
                    &RunSpec {
                        seed,
                        mix,
                        faults: None,
                        bug,
                    },
                );
                results.lock().unwrap_or_else(|e| e.into_inner()).push(r);
            });
        }
    });
    let mut results = results.into_inner().unwrap_or_else(|e| e.into_inner());
    results.sort_by_key(|r| r.seed);
    let mut f = Figures {
        runs: results.len() as u64,
        ..Default::default()
    };
    for r in &results {
        f.virtual_s += r.virtual_s;
        f.checks += r.checks;
        for x in &r.faults {
            *f.faults.entry(x.kind.name().to_string()).or_default() += 1;
        }
        *f.outcomes.entry(outcome_kind(&r.outcome)).or_default() += 1;
        f.packets += r.net.sent;
        f.lost += r.net.lost;
        f.duplicated += r.net.duplicated;
        f.cut += r.net.cut;
    }
    for r in results.iter().filter(|r| !r.violations.is_empty()) {
        f.failures.push(shrink(setup, r, mix, bug, replay_args));
    }
    f.wall_s = t0.elapsed().as_secs_f64();
    f.runs_per_s = f.runs as f64 / f.wall_s.max(1e-9);
    f
}

/// Removes faults one at a time while the run still breaks the same rule.
pub fn shrink(
    setup: &Setup,
    r: &RunResult,
    mix: Mix,
    bug: Option<crate::Bug>,
    replay_args: &str,
) -> Failure {
    let v = &r.violations[0];
    let mut faults = r.faults.clone();
    let mut last = r.clone();
    let mut i = 0;
    while i < faults.len() {
        let mut fewer = faults.clone();
        fewer.remove(i);
        let again = run(
            setup,
            &RunSpec {
                seed: r.seed,
                mix,
                faults: Some(fewer.clone()),
                bug,
            },
        );
        if again.violations.iter().any(|x| x.rule == v.rule) {
            faults = fewer;
            last = again;
        } else {
            i += 1;
        }
    }
    let v = last
        .violations
        .iter()
        .find(|x| x.rule == v.rule)
        .cloned()
        .unwrap_or_else(|| v.clone());
    Failure {
        seed: r.seed,
        rule: v.rule.to_string(),
        what: format!("at {} ms: {}", v.t_ms, v.what),
        faults,
        trace: last.trace,
        replay: format!(
            "cargo run --release -p cell-sim -- replay --seed {} {replay_args}",
            r.seed
        ),
    }
}

/// The seeds of a regression list (`seed mix` lines, `#` comments), or the first bad line
/// (file:line: what).
pub fn regressions(file: &str, text: &str) -> Result<Vec<(u64, Mix)>, String> {
    let mut out = vec![];
    for (n, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let mut it = line.split_whitespace();
        let seed = it
            .next()
            .unwrap_or("")
            .parse()
            .map_err(|_| format!("{file}:{}: seed: not a number", n + 1))?;
        let mix = it
            .next()
            .unwrap_or("all")
            .parse()
            .map_err(|e: String| format!("{file}:{}: mix: {e}", n + 1))?;
        out.push((seed, mix));
    }
    Ok(out)
}
