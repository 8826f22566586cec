//! Executing a validated protocol over zenoh.
//!
//! Ready nodes (all dependencies succeeded) are dispatched at once: hand nodes as commands to
//! their agents (progress and the verdict come back as events), arm and pair nodes on the
//! simulated arms on robot time (wall time x the deployment's time scale), waits as waits. A
//! failed node (after its retries) or a lost agent stops everything: running nodes are
//! abandoned, every agent still there is told to stop (they keep their grasps), dependents are
//! cancelled, and the run ends failed with the reason. Everything is written to the run record.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use arm_adapters::arm::{ArmController, SimArm};
use arm_adapters::Embodiment;
use serde::Serialize;
use tasks::protocol::{self, AgentEvent, Command, Event, FromAgent, ToAgent, VERSION};
use tokio::sync::mpsc;
use tokio::task::JoinSet;
use zenoh::sample::SampleKind;
use zenoh::Session;

use crate::dag::{Action, Protocol};
use crate::record::Record;

#[derive(Debug, Clone)]
pub struct RunOptions {
    pub run_id: String,
    /// Robot seconds per wall second (the agents' time scale).
    pub time_scale: f64,
    pub discovery_timeout: Duration,
    /// Print live progress.
    pub live: bool,
    /// The deployment's token, sent with every command.
    pub token: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct NodeResult {
    pub id: String,
    /// succeeded, failed, cancelled or not-run.
    pub status: String,
    /// Robot time from the run's start (s).
    pub start_s: Option<f64>,
    pub end_s: Option<f64>,
    pub predicted_start_s: f64,
    pub predicted_s: f64,
    pub attempts: u32,
    pub reason: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub run: String,
    pub protocol: String,
    pub embodiment: String,
    pub succeeded: bool,
    pub reason: Option<String>,
    pub nodes: Vec<NodeResult>,
    /// Robot time from the first start to the last end.
    pub makespan_s: f64,
    pub predicted_makespan_s: f64,
    pub critical_path: Vec<String>,
    pub makespan_over_critical_path: f64,
    /// Running every node one after another (predicted).
    pub serial_s: f64,
    pub wall_s: f64,
    pub time_scale: f64,
    /// Wall time from the failure (node or agent loss) being seen to every agent told to stop.
    pub abort_ms: Option<f64>,
}

enum Done {
    Node(usize, Result<(), String>),
}

type Routes = Arc<Mutex<HashMap<String, mpsc::UnboundedSender<AgentEvent>>>>;

fn hands_of(p: &Protocol) -> BTreeSet<String> {
    p.nodes
        .iter()
        .flat_map(|n| n.holds.iter())
        .filter_map(|r| r.strip_prefix("hand:").map(str::to_string))
        .collect()
}

/// Waits until every hand's liveliness token is seen.
pub async fn discover(
    session: &Session,
    hands: &BTreeSet<String>,
    timeout: Duration,
) -> Result<(), String> {
    let t0 = Instant::now();
    let mut missing: BTreeSet<String> = hands.clone();
    while !missing.is_empty() {
        let replies = session
            .liveliness()
            .get(protocol::ALL_HANDS_ALIVE)
            .timeout(Duration::from_millis(300))
            .await
            .map_err(|e| e.to_string())?;
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                let k = s.key_expr().as_str();
                missing.retain(|h| protocol::hand_alive(h) != k);
            }
        }
        if missing.is_empty() {
            break;
        }
        if t0.elapsed() > timeout {
            return Err(format!(
                "agent(s) not found after {:.1} s: {}",
                timeout.as_secs_f64(),
                missing.into_iter().collect::<Vec<_>>().join(", ")
            ));
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Ok(())
}

/// Sends one command and returns the agent's reply.
pub async fn command(
    session: &Session,
    hand: &str,
    msg: &ToAgent,
    timeout: Duration,
) -> Result<FromAgent, String> {
    let replies = session
        .get(protocol::hand_cmd(hand))
        .payload(protocol::encode(msg))
        .timeout(timeout)
        .await
        .map_err(|e| e.to_string())?;
    match replies.recv_async().await {
        Ok(r) => match r.result() {
            Ok(s) => {
                protocol::decode::<FromAgent>(&s.payload().to_bytes()).map_err(|e| e.to_string())
            }
            Err(e) => Err(format!(
                "agent `{hand}` replied with an error: {}",
                e.payload().try_to_string().unwrap_or_default()
            )),
        },
        Err(_) => Err(format!(
            "agent `{hand}` did not answer within {:.1} s",
            timeout.as_secs_f64()
        )),
    }
}

struct Exec {
    session: Session,
    proto: Arc<Protocol>,
    record: Arc<Record>,
    routes: Routes,
    arms: Arc<tokio::sync::Mutex<BTreeMap<String, SimArm>>>,
    start: Instant,
    scale: f64,
    run: String,
    live: bool,
    token: Option<String>,
}

impl Exec {
    fn robot_now(&self) -> f64 {
        self.start.elapsed().as_secs_f64() * self.scale
    }

