//! End-to-end tests of `hand-agent eval` and `hand-agent primitives`, spawning the real binary:
//! the evaluation's table and JSON, the same result through the emulator on a real
//! pseudo-terminal, and a broken object file refused with its file, line and field.

use std::path::Path;
use std::process::Command;

use serde_json::Value;
use system_tests::{bin, copy_config, temp_path};

fn eval(args: &[&str], json: &Path) -> (String, Value) {
    let out = Command::new(bin("hand-agent"))
        .arg("eval")
        .args(args)
        .arg("--json")
        .arg(json)
        .output()
        .expect("run hand-agent eval");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "eval failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    let _ = std::fs::remove_file(json);
    (stdout, v)
}

#[test]
fn primitives_prints_the_papers_enumeration() {
    let out = Command::new(bin("hand-agent"))
        .arg("primitives")
        .output()
        .unwrap();
    assert!(out.status.success());
    let s = String::from_utf8_lossy(&out.stdout);
    for line in [
        "binary actuation states (2^7):              128",
        "paired-motion states (5 groups, 2^5):       32",
        "with the 4 single-fingertip cases:          36",
        "unchanged by the base/aux exchange:         8",
        "symmetric pairs of the other paired states: 12",
        "patterns (+1 single-fingertip class):       21",
        "Squeeze-twist-lift/lower",
    ] {
        assert!(s.contains(line), "missing `{line}` in\n{s}");
    }
    assert_eq!(
        s.lines().filter(|l| l.contains(" q")).count() + 1,
        11,
        "{s}"
    );
}

#[test]
fn eval_prints_table_one_and_writes_the_json() {
    let json = temp_path("eval.json");
    let (table, v) = eval(&["--trials", "1"], &json);
    assert!(table.contains("Biology      Pump"), "{table}");
    assert!(table.contains("Reorientation  kitchen whisk"), "{table}");
    assert!(table.contains("35/35"), "{table}");
    assert_eq!(v["total_trials"], 35);
    assert_eq!(v["total_successes"], 35);
    assert!(v["wall_s"].as_f64().unwrap() > 0.0);
    assert!(v["sim_s"].as_f64().unwrap() > v["wall_s"].as_f64().unwrap());
    let objects = v["objects"].as_array().unwrap();
    assert_eq!(objects.len(), 35);
    for o in objects {
        for k in [
            "name",
            "domain",
            "category",
            "trials",
            "successes",
            "failure_reasons",
        ] {
            assert!(!o[k].is_null(), "{k} missing in {o}");
        }
    }
}

#[test]
fn a_wrong_parameter_shows_up_as_a_failure_with_its_reason() {
    let dir = temp_path("cfg-wrong");
    copy_config(&dir);
    let f = dir.join("objects/centrifuge_tube_50ml.toml");
    let t = std::fs::read_to_string(&f)
        .unwrap()
        .replace("revs = 1.6", "revs = 0.2");
    std::fs::write(&f, t).unwrap();
    let json = temp_path("wrong.json");
    let dir_s = dir.to_string_lossy().to_string();
    let (table, v) = eval(
        &[
            "--trials",
            "2",
            "--config-dir",
            &dir_s,
            "--object",
            "centrifuge_tube_50ml",
        ],
        &json,
    );
    assert!(table.contains("0/2"), "{table}");
    let why = v["objects"][0]["failure_reasons"][0][0].as_str().unwrap();
    assert!(why.contains("cap detached is 0.000"), "{why}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_pty_bus_gives_the_same_result_as_the_in_memory_bus() {
    // Exact trials: the transports are compared, not the sensor jitter (which each draws per read).
    let args = [
        "--trials",
        "1",
        "--object",
        "centrifuge_tube_50ml",
        "--exact",
    ];
    let (_, sim) = eval(&args, &temp_path("sim.json"));
    let mut pty_args = args.to_vec();
    pty_args.extend(["--bus", "pty"]);
    let (_, pty) = eval(&pty_args, &temp_path("pty.json"));
    assert_eq!(pty["bus"], "pty");
    assert_eq!(sim["total_successes"], 1);
    assert_eq!(pty["total_successes"], sim["total_successes"]);
    // The emulator paced to a 1 Mbaud wire: the same trial, each bus cycle as slow as a real
    // bus's (about 1.5 ms instead of tens of microseconds), still inside the 50 Hz tick.
    pty_args.extend(["--pace", "wire"]);
    let (_, wire) = eval(&pty_args, &temp_path("wire.json"));
    assert_eq!(wire["bus"], "pty_wire");
    assert_eq!(wire["total_successes"], sim["total_successes"], "{wire}");
    let m = |v: &Value, k: &str| {
        v["objects"][0]["results"][0]["measured"][k]
            .as_f64()
            .unwrap()
    };
    for other in [&pty, &wire] {
        for k in ["cap_radius", "body_radius"] {
            let d = (m(&sim, k) - m(other, k)).abs();
            assert!(
                d <= 1.0 / 81.49 + 1e-9,
                "{k}: sim {} vs {} {}",
                m(&sim, k),
                other["bus"],
                m(other, k)
            );
        }
        assert_eq!(m(&sim, "strokes"), m(other, "strokes"));
    }
}

#[test]
fn a_broken_object_file_is_refused_with_file_line_and_field() {
    let dir = temp_path("cfg-broken");
    copy_config(&dir);
    let f = dir.join("objects/marker_pen.toml");
    let t = std::fs::read_to_string(&f)
        .unwrap()
        .replace("category = \"cap\"", "category = \"caps\"");
    std::fs::write(&f, &t).unwrap();
    let out = Command::new(bin("hand-agent"))
        .args(["eval", "--trials", "1", "--config-dir"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let line = t[..t.find("category =").unwrap()].matches('\n').count() + 1;
    assert!(
        err.contains(&format!("marker_pen.toml:{line}:")) && err.contains("field `category`"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
