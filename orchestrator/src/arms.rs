//! The run's arms as the orchestrator reaches them: arm agents over zenoh, each on its own
//! computer (or, for a deployment that names none, simulated arm agents served on this
//! process's session). The orchestrator plans (IK, sweeps, timing) and sends each motion as a
//! timed trajectory; the agents move, and the bench world follows what they report.
//!
//! An arm's event is believed only from the arm it was sent to: its key's arm, its body's arm
//! and the arm the run sent the command id to must agree, and the id carries the run's nonce.
//! A state whose body names another arm than its key is refused and counted.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use agent_runtime::client::CommandError;
use agent_runtime::sub::{Decoded, Drops};
use agent_runtime::wire::ArmWire;
use protocol::arm::{self, ArmCommand, ArmEvent, ArmState, FromArm, ToArm};
use tokio::sync::mpsc;
use zenoh::Session;

use crate::record::Record;

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Who gets an arm command's events: the arm it went to, and the node waiting for them.
type ArmRoutes = Arc<Mutex<HashMap<String, (String, mpsc::UnboundedSender<ArmEvent>)>>>;

/// The arms of one run.
pub struct Arms {
    session: Session,
    states: Arc<Mutex<BTreeMap<String, ArmState>>>,
    routes: ArmRoutes,
    /// States and events refused (a body that names another arm than its key, an event for
    /// an id this run did not send to that arm).
    pub refused: Arc<AtomicU64>,
    /// Which arm events the record has (from each arm's baseline at readiness), as the hands'
    /// books: the end of the run fetches what is missing from the arms' logs.
    seqs: Arc<Mutex<crate::seqs::Seqs>>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Drop for Arms {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// Why an arm motion did not arrive (an e-stop it stopped for is typed).
pub type MotionError = crate::scheduler::NodeError;

impl Arms {
    /// Subscribes to every arm's state and events.
    pub async fn start(session: &Session, record: Arc<Record>) -> Result<Arms, zenoh::Error> {
        let states: Arc<Mutex<BTreeMap<String, ArmState>>> = Arc::default();
        let routes: ArmRoutes = Arc::default();
        let refused = Arc::new(AtomicU64::new(0));
        let seqs: Arc<Mutex<crate::seqs::Seqs>> = Arc::default();
        // Whatever is not taken counts as refused (and is logged, the first few times).
        let counted = |what: &'static str| {
            let refused = refused.clone();
            Drops::with_sink(
                what,
                Box::new(move |_, _| {
                    refused.fetch_add(1, Ordering::Relaxed);
                }),
            )
        };
        let st =
            Decoded::<ArmState>::declare(session, arm::ALL_ARM_STATES, counted("an arm state"))
                .await?;
        let ev =
            Decoded::<ArmEvent>::declare(session, arm::ALL_ARM_EVENTS, counted("an arm event"))
                .await?;
        let mut tasks = vec![];
        {
            let (states, seqs) = (states.clone(), seqs.clone());
            tasks.push(tokio::spawn(async move {
                while let Some((key, a)) = st.recv().await {
                    if arm::arm_of_key(&key, "state") == Some(a.arm.as_str()) {
                        lock(&seqs).advertise(&a.arm, a.event_seq);
                        lock(&states).insert(a.arm.clone(), a);
                    } else {
                        st.drops()
                            .note(&key, &format!("it names arm `{}`, not its key's", a.arm));
                    }
                }
            }));
        }
        {
            let (routes, seqs) = (routes.clone(), seqs.clone());
            tasks.push(tokio::spawn(async move {
                while let Some((key, e)) = ev.recv().await {
                    let key = key.as_str();
                    let key_arm = arm::arm_of_key(key, "event");
                    if key_arm != Some(e.arm.as_str()) {
                        let why = "its body names another arm than its key";
                        ev.drops().note(key, why);
                        record.log(
                            "refused_event",
                            &serde_json::json!({"key": key, "event": e, "why": why}),
                        );
                        continue;
                    }
                    // Once each (a duplicate, or one fetched already, is not new).
                    if !lock(&seqs).observe(&e.arm, e.seq) {
                        continue;
                    }
                    let to = e
                        .id
                        .as_ref()
                        .and_then(|id| lock(&routes).get(id).cloned());
                    match to {
                        Some((sent_to, tx))
                            if key_arm == Some(e.arm.as_str()) && sent_to == e.arm =>
                        {
                            record.log("arm_event", &e);
                            let _ = tx.send(e);
                        }
                        Some(_) => {
                            ev.drops().note(key, "not from the arm the command went to");
                            record.log(
                                "refused_event",
                                &serde_json::json!({"key": key, "event": e, "why": "not from the arm the command went to"}),
                            );
                        }
                        // Another run's, or no command's (a stop, a reset): recorded as seen.
                        None => record.log("arm_event", &e),
                    }
                }
            }));
        }
        Ok(Arms {
            session: session.clone(),
            states,
            routes,
            refused,
            seqs,
            tasks,
        })
    }

    /// Arms reached through nothing (a run that failed before it could subscribe).
    pub fn none(session: &Session) -> Arms {
        Arms {
            session: session.clone(),
            states: Arc::default(),
            routes: Arc::default(),
            seqs: Arc::default(),
            refused: Arc::default(),
            tasks: vec![],
        }
    }

    /// The arm's last reported state.
    pub fn latest(&self, arm: &str) -> Option<ArmState> {
        lock(&self.states).get(arm).cloned()
    }

    /// At the run's end: reads each arm's event log tail until it answered with nothing
    /// missing or `patience` ran out; returns the gaps left (named `arm:<name>`). Each event
    /// recovered goes into the record as `arm_event_recovered`.
    pub async fn finish(
        &self,
        arms: &BTreeSet<String>,
        record: &Record,
        patience: Duration,
    ) -> (Vec<crate::seqs::Gap>, usize) {
        let t0 = Instant::now();
        let mut todo: Vec<String> = arms.iter().cloned().collect();
        let mut unreachable: BTreeMap<String, String> = BTreeMap::new();
        let mut recovered = 0;
        loop {
            let mut left = vec![];
            for a in todo {
                let since = lock(&self.seqs).contiguous(&a);
                match self.fetch(&a, since).await {
                    Ok(log) => {
                        unreachable.remove(&a);
                        lock(&self.seqs).advertise(&a, log.last);
                        for e in log.events.into_iter().filter(|e| e.arm == a) {
                            if lock(&self.seqs).observe(&a, e.seq) {
                                record.log("arm_event_recovered", &e);
                                recovered += 1;
                            }
                        }
                        if !lock(&self.seqs).missing(&a).is_empty() {
                            left.push(a);
                        }
                    }
                    Err(e) => {
                        unreachable.insert(a.clone(), e.to_string());
                        left.push(a);
                    }
                }
            }
            todo = left;
            if todo.is_empty() || t0.elapsed() >= patience {
                break;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        let seqs = lock(&self.seqs);
        let mut gaps = seqs.gaps(|a| match unreachable.get(a) {
            Some(e) => format!("the arm agent's event log could not be read: {e}"),
            None => "dropped from the arm agent's bounded log".into(),
        });
        for a in &todo {
            if let (Some(e), false) = (unreachable.get(a), gaps.iter().any(|g| &g.hand == a)) {
                let after = seqs.contiguous(a);
                gaps.push(crate::seqs::Gap {
                    hand: a.clone(),
                    from_seq: after.saturating_add(1),
                    to_seq: u64::MAX,
                    why: format!("unknown: the arm agent's event log could not be read after seq {after}: {e}"),
                });
            }
        }
        for g in &mut gaps {
            g.hand = format!("arm:{}", g.hand);
        }
        (gaps, recovered)
    }

    async fn fetch(
        &self,
        arm: &str,
        since: u64,
    ) -> Result<protocol::arm::ArmEventLog, crate::fill::FetchError> {
        let key = arm::arm_key(arm, arm::ArmKey::Events);
        crate::fill::fetch_log(&self.session, &key, since).await
    }

    /// Sends one command to an arm agent.
    pub async fn command(
        &self,
        arm: &str,
        msg: &ToArm,
        timeout: Duration,
    ) -> Result<FromArm, CommandError> {
        agent_runtime::client::command::<ArmWire>(&self.session, arm, msg, timeout).await
    }

    /// Waits until every arm's agent is alive and ready, bounded by `timeout` from `t0`;
    /// returns what each said it is, for the record.
    pub async fn wait_ready(
        &self,
        arms: &BTreeSet<String>,
        msg: impl Fn() -> ToArm,
        t0: Instant,
        timeout: Duration,
        live: bool,
    ) -> Result<BTreeMap<String, serde_json::Value>, String> {
        let mut seen = BTreeMap::new();
        for a in arms {
            let mut said = None;
            loop {
                let why = match self.command(a, &msg(), Duration::from_secs(2)).await {
                    Ok(r) => match &r.state {
                        Some(s) if s.ready && self.latest(a).is_some() => {
                            lock(&self.seqs).baseline(a, s.event_seq);
                            seen.insert(
                                a.clone(),
                                serde_json::json!({
                                    "software": r.agent.as_ref().map(|x| &x.software),
                                    "backend": r.agent.as_ref().map(|x| &x.backend),
                                    "fingerprint": r.fingerprint,
                                }),
                            );
                            break;
                        }
                        Some(s) if s.ready => "no state seen yet".to_string(),
                        Some(s) => s.activity.to_string(),
                        None => r.error.unwrap_or_else(|| "no state".into()),
                    },
                    Err(e) => e.to_string(),
                };
                if t0.elapsed() > timeout {
                    return Err(format!(
                        "arm agent `{a}` not ready within {:.1} s: {why}",
                        timeout.as_secs_f64()
                    ));
                }
                if live && said.as_ref() != Some(&why) {
                    use std::io::Write;
                    let _ = writeln!(std::io::stdout(), "waiting for arm agent `{a}` ({why}) ...");
                    said = Some(why);
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        }
        Ok(seen)
    }

    /// Sends `msg` (a `follow` or `home`, id `msg.id`) to `arm` and waits for its end: the
    /// arm's state after it arrived (its joints as it reports them), or why it did not.
    pub async fn move_and_wait(
        &self,
        arm: &str,
        msg: ToArm,
        record: &Record,
        timeout: Duration,
    ) -> Result<ArmState, MotionError> {
        let (tx, mut rx) = mpsc::unbounded_channel();
        let id = msg.id.clone();
        lock(&self.routes).insert(id.clone(), (arm.to_string(), tx));
        let r = self.move_inner(arm, &msg, &mut rx, record, timeout).await;
        lock(&self.routes).remove(&id);
        r
    }

    async fn move_inner(
        &self,
        arm: &str,
        msg: &ToArm,
        rx: &mut mpsc::UnboundedReceiver<ArmEvent>,
        record: &Record,
        timeout: Duration,
    ) -> Result<ArmState, MotionError> {
        record.log(
            "arm_command",
            &serde_json::json!({"arm": arm, "message": redacted_summary(msg)}),
        );
        let reply = self
            .command(arm, msg, Duration::from_secs(5))
            .await
            .map_err(|e| format!("arm `{arm}`: {e}"))?;
        record.log(
            "arm_reply",
            &serde_json::json!({"arm": arm, "id": reply.id, "ok": reply.ok, "error": reply.error}),
        );
        if !reply.ok {
            return Err(MotionError::from(format!(
                "arm agent `{arm}` refused: {}",
                reply.error.unwrap_or_default()
            )));
        }
        let end = tokio::time::timeout(timeout, async {
            while let Some(e) = rx.recv().await {
                if let Some(end) = crate::verdict::arm_motion(arm, &e.event) {
                    return end.map(|()| e.t_s);
                }
            }
            Err(MotionError::from("the arm's event stream ended"))
        })
        .await
        .map_err(|_| {
            format!(
                "arm `{arm}`: no end of its motion within {:.1} s",
                timeout.as_secs_f64()
            )
        })??;
        // Where it arrived, as it reports it: the first state published after its end.
        let t0 = Instant::now();
        loop {
            if let Some(s) = self
                .latest(arm)
                .filter(|s| s.t_s >= end && s.command.as_deref() != Some(&msg.id))
            {
                return Ok(s);
            }
            if t0.elapsed() > Duration::from_secs(2) {
                return Err(MotionError::from(format!(
                    "arm `{arm}`: no state after its motion ended"
                )));
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    /// Sends `command` to every arm in `arms` at once; logs each reply.
    pub async fn to_all(
        &self,
        arms: &[String],
        what: &str,
        msg: impl Fn(&str) -> ToArm,
        record: &Record,
    ) {
        let sends = arms.iter().map(|a| {
            let m = msg(a);
            async move { (a, self.command(a, &m, Duration::from_secs(2)).await) }
        });
        for (a, r) in futures::future::join_all(sends).await {
            let (ok, error) = match &r {
                Ok(f) => (f.ok, f.error.clone()),
                Err(e) => (false, Some(e.to_string())),
            };
            record.log(
                &format!("{what}_sent"),
                &serde_json::json!({"arm": a, "ok": ok, "error": error}),
            );
        }
    }
}

/// An arm command as the record keeps it: no token or secret, and a trajectory by its size
/// (the waypoints are the plan's, in the record already as the node's targets).
fn redacted_summary(msg: &ToArm) -> serde_json::Value {
    let r = msg.redacted();
    match &r.command {
        ArmCommand::Follow { trajectory } => serde_json::json!({
            "id": r.id, "run": r.run, "token": r.token, "run_secret": r.run_secret,
            "command": {"kind": "follow", "waypoints": trajectory.waypoints.len(),
                        "duration_s": trajectory.waypoints.last().map(|w| w.t_s),
                        "from": trajectory.waypoints.first().map(|w| &w.q),
                        "to": trajectory.waypoints.last().map(|w| &w.q)},
        }),
        _ => serde_json::to_value(&r).unwrap_or_default(),
    }
}