    fn say(&self, msg: String) {
        if self.live {
            println!("[{:>7.2} s] {msg}", self.robot_now());
        }
    }

    async fn run_node(self: Arc<Self>, i: usize, attempt: u32) -> Result<(), String> {
        let node = &self.proto.nodes[i];
        match &node.action {
            Action::Wait { seconds } => {
                tokio::time::sleep(Duration::from_secs_f64(seconds / self.scale)).await;
                Ok(())
            }
            Action::Arm { .. } | Action::Pair { .. } => {
                // Every arm of the node moves at once; the node ends when the last arrives.
                let mut longest: f64 = 0.0;
                let mut plans = vec![];
                for (arm, targets) in &node.arm_targets {
                    plans.push((arm.clone(), targets.clone()));
                }
                let mut arms = self.arms.lock().await;
                for (arm, targets) in &plans {
                    let a = arms
                        .get_mut(arm)
                        .ok_or_else(|| format!("no simulated arm `{arm}`"))?;
                    let mut t = self.robot_now();
                    let mut total = 0.0;
                    for q in targets {
                        // Segments run back to back: start each when the last ends.
                        while !a.state(t).settled {
                            t += 0.001;
                        }
                        let d = a.move_to(q, t).map_err(|e| e.to_string())?;
                        t += d;
                        total += d;
                    }
                    longest = longest.max(total);
                }
                drop(arms);
                self.record.log(
                    "arm_motion",
                    &serde_json::json!({"node": node.id, "robot_s": longest}),
                );
                tokio::time::sleep(Duration::from_secs_f64(longest / self.scale)).await;
                Ok(())
            }
            Action::Release { hand } => {
                let cmd = Command::Release {
                    gripper: "both".into(),
                };
                self.command_and_wait(i, attempt, hand, cmd).await
            }
            Action::Hand { hand, request } => {
                let cmd = Command::RunProcedure(request.clone());
                self.command_and_wait(i, attempt, hand, cmd).await
            }
        }
    }

