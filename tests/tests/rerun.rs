//! `orchestrator rerun RUN_DIR --sim` on real demo records, and what a crashed orchestrator
//! leaves: the last true summary, which `verify` names and `rerun` refuses.
//!
//! Some cases need a record that is intact but says something else (another protocol version,
//! a snapshot file that no longer parses, an edited protocol). This file forges them on its own
//! (`reseal`: the snapshot hashes, the chain and the summary's head recomputed with `sha2`), as
//! someone with write access to the runs folder could, so a rerun judges what it is given.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use serde_json::Value;
use sha2::{Digest, Sha256};
use system_tests::{bin, demo_into, orchestrator, repo, summary_of, temp_path, the_run};

fn hex(b: &[u8]) -> String {
    Sha256::digest(b)
        .iter()
        .map(|x| format!("{x:02x}"))
        .collect()
}

/// A demo record made from a copy of the config folder, which is deleted afterwards: nothing
/// but the record's snapshot is left to rerun from.
fn record_without_its_config(tag: &str) -> PathBuf {
    let cfg = temp_path(&format!("{tag}-config"));
    assert!(Command::new("cp")
        .arg("-r")
        .arg(repo().join("config"))
        .arg(&cfg)
        .status()
        .unwrap()
        .success());
    let runs = temp_path(&format!("{tag}-runs"));
    demo_into(&runs, &["--config-dir", cfg.to_str().unwrap()]);
    std::fs::remove_dir_all(&cfg).unwrap();
    the_run(&runs)
}

/// A copy of a run directory.
fn copy_run(run: &Path, tag: &str) -> PathBuf {
    let to = temp_path(tag);
    std::fs::create_dir_all(&to).unwrap();
    assert!(Command::new("cp")
        .arg("-r")
        .arg(run)
        .arg(&to)
        .status()
        .unwrap()
        .success());
    to.join(run.file_name().unwrap())
}

/// Makes `run` consistent again after its snapshot files were changed and `edit` changed its
/// snapshot line: every snapshot hash, every line's `prev`, and the summary's chain head.
fn reseal(run: &Path, edit: impl Fn(&mut Value)) {
    let text = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
    let mut head = "0".repeat(64);
    let mut out = String::new();
    for l in text.lines() {
        let mut v: Value = serde_json::from_str(l).unwrap();
        if v["what"] == "snapshot" {
            let names: Vec<String> = v["data"]["files"]
                .as_object()
                .unwrap()
                .keys()
                .cloned()
                .collect();
            for n in names {
                let b = std::fs::read(run.join("snapshot").join(&n)).unwrap();
                v["data"]["files"][&n] = hex(&b).into();
            }
            edit(&mut v["data"]);
        }
        v["prev"] = head.clone().into();
        let line = v.to_string();
        head = hex(line.as_bytes());
        out.push_str(&line);
        out.push('\n');
    }
    std::fs::write(run.join("events.jsonl"), &out).unwrap();
    let mut s = summary_of(run);
    s["record_chain"] = serde_json::json!({"lines": out.lines().count(), "head": head});
    std::fs::write(run.join("summary.json"), s.to_string()).unwrap();
}

fn rerun(run: &Path, tag: &str) -> (bool, String) {
    let runs = temp_path(tag);
    orchestrator(&[
        "rerun",
        run.to_str().unwrap(),
        "--sim",
        "--runs-dir",
        runs.to_str().unwrap(),
    ])
}

