//! The tuner: templates are checked, an impossible object is said to be impossible within its
//! budget with the binding cause, and the command writes a copy but the object file only with
//! `--write` and only when the result holds.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use hand_agent::tune::template::Template;
use hand_agent::tune::{tune_with, TuneOptions};
use tasks::object::ObjectSpec;

mod common;
use common::{config_dir, setup};

#[test]
fn every_procedure_of_an_object_has_a_valid_template() {
    let (_, lib) = setup();
    for o in &lib.objects {
        let proc = &lib.procedures[&o.procedure];
        Template::load(&config_dir(), proc).unwrap_or_else(|e| panic!("{}: {e}", o.name));
    }
}

#[test]
fn bad_templates_are_refused_with_the_reason() {
    let (_, lib) = setup();
    let pump = &lib.procedures["pump"];
    let good = std::fs::read_to_string(config_dir().join("templates/pump.toml")).unwrap();
    let f = Path::new("templates/pump.toml");
    let e = Template::parse(
        &good.replace("procedure = \"pump\"", "procedure = \"cap\""),
        f,
        pump,
    )
    .unwrap_err();
    assert!(e.to_string().contains("not `pump`"), "{e}");
    let e = Template::parse(&good.replace("stroke_mm = 10.0\n", ""), f, pump).unwrap_err();
    assert!(e.to_string().contains("`stroke_mm` has neither"), "{e}");
    let e = Template::parse(
        &good.replace("speed = 20.0", "speed = 20.0\nsped = 3.0"),
        f,
        pump,
    )
    .unwrap_err();
    assert!(e.to_string().contains("no parameter `sped`"), "{e}");
    let e = Template::parse(&good.replace("[450, 800]", "[800, 450]"), f, pump).unwrap_err();
    assert!(e.to_string().contains("not a range"), "{e}");
    let e = Template::parse("procedure = 3", f, pump).unwrap_err();
    assert!(e.to_string().contains("templates/pump.toml"), "{e}");
}

#[test]
fn the_start_comes_from_the_template_and_geometry_not_the_shipped_file() {
    let (cfg, lib) = setup();
    let o = lib
        .objects
        .iter()
        .find(|o| o.name == "syringe_60ml")
        .unwrap();
    let proc = &lib.procedures["pump"];
    let t = Template::load(&config_dir(), proc).unwrap();
    let start = t.start(o, proc, &cfg.spec);
    assert_eq!(start["stroke_mm"], 10.0, "the template's, not the file's");
    // The aux pads on the plunger where it starts and where the draw takes it (the 18 mm mark,
    // pads and plunger moving together), with the separation inside its travel at the mark.
    let plunger = o.parts.iter().find(|p| p.mechanism.is_some()).unwrap();
    let h = cfg.spec.fingertip.height_mm;
    let q = start["separation_mm"];
    let over = |d: f64| (q + d + h).min(plunger.z_mm[1] + d) - (q + d).max(plunger.z_mm[0] + d);
    assert!(over(0.0) >= 5.0 && over(18.0) >= 5.0, "separation {q}");
    assert!(
        q + 18.0 <= cfg.spec.joints[3].max_mm - 4.0,
        "separation {q}"
    );
    // The barrel below is narrower than the plunger: the jaw closes on the plunger anyway.
    let barrel = &o.parts[0];
    assert!(barrel.diameter_mm < plunger.diameter_mm);
}

#[test]
fn an_object_no_parameters_can_handle_is_called_so_within_its_budget() {
    let (cfg, lib) = setup();
    // A cap far above anything the aux pads can reach.
    let text = std::fs::read_to_string(config_dir().join("objects/centrifuge_tube_50ml.toml"))
        .unwrap()
        .replace("z_mm = [34.0, 50.0]", "z_mm = [134.0, 150.0]");
    let o = ObjectSpec::parse(
        &text,
        Path::new("objects/x.toml"),
        &lib.procedures,
        &cfg.spec,
    )
    .unwrap();
    let t = Template::load(&config_dir(), &lib.procedures["cap"]).unwrap();
    let opt = TuneOptions {
        trials: 2,
        budget: 16,
        ..TuneOptions::default()
    };
    let r = tune_with(&cfg, &lib, &o, &t, &opt, Instant::now()).unwrap();
    assert!(!r.good(), "{r:?}");
    assert!(
        r.trials_spent <= opt.budget + opt.trials,
        "{}",
        r.trials_spent
    );
    assert!(!r.settled, "the budget ran out first");
    let text = hand_agent::tune::text(&r);
    assert!(text.contains("no parameter set found"), "{text}");
    assert!(text.contains("no gripper ever held `cap`"), "{text}");
}

