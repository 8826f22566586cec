//! What a run leaves behind, read by others: `run.mcap` read by Foxglove's own Python `mcap`
//! reader with every message validated against its channel's JSON Schema, and `orchestrator
//! report` on a damaged record (names the file and line, renders the rest).

use std::path::PathBuf;
use std::process::Command;

use system_tests::{bin, demo_into, orchestrator, python_with, repo, temp_path};

/// Runs `tests/python/<script>` with `args`; its stdout, or a failure with both outputs.
fn python(py: &std::path::Path, script: &str, args: &[&std::ffi::OsStr]) -> String {
    let out = Command::new(py)
        .arg(repo().join("tests/python").join(script))
        .args(args)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{script}: {text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    text
}

fn demo_record(tag: &str) -> PathBuf {
    let runs = temp_path(tag);
    demo_into(&runs, &[]);
    std::fs::read_dir(&runs)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path()
}

#[test]
fn a_runs_mcap_reads_in_foxglove_s_reader_and_a_damaged_record_still_reports() {
    let run = demo_record("recording");
    for f in ["events.jsonl", "summary.json", "report.html", "run.mcap"] {
        assert!(run.join(f).exists(), "{f} written");
    }
    match python_with("mcap, jsonschema") {
        None => println!(
            "SKIPPED the MCAP reader check: no Python with `mcap` and `jsonschema` (.ci/run makes .ci/venv; or set CARTESIAN_PYTHON)"
        ),
        Some(py) => {
            let text = python(&py, "check_mcap.py", &[run.join("run.mcap").as_os_str()]);
            for h in ["left", "right"] {
                for (tail, schema) in [
                    ("state", "AgentState"),
                    ("event", "AgentEvent"),
                    ("cmd", "ToAgent"),
                    ("cmd/reply", "FromAgent"),
                ] {
                    let want = format!("cartesian/v1/hand/{h}/{tail} [{schema}]");
                    assert!(text.contains(&want), "{want} in\n{text}");
                }
            }
            assert!(text.contains("/status [RunStatus]"), "{text}");
            // The 3D scene, in Foxglove's own messages (validated above against Foxglove's
            // own schemas, which the file carries).
            for want in [
                "/tf [foxglove.FrameTransforms]",
                "/scene [foxglove.SceneUpdate]",
                "/cell [CellPose]",
                "/geometry [CellGeometry]",
            ] {
                assert!(text.contains(want), "{want} in\n{text}");
            }
            println!("{text}");
        }
    }
    flanges_compose_to_forward_kinematics(&run);

    // A damaged copy: the last line cut in half, the summary gone.
    let bad = temp_path("damaged-run");
    std::fs::create_dir_all(&bad).unwrap();
    let ev = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
    let cut = ev.len() - ev.lines().last().unwrap().len() / 2 - 1;
    std::fs::write(bad.join("events.jsonl"), &ev[..cut]).unwrap();
    let lines = ev[..cut].lines().count();
    let out = Command::new(bin("orchestrator"))
        .arg("report")
        .arg(&bad)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "a damaged record is not reported as clean"
    );
    assert!(
        err.contains(&format!("events.jsonl:{lines}: the last line is cut off")),
        "{err}"
    );
    assert!(err.contains("summary.json: missing"), "{err}");
    let html = std::fs::read_to_string(bad.join("report.html")).unwrap();
    assert!(
        html.contains("id=\"gantt-dispense\""),
        "the rest still renders"
    );
    assert!(html.contains("id=\"plot-left-position\""));
    assert!(html.contains("This record is damaged or incomplete"));

    // No record at all.
    let out = Command::new(bin("orchestrator"))
        .args(["report", "/nonexistent/run"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("/nonexistent/run: no such run record"),
        "{err}"
    );
}

/// The record's transforms, composed by Python from `/tf` alone at sampled times, put each
/// flange where `orchestrator arm fk` puts it for the joints the record's cell pose gives:
/// within 0.1 mm and 0.01 degrees.
fn flanges_compose_to_forward_kinematics(run: &std::path::Path) {
    let Some(py) = python_with("mcap, numpy") else {
        println!("SKIPPED the transform check: no Python with `mcap` and `numpy`");
        return;
    };
    let text = python(
        &py,
        "mcap_flanges.py",
        &[run.join("run.mcap").as_os_str(), "20".as_ref()],
    );
    let events = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
    let emb = events
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["what"] == "run_started")
        .and_then(|v| v["data"]["embodiment"].as_str().map(str::to_string))
        .expect("the record names its embodiment");
    let file = repo().join(format!("config/embodiments/{emb}.toml"));
    let (mut samples, mut worst_mm, mut worst_deg) = (0, 0.0f64, 0.0f64);
    for line in text.lines() {
        let s: serde_json::Value = serde_json::from_str(line).unwrap();
        let q: Vec<String> = s["q"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap().to_string())
            .collect();
        let fk = Command::new(bin("orchestrator"))
            .args(["arm", "fk", "--embodiment"])
            .arg(&file)
            .args([
                "--arm",
                s["arm"].as_str().unwrap(),
                "--joints",
                &q.join(","),
            ])
            .output()
            .unwrap();
        assert!(
            fk.status.success(),
            "{}",
            String::from_utf8_lossy(&fk.stderr)
        );
        let fk: serde_json::Value = serde_json::from_slice(&fk.stdout).unwrap();
        let want = &fk["flange_in_workstation"];
        let v = |x: &serde_json::Value| -> Vec<f64> {
            x.as_array()
                .unwrap()
                .iter()
                .map(|c| c.as_f64().unwrap())
                .collect()
        };
        let (p, pw) = (v(&s["xyz_m"]), v(&want["position_m"]));
        let mm = 1000.0 * (0..3).map(|i| (p[i] - pw[i]).powi(2)).sum::<f64>().sqrt();
        let (r, rw) = (v(&s["quat_wxyz"]), v(&want["quat_wxyz"]));
        let dot: f64 = (0..4).map(|i| r[i] * rw[i]).sum::<f64>().abs().min(1.0);
        let deg = 2.0 * dot.acos().to_degrees();
        worst_mm = worst_mm.max(mm);
        worst_deg = worst_deg.max(deg);
        samples += 1;
    }
    println!("{samples} sampled flanges: /tf composes to `arm fk` within {worst_mm:.2e} mm and {worst_deg:.2e} deg");
    assert!(samples >= 20, "{samples} samples");
    assert!(worst_mm < 0.1, "{worst_mm} mm");
    assert!(worst_deg < 0.01, "{worst_deg} deg");
}

