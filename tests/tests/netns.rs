//! `config/deployments/lab-router.toml`, as shipped, across seven network namespaces: a switch
//! and six hosts at the file's addresses (router 10.77.0.1, orchestrator .2, left hand .3,
//! right hand .4, left arm .5, right arm .6), every process a zenoh client of the router over
//! mutual TLS with access control.
//!
//! These need root and `ip`; elsewhere each test prints why it was skipped and passes. CI runs
//! as root, so there they run.

use std::path::Path;
use std::time::{Duration, Instant};

use system_tests::net::{agent, arm, lab, netns_unavailable, router, run, summary, Lan, Logged};

const HOSTS: [(&str, &str); 6] = [
    ("router", "10.77.0.1/24"),
    ("orch", "10.77.0.2/24"),
    ("left", "10.77.0.3/24"),
    ("right", "10.77.0.4/24"),
    ("arm-left", "10.77.0.5/24"),
    ("arm-right", "10.77.0.6/24"),
];
const LEFT: usize = 2;

fn skip(test: &str) -> bool {
    match netns_unavailable() {
        Some(why) => {
            println!("SKIPPED {test}: {why}");
            eprintln!("SKIPPED {test}: {why}");
            true
        }
        None => false,
    }
}

/// One test at a time: they use the same addresses (in their own namespaces, but the names of
/// interfaces are per process, and two cells at once would halve the CPU each gets).
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

struct Cell {
    lan: Lan,
    router: Logged,
    agents: [Logged; 2],
    /// The arm agents, alive as long as the cell.
    _arms: [Logged; 2],
    dep: std::path::PathBuf,
    dir: std::path::PathBuf,
}

fn cell(tag: &str, edit: impl Fn(String) -> String) -> Cell {
    let lan = Lan::new(&HOSTS);
    let (dir, dep) = lab(tag, edit);
    let router = router(&lan.host("router"), &dep);
    let agents = [
        agent(&lan.host("left"), &dep, "left"),
        agent(&lan.host("right"), &dep, "right"),
    ];
    let arms = [
        arm(&lan.host("arm-left"), &dep, "left"),
        arm(&lan.host("arm-right"), &dep, "right"),
    ];
    Cell {
        lan,
        router,
        agents,
        _arms: arms,
        dep,
        dir,
    }
}

/// Reads the orchestrator's stdout until a line containing `needle`; returns when it came.
fn until(o: &mut Logged, needle: &str) -> Instant {
    let lines = o.lines.as_mut().unwrap();
    loop {
        let l = lines.next().expect("orchestrator ended early").unwrap();
        println!("orchestrator| {l}");
        if l.contains(needle) {
            return Instant::now();
        }
    }
}

fn finish(o: &mut Logged) -> bool {
    for l in o.lines.take().unwrap().map_while(Result::ok) {
        println!("orchestrator| {l}");
    }
    o.proc.0.wait().unwrap().success()
}

/// The hand's state, asked from the orchestrator's host with `orchestrator agents`.
fn agents_seen(c: &Cell) -> String {
    let out = c
        .lan
        .host("orch")
        .command(&system_tests::bin("orchestrator"))
        .arg("agents")
        .arg("--deployment")
        .arg(&c.dep)
        .arg("--config-dir")
        .arg(system_tests::repo().join("config"))
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout).to_string()
}

fn state_of(agents: &str, hand: &str) -> serde_json::Value {
    let line = agents
        .lines()
        .find(|l| l.starts_with(&format!("{hand}: {{")))
        .unwrap_or_else(|| panic!("no state for {hand} in: {agents}"));
    serde_json::from_str(line.split_once(": ").unwrap().1).unwrap()
}

#[test]
fn bimanual_transfer_over_tls_through_the_router_across_hosts() {
    if skip("bimanual_transfer_over_tls_through_the_router_across_hosts") {
        return;
    }
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let c = cell("netns-ok", |t| t);
    let runs = c.dir.join("runs");
    let mut o = run(&c.lan.host("orch"), &c.dep, &runs);
    assert!(finish(&mut o), "the run failed: {}", o.stderr());
    let s = summary(&runs);
    assert_eq!(s["succeeded"], true, "{s}");
    assert_eq!(s["record_complete"], true, "{s}");
    assert!(s["events"].as_u64().unwrap() > 20, "{s}");
    // Under mutual TLS every command in the record names the certificate that sent it.
    let run_dir = runs.join(s["run"].as_str().unwrap());
    let events = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap();
    let commands: Vec<serde_json::Value> = events
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["what"] == "command")
        .collect();
    assert!(!commands.is_empty());
    for c in &commands {
        assert_eq!(c["data"]["by"], "cn=orchestrator", "{c}");
    }
    for h in ["left", "right"] {
        let off = &s["clocks"][h];
        assert!(off["samples"].as_u64().unwrap() >= 5, "{s}");
        // One machine's clock seen from two namespaces: the offset is within its uncertainty
        // (plus scheduling noise).
        let (o_ms, u_ms) = (
            off["offset_ms"].as_f64().unwrap(),
            off["uncertainty_ms"].as_f64().unwrap(),
        );
        assert!(o_ms.abs() <= u_ms + 5.0, "{h}: {off}");
    }
    let agents: Vec<String> = c.agents.iter().map(|a| a.stderr()).collect();
    assert!(
        c.router.stderr().contains("Common Name: orchestrator"),
        "router saw the orchestrator's certificate"
    );
    drop(c.agents);
    let _ = agents;
}

