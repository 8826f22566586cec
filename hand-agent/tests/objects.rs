//! The object library in the simulated world: the nominal trials succeed because the world says
//! so, and wrong parameters fail for the right reason (slip, too few strokes, a missed part, an
//! effort below the floor), with the reason in the result.

use hand_agent::eval::{
    evaluate, perturbed, run_trial, EvalBus, EvalOptions, Perturb, TrialResult,
};
use hand_agent::sim::world::SEATED_TURNS;
use rand::SeedableRng;
use tasks::object::{Criterion, Library, Mechanism, ObjectSpec, Operation};
use tasks::HandConfig;

mod common;
use common::{config_dir, setup};

fn object(lib: &Library, name: &str) -> ObjectSpec {
    lib.objects.iter().find(|o| o.name == name).unwrap().clone()
}

fn trial(cfg: &HandConfig, lib: &Library, o: &ObjectSpec) -> TrialResult {
    let r = run_trial(cfg, lib, o, EvalBus::Sim, true).unwrap();
    eprintln!("{}: success {} {:?}", o.name, r.success, r.reasons);
    r
}

fn reasons(r: &TrialResult) -> String {
    r.reasons.join(" | ")
}

#[test]
fn every_object_succeeds_at_nominal_conditions_as_the_world_judges() {
    let (cfg, lib) = setup();
    let opt = EvalOptions {
        trials: 1,
        perturb: Perturb::default(),
        seed: 1,
        bus: EvalBus::Sim,
        only: vec![],
        home: true,
        jobs: 0,
    };
    let r = evaluate(&cfg, &lib, &opt).unwrap();
    let failed: Vec<_> = r
        .objects
        .iter()
        .filter(|o| o.successes != o.trials)
        .map(|o| (&o.name, &o.failure_reasons))
        .collect();
    assert!(failed.is_empty(), "{failed:#?}");
    assert_eq!((r.total_successes, r.total_trials), (35, 35));
    assert!(
        r.sim_s > 35.0 * 10.0,
        "each trial homes and runs: {} s",
        r.sim_s
    );
}

#[test]
fn the_cap_is_measured_from_contact_and_really_comes_off() {
    let (cfg, lib) = setup();
    let r = trial(&cfg, &lib, &object(&lib, "centrifuge_tube_50ml"));
    assert!(r.success, "{}", reasons(&r));
    // The aux jaw's contact position is the cap radius (34 mm cap, squeezed a little).
    let rad = r.measured["cap_radius"];
    assert!((16.0..17.0).contains(&rad), "cap radius {rad}");
    // ceil(max(1.6 revs x 2 pi r / span, 2 x 1.6)) = 4 strokes... or more for a short span.
    assert!(r.measured["strokes"] >= 4.0, "{}", r.measured["strokes"]);
    let w = r.world.unwrap();
    let cap = &w.parts[1];
    assert!(cap.detached && cap.turns >= 1.0, "{cap:?}");
    assert!(w.lifted && !w.dropped);
}

#[test]
fn too_little_grip_effort_slips_on_the_cap() {
    let (cfg, lib) = setup();
    let mut o = object(&lib, "centrifuge_tube_50ml");
    o.params.insert("cap_effort".into(), 155.0);
    let r = trial(&cfg, &lib, &o);
    assert!(!r.success);
    let why = reasons(&r);
    assert!(why.contains("cap detached is 0.000"), "{why}");
    assert!(why.contains("aux fingertips slipped on `cap`"), "{why}");
}

#[test]
fn too_few_strokes_leave_the_cap_on() {
    let (cfg, lib) = setup();
    let mut o = object(&lib, "glass_bottle_250ml");
    o.params.insert("revs".into(), 0.4);
    let r = trial(&cfg, &lib, &o);
    assert!(!r.success);
    let why = reasons(&r);
    assert!(why.contains("cap detached is 0.000"), "{why}");
    // It did turn, just not far enough: the procedure completed and the world said no.
    let turns = r.world.as_ref().unwrap().parts[1].turns;
    assert!((0.3..0.8).contains(&turns), "turned {turns}");
    assert!(!why.contains("procedure stopped"), "{why}");
}

#[test]
fn a_wrong_grasp_height_misses_the_cap() {
    let (cfg, lib) = setup();
    let mut o = object(&lib, "centrifuge_tube_50ml");
    o.params.insert("separation_mm".into(), 0.0);
    let r = trial(&cfg, &lib, &o);
    assert!(!r.success);
    let why = reasons(&r);
    assert!(why.contains("no gripper ever held `cap`"), "{why}");
}

