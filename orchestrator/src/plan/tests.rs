//! The plan's unit tests: timelines, refusals, the bench world's checks.

use super::*;

/// The humanoid bench with the tube hand's pair pose 50 mm lower: the tube it holds (its
/// seat 60 mm below the hand) goes 10 mm into the bench top during `position`.
pub(crate) fn crossed_workstation(ctx: &Context) -> Workstation {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let wtext = std::fs::read_to_string(dir.join("workstations/humanoid-bench.toml"))
        .unwrap()
        .replace(
            "first = { xyz_m = [0.20, 0.14, 0.10]",
            "first = { xyz_m = [0.20, 0.14, 0.05]",
        );
    Workstation::parse(
        &wtext,
        Path::new("humanoid-bench.toml"),
        ctx.embodiment,
        &ctx.library.objects,
    )
    .unwrap()
}

pub(crate) fn with_ctx<R>(f: impl FnOnce(&Context) -> R) -> R {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let mut hands = BTreeMap::new();
    for h in ["left", "right"] {
        let c = HandConfig::load(dir.join(format!("hands/{h}.toml"))).unwrap();
        hands.insert(h.to_string(), c);
    }
    let names: Vec<String> = hands.keys().cloned().collect();
    let emb = Embodiment::load(dir.join("embodiments/humanoid.toml"), &names).unwrap();
    let lib = Library::load(&dir, &hands["left"].spec).unwrap();
    let ws = Workstation::load(
        dir.join("workstations/humanoid-bench.toml"),
        &emb,
        &lib.objects,
    )
    .unwrap();
    f(&Context {
        embodiment: &emb,
        workstation: &ws,
        library: &lib,
        hands: &hands,
    })
}

fn parse(text: &str) -> Result<Protocol, ProtocolError> {
    with_ctx(|ctx| Protocol::parse(text, Path::new("p.toml"), ctx))
}

#[test]
fn the_timeline_and_critical_path_follow_the_longest_chain() {
    let p = parse(
        r#"
name = "t"
description = "waits only"
[[nodes]]
id = "a"
wait_s = 2.0
[[nodes]]
id = "b"
wait_s = 5.0
[[nodes]]
id = "c"
wait_s = 1.0
after = ["a", "b"]
[[nodes]]
id = "d"
wait_s = 0.5
after = ["a"]
"#,
    )
    .unwrap();
    assert_eq!(p.critical_path, ["b", "c"]);
    assert!((p.predicted_makespan_s - 6.0).abs() < 1e-12);
    assert!((p.serial_s - 8.5).abs() < 1e-12);
    assert_eq!(p.predicted_start, [0.0, 0.0, 5.0, 2.0]);
    assert_eq!(p.dependents(0), [2, 3]);
}

#[test]
fn structure_errors_are_named() {
    let e = parse(
        "name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"a\"\nwait_s = 1.0\nafter = [\"zz\"]\n",
    )
    .unwrap_err();
    assert!(e.to_string().contains("comes after `zz`"), "{e}");
    let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"a\"\nwait_s = 1.0\nafter = [\"b\"]\n[[nodes]]\nid = \"b\"\nwait_s = 1.0\nafter = [\"a\"]\n").unwrap_err();
    assert!(e.to_string().contains("cycle"), "{e}");
    let e = parse(
        "name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"a\"\nwait_s = 1.0\nhand = \"left\"\n",
    )
    .unwrap_err();
    assert!(e.to_string().contains("exactly one of"), "{e}");
    let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"a\"\nrelease = \"left\"\n[[nodes]]\nid = \"b\"\narm = \"left\"\nobject = \"centrifuge_tube_50ml\"\n").unwrap_err();
    assert!(e.to_string().contains("can run at the same time"), "{e}");
}

