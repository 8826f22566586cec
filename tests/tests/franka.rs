//! The arm agent's `franka:` backend against franka-sim, an independent FCI simulator (MuJoCo
//! FR3, `--enforce-comm-constraints --enforce-motion-limits` semantics on), one simulator
//! process per arm on its own loopback address. Every verdict on the robot is read from the
//! simulator's own physics (`tests/franka/fci_sim.py`'s probe), never from the agent:
//!
//! - `arm-agent check` on a simulator and on an address where nothing listens;
//! - `bimanual-transfer` on `dual-fr3`, the left arm on franka-sim and the right on the
//!   simulated arm (two simulators overload this 2-core machine; `FRANKA_TWO_SIMS=1` puts both
//!   arms on simulators), both hands simulated: the run
//!   succeeds, and at each of the left arm's segment ends the simulator's joints are within
//!   0.01 rad of the segment's planned last waypoint (from the run record);
//! - an e-stop mid-motion stops the simulated arm (joint speeds under 0.01 rad/s within 200 ms),
//!   and a SIGKILLed agent mid-motion stops it through the FCI's own watchdog.
//!
//! Needs the CI venv's franka-sim and franky-sim (for the FR3 model); without them each test
//! says why it was skipped. The tests share the machine's two cores with 1 kHz loops, so they
//! take turns.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use arm_adapters::trajectory::of_plan;
use arm_adapters::JointTrajectory;
use protocol::arm::{self, ArmCommand, ArmEvent, ArmKey, ArmState, FromArm, ToArm};
use protocol::{self, Event};
use system_tests::{bin, free_port, repo, temp_path, Proc};

/// One test at a time: each runs 1 kHz loops that must not starve each other.
static TURN: Mutex<()> = Mutex::new(());

/// Where franka-sim can run: the venv's Python and a folder holding franky-sim's FR3 model as
/// franka-sim expects it (`fr3.xml` beside `assets/` = its meshes), contacts off.
fn simulator() -> Result<(PathBuf, PathBuf), String> {
    let py = system_tests::python_with("franka_sim, franky_sim, mujoco")
        .ok_or("no Python with franka_sim, franky_sim and mujoco (.ci/run installs them)")?;
    let out = Command::new(&py)
        .args([
            "-c",
            "import franky_sim, os; print(os.path.join(os.path.dirname(franky_sim.__file__), 'assets'))",
        ])
        .output()
        .map_err(|e| e.to_string())?;
    let assets = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    let model = temp_path("fr3-model");
    let _ = std::fs::create_dir_all(&model);
    let meshes = model.join("assets");
    if !meshes.exists() {
        std::os::unix::fs::symlink(assets.join("meshes"), &meshes)
            .map_err(|e| format!("{}: {e}", meshes.display()))?;
    }
    // franky-sim's FR3 carries a Franka Hand, not a Cartesian Hand, and its links collide with
    // each other in MuJoCo: at the bench's poses its geometry stopped joint 5 0.12 rad short.
    // The cell's own collision model (the planner's capsules, with the Cartesian Hand) is what
    // keeps these motions apart, so the simulator's contacts are off; its FCI, its joint
    // controller and its limit checks are not touched.
    let xml = std::fs::read_to_string(assets.join("fr3.xml"))
        .map_err(|e| format!("{}: {e}", assets.display()))?;
    let option = "<option integrator=\"implicitfast\"/>";
    if !xml.contains(option) {
        return Err(
            "franky-sim's fr3.xml has changed: no <option integrator=\"implicitfast\"/>".into(),
        );
    }
    let xml = xml.replace(
        option,
        "<option integrator=\"implicitfast\"><flag contact=\"disable\"/></option>",
    );
    std::fs::write(model.join("fr3.xml"), xml).map_err(|e| e.to_string())?;
    Ok((py, model.join("fr3.xml")))
}

macro_rules! simulator_or_skip {
    () => {
        match simulator() {
            Ok(s) => s,
            Err(why) => {
                println!("SKIPPED: the FCI simulator cannot start here: {why}");
                return;
            }
        }
    };
}

/// One franka-sim process on `host`:1337 with its physics probe.
struct Sim {
    _proc: Proc,
    host: String,
    probe: Probe,
}

/// A simulator's physics probe, `host`:`port`.
#[derive(Clone)]
struct Probe {
    host: String,
    port: u16,
}

