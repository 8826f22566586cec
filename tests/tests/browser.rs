//! The operator's view in a real browser (headless Debian chromium over WebDriver): the live page
//! of a demo run until `dispense` succeeds, the e-stop button latching every agent, the run
//! report, a replay, and a page that survives a lost agent and a malformed message.
//! Screenshots go to the test's temp folder (printed).

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use system_tests::browser::{self, Browser};
use system_tests::{bin, repo, temp_path, the_run};

const LONG: Duration = Duration::from_secs(180);

fn skip() -> bool {
    if let Some(why) = browser::unavailable() {
        println!("SKIPPED: {why}");
        return true;
    }
    false
}

/// Starts `orchestrator ARGS`, waits for its `live view: URL` line; returns the child, the URL
/// and the rest of its stdout (drained on a thread into the returned receiver).
fn with_view(args: &[&str]) -> (Child, String, std::sync::mpsc::Receiver<String>) {
    let mut child = Command::new(bin("orchestrator"))
        .current_dir(repo())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let out = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    let url = loop {
        let l = rx.recv_timeout(LONG).expect("a `live view:` line");
        if let Some(u) = l
            .strip_prefix("live view: ")
            .or_else(|| l.split(": ").nth(1).filter(|_| l.starts_with("replay of")))
        {
            break u.split_whitespace().next().unwrap().to_string();
        }
    };
    (child, url, rx)
}

/// A demo at `scale` serving its live page (`--control` if asked), a browser on the page, and
/// the demo's runs folder.
fn demo_page(tag: &str, scale: &str, control: bool) -> (Child, Browser, std::path::PathBuf) {
    let dir = temp_path(tag);
    let runs = dir.join("runs");
    let mut args = vec!["demo", "--time-scale", scale, "--serve", "127.0.0.1:0"];
    if control {
        args.push("--control");
    }
    let runs_s = runs.to_string_lossy().to_string();
    args.extend(["--runs-dir", &runs_s]);
    let (demo, url, _out) = with_view(&args);
    let b = Browser::start(&dir);
    b.goto(&url);
    (demo, b, runs)
}

fn node_status(node: &str) -> String {
    format!("return document.getElementById('node-{node}')?.dataset.status ?? null")
}

fn is(script_value: &str, want: &str) -> String {
    format!("const v = (function(){{ {script_value} }})(); return v === '{want}';")
}

const NODES: [&str; 15] = [
    "approach_tube",
    "grasp_tube",
    "lift_tube",
    "open_tube",
    "cap_aside",
    "approach_pipette",
    "grasp_pipette",
    "lift_pipette",
    "prepare_pipette",
    "dip",
    "aspirate",
    "withdraw",
    "position",
    "dispense",
    "close_tube",
];

