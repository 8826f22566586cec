//! What a run leaves behind, read by others: `run.mcap` read by Foxglove's own Python `mcap`
//! reader with every message validated against its channel's JSON Schema, and `orchestrator
//! report` on a damaged record (names the file and line, renders the rest).

use std::path::PathBuf;
use std::process::Command;

use system_tests::{bin, python_with, repo, temp_path};

fn demo_record(tag: &str) -> PathBuf {
    let runs = temp_path(tag);
    let out = Command::new(bin("orchestrator"))
        .current_dir(repo())
        .args(["demo", "--runs-dir"])
        .arg(&runs)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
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
            let out = Command::new(py)
                .arg(repo().join("tests/python/check_mcap.py"))
                .arg(run.join("run.mcap"))
                .output()
                .unwrap();
            let text = String::from_utf8_lossy(&out.stdout);
            assert!(
                out.status.success(),
                "{text}\n{}",
                String::from_utf8_lossy(&out.stderr)
            );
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
            println!("{text}");
        }
    }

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