fn start_sim(py: &Path, mjcf: &Path, host: &str) -> Sim {
    let probe = free_port();
    // A robot's controller has a computer of its own; here the simulator shares two cores with
    // the whole cell, so it runs at a high priority where it may (root), as the agents do.
    let child = Command::new("nice")
        .args(["-n", "-15"])
        .arg(py)
        .arg(repo().join("tests/franka/fci_sim.py"))
        .args([host, &probe.to_string()])
        .env("FR3_MJCF", mjcf)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start franka-sim");
    let sim = Sim {
        _proc: Proc(child),
        host: host.to_string(),
        probe: Probe {
            host: host.to_string(),
            port: probe,
        },
    };
    let t0 = Instant::now();
    while sim.probe.try_joints().is_none() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "franka-sim on {host} did not start"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    sim
}

impl Sim {
    /// The simulator's own joint positions and velocities, from its physics.
    fn joints(&self) -> (Vec<f64>, Vec<f64>) {
        self.probe.joints()
    }
}

impl Probe {
    fn try_joints(&self) -> Option<(Vec<f64>, Vec<f64>)> {
        let s = TcpStream::connect((self.host.as_str(), self.port)).ok()?;
        s.set_read_timeout(Some(Duration::from_secs(2))).ok()?;
        (&s).write_all(b"q\n").ok()?;
        let mut line = String::new();
        BufReader::new(&s).read_line(&mut line).ok()?;
        let v: serde_json::Value = serde_json::from_str(&line).ok()?;
        let f =
            |k: &str| -> Option<Vec<f64>> { v[k].as_array()?.iter().map(|x| x.as_f64()).collect() };
        let (q, dq) = (f("q")?, f("dq")?);
        (q.len() == 7).then_some((q, dq))
    }

    /// The simulator's own joint positions and velocities, from its physics.
    fn joints(&self) -> (Vec<f64>, Vec<f64>) {
        self.try_joints().expect("the simulator's probe answers")
    }
}

