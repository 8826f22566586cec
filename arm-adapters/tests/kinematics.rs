//! Arm adapters against independent references and their own promises: Panda FK against poses
//! computed with a separate numpy implementation of Craig's modified DH, IK round trips on
//! 10 000 random reachable poses per arm, refusals with reasons, bad embodiment and workstation
//! files, and one task list planned on two embodiments from config alone.

use std::path::{Path, PathBuf};

use arm_adapters::pose::pose_error;
use arm_adapters::workstation::{plan_holder, plan_pair, Workstation};
use arm_adapters::{Embodiment, IkError, IkOptions, JointTrajectory};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tasks::object::Library;
use tasks::HandConfig;

fn config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

fn hands() -> Vec<String> {
    vec!["left".into(), "right".into()]
}

fn emb(name: &str) -> Embodiment {
    Embodiment::load(config().join(format!("embodiments/{name}.toml")), &hands()).unwrap()
}

fn library() -> Library {
    let hand = HandConfig::load(config().join("hands/left.toml")).unwrap();
    Library::load(&config(), &hand.spec).unwrap()
}

fn pose(p: [f64; 3], q: [f64; 4]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])),
    )
}

/// Franka publishes one DH table for the FR3 and the Panda: the FR3 embodiments' chains give
/// the Panda's poses (checked against numpy below) wherever both arms can go, and their limits
/// are the FR3's data sheet's (less the velocity envelope's margin), not the Panda's.
#[test]
fn fr3_kinematics_are_the_published_table_and_its_limits_its_own() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for (fr3, panda) in [("fr3", "panda"), ("dual-fr3", "dual-panda")] {
        let (f, p) = (emb(fr3), emb(panda));
        assert_eq!(f.arms.len(), p.arms.len());
        for (a, b) in f.arms.iter().zip(&p.arms) {
            assert_eq!(a.base, b.base);
            for _ in 0..1000 {
                let q: Vec<f64> = a
                    .chain
                    .joints
                    .iter()
                    .map(|j| rng.random_range(j.min..j.max))
                    .collect();
                let (dp, dr) = pose_error(&a.chain.fk(&q), &b.chain.fk(&q));
                assert!(dp < 1e-12 && dr < 1e-12, "{fr3} vs {panda} at {q:?}");
            }
            let j = &a.chain.joints;
            // The data sheet's travel less 0.04 rad at each end (the velocity envelope).
            assert_eq!((j[0].min, j[0].max), (-2.7037, 2.7037));
            assert_eq!((j[3].min, j[3].max), (-3.0021, -0.1918));
            assert_eq!((j[5].min, j[5].max), (0.5845, 4.4769));
            assert_eq!(j[4].max_velocity, 5.26);
            assert!(j.iter().all(|j| j.max_acceleration == Some(10.0)
                && j.max_jerk == Some(5000.0)
                && j.name.starts_with("fr3_joint")));
            assert!(
                a.chain.within_limits(&a.home),
                "{fr3}: home outside the FR3's limits"
            );
        }
    }
}

#[test]
fn panda_fk_matches_an_independent_implementation() {
    use std::f64::consts::PI;
    let e = emb("panda");
    let arm = e.arm("arm").unwrap();
    // Reference poses: numpy, Craig's modified DH with Franka's table, flange d = 0.107 m.
    let cases = [
        (
            [
                0.0,
                -PI / 4.0,
                0.0,
                -3.0 * PI / 4.0,
                0.0,
                PI / 2.0,
                PI / 4.0,
            ],
            pose(
                [0.306890567, 0.0, 0.590282052],
                [0.0, 0.923879533, -0.382683432, 0.0],
            ),
        ),
        (
            [0.0, 0.0, 0.0, -PI / 2.0, 0.0, PI / 2.0, 0.0],
            pose([0.5545, 0.0, 0.6245], [0.0, 1.0, 0.0, 0.0]),
        ),
        (
            [0.5, -0.3, 0.2, -2.0, 0.4, 1.8, -0.6],
            pose(
                [0.337064364, 0.341593866, 0.595445119],
                [0.168535254, -0.806979154, -0.564633925, -0.039611157],
            ),
        ),
    ];
    for (q, want) in cases {
        let got = arm.chain.fk(&q);
        let (dp, dr) = pose_error(&got, &want);
        assert!(dp < 1e-8 && dr < 1e-8, "q {q:?}: {dp} m, {dr} rad off");
    }
    // The home pose is the facts file's "ready" pose.
    assert_eq!(arm.home.len(), 7);
    assert!((arm.home[3] + 3.0 * PI / 4.0).abs() < 1e-12);
}