#[test]
fn a_hand_cannot_hold_what_its_arm_never_brought_it_to_and_held_objects_ride() {
    // Opening the tube with the arm still at home (the holder to support it): the hand's
    // world would hold a tube that stands in its holder a third of a metre away.
    let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"open\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nin_holder = true\n").unwrap_err();
    let e = e.to_string();
    assert!(
        e.contains("node `open`") && e.contains("mm from the grasp its object file names"),
        "{e}"
    );
    // Approached, grasped, lifted: it is taken, and the lift carries it 50 mm up; then the
    // hand works it in the air.
    let p = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"to\"\narm = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nto = \"grasp\"\n[[nodes]]\nid = \"take\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nprocedure = \"grasp\"\nsuccess = []\nafter = [\"to\"]\n[[nodes]]\nid = \"up\"\narm = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nto = \"lift\"\nafter = [\"take\"]\n[[nodes]]\nid = \"open\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nafter = [\"up\"]\n").unwrap();
    assert!(p.nodes[0].predicted_objects.is_empty());
    let held = &p.nodes[1].predicted_objects;
    assert_eq!(held.len(), 1);
    assert!(matches!(&held[0].place, cell_world::bench::Place::Held { arm, .. } if arm == "left"));
    let up = &p.nodes[2].predicted_objects[0];
    assert!(
        (up.xyz_m[2] - held[0].xyz_m[2] - 0.05).abs() < 1e-3,
        "{up:?}"
    );
}

#[test]
fn a_hand_works_an_object_in_its_holder_only_if_the_node_says_the_holder_supports_it() {
    let open_in_holder = "name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"to\"\narm = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\n[[nodes]]\nid = \"open\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nafter = [\"to\"]\n";
    let e = parse(open_in_holder).unwrap_err().to_string();
    assert!(
        e.contains("node `open` works `centrifuge_tube_50ml` while it stands in its holder")
            && e.contains("procedure = \"grasp\"")
            && e.contains("in_holder = true"),
        "{e}"
    );
    parse(&open_in_holder.replace("after = [\"to\"]", "after = [\"to\"]\nin_holder = true"))
        .unwrap();
}

fn transfer() -> String {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    std::fs::read_to_string(dir.join("protocols/bimanual-transfer.toml")).unwrap()
}

#[test]
fn the_transfer_moves_the_set_volume_from_the_reservoir_into_the_tube() {
    let p = parse(&transfer()).unwrap();
    let at = |id: &str| {
        let n = p.nodes.iter().find(|n| n.id == id).unwrap();
        (n.predicted_liquid.clone(), n.tip_check.clone())
    };
    // 1.5 knob turns from 500 µL at 100 µL a turn (the simulated knob turns 1.475).
    let (l, _) = at("aspirate");
    let drawn = l.pipettes["pipette_single"].holds_ul;
    assert!((drawn - 650.0).abs() <= 10.0, "{drawn}");
    assert!((l.vessels["reservoir"] - (20_000.0 - drawn)).abs() < 1e-9);
    let (l, tip) = at("dispense");
    assert_eq!(l.vessels["centrifuge_tube_50ml"], drawn);
    assert_eq!(l.pipettes["pipette_single"].holds_ul, 0.0);
    assert_eq!(l.spilled_ul, 0.0);
    assert!(tip.is_none());
    let (_, tip) = at("position");
    assert!(tip.is_some_and(|t| !t.in_liquid && t.vessel == "centrifuge_tube_50ml"));
}

