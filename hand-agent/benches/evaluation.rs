//! Benchmark of the 350-trial evaluation (35 objects x 10 varied trials on the in-memory bus), with a
//! baseline measured in the same run: the same hand holding still for the same simulated time
//! with no object in it (bus, control loop and servo physics only). Prints wall time, simulated
//! time over wall time, and the evaluation's cost against the baseline.
//!
//! `cargo bench -p hand-agent --bench evaluation`; `BENCH_TRIALS=N` changes the trials per object.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hand_agent::backend;
use hand_agent::eval::{evaluate, EvalOptions};
use tasks::object::Library;
use tasks::HandConfig;

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let cfg = HandConfig::load(dir.join("hands/left.toml")).unwrap();
    let lib = Library::load(&dir, &cfg.spec).unwrap();
    let trials = std::env::var("BENCH_TRIALS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    // One trial at a time: like for like against the one-thread baseline below.
    let opt = EvalOptions {
        jobs: 1,
        ..EvalOptions::new(trials)
    };
    let r = evaluate(&cfg, &lib, &opt).unwrap();

    // Baseline: an idle hand on the same bus for the same simulated time.
    let cal = backend::calibration(&cfg).unwrap();
    let bank = Arc::new(Mutex::new(backend::sim_bank(&cfg, cal.as_ref())));
    let mut hand = backend::connect_sim(&cfg, bank).unwrap();
    let t0 = Instant::now();
    hand.hold(Duration::from_secs_f64(r.sim_s)).unwrap();
    let idle_wall = t0.elapsed().as_secs_f64();

    println!(
        "evaluation: {}/{} trials succeeded, {} objects x {} trials",
        r.total_successes,
        r.total_trials,
        r.objects.len(),
        trials
    );
    println!(
        "{:<34} {:>10} {:>12} {:>14}",
        "run", "wall s", "simulated s", "sim / wall"
    );
    println!(
        "{:<34} {:>10.3} {:>12.1} {:>13.0}x",
        "evaluation (procedures + world)",
        r.wall_s,
        r.sim_s,
        r.sim_s / r.wall_s
    );
    println!(
        "{:<34} {:>10.3} {:>12.1} {:>13.0}x",
        "baseline: idle hand, same sim time",
        idle_wall,
        r.sim_s,
        r.sim_s / idle_wall
    );
    println!(
        "evaluation costs {:.2}x the idle hand's wall time; {:.1} trials/s",
        r.wall_s / idle_wall,
        r.total_trials as f64 / r.wall_s
    );
}