fn round_trips(e: &Embodiment, arm_name: &str, n: usize) {
    let arm = e.arm(arm_name).unwrap();
    let chain = &arm.chain;
    let mut rng = ChaCha8Rng::seed_from_u64(20261214);
    let opts = IkOptions::default();
    let (mut ok, mut worst_p, mut worst_r) = (0usize, 0.0f64, 0.0f64);
    for _ in 0..n {
        let q: Vec<f64> = chain
            .joints
            .iter()
            .map(|j| rng.random_range(j.min..j.max))
            .collect();
        let target = chain.fk(&q);
        // Solved from home, never from the answer.
        if let Ok(s) = chain.ik(&target, &arm.home, &arm.home, &opts) {
            let (dp, dr) = pose_error(&chain.fk(&s.q), &target);
            assert!(
                chain.within_limits(&s.q),
                "solution outside limits: {:?}",
                s.q
            );
            worst_p = worst_p.max(dp);
            worst_r = worst_r.max(dr);
            ok += 1;
        }
    }
    let rate = ok as f64 / n as f64;
    eprintln!(
        "{} {arm_name}: {ok}/{n} ({:.2} %), worst {:.4} mm, {:.4} deg",
        e.name,
        100.0 * rate,
        worst_p * 1000.0,
        worst_r.to_degrees()
    );
    assert!(
        rate >= 0.995,
        "{} {arm_name}: only {:.2} % solved",
        e.name,
        100.0 * rate
    );
    assert!(worst_p < 1e-4, "position error {worst_p} m");
    assert!(
        worst_r < 0.1f64.to_radians(),
        "orientation error {worst_r} rad"
    );
}

#[test]
fn ik_round_trips_on_ten_thousand_random_poses_per_arm() {
    round_trips(&emb("panda"), "arm", 10_000);
    let h = emb("humanoid");
    round_trips(&h, "left", 10_000);
    round_trips(&h, "right", 10_000);
}

#[test]
fn poses_outside_the_workspace_are_refused_with_the_reason() {
    let e = emb("panda");
    let arm = e.arm("arm").unwrap();
    let far = pose([1.5, 0.0, 0.4], [1.0, 0.0, 0.0, 0.0]);
    let err = arm
        .chain
        .ik(&far, &arm.home, &arm.home, &IkOptions::default())
        .unwrap_err();
    assert!(matches!(err, IkError::OutOfReach { .. }), "{err}");
    assert!(err.to_string().contains("reaches at most"), "{err}");
    // Inside the reach sphere but behind and below the base, flange pointing up into the arm.
    let inside = pose([-0.05, 0.0, 0.05], [0.0, 1.0, 0.0, 0.0]);
    let err = arm
        .chain
        .ik(&inside, &arm.home, &arm.home, &IkOptions::default())
        .unwrap_err();
    assert!(matches!(err, IkError::NoSolution { .. }), "{err}");
    assert!(err.to_string().contains("closest misses by"), "{err}");
}

#[test]
fn ik_prefers_the_solution_nearest_the_reference() {
    let e = emb("panda");
    let arm = e.arm("arm").unwrap();
    let q0 = vec![0.3, -0.5, 0.2, -2.2, 0.1, 1.9, 0.5];
    let target = arm.chain.fk(&q0);
    let near: Vec<f64> = q0.iter().map(|v| v + 0.05).collect();
    let s = arm
        .chain
        .ik(&target, &near, &arm.home, &IkOptions::default())
        .unwrap();
    assert_eq!(s.seed, 0, "converged from the reference");
    let d: f64 =
        s.q.iter()
            .zip(&q0)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
    assert!(d < 0.05, "stayed on the reference's branch: {d} rad");
}

