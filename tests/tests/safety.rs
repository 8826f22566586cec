//! Safety under faults, end to end with the real binaries: a frozen orchestrator (SIGSTOP) is
//! caught by the agents' deadman and nothing resumes after SIGCONT; an e-stop latches every
//! agent until a reset, which is refused while the e-stop is fresh; pause and resume from the
//! CLI; a control thread that panics holds and reports `fault` with a live clock; one that hangs
//! withdraws the agent's token and exits non-zero; an agent restarted while its jaw squeezes an
//! object does not home and keeps the grasp; an agent still homing answers `busy: homing`.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use protocol::{self, Activity};
use system_tests::watch::{latest, rest, run_id, states, until};
use system_tests::{
    agent, agent_with, ask, bin, deployment, emulator, free_port, orchestrator_on, repo, session,
    start_protocol, start_run, summary_of, temp_path, the_run, two_agents, wait_for, Proc,
};

fn cmd(id: &str, command: &str) -> String {
    format!(r#"{{"version":1,"id":"{id}","command":{command}}}"#)
}

const TUBE: &str = r#"{"kind":"run_procedure","object":"centrifuge_tube_50ml"}"#;

#[test]
fn a_frozen_orchestrator_is_caught_by_the_deadman_and_nothing_resumes() {
    let cell = two_agents();
    let [pl, pr] = cell.ports;
    let (rt, sess) = session(pr);
    let (sl, sr) = (states(&rt, &sess, "left"), states(&rt, &sess, "right"));
    let dep = deployment(&[pl, pr]);
    let runs = temp_path("runs-freeze");
    let (mut orch, mut lines) = start_run(&dep, &runs);
    // The right hand turns the pipette's knob while the left opens the tube: freeze now.
    wait_for(&mut lines, "knob_radius");
    kill(Pid::from_raw(orch.id() as i32), Signal::SIGSTOP).unwrap();
    let frozen = Instant::now();
    for (hand, sub) in [("left", &sl), ("right", &sr)] {
        let st = until(sub, Duration::from_secs(5), |s| {
            s.activity == Activity::Stopped
        })
        .unwrap_or_else(|| panic!("{hand} never stopped"));
        let why = st.reason.clone().unwrap_or_default();
        assert!(why.contains("deadman"), "{hand}: {st:?}");
        eprintln!(
            "{hand} stopped {:?} after the freeze: {why}",
            frozen.elapsed()
        );
    }
    // Heartbeats come back: nothing resumes, not even for a moment.
    while sl.rx.try_recv().is_ok() {}
    while sr.rx.try_recv().is_ok() {}
    kill(Pid::from_raw(orch.id() as i32), Signal::SIGCONT).unwrap();
    for (hand, sub) in [("left", &sl), ("right", &sr)] {
        let ran = until(sub, Duration::from_millis(1500), |s| {
            s.activity == Activity::Running
        });
        assert!(ran.is_none(), "{hand} ran again after SIGCONT: {ran:?}");
    }
    let out = rest(lines);
    let status = orch.wait().unwrap();
    assert!(!status.success(), "{out}");
    assert!(out.contains("ABORTED") || out.contains("FAILED"), "{out}");
    std::thread::sleep(Duration::from_millis(500));
    for (hand, sub) in [("left", &sl), ("right", &sr)] {
        let st = latest(sub);
        assert_eq!(st.activity, Activity::Stopped, "{hand}: {st:?}");
        let q0 = st.q_mm;
        std::thread::sleep(Duration::from_millis(500));
        let st = latest(sub);
        assert_eq!(st.activity, Activity::Stopped, "{hand}: {st:?}");
        for (j, (a, b)) in st.q_mm.iter().zip(q0).enumerate() {
            assert!((a - b).abs() < 0.2, "{hand} joint {j} moved: {st:?}");
        }
    }
    let _ = std::fs::remove_dir_all(&runs);
}

#[test]
fn an_estop_latches_every_agent_until_a_reset_after_it_went_quiet() {
    let cell = two_agents();
    let [pl, pr] = cell.ports;
    let (rt, sess) = session(pl);
    let (sl, sr) = (states(&rt, &sess, "left"), states(&rt, &sess, "right"));
    let dep = deployment(&[pl, pr]);
    let runs = temp_path("runs-estop");
    let (mut orch, mut lines) = start_run(&dep, &runs);
    wait_for(&mut lines, "start  prepare_pipette");
    let estop = orchestrator_on(&dep, &["estop", "--reason", "test button"]);
    assert!(estop.status.success(), "{estop:?}");
    for (hand, sub) in [("left", &sl), ("right", &sr)] {
        let st = until(sub, Duration::from_secs(3), |s| {
            s.activity == Activity::Estop
        })
        .unwrap_or_else(|| panic!("{hand} did not latch"));
        assert!(st.reason.unwrap().contains("test button"));
    }
    let out = rest(lines);
    assert!(!orch.wait().unwrap().success());
    assert!(out.contains("ABORTED: e-stop: test button"), "{out}");
    // Motion is refused while latched.
    let r = ask(&rt, &sess, "left", cmd("m", TUBE));
    assert!(
        !r.ok && r.error.as_deref().unwrap().contains("latched"),
        "{r:?}"
    );
    let reset = |hand: &str| orchestrator_on(&dep, &["reset", "--hand", hand]);
    // Right after the e-stop: still being published, refused.
    let o = reset("left");
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("still being published"),
        "{o:?}"
    );
    std::thread::sleep(Duration::from_millis(1200));
    let o = reset("left");
    assert!(o.status.success(), "{o:?}");
    let st = until(&sl, Duration::from_secs(2), |s| {
        s.activity == Activity::Idle
    });
    assert!(st.is_some(), "left is idle after the reset");
    // The right hand is still latched.
    assert_eq!(latest(&sr).activity, Activity::Estop);
    let _ = std::fs::remove_dir_all(&runs);
}

