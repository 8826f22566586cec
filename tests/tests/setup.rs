//! `hand-agent setup` against real agent processes (sim and pty backends) with a scripted
//! operator on stdin: trials recorded in setup.jsonl, a failed verdict corrects the model and
//! the tuner proposes the next parameters, the accepted ones are written to the object file, and
//! setup refuses a hand that holds another object.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use serde_json::Value;
use system_tests::{agent_with, bin, copy_config, deployment, free_port, temp_path};

/// Runs `hand-agent setup` with the operator's answers on stdin, one per line.
fn setup(dir: &Path, dep: &Path, object: &str, out: &Path, answers: &[&str]) -> Output {
    let mut child = Command::new(bin("hand-agent"))
        .args(["setup", "--object", object, "--hand", "left"])
        .arg("--deployment")
        .arg(dep)
        .arg("--config-dir")
        .arg(dir)
        .arg("--out-dir")
        .arg(out)
        // A small search per proposal: this is the debug build on two cores.
        .args([
            "--budget",
            "24",
            "--tune-trials",
            "2",
            "--trial-timeout-s",
            "120",
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    for a in answers {
        writeln!(stdin, "{a}").unwrap();
    }
    drop(stdin);
    let o = child.wait_with_output().unwrap();
    eprintln!(
        "--- setup {object} ({}):\n{}\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn records(out: &Path) -> Vec<Value> {
    std::fs::read_to_string(out.join("setup.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// The [params] of an object in a config folder, as JSON numbers (loaded and checked).
fn params_of(dir: &Path, object: &str) -> Value {
    let hand = tasks::HandConfig::load(dir.join("hands/left.toml"))
        .unwrap()
        .spec;
    let lib = tasks::object::Library::load(dir, &hand).unwrap();
    let o = lib.objects.iter().find(|o| o.name == object).unwrap();
    serde_json::to_value(&o.params).unwrap()
}

fn lab(tag: &str, backend: &[&str]) -> (PathBuf, PathBuf, system_tests::Proc) {
    let dir = temp_path(&format!("setup-cfg-{tag}"));
    copy_config(&dir);
    let port = free_port();
    let agent = agent_with("left", port, 10.0, backend);
    (dir, deployment(&[port]), agent)
}

#[test]
fn setup_on_the_sim_backend_learns_from_a_failed_trial_and_refuses_a_held_hand() {
    let (dir, dep, _agent) = lab("sim", &[]);
    let out = temp_path("setup-out-sim");
    // Trial 1: the operator saw the trigger slip; trial 2 is accepted and kept in the hand.
    let o = setup(
        &dir,
        &dep,
        "drill",
        &out,
        &[
            "",
            "n slipped trigger slid out of the aux jaw",
            "",
            "",
            "y",
            "keep",
        ],
    );
    assert!(o.status.success(), "{o:?}");
    let r = records(&out);
    assert_eq!(r.len(), 2, "{r:?}");
    assert_eq!(r[0]["operator"], "failed");
    assert_eq!(r[0]["observed"], "slipped");
    assert_eq!(r[0]["accepted"], false);
    assert_eq!(r[0]["agent"]["finished"], true);
    assert!((r[0]["model"]["mu_scale"].as_f64().unwrap() - 0.8).abs() < 1e-9);
    assert!(r[0]["next_trials_spent"].as_u64().unwrap() > 0, "{}", r[0]);
    // The second trial ran what the tuner proposed under the corrected model.
    assert_eq!(r[1]["params"], r[0]["next_params"]);
    assert_eq!(r[1]["accepted"], true);
    assert_eq!(r[1]["verified_by"], "world and operator");
    assert_eq!(r[1]["agent"]["world_success"], true);
    // The object file now holds the accepted parameters; a copy lies beside the log.
    let after = params_of(&dir, "drill");
    for (k, v) in r[1]["params"].as_object().unwrap() {
        assert!(
            (after[k].as_f64().unwrap() - v.as_f64().unwrap()).abs() < 1e-9,
            "{k}"
        );
    }
    assert!(out.join("drill.toml").exists());
    // The drill is still held: setting up another object is refused, and nothing is logged.
    let out2 = temp_path("setup-out-sim-2");
    let o = setup(&dir, &dep, "impact_driver", &out2, &[""]);
    assert_eq!(
        o.status.code(),
        Some(3),
        "refused before anything moved: {o:?}"
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("holds `drill`"), "{err}");
    assert!(!out2.join("setup.jsonl").exists());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn setup_on_the_pty_backend_learns_from_a_short_trial_and_stops_at_a_fault() {
    let (dir, dep, _agent) = lab("pty", &["--backend", "pty"]);
    let out = temp_path("setup-out-pty");
    // Trial 1: the operator saw the trigger stop short; trial 2 runs the proposal, accepted.
    let o = setup(
        &dir,
        &dep,
        "drill",
        &out,
        &["", "n 2 not fully pulled", "", "", "y", ""],
    );
    assert!(o.status.success(), "{o:?}");
    let r = records(&out);
    assert_eq!(r.len(), 2, "{r:?}");
    assert_eq!(r[0]["observed"], "short");
    assert!((r[0]["model"]["resistance_scale"].as_f64().unwrap() - 1.3).abs() < 1e-9);
    assert_eq!(r[1]["params"], r[0]["next_params"]);
    assert_eq!(r[1]["accepted"], true);
    assert_eq!(r[1]["verified_by"], "world and operator");
    let after = params_of(&dir, "drill");
    for (k, v) in r[1]["params"].as_object().unwrap() {
        assert!(
            (after[k].as_f64().unwrap() - v.as_f64().unwrap()).abs() < 1e-9,
            "{k}"
        );
    }
    // Now a jaw told to open only to 8 mm: it stalls on the trigger, the emulated servo reports
    // overload, and setup stops there (a fault takes the operator's reset, not a new set).
    let f = dir.join("objects/drill.toml");
    let t = std::fs::read_to_string(&f).unwrap();
    let open = after["open_mm"].as_f64().unwrap();
    let shut = t.replacen(
        &format!("open_mm = {}", hand_agent::tune::write::number(open)),
        "open_mm = 8",
        1,
    );
    assert_ne!(shut, t);
    std::fs::write(&f, &shut).unwrap();
    let out2 = temp_path("setup-out-pty-2");
    let o = setup(&dir, &dep, "drill", &out2, &["", "y", ""]);
    assert_eq!(o.status.code(), Some(1), "{o:?}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("faulted") && err.contains("reset"), "{err}");
    let r = records(&out2);
    assert_eq!(r.len(), 1, "{r:?}");
    assert_eq!(r[0]["accepted"], false);
    assert_eq!(r[0]["agent"]["halted"], true);
    assert_eq!(std::fs::read_to_string(&f).unwrap(), shut);
    std::fs::remove_dir_all(&dir).ok();
}
