//! What reaches a run from outside its node tasks, turned into [`Outside`] requests for the
//! scheduler or into the record: agent events (through the [`Gate`], checked in to the books),
//! liveliness losses, run-control requests (judged by [`crate::control::judge`]), e-stops, a
//! client's router going away, and the agents' state streams (the record's state lines, each
//! hand's pace, what the bench world's hands hold). Each is one task on the run's `JoinSet`.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use protocol::{self, AgentEvent, AgentState, EStop, RunAction, RunControl};
use tokio::sync::mpsc;
use tokio::task::JoinSet;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Session;

use super::node::{bench_holding, Exec, SharedBench};
use super::pace::Pace;
use super::{arm_agent_id, STATE_RECORD_HZ};
use crate::fill::{self, Shared};
use crate::gate::Gate;
use crate::record::Record;
use crate::scheduler::Input;
use agent_runtime::sub::{Decoded, Drops};

type Sub = zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<Sample>>;

/// Outside requests to the scheduler (run control, e-stop, loss).
pub(super) enum Outside {
    /// SIGINT or SIGTERM (see [`super::Interrupt`]).
    Interrupted(String),
    Control(RunControl),
    EStop(EStop),
    Lost(String),
    /// A client's router is gone: every agent is cut off.
    Cut(String),
}

/// What the watchers share with the run.
pub(super) struct Watch {
    pub(super) tx: mpsc::UnboundedSender<Outside>,
    pub(super) rx: mpsc::UnboundedReceiver<Outside>,
    pub(super) bg: JoinSet<()>,
    /// The state recorder, which outlives the run by a little (each hand's state after the
    /// end belongs in the record).
    pub(super) states: Option<tokio::task::JoinHandle<()>>,
    pub(super) activities: Arc<Mutex<HashMap<String, protocol::Activity>>>,
    /// Each hand's pace: its clock against this computer's, and its control tick's jitter.
    pub(super) paces: Arc<Mutex<std::collections::BTreeMap<String, Pace>>>,
    /// Set when an e-stop reaches this run: the record then waits for every hand's latch.
    pub(super) estopped: Arc<AtomicBool>,
    pub(super) refused_controls: Arc<AtomicUsize>,
}

impl Watch {
    pub(super) fn new(interrupt: super::Interrupt) -> Watch {
        let (tx, rx) = mpsc::unbounded_channel();
        let mut bg = JoinSet::new();
        let o = tx.clone();
        bg.spawn(async move {
            let why = interrupt.raised().await;
            let _ = o.send(Outside::Interrupted(why));
        });
        Watch {
            tx,
            rx,
            bg,
            states: None,
            activities: Arc::default(),
            paces: Arc::default(),
            estopped: Arc::default(),
            refused_controls: Arc::default(),
        }
    }

