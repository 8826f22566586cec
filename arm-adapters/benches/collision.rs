//! The collision sweep's cost per two-arm trajectory on the dual-Panda bench: random moves of
//! both arms at once (each joint up to ±1.5 rad from home), swept at 5 mm. The baseline in the
//! same run: the forward kinematics of both arms' link polylines at the same steps, the part of
//! the sweep that is not distance arithmetic.
//!
//! `cargo bench -p arm-adapters --bench collision`; `BENCH_MOTIONS=N` changes the count.

use std::path::Path;
use std::time::Instant;

use arm_adapters::collision::{check, sweep_steps, Move, Scene, Timeline};
use arm_adapters::{Embodiment, JointTrajectory};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/embodiments");
    let emb = Embodiment::load(
        dir.join("dual-panda.toml"),
        &["left".into(), "right".into()],
    )
    .unwrap();
    let n: usize = std::env::var("BENCH_MOTIONS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    let scene = Scene {
        bench_top_z_m: -1.0,
        fixed: vec![],
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let motions: Vec<Vec<JointTrajectory>> = (0..n)
        .map(|_| {
            emb.arms
                .iter()
                .map(|a| {
                    let mut pick = || -> Vec<f64> {
                        a.chain
                            .joints
                            .iter()
                            .zip(&a.home)
                            .map(|(j, h)| (h + rng.random_range(-1.5..1.5)).clamp(j.min, j.max))
                            .collect()
                    };
                    let (from, to) = (pick(), pick());
                    JointTrajectory::plan(&a.chain, &from, &to, 0.1)
                })
                .collect()
        })
        .collect();
    let timelines = |m: &[JointTrajectory]| -> Vec<Timeline> {
        emb.arms
            .iter()
            .zip(m)
            .map(|(a, tr)| Timeline {
                arm: a,
                geometry: &a.geometry,
                start: tr.from.clone(),
                moves: vec![Move {
                    start_s: 0.0,
                    trajectory: tr.clone(),
                    by: String::new(),
                    held: None,
                }],
            })
            .collect()
    };
    let mut sweep_us = vec![];
    let mut fk_us = vec![];
    let mut steps_all = vec![];
    let mut hits = 0;
    let mut sink = 0.0;
    for m in &motions {
        let tl = timelines(m);
        let (end, steps) = sweep_steps(&tl, 0.005);
        let t0 = Instant::now();
        let c = check(&scene, &tl, 0.005);
        let s = t0.elapsed().as_secs_f64() * 1e6;
        hits += usize::from(c.is_some());
        // Swept to the end only when clear: time those, and the same steps of FK.
        if c.is_none() {
            sweep_us.push(s);
            steps_all.push(steps);
            let t0 = Instant::now();
            for k in 0..=steps {
                let t = end * k as f64 / steps.max(1) as f64;
                for (a, tr) in emb.arms.iter().zip(m) {
                    let q = tr.sample(t).0;
                    sink += a.chain.points(&q)[3].x;
                }
            }
            fk_us.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    let p = |v: &mut Vec<f64>, f: f64| {
        v.sort_by(f64::total_cmp);
        tasks::stats::percentile(v, f * 100.0)
    };
    let mut steps_f: Vec<f64> = steps_all.iter().map(|&s| s as f64).collect();
    let (s50, s99) = (p(&mut sweep_us, 0.5), p(&mut sweep_us, 0.99));
    let f50 = p(&mut fk_us, 0.5);
    println!("dual-panda, {n} random two-arm motions at 5 mm ({hits} collide; {} clear, swept to the end)", sweep_us.len());
    println!(
        "steps per motion: p50 {:.0}, p99 {:.0}",
        p(&mut steps_f, 0.5),
        p(&mut steps_f, 0.99)
    );
    println!(
        "sweep per motion: p50 {:.0} us, p99 {:.0} us; FK baseline p50 {:.0} us; sweep/FK {:.1}x",
        s50,
        s99,
        f50,
        s50 / f50
    );
    std::hint::black_box(sink);
}
