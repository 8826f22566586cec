//! A secured deployment on loopback (`config/deployments/lab-router.toml` with its addresses
//! moved to 127.0.0.1): a router with mutual TLS and access control, the agents as its clients.
//! R7: peers without a valid certificate of a role get 0 commands and 0 liveliness tokens
//! accepted, counted. Bad deployments are refused before any session opens, with file:line:field.
//! (The same file across network namespaces is `netns.rs`.)

use std::collections::BTreeSet;
use std::path::Path;
use std::time::Duration;

use agent_runtime::net::ZenohOptions;
use protocol::deploy::TlsFiles;
use protocol::{self, Command as Cmd, EStop, ToAgent, VERSION};
use system_tests::free_port;
use system_tests::net::{agent, arm, certs, lab, router, Host};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

fn client(endpoint: &str, tls: Option<TlsFiles>) -> ZenohOptions {
    ZenohOptions {
        mode: "client".into(),
        connect: vec![endpoint.into()],
        tls,
        ..Default::default()
    }
}

fn files(dir: &Path, cn: &str) -> TlsFiles {
    TlsFiles {
        ca: dir.join("ca.pem"),
        cert: dir.join(format!("{cn}.pem")),
        key: dir.join(format!("{cn}-key.pem")),
    }
}

/// What one unwanted peer managed: replies to commands, and whether its session opened.
#[derive(Debug, Default)]
struct Tally {
    opened: bool,
    replies: usize,
    /// Why the session did not open.
    error: Option<String>,
}