#[test]
fn planned_joint_moves_respect_the_velocity_limits() {
    let e = emb("panda");
    let arm = e.arm("arm").unwrap().clone();
    let target = vec![0.5, -0.2, 0.1, -1.8, 0.3, 2.0, 0.0];
    let t = JointTrajectory::plan(&arm.chain, &arm.home, &target, arm.speed_scale);
    assert!(t.duration_s > 0.0);
    let mut peak = vec![0.0f64; 7];
    for k in 0..=1000 {
        let (_, v) = t.sample(t.duration_s * k as f64 / 1000.0);
        for (p, vi) in peak.iter_mut().zip(v) {
            *p = p.max(vi.abs());
        }
    }
    for (j, p) in arm.chain.joints.iter().zip(&peak) {
        assert!(
            *p <= j.max_velocity * arm.speed_scale * (1.0 + 1e-6),
            "{}: {p}",
            j.name
        );
    }
    assert!(
        peak.iter()
            .zip(&arm.chain.joints)
            .any(|(p, j)| *p > 0.99 * j.max_velocity * arm.speed_scale),
        "the slowest-allowed joint sets the duration"
    );
}

#[test]
fn every_shipped_workstation_is_reachable_on_its_embodiment() {
    let lib = library();
    for name in ["panda", "humanoid", "dual-panda", "fr3", "dual-fr3"] {
        let e = emb(name);
        let ws = Workstation::load(
            config().join(format!("workstations/{}.toml", e.workstation)),
            &e,
            &lib.objects,
        )
        .unwrap();
        assert_eq!(ws.holders.len(), 35, "{name}");
        for h in &ws.holders {
            let o = lib.objects.iter().find(|o| o.name == h.object).unwrap();
            let p = plan_holder(&ws, &e, h, o).unwrap_or_else(|e| panic!("{name}: {}", e[0]));
            assert_eq!(p.waypoints.len(), 3);
            assert!(p.total_s > 0.0);
        }
        for p in &ws.pairs {
            let pp = plan_pair(&ws, &e, p).unwrap();
            // The second hand really is at the relative pose from the first.
            let a = e.arm(&p.first_arm).unwrap().hand_pose(&pp.first.joints);
            let b = e.arm(&p.second_arm).unwrap().hand_pose(&pp.second.joints);
            let (dp, dr) = pose_error(&(a.inverse() * b), &p.relative);
            assert!(dp < 1e-4 && dr < 1e-3, "{name} {}: {dp} m {dr} rad", p.name);
        }
    }
}

#[test]
fn the_papers_sequence_plans_on_panda_and_humanoid_from_config_alone() {
    // Spray-bottle trigger, pipette plunger, bottle cap (paper, Fig. 7): the same objects and
    // procedures; only the embodiment and workstation files differ.
    let lib = library();
    let tasks = ["alcohol_bottle", "pipette_single", "glass_bottle_250ml"];
    let mut procedures = vec![];
    for name in ["panda", "humanoid"] {
        let e = emb(name);
        let ws = Workstation::load(
            config().join(format!("workstations/{name}-bench.toml")),
            &e,
            &lib.objects,
        )
        .unwrap();
        let mut used = vec![];
        for t in tasks {
            let h = ws.holders.iter().find(|h| h.object == t).unwrap();
            let o = lib.objects.iter().find(|o| o.name == t).unwrap();
            let p = plan_holder(&ws, &e, h, o).unwrap();
            used.push((o.procedure.clone(), o.params.clone(), p.arm));
        }
        procedures.push(used);
    }
    let strip = |v: &Vec<(String, std::collections::BTreeMap<String, f64>, String)>| {
        v.iter()
            .map(|(p, params, _)| (p.clone(), params.clone()))
            .collect::<Vec<_>>()
    };
    assert_eq!(
        strip(&procedures[0]),
        strip(&procedures[1]),
        "procedures unchanged across embodiments"
    );
}

fn panda_text() -> String {
    std::fs::read_to_string(config().join("embodiments/panda.toml")).unwrap()
}

fn line_of(text: &str, needle: &str) -> usize {
    text[..text.find(needle).expect(needle)]
        .matches('\n')
        .count()
        + 1
}

