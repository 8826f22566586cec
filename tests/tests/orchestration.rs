//! Multi-process end-to-end tests of the orchestrator and the hand agents: the demo succeeds;
//! killing one agent mid-run ends the run as failed within a bounded time while the other agent
//! still holds its object (from that agent's own state stream); validation refusals; a protocol
//! version mismatch; a hand claimed twice.

use std::io::{BufRead, BufReader};

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use protocol::{self, Activity, AgentState, FromAgent};
use system_tests::{
    agent, ask, bin, demo_into, deployment, free_port, repo, session, start_run, summary_of,
    temp_path, the_run, two_agents, wait_for, Proc,
};

/// The last state a hand published within 5 s, stopping early once it reports "stopped".
fn until_stopped(
    states: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) -> AgentState {
    let t0 = Instant::now();
    let mut last: Option<AgentState> = None;
    while t0.elapsed() < Duration::from_secs(5) {
        if let Ok(Some(s)) = states.recv_timeout(Duration::from_millis(200)) {
            let st: AgentState = protocol::decode(&s.payload().to_bytes()).unwrap();
            let done = st.activity == Activity::Stopped;
            last = Some(st);
            if done {
                break;
            }
        }
    }
    last.expect("state stream")
}

#[test]
fn the_demo_runs_the_bimanual_transfer_and_succeeds() {
    let runs = temp_path("runs-demo");
    let s = demo_into(&runs, &[]);
    for node in [
        "open_tube",
        "prepare_pipette",
        "position",
        "dispense",
        "close_tube",
    ] {
        assert!(
            s.contains(&format!("done   {node}")),
            "{node} missing in\n{s}"
        );
    }
    assert!(s.contains("succeeded"), "{s}");
    // The run record.
    let dir = the_run(&runs);
    let summary = summary_of(&dir);
    assert_eq!(summary["succeeded"], true);
    let ratio = summary["makespan_over_critical_path"].as_f64().unwrap();
    // Speed is judged by the benchmark; here only that nothing finished faster than it can.
    assert!(
        ratio.is_finite() && ratio > 0.95,
        "makespan / critical path = {ratio}"
    );
    let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    assert!(events.lines().count() > 50);
    assert!(
        events.contains("\"measurement\"")
            || events.contains("Measurement")
            || events.contains("cap_radius")
    );
    std::fs::remove_dir_all(&runs).unwrap();
}

#[test]
fn the_transfer_moves_liquid_into_the_tube_on_the_humanoid_and_on_two_pandas() {
    // Separate processes (two agents, the orchestrator) on each embodiment; the volumes and the
    // tip's place are read from the bench world of the run, whose liquid moves only with the
    // hands' world readings (knob turns, plunger strokes, the cap off) and the arms' poses.
    for emb in ["humanoid", "dual-panda"] {
        let runs = temp_path(&format!("runs-liquid-{emb}"));
        let _ = std::fs::remove_dir_all(&runs);
        let file = format!("config/embodiments/{emb}.toml");
        let s = demo_into(&runs, &["--embodiment", &file]);
        assert!(s.contains("succeeded"), "{s}");
        let dir = the_run(&runs);
        let summary = summary_of(&dir);
        let tube = summary["liquid"]["vessels"]["centrifuge_tube_50ml"]
            .as_f64()
            .unwrap();
        let reservoir = summary["liquid"]["vessels"]["reservoir"].as_f64().unwrap();
        assert!((tube - 650.0).abs() <= 10.0, "{emb}: tube holds {tube} uL");
        assert!(
            (reservoir + tube - 20_000.0).abs() < 1e-6,
            "{emb}: {reservoir}"
        );
        assert_eq!(summary["liquid"]["spilled_ul"].as_f64(), Some(0.0));
        let tips = summary["tips"].as_array().unwrap();
        let pos = tips.iter().find(|t| t["node"] == "position").unwrap();
        assert!(pos["lateral_mm"].as_f64().unwrap() < 1.0, "{emb}: {pos}");
        assert!(
            (pos["depth_mm"].as_f64().unwrap() - 15.0).abs() < 1.0,
            "{emb}: {pos}"
        );
        assert!(s.contains("tip of pipette_single in centrifuge_tube_50ml after `position`"));
        // The record has the objects' poses and each stroke.
        let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
        assert!(events.contains("\"what\":\"objects\""), "{emb}");
        assert!(events.contains("\"what\":\"stroke\""), "{emb}");
        assert!(events.contains("\"what\":\"object_taken\""), "{emb}");
        println!("{emb}: tube {tube:.1} uL, tip {pos}");
        std::fs::remove_dir_all(&runs).unwrap();
    }
}