    /// Subscribes to everything the run listens to and starts one task for each.
    #[allow(clippy::too_many_arguments)]
    pub(super) async fn start(
        &mut self,
        session: &Session,
        run: &str,
        control_key: Option<protocol::secret::Secret>,
        client: bool,
        gate: Arc<Gate>,
        books: Shared,
        record: Arc<Record>,
        bench: SharedBench,
        arm_of: HashMap<String, String>,
    ) -> Result<(), zenoh::Error> {
        let events = Decoded::<AgentEvent>::declare(
            session,
            protocol::ALL_HAND_EVENTS,
            Drops::new("an agent event"),
        )
        .await?;
        let alive = session
            .liveliness()
            .declare_subscriber(protocol::ALL_HANDS_ALIVE)
            .await?;
        // A run-control request that does not decode is refused as one that does not judge.
        let control_drops = {
            let (rec, refused) = (record.clone(), self.refused_controls.clone());
            Drops::with_sink(
                "a run-control request",
                Box::new(move |key, why| {
                    refused.fetch_add(1, Ordering::Relaxed);
                    rec.log(
                        "refused_run_control",
                        &serde_json::json!({"key": key, "why": why}),
                    );
                }),
            )
        };
        let control =
            Decoded::<RunControl>::declare(session, &protocol::run_control_all(run), control_drops)
                .await?;
        let estop_drops = {
            let rec = record.clone();
            Drops::with_sink(
                "an e-stop message",
                Box::new(move |_, why| rec.log("refused_estop", &why)),
            )
        };
        let estop = Decoded::<EStop>::declare(session, protocol::ESTOP, estop_drops).await?;
        // The first refused states go into the record; all are counted.
        let state_drops = {
            let (rec, n) = (record.clone(), Arc::new(AtomicUsize::new(0)));
            Drops::with_sink(
                "an agent state",
                Box::new(move |key, why| {
                    if n.fetch_add(1, Ordering::Relaxed) < 20 {
                        rec.log(
                            "refused_state",
                            &serde_json::json!({"key": key, "why": why}),
                        );
                    }
                }),
            )
        };
        let states =
            Decoded::<AgentState>::declare(session, protocol::ALL_HAND_STATES, state_drops).await?;
        let arms_alive = session
            .liveliness()
            .declare_subscriber(protocol::arm::ALL_ARMS_ALIVE)
            .await?;
        self.bg.spawn(events_task(
            events,
            gate.clone(),
            books.clone(),
            record.clone(),
        ));
        self.bg
            .spawn(losses(alive, self.tx.clone(), record.clone(), |k| {
                crate::gate::hand_of_key(k, "alive").map(str::to_string)
            }));
        self.bg
            .spawn(losses(arms_alive, self.tx.clone(), record.clone(), |k| {
                protocol::arm::arm_of_key(k, "alive").map(arm_agent_id)
            }));
        self.bg.spawn(control_task(
            control,
            self.tx.clone(),
            record.clone(),
            run.to_string(),
            control_key,
        ));
        self.bg.spawn(estop_task(
            estop,
            self.tx.clone(),
            record.clone(),
            self.estopped.clone(),
        ));
        if client {
            self.bg.spawn(router_task(
                session.clone(),
                self.tx.clone(),
                record.clone(),
            ));
        }
        self.bg
            .spawn(fill::fill_loop(session.clone(), books.clone(), gate));
        self.states = Some(tokio::spawn(states_task(
            states,
            record,
            books,
            self.activities.clone(),
            self.paces.clone(),
            bench,
            arm_of,
        )));
        Ok(())
    }
}

/// Events, believed only from the hand that was commanded (the gate), checked in to the run's
/// books and routed to the node that caused them (live or fetched from an agent's log after a
/// gap).
async fn events_task(events: Decoded<AgentEvent>, g: Arc<Gate>, b: Shared, rec: Arc<Record>) {
    while let Some((key, ev)) = events.recv().await {
        let key_hand = crate::gate::hand_of_key(&key, "event").unwrap_or(&key);
        if g.admit(key_hand, &ev) && fill::check_in(&b, &rec, &ev, "event") {
            g.route(&ev);
        }
    }
}

/// Follows agents' liveliness tokens: a token gone is recorded and becomes
/// [`Outside::Lost`] of the agent `name_of` names for its key.
async fn losses(
    watch: Sub,
    out: mpsc::UnboundedSender<Outside>,
    rec: Arc<Record>,
    name_of: impl Fn(&str) -> Option<String>,
) {
    while let Ok(s) = watch.recv_async().await {
        if s.kind() == SampleKind::Delete {
            let k = s.key_expr().as_str();
            rec.log("agent_lost", &k);
            if let Some(a) = name_of(k) {
                let _ = out.send(Outside::Lost(a));
            }
        }
    }
}

/// Run-control requests: believed only if fresh and tagged under the deployment's key.
async fn control_task(
    control: Decoded<RunControl>,
    o: mpsc::UnboundedSender<Outside>,
    rec: Arc<Record>,
    run: String,
    key: Option<protocol::secret::Secret>,
) {
    let mut fresh = crate::control::Freshness::default();
    while let Some((k, c)) = control.recv().await {
        let now = hand_agent::agent::clock_s();
        match crate::control::judge(&run, &k, &c, key.as_ref(), now, &mut fresh) {
            Ok(()) => {
                rec.log("run_control", &c);
                let _ = o.send(Outside::Control(c));
            }
            // Counted, logged and recorded as refused_run_control by the subscriber's drops.
            Err(why) => {
                control.drops().note(&k, &why.to_string());
            }
        }
    }
}

