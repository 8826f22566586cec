//! The arm agent as its own process (`arm-agent run`), driven over real zenoh by this test as
//! the orchestrator would: its state stream, a planned trajectory followed to its end, every bad
//! command refused in the reply with the field named and nothing moving, a lost deadman that
//! stops the arm where it is for good, a second agent for the same arm refused, and an unknown
//! arm refused at start.

use std::io::{BufRead, BufReader};
use std::process::Stdio;
use std::time::{Duration, Instant};

use arm_adapters::trajectory::of_plan;
use arm_adapters::JointTrajectory;
use protocol::arm::{self, ArmCommand, ArmEvent, ArmKey, ArmState, FromArm, ToArm};
use protocol::{self, Activity, Event, Heartbeat, RunPhase};
use system_tests::{free_port, session, Proc};

const SECRET: &str = "test-run-secret-0123456789abcdef0123456789";

type Lines = std::io::Lines<BufReader<std::process::ChildStdout>>;

/// `arm-agent run` for `arm` of the dual Panda at 5x, with its zenoh endpoint flags.
fn spawn(arm: &str, link: [&str; 2]) -> (std::process::Child, Lines) {
    let mut child = system_tests::arm_agent_command(
        arm,
        "dual-panda",
        &[link[0], link[1], "--time-scale", "5"],
    )
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let lines = BufReader::new(child.stdout.take().unwrap()).lines();
    (child, lines)
}

/// One command's reply. A query that zenoh times out (no reply within 3 s: seen once on CI with
/// four cells starting at once on 2 cores) is asked again, twice at most; the agent's answer
/// itself is never retried away.
fn ask(rt: &tokio::runtime::Runtime, s: &zenoh::Session, arm: &str, payload: Vec<u8>) -> FromArm {
    rt.block_on(async {
        let mut last = None;
        for _ in 0..3 {
            let r = s
                .get(arm::arm_key(arm, ArmKey::Cmd))
                .payload(payload.clone())
                .timeout(Duration::from_secs(3))
                .await
                .unwrap();
            let r = r.recv_async().await.expect("a reply");
            match r.result() {
                Ok(ok) => return protocol::decode(&ok.payload().to_bytes()).unwrap(),
                Err(e) => last = Some(String::from_utf8_lossy(&e.payload().to_bytes()).to_string()),
            }
        }
        panic!("no reply from arm `{arm}` in 3 tries: {last:?}")
    })
}

fn msg(id: &str, run: Option<&str>, c: ArmCommand) -> Vec<u8> {
    protocol::encode(&ToArm {
        run: run.map(str::to_string),
        run_secret: run.map(|_| SECRET.to_string()),
        ..ToArm::new(id, c)
    })
}