#[test]
fn killing_an_agent_mid_run_fails_the_run_and_the_other_hand_keeps_its_grasp() {
    let (pl, pr) = (free_port(), free_port());
    let mut left = agent("left", pl, 10.0);
    let _right = agent("right", pr, 10.0);
    // Watch the right hand's own state stream.
    let (rt, sess) = session(pr);
    let states = rt
        .block_on(async { sess.declare_subscriber(protocol::hand_state("right")).await })
        .unwrap();
    let dep = deployment(&[pl, pr]);
    let runs = temp_path("runs-kill");
    let (mut orch, mut lines) = start_run(&dep, &runs);
    // Wait until the right hand has the pipette (its knob is being turned).
    wait_for(&mut lines, "knob_radius");
    left.0.kill().unwrap();
    let killed = Instant::now();
    let mut rest = String::new();
    for l in lines.map_while(Result::ok) {
        rest.push_str(&l);
        rest.push('\n');
    }
    let status = orch.wait().unwrap();
    let took = killed.elapsed();
    assert!(!status.success(), "{rest}");
    assert!(rest.contains("agent `left` lost"), "{rest}");
    assert!(took < Duration::from_secs(10), "aborted after {took:?}");
    // The right agent stopped and still holds the pipette, by its own account.
    let st = until_stopped(&states);
    assert_eq!(st.activity, Activity::Stopped, "{st:?}");
    assert_eq!(st.holding.as_deref(), Some("pipette_single"), "{st:?}");
    assert!(
        st.effort[0] > 0 && st.contact[0],
        "base jaw still squeezing: {st:?}"
    );
    let summary_dir = std::fs::read_dir(&runs)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(summary_dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["succeeded"], false);
    assert!(summary["reason"].as_str().unwrap().contains("lost"));
    let _ = std::fs::remove_dir_all(&runs);
    let _ = std::fs::remove_file(&dep);
    rt.block_on(async { sess.close().await }).unwrap();
}