/// Tries everything a rogue orchestrator would: commands (with the right token) to both hands,
/// run and hand liveliness tokens, heartbeats, an e-stop. Returns what got through, and keeps
/// the session open (so its tokens would be visible) until `hold` ends.
async fn rogue(z: zenoh::Config, token: &str, estop: bool) -> (Tally, Option<zenoh::Session>) {
    let mut t = Tally::default();
    let s = match tokio::time::timeout(Duration::from_secs(8), zenoh::open(z)).await {
        Ok(Ok(s)) => s,
        Ok(Err(e)) => {
            t.error = Some(e.to_string());
            return (t, None);
        }
        Err(_) => {
            t.error = Some("timed out".into());
            return (t, None);
        }
    };
    t.opened = true;
    let _run = s
        .liveliness()
        .declare_token(protocol::orchestrator_alive("rogue-run"))
        .await
        .unwrap();
    let _hand = s
        .liveliness()
        .declare_token(protocol::hand_alive("ghost"))
        .await
        .unwrap();
    let _left = s
        .liveliness()
        .declare_token(protocol::hand_alive("left"))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    for i in 0..10 {
        for hand in ["left", "right"] {
            let command = if i % 2 == 0 { Cmd::Status } else { Cmd::Stop };
            let msg = ToAgent {
                version: VERSION,
                id: format!("rogue-{i}"),
                run: Some("rogue-run".into()),
                token: Some(token.into()),
                run_secret: None,
                force: false,
                command,
            };
            let r = s
                .get(protocol::hand_cmd(hand))
                .payload(protocol::encode(&msg))
                .timeout(Duration::from_millis(300))
                .await
                .unwrap();
            while let Ok(reply) = r.recv_async().await {
                if reply.result().is_ok() {
                    t.replies += 1;
                }
            }
        }
        let hb = protocol::Heartbeat::signed(
            "rogue-run",
            i,
            protocol::RunPhase::Running,
            "a rogue's own secret",
        );
        s.put(
            protocol::orchestrator_heartbeat("rogue-run"),
            protocol::encode(&hb),
        )
        .await
        .unwrap();
    }
    if estop {
        let e = EStop {
            version: VERSION,
            reason: "rogue".into(),
            by: None,
        };
        s.put(protocol::ESTOP, protocol::encode(&e)).await.unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    (t, Some(s))
}

/// The liveliness tokens a legitimate session sees.
async fn tokens(s: &zenoh::Session) -> BTreeSet<String> {
    let r = s
        .liveliness()
        .get(format!("{}/**", protocol::ROOT))
        .timeout(Duration::from_millis(800))
        .await
        .unwrap();
    let mut out = BTreeSet::new();
    while let Ok(x) = r.recv_async().await {
        if let Ok(smp) = x.result() {
            out.insert(smp.key_expr().as_str().to_string());
        }
    }
    out
}

async fn activity(s: &zenoh::Session, hand: &str, token: &str) -> String {
    let msg = ToAgent {
        version: VERSION,
        id: "probe".into(),
        run: None,
        token: Some(token.into()),
        run_secret: None,
        force: false,
        command: Cmd::Status,
    };
    let r = s
        .get(protocol::hand_cmd(hand))
        .payload(protocol::encode(&msg))
        .timeout(Duration::from_secs(2))
        .await
        .unwrap();
    let reply = r.recv_async().await.expect("a reply");
    let r: protocol::FromAgent =
        protocol::decode(&reply.result().unwrap().payload().to_bytes()).unwrap();
    r.state.unwrap().activity.to_string()
}

#[test]
fn r7_peers_without_a_role_certificate_get_nothing_through_the_router() {
    let port = free_port();
    let ep = format!("tls/127.0.0.1:{port}");
    let (dir, dep) = lab("secure-r7", |t| t.replace("tls/10.77.0.1:7447", &ep));
    let certs_dir = dir.join("certs");
    // Another CA (self-made), and an expired certificate from the right CA.
    let other = dir.join("other-ca");
    certs(&other, &["orchestrator"], 30);
    let expired = dir.join("expired");
    std::fs::create_dir_all(&expired).unwrap();
    for f in ["ca.pem", "ca-key.pem"] {
        std::fs::copy(certs_dir.join(f), expired.join(f)).unwrap();
    }
    certs(&expired, &["orchestrator"], -2);

    let local = Host(None);
    let r = router(&local, &dep);
    let _left = agent(&local, &dep, "left");
    let _right = agent(&local, &dep, "right");
    let token = &system_tests::net::lab_token(&dir);

    let rt = rt();
    rt.block_on(async {
        let legit = zenoh::open(
            client(&ep, Some(files(&certs_dir, "orchestrator")))
                .config()
                .unwrap(),
        )
        .await
        .unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert_eq!(activity(&legit, "left", token).await, "idle");

        // The rogues.
        let no_cert = {
            let mut j = client(&ep, Some(files(&certs_dir, "intruder"))).json();
            let tls = j["transport"]["link"]["tls"].as_object_mut().unwrap();
            for k in [
                "connect_certificate",
                "connect_private_key",
                "listen_certificate",
                "listen_private_key",
            ] {
                tls.remove(k);
            }
            zenoh::Config::from_json5(&j.to_string()).unwrap()
        };
        let plain_tcp = client(&format!("tcp/127.0.0.1:{port}"), None)
            .config()
            .unwrap();
        let cases: Vec<(&str, zenoh::Config, bool)> = vec![
            ("no certificate", no_cert, false),
            ("plain TCP", plain_tcp, false),
            (
                "another CA",
                client(&ep, Some(files(&other, "orchestrator")))
                    .config()
                    .unwrap(),
                false,
            ),
            (
                "expired",
                client(&ep, Some(files(&expired, "orchestrator")))
                    .config()
                    .unwrap(),
                false,
            ),
            (
                "CA-signed, no role (CN intruder)",
                client(&ep, Some(files(&certs_dir, "intruder")))
                    .config()
                    .unwrap(),
                true,
            ),
            (
                "operator (may e-stop, may not command)",
                client(&ep, Some(files(&certs_dir, "operator")))
                    .config()
                    .unwrap(),
                false,
            ),
        ];
        let mut sessions = vec![];
        let mut table = vec![];
        for (what, cfg, estop) in cases {
            let (t, s) = rogue(cfg, token, estop).await;
            eprintln!(
                "R7 {what}: session opened {}, replies {}",
                t.opened, t.replies
            );
            table.push((what, t));
            sessions.extend(s);
        }
        // Counted: commands accepted, and liveliness tokens visible to the orchestrator.
        let seen = tokens(&legit).await;
        let want: BTreeSet<String> = [protocol::hand_alive("left"), protocol::hand_alive("right")]
            .into_iter()
            .collect();
        for (what, t) in &table {
            assert_eq!(t.replies, 0, "{what}: a command got a reply");
        }
        assert_eq!(seen, want, "only the agents' own tokens are visible");
        assert!(
            !table[0].1.opened && !table[1].1.opened && !table[2].1.opened && !table[3].1.opened,
            "no certificate, plain TCP, another CA and expired must not connect: {table:?}"
        );
        // Nothing the rogues sent reached the hands: not the stop, not the e-stop.
        for hand in ["left", "right"] {
            assert_eq!(activity(&legit, hand, token).await, "idle", "{hand}");
        }
        // The router said why it refused the expired and the foreign certificate.
        let log = r.stderr();
        assert!(
            log.contains("invalid peer certificate: certificate expired"),
            "router log: {log}"
        );
        assert!(
            log.contains("received corrupt message"),
            "plain TCP: router log: {log}"
        );
        for (what, t) in &table {
            if let Some(e) = &t.error {
                eprintln!("R7 {what}: the client was told: {e}");
            }
        }
        // The operator may e-stop.
        let op = sessions.pop().unwrap();
        op.put(
            protocol::ESTOP,
            protocol::encode(&EStop {
                version: VERSION,
                reason: "operator test".into(),
                by: Some("operator".into()),
            }),
        )
        .await
        .unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
        assert_eq!(activity(&legit, "left", token).await, "estop");
        let _ = legit.close().await;
    });
    let _ = std::fs::remove_dir_all(&dir);
}

/// The cell's 3D state (`…/orchestrator/<run>/geometry` and `…/cell`) is the run's orchestrator's
/// to publish: through the router, what an operator, a hand's agent, an arm's agent and a
/// CA-signed peer of no role put there never reaches a subscriber, and what a command role puts
/// does (so the test can fail).
#[test]
fn only_a_command_role_may_publish_the_cells_3d_state() {
    let port = free_port();
    let ep = format!("tls/127.0.0.1:{port}");
    let (dir, dep) = lab("secure-cell", |t| t.replace("tls/10.77.0.1:7447", &ep));
    let certs_dir = dir.join("certs");
    let local = Host(None);
    let _r = router(&local, &dep);
    let rt = rt();
    rt.block_on(async {
        let open = |cn: &str| {
            let cfg = client(&ep, Some(files(&certs_dir, cn))).config().unwrap();
            async move { zenoh::open(cfg).await.unwrap() }
        };
        let watcher = open("orchestrator").await;
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
        let mut subs = vec![];
        for key in [protocol::ALL_RUN_GEOMETRY, protocol::ALL_RUN_CELL] {
            let seen = seen.clone();
            subs.push(
                watcher
                    .declare_subscriber(key)
                    .callback(move |smp| {
                        let what = String::from_utf8_lossy(&smp.payload().to_bytes()).to_string();
                        seen.lock().unwrap().push(what);
                    })
                    .await
                    .unwrap(),
            );
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        let mut rogues = vec![];
        for cn in ["operator", "agent-left", "arm-right", "intruder"] {
            let s = open(cn).await;
            for key in [protocol::run_geometry("r1"), protocol::run_cell("r1")] {
                // A put the router refuses is dropped there: the sender is not told.
                let _ = s.put(&key, format!("forged by {cn}")).await;
            }
            rogues.push(s);
        }
        let orchestrator = open("orchestrator").await;
        for key in [protocol::run_geometry("r1"), protocol::run_cell("r1")] {
            orchestrator
                .put(&key, "from the orchestrator")
                .await
                .unwrap();
        }
        let t0 = std::time::Instant::now();
        while seen.lock().unwrap().len() < 2 && t0.elapsed() < Duration::from_secs(10) {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        // Late forgeries would arrive by now too.
        tokio::time::sleep(Duration::from_millis(500)).await;
        let seen = seen.lock().unwrap().clone();
        eprintln!("the 3D keys' subscriber saw: {seen:?}");
        assert_eq!(
            seen,
            ["from the orchestrator", "from the orchestrator"],
            "only the command role's puts arrive"
        );
        for s in rogues {
            let _ = s.close().await;
        }
        let _ = orchestrator.close().await;
        let _ = watcher.close().await;
    });
    let _ = std::fs::remove_dir_all(&dir);
}

/// The operator role may stop a run, not restart it: through the router's access control, an
/// `operator` certificate's pause (tagged with the deployment's token) is obeyed and its resume
/// never reaches the orchestrator; the orchestrator role's resume is obeyed.
#[test]
fn an_operator_may_pause_a_run_but_not_resume_it() {
    let port = free_port();
    let ep = format!("tls/127.0.0.1:{port}");
    let (dir, dep) = lab("secure-operator", |t| t.replace("tls/10.77.0.1:7447", &ep));
    let certs_dir = dir.join("certs");
    let local = Host(None);
    let _r = router(&local, &dep);
    let _left = agent(&local, &dep, "left");
    let _right = agent(&local, &dep, "right");
    let _arms = [arm(&local, &dep, "left"), arm(&local, &dep, "right")];
    let token = system_tests::net::lab_token(&dir);
    let runs = dir.join("runs");
    let mut orch = system_tests::net::run(&local, &dep, &runs);
    let lines = orch.lines.take().unwrap();
    std::thread::spawn(move || for _ in lines {});
    let rt = rt();
    let open = |cn: &str| {
        rt.block_on(async {
            zenoh::open(client(&ep, Some(files(&certs_dir, cn))).config().unwrap())
                .await
                .unwrap()
        })
    };
    let (watcher, op) = (open("orchestrator"), open("operator"));
    let latest = std::sync::Arc::new(std::sync::Mutex::new(None::<protocol::RunStatus>));
    let l = latest.clone();
    let _sub = rt
        .block_on(async {
            watcher
                .declare_subscriber(protocol::ALL_RUN_STATUS)
                .callback(move |smp| {
                    if let Ok(st) =
                        protocol::decode::<protocol::RunStatus>(&smp.payload().to_bytes())
                    {
                        *l.lock().unwrap() = Some(st);
                    }
                })
                .await
        })
        .unwrap();
    let wait = |want: protocol::RunStage, within: Duration| {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < within {
            if let Some(s) = latest.lock().unwrap().clone() {
                if s.stage == want {
                    return s;
                }
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let last = latest.lock().unwrap().clone();
        panic!("never {want:?}: {last:?}");
    };
    let run = wait(protocol::RunStage::Running, Duration::from_secs(60)).run;
    let put = |s: &zenoh::Session, action: protocol::RunAction, who: &str| {
        let c = protocol::RunControl::new(
            &run,
            action,
            None,
            Some(who.into()),
            hand_agent::agent::clock_s(),
            Some(&token),
        );
        rt.block_on(async {
            s.put(protocol::run_control(&run, action), protocol::encode(&c))
                .await
                .unwrap()
        });
    };
    put(&op, protocol::RunAction::Pause, "operator");
    wait(protocol::RunStage::Paused, Duration::from_secs(10));
    for _ in 0..3 {
        put(&op, protocol::RunAction::Resume, "operator");
    }
    std::thread::sleep(Duration::from_millis(1500));
    let s = latest.lock().unwrap().clone().unwrap();
    eprintln!("operator resume: the run is {:?}", s.stage);
    assert_eq!(
        s.stage,
        protocol::RunStage::Paused,
        "an operator resumed the run"
    );
    put(&watcher, protocol::RunAction::Resume, "orchestrator");
    wait(protocol::RunStage::Running, Duration::from_secs(10));
    assert!(orch.proc.0.wait().unwrap().success(), "{}", orch.stderr());
    assert_eq!(system_tests::net::summary(&runs)["outcome"], "succeeded");
    // The operator's resumes never reached the orchestrator (the router dropped them): the
    // record has the operator's pause and the orchestrator's resume, nothing else.
    let dir = system_tests::the_run(&runs);
    let controls: Vec<(String, String)> = std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|l| l["what"] == "run_control" || l["what"] == "refused_run_control")
        .map(|l| (l["data"]["action"].to_string(), l["data"]["by"].to_string()))
        .collect();
    assert_eq!(
        controls,
        [
            ("\"pause\"".to_string(), "\"operator\"".to_string()),
            ("\"resume\"".to_string(), "\"orchestrator\"".to_string())
        ],
        "{controls:?}"
    );
    rt.block_on(async {
        let _ = watcher.close().await;
        let _ = op.close().await;
    });
    let _ = std::fs::remove_dir_all(&dir);
}

/// Runs `hand-agent run` / `orchestrator router|agents` on a deployment, which must refuse;
/// returns its stderr.
fn refused(args: &[&str], dep: &Path, program: &str) -> String {
    let out = system_tests::on_deployment(program, args, dep);
    assert!(!out.status.success(), "{program} {args:?} should refuse");
    String::from_utf8_lossy(&out.stderr).to_string()
}

#[test]
fn bad_secured_deployments_are_refused_before_a_session_opens() {
    let (dir, dep) = lab("secure-bad", |t| t);
    let c = dir.join("certs");
    let line_of = |needle: &str| {
        let text = std::fs::read_to_string(&dep).unwrap();
        text.lines().position(|l| l.contains(needle)).unwrap() + 1
    };
    let tls_line = line_of("[tls]");
    // A missing certificate.
    std::fs::remove_file(c.join("agent-left.pem")).unwrap();
    let e = refused(&["run", "--hand", "left"], &dep, "hand-agent");
    assert!(
        e.contains(&format!("lab-router.toml:{tls_line}:"))
            && e.contains("field `tls`")
            && e.contains("agent-left.pem: cannot read"),
        "{e}"
    );
    // A key that is not its certificate's.
    std::fs::copy(c.join("operator-key.pem"), c.join("orchestrator-key.pem")).unwrap();
    let e = refused(&["agents"], &dep, "orchestrator");
    assert!(
        e.contains(&format!("lab-router.toml:{tls_line}:"))
            && e.contains("does not match the certificate"),
        "{e}"
    );
    // A certificate for another role.
    std::fs::copy(c.join("intruder.pem"), c.join("router.pem")).unwrap();
    std::fs::copy(c.join("intruder-key.pem"), c.join("router-key.pem")).unwrap();
    let e = refused(&["router"], &dep, "orchestrator");
    assert!(e.contains("common name is `intruder`"), "{e}");
    // An ACL naming a role the deployment does not have.
    let text = std::fs::read_to_string(&dep).unwrap();
    let bad = dir.join("bad-acl.toml");
    std::fs::write(
        &bad,
        text.replace(
            "estop = [\"operator\"]",
            "estop = [\"operator\", \"janitor\"]",
        ),
    )
    .unwrap();
    let e = refused(&["router"], &bad, "orchestrator");
    let l = text.lines().position(|l| l.starts_with("estop =")).unwrap() + 1;
    assert!(
        e.contains(&format!("bad-acl.toml:{l}:"))
            && e.contains("field `acl.estop`")
            && e.contains("unknown role `janitor`"),
        "{e}"
    );
    // An endpoint that does not parse, and one without TLS in a TLS deployment.
    for (from, to, why) in [
        ("tls/10.77.0.1:7447", "tls/10.77.0.1", "has no :<port>"),
        (
            "tls/10.77.0.1:7447",
            "tls/10.77.0.1:99999",
            "is not 0..65535",
        ),
        (
            "tls/10.77.0.1:7447",
            "tcp/10.77.0.1:7447",
            "every endpoint is tls/",
        ),
    ] {
        let bad = dir.join("bad-endpoint.toml");
        std::fs::write(&bad, text.replace(from, to)).unwrap();
        let l = text.lines().position(|l| l.contains(from)).unwrap() + 1;
        let e = refused(&["router"], &bad, "orchestrator");
        assert!(
            e.contains(&format!("bad-endpoint.toml:{l}:"))
                && e.contains("field `router.listen`")
                && e.contains(why),
            "{e}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
