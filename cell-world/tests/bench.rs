//! The bench world: objects stand in their holders, ride with the hand that took them (only
//! where the hand really is at their grasp), and stay where they are let go of: back in the
//! holder, or fallen onto the bench top.

use std::path::Path;

use arm_adapters::workstation::{plan_holder, Workstation};
use arm_adapters::Embodiment;
use cell_world::bench::{Bench, BenchError, Place};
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
    let bare = b.bodies(&plan.arm).unwrap().len();
    let off = b.take(&plan.arm, tube).unwrap();
    // The arm's bodies now include the tube's parts, where the hand holds them.
    let bodies = b.bodies(&plan.arm).unwrap();
    assert_eq!(bodies.len(), bare + obj.parts.len());
    let hand = b.hand_frame(&plan.arm).unwrap().translation.vector;
    assert!(bodies.iter().any(|(body, c)| matches!(body, arm_adapters::collision::Body::Held { object, .. } if object == tube)
        && (c.a.coords - hand).norm() < 0.2));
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

/// Puts `pipette`'s tip `depth_mm` below `vessel`'s rim on its axis (as an arm would).
fn tip_into(b: &mut Bench, pipette: &str, vessel: &str, depth_mm: f64) {
    let (rim, up, _) = b.mouth(vessel).unwrap();
    let (tip, _) = b.tip(pipette).unwrap();
    let target = rim - up * (depth_mm / 1000.0);
    let i = b.objects.iter().position(|o| o.name == pipette).unwrap();
    b.objects[i].pose.translation.vector += target - tip;
}

fn stroke(plunger_min: f64, plunger_now: f64) -> Vec<protocol::Reading> {
    use tasks::object::Quantity;
    vec![
        protocol::Reading {
            part: "plunger".into(),
            quantity: Quantity::MinDisplacementMm,
            value: plunger_min,
        },
        protocol::Reading {
            part: "plunger".into(),
            quantity: Quantity::DisplacementMm,
            value: plunger_now,
        },
    ]
}

#[test]
fn a_closed_tube_takes_nothing_an_open_one_takes_the_pipette_and_the_tip_draws_only_in_liquid() {
    use tasks::object::Quantity;
    let (emb, ws, lib) = world();
    let mut b = Bench::new(&ws, &emb, &lib.objects);
    let (tube, pip) = ("centrifuge_tube_50ml", "pipette_single");
    assert!(
        b.liquid.closed.iter().any(|c| c == tube),
        "capped at the start"
    );
    b.liquid.pipettes.get_mut(pip).unwrap().holds_ul = 600.0;
    tip_into(&mut b, pip, tube, 15.0);
    let t = b.tip_in(pip, tube).unwrap();
    assert!(!t.open && !t.inside && t.lateral_mm < 1e-6 && (t.depth_mm - 15.0).abs() < 1e-6);
    // Pressed to the first stop (-10 mm) over the capped tube: out it goes, onto the cap.
    let s = b.report(pip, &stroke(-10.2, 0.0)).unwrap();
    assert_eq!(
        (s.dispensed_ul, s.into.clone(), s.drawn_ul),
        (600.0, None, 0.0)
    );
    assert_eq!(b.liquid.vessels[tube], 0.0);
    assert_eq!(b.liquid.spilled_ul, 600.0);
    // The tube hand's world says the cap came off: the tube is open.
    let off = protocol::Reading {
        part: "cap".into(),
        quantity: Quantity::Detached,
        value: 1.0,
    };
    assert!(
        b.report(tube, std::slice::from_ref(&off)).is_none(),
        "a tube is no pipette"
    );
    assert!(b.liquid.closed.is_empty());
    // ... but the aux gripper holds it right over the mouth: nothing can go in yet.
    assert_eq!(b.liquid.covered, [tube]);
    let t = b.tip_in(pip, tube).unwrap();
    assert!(t.open && t.covered && !t.inside, "{t:?}");
    let aside = |mm: f64| protocol::Reading {
        part: "cap".into(),
        quantity: Quantity::AsideMm,
        value: mm,
    };
    // 17 mm aside is within the 17 mm cap's radius + 2 mm; 25 mm is clear.
    b.report(tube, &[off.clone(), aside(17.0)]);
    assert_eq!(b.liquid.covered, [tube]);
    b.report(tube, &[off, aside(25.0)]);
    assert!(b.liquid.covered.is_empty());
    b.liquid.pipettes.get_mut(pip).unwrap().holds_ul = 600.0;
    let s = b.report(pip, &stroke(-10.2, 0.0)).unwrap();
    assert_eq!((s.dispensed_ul, s.into.as_deref()), (600.0, Some(tube)));
    assert_eq!(b.liquid.vessels[tube], 600.0);
    // Back at rest above the liquid: nothing drawn. Not pressed to the stop: nothing at all.
    assert_eq!(s.drawn_ul, 0.0);
    let s = b.report(pip, &stroke(-6.0, 0.0)).unwrap();
    assert_eq!((s.dispensed_ul, s.drawn_ul), (0.0, 0.0));
    // Down into the 1.1 mm of liquid at the bottom: a stroke draws the set volume, what is there.
    let surface = b.tip_in(pip, tube).unwrap().surface_mm;
    tip_into(&mut b, pip, tube, surface + 0.5);
    assert!(b.tip_in(pip, tube).unwrap().in_liquid);
    let s = b.report(pip, &stroke(-10.2, 0.0)).unwrap();
    assert_eq!((s.drawn_ul, s.from.as_deref()), (500.0, Some(tube)));
    assert_eq!(b.liquid.vessels[tube], 100.0);
    // Pressed but still down at the end (not back at rest): it let out, it drew nothing.
    let s = b.report(pip, &stroke(-10.2, -9.0)).unwrap();
    assert_eq!((s.dispensed_ul, s.drawn_ul), (500.0, 0.0));
    assert_eq!(b.liquid.vessels[tube], 600.0);
}

#[test]
fn a_pair_or_reservoir_without_the_liquid_geometry_is_refused_with_line_and_field() {
    let (emb, _, lib) = world();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/workstations");
    let text = std::fs::read_to_string(dir.join("humanoid-bench.toml")).unwrap();
    let parse = |t: &str| Workstation::parse(t, Path::new("w.toml"), &emb, &lib.objects);
    parse(&text).unwrap();
    let cases = [
        (
            text.replace(
                "mouth = \"centrifuge_tube_50ml\"",
                "mouth = \"glass_bottle_250ml\"",
            ),
            "field `mouth`",
            "`glass_bottle_250ml` has no [vessel] table",
        ),
        (
            text.replace("tip = \"pipette_single\"", "tip = \"marker_pen\""),
            "field `tip`",
            "`marker_pen` has no [pipette] table",
        ),
        (
            text.replace("depth_mm = 15.0", "depth_mm = 200.0"),
            "field `depth_mm`",
            "is not inside `centrifuge_tube_50ml`",
        ),
        (
            text.replace("liquid_ul = 20000.0", "liquid_ul = 90000.0"),
            "field `liquid_ul`",
            "reservoir `reservoir`",
        ),
        (
            text.replace("inner_diameter_mm = 40.0", "inner_diameter_mm = -4.0"),
            "field `inner_diameter_mm`",
            "must be a positive number",
        ),
    ];
    for (t, field, msg) in cases {
        assert_ne!(t, text);
        let e = parse(&t).unwrap_err().to_string();
        assert!(
            e.contains("w.toml:") && e.contains(field) && e.contains(msg),
            "{e}"
        );
    }
}
