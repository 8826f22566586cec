//! The path planner's cost per motion on the humanoid's left arm (its capsules against the
//! torso and the bench top): start and goal configurations both clear whose straight joint path
//! is blocked, planned with RRT-Connect and shortcut. The baseline in the same run: checking the
//! straight path of the same pairs (what a clear move costs, and what every move pays first).
//!
//! `cargo bench -p arm-adapters --bench path`; `BENCH_TRIALS=N` changes the number of pairs.

use std::path::Path;
use std::time::Instant;

use arm_adapters::collision::Scene;
use arm_adapters::path::{self, arm_is_clear, PathOptions};
use arm_adapters::workstation::Workstation;
use arm_adapters::Embodiment;

fn main() {
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let emb = Embodiment::load(
        config.join("embodiments/humanoid.toml"),
        &["left".into(), "right".into()],
    )
    .unwrap();
    let hand = tasks::HandConfig::load(config.join("hands/left.toml")).unwrap();
    let lib = tasks::object::Library::load(&config, &hand.spec).unwrap();
    let ws = Workstation::load(
        config.join(format!("workstations/{}.toml", emb.workstation)),
        &emb,
        &lib.objects,
    )
    .unwrap();
    let n: usize = std::env::var("BENCH_TRIALS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30);
    let scene = Scene {
        bench_top_z_m: ws.bench_top_z_m,
        fixed: emb.fixed.clone(),
    };
    let arm = emb.arm("left").unwrap();
    let clear = |q: &[f64]| arm_is_clear(&scene, arm, &arm.geometry, None, 0.0, q);
    let opts = PathOptions::default();
    let limits: Vec<(f64, f64)> = arm.chain.joints.iter().map(|j| (j.min, j.max)).collect();
    let free: Vec<Vec<f64>> = path::seeds(&limits, 2000, 3)
        .into_iter()
        .filter(|q| clear(q))
        .collect();
    let mut pairs = vec![];
    'outer: for (i, a) in free.iter().enumerate() {
        for b in free[i + 1..].iter().step_by(7) {
            if !path::segment_free(a, b, 0.01, &clear) {
                pairs.push((a.clone(), b.clone()));
                if pairs.len() == n {
                    break 'outer;
                }
            }
        }
    }
    let (mut straight, mut planned, mut segments, mut failed) = (vec![], vec![], vec![], 0);
    for (a, b) in &pairs {
        let t = Instant::now();
        let _ = path::segment_free(a, b, opts.check_rad, &clear);
        straight.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        match path::plan(a, b, &limits, &clear, &opts) {
            Ok(p) => {
                planned.push(t.elapsed().as_secs_f64() * 1e3);
                segments.push(p.waypoints.len() - 1);
            }
            Err(_) => failed += 1,
        }
    }
    let pct = |v: &mut Vec<f64>, p: f64| {
        v.sort_by(f64::total_cmp);
        tasks::stats::percentile(v, p * 100.0)
    };
    let (s50, p50, p99) = (
        pct(&mut straight, 0.5),
        pct(&mut planned, 0.5),
        pct(&mut planned, 0.99),
    );
    println!(
        "{} blocked moves of the humanoid's left arm: straight-path check p50 {s50:.2} ms \
         (baseline); RRT-Connect + shortcut p50 {p50:.1} ms, p99 {p99:.1} ms ({:.0}x the \
         baseline), {} to {} segments, {failed} not found",
        pairs.len(),
        p50 / s50,
        segments.iter().min().unwrap_or(&0),
        segments.iter().max().unwrap_or(&0),
    );
}
