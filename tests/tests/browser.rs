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

/// One browser test at a time: each runs a demo or agents, and the 3D panel's frame rate is
/// measured on a computer not also running the others.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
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
            .or_else(|| l.strip_prefix("refusal shown: "))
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

/// The 3D panel over 3 s: requestAnimationFrame callbacks a second (a slow render delays the
/// next one), those of them that rendered (something had moved), transform messages a second,
/// and the pixel ratio it renders at.
fn frame_rate(b: &Browser) -> [f64; 4] {
    let m = b.eval(
        "const t0 = performance.now(), s = cell3d.stats, f0 = s.frames, r0 = s.renders, m0 = s.tfs; \
         return new Promise(r => setTimeout(() => { const dt = (performance.now() - t0) / 1000; \
           r([(s.frames - f0) / dt, (s.renders - r0) / dt, (s.tfs - m0) / dt, s.ratio]); }, 3000));",
    );
    [0, 1, 2, 3].map(|i| m[i].as_f64().unwrap())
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
    let _one = one_at_a_time();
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
    // The 3D panel: the cell's bodies in their frames, the arms from their agents, a fingertip
    // where the hand model puts it, colours from the hands' states, and the frame rate.
    b.wait_until(
        "the 3D panel has the cell",
        "return !!window.cell3d && cell3d.stats.entities > 50 && cell3d.stats.tfs > 5 \
            && !!cell3d.where('hand/left/tip4') && !!cell3d.where('arm/left/flange')",
        LONG,
    );
    b.wait_until(
        "a held object drawn green on its fingertips",
        "return ['left', 'right'].some(h => [1, 2, 3, 4].some(k => cell3d.colour(`hand/${h}/tip${k}`) === '#21c45e'))",
        LONG,
    );
    let [fps, renders, tfs, ratio] = frame_rate(&b);
    println!(
        "3D panel during the demo at 5x: {fps:.1} frames/s (requestAnimationFrame), {renders:.1} \
         of them rendered, {tfs:.1} transform messages/s, pixel ratio {ratio}"
    );
    assert!(renders > 2.0, "the panel redraws while the cell moves");
    let note = b.eval("return document.getElementById('cell-note').textContent");
    assert!(
        note.as_str().unwrap().contains("arms from their agents"),
        "{note}"
    );
    assert_eq!(b.eval("return cell3d.stats.dropped"), 0);
    // Double-click centres the view on the body under the pointer: the left elbow (a link's
    // sphere at the joint's origin), or whatever is in front of it.
    b.eval(
        "const c = document.getElementById('cell-3d'), [x, y] = cell3d.screen('arm/left/j4'); \
         c.dispatchEvent(new MouseEvent('dblclick', {clientX: x, clientY: y, bubbles: true})); \
         return true;",
    );
    let centred = b.eval("return cell3d.stats.centred || ''");
    println!("double-click centred the view on {centred}");
    assert!(
        !centred.as_str().unwrap().is_empty(),
        "a double-click on the elbow centres the view on a body"
    );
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
    assert_eq!(
        b.eval("return !!window.cell3d && cell3d.stats.entities > 50 && !!cell3d.where('hand/right/tip1')"),
        true,
        "the replay draws the cell in 3D"
    );
    let _ = replay.kill();
    let _ = replay.wait();
}

