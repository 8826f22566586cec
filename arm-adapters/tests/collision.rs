//! The collision sweep against a brute-force reference: random two-arm motions on the dual-Panda
//! bench, checked by the sweep at its resolution and by dense sampling without any allowance.
//! The sweep never misses a contact the reference finds; what it reports beyond the reference
//! is a near miss within its resolution.

use std::path::Path;

use arm_adapters::collision::{arm_bodies, check, contacts, Move, Scene, Timeline};
use arm_adapters::{Embodiment, JointTrajectory};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const RES_M: f64 = 0.005;

fn embodiment() -> Embodiment {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/embodiments");
    Embodiment::load(
        dir.join("dual-panda.toml"),
        &["left".into(), "right".into()],
    )
    .unwrap()
}

/// The arms' configurations at `t` (each holds its goal after its move).
fn sample(moves: &[(f64, JointTrajectory)], t: f64) -> Vec<Vec<f64>> {
    moves
        .iter()
        .map(|(s, tr)| tr.sample((t - s).max(0.0)).0)
        .collect()
}

/// Dense sampling, no allowance: the first time anything touches.
fn reference(
    emb: &Embodiment,
    scene: &Scene,
    moves: &[(f64, JointTrajectory)],
    inflate: f64,
    n: usize,
) -> Option<f64> {
    let end = moves
        .iter()
        .map(|(s, tr)| s + tr.duration_s)
        .fold(0.0, f64::max);
    (0..=n).map(|k| end * k as f64 / n as f64).find(|&t| {
        let qs = sample(moves, t);
        let bodies: Vec<_> = emb
            .arms
            .iter()
            .zip(&qs)
            .map(|(a, q)| arm_bodies(a, &a.geometry, q, None))
            .collect();
        !contacts(scene, &bodies, &[inflate, inflate]).is_empty()
    })
}

#[test]
fn random_two_arm_motions_the_sweep_misses_nothing_the_dense_reference_finds() {
    let mut emb = embodiment();
    // The bases 0.7 m apart instead of 1.2 m, and a bench just below them: contacts are common.
    emb.arms[1].base.translation.vector.y = 0.1;
    let scene = Scene {
        bench_top_z_m: -0.02,
        fixed: vec![],
    };
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let (mut hits, mut clear, mut near) = (0, 0, 0);
    for case in 0..60 {
        // Each arm from a random pose near home to another, started a little apart.
        let moves: Vec<(f64, JointTrajectory)> = emb
            .arms
            .iter()
            .map(|a| {
                let pick = |rng: &mut ChaCha8Rng| -> Vec<f64> {
                    a.chain
                        .joints
                        .iter()
                        .zip(&a.home)
                        .map(|(j, h)| (h + rng.random_range(-1.5..1.5)).clamp(j.min, j.max))
                        .collect()
                };
                let from = pick(&mut rng);
                let to = pick(&mut rng);
                (
                    rng.random_range(0.0..0.5),
                    JointTrajectory::plan(&a.chain, &from, &to, 1.0),
                )
            })
            .collect();
        let timelines: Vec<Timeline> = emb
            .arms
            .iter()
            .zip(&moves)
            .map(|(a, (s, tr))| Timeline {
                arm: a,
                geometry: &a.geometry,
                start: tr.from.clone(),
                moves: vec![Move {
                    start_s: *s,
                    trajectory: tr.clone(),
                    by: format!("case {case}"),
                    held: None,
                }],
            })
            .collect();
        let sweep = check(&scene, &timelines, RES_M);
        let truth = reference(&emb, &scene, &moves, 0.0, 30_000);
        match (&sweep, truth) {
            (None, Some(t)) => panic!("case {case}: the sweep missed a contact at t = {t:.3} s"),
            (Some(_), Some(_)) => hits += 1,
            (None, None) => clear += 1,
            (Some(c), None) => {
                // Beyond the reference: only a near miss within the resolution.
                assert!(
                    reference(&emb, &scene, &moves, RES_M, 30_000).is_some(),
                    "case {case}: reported {c:?}, but nothing comes within {RES_M} m"
                );
                near += 1;
            }
        }
    }
    eprintln!("{hits} contacts found by both, {clear} clear for both, {near} near misses");
    assert!(
        hits >= 10 && clear >= 10,
        "the cases should include both: {hits} hits, {clear} clear"
    );
}

#[test]
fn two_arms_reaching_for_the_same_point_collide_and_the_report_names_both() {
    let emb = embodiment();
    let scene = Scene {
        bench_top_z_m: -1.0,
        fixed: vec![],
    };
    // Both hands to the middle of the bench, 0.3 m up.
    let goal = nalgebra::Isometry3::translation(0.45, 0.0, 0.3);
    let opts = arm_adapters::IkOptions::default();
    let timelines: Vec<Timeline> = emb
        .arms
        .iter()
        .map(|a| {
            let q = a
                .chain
                .ik(&a.flange_target(&goal), &a.home, &a.home, &opts)
                .map(|s| s.q)
                .unwrap_or_else(|e| panic!("{e}"));
            Timeline {
                arm: a,
                geometry: &a.geometry,
                start: a.home.clone(),
                moves: vec![Move {
                    start_s: 0.0,
                    trajectory: JointTrajectory::plan(&a.chain, &a.home, &q, 0.1),
                    by: format!("reach_{}", a.name),
                    held: None,
                }],
            }
        })
        .collect();
    let c = check(&scene, &timelines, RES_M).expect("a collision");
    let text = format!("{} / {}", c.contact.a, c.contact.b);
    assert!(
        text.contains("arm `left`") && text.contains("arm `right`"),
        "{text}"
    );
    assert_eq!(c.during.len(), 2, "{c:?}");
    // Each arm alone is clear.
    for tl in &timelines {
        assert!(check(&scene, std::slice::from_ref(tl), RES_M).is_none());
    }
}

#[test]
fn an_arm_without_collision_geometry_or_a_role_without_an_arm_is_refused_with_its_field() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/embodiments");
    let text = std::fs::read_to_string(dir.join("panda.toml")).unwrap();
    let hands = ["left".to_string(), "right".to_string()];
    let parse = |t: &str| Embodiment::parse(t, Path::new("embodiments/x.toml"), &hands);
    assert!(parse(&text).is_ok());
    let i = text.find("[arms.collision]").unwrap();
    let e = parse(&text[..i]).unwrap_err();
    assert_eq!(e.field(), Some("collision"), "{e}");
    assert!(e.to_string().contains("no collision geometry"), "{e}");
    let e =
        parse(&text.replace("link_radii_m = [0.075, 0.075", "link_radii_m = [0.075")).unwrap_err();
    assert_eq!(e.field(), Some("collision.link_radii_m"), "{e}");
    let e = parse(&text.replace("tube_hand = \"arm\"", "tube_hand = \"elbow\"")).unwrap_err();
    assert_eq!(e.field(), Some("roles.tube_hand"), "{e}");
    assert!(e.to_string().contains("x.toml:"), "{e}");
}