/// Found by the cell simulator (seed 949): an e-stop reached an agent that was then killed and
/// restarted, and the new process obeyed the next command. With `--state-dir` the latch is kept
/// in a file: the restarted agent starts latched, does not home, refuses motion, and only a reset
/// (once the e-stop went quiet) clears it and its file.
#[test]
fn an_agent_restarted_after_an_estop_starts_latched_until_a_reset() {
    let state = temp_path("state-latch");
    let dir = state.to_str().unwrap();
    let p = free_port();
    let first = agent_with("left", p, 10.0, &["--state-dir", dir]);
    let (rt, sess) = session(p);
    let sl = states(&rt, &sess, "left");
    let dep = deployment(&[p]);
    let estop = orchestrator_on(&dep, &["estop", "--reason", "kept button"]);
    assert!(estop.status.success(), "{estop:?}");
    until(&sl, Duration::from_secs(3), |s| {
        s.activity == Activity::Estop
    })
    .expect("the agent latched");
    let file = state.join("hand-left.estop");
    let deadline = Instant::now() + Duration::from_secs(3);
    while !file.exists() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(file.exists(), "the latch is kept in {}", file.display());
    // SIGKILL, and a new process on a new port with the same state folder.
    drop(first);
    drop(sl);
    drop(sess);
    drop(rt);
    let p2 = free_port();
    let _second = agent_with("left", p2, 10.0, &["--state-dir", dir]);
    let (rt, sess) = session(p2);
    let sl = states(&rt, &sess, "left");
    let st = until(&sl, Duration::from_secs(5), |s| {
        s.activity == Activity::Estop
    })
    .expect("the restarted agent is e-stopped");
    let why = st.reason.clone().unwrap_or_default();
    assert!(
        why.contains("kept button") && why.contains("before this process"),
        "{st:?}"
    );
    let r = ask(&rt, &sess, "left", cmd("m", r#"{"kind":"home"}"#));
    assert!(
        !r.ok && r.error.as_deref().unwrap_or("").contains("latched"),
        "{r:?}"
    );
    // Once the e-stop has been quiet for a second of this process: a reset is accepted, and the
    // kept latch is gone.
    std::thread::sleep(Duration::from_millis(1200));
    let dep = deployment(&[p2]);
    let o = orchestrator_on(&dep, &["reset", "--hand", "left"]);
    assert!(o.status.success(), "{o:?}");
    until(&sl, Duration::from_secs(3), |s| {
        s.activity == Activity::Idle
    })
    .expect("idle after reset");
    let deadline = Instant::now() + Duration::from_secs(3);
    while file.exists() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(!file.exists(), "the reset cleared {}", file.display());
    let _ = std::fs::remove_dir_all(&state);
}

#[test]
fn pause_holds_the_hands_and_resume_finishes_the_run() {
    let cell = two_agents();
    let [pl, pr] = cell.ports;
    let (rt, sess) = session(pr);
    let sr = states(&rt, &sess, "right");
    let dep = deployment(&[pl, pr]);
    let runs = temp_path("runs-pause");
    let (mut orch, mut lines) = start_run(&dep, &runs);
    let run = run_id(&mut lines);
    wait_for(&mut lines, "start  prepare_pipette");
    let ctl = |what: &str| {
        let o = orchestrator_on(&dep, &[what, &run]);
        assert!(o.status.success(), "{o:?}");
    };
    ctl("pause");
    let st = until(&sr, Duration::from_secs(5), |s| {
        s.activity == Activity::Paused
    })
    .expect("right hand paused at a step boundary");
    assert_eq!(st.activity, Activity::Paused);
    // The last step's standing orders finish settling (the servos converge on their goals;
    // a pause writes no new ones); from then on nothing moves.
    std::thread::sleep(Duration::from_millis(500));
    let q = latest(&sr).q_mm;
    std::thread::sleep(Duration::from_millis(800));
    let st = latest(&sr);
    assert_eq!(st.activity, Activity::Paused, "{st:?}");
    for (j, (a, b)) in st.q_mm.iter().zip(q).enumerate() {
        assert!(
            (a - b).abs() < 0.2,
            "joint {j} moved while paused: {b:.3} -> {a:.3} mm"
        );
    }
    ctl("resume");
    let out = rest(lines);
    assert!(orch.wait().unwrap().success(), "{out}");
    assert!(out.contains("PAUSED") && out.contains("resumed"), "{out}");
    let _ = std::fs::remove_dir_all(&runs);
}

#[test]
fn a_panicking_control_thread_holds_and_reports_a_fault_with_a_live_clock() {
    let p = free_port();
    let _a = agent_with("left", p, 10.0, &["--inject-fault", "panic-in-job"]);
    let (rt, sess) = session(p);
    let s = states(&rt, &sess, "left");
    let r = ask(&rt, &sess, "left", cmd("a", TUBE));
    assert!(r.ok, "{r:?}");
    let st = until(&s, Duration::from_secs(5), |s| {
        s.activity == Activity::Fault
    })
    .expect("fault state");
    assert!(st.fault.as_deref().unwrap().contains("panicked"), "{st:?}");
    let t0 = st.t_s;
    std::thread::sleep(Duration::from_millis(500));
    let st = latest(&s);
    assert!(st.t_s > t0 + 1.0, "t_s still advances: {t0} -> {}", st.t_s);
    assert_eq!(st.activity, Activity::Fault);
    let r = ask(&rt, &sess, "left", cmd("b", TUBE));
    assert!(
        !r.ok && r.error.as_deref().unwrap().contains("reset first"),
        "{r:?}"
    );
    let r = ask(&rt, &sess, "left", cmd("c", r#"{"kind":"reset"}"#));
    assert!(r.ok, "{r:?}");
    assert!(until(&s, Duration::from_secs(2), |s| s.activity == Activity::Idle).is_some());
}

#[test]
fn a_control_thread_that_cannot_go_on_withdraws_the_token_and_exits_non_zero() {
    for fault in ["hang-in-job", "panic-always"] {
        let p = free_port();
        let mut a = agent_with("left", p, 10.0, &["--inject-fault", fault]);
        let (rt, sess) = session(p);
        let watcher = rt
            .block_on(async {
                sess.liveliness()
                    .declare_subscriber(protocol::hand_alive("left"))
                    .history(true)
                    .await
            })
            .unwrap();
        let r = ask(&rt, &sess, "left", cmd("a", TUBE));
        assert!(r.ok, "{r:?}");
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = a.0.try_wait().unwrap() {
                break s;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "{fault}: still alive"
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        assert!(!status.success(), "{fault}: {status:?}");
        // The token went away with it.
        let mut gone = false;
        while let Ok(Some(s)) = watcher.recv_timeout(Duration::from_secs(2)) {
            if s.kind() == zenoh::sample::SampleKind::Delete {
                gone = true;
                break;
            }
        }
        assert!(gone, "{fault}: liveliness token withdrawn");
    }
}

#[test]
fn an_agent_still_homing_answers_busy_at_once() {
    let p = free_port();
    // Time scale 1: homing takes seconds of wall time.
    let child = Command::new(bin("hand-agent"))
        .current_dir(repo())
        .args([
            "run",
            "--hand",
            "left",
            "--config",
            "config/hands/left.toml",
        ])
        .args([
            "--listen",
            &format!("tcp/127.0.0.1:{p}"),
            "--time-scale",
            "1",
        ])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let _a = Proc(child);
    let (rt, sess) = session(p);
    let t0 = Instant::now();
    loop {
        let r = rt.block_on(async {
            let r = sess
                .get(protocol::hand_cmd("left"))
                .payload(cmd("a", TUBE))
                .timeout(Duration::from_millis(500))
                .await
                .unwrap();
            r.recv_async().await.ok()
        });
        if let Some(r) = r {
            let r: protocol::FromAgent =
                protocol::decode(&r.result().unwrap().payload().to_bytes()).unwrap();
            let e = r.error.unwrap_or_default();
            assert!(e.starts_with("busy: "), "{e}");
            if e == "busy: homing" {
                break;
            }
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "no reply while homing"
        );
    }
}

#[test]
fn an_agent_restarted_while_squeezing_does_not_home_and_keeps_the_grasp() {
    let link = temp_path("restart.pty");
    let _emu = emulator(&link, &["--object", "0=29"]);
    let start = |port: u16| {
        agent_with(
            "left",
            port,
            1.0,
            &["--backend", "serial", "--port", link.to_str().unwrap()],
        )
    };
    let p = free_port();
    let mut first = start(p);
    let (rt, sess) = session(p);
    let s = states(&rt, &sess, "left");
    // Close the base jaw on the 29 mm object (a probe: it stops on contact and bites).
    let grasp =
        r#"{"kind":"move","joint":0,"target_mm":5.0,"speed_mm_s":20.0,"effort":400,"probe":true}"#;
    let r = ask(&rt, &sess, "left", cmd("g", grasp));
    assert!(r.ok, "{r:?}");
    let st = until(&s, Duration::from_secs(20), |s| {
        s.activity == Activity::Idle && s.contact[0]
    })
    .expect("grasped");
    let q_before = st.q_mm[0];
    assert!(
        (13.0..16.0).contains(&q_before),
        "jaw on the object: {st:?}"
    );
    first.0.kill().unwrap();
    let _ = first.0.wait();
    drop(s);
    rt.block_on(async { sess.close().await }).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    // Calibrating now would home, and homing opens the jaws: refused, nothing moves.
    let cal = Command::new(bin("hand-agent"))
        .args(["calibrate", "--port", link.to_str().unwrap(), "--hand"])
        .arg(repo().join("config/hands/left.toml"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&cal.stderr);
    assert_eq!(
        cal.status.code(),
        Some(3),
        "refused before anything moved: {err}"
    );
    assert!(
        err.contains("squeezing") && err.contains("--i-have-emptied-the-hand"),
        "{err}"
    );
    // Started again on the same servos: it finds the jaw squeezing and does not home.
    let p2 = free_port();
    let _second = start(p2);
    let (rt, sess) = session(p2);
    let s = states(&rt, &sess, "left");
    let st = latest(&s);
    assert_eq!(st.loaded_jaws, ["base"], "{st:?}");
    assert_eq!(st.holding.as_deref(), Some("unknown"), "{st:?}");
    assert!(st.ready, "{st:?}");
    std::thread::sleep(Duration::from_secs(1));
    let st = latest(&s);
    assert!(
        (st.q_mm[0] - q_before).abs() < 0.3,
        "jaw kept its grasp: {q_before} -> {}",
        st.q_mm[0]
    );
    // Homing, moving or releasing the held object needs "force": refused, saying what is held.
    for c in [
        r#"{"kind":"home"}"#,
        r#"{"kind":"release","gripper":"base"}"#,
        r#"{"kind":"move","joint":0,"target_mm":40.0,"speed_mm_s":10.0,"effort":300}"#,
    ] {
        let r = ask(&rt, &sess, "left", cmd("h", c));
        let e = r.error.clone().unwrap_or_default();
        assert!(
            !r.ok && e.contains("holds `unknown`") && e.contains("force"),
            "{c}: {r:?}"
        );
    }
    std::thread::sleep(Duration::from_millis(300));
    let st = latest(&s);
    assert!((st.q_mm[0] - q_before).abs() < 0.3, "nothing moved: {st:?}");
    let _ = std::fs::remove_file(&link);
}

#[test]
fn a_node_past_its_deadline_aborts_the_run_and_the_record_says_why() {
    let cell = two_agents();
    let [pl, pr] = cell.ports;
    let (rt, sess) = session(pl);
    let sl = states(&rt, &sess, "left");
    // open_tube takes 8.6 s of robot time and grasps the tube after about 2.6 s: give it 4.5 s.
    let text = std::fs::read_to_string(repo().join("config/protocols/bimanual-transfer.toml"))
        .unwrap()
        .replacen(
            "id = \"open_tube\"",
            "id = \"open_tube\"\ndeadline_s = 4.5",
            1,
        );
    let proto = temp_path("deadline.toml");
    std::fs::write(&proto, text).unwrap();
    let dep = deployment(&[pl, pr]);
    let runs = temp_path("runs-deadline");
    let (mut orch, lines) = start_protocol(&proto, &dep, &runs);
    let out = rest(lines);
    assert!(!orch.wait().unwrap().success(), "{out}");
    assert!(out.contains("ABORTED") && out.contains("deadline"), "{out}");
    let st = until(&sl, Duration::from_secs(3), |s| {
        s.activity == Activity::Stopped
    })
    .expect("left stopped");
    assert!(st.contact[0], "the base jaw keeps its grasp: {st:?}\n{out}");
    let dir = the_run(&runs);
    let summary = summary_of(&dir);
    assert_eq!(summary["outcome"], "aborted", "{summary}");
    let node = summary["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["id"] == "open_tube")
        .unwrap();
    assert_eq!(node["status"], "failed", "{summary}");
    assert!(
        node["reason"].as_str().unwrap().contains("deadline"),
        "{summary}"
    );
    let _ = std::fs::remove_dir_all(&runs);
    let _ = std::fs::remove_file(&proto);
}

#[test]
fn abort_from_the_cli_stops_everything_and_keeps_the_grasps() {
    let cell = two_agents();
    let [pl, pr] = cell.ports;
    let (rt, sess) = session(pr);
    let sr = states(&rt, &sess, "right");
    let dep = deployment(&[pl, pr]);
    let runs = temp_path("runs-abort");
    let (mut orch, mut lines) = start_run(&dep, &runs);
    let run = run_id(&mut lines);
    wait_for(&mut lines, "knob_radius");
    let o = orchestrator_on(&dep, &["abort", &run, "--reason", "test"]);
    assert!(o.status.success(), "{o:?}");
    let out = rest(lines);
    assert!(!orch.wait().unwrap().success());
    assert!(out.contains("ABORTED: aborted by"), "{out}");
    let st = until(&sr, Duration::from_secs(3), |s| {
        s.activity == Activity::Stopped
    })
    .expect("right stopped");
    assert_eq!(st.holding.as_deref(), Some("pipette_single"), "{st:?}");
    let _ = std::fs::remove_dir_all(&runs);
}

#[test]
fn bad_estops_and_heartbeats_are_refused_and_change_nothing() {
    let p = free_port();
    let _a = agent("left", p, 10.0);
    let (rt, sess) = session(p);
    let s = states(&rt, &sess, "left");
    rt.block_on(async {
        std::thread::sleep(Duration::from_millis(300));
        for bad in [
            r#"{"version":2,"reason":"other version"}"#,
            r#"{"reason":"no version"}"#,
            "not json",
            r#"{"version":1,"reason":"x","extra":1}"#,
        ] {
            sess.put(protocol::ESTOP, bad).await.unwrap();
        }
        // A heartbeat whose run does not match its key, and one that does not parse.
        sess.put(
            protocol::orchestrator_heartbeat("r1"),
            r#"{"version":1,"run":"r2","seq":0,"phase":"running"}"#,
        )
        .await
        .unwrap();
        sess.put(protocol::orchestrator_heartbeat("r1"), "{]")
            .await
            .unwrap();
    });
    std::thread::sleep(Duration::from_millis(500));
    let st = latest(&s);
    assert_eq!(st.activity, Activity::Idle, "{st:?}");
    assert!(st.reason.is_none(), "{st:?}");
    // A good e-stop does latch (the channel works).
    rt.block_on(async {
        sess.put(protocol::ESTOP, r#"{"version":1,"reason":"real"}"#)
            .await
            .unwrap()
    });
    assert!(until(&s, Duration::from_secs(2), |s| s.activity
        == Activity::Estop)
    .is_some());
}

#[test]
fn completions_on_hardware_are_unverified_never_succeeded() {
    // An agent on a serial device (here the emulator's pty) has no world to judge its work.
    let link = temp_path("unverified.pty");
    let _emu = emulator(&link, &[]);
    let (pl, pr) = (free_port(), free_port());
    let _left = agent_with(
        "left",
        pl,
        1.0,
        &["--backend", "serial", "--port", link.to_str().unwrap()],
    );
    // Hardware runs on the wall clock: time scale 1.
    let dep = deployment(&[pl, pr]);
    let text = std::fs::read_to_string(&dep).unwrap();
    std::fs::write(&dep, text.replace("time_scale = 10.0", "time_scale = 1.0")).unwrap();
    let body = "name = \"release-only\"\ndescription = \"t\"\n[[nodes]]\nid = \"let_go\"\nrelease = \"left\"\n";
    for (verify, outcome, status) in [
        (false, "unverified", "unverified"),
        (true, "failed", "failed"),
    ] {
        let proto = temp_path(&format!("unverified-{verify}.toml"));
        let text = if verify {
            body.replace("release = \"left\"", "release = \"left\"\nverify = true")
        } else {
            body.to_string()
        };
        std::fs::write(&proto, text).unwrap();
        let runs = temp_path(&format!("runs-unverified-{verify}"));
        let (mut orch, lines) = start_protocol(&proto, &dep, &runs);
        let out = rest(lines);
        assert!(!orch.wait().unwrap().success(), "{out}");
        let dir = the_run(&runs);
        let summary = summary_of(&dir);
        assert_eq!(summary["outcome"], outcome, "{summary}\n{out}");
        assert_eq!(summary["succeeded"], false);
        assert_eq!(summary["nodes"][0]["status"], status, "{summary}");
        if verify {
            assert!(out.contains("must be verified"), "{out}");
        } else {
            assert!(out.contains("UNVERIFIED"), "{out}");
        }
        let _ = std::fs::remove_dir_all(&runs);
        let _ = std::fs::remove_file(&proto);
    }
    let _ = std::fs::remove_file(&link);
}

#[test]
fn after_a_run_the_same_agent_judges_a_new_command_on_its_own_record() {
    let cell = two_agents();
    let [pl, pr] = cell.ports;
    let dep = deployment(&[pl, pr]);
    let runs = temp_path("runs-twice");
    let (mut orch, lines) = start_run(&dep, &runs);
    let out = rest(lines);
    assert!(orch.wait().unwrap().success(), "the run: {out}");
    // The run pressed the plunger. Now a dispense that never presses it, on the same agent and
    // the same world (a validation-time simulation cannot see this hand's world).
    let (rt, sess) = session(pr);
    let (tx, rx) = std::sync::mpsc::channel();
    let _sub = rt
        .block_on(async {
            sess.declare_subscriber(protocol::hand_event("right"))
                .callback(move |s| {
                    if let Ok(e) = protocol::decode::<protocol::AgentEvent>(&s.payload().to_bytes())
                    {
                        let _ = tx.send(e);
                    }
                })
                .await
        })
        .unwrap();
    let cmd = r#"{"version":1,"id":"again","command":{"kind":"run_procedure","object":"pipette_single","procedure":"pipette_dispense","params":{"press_mm":0.0},"success":[{"part":"plunger","quantity":"min_displacement_mm","max":-9.0,"means":"plunger pressed to the first stop"}]}}"#;
    // The `finished` event of command `id`: its verdict and reasons.
    let finished = |id: &str| {
        let t0 = Instant::now();
        loop {
            let e = rx.recv_timeout(Duration::from_secs(10)).expect("an event");
            if e.id.as_deref() != Some(id) {
                continue;
            }
            if let protocol::Event::Finished {
                success, reasons, ..
            } = e.event
            {
                break (success, reasons);
            }
            assert!(t0.elapsed() < Duration::from_secs(20));
        }
    };
    let r = ask(&rt, &sess, "right", cmd.into());
    assert!(r.ok, "{r:?}");
    let verdict = finished("again");
    assert_eq!(verdict.0, Some(false), "{verdict:?}");
    assert!(
        verdict.1.iter().any(|r| r.contains("min_displacement_mm")),
        "{verdict:?}"
    );
    // A press with too weak a grip on the button: the finished event names the physical cause,
    // as `eval` does (the same world, the same words).
    let cmd = r#"{"version":1,"id":"weak","command":{"kind":"run_procedure","object":"pipette_single","procedure":"pipette_dispense","params":{"grip_effort":160},"success":[{"part":"plunger","quantity":"min_displacement_mm","max":-9.0,"means":"plunger pressed to the first stop"}]}}"#;
    let r = ask(&rt, &sess, "right", cmd.into());
    assert!(r.ok, "{r:?}");
    let verdict = finished("weak");
    assert_eq!(verdict.0, Some(false), "{verdict:?}");
    assert!(
        verdict
            .1
            .iter()
            .any(|r| r.contains("grip slid along `plunger`") && r.contains("friction capacity")),
        "{verdict:?}"
    );
    let _ = std::fs::remove_dir_all(&runs);
}