async fn estop_task(
    estop: Decoded<EStop>,
    o: mpsc::UnboundedSender<Outside>,
    rec: Arc<Record>,
    flag: Arc<AtomicBool>,
) {
    while let Some((_, e)) = estop.recv().await {
        flag.store(true, Ordering::SeqCst);
        rec.log("estop", &e);
        let _ = o.send(Outside::EStop(e));
    }
}

/// A client reaches the agents only through its router: without one, every agent is cut off
/// (zenoh keeps their liveliness tokens until it reconnects).
async fn router_task(s: Session, o: mpsc::UnboundedSender<Outside>, rec: Arc<Record>) {
    loop {
        tokio::time::sleep(Duration::from_millis(50)).await;
        if s.info().routers_zid().await.next().is_none() {
            let why = "the router is unreachable: every agent is cut off".to_string();
            rec.log("router_lost", &why);
            let _ = o.send(Outside::Cut(why));
            return;
        }
    }
}

/// Each agent's state changes (activity, object held, fault) go into the record, and its state
/// stream at [`STATE_RECORD_HZ`] of hand time (the report's joint plots).
async fn states_task(
    states: Decoded<AgentState>,
    rec: Arc<Record>,
    b: Shared,
    acts: Arc<Mutex<HashMap<String, protocol::Activity>>>,
    paces: Arc<Mutex<std::collections::BTreeMap<String, Pace>>>,
    bench: SharedBench,
    arm_of: HashMap<String, String>,
) {
    type Key = (String, Option<String>, Option<String>);
    let mut last: HashMap<String, Key> = HashMap::new();
    let mut sampled: HashMap<String, f64> = HashMap::new();
    while let Some((key, st)) = states.recv().await {
        // A state is the hand's whose key it came on, or nobody's.
        if crate::gate::hand_of_key(&key, "state") != Some(st.hand.as_str()) {
            let why = format!("its body names hand `{}`, not its key's", st.hand);
            states.drops().note(&key, &why);
            continue;
        }
        fill::lock(&b).seqs.advertise(&st.hand, st.event_seq);
        paces
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .entry(st.hand.clone())
            .or_default()
            .see(Instant::now(), st.t_s, st.tick_jitter_ms);
        acts.lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(st.hand.clone(), st.activity);
        let now = (
            st.activity.to_string(),
            st.holding.clone(),
            st.fault.clone(),
        );
        if last.get(&st.hand) != Some(&now) {
            rec.log("agent_state", &st);
            let before = last.get(&st.hand).map(|k| &k.1);
            if let Some(arm) = arm_of.get(&st.hand) {
                if before != Some(&st.holding) {
                    bench_holding(&bench, &rec, arm, st.holding.as_deref());
                }
            }
            last.insert(st.hand.clone(), now);
            sampled.insert(st.hand.clone(), st.t_s);
        } else {
            let due = sampled
                .get(&st.hand)
                .is_none_or(|t| st.t_s - t >= 1.0 / STATE_RECORD_HZ - 1e-9 || st.t_s < *t);
            if due {
                rec.log("state", &st);
                sampled.insert(st.hand.clone(), st.t_s);
            }
        }
    }
}

pub(super) fn outside_input(o: Outside, exec: &Exec) -> Input {
    match o {
        Outside::Control(c) => {
            let by = c.by.clone().unwrap_or_else(|| "someone".into());
            let why = c
                .reason
                .clone()
                .unwrap_or_else(|| format!("{:?} by {by}", c.action));
            exec.say(format!("run control: {:?} by {by}", c.action));
            match c.action {
                RunAction::Pause => Input::Pause(why),
                RunAction::Resume => Input::Resume(why),
                RunAction::Abort => Input::Abort(format!("aborted by {by}: {why}")),
            }
        }
        Outside::Interrupted(why) => {
            exec.say(format!("INTERRUPTED ({why}): stopping, every hand holding"));
            Input::Abort(format!("interrupted: {why}"))
        }
        Outside::EStop(e) => {
            exec.say(format!("E-STOP: {}", e.reason));
            Input::EStop(e.reason)
        }
        Outside::Lost(h) => {
            exec.say(format!("LOST   agent `{h}`"));
            Input::AgentLost(h)
        }
        Outside::Cut(w) => {
            exec.say(format!("LOST   {w}"));
            Input::Abort(w)
        }
    }
}