#[test]
fn an_arm_agent_follows_checked_trajectories_refuses_bad_ones_and_stops_on_its_deadman() {
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let (child, mut lines) = spawn("left", ["--listen", &ep]);
    let _agent = Proc(child);
    let t0 = Instant::now();
    loop {
        let l = lines.next().expect("agent exited").unwrap();
        if l.contains("arm-agent `left` ready") {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(30));
    }
    std::thread::spawn(move || for _ in lines {});
    let (rt, s) = session(port);
    let (states, events) = rt.block_on(async {
        (
            s.declare_subscriber(arm::arm_key("left", ArmKey::State))
                .await
                .unwrap(),
            s.declare_subscriber(arm::arm_key("left", ArmKey::Event))
                .await
                .unwrap(),
        )
    });
    // Its state, at 50 Hz or more.
    std::thread::sleep(Duration::from_millis(300));
    while states.try_recv().ok().flatten().is_some() {}
    let t = Instant::now();
    let mut n = 0;
    let mut last: Option<ArmState> = None;
    while t.elapsed() < Duration::from_secs(1) {
        if let Ok(Some(x)) = states.try_recv() {
            n += 1;
            last = Some(protocol::decode(&x.payload().to_bytes()).unwrap());
        } else {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let st = last.expect("states");
    println!("arm state rate: {n} per second");
    assert!(n >= 50, "{n} states in a second");
    assert!(st.ready && st.activity == Activity::Idle && st.flange.is_some());
    let latest = || -> ArmState {
        let mut l = None;
        while let Ok(Some(x)) = states.try_recv() {
            l = Some(x);
        }
        match l {
            Some(x) => protocol::decode(&x.payload().to_bytes()).unwrap(),
            None => {
                let x = states.recv().unwrap();
                protocol::decode(&x.payload().to_bytes()).unwrap()
            }
        }
    };
    let emb = system_tests::embodiment("dual-panda");
    let a = emb.arm("left").unwrap();
    let q0 = latest().q;
    let target: Vec<f64> = q0.iter().map(|q| q + 0.25).collect();
    let good = of_plan(&JointTrajectory::plan(
        &a.chain,
        &q0,
        &target,
        a.speed_scale,
    ));

    // Bad commands: each refused in the reply, naming what is wrong; nothing moves.
    let mut fast = good.clone();
    fast.waypoints.iter_mut().for_each(|w| w.t_s /= 20.0);
    let mut backwards = good.clone();
    backwards.waypoints[3].t_s = backwards.waypoints[2].t_s;
    let mut out = good.clone();
    out.waypoints.last_mut().unwrap().q[3] = 5.0;
    let mut short = good.clone();
    short.waypoints[1].q.pop();
    let follow = |t| ArmCommand::Follow { trajectory: t };
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("too fast", msg("b1", None, follow(fast)), "waypoints["),
        ("time not rising", msg("b2", None, follow(backwards)), "waypoints[3].t_s"),
        ("out of limits", msg("b3", None, follow(out)), "joint `panda_joint4`: position"),
        ("wrong arity", msg("b4", None, follow(short)), "waypoints[1].q: 6 joint values"),
        (
            "NaN",
            br#"{"version":1,"id":"b5","command":{"kind":"follow","trajectory":{"waypoints":[{"t_s":0,"q":[NaN]}]}}}"#.to_vec(),
            "malformed",
        ),
        (
            "wrong version",
            String::from_utf8(msg("b6", None, ArmCommand::Home))
                .unwrap()
                .replace("\"version\":1", "\"version\":7")
                .into_bytes(),
            "protocol version 7",
        ),
        (
            "unknown field",
            br#"{"version":1,"id":"b7","command":{"kind":"follow","trajectory":{"waypoints":[]},"speed":9}}"#.to_vec(),
            "unknown field",
        ),
    ];
    for (what, payload, needle) in cases {
        let r = ask(&rt, &s, "left", payload);
        let e = r.error.clone().unwrap_or_default();
        println!("{what}: {e}");
        assert!(!r.ok && e.contains(needle), "{what}: {r:?}");
    }
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(latest().q, q0, "a refused command moved the arm");

    // A good one is followed to its last waypoint, judged from the arm's joints.
    let r = ask(&rt, &s, "left", msg("g1", None, follow(good.clone())));
    assert!(r.ok, "{r:?}");
    let t = Instant::now();
    let finished = loop {
        let e: ArmEvent = protocol::decode(&events.recv().unwrap().payload().to_bytes()).unwrap();
        if e.id.as_deref() == Some("g1") {
            break e;
        }
        assert!(t.elapsed() < Duration::from_secs(30));
    };
    assert!(
        matches!(
            finished.event,
            Event::Finished {
                success: Some(true),
                ..
            }
        ),
        "{finished:?}"
    );
    std::thread::sleep(Duration::from_millis(100));
    let at = latest();
    let off =
        at.q.iter()
            .zip(&target)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
    assert!(off < 0.01, "ended {off} rad from the target");

    // A run's trajectory, then silence: the arm stops where it is within the deadman, and
    // nothing resumes when its heartbeats come back.
    let back = of_plan(&JointTrajectory::plan(&a.chain, &at.q, &q0, a.speed_scale));
    let beat = |seq: u64| {
        let h = Heartbeat::signed("r1", seq, RunPhase::Running, SECRET);
        rt.block_on(async {
            s.put(protocol::orchestrator_heartbeat("r1"), protocol::encode(&h))
                .await
                .unwrap()
        });
    };
    // The run's liveliness, as an orchestrator declares it before its first command.
    let _run_token = rt
        .block_on(async {
            s.liveliness()
                .declare_token(protocol::orchestrator_alive("r1"))
                .await
        })
        .unwrap();
    std::thread::sleep(Duration::from_millis(100));
    beat(1);
    let r = ask(&rt, &s, "left", msg("r1/g2/x", Some("r1"), follow(back)));
    assert!(r.ok, "{r:?}");
    for k in 2..10 {
        beat(k);
        std::thread::sleep(Duration::from_millis(50));
    }
    let moving = latest();
    assert_eq!(moving.activity, Activity::Running);
    std::thread::sleep(Duration::from_millis(700));
    let stopped = latest();
    assert_eq!(stopped.activity, Activity::Stopped, "{stopped:?}");
    assert!(stopped.reason.as_deref().unwrap().starts_with("deadman"));
    for k in 10..20 {
        beat(k);
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(
        latest().q,
        stopped.q,
        "the arm moved after its deadman stop"
    );
    let again = of_plan(&JointTrajectory::plan(
        &a.chain,
        &stopped.q,
        &q0,
        a.speed_scale,
    ));
    let r = ask(&rt, &s, "left", msg("r1/g3/x", Some("r1"), follow(again)));
    assert!(
        !r.ok
            && r.error
                .as_deref()
                .unwrap_or_default()
                .contains("was stopped"),
        "{r:?}"
    );

    // A second agent for the same arm (linked to the first) is refused and exits non-zero.
    let (mut second, _) = spawn("left", ["--connect", &ep]);
    let mut err = String::new();
    {
        use std::io::Read;
        let _ = second.stderr.take().unwrap().read_to_string(&mut err);
    }
    assert!(!second.wait().unwrap().success());
    assert!(
        err.contains("arm `left` is already served by another agent"),
        "{err}"
    );
}

#[test]
fn an_unknown_arm_is_refused_at_start_naming_the_embodiments_arms() {
    let out = system_tests::arm_agent_command("nosuch", "dual-panda", &[])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("no arm `nosuch` (the embodiment has: left, right)"),
        "{err}"
    );
}

/// `arm-agent run` for `arm` of the humanoid at 10x, listening on `port`, once ready.
fn humanoid_arm(arm: &str, port: u16) -> Proc {
    let ep = format!("tcp/127.0.0.1:{port}");
    system_tests::arm_agent(arm, "humanoid", &["--listen", &ep, "--time-scale", "10"])
}

#[test]
fn an_arm_agent_killed_mid_run_aborts_the_run_and_the_hands_and_the_other_arm_hold() {
    let cell = system_tests::two_agents();
    let (al, ar) = (free_port(), free_port());
    let mut left_arm = humanoid_arm("left", al);
    let _right_arm = humanoid_arm("right", ar);
    // A deployment naming both arm agents: the orchestrator waits for them and drives them.
    let dep = system_tests::deployment(&[cell.ports[0], cell.ports[1], al, ar]);
    let text = std::fs::read_to_string(&dep).unwrap();
    std::fs::write(
        &dep,
        text + "[[arms]]\narm = \"left\"\nembodiment = \"embodiments/humanoid.toml\"\n\
                [[arms]]\narm = \"right\"\nembodiment = \"embodiments/humanoid.toml\"\n",
    )
    .unwrap();
    let (rt, s) = session(ar);
    let right_states = rt.block_on(async {
        s.declare_subscriber(arm::arm_key("right", ArmKey::State))
            .await
            .unwrap()
    });
    let runs = system_tests::temp_path("runs-arm-kill");
    let (mut orch, mut lines) = system_tests::start_run(&dep, &runs);
    // The left hand holds the tube and its arm is lifting it.
    system_tests::wait_for(&mut lines, "start  lift_tube");
    left_arm.0.kill().unwrap();
    let killed = Instant::now();
    let mut rest = String::new();
    for l in lines.map_while(Result::ok) {
        rest.push_str(&l);
        rest.push('\n');
    }
    assert!(!orch.wait().unwrap().success(), "{rest}");
    let took = killed.elapsed();
    println!("{rest}");
    // Whichever the run saw first, the left arm's loss (its token gone) or its command's end
    // without a reply, the run says it was the left arm.
    assert!(
        rest.contains("agent `arm:left` lost")
            || rest.contains("arm `left`: agent `left` went away"),
        "{rest}"
    );
    assert!(took < Duration::from_secs(10), "aborted after {took:?}");
    let summary = system_tests::summary_of(&system_tests::the_run(&runs));
    assert_eq!(summary["succeeded"], false);
    let reason = summary["reason"].as_str().unwrap();
    assert!(
        reason.contains("arm:left") || reason.contains("arm `left`"),
        "{summary}"
    );
    // The left hand keeps the tube, by its own account (asked on a session of its own: a
    // subscriber not drained during the run gave a state from before the grasp, seen
    // 2026-12-24); the right arm stands still, stopped.
    let (rt3, s3) = session(cell.ports[0]);
    let r = system_tests::ask(
        &rt3,
        &s3,
        "left",
        String::from_utf8(protocol::encode(&protocol::ToAgent::new(
            "status-left",
            protocol::Command::Status,
        )))
        .unwrap(),
    );
    assert!(r.ok, "{r:?}");
    let hand = r.state.expect("a status carries the state");
    assert_eq!(
        hand.holding.as_deref(),
        Some("centrifuge_tube_50ml"),
        "{hand:?}"
    );
    assert!(hand.contact[0] && hand.effort[0] > 0, "{hand:?}");
    // Asked, on a session of its own, not read from the state stream: a subscriber not drained
    // during the run holds states from while the arm moved, and a full one holds up its
    // session's other traffic until the link's lease runs out (seen on CI, 2026-12-23).
    drop(right_states);
    let (rt2, s2) = session(ar);
    let now = |id: &str| -> ArmState {
        let r = ask(&rt2, &s2, "right", msg(id, None, ArmCommand::Status));
        assert!(r.ok, "{r:?}");
        r.state.expect("a status carries the state")
    };
    let a = now("status-a");
    std::thread::sleep(Duration::from_millis(300));
    let b = now("status-b");
    assert!(b.t_s > a.t_s, "{a:?} then {b:?}");
    assert_eq!(a.q, b.q, "the right arm moved after the abort");
    assert!(
        matches!(b.activity, Activity::Stopped | Activity::Idle),
        "{b:?}"
    );
    assert!(b.dq.iter().all(|v| *v == 0.0), "{b:?}");
    let _ = cell;
}

#[test]
fn an_arm_agent_with_a_token_drops_commands_without_it_and_nothing_moves() {
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let mut child = system_tests::arm_agent_command("left", "dual-panda", &["--listen", &ep])
        .env(protocol::deploy::TOKEN_ENV, "the-right-token-0123456789")
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    while !lines
        .next()
        .expect("agent exited")
        .unwrap()
        .contains("ready")
    {}
    std::thread::spawn(move || for _ in lines {});
    let _agent = Proc(child);
    let (rt, s) = session(port);
    let with = |token: Option<&str>, c: ArmCommand| {
        protocol::encode(&ToArm {
            token: token.map(str::to_string),
            ..ToArm::new("t", c)
        })
    };
    let ok = ask(
        &rt,
        &s,
        "left",
        with(Some("the-right-token-0123456789"), ArmCommand::Status),
    );
    assert!(ok.ok, "{ok:?}");
    let q0 = ok.state.unwrap().q;
    let emb = system_tests::embodiment("dual-panda");
    let a = emb.arm("left").unwrap();
    let to: Vec<f64> = q0.iter().map(|q| q + 0.2).collect();
    let go = ArmCommand::Follow {
        trajectory: of_plan(&JointTrajectory::plan(&a.chain, &q0, &to, a.speed_scale)),
    };
    for token in [None, Some("a-guess"), Some("the-right-token-012345678")] {
        let r = ask(&rt, &s, "left", with(token, go.clone()));
        assert!(
            !r.ok && r.error.as_deref() == Some("dropped: unauthenticated (no or wrong token)"),
            "{token:?}: {r:?}"
        );
    }
    std::thread::sleep(Duration::from_millis(300));
    let after = ask(
        &rt,
        &s,
        "left",
        with(Some("the-right-token-0123456789"), ArmCommand::Status),
    );
    assert_eq!(
        after.state.unwrap().q,
        q0,
        "an unauthenticated command moved the arm"
    );
}
