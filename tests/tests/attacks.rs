//! The attacks of issue 25, each tried with real requests against the real binaries: HTTP to
//! the live view (cross-site POST, foreign Host), zenoh messages from a second session (a forged
//! node completion, forged and replayed heartbeats while the orchestrator is frozen, a replayed
//! and an untagged resume), and the deployment's token looked for in every file of a record and
//! in every process's output. Each test counts what got through; the README's security table
//! has the figures. (Injected markup in a real browser is in `browser.rs`; an operator's resume
//! through the router's access control is in `secure.rs`.)

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use protocol::{self, Activity, AgentEvent, Event, RunAction, RunControl, RunStatus};
use system_tests::net::{token_file, Logged};
use system_tests::watch::{latest, rest, run_id, states, until};
use system_tests::{bin, free_port, repo, session, temp_path, the_run, two_agents};

/// One cell at a time: each test runs a whole cell, and two at once on a 2-core machine would
/// measure the machine's load, not the cell.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn exclusive() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// A deployment on loopback for two agents listening on `ports`, at `scale`, with a token file
/// (0600) holding `token`; agents and the orchestrator all read this one file.
fn deployment_with_token(tag: &str, ports: [u16; 2], scale: f64, token: &str) -> PathBuf {
    let dir = temp_path(tag);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    token_file(&dir.join("cell.token"), token);
    let dep = dir.join("cell.toml");
    let [pl, pr] = ports;
    std::fs::write(
        &dep,
        format!(
            "name = \"attacks\"\ntime_scale = {scale}\ntoken_file = \"cell.token\"\n\
             [zenoh]\nconnect = [\"tcp/127.0.0.1:{pl}\", \"tcp/127.0.0.1:{pr}\"]\n\
             [[agents]]\nhand = \"left\"\nconfig = \"hands/left.toml\"\nlisten = [\"tcp/127.0.0.1:{pl}\"]\n\
             [[agents]]\nhand = \"right\"\nconfig = \"hands/right.toml\"\nlisten = [\"tcp/127.0.0.1:{pr}\"]\n"
        ),
    )
    .unwrap();
    dep
}

/// `hand-agent run --hand H --deployment D`, once ready (stderr collected).
fn agent_on(dep: &Path, hand: &str) -> Logged {
    system_tests::net::agent(&system_tests::net::Host(None), dep, hand)
}

/// `orchestrator run` of the bimanual transfer on `dep` (stdout lines, stderr collected).
fn run_on(dep: &Path, runs: &Path) -> Logged {
    system_tests::net::run(&system_tests::net::Host(None), dep, runs)
}

/// The latest status of `run`, as its orchestrator publishes it.
struct StatusWatch {
    _sub: zenoh::pubsub::Subscriber<()>,
    latest: std::sync::Arc<std::sync::Mutex<Option<RunStatus>>>,
}

fn watch_status(rt: &tokio::runtime::Runtime, s: &zenoh::Session) -> StatusWatch {
    let latest = std::sync::Arc::new(std::sync::Mutex::new(None::<RunStatus>));
    let l = latest.clone();
    let sub = rt
        .block_on(async {
            s.declare_subscriber(protocol::ALL_RUN_STATUS)
                .callback(move |smp| {
                    if let Ok(st) = protocol::decode::<RunStatus>(&smp.payload().to_bytes()) {
                        *l.lock().unwrap() = Some(st);
                    }
                })
                .await
        })
        .unwrap();
    StatusWatch { _sub: sub, latest }
}