/// The 3D panel's frame rate, counted with requestAnimationFrame, during a demo at real time
/// (time scale 1, as on hardware; at least 30 asserted) and at the demo's default 10x
/// (printed), with every agent and the orchestrator on this computer.
#[test]
fn the_3d_panel_draws_30_frames_a_second_during_a_real_time_demo() {
    if skip() {
        return;
    }
    let _one = one_at_a_time();
    let (mut demo, b, _runs) = demo_page("browser-3d-fps", "1", false);
    b.wait_until(
        "the 3D panel has the cell",
        "return !!window.cell3d && cell3d.stats.entities > 50 && cell3d.stats.renders > 0",
        LONG,
    );
    // The page settles (its first second builds everything, its resolution adapts to this
    // computer within a few), then 3 s are counted.
    std::thread::sleep(Duration::from_secs(3));
    let [fps, renders, tfs, ratio] = frame_rate(&b);
    println!(
        "3D panel during the demo at 1x: {fps:.1} frames/s (requestAnimationFrame), {renders:.1} \
         of them rendered, {tfs:.1} transform messages/s, pixel ratio {ratio}"
    );
    // The picture in the README: full resolution, mid-run.
    b.eval("cell3d.setRatio(1); return true;");
    std::thread::sleep(Duration::from_millis(500));
    let shot = b.element_screenshot("#cell-3d", "cell-3d.png");
    println!("screenshot: {}", shot.display());
    if std::env::var_os("UPDATE_SCREENSHOTS").is_some() {
        std::fs::copy(&shot, repo().join("docs/img/cell-3d.png")).unwrap();
    }
    let _ = demo.kill();
    let _ = demo.wait();
    assert!(
        renders >= 10.0,
        "the panel redraws as the cell moves: {renders:.1} renders/s"
    );
    assert!(
        fps >= 30.0,
        "the 3D panel drew {fps:.1} frames/s at 1x, fewer than 30"
    );

    // The demo's default pace (`orchestrator demo`: 10x, a 54 s run in about 6 s): counted
    // from the moment the panel draws, while the run still goes on.
    let (mut demo, b, _runs) = demo_page("browser-3d-fps-10x", "10", false);
    b.wait_until(
        "the 3D panel has the cell at 10x",
        "return !!window.cell3d && cell3d.stats.entities > 50 && cell3d.stats.renders > 0",
        LONG,
    );
    let [fps, renders, tfs, ratio] = frame_rate(&b);
    let running = b.eval(&node_status("close_tube"));
    println!(
        "3D panel during the demo at 10x: {fps:.1} frames/s (requestAnimationFrame), {renders:.1} \
         of them rendered, {tfs:.1} transform messages/s, pixel ratio {ratio}; close_tube {running} at the end"
    );
    let _ = demo.kill();
    let _ = demo.wait();
    // Printed, not asserted: at 10x the agents' own work shares the two cores with the
    // browser (an earlier machine of this kind gave 14-37 frames/s at 5x, docs/views.md), and
    // the 6 s run may be over before the page has drawn it (seen on a clean-clone CI run).
    if renders < 10.0 {
        println!("note: the 10x run moved little or ended while it was counted");
    } else if fps < 30.0 {
        println!("note: fewer than 30 frames/s at 10x on this computer");
    }
}