#[test]
fn the_live_page_follows_a_demo_to_dispense_and_the_report_and_replay_show_the_run() {
    if skip() {
        return;
    }
    let (mut demo, b, runs) = demo_page("browser-demo", "5", false);
    let url = b.eval("return location.href").as_str().unwrap().to_string();
    b.wait_until(
        "the DAG drawn",
        &format!(
            "return document.querySelectorAll('#dag-graph g.node').length === {}",
            NODES.len()
        ),
        LONG,
    );
    // Without --control the buttons are disabled, and the page says why.
    assert_eq!(
        b.eval("return document.getElementById('btn-estop').disabled"),
        true
    );
    let note = b.eval("return document.getElementById('control-note').textContent");
    assert!(note.as_str().unwrap().contains("read-only"), "{note}");
    // The API refuses too, with the reason.
    let api = url.trim_end_matches('/').to_string() + "/api/control/estop";
    let mut r = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .new_agent()
        .post(&api)
        .send_empty()
        .unwrap();
    assert_eq!(r.status().as_u16(), 403);
    let body: serde_json::Value = r.body_mut().read_json().unwrap();
    assert!(
        body["error"].as_str().unwrap().contains("--control"),
        "{body}"
    );
    // Hands and arms appear, joints as bars.
    b.wait_until(
        "both hands' joints",
        "return !!document.getElementById('joint-left-6') && !!document.getElementById('joint-right-6')",
        LONG,
    );
    b.screenshot("live-running.png");
    b.wait_until(
        "dispense succeeded",
        &is(&node_status("dispense"), "succeeded"),
        LONG,
    );
    let shot = b.screenshot("live-dispensed.png");
    println!("screenshot: {}", shot.display());
    let st = demo.wait().unwrap();
    assert!(st.success(), "the demo succeeded");

    // The report of the same run: every node and both hands' plots are in the DOM.
    let run_dir = the_run(&runs);
    b.goto(&format!("file://{}/report.html", run_dir.display()));
    for n in NODES {
        assert_eq!(
            b.eval(&format!(
                "return !!document.getElementById('gantt-{n}') && !!document.getElementById('row-{n}')"
            )),
            true,
            "{n} in the report"
        );
    }
    for h in ["left", "right"] {
        for p in ["position", "effort", "contact"] {
            let id = format!("plot-{h}-{p}");
            assert_eq!(
                b.eval(&format!(
                    "const e = document.getElementById('{id}'); return !!e && e.querySelectorAll('polyline, rect').length > 0"
                )),
                true,
                "{id}"
            );
        }
    }
    assert_eq!(
        b.eval("return document.getElementById('outcome').textContent"),
        "succeeded"
    );
    println!("screenshot: {}", b.screenshot("report.png").display());

    // The record played back into the live view.
    let (mut replay, url, _o) = with_view(&[
        "replay",
        run_dir.to_str().unwrap(),
        "--serve",
        "127.0.0.1:0",
        "--speed",
        "1",
    ]);
    b.goto(&url);
    b.wait_until(
        "the replay reaches dispense succeeded",
        &is(&node_status("dispense"), "succeeded"),
        LONG,
    );
    b.screenshot("replay.png");
    let _ = replay.kill();
    let _ = replay.wait();
}

#[test]
fn the_e_stop_button_latches_every_agent() {
    if skip() {
        return;
    }
    let (mut demo, b, runs) = demo_page("browser-estop", "2", true);
    // Any moment of the run (the page may connect late on a loaded machine).
    b.wait_until(
        "the run running",
        "return document.getElementById('stage').textContent === 'running'",
        LONG,
    );
    assert_eq!(
        b.eval("return document.getElementById('btn-estop').disabled"),
        false
    );
    b.click("#btn-estop");
    for h in ["left", "right"] {
        b.wait_until(
            &format!("{h} latched"),
            &format!("return document.getElementById('activity-{h}').textContent === 'estop'"),
            Duration::from_secs(30),
        );
    }
    println!("screenshot: {}", b.screenshot("estop.png").display());
    let st = demo.wait().unwrap();
    assert!(!st.success(), "an e-stopped run is not a success");
    // The agents' own states in the record say so too.
    let run_dir = the_run(&runs);
    let rec = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap();
    for h in ["left", "right"] {
        assert!(
            rec.lines().any(|l| l.contains("\"what\":\"agent_state\"")
                && l.contains(&format!("\"hand\":\"{h}\""))
                && l.contains("\"activity\":\"estop\"")),
            "{h}'s latched state in the record"
        );
    }
    assert!(rec.contains("e-stop pressed on the live view"));
}