#[test]
fn a_bad_embodiment_names_the_file_arm_and_joint() {
    let f = Path::new("embodiments/bad.toml");
    // A missing joint.
    let t = panda_text();
    let cut = t.rfind("[[arms.joints]]").unwrap();
    let e = Embodiment::parse(&t[..cut], f, &hands()).unwrap_err();
    assert!(
        e.to_string().contains("arm `arm`") && e.to_string().contains("has 6 joints"),
        "{e}"
    );
    assert_eq!(e.field(), Some("joints"));
    // min above max.
    let t = panda_text().replacen("min_rad = -1.7628", "min_rad = 1.9", 1);
    let e = Embodiment::parse(&t, f, &hands()).unwrap_err();
    assert!(
        e.to_string().contains("joint `panda_joint2`") && e.to_string().contains("not below max"),
        "{e}"
    );
    assert_eq!(e.field(), Some("min_rad"));
    assert_eq!(
        e.line(),
        Some(line_of(&t, "name = \"panda_joint2\"") - 1),
        "{e}"
    );
    // A jerk limit that is no limit.
    let t = panda_text().replacen("max_jerk_rad_s3 = 3750", "max_jerk_rad_s3 = -1", 1);
    let e = Embodiment::parse(&t, f, &hands()).unwrap_err();
    assert!(
        e.to_string().contains("joint `panda_joint2`") && e.to_string().contains("must be > 0"),
        "{e}"
    );
    assert_eq!(e.field(), Some("max_jerk_rad_s3"));
    // Unknown hand.
    let t = panda_text().replace("hand = \"left\"", "hand = \"lefty\"");
    let e = Embodiment::parse(&t, f, &hands()).unwrap_err();
    assert!(e.to_string().contains("unknown hand `lefty`"), "{e}");
    assert_eq!(e.line(), Some(line_of(&t, "lefty")));
}

#[test]
fn an_unreachable_holder_is_named_with_object_arm_and_joint() {
    let lib = library();
    let e = emb("panda");
    let t = std::fs::read_to_string(config().join("workstations/panda-bench.toml"))
        .unwrap()
        .replacen(
            "xyz_m = [0.52, -0.24, 0.00]",
            "xyz_m = [1.40, -0.24, 0.00]",
            1,
        );
    let ws = Workstation::parse(&t, Path::new("workstations/far.toml"), &e, &lib.objects).unwrap();
    let h = &ws.holders[0];
    let o = lib.objects.iter().find(|o| o.name == h.object).unwrap();
    let errs = plan_holder(&ws, &e, h, o).unwrap_err();
    let msg = errs[0].to_string();
    assert!(
        msg.contains("workstations/far.toml")
            && msg.contains(&format!("object `{}`", h.object))
            && msg.contains("arm `arm`"),
        "{msg}"
    );
    assert!(msg.contains("reaches at most"), "{msg}");
    // A holder for an arm the embodiment does not have is refused at load.
    let t = t.replacen("yaw_deg = 0.0\n", "yaw_deg = 0.0\narm = \"left\"\n", 1);
    let err =
        Workstation::parse(&t, Path::new("workstations/far.toml"), &e, &lib.objects).unwrap_err();
    assert!(err.to_string().contains("has no arm `left`"), "{err}");
}

/// The planner's moves (quintic, at the embodiment's speed scale), sampled at 100 Hz as an arm
/// agent receives them, pass the arm's own trajectory check on both Pandas: position,
/// velocity, Franka's acceleration and jerk limits. The same move at full speed does not.
#[test]
fn planned_moves_pass_the_arms_trajectory_check_and_a_full_speed_one_does_not() {
    use arm_adapters::trajectory::{of_plan, Motion, Quantity, TrajectoryError};
    for name in ["panda", "dual-panda", "fr3", "dual-fr3"] {
        let e = emb(name);
        for arm in &e.arms {
            let limits = &arm.chain.joints;
            assert!(limits
                .iter()
                .all(|j| j.max_acceleration.is_some() && j.max_jerk.is_some()));
            let target: Vec<f64> = arm
                .home
                .iter()
                .zip(&arm.chain.joints)
                .map(|(h, j)| (h + 0.6).min(j.max - 0.01))
                .collect();
            let sampled = |scale: f64| {
                of_plan(&JointTrajectory::plan(
                    &arm.chain, &arm.home, &target, scale,
                ))
            };
            sampled(arm.speed_scale)
                .check(limits)
                .unwrap_or_else(|e| panic!("{name} arm `{}`: {e}", arm.name));
            // Short moves are bound by the acceleration and jerk limits, and pass too; so does
            // no move at all.
            for d in [0.0, 1e-4, 1e-3, 0.01, 0.05, 0.2] {
                let to: Vec<f64> = arm.home.iter().map(|h| h + d).collect();
                let m = JointTrajectory::plan(&arm.chain, &arm.home, &to, arm.speed_scale);
                of_plan(&m)
                    .check(limits)
                    .unwrap_or_else(|e| panic!("{name} arm `{}`, a {d} rad move: {e}", arm.name));
            }
            // The plan at full speed keeps the acceleration and jerk limits too (they bound it
            // then); a move timed by the velocity limits alone does not.
            sampled(1.0)
                .check(limits)
                .unwrap_or_else(|e| panic!("{name} arm `{}` at full speed: {e}", arm.name));
            let velocity_only = JointTrajectory {
                duration_s: arm
                    .chain
                    .joints
                    .iter()
                    .zip(arm.home.iter().zip(&target))
                    .map(|(j, (a, b))| 1.875 * (b - a).abs() / j.max_velocity)
                    .fold(0.0, f64::max),
                ..JointTrajectory::plan(&arm.chain, &arm.home, &target, 1.0)
            };
            let e = of_plan(&velocity_only).check(limits).unwrap_err();
            println!("{name} arm `{}` timed by velocity alone: {e}", arm.name);
            assert!(
                matches!(
                    e,
                    TrajectoryError::Limit {
                        quantity: Quantity::Velocity | Quantity::Acceleration | Quantity::Jerk,
                        ..
                    }
                ),
                "{e}"
            );
        }
    }
}

