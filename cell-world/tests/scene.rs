//! The cell as frames and bodies: the frames compose to the arms' forward kinematics and the
//! hand model's fingertips, every body hangs from a frame that exists, and every object's frame
//! is where the bench world puts it.

use std::collections::BTreeMap;
use std::path::Path;

use arm_adapters::workstation::Workstation;
use arm_adapters::Embodiment;
use cell_world::bench::Bench;
use cell_world::scene::{
    arm_frame, cell_pose, compose, geometry, hand_frames, object_frame, tip_frame,
};
use nalgebra::Point3;
use protocol::cell::{ArmSource, WORLD};
use tasks::hand::{fingertips, HandSpec};
use tasks::object::Library;
use tasks::HandConfig;

fn cell(embodiment: &str) -> (Workstation, Embodiment, Bench, BTreeMap<String, HandSpec>) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let hands: BTreeMap<String, HandSpec> = ["left", "right"]
        .iter()
        .map(|h| {
            let c = HandConfig::load(dir.join(format!("hands/{h}.toml"))).unwrap();
            (h.to_string(), c.spec)
        })
        .collect();
    let lib = Library::load(&dir, &hands["left"]).unwrap();
    let names: Vec<String> = hands.keys().cloned().collect();
    let emb = Embodiment::load(dir.join(format!("embodiments/{embodiment}.toml")), &names).unwrap();
    let ws = Workstation::load(
        dir.join(format!("workstations/{}.toml", emb.workstation)),
        &emb,
        &lib.objects,
    )
    .unwrap();
    let bench = Bench::new(&ws, &emb, &lib.objects);
    (ws, emb, bench, hands)
}

#[test]
fn the_frames_compose_to_forward_kinematics_and_every_body_hangs_from_a_known_frame() {
    for embodiment in ["humanoid", "dual-panda"] {
        let (ws, emb, mut bench, hands) = cell(embodiment);
        let g = geometry("r", &ws, &emb, &bench, &hands);
        assert!(g.check().is_ok(), "{:?}", g.check());
        for a in &emb.arms {
            let q: Vec<f64> = a
                .home
                .iter()
                .enumerate()
                .map(|(i, v)| v + 0.1 * i as f64)
                .collect();
            bench.set_arm(&a.name, &q).unwrap();
        }
        let p = cell_pose("r", 1, 0.0, &emb, &bench, &|_| ArmSource::Plan);
        assert!(p.check().is_ok());
        let mut all = g.fixed.clone();
        all.extend(p.frames.clone());
        let q_mm = [5.0, 10.0, 12.0, 20.0, 6.0, 8.0, 9.0];
        for h in hands.keys() {
            all.extend(hand_frames(h, &q_mm));
        }
        for a in &emb.arms {
            let q = bench.joints(&a.name).unwrap();
            let want = a.base * a.chain.fk(q);
            let got = compose(&all, &arm_frame(&a.name, "flange")).unwrap();
            assert!((got.translation.vector - want.translation.vector).norm() < 1e-9);
            assert!(got.rotation.angle_to(&want.rotation) < 1e-9);
            let tip = compose(&all, &tip_frame(&a.hand, 3)).unwrap();
            let want_tip = a.hand_pose(q) * Point3::from(fingertips(&q_mm)[2] / 1000.0);
            assert!((tip.translation.vector - want_tip.coords).norm() < 1e-9);
        }
        for b in &g.bodies {
            assert!(
                b.frame == WORLD || all.iter().any(|f| f.child == b.frame),
                "{} hangs from {}",
                b.id,
                b.frame
            );
        }
        // Ids are unique (a view keys its meshes by them).
        let ids: std::collections::BTreeSet<&str> =
            g.bodies.iter().map(|b| b.id.as_str()).collect();
        assert_eq!(ids.len(), g.bodies.len());
        for o in &bench.objects {
            let t = compose(&all, &object_frame(&o.name)).unwrap();
            assert!((t.translation.vector - (o.pose * o.grasp).translation.vector).norm() < 1e-9);
        }
        // A frame missing on the way composes to nothing.
        assert!(compose(&p.frames, &arm_frame(&emb.arms[0].name, "flange")).is_none());
    }
}