impl StatusWatch {
    /// Waits until the run's status satisfies `pred`.
    fn until(&self, within: Duration, pred: impl Fn(&RunStatus) -> bool) -> Option<RunStatus> {
        let t0 = Instant::now();
        while t0.elapsed() < within {
            if let Some(s) = self.latest.lock().unwrap().clone() {
                if pred(&s) {
                    return Some(s);
                }
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
    fn now(&self) -> Option<RunStatus> {
        self.latest.lock().unwrap().clone()
    }
}

fn record_lines(run_dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run_dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// Real HTTP requests to a real `orchestrator view --control`: a cross-site POST (what a hostile
/// page's `fetch(…, {mode: "no-cors"})` sends), with and without the token, and a DNS-rebinding
/// page's foreign Host on every route. None changes anything; the view's own page, with the
/// token from its URL, is obeyed.
#[test]
fn the_live_view_obeys_only_its_own_page() {
    let _one = exclusive();
    let cell = two_agents();
    let [p1, p2] = cell.ports;
    let mut view = Command::new(bin("orchestrator"))
        .current_dir(repo())
        .args(["view", "--control", "--listen", "127.0.0.1:0"])
        .args(["--connect", &format!("tcp/127.0.0.1:{p1}")])
        .args(["--connect", &format!("tcp/127.0.0.1:{p2}")])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufRead::lines(std::io::BufReader::new(view.stdout.take().unwrap()));
    let url = loop {
        let l = lines.next().expect("a `live view:` line").unwrap();
        if let Some(u) = l.strip_prefix("live view: ") {
            break u.split_whitespace().next().unwrap().to_string();
        }
    };
    std::thread::spawn(move || for _ in lines {});
    // http://127.0.0.1:PORT/#token=…
    let (base, token) = url
        .split_once("/#token=")
        .expect("the token in the fragment");
    let host = base.trim_start_matches("http://").to_string();
    let http: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into();
    let (rt, sess) = session(p1);
    let (sl, sr) = (states(&rt, &sess, "left"), states(&rt, &sess, "right"));
    let post = |headers: &[(&str, &str)], body: &str| -> u16 {
        let mut r = http.post(format!("{base}/api/control/estop"));
        for (k, v) in headers {
            r = r.header(*k, *v);
        }
        r.send(body.to_string()).unwrap().status().as_u16()
    };
    let bearer = format!("Bearer {token}");
    let evil = [
        // A hostile page's no-cors fetch: no token (it cannot read the fragment).
        (
            "cross-site POST",
            vec![
                ("Origin", "http://evil.example"),
                ("Sec-Fetch-Site", "cross-site"),
                ("Content-Type", "text/plain"),
            ],
        ),
        // Even with the token (leaked): another origin is refused.
        (
            "cross-site POST with the token",
            vec![
                ("Origin", "http://evil.example"),
                ("Sec-Fetch-Site", "cross-site"),
                ("Content-Type", "application/json"),
                ("Authorization", bearer.as_str()),
            ],
        ),
        // From this computer, as before the fix: no token.
        (
            "loopback POST without the token",
            vec![("Content-Type", "application/json")],
        ),
    ];
    let mut got_through = 0;
    for (what, headers) in &evil {
        let code = post(headers, "{\"run\":null}");
        eprintln!("{what}: HTTP {code}");
        if code == 200 {
            got_through += 1;
        }
    }
    // DNS rebinding: a page whose name now points here asks with its own Host.
    for path in ["/", "/api/config", "/events", "/page.js"] {
        let r = http
            .get(format!("{base}{path}"))
            .header("Host", "evil.example")
            .call()
            .unwrap();
        eprintln!("GET {path} with Host evil.example: HTTP {}", r.status());
        if r.status().as_u16() != 403 {
            got_through += 1;
        }
    }
    std::thread::sleep(Duration::from_millis(500));
    for (h, s) in [("left", &sl), ("right", &sr)] {
        assert_eq!(
            latest(s).activity,
            Activity::Idle,
            "{h} was stopped by an attack"
        );
    }
    assert_eq!(got_through, 0, "requests that got through");
    // The view's own page (same origin, the token, JSON): obeyed.
    let origin = format!("http://{host}");
    let code = post(
        &[
            ("Origin", &origin),
            ("Sec-Fetch-Site", "same-origin"),
            ("Content-Type", "application/json"),
            ("Authorization", &bearer),
        ],
        "{\"run\":null}",
    );
    assert_eq!(code, 200);
    for (h, s) in [("left", &sl), ("right", &sr)] {
        assert!(
            until(s, Duration::from_secs(3), |st| st.activity
                == Activity::Estop)
            .is_some(),
            "{h} latched"
        );
    }
    let _ = view.kill();
    let _ = view.wait();
}

/// A second zenoh session forges the right hand's `grasp_pipette` completion while it runs:
/// once on the left hand's key (the body says right, the id is the real one, copied from the
/// right hand's own event), once on the right hand's key with an id guessed from the run's
/// status (no nonce). The node stays running until the right hand really finishes, and the
/// record names both forgeries.
#[test]
fn a_forged_completion_is_refused_and_named_in_the_record() {
    let _one = exclusive();
    let cell = two_agents();
    let [pl, pr] = cell.ports;
    let dep = system_tests::deployment(&[pl, pr]);
    let runs = temp_path("runs-forged-completion");
    let (rt, sess) = session(pr);
    // The forger hears the right hand's events, and acts on the first of grasp_pipette.
    let (tx, rx) = std::sync::mpsc::channel::<AgentEvent>();
    let _sub = rt
        .block_on(async {
            sess.declare_subscriber(protocol::hand_event("right"))
                .callback(move |s| {
                    if let Ok(e) = protocol::decode::<AgentEvent>(&s.payload().to_bytes()) {
                        let _ = tx.send(e);
                    }
                })
                .await
        })
        .unwrap();
    let mut orch = run_on(&dep, &runs);
    let mut lines = orch.lines.take().unwrap();
    let run = run_id(&mut lines);
    let real = loop {
        let e = rx
            .recv_timeout(Duration::from_secs(60))
            .expect("a right-hand event");
        if e.id
            .as_deref()
            .is_some_and(|i| i.contains("/grasp_pipette/"))
        {
            break e;
        }
    };
    let finished = Event::Finished {
        success: Some(true),
        reasons: vec![],
        hand_s: 1.0,
        readings: vec![],
    };
    let forged = [
        (
            protocol::hand_event("left"),
            AgentEvent {
                seq: real.seq + 1000,
                event: finished.clone(),
                ..real.clone()
            },
        ),
        (
            protocol::hand_event("right"),
            AgentEvent {
                seq: real.seq + 2000,
                id: Some(format!("{run}/grasp_pipette/1")),
                event: finished,
                ..real.clone()
            },
        ),
    ];
    for _ in 0..3 {
        for (key, ev) in &forged {
            rt.block_on(async { sess.put(key, protocol::encode(ev)).await.unwrap() });
        }
    }
    let out = rest(lines);
    assert!(orch.proc.0.wait().unwrap().success(), "{out}");
    let lines = record_lines(&the_run(&runs));
    let refused: Vec<&serde_json::Value> = lines
        .iter()
        .filter(|l| l["what"] == "refused_event")
        .collect();
    let why = |needle: &str| {
        refused.iter().any(|l| {
            l["data"]["why"]
                .as_str()
                .is_some_and(|w| w.contains(needle))
        })
    };
    assert!(why("published on hand `left`'s key"), "{refused:?}");
    assert!(why("forged or guessed"), "{refused:?}");
    // The forgeries arrived while the node ran (before the right hand's own `finished`), and
    // the node succeeded, and the next arm motion started, only after that.
    let pos = |pred: &dyn Fn(&serde_json::Value) -> bool| lines.iter().position(pred).unwrap();
    let forged_at = pos(&|l| l["what"] == "refused_event");
    let real_end = pos(&|l| {
        l["what"] == "event"
            && l["data"]["hand"] == "right"
            && l["data"]["event"]["kind"] == "finished"
            && l["data"]["id"].as_str() == real.id.as_deref()
    });
    let done = pos(&|l| l["what"] == "node_succeeded" && l["data"]["node"] == "grasp_pipette");
    let lift = pos(&|l| l["what"] == "node_started" && l["data"]["node"] == "lift_pipette");
    assert!(
        forged_at < real_end && real_end < done && done < lift,
        "forged at line {forged_at}, the hand finished at {real_end}, the node succeeded at \
         {done}, lift_pipette started at {lift}"
    );
    let summary = system_tests::summary_of(&the_run(&runs));
    assert!(
        summary["refused_events"].as_u64().unwrap() >= 6,
        "{summary}"
    );
    eprintln!(
        "forged completions believed: 0 of {} refused",
        refused.len()
    );
}

/// The orchestrator is frozen (SIGSTOP) mid-run while a second session publishes the run's
/// heartbeat at 20 Hz: replays of the last real one, and copies with a higher `seq` or the
/// `ended` phase (tags it cannot make). The moving hand still stops by its deadman, not by
/// zenoh's 1 s lease.
#[test]
fn forged_heartbeats_do_not_keep_a_frozen_runs_hand_moving() {
    let _one = exclusive();
    let (pl, pr) = (free_port(), free_port());
    let a = system_tests::agent("left", pl, 1.0);
    let b = system_tests::agent("right", pr, 1.0);
    let dep = system_tests::deployment(&[pl, pr]);
    let text = std::fs::read_to_string(&dep).unwrap();
    std::fs::write(&dep, text.replace("time_scale = 10.0", "time_scale = 1.0")).unwrap();
    let runs = temp_path("runs-forged-heartbeat");
    let (rt, sess) = session(pl);
    let sl = states(&rt, &sess, "left");
    let last_hb = std::sync::Arc::new(std::sync::Mutex::new(None::<protocol::Heartbeat>));
    let l = last_hb.clone();
    let _hb_sub = rt
        .block_on(async {
            sess.declare_subscriber(protocol::ALL_HEARTBEATS)
                .callback(move |s| {
                    if let Ok(h) = protocol::decode::<protocol::Heartbeat>(&s.payload().to_bytes())
                    {
                        *l.lock().unwrap() = Some(h);
                    }
                })
                .await
        })
        .unwrap();
    let mut orch = run_on(&dep, &runs);
    let mut lines = orch.lines.take().unwrap();
    let _run = run_id(&mut lines);
    // The left hand is moving (opening the tube's cap).
    until(&sl, Duration::from_secs(60), |s| {
        s.activity == Activity::Running && s.speed_mm_s.iter().any(|v| v.abs() > 1.0)
    })
    .expect("the left hand moving");
    let real = last_hb.lock().unwrap().clone().expect("a heartbeat");
    let pid = Pid::from_raw(orch.proc.0.id() as i32);
    kill(pid, Signal::SIGSTOP).unwrap();
    let frozen = Instant::now();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let forger = {
        let (sess, stop, real) = (sess.clone(), stop.clone(), real.clone());
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            let key = protocol::orchestrator_heartbeat(&real.run);
            let mut k = 1;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let hb = match k % 3 {
                    0 => real.clone(),
                    1 => protocol::Heartbeat {
                        seq: real.seq + k,
                        ..real.clone()
                    },
                    _ => protocol::Heartbeat {
                        seq: real.seq + k,
                        phase: protocol::RunPhase::Ended,
                        ..real.clone()
                    },
                };
                rt.block_on(async { sess.put(&key, protocol::encode(&hb)).await.unwrap() });
                k += 1;
                std::thread::sleep(Duration::from_millis(50));
            }
        })
    };
    let st = until(&sl, Duration::from_secs(5), |s| {
        s.activity == Activity::Stopped
    })
    .expect("the left hand stopped");
    let took = frozen.elapsed();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    forger.join().unwrap();
    let why = st.reason.clone().unwrap_or_default();
    eprintln!(
        "with forged heartbeats at 20 Hz, the moving hand stopped {took:?} after SIGSTOP: {why}"
    );
    assert!(why.contains("deadman"), "{st:?}");
    // Deadman 300 ms + one 20 ms tick, and the state's way here (the lease is 1 000 ms).
    assert!(took < Duration::from_millis(700), "{took:?}");
    kill(pid, Signal::SIGCONT).unwrap();
    let _ = rest(lines);
    let _ = orch.proc.0.wait();
    drop((a, b));
}

/// Run control that is not fresh or not the deployment's: a recorded `resume` put again (a
/// replay), a `resume` untagged (no token), and one put on the pause key. The run stays paused;
/// the record names each refusal. The deployment's token is then looked for in every file of
/// the record and in the output of every process: it is in none.
#[test]
fn replayed_or_untagged_run_control_is_refused_and_no_record_holds_the_token() {
    let _one = exclusive();
    let ports = [free_port(), free_port()];
    let token = format!("cell-token-{}-{}", std::process::id(), ports[0]);
    let dep = deployment_with_token("attacks-control", ports, 2.0, &token);
    let agents = [agent_on(&dep, "left"), agent_on(&dep, "right")];
    let runs = temp_path("runs-replay");
    let (rt, sess) = session(ports[0]);
    let status = watch_status(&rt, &sess);
    let captured = std::sync::Arc::new(std::sync::Mutex::new(vec![]));
    let c = captured.clone();
    let _ctl = rt
        .block_on(async {
            sess.declare_subscriber("cartesian/v1/orchestrator/*/control/*")
                .callback(move |s| {
                    c.lock()
                        .unwrap()
                        .push((s.key_expr().to_string(), s.payload().to_bytes().to_vec()))
                })
                .await
        })
        .unwrap();
    let mut orch = run_on(&dep, &runs);
    let mut lines = orch.lines.take().unwrap();
    let run = run_id(&mut lines);
    status
        .until(Duration::from_secs(30), |s| {
            s.run == run && s.stage == protocol::RunStage::Running
        })
        .expect("running");
    let ctl = |action: &str| {
        let o = Command::new(bin("orchestrator"))
            .args([action, &run, "--deployment"])
            .arg(&dep)
            .arg("--config-dir")
            .arg(repo().join("config"))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr)
    };
    let stage = |want: protocol::RunStage| {
        status
            .until(Duration::from_secs(10), |s| s.stage == want)
            .unwrap_or_else(|| panic!("never {want:?}: {:?}", status.now()))
    };
    let mut outputs = String::new();
    outputs += &ctl("pause");
    stage(protocol::RunStage::Paused);
    outputs += &ctl("resume");
    stage(protocol::RunStage::Running);
    outputs += &ctl("pause");
    stage(protocol::RunStage::Paused);
    let resume_key = protocol::run_control(&run, RunAction::Resume);
    let recorded = captured
        .lock()
        .unwrap()
        .iter()
        .find(|(k, _)| *k == resume_key)
        .cloned()
        .expect("the CLI's resume, captured");
    // The attacks: each put a few times, then the run must still be paused.
    let untagged = RunControl::new(
        &run,
        RunAction::Resume,
        None,
        Some("intruder".into()),
        hand_agent::agent::clock_s(),
        None,
    );
    let mut on_pause_key = RunControl::new(
        &run,
        RunAction::Resume,
        None,
        Some("intruder".into()),
        hand_agent::agent::clock_s(),
        Some("a guessed token"),
    );
    on_pause_key.seq += 1;
    let attacks = [
        ("replayed resume", resume_key.clone(), recorded.1.clone()),
        (
            "untagged resume",
            resume_key.clone(),
            protocol::encode(&untagged),
        ),
        (
            "resume on the pause key",
            protocol::run_control(&run, RunAction::Pause),
            protocol::encode(&on_pause_key),
        ),
    ];
    let mut resumed = 0;
    for (what, key, payload) in &attacks {
        for _ in 0..3 {
            rt.block_on(async { sess.put(key, payload.clone()).await.unwrap() });
        }
        std::thread::sleep(Duration::from_millis(1500));
        let s = status.now().unwrap();
        eprintln!("{what}: the run is {:?}", s.stage);
        if s.stage != protocol::RunStage::Paused {
            resumed += 1;
        }
    }
    assert_eq!(resumed, 0, "attacks that resumed the run");
    outputs += &ctl("resume");
    let out = rest(lines);
    assert!(orch.proc.0.wait().unwrap().success(), "{out}");
    outputs += &out;
    outputs += &orch.stderr();
    let dir = the_run(&runs);
    let refusals: Vec<String> = record_lines(&dir)
        .iter()
        .filter(|l| l["what"] == "refused_run_control")
        .map(|l| l["data"]["why"].as_str().unwrap_or("").to_string())
        .collect();
    for needle in ["a replay", "tag does not verify", "key for Pause"] {
        assert!(
            refusals.iter().any(|w| w.contains(needle)),
            "no refusal says {needle:?}: {refusals:?}"
        );
    }
    // The token: in no file of the record, in no process's output.
    let mut files = vec![];
    let mut todo = vec![dir.clone()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                todo.push(p);
            } else {
                files.push(p);
            }
        }
    }
    let mut found = vec![];
    for f in &files {
        let bytes = std::fs::read(f).unwrap();
        if bytes.windows(token.len()).any(|w| w == token.as_bytes()) {
            found.push(f.display().to_string());
        }
    }
    for (i, a) in agents.iter().enumerate() {
        if a.stderr().contains(&token) {
            found.push(format!("agent {i}'s log"));
        }
    }
    if outputs.contains(&token) {
        found.push("the orchestrator's or the CLI's output".into());
    }
    eprintln!(
        "the token looked for in {} files of the record and 5 outputs: found in {found:?}",
        files.len()
    );
    assert!(found.is_empty(), "the token is in {found:?}");
    assert!(
        files.iter().any(|f| f.ends_with("run.mcap"))
            && files.iter().any(|f| f.ends_with("report.html"))
    );
    // The commands in the record carry `<redacted>` where the token and the run's secret were.
    let cmds: Vec<serde_json::Value> = record_lines(&dir)
        .into_iter()
        .filter(|l| l["what"] == "command")
        .collect();
    assert!(!cmds.is_empty());
    for c in &cmds {
        assert_eq!(c["data"]["message"]["token"], protocol::REDACTED, "{c}");
        assert_eq!(
            c["data"]["message"]["run_secret"],
            protocol::REDACTED,
            "{c}"
        );
    }
}

