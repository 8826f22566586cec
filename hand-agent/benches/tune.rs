//! Benchmark of the tuner on every object of the library, from the category templates alone
//! (the shipped parameters are never read): per object the success on fresh seeds under the
//! tuner's perturbation (±2 mm, ±5 %, 1° lean, 1 count of sensor noise), the simulated trials
//! spent and the wall time; and, as the baseline measured in the same run, one plain 10-trial
//! evaluation of the shipped file, so each tuning's cost is a ratio to that.
//!
//! `cargo bench -p hand-agent --bench tune`; `BENCH_TRIALS` (per candidate, default 10),
//! `BENCH_BUDGET` (trials per object, default 1500), `BENCH_OBJECTS` (first N objects).

use std::path::Path;
use std::time::Instant;

use hand_agent::eval::{evaluate, EvalBus, EvalOptions};
use hand_agent::tune::{template::Template, tune_with, TuneOptions};
use tasks::object::Library;
use tasks::HandConfig;

fn env(k: &str, d: usize) -> usize {
    std::env::var(k)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(d)
}

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let cfg = HandConfig::load(dir.join("hands/left.toml")).unwrap();
    let lib = Library::load(&dir, &cfg.spec).unwrap();
    let trials = env("BENCH_TRIALS", 10);
    let opt = TuneOptions {
        trials,
        budget: env("BENCH_BUDGET", 150 * trials),
        ..TuneOptions::default()
    };
    let n = env("BENCH_OBJECTS", lib.objects.len());
    println!(
        "{:<30} {:>7} {:>7} {:>7} {:>6} {:>8} {:>8} {:>7} {:>8}",
        "object", "check", "search", "trials", "cands", "tune s", "eval s", "ratio", "shipped"
    );
    let (mut good, mut spent, mut tune_s, mut eval_s) = (0, 0, 0.0, 0.0);
    let mut shipped_good = 0;
    let wall = Instant::now();
    for obj in lib.objects.iter().take(n) {
        let proc = &lib.procedures[&obj.procedure];
        let tpl = Template::load(&dir, proc).unwrap();
        let t0 = Instant::now();
        let r = tune_with(&cfg, &lib, obj, &tpl, &opt, t0).unwrap();
        let ts = t0.elapsed().as_secs_f64();
        // Baseline: one evaluation of the shipped file, the same number of trials, same threads'
        // worth of work (evaluate runs on one thread: its time is halved for two).
        let t1 = Instant::now();
        let base = EvalOptions {
            trials,
            perturb: opt.perturb,
            seed: 1,
            bus: EvalBus::Sim,
            only: vec![obj.name.clone()],
            home: true,
            jobs: 1,
        };
        let shipped = evaluate(&cfg, &lib, &base).unwrap();
        if shipped.total_successes * 10 >= shipped.total_trials * 9 {
            shipped_good += 1;
        }
        let es = t1.elapsed().as_secs_f64() / opt.threads as f64;
        if r.good() {
            good += 1;
        }
        spent += r.trials_spent;
        tune_s += ts;
        eval_s += es;
        println!(
            "{:<30} {:>4}/{:<2} {:>4}/{:<2} {:>7} {:>6} {:>8.1} {:>8.2} {:>6.0}x {:>4}/{:<3}{}",
            obj.name,
            r.check_successes,
            r.check_trials,
            r.search_successes,
            r.search_trials,
            r.trials_spent,
            r.candidates,
            ts,
            es,
            ts / es.max(1e-9),
            shipped.total_successes,
            shipped.total_trials,
            if r.good() {
                String::new()
            } else {
                format!("  << {}", r.causes.first().map_or("", |c| c.0.as_str()))
            }
        );
    }
    println!(
        "the shipped files under the same perturbation: {shipped_good}/{n} objects at >= 9/10"
    );
    println!(
        "{good}/{n} objects at >= 9/10 from templates; {spent} simulated trials; tuning {tune_s:.0} s wall, {:.1}x a {trials}-trial evaluation of the shipped files ({eval_s:.1} s); all {:.0} s",
        tune_s / eval_s.max(1e-9),
        wall.elapsed().as_secs_f64()
    );
}