/// The demo's record, its config folder gone, reruns from the snapshot with no differences;
/// the rerun is itself a record that verifies and names the record it reran.
#[test]
fn a_demo_record_reruns_from_its_snapshot_with_no_differences() {
    let run = record_without_its_config("rerun-same");
    let runs = temp_path("rerun-same-again");
    let (ok, out) = orchestrator(&[
        "rerun",
        run.to_str().unwrap(),
        "--sim",
        "--runs-dir",
        runs.to_str().unwrap(),
    ]);
    println!("{out}");
    assert!(ok, "{out}");
    assert!(out.contains("NO DIFFERENCES"), "{out}");
    assert!(out.contains("values compared"), "{out}");
    let again = the_run(&runs);
    let (ok, v) = orchestrator(&["verify", again.to_str().unwrap()]);
    assert!(ok, "{v}");
    let (ok, v) = orchestrator(&["verify", run.to_str().unwrap()]);
    assert!(ok, "the rerun leaves the original intact: {v}");
    let snap: Value = std::fs::read_to_string(again.join("events.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .find(|l| l["what"] == "snapshot")
        .unwrap();
    let id = run.file_name().unwrap().to_str().unwrap();
    assert_eq!(snap["data"]["rerun_of"]["run"], id);
    // `runs show` names who ran it, how, with what, on which agents.
    let (ok, show) = orchestrator(&["runs", "show", again.to_str().unwrap()]);
    assert!(ok, "{show}");
    for want in [
        format!("rerun of     {id}"),
        "command      ".to_string(),
        "software     orchestrator ".to_string(),
        "agent left   hand-agent ".to_string(),
        "backend sim".to_string(),
        "record       OK".to_string(),
    ] {
        assert!(show.contains(&want), "{want:?} in\n{show}");
    }
    assert!(show.contains("by           "), "{show}");
    // Each agent said what it is, before anything moved.
    let text = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
    let agents: Value = text
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .find(|l| l["what"] == "agents")
        .expect("an `agents` line");
    for h in ["left", "right"] {
        let a = &agents["data"][h];
        assert!(
            a["software"].as_str().unwrap().starts_with("hand-agent "),
            "{a}"
        );
        assert_eq!(a["backend"], "sim");
        assert!(a["fingerprint"]["hand"].is_string(), "{a}");
    }
    let first_node = text.find("\"node_started\"").unwrap();
    assert!(text.find("\"what\":\"agents\"").unwrap() < first_node);
}

/// A snapshot edited (and resealed) to set the cap 21 mm aside instead of 25: the rerun runs
/// the snapshot, so the world differs, and it says where. Then the bad records.
#[test]
fn a_rerun_names_its_differences_and_refuses_records_it_cannot_judge() {
    let run = record_without_its_config("rerun-forged");

    let forged = copy_run(&run, "rerun-forged-aside");
    let p = forged.join("snapshot/protocol.toml");
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.contains("aside_mm = 25.0"));
    std::fs::write(&p, text.replace("aside_mm = 25.0", "aside_mm = 21.0")).unwrap();
    reseal(&forged, |_| {});
    let (ok, v) = orchestrator(&["verify", forged.to_str().unwrap()]);
    assert!(ok, "resealed, it verifies: {v}");
    let (ok, out) = rerun(&forged, "rerun-forged-aside-again");
    println!("{out}");
    assert!(!ok, "{out}");
    assert!(out.contains("1 DIFFERENCE from"), "{out}");
    assert!(
        out.contains("the world after cap_aside/1 readings cap.aside_mm"),
        "{out}"
    );
    assert!(out.contains("the rerun differs from the record"), "{out}");

    // Another protocol version: verify and rerun say so.
    let foreign = copy_run(&run, "rerun-foreign");
    reseal(&foreign, |d| {
        d["orchestrator"]["protocol_version"] = 99.into()
    });
    for args in [vec!["verify"], vec!["rerun", "--sim"]] {
        let mut a = args.clone();
        a.insert(1, foreign.to_str().unwrap());
        let (ok, out) = orchestrator(&a);
        assert!(!ok, "{out}");
        assert!(
            out.contains("recorded with protocol version 99")
                && out.contains("this orchestrator reads version"),
            "{args:?}: {out}"
        );
    }

    // A snapshot that no longer parses (intact as recorded): the file and line are named.
    let stale = copy_run(&run, "rerun-stale");
    let obj = stale.join("snapshot/objects/centrifuge_tube_50ml.toml");
    let t = std::fs::read_to_string(&obj).unwrap();
    std::fs::write(&obj, format!("{t}\nunknown_field = 1\n")).unwrap();
    reseal(&stale, |_| {});
    let (ok, out) = orchestrator(&["verify", stale.to_str().unwrap()]);
    assert!(
        !ok && out.contains("the record is intact")
            && out.contains("its snapshot no longer loads")
            && out.contains("unknown_field"),
        "{out}"
    );
    let (ok, out) = rerun(&stale, "rerun-stale-again");
    assert!(!ok, "{out}");
    assert!(
        out.contains("its snapshot no longer loads") && out.contains("centrifuge_tube_50ml.toml"),
        "{out}"
    );
    assert!(out.contains("unknown_field"), "{out}");

    // Edited without resealing, missing, and without --sim.
    let edited = copy_run(&run, "rerun-edited");
    let ev = edited.join("events.jsonl");
    let t = std::fs::read_to_string(&ev).unwrap();
    std::fs::write(&ev, t.replacen("node_succeeded", "node_failed", 1)).unwrap();
    let (ok, out) = rerun(&edited, "rerun-edited-again");
    assert!(
        !ok && out.contains("cannot rerun") && out.contains("BROKEN"),
        "{out}"
    );
    let (ok, out) = rerun(Path::new("/nonexistent/run"), "rerun-missing");
    assert!(!ok && out.contains("no such run directory"), "{out}");
    let (ok, out) = orchestrator(&["verify", "/nonexistent/run"]);
    assert!(!ok && out.contains("no such run directory"), "{out}");
    let (ok, out) = orchestrator(&["rerun", run.to_str().unwrap()]);
    assert!(!ok && out.contains("--sim"), "{out}");
}

/// The orchestrator (and its agents) killed mid-run: summary.json is the last interim summary,
/// true to its line of the record; verify says the run did not end, list calls it unended,
/// prune keeps it, and rerun refuses it.
#[test]
fn a_killed_orchestrator_leaves_the_last_true_summary() {
    use std::io::{BufRead, BufReader};
    use std::os::unix::process::CommandExt;
    let runs = temp_path("killed-run");
    let mut orch = Command::new(bin("orchestrator"))
        .current_dir(repo())
        .args(["demo", "--time-scale", "2", "--runs-dir"])
        .arg(&runs)
        .process_group(0)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let pgid = nix::unistd::Pid::from_raw(orch.id() as i32);
    let mut lines = BufReader::new(orch.stdout.take().unwrap()).lines();
    loop {
        let l = lines.next().expect("the demo ended early").unwrap();
        if l.contains("done   grasp_tube") {
            break;
        }
    }
    // The whole demo (orchestrator and agents) at once, as a crash would.
    nix::sys::signal::killpg(pgid, nix::sys::signal::Signal::SIGKILL).unwrap();
    let _ = orch.wait();
    let run = the_run(&runs);
    let s = summary_of(&run);
    assert_eq!(s["outcome"], "running", "{s}");
    let grasp = s["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["id"] == "grasp_tube")
        .unwrap();
    assert_eq!(grasp["status"], "succeeded", "{s}");
    let (ok, out) = orchestrator(&["verify", run.to_str().unwrap()]);
    println!("{out}");
    assert!(!ok, "{out}");
    assert!(
        out.contains("the run did not end")
            && out.contains("chain intact")
            && out.contains("summary.json is the last interim summary, written with line")
            && out.contains("grasp_tube succeeded"),
        "{out}"
    );
    let r = runs.to_str().unwrap();
    let (ok, out) = orchestrator(&["runs", "list", "--runs-dir", r]);
    assert!(
        ok && out.contains("unended") && out.contains("1 unended"),
        "{out}"
    );
    let (ok, out) = orchestrator(&["runs", "prune", "--runs-dir", r, "--keep", "0"]);
    assert!(ok && out.contains("kept") && run.exists(), "{out}");
    let (ok, out) = rerun(&run, "killed-rerun");
    assert!(
        !ok && out.contains("cannot rerun") && out.contains("did not end"),
        "{out}"
    );
    // An edited interim summary is found.
    let mut s = s;
    s["nodes"][0]["status"] = "failed".into();
    std::fs::write(run.join("summary.json"), s.to_string()).unwrap();
    let (ok, out) = orchestrator(&["verify", run.to_str().unwrap()]);
    assert!(
        !ok && out.contains("BROKEN") && out.contains("`progress` line") && out.contains("nodes"),
        "{out}"
    );
    // Its report says the run did not end.
    let out = Command::new(bin("orchestrator"))
        .arg("report")
        .arg(&run)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("an interim summary"),
        "{err}"
    );
}

/// A record signed with a record key (`orchestrator certs --record-key`, `demo --record-key`)
/// verifies under that key and names it. The forger who can write the runs folder reseals an
/// edited record (chain and summary recomputed, as above): its signature no longer holds, with
/// or without the key; deleting the signature leaves an UNSIGNED record, which fails `verify
/// --key`.
#[test]
fn a_signed_record_names_its_key_and_a_resealed_forgery_fails_under_it() {
    let keys = temp_path("record-keys");
    let (ok, out) = orchestrator(&["certs", "--out", keys.to_str().unwrap(), "--record-key"]);
    assert!(ok, "{out}");
    let (pem, public) = (keys.join("record-key.pem"), keys.join("record-key.pub"));
    let runs = temp_path("signed-runs");
    demo_into(&runs, &["--record-key", pem.to_str().unwrap()]);
    let run = the_run(&runs);
    let verify = |dir: &Path, key: bool| {
        let mut args = vec!["verify", dir.to_str().unwrap()];
        if key {
            args.extend(["--key", public.to_str().unwrap()]);
        }
        orchestrator(&args)
    };
    let (ok, out) = verify(&run, true);
    assert!(ok && out.contains("the key you trust"), "{out}");
    let (ok, out) = verify(&run, false);
    assert!(
        ok && out.contains("signed by ed25519:") && out.contains("--key"),
        "{out}"
    );
    // Resealed after an edit: the signature names another head.
    let forged = copy_run(&run, "signed-forged");
    reseal(&forged, |d| d["by"] = "someone else".into());
    for key in [false, true] {
        let (ok, out) = verify(&forged, key);
        assert!(
            !ok && out.contains("BROKEN") && out.contains("signature.json"),
            "{out}"
        );
    }
    // The signature deleted: UNSIGNED, and not what the key's holder signed.
    std::fs::remove_file(forged.join("signature.json")).unwrap();
    let (ok, out) = verify(&forged, false);
    assert!(ok && out.contains("UNSIGNED"), "{out}");
    let (ok, out) = verify(&forged, true);
    assert!(!ok && out.contains("no signature.json"), "{out}");
}