/// Found by the cell simulator (seed 5071): a command of a run that has ended, captured and
/// replayed to an agent restarted since (which remembers no run), moved the robot. Now a run's
/// command is obeyed only while the run's orchestrator liveliness is there; a run's command is
/// obeyed once; and a stop is never held up.
#[test]
fn a_command_of_a_run_that_is_not_live_is_refused_and_a_replay_runs_nothing() {
    let _one = exclusive();
    let p = free_port();
    let _agent = system_tests::agent("left", p, 10.0);
    let (rt, sess) = session(p);
    let home = |run: &str, id: &str| {
        protocol::encode(&protocol::ToAgent {
            run: Some(run.into()),
            run_secret: Some("0123456789abcdef0123456789abcdef-secret".into()),
            ..protocol::ToAgent::new(id, protocol::Command::Home)
        })
    };
    let ask =
        |bytes: Vec<u8>| system_tests::ask(&rt, &sess, "left", String::from_utf8(bytes).unwrap());
    // No orchestrator holds run `gone`: its command is refused, and nothing moves.
    let r = ask(home("gone", "gone/home/1"));
    assert!(!r.ok, "{r:?}");
    assert!(
        r.error.as_deref().unwrap_or("").contains("not live"),
        "{r:?}"
    );
    // A stop of that run is not held up.
    let stop = protocol::encode(&protocol::ToAgent {
        run: Some("gone".into()),
        ..protocol::ToAgent::new("gone/stop/1", protocol::Command::Stop)
    });
    assert!(ask(stop).ok);
    // A live run (its token declared, as an orchestrator does first) is obeyed, once.
    let token = rt
        .block_on(async {
            sess.liveliness()
                .declare_token(protocol::orchestrator_alive("live"))
                .await
        })
        .unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let first = ask(home("live", "live/home/1"));
    assert!(first.ok, "{first:?}");
    let again = ask(home("live", "live/home/1"));
    assert!(!again.ok, "a replay was obeyed: {again:?}");
    assert!(
        again.error.as_deref().unwrap_or("").contains("replay"),
        "{again:?}"
    );
    drop(token);
}