#[test]
fn an_effort_below_the_floor_never_moves_the_jaw() {
    // A hand whose config claims a floor below the real one (the sim's jaw friction is 12 % of
    // stall, about 120 of 1000): an effort of 100 is accepted but the jaw never moves. The hand
    // kept power, so it trusts its calibration instead of homing (homing at 50 could not move).
    let text = std::fs::read_to_string(config_dir().join("hands/left.toml"))
        .unwrap()
        .replace("effort_floor = 150", "effort_floor = 50");
    let cfg = HandConfig::parse(&text, &config_dir().join("hands/left.toml")).unwrap();
    let lib = Library::load(&config_dir(), &cfg.spec).unwrap();
    let mut o = object(&lib, "centrifuge_tube_50ml");
    o.params.insert("cap_effort".into(), 100.0);
    let r = run_trial(&cfg, &lib, &o, EvalBus::Sim, false).unwrap();
    assert!(!r.success);
    let why = reasons(&r);
    assert!(why.contains("no gripper ever held `cap`"), "{why}");
    let w = r.world.unwrap();
    assert!(!w.held_ever[1]);
}

#[test]
fn the_cap_procedure_runs_in_reverse_to_close() {
    let (cfg, lib) = setup();
    let mut o = object(&lib, "glass_bottle_250ml");
    o.operation = Operation::Reverse;
    o.params.insert("revs".into(), 0.8); // facts file: 0.8 rev to close on hardware
    o.params.insert("lift_mm".into(), 0.0);
    if let Some(Mechanism::Thread { initial_turns, .. }) = &mut o.parts[1].mechanism {
        *initial_turns = 0.7; // resting on the thread, not yet seated
    }
    o.success = vec![Criterion::numeric(
        "cap",
        tasks::object::Quantity::Turns,
        None,
        Some(SEATED_TURNS),
        "cap seated",
    )];
    let r = trial(&cfg, &lib, &o);
    assert!(r.success, "{}", reasons(&r));
    let w = r.world.unwrap();
    assert!(!w.parts[1].detached && w.parts[1].turns <= SEATED_TURNS);
}

#[test]
fn a_target_outside_travel_is_refused_before_the_procedure_moves() {
    let (cfg, lib) = setup();
    let mut o = object(&lib, "syringe_20ml");
    o.params.insert("stroke_mm".into(), 30.0); // 30 + 30 = 60 mm separation: travel is 52
    let r = trial(&cfg, &lib, &o);
    assert!(!r.success);
    let why = reasons(&r);
    assert!(why.contains("outside travel"), "{why}");
    let w = r.world.unwrap();
    assert!(
        !w.lifted && w.held_ever.iter().all(|h| !h),
        "nothing was touched"
    );
}

#[test]
fn too_little_grip_on_a_heavy_object_drops_it() {
    let (cfg, lib) = setup();
    let mut o = object(&lib, "drill");
    o.mass_g = 2000.0;
    o.params.insert("body_effort".into(), 160.0);
    let r = trial(&cfg, &lib, &o);
    assert!(!r.success);
    let why = reasons(&r);
    assert!(
        why.contains("of weight") || why.contains("never lifted"),
        "{why}"
    );
}

#[test]
fn the_trigger_returns_only_when_released() {
    let (cfg, lib) = setup();
    let mut o = object(&lib, "impact_driver");
    // Leave the aux jaw closed: the trigger is pulled but never returns.
    let d = o.parts[1].diameter_mm;
    o.params.insert("open_mm".into(), d / 2.0 - 6.0);
    let r = trial(&cfg, &lib, &o);
    assert!(!r.success);
    assert!(reasons(&r).contains("reset point"), "{}", reasons(&r));
}

