//! End-to-end tests of `orchestrator arm fk|ik|check`, spawning the real binary.

use std::process::{Command, Output};

use serde_json::Value;
use system_tests::{bin, repo, temp_path};

fn orch(args: &[&str]) -> Output {
    Command::new(bin("orchestrator"))
        .current_dir(repo())
        .args(args)
        .output()
        .expect("run orchestrator")
}

fn ok_json(args: &[&str]) -> Value {
    let out = orch(args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn fk_prints_flange_and_hand_poses_as_json() {
    let v = ok_json(&[
        "arm",
        "fk",
        "--embodiment",
        "config/embodiments/panda.toml",
        "--arm",
        "arm",
        "--joints",
        "0,-0.7853981633974483,0,-2.356194490192345,0,1.5707963267948966,0.7853981633974483",
    ]);
    let p = &v["flange_in_base"]["position_m"];
    assert!((p[0].as_f64().unwrap() - 0.306890567).abs() < 1e-8, "{v}");
    assert!((p[2].as_f64().unwrap() - 0.590282052).abs() < 1e-8, "{v}");
    let q = v["flange_in_base"]["quat_wxyz"].as_array().unwrap();
    assert!((q[1].as_f64().unwrap() - 0.923879533).abs() < 1e-8, "{v}");
    assert!(v["hand_in_workstation"]["position_m"].is_array());
}

#[test]
fn ik_round_trips_fk_and_refuses_with_a_reason() {
    let fk = ok_json(&[
        "arm",
        "fk",
        "--embodiment",
        "config/embodiments/humanoid.toml",
        "--arm",
        "left",
        "--joints",
        "-0.8,0.3,0.2,-1.2,0.1,0.4,0.2",
    ]);
    let h = &fk["hand_in_workstation"];
    let num = |v: &Value| v.as_f64().unwrap();
    let pose = format!(
        "{},{},{},{},{},{},{}",
        num(&h["position_m"][0]),
        num(&h["position_m"][1]),
        num(&h["position_m"][2]),
        num(&h["quat_wxyz"][0]),
        num(&h["quat_wxyz"][1]),
        num(&h["quat_wxyz"][2]),
        num(&h["quat_wxyz"][3])
    );
    let ik = ok_json(&[
        "arm",
        "ik",
        "--embodiment",
        "config/embodiments/humanoid.toml",
        "--arm",
        "left",
        "--pose",
        &pose,
    ]);
    assert_eq!(ik["reachable"], true);
    assert!(num(&ik["position_error_mm"]) < 0.1);
    let out = orch(&[
        "arm",
        "ik",
        "--embodiment",
        "config/embodiments/humanoid.toml",
        "--arm",
        "left",
        "--pose",
        "2.0,0,0.5,1,0,0,0",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("unreachable") && err.contains("reaches at most"),
        "{err}"
    );
}

#[test]
fn check_passes_on_every_shipped_embodiment() {
    for e in ["panda", "humanoid", "dual-panda"] {
        let out = orch(&[
            "arm",
            "check",
            "--embodiment",
            &format!("config/embodiments/{e}.toml"),
            "--workstation",
            &format!("config/workstations/{e}-bench.toml"),
        ]);
        let s = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{e}: {s}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(s.contains("all 35 objects"), "{s}");
        assert_eq!(
            s.lines().filter(|l| l.ends_with("  ok")).count(),
            if e == "panda" { 35 } else { 36 },
            "{s}"
        );
    }
}

#[test]
fn check_names_the_object_arm_and_joint_of_an_unreachable_holder() {
    let t = std::fs::read_to_string(repo().join("config/workstations/panda-bench.toml"))
        .unwrap()
        .replacen(
            "xyz_m = [0.52, -0.24, 0.00]",
            "xyz_m = [1.40, -0.24, 0.00]",
            1,
        );
    let f = temp_path("ws.toml");
    std::fs::write(&f, t).unwrap();
    let out = orch(&[
        "arm",
        "check",
        "--embodiment",
        "config/embodiments/panda.toml",
        "--workstation",
        &f.to_string_lossy(),
    ]);
    std::fs::remove_file(&f).unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("ws.toml: object `alcohol_bottle`, arm `arm`"),
        "{err}"
    );
    assert!(err.contains("unreachable"), "{err}");
    assert!(String::from_utf8_lossy(&out.stdout).contains("UNREACHABLE"));
}

#[test]
fn a_bad_embodiment_file_is_refused_before_anything_moves() {
    let t = std::fs::read_to_string(repo().join("config/embodiments/panda.toml"))
        .unwrap()
        .replacen("max_rad = 1.7628", "max_rad = -1.9", 1);
    let f = temp_path("emb.toml");
    std::fs::write(&f, &t).unwrap();
    let out = orch(&[
        "arm",
        "fk",
        "--embodiment",
        &f.to_string_lossy(),
        "--arm",
        "arm",
        "--joints",
        "0,0,0,-1,0,1,0",
    ]);
    std::fs::remove_file(&f).unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("emb.toml:")
            && err.contains("joint `panda_joint2`")
            && err.contains("field `min_rad`"),
        "{err}"
    );
}
