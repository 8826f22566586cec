//! IK solve time per arm: p50 and p99 over poses from random joint configurations, each solved
//! from the arm's home configuration. A baseline measured in the same run: one forward
//! kinematics + Jacobian evaluation, the unit of work an IK iteration costs.
//!
//! `cargo bench -p arm-adapters --bench ik`; `BENCH_POSES=N` changes the number of poses.

use std::path::Path;
use std::time::Instant;

use arm_adapters::{Embodiment, IkOptions};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/embodiments");
    let hands = vec!["left".to_string(), "right".to_string()];
    let n: usize = std::env::var("BENCH_POSES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2000);
    println!(
        "{:<12} {:<7} {:>7} {:>9} {:>9} {:>9} {:>11} {:>9}",
        "embodiment", "arm", "poses", "solved", "p50 us", "p99 us", "fk+jac us", "p50/fk"
    );
    for file in ["panda.toml", "humanoid.toml"] {
        let emb = Embodiment::load(dir.join(file), &hands).unwrap();
        for arm in &emb.arms {
            let mut rng = ChaCha8Rng::seed_from_u64(42);
            let chain = &arm.chain;
            let qs: Vec<Vec<f64>> = (0..n)
                .map(|_| {
                    chain
                        .joints
                        .iter()
                        .map(|j| rng.random_range(j.min..j.max))
                        .collect()
                })
                .collect();
            let t0 = Instant::now();
            let mut sink = 0.0;
            for q in &qs {
                sink += chain.fk_jacobian(q).1[(0, 0)];
            }
            let fk_us = t0.elapsed().as_secs_f64() * 1e6 / n as f64;
            let mut times = vec![];
            let mut solved = 0;
            for q in &qs {
                let target = chain.fk(q);
                let t = Instant::now();
                let r = chain.ik(&target, &arm.home, &arm.home, &IkOptions::default());
                times.push(t.elapsed().as_secs_f64() * 1e6);
                solved += usize::from(r.is_ok());
            }
            times.sort_by(f64::total_cmp);
            let p = |f: f64| tasks::stats::percentile(&times, f * 100.0);
            println!(
                "{:<12} {:<7} {:>7} {:>8.2}% {:>9.1} {:>9.1} {:>11.2} {:>8.0}x",
                emb.name,
                arm.name,
                n,
                100.0 * solved as f64 / n as f64,
                p(0.5),
                p(0.99),
                fk_us,
                p(0.5) / fk_us
            );
            std::hint::black_box(sink);
        }
    }
}