/// `orchestrator check --show`: a protocol refused for a collision (the tube hand's pair pose
/// 50 mm lower drives the tube 10 mm into the bench) drawn in 3D: the motion playing, the two
/// bodies red, the time and depth as labels.
#[test]
fn check_show_draws_the_refused_collision_in_red_with_its_time_and_depth() {
    if skip() {
        return;
    }
    let _one = one_at_a_time();
    let dir = temp_path("browser-check-show");
    std::fs::create_dir_all(&dir).unwrap();
    let ws = std::fs::read_to_string(repo().join("config/workstations/humanoid-bench.toml"))
        .unwrap()
        .replace(
            "first = { xyz_m = [0.20, 0.14, 0.10]",
            "first = { xyz_m = [0.20, 0.14, 0.05]",
        );
    let wfile = dir.join("crossed.toml");
    std::fs::write(&wfile, ws).unwrap();
    let (mut check, url, _out) = with_view(&[
        "check",
        "config/protocols/bimanual-transfer.toml",
        "--embodiment",
        "config/embodiments/humanoid.toml",
        "--workstation",
        wfile.to_str().unwrap(),
        "--show",
        "127.0.0.1:0",
    ]);
    let b = Browser::start(&dir);
    b.goto(&url);
    b.wait_until(
        "the refusal drawn, moving",
        "return !!window.cell3d && cell3d.stats.entities > 50 && cell3d.stats.tfs > 20",
        LONG,
    );
    let red = "'#f04545'";
    assert_eq!(
        b.eval(&format!(
            "return cell3d.colour('bench') === {red} && cell3d.colour('object/centrifuge_tube_50ml/body') === {red}"
        )),
        true,
        "the bench and the tube are red"
    );
    assert_eq!(
        b.eval(&format!(
            "return cell3d.colour('arm/right/link3/shaft') === {red}"
        )),
        false,
        "nothing else is"
    );
    let labels = b.eval("return cell3d.labels().join(' | ')");
    let labels = labels.as_str().unwrap();
    assert!(
        labels.contains("collision at t = 31.51 s, 10.0 mm into each other")
            && labels.contains("`centrifuge_tube_50ml` in arm `left`'s hand and the bench top"),
        "{labels}"
    );
    let title = b.eval("return document.getElementById('title').textContent");
    assert!(title.as_str().unwrap().starts_with("refused: "), "{title}");
    // The motion plays (a loop of about 4 s, 1 s of it held at the collision): the tube is
    // not where it was at every look.
    let at = "return JSON.stringify(cell3d.where('object/centrifuge_tube_50ml'))";
    let looks: Vec<_> = (0..4)
        .map(|_| {
            std::thread::sleep(Duration::from_millis(600));
            b.eval(at)
        })
        .collect();
    assert!(
        looks.iter().any(|l| *l != looks[0]),
        "the refused motion plays: {looks:?}"
    );
    println!(
        "screenshot: {}",
        b.element_screenshot("#cell-3d", "check-show.png").display()
    );
    let _ = check.kill();
    let _ = check.wait();
}

#[test]
fn the_e_stop_button_latches_every_agent() {
    if skip() {
        return;
    }
    let _one = one_at_a_time();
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
        // The 3D panel draws the latched hand's grippers and its arm in the e-stop colour.
        b.wait_until(
            &format!("{h} drawn e-stopped in 3D"),
            &format!(
                "return cell3d.colour('hand/{h}/tip1') === '#d945f0' && cell3d.colour('arm/{h}/link3/shaft') === '#d945f0'"
            ),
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
    let _one = one_at_a_time();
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
    // A cell geometry whose body is named in markup, and a pose whose frame has no finite
    // position: refused and counted, never drawn.
    let geometry = serde_json::json!({"version": 1, "run": "x", "embodiment": "e", "workstation": "w",
        "hands": {}, "fixed": [], "bodies": [{"id": pwn, "frame": "world", "kind": "part", "owner": "o",
        "shape": "sphere", "diameter_m": 0.1, "xyz_m": [0.0, 0.0, 0.0], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]}]})
    .to_string();
    let pose = serde_json::json!({"version": 1, "run": "x", "seq": 1, "t_s": 0.0, "arms": {},
        "frames": [{"parent": "world", "child": "a", "xyz_m": [1e300, 0.0, 0.0], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]}]})
    .to_string();
    let counted = "const t = document.getElementById('log').textContent; \
         return t.includes('refused a message on cartesian/v1/orchestrator/x/geometry') \
             && t.includes('refused a message on cartesian/v1/orchestrator/x/cell')";
    let mut refused = false;
    for _ in 0..100 {
        rt.block_on(async {
            s.put("cartesian/v1/orchestrator/x/geometry", geometry.clone())
                .await
                .unwrap();
            s.put("cartesian/v1/orchestrator/x/cell", pose.clone())
                .await
                .unwrap();
        });
        std::thread::sleep(Duration::from_millis(300));
        if b.eval(counted) == serde_json::Value::Bool(true) {
            refused = true;
            break;
        }
    }
    assert!(
        refused,
        "a forged cell geometry and pose are refused and counted"
    );
    assert_eq!(
        b.eval("return window.cell3d.stats.entities"),
        0,
        "nothing forged was drawn"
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