/// `orchestrator verify` on a demo record: OK intact; an edited line, a deleted line, a cut
/// file and an edited summary each named; a missing directory refused.
#[test]
fn verify_passes_a_true_record_and_names_the_first_break() {
    let run = demo_record("verify");
    let verify = |dir: &std::path::Path| orchestrator(&["verify", dir.to_str().unwrap()]);
    let (ok, out) = verify(&run);
    assert!(
        ok && out.contains(": OK: ") && out.contains("snapshot files match"),
        "{out}"
    );
    let events = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
    let lines: Vec<&str> = events.lines().collect();
    // Every command names who sent it (no TLS here: the OS user and host).
    let commands: Vec<serde_json::Value> = lines
        .iter()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["what"] == "command")
        .collect();
    assert!(commands.len() >= 5, "{}", commands.len());
    for c in &commands {
        assert!(
            c["data"]["by"]
                .as_str()
                .is_some_and(|b| b.contains('@') && !b.starts_with("unknown@")),
            "{c}"
        );
    }
    let copy = |tag: &str, text: String, summary: Option<String>| {
        let d = temp_path(tag);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("events.jsonl"), text).unwrap();
        let s =
            summary.unwrap_or_else(|| std::fs::read_to_string(run.join("summary.json")).unwrap());
        std::fs::write(d.join("summary.json"), s).unwrap();
        d
    };
    let join = |l: &[&str]| l.iter().map(|x| format!("{x}\n")).collect::<String>();
    // An edited line (a node's verdict in the middle of the record).
    let mut edited: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
    let k = edited
        .iter()
        .position(|l| l.contains("\"node_succeeded\""))
        .unwrap();
    edited[k] = edited[k].replace("node_succeeded", "node_skipped");
    let refs: Vec<&str> = edited.iter().map(String::as_str).collect();
    let (ok, out) = verify(&copy("verify-edited", join(&refs), None));
    assert!(
        !ok && out.contains(&format!("line {}", k + 2))
            && out.contains(&format!("line {} was edited", k + 1)),
        "{out}"
    );
    // A deleted line.
    let mut deleted = lines.clone();
    deleted.remove(3);
    let (ok, out) = verify(&copy("verify-deleted", join(&deleted), None));
    assert!(!ok && out.contains("line 4"), "{out}");
    // Cut short in the middle of a line.
    let cut = events[..events.len() - 20].to_string();
    let (ok, out) = verify(&copy("verify-cut", cut, None));
    assert!(!ok && out.contains("cut short"), "{out}");
    // The summary edited to say the run succeeded differently.
    let s = std::fs::read_to_string(run.join("summary.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&s).unwrap();
    v["makespan_s"] = serde_json::json!(1.0);
    let (ok, out) = verify(&copy("verify-summary", events.clone(), Some(v.to_string())));
    assert!(!ok && out.contains("field `makespan_s`"), "{out}");
    // A snapshot file swapped for another (the hand file the run was planned with).
    let swapped = temp_path("verify-swapped");
    assert!(Command::new("cp")
        .arg("-r")
        .arg(&run)
        .arg(&swapped)
        .status()
        .unwrap()
        .success());
    assert!(swapped.join("snapshot/protocol.toml").exists());
    std::fs::write(
        swapped.join("snapshot/hands/left.toml"),
        std::fs::read_to_string(repo().join("config/hands/right.toml")).unwrap(),
    )
    .unwrap();
    let (ok, out) = verify(&swapped);
    assert!(
        !ok && out.contains("snapshot/hands/left.toml is not the file the run recorded"),
        "{out}"
    );
    // No such run.
    let (ok, out) = verify(&temp_path("verify-none"));
    assert!(!ok && out.contains("no such run directory"), "{out}");
}

/// A record that cannot be written stops the run. On a 64 KiB tmpfs (root only: the test mounts
/// it) the snapshot does not fit: the run does not start. On 512 KiB it fits and the events run
/// out of room mid-run: the run is aborted to a hold, loudly, and exits non-zero.
#[test]
fn a_full_disk_stops_the_run_loudly() {
    let root = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Uid:"))
                .map(|l| l.split_whitespace().nth(1) == Some("0"))
        })
        .unwrap_or(false);
    if !root {
        println!("SKIPPED the full-disk test: not root (it mounts a small tmpfs)");
        return;
    }
    let demo_on = |size: &str| -> Option<(bool, String)> {
        let dir = temp_path(&format!("full-disk-{size}"));
        std::fs::create_dir_all(&dir).unwrap();
        let mounted = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir)
            .status()
            .is_ok_and(|s| s.success());
        if !mounted {
            return None;
        }
        let out = Command::new(bin("orchestrator"))
            .current_dir(repo())
            .args(["demo", "--runs-dir"])
            .arg(&dir)
            .output()
            .unwrap();
        let _ = Command::new("umount").arg(&dir).status();
        Some((
            out.status.success(),
            format!(
                "{}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ),
        ))
    };
    let Some((ok, text)) = demo_on("64k") else {
        println!("SKIPPED the full-disk test: mount -t tmpfs failed here");
        return;
    };
    assert!(!ok, "{text}");
    assert!(text.contains("writing the run's snapshot"), "{text}");
    assert!(text.contains("No space left on device"), "{text}");
    assert!(!text.contains("start  "), "no node started: {text}");
    let (ok, text) = demo_on("512k").unwrap();
    assert!(!ok, "a run with no record must not succeed: {text}");
    assert!(text.contains("RUN RECORD FAILED"), "{text}");
    assert!(
        text.contains("the run record cannot be written, and a run never goes on unrecorded"),
        "{text}"
    );
    assert!(text.contains("every remaining hand told to hold"), "{text}");
    assert!(text.contains("No space left on device"), "{text}");
}