#[test]
fn a_command_in_another_protocol_version_is_refused_and_a_hand_cannot_be_claimed_twice() {
    let p = free_port();
    let _a = agent("left", p, 10.0);
    let (rt, sess) = session(p);
    let reply: FromAgent = rt.block_on(async {
        tokio::time::sleep(Duration::from_millis(300)).await;
        let r = sess
            .get(protocol::hand_cmd("left"))
            .payload(r#"{"version":99,"id":"x","command":{"kind":"home"}}"#)
            .timeout(Duration::from_secs(3))
            .await
            .unwrap();
        let r = r.recv_async().await.unwrap();
        protocol::decode(&r.result().unwrap().payload().to_bytes()).unwrap()
    });
    assert!(!reply.ok);
    assert!(
        reply
            .error
            .as_deref()
            .unwrap()
            .contains("protocol version 99, this peer speaks 1"),
        "{reply:?}"
    );
    // Garbage is dropped with an error reply, never acted on.
    let reply: FromAgent = rt.block_on(async {
        let r = sess
            .get(protocol::hand_cmd("left"))
            .payload("{not json")
            .timeout(Duration::from_secs(3))
            .await
            .unwrap();
        let r = r.recv_async().await.unwrap();
        protocol::decode(&r.result().unwrap().payload().to_bytes()).unwrap()
    });
    assert!(!reply.ok && reply.error.unwrap().contains("dropped"));
    rt.block_on(async { sess.close().await }).unwrap();
    // A second agent for the same hand, connected to the first, is refused.
    let out = Command::new(bin("hand-agent"))
        .current_dir(repo())
        .args([
            "run",
            "--hand",
            "left",
            "--config",
            "config/hands/left.toml",
            "--no-home",
            "--connect",
            &format!("tcp/127.0.0.1:{p}"),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("already served by another agent"), "{err}");
}

fn check(protocol_text: &str, extra: &[&str]) -> (bool, String) {
    let f = temp_path(&format!("proto-{}.toml", protocol_text.len()));
    std::fs::write(&f, protocol_text).unwrap();
    let out = Command::new(bin("orchestrator"))
        .current_dir(repo())
        .arg("check")
        .arg(&f)
        .args(["--embodiment", "config/embodiments/humanoid.toml"])
        .args(extra)
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&f);
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

#[test]
fn validation_refuses_bad_protocols_with_clear_messages() {
    let base =
        std::fs::read_to_string(repo().join("config/protocols/bimanual-transfer.toml")).unwrap();
    let (ok, _) = check(&base, &[]);
    assert!(ok);
    // A cycle.
    let t = base.replacen(
        "id = \"approach_tube\"\narm = \"tube_hand\"",
        "id = \"approach_tube\"\nafter = [\"close_tube\"]\narm = \"tube_hand\"",
        1,
    );
    let (ok, e) = check(&t, &[]);
    assert!(!ok && e.contains("cycle"), "{e}");
    // Two nodes that can run at the same time on one hand.
    let t = base
        .replace("after = [\"approach_pipette\"]", "after = []")
        .replace(
            "hand = \"pipette_hand\"\nobject = \"pipette_single\"\nprocedure = \"pipette_prepare\"",
            "hand = \"tube_hand\"\nobject = \"pipette_single\"\nprocedure = \"pipette_prepare\"",
        );
    let (ok, e) = check(&t, &[]);
    assert!(
        !ok && e.contains("can run at the same time") && e.contains("`left`"),
        "{e}"
    );
    // An unknown object.
    let t = base.replacen(
        "object = \"centrifuge_tube_50ml\"",
        "object = \"centrifuge_tube_5ml\"",
        1,
    );
    let (ok, e) = check(&t, &[]);
    assert!(!ok && e.contains("centrifuge_tube_5ml"), "{e}");
    // An unreachable pose: the tube's holder moved out of the left arm's reach.
    let ws =
        std::fs::read_to_string(repo().join("config/workstations/humanoid-bench.toml")).unwrap();
    let i = ws.find("object = \"centrifuge_tube_50ml\"").unwrap();
    let j = i + ws[i..].find("xyz_m = [").unwrap();
    let k = j + ws[j..].find(']').unwrap() + 1;
    let far = format!("{}xyz_m = [1.50, 0.30, 0.10]{}", &ws[..j], &ws[k..]);
    let wf = temp_path("far-ws.toml");
    std::fs::write(&wf, far).unwrap();
    let (ok, e) = check(&base, &["--workstation", &wf.to_string_lossy()]);
    let _ = std::fs::remove_file(&wf);
    assert!(
        !ok && e.contains("cannot reach") && e.contains("centrifuge_tube_50ml"),
        "{e}"
    );
    // A parameter out of range.
    let t = base.replace(
        "params = { lift_mm = 0.0 }",
        "params = { cap_effort = 2000.0 }",
    );
    let (ok, e) = check(&t, &[]);
    assert!(!ok && e.contains("cap_effort"), "{e}");
    // A malformed file names its line and field.
    let t = base.replacen("id = \"open_tube\"", "idd = \"open_tube\"", 1);
    let (ok, e) = check(&t, &[]);
    assert!(!ok && e.contains("field `idd`"), "{e}");
}

#[test]
fn an_agent_from_a_deployment_refuses_unauthenticated_and_impossible_commands() {
    // The agent takes its listen endpoint, time scale and token from a deployment file.
    let p = free_port();
    let dep = temp_path("auth-deploy.toml");
    std::fs::write(
        &dep,
        format!("name = \"t\"\ntime_scale = 10.0\ntoken = \"s3cret\"\n[zenoh]\n[[agents]]\nhand = \"left\"\nconfig = \"hands/left.toml\"\nlisten = [\"tcp/127.0.0.1:{p}\"]\n"),
    )
    .unwrap();
    let mut child = Command::new(bin("hand-agent"))
        .current_dir(repo())
        .args(["run", "--hand", "left", "--deployment"])
        .arg(&dep)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    while let Some(Ok(l)) = lines.next() {
        if l.contains("ready") {
            break;
        }
    }
    let _a = Proc(child);
    let (rt, sess) = session(p);
    std::thread::sleep(Duration::from_millis(300));
    let status = |token: &str| {
        format!(r#"{{"version":1,"id":"s","token":{token},"command":{{"kind":"status"}}}}"#)
    };
    let r = ask(&rt, &sess, "left", status("null"));
    assert!(!r.ok && r.error.unwrap().contains("unauthenticated"));
    let r = ask(&rt, &sess, "left", status("\"wrong\""));
    assert!(!r.ok);
    let r = ask(&rt, &sess, "left", status("\"s3cret\""));
    assert!(r.ok, "{r:?}");
    let before = r.state.unwrap();
    assert_eq!(before.activity, Activity::Idle);
    // Impossible commands get an error reply and change nothing.
    let run = |obj: &str, params: &str| {
        format!(
            r#"{{"version":1,"id":"r","token":"s3cret","command":{{"kind":"run_procedure","object":"{obj}","params":{params}}}}}"#
        )
    };
    let r = ask(&rt, &sess, "left", run("centrifuge_tube_5ml", "{}"));
    assert!(
        !r.ok && r.error.as_deref().unwrap().contains("unknown object"),
        "{r:?}"
    );
    let r = ask(
        &rt,
        &sess,
        "left",
        run("centrifuge_tube_50ml", r#"{"cap_effort":2000.0}"#),
    );
    assert!(
        !r.ok && r.error.as_deref().unwrap().contains("cap_effort"),
        "{r:?}"
    );
    let r = ask(
        &rt,
        &sess,
        "left",
        run("centrifuge_tube_50ml", r#"{"wiggle":1.0}"#),
    );
    assert!(
        !r.ok
            && r.error
                .as_deref()
                .unwrap()
                .contains("no parameter `wiggle`"),
        "{r:?}"
    );
    let mv = r#"{"version":1,"id":"m","token":"s3cret","command":{"kind":"move","joint":3,"target_mm":90.0,"speed_mm_s":10.0,"effort":500}}"#;
    let r = ask(&rt, &sess, "left", mv.to_string());
    assert!(
        !r.ok && r.error.as_deref().unwrap().contains("outside travel"),
        "{r:?}"
    );
    let r = ask(&rt, &sess, "left", status("\"s3cret\""));
    let after = r.state.unwrap();
    assert_eq!(after.activity, Activity::Idle);
    assert!(
        (after.q_mm[3] - before.q_mm[3]).abs() < 0.5,
        "nothing moved"
    );
    rt.block_on(async { sess.close().await }).unwrap();
    let _ = std::fs::remove_file(&dep);
}

#[test]
fn an_agent_whose_orchestrator_disappears_stops_and_keeps_its_grasp() {
    let cell = two_agents();
    let [pl, pr] = cell.ports;
    let (rt, sess) = session(pr);
    let states = rt
        .block_on(async { sess.declare_subscriber(protocol::hand_state("right")).await })
        .unwrap();
    let dep = deployment(&[pl, pr]);
    let runs = temp_path("runs-orch-kill");
    let (mut orch, mut lines) = start_run(&dep, &runs);
    // Wait until the right hand has the pipette (its knob is being turned).
    wait_for(&mut lines, "knob_radius");
    orch.kill().unwrap();
    let _ = orch.wait();
    // The right hand was turning the pipette's knob: it stops, and holds the pipette.
    let st = until_stopped(&states);
    assert_eq!(st.activity, Activity::Stopped, "{st:?}");
    assert_eq!(st.holding.as_deref(), Some("pipette_single"), "{st:?}");
    // The record of the interrupted run is there, up to the moment it was killed.
    let dir = std::fs::read_dir(&runs)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let events = std::fs::read_to_string(dir.join("events.jsonl")).unwrap();
    assert!(events.contains("prepare_pipette"));
    let _ = std::fs::remove_dir_all(&runs);
    let _ = std::fs::remove_file(&dep);
    rt.block_on(async { sess.close().await }).unwrap();
}

#[test]
fn a_hand_never_lets_go_of_one_object_to_take_another() {
    // The continuous sequence without its release node: the pipette node would need the hand
    // to drop the spray bottle. Validation (which simulates every hand node) refuses it.
    let base =
        std::fs::read_to_string(repo().join("config/protocols/continuous-sequence.toml")).unwrap();
    let t = base
        .replace(
            "[[nodes]]\nid = \"put_back_spray\"\nrelease = \"spray_hand\"\nafter = [\"place_spray\"]\n\n",
            "",
        )
        .replace("after = [\"put_back_spray\"]", "after = [\"place_spray\"]");
    assert_ne!(t, base);
    let f = temp_path("no-release.toml");
    std::fs::write(&f, &t).unwrap();
    let out = Command::new(bin("orchestrator"))
        .current_dir(repo())
        .arg("check")
        .arg(&f)
        .args(["--embodiment", "config/embodiments/panda.toml"])
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&f);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("hand holds `alcohol_bottle`: release it first"),
        "{e}"
    );
}

/// Copies `from` to `to` recursively (config folders: files and subfolders only).
fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let dest = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &dest);
        } else {
            std::fs::copy(&p, &dest).unwrap();
        }
    }
}