#[test]
fn the_command_writes_a_copy_and_the_object_file_only_when_asked_and_good() {
    // A scratch config: the object file the command may rewrite is a copy.
    let dir = std::env::temp_dir().join(format!("tune-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    for sub in ["hands", "procedures", "objects", "templates"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
        for e in std::fs::read_dir(config_dir().join(sub)).unwrap() {
            let p = e.unwrap().path();
            std::fs::copy(&p, dir.join(sub).join(p.file_name().unwrap())).unwrap();
        }
    }
    let file = dir.join("objects/nasal_spray.toml");
    let before = std::fs::read_to_string(&file).unwrap();
    let out = dir.join("tuned.toml");
    let run = |extra: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_hand-agent"))
            .args([
                "tune",
                "--object",
                "nasal_spray",
                "--trials",
                "2",
                "--budget",
                "20",
            ])
            .arg("--config-dir")
            .arg(&dir)
            .arg("--out")
            .arg(&out)
            .args(extra)
            .output()
            .unwrap();
        let text =
            String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
        (o.status, text)
    };
    let (status, text) = run(&[]);
    assert!(
        text.contains("[params]") && text.contains("simulated trials"),
        "{text}"
    );
    assert!(out.exists(), "{text}");
    let copy = std::fs::read_to_string(&out).unwrap();
    assert!(
        copy.contains("[[parts]]") && copy.contains("sources"),
        "the rest of the file is kept"
    );
    assert_eq!(
        std::fs::read_to_string(&file).unwrap(),
        before,
        "unchanged without --write"
    );
    let (status_w, text_w) = run(&["--write"]);
    assert_eq!(status.success(), status_w.success(), "{text}\n{text_w}");
    if status_w.success() {
        assert!(text_w.contains("wrote"), "{text_w}");
        assert_eq!(std::fs::read_to_string(&file).unwrap(), copy);
    } else {
        assert!(text_w.contains("the object file is unchanged"), "{text_w}");
        assert_eq!(std::fs::read_to_string(&file).unwrap(), before);
    }
    // Bad flags: a clear error, nothing written.
    let o = Command::new(env!("CARGO_BIN_EXE_hand-agent"))
        .args([
            "tune",
            "--object",
            "nasal_spray",
            "--trials",
            "2",
            "--budget",
            "1",
        ])
        .arg("--config-dir")
        .arg(&dir)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && text.contains("--budget 1 is less than"),
        "{text}"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_hand-agent"))
        .args(["tune", "--object", "no_such_thing", "--config-dir"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no object named `no_such_thing`"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_object_whose_procedure_the_library_lacks_is_an_error_not_a_panic() {
    let (cfg, lib) = setup();
    let mut o = lib.objects[0].clone();
    let t = Template::load(&config_dir(), &lib.procedures[&o.procedure]).unwrap();
    o.procedure = "no_such_procedure".into();
    let e = tune_with(&cfg, &lib, &o, &t, &TuneOptions::default(), Instant::now()).unwrap_err();
    assert!(e.to_string().contains("`no_such_procedure`"), "{e}");
    let e = hand_agent::eval::run_trial(&cfg, &lib, &o, hand_agent::eval::EvalBus::Sim, true)
        .unwrap_err();
    assert!(e.to_string().contains("does not have"), "{e}");
}

#[test]
fn a_stacked_lid_is_held_clear_of_the_body_it_sits_on() {
    // Petri dish: body 50 mm at z 18..30, lid 52.5 mm at z 30..38 in the hand frame, pulled 5 mm
    // to come off; the base pads are a 32 mm band from z 0. At the file's grasp the lid's rim is
    // 2 mm inside the base band: 2 mm of placement error puts the base pads on the (wider) lid,
    // and nothing holds the body. The grasp is placed 2 mm higher on the object.
    use hand_agent::tune::template::{place_aux, place_grasp, shift_grasp};
    let (cfg, lib) = setup();
    let h = cfg.spec.fingertip.height_mm;
    let find = |n: &str| lib.objects.iter().find(|o| o.name == n).unwrap();
    // The shipped file has the placed grasp; the grasp it had before is 2 mm lower.
    let shipped = find("petri_dish_50mm");
    assert_eq!(place_grasp(shipped, "body", &cfg.spec), Some(0.0));
    let o = &shift_grasp(shipped, -2.0);
    assert_eq!(o.parts[1].z_mm, [30.0, 38.0]);
    let d = place_grasp(o, "body", &cfg.spec).unwrap();
    assert_eq!(d, 2.0);
    let p = shift_grasp(o, d);
    assert_eq!(p.parts[1].z_mm, [32.0, 40.0]);
    assert_eq!(p.approach.grasp_xyz_mm[2], o.approach.grasp_xyz_mm[2] - d);
    assert!(h - p.parts[1].z_mm[0] <= 0.0, "lid clear of the base band");
    // The aux pads must not reach the body (it may turn out the wider one: sizes vary), and the
    // lid's short pull, not its 40 mm range, bounds the separation.
    // The separation may stop anywhere within its goal tolerance of the placement.
    let tol = cfg.spec.joints[3].tolerance_mm;
    let q3 = place_aux(&p, "moving", &cfg.spec).unwrap();
    assert!(
        q3 - tol >= 32.0,
        "aux pads from {q3} mm (± {tol}) reach the body (top 32 mm)"
    );
    assert!(
        40.0 - q3.max(32.0) >= 5.0,
        "aux pads from {q3} mm barely on the lid"
    );
    // A tube whose cap starts 2 mm above the base band keeps the file's grasp.
    assert_eq!(
        place_grasp(find("centrifuge_tube_50ml"), "body", &cfg.spec),
        Some(0.0)
    );
    // A jar whose wider cap is 2 mm above its body: the aux pads stay off the body's top.
    let j = find("peanut_butter_jar");
    let q3 = place_aux(j, "moving", &cfg.spec).unwrap();
    assert!(
        q3 - tol >= 30.0,
        "aux pads from {q3} mm (± {tol}) reach the body (top 30 mm)"
    );
}