#[test]
fn perturbation_is_seeded_and_bounded() {
    let (_, lib) = setup();
    let o = object(&lib, "centrifuge_tube_50ml");
    let p = Perturb {
        pose_mm: 3.0,
        size_pct: 5.0,
        ..Perturb::EXACT
    };
    let a = perturbed(&o, p, &mut rand_chacha::ChaCha8Rng::seed_from_u64(7));
    let b = perturbed(&o, p, &mut rand_chacha::ChaCha8Rng::seed_from_u64(7));
    assert_eq!(a.parts, b.parts, "same seed, same object");
    let dx = a.parts[0].x_mm - o.parts[0].x_mm;
    let dz = a.parts[0].z_mm[0] - o.parts[0].z_mm[0];
    assert!((dx * dx + dz * dz).sqrt() <= 3.0 + 1e-9);
    let s = a.parts[0].diameter_mm / o.parts[0].diameter_mm;
    assert!((0.95..=1.05).contains(&s));
    // The holder's default: a lean moves each part by its height above the seat, at most
    // tan(1 deg) of it, on top of the 0.5 mm placement.
    let h = perturbed(
        &o,
        Perturb::HOLDER,
        &mut rand_chacha::ChaCha8Rng::seed_from_u64(7),
    );
    let seat = -o.approach.grasp_xyz_mm[2];
    for (p, q) in h.parts.iter().zip(&o.parts) {
        let above = 0.5 * (q.z_mm[0] + q.z_mm[1]) - seat;
        let bound = 0.5 + above.abs() * 1f64.to_radians().tan() + 1e-9;
        assert!(
            (p.x_mm - q.x_mm).abs() <= bound,
            "{} moved {} mm",
            p.name,
            p.x_mm - q.x_mm
        );
        assert!((p.diameter_mm / q.diameter_mm - 1.0).abs() <= 0.01 + 1e-12);
    }
    assert_ne!(h.parts, o.parts, "the default varies");
    assert_eq!(
        perturbed(
            &o,
            Perturb::EXACT,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(7)
        )
        .parts,
        o.parts
    );
}

#[test]
fn a_tube_opened_then_closed_by_the_same_hand_is_seated_again() {
    use hand_agent::agent::{execute_procedure, ProcedureRequest};
    use std::sync::{Arc, Mutex};
    let (cfg, lib) = setup();
    let cal = hand_agent::backend::calibration(&cfg).unwrap();
    let bank = Arc::new(Mutex::new(hand_agent::backend::sim_bank(
        &cfg,
        cal.as_ref(),
    )));
    let mut hand = hand_agent::backend::connect_sim(&cfg, bank.clone()).unwrap();
    hand.home().unwrap();
    let open = ProcedureRequest {
        object: "centrifuge_tube_50ml".into(),
        ..Default::default()
    };
    let d = execute_procedure(&mut hand, Some(&bank), &cfg, &lib, &open, &mut |_, _| {}).unwrap();
    assert_eq!(d.success, Some(true), "{:?}", d.reasons);
    {
        let b = bank.lock().unwrap();
        let w = b.world(cfg.spec.first_id).unwrap();
        eprintln!("after open: {:?}", w.parts[1]);
    }
    let close = ProcedureRequest {
        object: "centrifuge_tube_50ml".into(),
        reverse: true,
        params: [("lift_mm".to_string(), 0.0)].into_iter().collect(),
        success: Some(vec![Criterion::numeric(
            "cap",
            tasks::object::Quantity::Turns,
            None,
            Some(SEATED_TURNS),
            "cap seated",
        )]),
        ..Default::default()
    };
    let d = execute_procedure(&mut hand, Some(&bank), &cfg, &lib, &close, &mut |_, _| {}).unwrap();
    let b = bank.lock().unwrap();
    let w = b.world(cfg.spec.first_id).unwrap();
    eprintln!("after close: {:?}", w.parts[1]);
    assert_eq!(d.success, Some(true), "{:?}", d.reasons);
    assert!(!w.parts[1].detached && w.lifted && !w.dropped);
}

