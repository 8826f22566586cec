//! Failures name their physical cause, from the world: each cause provoked on purpose, and the
//! new user's pump of issue 12 (efforts at the limit, stroke raised, still short) told why.

use std::path::Path;

use hand_agent::eval::{run_trial, EvalBus, TrialResult};
use hand_agent::sim::diagnosis::{SlipKind, Stop};
use tasks::object::{Library, ObjectSpec};
use tasks::HandConfig;

mod common;
use common::{config_dir, setup};

fn parse(cfg: &HandConfig, lib: &Library, text: &str) -> ObjectSpec {
    ObjectSpec::parse(
        text,
        Path::new("objects/new.toml"),
        &lib.procedures,
        &cfg.spec,
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

fn shipped(name: &str) -> String {
    std::fs::read_to_string(config_dir().join("objects").join(format!("{name}.toml"))).unwrap()
}

fn trial(cfg: &HandConfig, lib: &Library, o: &ObjectSpec) -> TrialResult {
    let r = run_trial(cfg, lib, o, EvalBus::Sim, true).unwrap();
    eprintln!("{}: success {}", o.name, r.success);
    for why in &r.reasons {
        eprintln!("  {why}");
    }
    r
}

/// The pump of issue 12: not in Table I, 40 mm barrel, 30 mm actuator, 8 mm range, 2.5 N/mm,
/// 10 N preload, success at 7.5 mm pressed.
fn new_pump(params: &str) -> String {
    format!(
        r#"
name = "new_pump"
label = "lotion pump"
domain = "home"
category = "pump"
procedure = "pump"
operation = "reverse"
mass_g = 200
sources = ["issue 12"]

[params]
{params}

[[parts]]
name = "barrel"
diameter_mm = 40.0
z_mm = [-60.0, 30.0]
x_mm = 70.0

[[parts]]
name = "actuator"
diameter_mm = 30.0
z_mm = [40.0, 62.0]
x_mm = 70.0
mechanism = {{ kind = "linear", range_mm = [-8.0, 0.0], friction_n = 2.0, spring_n_per_mm = 2.5, preload_n = 10.0 }}

[[success]]
part = "actuator"
quantity = "min_displacement_mm"
at_most = "dispensed"
means = "actuator pressed to 7.5 mm"

[[figures]]
part = "actuator"
name = "dispensed"
value = -7.5
range = [-8.0, -7.0]
estimate = "issue 12: the pump dispenses at 7.5 mm of its 8 mm"

[approach]
grasp_xyz_mm = [-70.0, 0.0, 60.0]
grasp_rpy_deg = [0.0, 0.0, 0.0]
pregrasp_mm = [-80.0, 0.0, 0.0]
lift_mm = 50.0
"#
    )
}

fn has(r: &TrialResult, needle: &str) -> bool {
    r.reasons.iter().any(|l| l.contains(needle))
}

fn stops(r: &TrialResult) -> Vec<(usize, Stop)> {
    let w = r.world.as_ref().expect("a world");
    w.diagnosis
        .all_stops()
        .iter()
        .map(|s| (s.joint, s.stop))
        .collect()
}

#[test]
fn the_issue_pump_names_what_stopped_the_actuator() {
    let (cfg, lib) = setup();
    // Trial 5 of the issue: efforts at the limit, stroke raised to 20 mm.
    let params = |sep: f64| {
        format!(
            "separation_mm = {sep}\ntip_mm = 32.0\nstroke_mm = 20.0\nspeed = 20.0\nbody_effort = 800\npart_effort = 800\ntip_effort = 300\nz_effort = 800"
        )
    };
    let r = trial(&cfg, &lib, &parse(&cfg, &lib, &new_pump(&params(36.0))));
    assert!(!r.success);
    assert!(has(&r, "min_displacement_mm is -7.361"), "{:?}", r.reasons);
    // The cause: pressing down, the aux pads reached the wider barrel and closed on it.
    let w = r.world.as_ref().unwrap();
    let i = w.diagnosis.interference.first().expect("interference");
    assert_eq!((i.gripper, i.closed_on, i.also), (1, 0, 1), "{i:?}");
    assert!(has(&r, "aux pads (z "), "{:?}", r.reasons);
    assert!(
        has(&r, "overlapped `barrel` (z -60.0 to 30.0 mm)"),
        "{:?}",
        r.reasons
    );
    // The number to change: grasp the actuator higher, the pads then stay clear of the barrel.
    let r = trial(&cfg, &lib, &parse(&cfg, &lib, &new_pump(&params(40.0))));
    assert!(r.success, "{:?}", r.reasons);
}

#[test]
fn a_plunger_at_its_mechanism_end_stop_says_so() {
    let (cfg, lib) = setup();
    let t = shipped("syringe_20ml").replace("range_mm = [0.0, 45.0]", "range_mm = [0.0, 10.0]");
    let r = trial(&cfg, &lib, &parse(&cfg, &lib, &t));
    assert!(!r.success);
    assert!(
        stops(&r).contains(&(3, Stop::EndStop { part: 1 })),
        "{:?}",
        stops(&r)
    );
    assert!(
        has(&r, "separation stopped at")
            && has(
                &r,
                "at the end stop of `plunger`'s mechanism, range [0, 10] mm"
            ),
        "{:?}",
        r.reasons
    );
}

#[test]
fn a_spring_stronger_than_the_effort_stalls_the_separation() {
    let (cfg, lib) = setup();
    let t = shipped("nasal_spray")
        .replace("spring_n_per_mm = 2.0", "spring_n_per_mm = 30.0")
        .replace("z_effort = 650", "z_effort = 460");
    let r = trial(&cfg, &lib, &parse(&cfg, &lib, &t));
    assert!(!r.success);
    let stall = stops(&r).into_iter().find_map(|(j, s)| match s {
        Stop::Stall { load_n, part, .. } if j == 3 => Some((load_n, part)),
        _ => None,
    });
    let (load_n, part) = stall.unwrap_or_else(|| panic!("a stall on q3: {:?}", stops(&r)));
    assert_eq!(part, Some(1));
    assert!(load_n > 9.0, "spring + preload + friction: {load_n}");
    assert!(
        has(&r, "separation stopped at") && has(&r, "stalled at its effort cap (460/1000"),
        "{:?}",
        r.reasons
    );
    assert!(has(&r, "from `plunger`'s mechanism"), "{:?}", r.reasons);
}

#[test]
fn a_weak_grip_slides_along_the_plunger_and_gives_its_capacity() {
    let (cfg, lib) = setup();
    let t = shipped("nasal_spray")
        .replace("spring_n_per_mm = 2.0", "spring_n_per_mm = 10.0")
        .replace("part_effort = 400", "part_effort = 160")
        .replace("z_effort = 650", "z_effort = 800");
    let r = trial(&cfg, &lib, &parse(&cfg, &lib, &t));
    assert!(!r.success);
    let w = r.world.as_ref().unwrap();
    let s = w
        .diagnosis
        .slips
        .iter()
        .find(|s| s.kind == SlipKind::Along)
        .unwrap_or_else(|| panic!("a slip along: {:?}", w.diagnosis.slips));
    assert_eq!((s.gripper, s.part), (1, 1), "{s:?}");
    assert!(s.load > s.capacity, "{s:?}");
    assert!(has(&r, "aux grip slid along `plunger`"), "{:?}", r.reasons);
    assert!(has(&r, "friction capacity"), "{:?}", r.reasons);
}

#[test]
fn fingertips_that_slip_on_a_cap_give_torque_capacity_against_torque() {
    let (cfg, lib) = setup();
    let t = shipped("centrifuge_tube_50ml").replace("cap_effort = 350", "cap_effort = 155");
    let r = trial(&cfg, &lib, &parse(&cfg, &lib, &t));
    assert!(!r.success);
    let w = r.world.as_ref().unwrap();
    let s = w
        .diagnosis
        .slips
        .iter()
        .find(|s| s.kind == SlipKind::Turning)
        .unwrap_or_else(|| panic!("a turning slip: {:?}", w.diagnosis.slips));
    assert_eq!(s.part, 1, "{s:?}");
    assert!(s.load > s.capacity, "{s:?}");
    assert!(
        has(&r, "fingertips slipped on `cap`") && has(&r, "N·m to turn it"),
        "{:?}",
        r.reasons
    );
}

/// A cap seized on its thread (3 N·m to break loose, far beyond what the fingertips or the
/// pads can give): the failure names why it did not turn, with the torques, not only how far it
/// turned.
#[test]
fn a_seized_cap_names_the_torque_that_did_not_turn_it() {
    let (cfg, lib) = setup();
    let t = shipped("centrifuge_tube_50ml").replace("breakaway_nm = 0.2", "breakaway_nm = 3.0");
    let r = trial(&cfg, &lib, &parse(&cfg, &lib, &t));
    assert!(!r.success);
    assert!(has(&r, "turned 0.00 of"), "{:?}", r.reasons);
    let stalled = r.reasons.iter().any(|w| {
        w.contains("stalled at its effort cap") && w.contains("N·m") && w.contains("`cap`")
    });
    let slipped = has(&r, "fingertips slipped on `cap`") && has(&r, "N·m to turn it");
    assert!(
        stalled || slipped,
        "the fingertips' stall or the pads' slip, in N·m: {:?}",
        r.reasons
    );
}

#[test]
fn a_trigger_spring_that_beats_the_jaw_is_named() {
    let (cfg, lib) = setup();
    let t = shipped("alcohol_bottle")
        .replace("spring_n_per_mm = 2.0", "spring_n_per_mm = 12.0")
        .replace("pull_effort = 500", "pull_effort = 300");
    let r = trial(&cfg, &lib, &parse(&cfg, &lib, &t));
    assert!(!r.success);
    assert!(
        stops(&r).contains(&(4, Stop::Contact { part: 1 })),
        "{:?}",
        stops(&r)
    );
    assert!(
        has(&r, "aux jaw stopped at") && has(&r, "against `trigger`"),
        "{:?}",
        r.reasons
    );
}

#[test]
fn a_joint_at_the_end_of_its_travel_says_so() {
    // A hand whose calibration is 10 mm off on the separation axis: the driver's 50 mm is past
    // the rack's far end, and the world says the joint ended on its own travel.
    use std::sync::{Arc, Mutex};

    use hand_agent::control::JointMove;
    use hand_agent::sim::world::ObjectWorld;
    use hand_agent::{backend, eval};

    let (cfg, lib) = setup();
    let cal = backend::calibration(&cfg)
        .unwrap()
        .expect("left has a calibration");
    let bank = Arc::new(Mutex::new(backend::sim_bank(&cfg, Some(&cal))));
    let mut hand = backend::connect_sim(&cfg, bank.clone()).unwrap();
    let mut zero = cal.zero_counts;
    let d = f64::from(cfg.spec.joints[3].direction);
    zero[3] += (d * 10.0 * cfg.spec.counts_per_mm).round() as i32;
    hand.set_zero(zero);
    let syringe = lib
        .objects
        .iter()
        .find(|o| o.name == "syringe_20ml")
        .unwrap();
    bank.lock().unwrap().place_object(
        cfg.spec.first_id,
        ObjectWorld::new(syringe.clone(), eval::pads(&cfg)),
    );
    let moved = hand.execute(&[JointMove::free(3, 50.0, 20.0, 650)]);
    let b = bank.lock().unwrap();
    let w = b.world(cfg.spec.first_id).unwrap();
    let s = w.diagnosis.all_stops();
    assert!(
        s.iter()
            .any(|s| s.joint == 3 && s.stop == Stop::Travel { upper: true }),
        "{s:?} (move: {moved:?})"
    );
    let lines = w.diagnosis.lines(&w.spec, &w.spec.success);
    assert!(
        lines.iter().any(|l| l.starts_with("separation stopped at")
            && l.contains("at the far end of its travel")),
        "{lines:?}"
    );
}

#[test]
fn a_weak_grip_on_the_pipette_button_is_named_by_the_agents_path_too() {
    // What the agent runs for a `run_procedure` (request::execute_procedure), with the same
    // override the end-to-end test sends: the verdict names the slip.
    use std::sync::{Arc, Mutex};

    use hand_agent::agent::{execute_procedure, ProcedureRequest};
    use hand_agent::backend;

    let (cfg, lib) = setup();
    let cal = backend::calibration(&cfg).unwrap();
    let bank = Arc::new(Mutex::new(backend::sim_bank(&cfg, cal.as_ref())));
    let mut hand = backend::connect_sim(&cfg, bank.clone()).unwrap();
    hand.home().unwrap();
    // As in the bimanual run: the pipette prepared (body clamped, volume set), then dispensed.
    let prep: ProcedureRequest =
        serde_json::from_str(r#"{"object":"pipette_single","procedure":"pipette_prepare","success":[{"part":"knob","quantity":"turns","min":1.35,"means":"volume set"}]}"#)
            .unwrap();
    let done = execute_procedure(&mut hand, Some(&bank), &cfg, &lib, &prep, &mut |_, _| {});
    assert!(
        done.as_ref().is_ok_and(|d| d.success == Some(true)),
        "{done:?}"
    );
    let req: ProcedureRequest = serde_json::from_str(
        r#"{"object":"pipette_single","procedure":"pipette_dispense","params":{"grip_effort":160},"success":[{"part":"plunger","quantity":"min_displacement_mm","max":-9.0,"means":"plunger pressed to the first stop"}]}"#,
    )
    .unwrap();
    let done = execute_procedure(&mut hand, Some(&bank), &cfg, &lib, &req, &mut |_, _| {}).unwrap();
    eprintln!("{done:?}");
    assert_eq!(done.success, Some(false));
    assert!(
        done.reasons
            .iter()
            .any(|r| r.contains("grip slid along `plunger`")),
        "{:?}",
        done.reasons
    );
}

#[test]
fn pads_mostly_on_the_cap_that_reach_a_wider_body_say_they_closed_on_it() {
    // A jar whose body turns out wider than its cap (90 against 88 mm), with the aux pads set
    // low enough to reach the body's top by about 4 mm: the jaw closes on the body, so the cap
    // never turns, and the verdict says which pads met what.
    let (cfg, lib) = setup();
    let text = shipped("peanut_butter_jar")
        .replace("diameter_mm = 85.0", "diameter_mm = 90.0")
        .replace("separation_mm = 32.0", "separation_mm = 26.0");
    let r = trial(&cfg, &lib, &parse(&cfg, &lib, &text));
    assert!(!r.success);
    assert!(has(&r, "turned 0.00 of 1 engaged turns"), "{:?}", r.reasons);
    let w = r.world.as_ref().unwrap();
    let i = w.diagnosis.interference.first().expect("interference");
    assert_eq!((i.gripper, i.closed_on, i.also), (1, 0, 1), "{i:?}");
    assert!(i.closing_on_mm.is_some_and(|on| on > i.overlap_mm), "{i:?}");
    assert!(
        has(&r, "aux pads (z ")
            && has(&r, "were on `cap` by ")
            && has(&r, "but reached `body` (z -60.0 to 30.0 mm)"),
        "{:?}",
        r.reasons
    );
    // The shipped jar (body 85 mm, pads from 32 mm) has none of it.
    let r = trial(
        &cfg,
        &lib,
        &parse(&cfg, &lib, &shipped("peanut_butter_jar")),
    );
    assert!(r.success, "{:?}", r.reasons);
    assert!(r.world.unwrap().diagnosis.interference.is_empty());
}

#[test]
fn a_cap_that_came_off_is_carried_aside_by_the_aux_fingertips_and_back_to_close() {
    use hand_agent::simulated::SimulatedHand;
    use protocol::ProcedureRequest;
    use tasks::object::Quantity;
    let (cfg, lib) = setup();
    let mut h = SimulatedHand::new(&cfg).unwrap();
    h.home().unwrap();
    let tube = "centrifuge_tube_50ml";
    let aside = |v: &hand_agent::simulated::Verdict| {
        v.readings
            .iter()
            .find(|r| r.part == "cap" && r.quantity == Quantity::AsideMm)
            .map(|r| r.value)
            .unwrap()
    };
    let open = h
        .run(
            &lib,
            &ProcedureRequest {
                object: tube.into(),
                ..Default::default()
            },
        )
        .unwrap();
    assert_eq!(open.success, Some(true), "{:?}", open.reasons);
    assert!(aside(&open).abs() < 1.0, "the cap comes off on the axis");
    let req = ProcedureRequest {
        object: tube.into(),
        procedure: Some("cap_aside".into()),
        params: [("aside_mm".to_string(), 25.0)].into(),
        success: Some(vec![]),
        ..Default::default()
    };
    let moved = h.run(&lib, &req).unwrap();
    assert_eq!(moved.success, Some(true), "{:?}", moved.reasons);
    assert!((aside(&moved) - 25.0).abs() < 2.0, "{}", aside(&moved));
    // Closing starts with the fingertips back at their place: the cap is over the mouth again
    // and catches the thread.
    let close = h
        .run(
            &lib,
            &ProcedureRequest {
                object: tube.into(),
                reverse: true,
                params: [("lift_mm".to_string(), 0.0)].into(),
                ..Default::default()
            },
        )
        .unwrap();
    assert!(aside(&close).abs() < 1e-9, "{}", aside(&close));
    let detached = close
        .readings
        .iter()
        .find(|r| r.part == "cap" && r.quantity == Quantity::Detached)
        .unwrap();
    assert_eq!(detached.value, 0.0, "{:?}", close.reasons);
}

/// A cap held tight (pads that do not slip) but too stiff for the fingertips' effort: the
/// fingertip joints stall at their cap, and the line gives the torque they could apply against
/// the thread's breakaway, in N·m.
#[test]
fn fingertips_that_stall_on_a_stiff_cap_give_the_torque_they_could_apply() {
    let (cfg, lib) = setup();
    let t = shipped("centrifuge_tube_50ml")
        .replace("breakaway_nm = 0.2", "breakaway_nm = 1.0")
        .replace("twist_effort = 450", "twist_effort = 200")
        .replace("cap_effort = 350", "cap_effort = 800");
    let r = trial(&cfg, &lib, &parse(&cfg, &lib, &t));
    assert!(!r.success);
    let line = r
        .reasons
        .iter()
        .find(|w| {
            w.contains("stalled at its effort cap") && w.contains("fingertips could turn `cap`")
        })
        .unwrap_or_else(|| panic!("a fingertip stall in N·m: {:?}", r.reasons));
    assert!(line.contains("breakaway 1.000 N·m"), "{line}");
    // The figures: what they could give is below what it took.
    let nm: Vec<f64> = line
        .split(" N·m")
        .filter_map(|p| p.rsplit(' ').next()?.parse().ok())
        .collect();
    assert!(nm.len() >= 2 && nm[0] < nm[1], "{nm:?} in {line}");
}