#[test]
fn an_agent_with_another_object_library_is_refused_at_discovery_naming_hand_and_file() {
    // The left agent's library differs by one object file (a comment line is enough).
    let cfg = temp_path("other-config");
    let _ = std::fs::remove_dir_all(&cfg);
    copy_dir(&repo().join("config"), &cfg);
    let f = cfg.join("objects/centrifuge_tube_50ml.toml");
    let mut text = std::fs::read_to_string(&f).unwrap();
    text.push_str("\n# edited on the left computer only\n");
    std::fs::write(&f, text).unwrap();
    let ports = [free_port(), free_port()];
    let cfg_arg = cfg.to_string_lossy().to_string();
    let _left = system_tests::agent_with("left", ports[0], 10.0, &["--config-dir", &cfg_arg]);
    let _right = agent("right", ports[1], 10.0);
    let dep = deployment(&ports);
    let runs = temp_path("runs-fingerprint");
    let (mut orch, lines) = start_run(&dep, &runs);
    let out: Vec<String> = lines.map_while(Result::ok).collect();
    assert!(!orch.wait().unwrap().success(), "the run must be refused");
    let all = out.join("\n");
    assert!(
        all.contains("agent `left` runs another configuration than this orchestrator planned with: objects/centrifuge_tube_50ml.toml (differs)"),
        "{all}"
    );
    // Nothing moved: no node started.
    assert!(!all.contains("start  open_tube"), "{all}");
    let _ = std::fs::remove_dir_all(&cfg);
}

#[test]
fn the_demo_runs_through_a_router() {
    let runs = temp_path("runs-demo-router");
    let s = demo_into(&runs, &["--router"]);
    assert!(s.contains("router on tcp/127.0.0.1:"), "{s}");
    let summary = system_tests::net::summary(&runs);
    assert_eq!(summary["succeeded"], true, "{summary}");
    assert_eq!(summary["record_complete"], true, "{summary}");
    std::fs::remove_dir_all(&runs).unwrap();
}