/// How long until the simulator's joints are still: under 0.01 rad/s over 20 ms, from its
/// positions. (Its hold of the light joint 7 can chatter at about ±0.08 rad/s from one 1 ms
/// physics step to the next with no net motion, so its instantaneous dq may never read still.)
fn settles(sim: &Probe) -> Duration {
    let t0 = Instant::now();
    loop {
        let (q1, _) = sim.joints();
        let t1 = Instant::now();
        std::thread::sleep(Duration::from_millis(20));
        let (q2, _) = sim.joints();
        let v = max_diff(&q1, &q2) / t1.elapsed().as_secs_f64();
        if v < 0.01 {
            return t0.elapsed();
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the arm never stopped"
        );
    }
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

/// `arm-agent run --arm A --deployment D --config-dir config`, once it says it is ready.
fn arm_agent(arm: &str, dep: &Path) -> Proc {
    let child = Command::new(bin("arm-agent"))
        .current_dir(repo())
        .args(["run", "--arm", arm, "--deployment"])
        .arg(dep)
        .args(["--config-dir", "config"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    system_tests::once_ready(child, "arm agent")
}

/// `orchestrator run` of the bimanual transfer on `dual-fr3` and the deployment (not started).
fn transfer(dep: &Path, runs: &Path) -> Command {
    let mut c = Command::new(bin("orchestrator"));
    c.current_dir(repo())
        .args([
            "run",
            "config/protocols/bimanual-transfer.toml",
            "--embodiment",
            "config/embodiments/dual-fr3.toml",
            "--deployment",
        ])
        .arg(dep)
        .arg("--runs-dir")
        .arg(runs);
    c
}

/// A deployment at real time: hand agents on `hands` ports, arm agents on `arms` (name,
/// simulator host or "" for the simulated arm, port).
fn deployment(tag: &str, hands: &[(&str, u16)], arms: &[(&str, &str, u16)]) -> PathBuf {
    let mut connect = vec![];
    let mut text = String::new();
    for (h, p) in hands {
        connect.push(format!("\"tcp/127.0.0.1:{p}\""));
        text += &format!(
            "[[agents]]\nhand = \"{h}\"\nconfig = \"hands/{h}.toml\"\nlisten = [\"tcp/127.0.0.1:{p}\"]\n"
        );
    }
    for (a, host, p) in arms {
        connect.push(format!("\"tcp/127.0.0.1:{p}\""));
        let backend = if host.is_empty() {
            "backend = \"sim\"\n".to_string()
        } else {
            format!("backend = \"franka:{host}\"\nfci = 10\nrealtime = \"ignore\"\n")
        };
        text += &format!(
            "[[arms]]\narm = \"{a}\"\nembodiment = \"embodiments/dual-fr3.toml\"\n{backend}listen = [\"tcp/127.0.0.1:{p}\"]\n"
        );
    }
    let f = temp_path(&format!("franka-{tag}.toml"));
    std::fs::write(
        &f,
        format!(
            "name = \"fci-sim\"\ntime_scale = 1.0\ndiscovery_timeout_s = 30.0\n[zenoh]\nconnect = [{}]\nmulticast = false\n{text}",
            connect.join(", ")
        ),
    )
    .unwrap();
    f
}

struct Client {
    rt: tokio::runtime::Runtime,
    s: zenoh::Session,
}

impl Client {
    fn new(ports: &[u16]) -> Client {
        let (rt, s) = system_tests::session_to(ports);
        Client { rt, s }
    }

    fn ask(&self, arm: &str, msg: &ToArm) -> FromArm {
        self.rt.block_on(async {
            let r = self
                .s
                .get(arm::arm_key(arm, ArmKey::Cmd))
                .payload(protocol::encode(msg))
                .timeout(Duration::from_secs(5))
                .await
                .unwrap();
            let r = r.recv_async().await.expect("a reply");
            protocol::decode(&r.result().unwrap().payload().to_bytes()).unwrap()
        })
    }

    fn state(&self, arm: &str) -> ArmState {
        let r = self.ask(arm, &ToArm::new("status", ArmCommand::Status));
        r.state.expect("a state in the status reply")
    }

    /// Sends `c` and waits for its `finished` event.
    fn run(&self, arm: &str, id: &str, c: ArmCommand, within: Duration) {
        let events = self
            .rt
            .block_on(async {
                self.s
                    .declare_subscriber(arm::arm_key(arm, ArmKey::Event))
                    .await
            })
            .unwrap();
        let r = self.ask(arm, &ToArm::new(id, c));
        assert!(r.ok, "{arm}: {id} refused: {:?}", r.error);
        let t0 = Instant::now();
        loop {
            let left = within.saturating_sub(t0.elapsed());
            let s = events
                .recv_timeout(left)
                .ok()
                .flatten()
                .unwrap_or_else(|| panic!("{arm}: {id} did not finish within {within:?}"));
            let e: ArmEvent = protocol::decode(&s.payload().to_bytes()).unwrap();
            if e.id.as_deref() != Some(id) {
                continue;
            }
            match e.event {
                Event::Finished {
                    success: Some(true),
                    ..
                } => return,
                other => panic!("{arm}: {id}: {other:?}"),
            }
        }
    }
}

#[test]
fn check_reads_the_robot_and_an_address_where_nothing_listens_says_what_to_do() {
    let (py, mjcf) = simulator_or_skip!();
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let sim = start_sim(&py, &mjcf, "127.0.0.5");
    let check = |host: &str, extra: &[&str]| {
        let t0 = Instant::now();
        let o = Command::new(bin("arm-agent"))
            .current_dir(repo())
            .args(["check", "--backend", &format!("franka:{host}")])
            .args(extra)
            .output()
            .unwrap();
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        (o.status.code(), text, t0.elapsed())
    };
    let (code, text, _) = check(
        &sim.host,
        &[
            "--realtime",
            "ignore",
            "--embodiment",
            "config/embodiments/fr3.toml",
            "--arm",
            "arm",
        ],
    );
    println!("{text}");
    assert_eq!(code, Some(0), "{text}");
    for want in [
        "FCI v10 (FR3)",
        "mode: Idle",
        "errors: none",
        "fr3_joint4",
        "ready:",
    ] {
        assert!(text.contains(want), "`{want}` missing:\n{text}");
    }
    // The joints it printed are the simulator's.
    let (q, _) = sim.joints();
    assert!(text.contains(&format!("{:+.4}", q[3])), "{text}");
    // Nothing listens at 127.0.0.6: a clear error naming what to check, fast.
    let (code, text, took) = check("127.0.0.6", &["--realtime", "ignore"]);
    println!("{text} ({took:?})");
    assert_eq!(code, Some(1), "{text}");
    assert!(took < Duration::from_secs(5), "{took:?}");
    assert!(text.contains("FCI activated in Desk"), "{text}");
    // Without realtime on this kernel, `enforce` (the default) refuses with the way out.
    let (code, text, _) = check(&sim.host, &[]);
    if code == Some(1) {
        assert!(text.contains("PREEMPT_RT"), "{text}");
    }
    // The agent itself never says ready without a robot, and says why within 5 s.
    let dep = deployment("absent", &[], &[("left", "127.0.0.6", free_port())]);
    let t0 = Instant::now();
    let o = Command::new(bin("arm-agent"))
        .current_dir(repo())
        .args(["run", "--arm", "left", "--deployment"])
        .arg(&dep)
        .args(["--config-dir", "config"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && !out.contains("ready"), "{out}{err}");
    assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", t0.elapsed());
    assert!(err.contains("franka:127.0.0.6"), "{err}");
}

/// Prints the tracking error at the segment ends and the makespan against the prediction (the
/// README's figures).
#[test]
fn bimanual_transfer_on_two_fci_simulators_ends_where_it_was_planned() {
    let (py, mjcf) = simulator_or_skip!();
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    // A simulator that falls behind real time on a busy 2-core machine (CI builds beside it)
    // has aborted a move with this reflex (seen once in a clean-clone CI, 4.4 s into the run):
    // the run then fails as it should on a robot, naming the reflex. Only that one reflex is
    // tried again, once, on fresh simulators and agents; any other failure, or the same twice,
    // fails the test.
    if let Err(why) = transfer_on_simulators(&py, &mjcf, ["127.0.0.2", "127.0.0.3"]) {
        println!(
            "first attempt: the simulator's reflex {REFLEX_OF_LAG} ended the run; again:\n{why}"
        );
        // Other addresses: the first simulators' port may still be in TIME_WAIT.
        transfer_on_simulators(&py, &mjcf, ["127.0.0.12", "127.0.0.13"])
            .unwrap_or_else(|why| panic!("{REFLEX_OF_LAG} twice:\n{why}"));
    }
}

/// The reflex a simulator that misses its cycles reports.
const REFLEX_OF_LAG: &str = "joint_motion_generator_velocity_discontinuity";

/// One bimanual transfer and one agent killed mid-run; `Err` only when the first run ended on
/// [`REFLEX_OF_LAG`].
fn transfer_on_simulators(py: &Path, mjcf: &Path, hosts: [&str; 2]) -> Result<(), String> {
    // Both arms on franka-sim when FRANKA_TWO_SIMS is set; by default the right arm is the
    // simulated one: two simulator processes beside the cell do not keep real time on this
    // 2-core machine (measured: a 17.7 s move still unfinished 5.4 s after its end, the other
    // simulator aborting a move with joint_motion_generator_velocity_discontinuity).
    let two = std::env::var_os("FRANKA_TWO_SIMS").is_some();
    let mut sims = vec![start_sim(py, mjcf, hosts[0])];
    if two {
        sims.push(start_sim(py, mjcf, hosts[1]));
    }
    let on_sim: Vec<&str> = if two {
        vec!["left", "right"]
    } else {
        vec!["left"]
    };
    println!("arms on franka-sim: {on_sim:?}");
    let ports: Vec<u16> = (0..4).map(|_| free_port()).collect();
    let dep = deployment(
        "transfer",
        &[("left", ports[0]), ("right", ports[1])],
        &[
            ("left", hosts[0], ports[2]),
            ("right", if two { hosts[1] } else { "" }, ports[3]),
        ],
    );
    let _hands = [
        system_tests::agent("left", ports[0], 1.0),
        system_tests::agent("right", ports[1], 1.0),
    ];
    let mut arms = [arm_agent("left", &dep), arm_agent("right", &dep)];
    let client = Client::new(&ports);
    homes_done(&client, &["left", "right"]);
    let emb = system_tests::embodiment("dual-fr3");
    for (i, a) in on_sim.iter().enumerate() {
        let (q, _) = sims[i].joints();
        let home = &emb.arm(a).unwrap().home;
        assert!(max_diff(&q, home) < 0.01, "{a} at {q:?}, home {home:?}");
    }
    // Every arm segment's end, as the simulators' physics saw it.
    let ends = std::sync::Arc::new(Mutex::new(Vec::<(String, String, Vec<f64>)>::new()));
    let subs: Vec<_> = on_sim
        .iter()
        .map(|a| {
            client
                .rt
                .block_on(async {
                    client
                        .s
                        .declare_subscriber(arm::arm_key(a, ArmKey::Event))
                        .await
                })
                .unwrap()
        })
        .collect();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let watchers: Vec<_> = subs
        .into_iter()
        .zip(sims.iter().map(|s| s.probe.clone()))
        .map(|(sub, sim)| {
            let (ends, stop) = (ends.clone(), stop.clone());
            std::thread::spawn(move || {
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    let Ok(Some(s)) = sub.recv_timeout(Duration::from_millis(200)) else {
                        continue;
                    };
                    let e: ArmEvent = protocol::decode(&s.payload().to_bytes()).unwrap();
                    if let (Event::Finished { .. }, Some(id)) = (&e.event, e.id) {
                        let (q, _) = sim.joints();
                        ends.lock().unwrap().push((e.arm.clone(), id, q));
                    }
                }
            })
        })
        .collect();
    let runs = temp_path("franka-runs");
    let t0 = Instant::now();
    let out = transfer(&dep, &runs).output().unwrap();
    let wall = t0.elapsed();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    for w in watchers {
        w.join().unwrap();
    }
    // The planned last waypoint of every segment, from the record.
    let run = system_tests::the_run(&runs);
    let record = std::fs::read_to_string(run.join("events.jsonl")).unwrap();
    let mut planned = std::collections::BTreeMap::new();
    for l in record.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(l) else {
            continue;
        };
        let m = &v["data"]["message"];
        let arm = v["data"]["arm"].as_str().unwrap_or_default();
        if v["what"] == "arm_command" && m["command"]["kind"] == "follow" && on_sim.contains(&arm) {
            let to: Vec<f64> = m["command"]["to"]
                .as_array()
                .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
                .unwrap_or_default();
            planned.insert(m["id"].as_str().unwrap_or_default().to_string(), to);
        }
    }
    assert!(!planned.is_empty(), "no arm commands in the record");
    let ends = ends.lock().unwrap().clone();
    for (arm, id, q) in &ends {
        if let Some(to) = planned.get(id) {
            println!("{arm} {id}: simulator at {q:.4?}, planned {to:.4?}");
        }
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() && (stdout.contains(REFLEX_OF_LAG) || stderr.contains(REFLEX_OF_LAG)) {
        return Err(format!("{stdout}\n{stderr}"));
    }
    assert!(
        out.status.success(),
        "the run failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let mut errors = vec![];
    for (arm, id, q) in &ends {
        let Some(to) = planned.get(id) else { continue };
        let d = max_diff(q, to);
        errors.push(d);
        assert!(
            d <= 0.01,
            "{arm} {id}: the simulator ended {d:.4} rad from the plan"
        );
    }
    assert_eq!(errors.len(), planned.len(), "a segment's end was not seen");
    errors.sort_by(f64::total_cmp);
    let p99 = tasks::stats::percentile(&errors, 99.0);
    let summary = system_tests::summary_of(&run);
    println!(
        "tracking error at segment ends on franka-sim over {} segments: max {:.5} rad, p99 {:.5} rad; \
         makespan {:.1} s (wall {:.1} s), predicted {}",
        errors.len(),
        errors.last().unwrap(),
        p99,
        summary["makespan_s"].as_f64().unwrap_or(f64::NAN),
        wall.as_secs_f64(),
        summary["predicted_makespan_s"]
    );

    // The left arm's agent SIGKILLed in the middle of a second run's first motion: the FCI's
    // watchdog stops its robot, and the run aborts naming the arm.
    homes_done(&client, &on_sim);
    let runs = temp_path("franka-runs-kill");
    let mut orch = transfer(&dep, &runs)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let lines = BufReader::new(orch.stdout.take().unwrap()).lines();
    let t0 = Instant::now();
    while max_abs(&sims[0].joints().1) < 0.1 {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the second run never moved the arm"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(500));
    arms[0].0.kill().unwrap();
    let _ = arms[0].0.wait();
    let killed = Instant::now();
    let took = settles(&sims[0].probe);
    let rest: String = lines.map_while(Result::ok).map(|l| l + "\n").collect();
    assert!(!orch.wait().unwrap().success(), "{rest}");
    let aborted = killed.elapsed();
    println!(
        "{rest}left arm agent SIGKILLed mid-run: its simulated robot still after {took:?}, the run \
         over after {aborted:?}"
    );
    assert!(took <= Duration::from_millis(500), "{took:?}");
    assert!(
        rest.contains("agent `arm:left` lost") || rest.contains("arm `left`"),
        "{rest}"
    );
    let summary = system_tests::summary_of(&system_tests::the_run(&runs));
    assert_eq!(summary["succeeded"], false);
    Ok(())
}

/// Homes the arms on simulators (they start, and a run leaves them, away from the home the
/// plan is checked from), as a lab would.
fn homes_done(client: &Client, arms: &[&str]) {
    std::thread::scope(|s| {
        for a in arms {
            s.spawn(move || {
                let id = format!("home-{a}-{}", protocol::secret::random_hex(4).unwrap());
                client.run(a, &id, ArmCommand::Home, Duration::from_secs(60));
            });
        }
    });
}

#[test]
fn an_estop_or_a_killed_agent_stops_the_simulated_robot() {
    let (py, mjcf) = simulator_or_skip!();
    let _turn = TURN.lock().unwrap_or_else(|e| e.into_inner());
    let sim = start_sim(&py, &mjcf, "127.0.0.4");
    let port = free_port();
    let dep = deployment("stop", &[], &[("left", "127.0.0.4", port)]);
    let emb = system_tests::embodiment("dual-fr3");
    let a = emb.arm("left").unwrap().clone();
    // A long joint move from where the simulator stands, at twice the embodiment's speed scale
    // (its fastest joint near 0.55 rad/s).
    let long_move = |c: &Client| {
        let q0 = c.state("left").q;
        let to: Vec<f64> = q0
            .iter()
            .zip(&a.chain.joints)
            .map(|(q, j)| (q + 0.6).min(j.max - 0.05))
            .collect();
        ArmCommand::Follow {
            trajectory: of_plan(&JointTrajectory::plan(
                &a.chain,
                &q0,
                &to,
                2.0 * a.speed_scale,
            )),
        }
    };
    let moving = |what: &str| {
        let t0 = Instant::now();
        loop {
            let (_, dq) = sim.joints();
            if max_abs(&dq) > 0.1 {
                return;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "{what}: the arm never moved"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    // 1. An e-stop mid-motion.
    let agent = arm_agent("left", &dep);
    let client = Client::new(&[port]);
    let r = client.ask("left", &ToArm::new("m1", long_move(&client)));
    assert!(r.ok, "{:?}", r.error);
    moving("before the e-stop");
    std::thread::sleep(Duration::from_millis(500));
    let (_, dq) = sim.joints();
    let e = protocol::EStop {
        version: protocol::VERSION,
        reason: "test".into(),
        by: None,
    };
    client
        .rt
        .block_on(async { client.s.put(protocol::ESTOP, protocol::encode(&e)).await })
        .unwrap();
    let took = settles(&sim.probe);
    println!(
        "e-stop at {:.3} rad/s: the simulated arm was still (< 0.01 rad/s) after {took:?}",
        max_abs(&dq)
    );
    assert!(took <= Duration::from_millis(200), "{took:?}");
    drop(client);
    drop(agent);

    // 2. SIGKILL mid-motion: nothing is left to stop it but the FCI's watchdog.
    std::thread::sleep(Duration::from_millis(500));
    let agent = arm_agent("left", &dep);
    let client = Client::new(&[port]);
    let r = client.ask("left", &ToArm::new("m2", long_move(&client)));
    assert!(r.ok, "{:?}", r.error);
    moving("before the kill");
    std::thread::sleep(Duration::from_millis(500));
    let mut agent = agent;
    agent.0.kill().unwrap();
    let _ = agent.0.wait();
    let took = settles(&sim.probe);
    println!("agent SIGKILLed mid-motion: the simulated arm was still after {took:?}");
    assert!(took <= Duration::from_millis(500), "{took:?}");
    // And it stays where it stopped.
    let (q1, _) = sim.joints();
    std::thread::sleep(Duration::from_millis(500));
    let (q2, _) = sim.joints();
    assert!(max_diff(&q1, &q2) < 0.002, "it drifted: {q1:?} -> {q2:?}");
}