/// Each command is judged on the world's record since it started: a second dispense that
/// never presses the plunger fails, although the first one pressed it.
#[test]
fn a_second_command_is_judged_on_its_own_record_not_the_first_ones() {
    use hand_agent::agent::execute_procedure;
    use protocol::ProcedureRequest;
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let cfg = tasks::HandConfig::load(dir.join("hands/right.toml")).unwrap();
    let lib = tasks::object::Library::load(&dir, &cfg.spec).unwrap();
    let cal = hand_agent::backend::calibration(&cfg).unwrap();
    let bank = std::sync::Arc::new(std::sync::Mutex::new(hand_agent::backend::sim_bank(
        &cfg,
        cal.as_ref(),
    )));
    let mut hand = hand_agent::backend::connect_sim(&cfg, bank.clone()).unwrap();
    hand.home().unwrap();
    // The pipette's own criteria on one part (as the protocol's nodes use them).
    let criteria = |part: &str| -> Vec<tasks::object::Criterion> {
        let pipette = lib
            .objects
            .iter()
            .find(|o| o.name == "pipette_single")
            .unwrap();
        pipette
            .success
            .iter()
            .filter(|c| c.part == part)
            .cloned()
            .collect()
    };
    let dispense = |press: Option<f64>| {
        let mut req = ProcedureRequest {
            object: "pipette_single".into(),
            procedure: Some("pipette_dispense".into()),
            success: Some(criteria("plunger")),
            ..Default::default()
        };
        if let Some(p) = press {
            req.params.insert("press_mm".into(), p);
        }
        req
    };
    let prepare = ProcedureRequest {
        object: "pipette_single".into(),
        procedure: Some("pipette_prepare".into()),
        success: Some(criteria("knob")),
        ..Default::default()
    };
    let mut none = |_: hand_agent::procedure::Progress, _: &str| {};
    let d = execute_procedure(&mut hand, Some(&bank), &cfg, &lib, &prepare, &mut none).unwrap();
    assert_eq!(d.success, Some(true), "{:?}", d.reasons);
    let d = execute_procedure(
        &mut hand,
        Some(&bank),
        &cfg,
        &lib,
        &dispense(None),
        &mut none,
    )
    .unwrap();
    assert_eq!(d.success, Some(true), "{:?}", d.reasons);
    // Sabotaged: no press at all.
    let d = execute_procedure(
        &mut hand,
        Some(&bank),
        &cfg,
        &lib,
        &dispense(Some(0.0)),
        &mut none,
    )
    .unwrap();
    assert_eq!(d.success, Some(false));
    assert!(
        d.reasons.iter().any(|r| r.contains("min_displacement_mm")),
        "{:?}",
        d.reasons
    );
}

/// A criterion that cannot be judged fails closed, at the boundary and at the judge.
#[test]
fn criteria_that_cannot_be_judged_are_refused() {
    use tasks::object::Criterion;
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let cfg = tasks::HandConfig::load(dir.join("hands/left.toml")).unwrap();
    let lib = tasks::object::Library::load(&dir, &cfg.spec).unwrap();
    let c = |part: &str, quantity: &str, min: Option<f64>, max: Option<f64>| {
        Criterion::numeric(
            part,
            serde_json::from_value(serde_json::Value::String(quantity.into())).unwrap(),
            min,
            max,
            "t",
        )
    };
    let req = |crit: Criterion| protocol::ProcedureRequest {
        object: "centrifuge_tube_50ml".into(),
        success: Some(vec![crit]),
        ..Default::default()
    };
    for (crit, want) in [
        (c("nope", "turns", Some(1.0), None), "no part named `nope`"),
        (
            c("cap", "depth_mm", Some(1.0), None),
            "has no quantity `depth_mm`",
        ),
        (c("cap", "turns", None, None), "neither `min` nor `max`"),
        (
            c("cap", "turns", Some(f64::NAN), None),
            "not a finite number",
        ),
    ] {
        let e = hand_agent::agent::prepare(&cfg, &lib, &req(crit))
            .unwrap_err()
            .to_string();
        assert!(e.contains(want), "{e}");
    }
    // angle_deg needs a pivot arm on the part.
    let syringe = lib
        .objects
        .iter()
        .find(|o| o.name == "syringe_20ml")
        .unwrap();
    let plunger = syringe
        .parts
        .iter()
        .find(|p| p.mechanism.is_some())
        .unwrap()
        .name
        .clone();
    let e = c(&plunger, "angle_deg", Some(1.0), None)
        .validate(&syringe.parts, &syringe.figures)
        .unwrap_err();
    assert!(e.to_string().contains("angle_deg"), "{e}");
}

/// Every parameter kind is bounded: an overflowing duration is refused before it is accepted.
#[test]
fn out_of_range_parameters_are_refused_at_the_boundary() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let cfg = tasks::HandConfig::load(dir.join("hands/left.toml")).unwrap();
    let lib = tasks::object::Library::load(&dir, &cfg.spec).unwrap();
    for (v, want) in [
        (1e20, "duration"),
        (-1.0, "duration"),
        (f64::NAN, "duration"),
    ] {
        let mut req = protocol::ProcedureRequest {
            object: "drill".into(),
            ..Default::default()
        };
        req.params.insert("hold_s".into(), v);
        let e = hand_agent::agent::prepare(&cfg, &lib, &req)
            .unwrap_err()
            .to_string();
        assert!(e.contains("hold_s") && e.contains(want), "{e}");
    }
}