#[test]
fn a_separate_view_process_survives_a_malformed_message_and_a_lost_agent() {
    if skip() {
        return;
    }
    let dir = temp_path("browser-view");
    let mut cell = system_tests::two_agents();
    let [p1, p2] = cell.ports;
    let (mut view, url, _out) = with_view(&[
        "view",
        "--connect",
        &format!("tcp/127.0.0.1:{p1}"),
        "--connect",
        &format!("tcp/127.0.0.1:{p2}"),
        "--listen",
        "127.0.0.1:0",
    ]);
    let b = Browser::start(&dir);
    b.goto(&url);
    for h in ["left", "right"] {
        b.wait_until(
            &format!("{h} idle"),
            &format!("return document.getElementById('activity-{h}')?.textContent === 'idle'"),
            LONG,
        );
    }
    // Read-only by default.
    assert_eq!(
        b.eval("return document.getElementById('btn-abort').disabled"),
        true
    );
    // Garbage on a hand's state key and on a run's status key, put until the view has it (a
    // fresh session's first puts may go out before zenoh has routed them to the view).
    let (rt, s) = system_tests::session(p1);
    let shown = "const t = document.getElementById('log').textContent; \
         return t.includes('malformed message on cartesian/v1/hand/left/state') \
             && t.includes('malformed message on cartesian/v1/orchestrator/x/status')";
    let mut seen = false;
    for _ in 0..100 {
        rt.block_on(async {
            s.put("cartesian/v1/hand/left/state", "{not json")
                .await
                .unwrap();
            s.put("cartesian/v1/orchestrator/x/status", "{\"version\":1}")
                .await
                .unwrap();
        });
        std::thread::sleep(Duration::from_millis(300));
        if b.eval(shown) == serde_json::Value::Bool(true) {
            seen = true;
            break;
        }
    }
    assert!(seen, "the view shows the malformed messages");
    // Markup from the network: a real-looking state whose body names a hand of markup (on the
    // left hand's key: refused and counted), and a hand's state (a hand no agent serves, so no
    // real state replaces it) with markup in every text field: shown as text. Neither may
    // become an element or run a script.
    let pwn = "x\"><img id=\"pwned\" src=\"x\" onerror=\"document.title='pwned'\">";
    let (q, v, e, c) = ([1.0f64; 7], [0.0f64; 7], [300u16; 7], [false; 7]);
    let state = |hand: &str, text: &str| {
        serde_json::json!({"version": 1, "hand": hand, "t_s": 1.0, "homed": true,
            "q_mm": q, "speed_mm_s": v, "effort": e, "contact": c,
            "activity": "idle", "reason": text, "holding": text, "fault": text, "step": text,
            "run": text})
        .to_string()
    };
    let injected =
        "return !!document.getElementById('pwned') || !!document.getElementById('pwned2') \
         || document.title === 'pwned' || document.querySelectorAll('img').length > 0";
    let counted = "return document.getElementById('refused').textContent.startsWith('refused') \
         && document.getElementById('log').textContent.includes('its body names hand')";
    let mut refused = false;
    for _ in 0..100 {
        rt.block_on(async {
            s.put("cartesian/v1/hand/left/state", state(pwn, "fine"))
                .await
                .unwrap();
            s.put(
                "cartesian/v1/hand/ghost/state",
                state("ghost", &pwn.replace("pwned", "pwned2")),
            )
            .await
            .unwrap();
        });
        std::thread::sleep(Duration::from_millis(300));
        assert_eq!(
            b.eval(injected),
            serde_json::Value::Bool(false),
            "markup became the page"
        );
        if b.eval(counted) == serde_json::Value::Bool(true) {
            refused = true;
            break;
        }
    }
    assert!(
        refused,
        "the forged hand name is refused and counted on the page"
    );
    b.wait_until(
        "a hand's markup shown as text",
        "return document.querySelector('#hand-ghost .meta').textContent.includes('onerror')",
        Duration::from_secs(10),
    );
    assert_eq!(
        b.eval(injected),
        serde_json::Value::Bool(false),
        "no element was injected"
    );
    assert_ne!(b.eval("return document.title"), "pwned");
    println!(
        "screenshot: {}",
        b.screenshot("view-injected.png").display()
    );
    // The right agent dies: the page says so; the left keeps updating (not marked stale).
    drop(cell.agents[1].0.kill());
    b.wait_until(
        "right shown lost",
        "return document.getElementById('lost-right').textContent.startsWith('LOST')",
        Duration::from_secs(30),
    );
    std::thread::sleep(Duration::from_secs(3));
    assert_eq!(
        b.eval("return document.getElementById('lost-left').textContent"),
        "",
        "the live hand is still live"
    );
    assert_eq!(
        b.eval("return document.getElementById('activity-left').textContent"),
        "idle"
    );
    println!("screenshot: {}", b.screenshot("view-lost.png").display());
    let _ = view.kill();
    let _ = view.wait();
    drop(s);
}
