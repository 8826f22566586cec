//! The bench world: objects stand in their holders, ride with the hand that took them (only
//! where the hand really is at their grasp), and stay where they are let go of: back in the
//! holder, or fallen onto the bench top.

use std::path::Path;

use arm_adapters::bench::{Bench, BenchError, Place};
use arm_adapters::workstation::{plan_holder, Workstation};
use arm_adapters::Embodiment;
use tasks::object::Library;
use tasks::HandConfig;

fn world() -> (Embodiment, Workstation, Library) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let hand = HandConfig::load(dir.join("hands/left.toml")).unwrap();
    let lib = Library::load(&dir, &hand.spec).unwrap();
    let emb = Embodiment::load(
        dir.join("embodiments/humanoid.toml"),
        &["left".into(), "right".into()],
    )
    .unwrap();
    let ws = Workstation::load(
        dir.join("workstations/humanoid-bench.toml"),
        &emb,
        &lib.objects,
    )
    .unwrap();
    (emb, ws, lib)
}

#[test]
fn a_taken_object_rides_with_the_hand_and_falls_where_it_is_let_go() {
    let (emb, ws, lib) = world();
    let mut b = Bench::new(&ws, &emb, &lib.objects);
    assert_eq!(b.objects.len(), ws.holders.len());
    assert!(b.objects.iter().all(|o| o.place == Place::Holder));
    let tube = "centrifuge_tube_50ml";
    // At home the hand is nowhere near the tube: it cannot have closed on it.
    let e = b.take("left", tube).unwrap_err();
    assert!(
        matches!(&e, BenchError::NotAtGrasp { off_mm, .. } if *off_mm > 50.0),
        "{e}"
    );
    assert!(e.to_string().contains("mm from the grasp"), "{e}");
    let holder = ws.holders.iter().find(|h| h.object == tube).unwrap();
    let obj = lib.objects.iter().find(|o| o.name == tube).unwrap();
    let plan = plan_holder(&ws, &emb, holder, obj).unwrap();
    let q = |w: &str| {
        plan.waypoints
            .iter()
            .find(|p| p.name == w)
            .unwrap()
            .joints
            .clone()
    };
    b.set_arm(&plan.arm, &q("grasp")).unwrap();
    let off = b.take(&plan.arm, tube).unwrap();
    assert!(
        off < 1e-3,
        "IK puts the hand within 1 mm of the grasp: {off}"
    );
    assert_eq!(b.held_by(&plan.arm).unwrap().name, tube);
    // The other arm cannot take what this one holds.
    let other = if plan.arm == "left" { "right" } else { "left" };
    assert!(matches!(
        b.take(other, tube),
        Err(BenchError::AlreadyHeld { .. }) | Err(BenchError::NotAtGrasp { .. })
    ));
    // Lifted: the tube rises with the hand by the approach's lift.
    b.set_arm(&plan.arm, &q("lift")).unwrap();
    let lifted = b.object(tube).unwrap().pose.translation.vector;
    let dz = lifted.z - holder.pose.translation.vector.z;
    assert!(
        (dz - obj.approach.lift_mm / 1000.0).abs() < 1e-3,
        "lifted {dz} m"
    );
    let moved = b.moved();
    assert_eq!(moved.len(), 1);
    assert_eq!(moved[0].object, tube);
    // Let go of in the air: it falls onto the bench top from its seat's height.
    let (name, place) = b.let_go(&plan.arm).unwrap();
    assert_eq!(name, tube);
    let Place::Bench { fell_m } = place else {
        panic!("{place:?}")
    };
    assert!(
        (fell_m - (lifted.z - ws.bench_top_z_m)).abs() < 1e-9,
        "{fell_m}"
    );
    assert!((b.object(tube).unwrap().pose.translation.vector.z - ws.bench_top_z_m).abs() < 1e-12);
    assert!(b.held_by(&plan.arm).is_none());
    assert!(b.let_go(&plan.arm).is_none(), "nothing left to let go of");
}

#[test]
fn an_object_put_back_at_its_grasp_is_in_its_holder_again() {
    let (emb, ws, lib) = world();
    let mut b = Bench::new(&ws, &emb, &lib.objects);
    let tube = "centrifuge_tube_50ml";
    let holder = ws.holders.iter().find(|h| h.object == tube).unwrap();
    let obj = lib.objects.iter().find(|o| o.name == tube).unwrap();
    let plan = plan_holder(&ws, &emb, holder, obj).unwrap();
    let grasp = plan.waypoints.iter().find(|w| w.name == "grasp").unwrap();
    let lift = plan.waypoints.iter().find(|w| w.name == "lift").unwrap();
    b.set_arm(&plan.arm, &grasp.joints).unwrap();
    b.take(&plan.arm, tube).unwrap();
    b.set_arm(&plan.arm, &lift.joints).unwrap();
    b.set_arm(&plan.arm, &grasp.joints).unwrap();
    assert_eq!(b.let_go(&plan.arm).unwrap().1, Place::Holder);
    assert!(b.moved().is_empty());
    // Bad input is an error, not a panic.
    assert!(matches!(
        b.set_arm("tail", &grasp.joints),
        Err(BenchError::NoArm(_))
    ));
    assert!(matches!(
        b.set_arm(&plan.arm, &[0.0]),
        Err(BenchError::Joints { .. })
    ));
    assert!(matches!(
        b.take(&plan.arm, "unicorn"),
        Err(BenchError::NoObject(_))
    ));
}