#[test]
fn a_tip_beside_the_mouth_above_it_or_into_a_closed_tube_fails_the_position_check() {
    let offset = |o: &str| {
        transfer().replace(
            "pair = \"pipette-over-tube\"\n",
            &format!("pair = \"pipette-over-tube\"\noffset_mm = {o}\n"),
        )
    };
    let e = parse(&offset("[20.0, 0.0, 0.0]")).unwrap_err().to_string();
    assert!(
        e.contains("node `position`")
            && e.contains("tip 20.0 mm off `centrifuge_tube_50ml`'s axis, beside its mouth"),
        "{e}"
    );
    let e = parse(&offset("[0.0, 0.0, 25.0]")).unwrap_err().to_string();
    assert!(e.contains("tip 10.0 mm above the rim"), "{e}");
    // Deep in: the tip would be below the rim and that is fine until it meets liquid; a
    // 1 mm offset stays inside the 12.75 mm of room.
    parse(&offset("[1.0, 0.0, 0.0]")).unwrap();
    // The tube never opened (no turns, no lift; judged as still capped): nothing goes in.
    let closed = transfer().replace(
        "id = \"open_tube\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\n",
        "id = \"open_tube\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nparams = { revs = 0.0, lift_mm = 0.0 }\nsuccess = [{ part = \"cap\", quantity = \"detached\", max = 0.0, means = \"cap still on\" }]\n",
    );
    // (Its fingertips still slide aside: nothing comes with them.)
    let closed = closed.replace(
        "success = [{ part = \"cap\", quantity = \"aside_mm\", min = 20.0, means = \"cap clear of the mouth\" }]",
        "success = []",
    );
    assert_ne!(closed, transfer());
    let e = parse(&closed).unwrap_err().to_string();
    assert!(
        e.contains("`centrifuge_tube_50ml` is closed (its cap is on): the tip cannot enter it"),
        "{e}"
    );
}

#[test]
fn a_cap_that_came_off_but_hangs_over_the_mouth_keeps_the_tip_out() {
    let t = transfer();
    let a = t.find("# The cap came off in the aux gripper").unwrap();
    let b = t.find("[[nodes]]\nid = \"approach_pipette\"").unwrap();
    let without = format!("{}{}", &t[..a], &t[b..]).replace(
        "after = [\"cap_aside\", \"withdraw\"]",
        "after = [\"open_tube\", \"withdraw\"]",
    );
    let e = parse(&without).unwrap_err().to_string();
    assert!(
        e.contains("node `position`")
            && e.contains("the cap that came off `centrifuge_tube_50ml` is still over its mouth"),
        "{e}"
    );
}

#[test]
fn liquid_nodes_with_no_vessel_or_no_pipette_are_refused_with_the_field() {
    let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"d\"\narm = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\ndip = \"reservoir\"\n").unwrap_err().to_string();
    assert!(
        e.contains("p.toml:") && e.contains("field `object`") && e.contains("no [pipette] table"),
        "{e}"
    );
    let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"d\"\narm = \"pipette_hand\"\nobject = \"pipette_single\"\ndip = \"sink\"\n").unwrap_err().to_string();
    assert!(
        e.contains("field `dip`") && e.contains("`sink` is neither a reservoir"),
        "{e}"
    );
    let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"w\"\nwait_s = 1.0\nexpect_liquid = { vessel = \"pipette_single\", ul = 1.0, tolerance_ul = 1.0 }\n").unwrap_err().to_string();
    assert!(e.contains("field `expect_liquid`"), "{e}");
    let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"w\"\nwait_s = 1.0\noffset_mm = [1.0, 0.0, 0.0]\n").unwrap_err().to_string();
    assert!(e.contains("belongs to a pair node"), "{e}");
    // Dipping before the hand holds the pipette.
    let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"d\"\narm = \"pipette_hand\"\nobject = \"pipette_single\"\ndip = \"reservoir\"\n").unwrap_err().to_string();
    assert!(e.contains("does not hold `pipette_single`"), "{e}");
}

#[test]
fn roles_resolve_to_the_embodiments_arms_and_an_unknown_one_lists_them() {
    // `tube_hand` is the humanoid's left arm (and its hand `left`): the same resource.
    let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"a\"\nrelease = \"tube_hand\"\n[[nodes]]\nid = \"b\"\narm = \"left\"\nobject = \"centrifuge_tube_50ml\"\n").unwrap_err();
    assert!(e.to_string().contains("can run at the same time"), "{e}");
    let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"a\"\narm = \"cap_hand\"\nobject = \"centrifuge_tube_50ml\"\n").unwrap_err();
    let e = e.to_string();
    assert!(
        e.contains("unknown arm or role `cap_hand`") && e.contains("tube_hand = left"),
        "{e}"
    );
}