/// `orchestrator runs list|show|prune` on a runs folder with two demo records, one of them
/// edited: list marks it BROKEN; prune --keep 0 deletes the true one and keeps the broken one
/// (evidence) until --force.
#[test]
fn runs_list_shows_broken_records_and_prune_keeps_them_unless_forced() {
    let runs = temp_path("runs-prune");
    for _ in 0..2 {
        demo_into(&runs, &[]);
    }
    let mut dirs: Vec<_> = std::fs::read_dir(&runs)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    dirs.sort();
    let edited = dirs[0].join("events.jsonl");
    let t = std::fs::read_to_string(&edited).unwrap();
    std::fs::write(&edited, t.replacen("node_succeeded", "node_skipped", 1)).unwrap();
    let orch = orchestrator;
    let r = runs.to_str().unwrap();
    let (ok, out) = orch(&["runs", "list", "--runs-dir", r]);
    assert!(ok && out.contains("2 runs: 1 BROKEN"), "{out}");
    assert!(
        out.contains("bimanual-transfer") && out.contains("BROKEN"),
        "{out}"
    );
    let (ok, out) = orch(&["runs", "show", dirs[1].to_str().unwrap()]);
    assert!(ok && out.contains("record       OK"), "{out}");
    let (ok, out) = orch(&["runs", "show", dirs[0].to_str().unwrap()]);
    assert!(!ok && out.contains("BROKEN"), "{out}");
    let (ok, out) = orch(&["runs", "prune", "--runs-dir", r, "--keep", "0"]);
    assert!(ok && out.contains("kept: it fails verification"), "{out}");
    assert!(dirs[0].exists() && !dirs[1].exists(), "{out}");
    let (ok, out) = orch(&["runs", "prune", "--runs-dir", r, "--keep", "0", "--force"]);
    assert!(ok && out.contains("1 deleted"), "{out}");
    assert!(!dirs[0].exists());
    let (ok, out) = orch(&["runs", "prune", "--runs-dir", r]);
    assert!(!ok && out.contains("say what to prune"), "{out}");
    let (ok, out) = orch(&["runs", "prune", "--runs-dir", r, "--older-than", "soon"]);
    assert!(!ok && out.contains("give an age like 30d"), "{out}");
}