/// The path planner on the humanoid's real capsule model: for start and goal configurations of
/// its left arm that are both clear of the torso and the bench but whose straight joint path
/// runs into them, RRT-Connect finds a path whose every segment is clear (checked finely), from
/// the start to the goal, and the straight path is kept where it is clear.
#[test]
fn paths_around_the_humanoids_torso_are_clear_end_to_end() {
    use arm_adapters::collision::Scene;
    use arm_adapters::path::{self, arm_is_clear, PathOptions};
    let e = emb("humanoid");
    let ws = Workstation::load(
        config().join(format!("workstations/{}.toml", e.workstation)),
        &e,
        &library().objects,
    )
    .unwrap();
    let scene = Scene {
        bench_top_z_m: ws.bench_top_z_m,
        fixed: e.fixed.clone(),
    };
    assert!(!scene.fixed.is_empty(), "the humanoid has a torso");
    let arm = e.arm("left").unwrap();
    let clear = |q: &[f64]| arm_is_clear(&scene, arm, &arm.geometry, None, 0.0, q);
    let opts = PathOptions::default();
    let limits: Vec<(f64, f64)> = arm.chain.joints.iter().map(|j| (j.min, j.max)).collect();
    let candidates: Vec<Vec<f64>> = path::seeds(&limits, 400, 11)
        .into_iter()
        .filter(|q| clear(q))
        .collect();
    // Pairs whose straight path is blocked.
    let mut blocked = vec![];
    'outer: for (i, a) in candidates.iter().enumerate() {
        for b in &candidates[i + 1..] {
            if !path::segment_free(a, b, 0.01, &clear) {
                blocked.push((a.clone(), b.clone()));
                if blocked.len() == 5 {
                    break 'outer;
                }
            }
        }
    }
    assert_eq!(blocked.len(), 5, "the torso blocks some straight paths");
    let mut found = 0;
    for (a, b) in &blocked {
        let t = std::time::Instant::now();
        match path::plan(a, b, &limits, &clear, &opts) {
            Ok(p) => {
                found += 1;
                assert!(!p.straight);
                assert_eq!(
                    (p.waypoints.first(), p.waypoints.last()),
                    (Some(a), Some(b))
                );
                for w in p.waypoints.windows(2) {
                    assert!(path::segment_free(&w[0], &w[1], opts.check_rad, &clear));
                    assert!(w[1]
                        .iter()
                        .zip(&limits)
                        .all(|(q, (lo, hi))| q >= lo && q <= hi));
                }
                println!(
                    "path of {} segments in {} growths, {:.1} ms",
                    p.waypoints.len() - 1,
                    p.iterations,
                    t.elapsed().as_secs_f64() * 1e3
                );
            }
            Err(e) => println!("no path: {e}"),
        }
    }
    assert!(found >= 4, "found {found} of 5");
    // A clear straight path stays straight.
    let (a, b) = (&candidates[0], &candidates[0]);
    assert!(path::plan(a, b, &limits, &clear, &opts).unwrap().straight);
}