#[test]
fn trials_vary_by_default_and_replay_exactly_on_request() {
    let (cfg, lib) = setup();
    let opt = |perturb| EvalOptions {
        trials: 3,
        perturb,
        seed: 1,
        bus: EvalBus::Sim,
        only: vec!["centrifuge_tube_50ml".into()],
        home: true,
        jobs: 0,
    };
    let fingerprint = |r: &hand_agent::eval::EvalReport| -> Vec<String> {
        r.objects[0]
            .results
            .iter()
            .map(|t| format!("{:?} {}", t.measured, t.sim_s))
            .collect()
    };
    let varied = evaluate(&cfg, &lib, &opt(Perturb::HOLDER)).unwrap();
    assert_eq!(
        varied.total_successes, 3,
        "{:?}",
        varied.objects[0].failure_reasons
    );
    let v = fingerprint(&varied);
    assert!(v[0] != v[1] && v[1] != v[2] && v[0] != v[2], "{v:#?}");
    let exact = evaluate(&cfg, &lib, &opt(Perturb::EXACT)).unwrap();
    let e = fingerprint(&exact);
    assert!(e.iter().all(|x| *x == e[0]), "{e:#?}");
    // Sensor jitter alone also makes trials differ (the measured cap radius moves by counts).
    let noise_only = Perturb {
        noise_counts: 1,
        ..Perturb::EXACT
    };
    let n = fingerprint(&evaluate(&cfg, &lib, &opt(noise_only)).unwrap());
    assert!(n[0] != n[1], "{n:#?}");
}

#[test]
fn the_report_does_not_depend_on_how_many_trials_run_at_once() {
    let (cfg, lib) = setup();
    let opt = |jobs| EvalOptions {
        trials: 3,
        only: vec!["centrifuge_tube_50ml".into(), "syringe_20ml".into()],
        jobs,
        ..EvalOptions::new(3)
    };
    let fingerprint = |r: &hand_agent::eval::EvalReport| -> Vec<String> {
        r.objects
            .iter()
            .flat_map(|o| {
                o.results.iter().map(move |t| {
                    format!(
                        "{} {} {:?} {:?} {}",
                        o.name, t.success, t.reasons, t.measured, t.sim_s
                    )
                })
            })
            .collect()
    };
    let one = fingerprint(&evaluate(&cfg, &lib, &opt(1)).unwrap());
    let three = fingerprint(&evaluate(&cfg, &lib, &opt(3)).unwrap());
    assert_eq!(one.len(), 6);
    assert_eq!(one, three);
}

#[test]
fn a_dual_translate_that_would_turn_the_part_is_refused_before_it_moves() {
    let (cfg, mut lib) = setup();
    let file = config_dir().join("procedures/pump.toml");
    let text = std::fs::read_to_string(&file).unwrap().replace(
        "a = \"tip_mm\"\nb = \"tip_mm\"",
        "a = \"tip_mm + 6\"\nb = \"tip_mm - 6\"",
    );
    let p = tasks::procedure::Procedure::parse(&text, &file).unwrap();
    lib.procedures.insert("pump".into(), p);
    let o = object(&lib, "syringe_20ml");
    let r = trial(&cfg, &lib, &o);
    assert!(!r.success);
    let why = reasons(&r);
    assert!(why.contains("would turn the part (a dual_rotate)"), "{why}");
    assert!(why.contains("pump.toml:"), "names the file and line: {why}");
}

#[test]
fn the_simulated_hand_facade_runs_holds_and_releases() {
    let (cfg, lib) = setup();
    let mut h = hand_agent::simulated::SimulatedHand::new(&cfg).unwrap();
    h.home().unwrap();
    assert_eq!(h.holding(), None);
    let req = protocol::ProcedureRequest {
        object: "drill".into(),
        ..Default::default()
    };
    let t0 = h.now_s();
    let v = h.run(&lib, &req).unwrap();
    assert_eq!(v.success, Some(true), "{:?}", v.reasons);
    assert!(h.now_s() > t0);
    assert_eq!(h.holding().as_deref(), Some("drill"));
    // Another object while one is held is refused; releasing both jaws lets go.
    let other = protocol::ProcedureRequest {
        object: "impact_driver".into(),
        ..Default::default()
    };
    let e = h.run(&lib, &other).unwrap_err().to_string();
    assert!(e.contains("drill"), "{e}");
    h.release(protocol::Jaws::Both).unwrap();
    assert_eq!(h.holding(), None);
}