/// A record still being written is never pruned, not even with --force: a demo at time scale 1
/// is pruned mid-run (its interim summary says `running`, its orchestrator's pid is alive), and
/// kept; once its orchestrator is killed, --force deletes it.
#[test]
fn prune_never_deletes_a_run_that_is_still_being_written() {
    let runs = temp_path("runs-prune-live");
    use std::os::unix::process::CommandExt;
    // In a process group of its own: killing the group takes its agents too.
    let mut demo = std::process::Command::new(system_tests::bin("orchestrator"))
        .current_dir(system_tests::repo())
        .args(["demo", "--time-scale", "1", "--runs-dir"])
        .arg(&runs)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .process_group(0)
        .spawn()
        .unwrap();
    // Until its first interim summary (`"outcome": "running"`) is on disk. A run that ended
    // before any node started (on a loaded computer) has no interim summary: said, not pruned.
    let t0 = std::time::Instant::now();
    let dir = loop {
        let d = std::fs::read_dir(&runs)
            .ok()
            .and_then(|mut r| r.next())
            .map(|e| e.unwrap().path());
        if let Some(d) = d {
            let summary = std::fs::read_to_string(d.join("summary.json")).ok();
            let outcome = summary
                .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
                .and_then(|v| v["outcome"].as_str().map(str::to_string));
            match outcome.as_deref() {
                Some("running") => break d,
                Some(end) => panic!(
                    "the demo ended ({end}) before its first interim summary:\n{}",
                    std::fs::read_to_string(d.join("events.jsonl")).unwrap_or_default()
                ),
                None => {}
            }
        }
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(120),
            "no record"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let r = runs.to_str().unwrap();
    let (_, verified) = orchestrator(&["verify", dir.to_str().unwrap()]);
    let (ok, out) = orchestrator(&["runs", "prune", "--runs-dir", r, "--keep", "0", "--force"]);
    assert!(
        ok && out.contains("is still running") && out.contains("0 deleted"),
        "{out}\n(verify had said: {verified})"
    );
    assert!(dir.exists());
    let group = nix::unistd::Pid::from_raw(demo.id() as i32);
    nix::sys::signal::killpg(group, nix::sys::signal::Signal::SIGKILL).unwrap();
    let _ = demo.wait();
    let (ok, out) = orchestrator(&["runs", "prune", "--runs-dir", r, "--keep", "0"]);
    assert!(
        ok && out.contains("--force deletes it") && dir.exists(),
        "{out}"
    );
    let (ok, out) = orchestrator(&["runs", "prune", "--runs-dir", r, "--keep", "0", "--force"]);
    assert!(ok && out.contains("1 deleted") && !dir.exists(), "{out}");
}