    /// Sends node `i`'s command to `hand` and follows its events to the verdict.
    async fn command_and_wait(
        &self,
        i: usize,
        attempt: u32,
        hand: &str,
        cmd: Command,
    ) -> Result<(), String> {
        let node = &self.proto.nodes[i];
        let id = format!("{}/{}/{attempt}", self.run, node.id);
        let (tx, mut rx) = mpsc::unbounded_channel();
        self.routes.lock().unwrap().insert(id.clone(), tx);
        let msg = ToAgent {
            version: VERSION,
            id,
            run: Some(self.run.clone()),
            token: self.token.clone(),
            command: cmd,
        };
        self.record.log(
            "command",
            &serde_json::json!({"hand": hand, "message": msg}),
        );
        let reply = command(&self.session, hand, &msg, Duration::from_secs(5)).await?;
        self.record.log("reply", &reply);
        if !reply.ok {
            return Err(format!(
                "agent `{hand}` refused: {}",
                reply.error.unwrap_or_default()
            ));
        }
        while let Some(ev) = rx.recv().await {
            match ev.event {
                Event::Measurement { name, value } => {
                    self.say(format!("        {:<16} {name} = {value:.2} mm", node.id))
                }
                Event::Finished {
                    success, reasons, ..
                } => {
                    return match success {
                        Some(true) | None => Ok(()),
                        Some(false) => Err(format!(
                            "the simulated world says no: {}",
                            reasons.join("; ")
                        )),
                    };
                }
                Event::Failed { reason } => return Err(reason),
                Event::Stopped { reason } => return Err(format!("stopped: {reason}")),
                _ => {}
            }
        }
        Err("event stream ended".into())
    }
}

/// Runs `proto` to its end. The summary says whether every node succeeded.
pub async fn execute(
    session: &Session,
    proto: Protocol,
    emb: &Embodiment,
    record: Arc<Record>,
    opts: &RunOptions,
) -> Summary {
    let t_wall = Instant::now();
    let proto = Arc::new(proto);
    let n = proto.nodes.len();
    let hands = hands_of(&proto);
    let mut results: Vec<NodeResult> = proto
        .nodes
        .iter()
        .enumerate()
        .map(|(i, nd)| NodeResult {
            id: nd.id.clone(),
            status: "not-run".into(),
            start_s: None,
            end_s: None,
            predicted_start_s: proto.predicted_start[i],
            predicted_s: nd.predicted_s,
            attempts: 0,
            reason: None,
        })
        .collect();
    let mut fail: Option<String> = None;
    let mut abort_ms = None;

    let token = session
        .liveliness()
        .declare_token(protocol::orchestrator_alive(&opts.run_id))
        .await;
    if let Err(e) = &token {
        fail = Some(format!("zenoh: {e}"));
    }
    if fail.is_none() {
        if let Err(e) = discover(session, &hands, opts.discovery_timeout).await {
            fail = Some(e);
        }
    }
    // Events, routed to the node that caused them.
    let routes: Routes = Arc::new(Mutex::new(HashMap::new()));
    let events = session
        .declare_subscriber(format!("{}/hand/*/event", protocol::ROOT))
        .await;
    let (lost_tx, mut lost_rx) = mpsc::unbounded_channel::<String>();
    let watch = session
        .liveliness()
        .declare_subscriber(protocol::ALL_HANDS_ALIVE)
        .await;
    let mut bg = JoinSet::new();
    match (events, watch) {
        (Ok(events), Ok(watch)) => {
            let (routes, rec) = (routes.clone(), record.clone());
            bg.spawn(async move {
                let record = rec;
                while let Ok(s) = events.recv_async().await {
                    match protocol::decode::<AgentEvent>(&s.payload().to_bytes()) {
                        Ok(ev) => {
                            record.log("event", &ev);
                            let tx = ev
                                .id
                                .as_ref()
                                .and_then(|id| routes.lock().unwrap().get(id).cloned());
                            if let Some(tx) = tx {
                                let _ = tx.send(ev);
                            }
                        }
                        Err(e) => tracing::warn!("dropped an event on {}: {e}", s.key_expr()),
                    }
                }
            });
            let record = record.clone();
            bg.spawn(async move {
                while let Ok(s) = watch.recv_async().await {
                    if s.kind() == SampleKind::Delete {
                        let k = s.key_expr().as_str().to_string();
                        record.log("agent_lost", &k);
                        let hand = k
                            .trim_start_matches(&format!("{}/hand/", protocol::ROOT))
                            .trim_end_matches("/alive")
                            .to_string();
                        let _ = lost_tx.send(hand);
                    }
                }
            });
        }
        (Err(e), _) | (_, Err(e)) => fail = fail.or(Some(format!("zenoh: {e}"))),
    }
    // Each agent's state changes (activity, object held, fault) go into the record too.
    if let Ok(states) = session
        .declare_subscriber(format!("{}/hand/*/state", protocol::ROOT))
        .await
    {
        let record = record.clone();
        bg.spawn(async move {
            let mut last: HashMap<String, (String, Option<String>, Option<String>)> =
                HashMap::new();
            while let Ok(s) = states.recv_async().await {
                let Ok(st) =
                    protocol::decode::<tasks::protocol::AgentState>(&s.payload().to_bytes())
                else {
                    continue;
                };
                let now = (st.activity.clone(), st.holding.clone(), st.fault.clone());
                if last.get(&st.hand) != Some(&now) {
                    record.log("agent_state", &st);
                    last.insert(st.hand.clone(), now);
                }
            }
        });
    }
    let arms: BTreeMap<String, SimArm> = emb
        .arms
        .iter()
        .map(|a| (a.name.clone(), SimArm::new(a.clone())))
        .collect();
    let exec = Arc::new(Exec {
        session: session.clone(),
        proto: proto.clone(),
        record: record.clone(),
        routes,
        arms: Arc::new(tokio::sync::Mutex::new(arms)),
        start: Instant::now(),
        scale: opts.time_scale,
        run: opts.run_id.clone(),
        live: opts.live,
        token: opts.token.clone(),
    });
    record.log("run_started", &serde_json::json!({"run": opts.run_id, "protocol": proto.name, "embodiment": emb.name, "predicted_makespan_s": proto.predicted_makespan_s, "critical_path": proto.critical_path}));

    let by_id: HashMap<&str, usize> = proto
        .nodes
        .iter()
        .enumerate()
        .map(|(i, nd)| (nd.id.as_str(), i))
        .collect();
    let mut running: JoinSet<Done> = JoinSet::new();
    let mut state = vec![0u8; n]; // 0 pending, 1 running, 2 done, 3 failed, 4 cancelled
    let mut attempts = vec![0u32; n];
    let mut lost: BTreeSet<String> = BTreeSet::new();
    while fail.is_none() {
        // Dispatch every ready node.
        for i in 0..n {
            let ready = state[i] == 0
                && proto.nodes[i]
                    .after
                    .iter()
                    .all(|d| state[by_id[d.as_str()]] == 2);
            if ready {
                state[i] = 1;
                attempts[i] += 1;
                results[i].attempts = attempts[i];
                if results[i].start_s.is_none() {
                    results[i].start_s = Some(exec.robot_now());
                }
                exec.say(format!(
                    "start  {:<16} {}",
                    proto.nodes[i].id,
                    describe(&proto.nodes[i].action)
                ));
                record.log(
                    "node_started",
                    &serde_json::json!({"node": proto.nodes[i].id, "attempt": attempts[i]}),
                );
                let (e, a) = (exec.clone(), attempts[i]);
                running.spawn(async move { Done::Node(i, e.run_node(i, a).await) });
            }
        }
        if state.iter().all(|s| *s == 2) {
            break;
        }
        if running.is_empty() {
            fail = Some("nothing can run: a dependency failed".into());
            break;
        }
        tokio::select! {
            done = running.join_next() => {
                let Some(Ok(Done::Node(i, r))) = done else { continue };
                let id = proto.nodes[i].id.clone();
                match r {
                    Ok(()) => {
                        state[i] = 2;
                        results[i].status = "succeeded".into();
                        results[i].end_s = Some(exec.robot_now());
                        let d = results[i].end_s.unwrap() - results[i].start_s.unwrap_or(0.0);
                        exec.say(format!("done   {id:<16} {d:.1} s (predicted {:.1} s)", proto.nodes[i].predicted_s));
                        record.log("node_succeeded", &serde_json::json!({"node": id}));
                    }
                    Err(why) if attempts[i] <= proto.nodes[i].retries => {
                        exec.say(format!("retry  {id:<16} {why}"));
                        record.log("node_retry", &serde_json::json!({"node": id, "reason": why}));
                        state[i] = 0;
                    }
                    Err(why) => {
                        state[i] = 3;
                        results[i].status = "failed".into();
                        results[i].end_s = Some(exec.robot_now());
                        results[i].reason = Some(why.clone());
                        exec.say(format!("FAILED {id:<16} {why}"));
                        record.log("node_failed", &serde_json::json!({"node": id, "reason": why}));
                        fail = Some(format!("node `{id}` failed: {why}"));
                    }
                }
            }
            Some(hand) = lost_rx.recv() => {
                if hands.contains(&hand) {
                    lost.insert(hand.clone());
                    fail = Some(format!("agent `{hand}` lost"));
                    let hit: Vec<usize> = (0..n).filter(|&i| state[i] == 1 && proto.nodes[i].holds.contains(&format!("hand:{hand}"))).collect();
                    for i in hit {
                        state[i] = 3;
                        results[i].status = "failed".into();
                        results[i].end_s = Some(exec.robot_now());
                        results[i].reason = Some(format!("agent `{hand}` lost"));
                    }
                    exec.say(format!("LOST   agent `{hand}`"));
                }
            }
        }
    }
    if let Some(why) = &fail {
        // Abort: abandon running nodes, tell every remaining agent to stop (grasps kept).
        let t_abort = Instant::now();
        running.abort_all();
        for i in 0..n {
            match state[i] {
                1 => {
                    results[i].status = "failed".into();
                    results[i].end_s = Some(exec.robot_now());
                    results[i]
                        .reason
                        .get_or_insert_with(|| format!("aborted: {why}"));
                }
                0 => {
                    results[i].status = "cancelled".into();
                    results[i].reason = Some(format!("not started: {why}"));
                }
                _ => {}
            }
        }
        let mut stops = JoinSet::new();
        for h in hands.iter().filter(|h| !lost.contains(*h)) {
            let (s, h) = (session.clone(), h.clone());
            let msg = ToAgent {
                version: VERSION,
                id: format!("{}/stop", opts.run_id),
                run: Some(opts.run_id.clone()),
                token: opts.token.clone(),
                command: Command::Stop,
            };
            stops.spawn(async move {
                (
                    h.clone(),
                    command(&s, &h, &msg, Duration::from_secs(2)).await,
                )
            });
        }
        while let Some(Ok((h, r))) = stops.join_next().await {
            record.log(
                "stop_sent",
                &serde_json::json!({"hand": h, "ok": r.is_ok(), "error": r.err()}),
            );
        }
        abort_ms = Some(t_abort.elapsed().as_secs_f64() * 1000.0);
        exec.say(format!(
            "run failed: {why}; every remaining hand told to hold"
        ));
    }
    bg.abort_all();
    drop(token);
    let starts = results
        .iter()
        .filter_map(|r| r.start_s)
        .fold(f64::INFINITY, f64::min);
    let ends = results.iter().filter_map(|r| r.end_s).fold(0.0, f64::max);
    let makespan = if starts.is_finite() {
        ends - starts
    } else {
        0.0
    };
    let summary = Summary {
        run: opts.run_id.clone(),
        protocol: proto.name.clone(),
        embodiment: emb.name.clone(),
        succeeded: fail.is_none(),
        reason: fail,
        nodes: results,
        makespan_s: makespan,
        predicted_makespan_s: proto.predicted_makespan_s,
        critical_path: proto.critical_path.clone(),
        makespan_over_critical_path: makespan / proto.predicted_makespan_s.max(1e-9),
        serial_s: proto.serial_s,
        wall_s: t_wall.elapsed().as_secs_f64(),
        time_scale: opts.time_scale,
        abort_ms,
    };
    record.log("run_ended", &summary);
    let _ = record.summary(&summary);
    summary
}

pub fn describe(a: &Action) -> String {
    match a {
        Action::Hand { hand, request: r } => format!(
            "hand {hand}: {}{}{}",
            r.procedure
                .as_ref()
                .map(|p| format!("{p} on "))
                .unwrap_or_default(),
            r.object,
            if r.reverse { " (reverse)" } else { "" }
        ),
        Action::Arm { arm, object, to } => format!("arm {arm}: {to} of {object}"),
        Action::Pair { pair } => format!("both arms: {pair}"),
        Action::Wait { seconds } => format!("wait {seconds} s"),
        Action::Release { hand } => format!("hand {hand}: release (put the object back)"),
    }
}