#[test]
fn a_cut_cable_aborts_the_run_the_cut_hand_holds_and_the_record_is_filled_after_the_heal() {
    if skip("a_cut_cable_aborts_the_run_the_cut_hand_holds_and_the_record_is_filled_after_the_heal")
    {
        return;
    }
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // Time scale 1 so the cut lands in the middle of a primitive; the orchestrator waits up to
    // 20 s at the end for the cut agent's event log.
    let c = cell("netns-cut", |t| {
        t.replace("time_scale = 10.0", "time_scale = 1.0").replace(
            "lease_ms = 1000",
            "lease_ms = 1000\nrecord_patience_s = 20.0",
        )
    });
    let lease_ms = 1000.0;
    let runs = c.dir.join("runs");
    let mut o = run(&c.lan.host("orch"), &c.dep, &runs);
    until(&mut o, "start  open_tube");
    std::thread::sleep(Duration::from_millis(4000));
    c.lan.cable(LEFT, false);
    let cut = Instant::now();
    let seen = until(&mut o, "run stopped");
    let abort_ms = seen.duration_since(cut).as_secs_f64() * 1000.0;
    println!("cut -> orchestrator aborted: {abort_ms:.0} ms (lease {lease_ms} ms)");
    assert!(
        abort_ms <= lease_ms + 200.0,
        "aborted after {abort_ms:.0} ms"
    );
    // Heal after 3 s: by then the cut agent's deadman (300 ms) stopped it long ago.
    std::thread::sleep(Duration::from_millis(3000));
    c.lan.cable(LEFT, true);
    let healed = Instant::now();
    assert!(!finish(&mut o), "the run must not succeed");
    println!(
        "orchestrator ended {:.1} s after the heal",
        healed.elapsed().as_secs_f64()
    );
    let s = summary(&runs);
    assert_eq!(s["succeeded"], false);
    let reason = s["reason"]
        .as_str()
        .or(s["outcome"].as_str())
        .unwrap_or_default()
        .to_string();
    println!(
        "summary reason: {reason}; gaps {}; recovered {}",
        s["record_gaps"], s["events_recovered"]
    );
    // The record has what the cut agent did on the far side of the partition.
    assert_eq!(s["record_complete"], true, "{s}");
    assert!(s["events_recovered"].as_u64().unwrap() >= 1, "{s}");
    let run_id = s["run"].as_str().unwrap().to_string();
    let events = std::fs::read_to_string(runs.join(&run_id).join("events.jsonl")).unwrap();
    let stopped = events
        .lines()
        .filter(|l| l.contains("\"event_recovered\""))
        .find(|l| l.contains("\"hand\":\"left\"") && l.contains("\"kind\":\"stopped\""))
        .unwrap_or_else(|| panic!("no recovered `stopped` of the left hand in the record"));
    assert!(
        stopped.contains("heartbeat"),
        "stopped by its deadman: {stopped}"
    );
    // After the heal the cut agent reports `stopped` for that run, holds the tube, and stays so.
    for _ in 0..2 {
        let a = agents_seen(&c);
        let left = state_of(&a, "left");
        assert_eq!(left["activity"], "stopped", "{left}");
        assert_eq!(left["run"], run_id.as_str(), "{left}");
        assert_eq!(left["holding"], "centrifuge_tube_50ml", "{left}");
        std::thread::sleep(Duration::from_millis(1000));
    }
}

#[test]
fn the_router_killed_mid_run_and_restarted_the_hands_hold_and_the_record_says_so() {
    if skip("the_router_killed_mid_run_and_restarted_the_hands_hold_and_the_record_says_so") {
        return;
    }
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut c = cell("netns-router", |t| {
        t.replace("time_scale = 10.0", "time_scale = 1.0").replace(
            "lease_ms = 1000",
            "lease_ms = 1000\nrecord_patience_s = 20.0",
        )
    });
    let runs = c.dir.join("runs");
    let mut o = run(&c.lan.host("orch"), &c.dep, &runs);
    until(&mut o, "start  prepare_pipette");
    std::thread::sleep(Duration::from_millis(4000));
    c.router.proc.0.kill().unwrap();
    let _ = c.router.proc.0.wait();
    let killed = Instant::now();
    let seen = until(&mut o, "run stopped");
    println!(
        "router killed -> orchestrator aborted: {:.0} ms",
        seen.duration_since(killed).as_secs_f64() * 1000.0
    );
    std::thread::sleep(Duration::from_millis(2000));
    c.router = router(&c.lan.host("router"), &c.dep);
    assert!(!finish(&mut o), "the run must not succeed");
    let s = summary(&runs);
    assert_eq!(s["succeeded"], false);
    let text = s.to_string();
    assert!(
        text.contains("the router is unreachable"),
        "the summary says what happened: {s}"
    );
    // Both hands stopped for that run and hold what they held; they did not resume.
    let run_id = s["run"].as_str().unwrap().to_string();
    std::thread::sleep(Duration::from_millis(1500));
    let a = agents_seen(&c);
    for hand in ["left", "right"] {
        let st = state_of(&a, hand);
        assert_eq!(st["activity"], "stopped", "{hand}: {st}");
        assert_eq!(st["run"], run_id.as_str(), "{hand}: {st}");
    }
    assert_eq!(state_of(&a, "left")["holding"], "centrifuge_tube_50ml");
    assert_eq!(state_of(&a, "right")["holding"], "pipette_single");
    // The record: complete after the restart (the agents' logs were read), or the gap named.
    let complete = s["record_complete"] == true;
    let gaps = s["record_gaps"].as_array().unwrap();
    assert!(complete || !gaps.is_empty(), "{s}");
    println!(
        "record complete {complete}; gaps {gaps:?}; recovered {}",
        s["events_recovered"]
    );
    let _ = Path::new(".");
}
