//! One hand agent's process in the simulation: the real control thread (the hand agent's actor,
//! its supervisor, procedure runner and simulated servos) on a [`Baton`], and around it what the
//! zenoh side of `hand-agent run` does: the static checks of each command
//! ([`agent_runtime::peer::screen`]), the event numbering and bounded event log, and the replies.
//! A crashed process is never resumed again; a restart is a new process on the same servos (the
//! same simulated bank, whose grip the crash did not change).

use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use agent_runtime::actor::{Answer, Msg, Out};
use agent_runtime::peer::{screen, Screened};
use agent_runtime::supervisor::{AgentCommand, Class, Settings};
use agent_runtime::wire::{HandWire, Wire};
use hand_agent::agent::actor::{ActorConfig, Built};
use hand_agent::clock::SimClock;
use hand_agent::sim::ServoBank;
use tasks::object::Library;
use tasks::protocol::{self, AgentEvent, AgentState, Command, EStop, Heartbeat};
use tasks::HandConfig;

use crate::baton::Baton;

/// What the simulator learns from one step of a hand.
#[derive(Debug, Default)]
pub struct Said {
    pub states: Vec<AgentState>,
    pub events: Vec<AgentEvent>,
    /// Replies to commands: (qid, reply bytes, the command's class and id, accepted).
    pub replies: Vec<Reply>,
    /// The process ended (why, and whether it was an error).
    pub ended: Option<(bool, String)>,
}

#[derive(Debug)]
pub struct Reply {
    pub qid: u64,
    pub bytes: Vec<u8>,
    pub class: Class,
    pub id: String,
    pub ok: bool,
    /// Its place in the agent's mailbox (what came before it was handled before it).
    pub mpos: u64,
}

struct Pending {
    qid: u64,
    class: Class,
    id: String,
    mpos: u64,
    rx: tokio::sync::oneshot::Receiver<Answer<AgentState>>,
}

/// One hand agent process.
pub struct HandProc {
    pub name: String,
    pub first_id: u8,
    pub bank: Arc<Mutex<ServoBank>>,
    cfg: HandConfig,
    lib: Library,
    token: tasks::secret::Secret,
    baton: Baton,
    mbox: Sender<Msg<Command, AgentState>>,
    out: Receiver<Out<AgentState>>,
    pending: Vec<Pending>,
    pub latest: AgentState,
    seq: u64,
    log: agent_runtime::log::Log<AgentEvent>,
    pub alive: bool,
    /// Messages put in the mailbox so far.
    pub mseq: u64,
    /// Runs seen live (as the zenoh side's `LiveRuns`).
    live: std::collections::BTreeSet<String>,
}

impl HandProc {
    /// Starts a hand agent process at virtual time `now` on `bank` (a restart passes the
    /// bank of the process it replaces).
    pub fn start(
        cfg: &HandConfig,
        lib: &Library,
        token: &tasks::secret::Secret,
        deadman: Duration,
        bank: Arc<Mutex<ServoBank>>,
        now: Duration,
        quantum: Duration,
    ) -> std::io::Result<HandProc> {
        let name = cfg.spec.name.clone();
        let (mtx, mrx) = channel();
        let (otx, orx) = channel();
        let clock = SimClock::new();
        clock.advance(now);
        let wall_clock = clock.clone();
        let ac = ActorConfig {
            cfg: cfg.clone(),
            lib: lib.clone(),
            settings: Settings {
                kind: "hand",
                name: name.clone(),
                deadman,
                estop_clear: Duration::from_millis(1000),
            },
            home_on_start: true,
            inject: None,
            wall: Box::new(move || hand_agent::clock::Clock::now(&wall_clock)),
        };
        let (c, b, sim) = (cfg.clone(), bank.clone(), clock.clone());
        let mailbox = (mtx.clone(), mrx);
        let baton = Baton::spawn(&name, clock, quantum, move |bc| {
            let build = move || -> anyhow::Result<Built> {
                let hand =
                    hand_agent::backend::connect_sim_clocked(&c, b.clone(), sim, Box::new(bc))?;
                Ok((hand, Some(b), Box::new(())))
            };
            hand_agent::agent::actor::run(ac, mailbox, otx, build);
        })?;
        Ok(HandProc {
            first_id: cfg.spec.first_id,
            latest: hand_agent::agent::initial_state(&name),
            name,
            bank,
            cfg: cfg.clone(),
            lib: lib.clone(),
            token: token.clone(),
            baton,
            mbox: mtx,
            out: orx,
            pending: vec![],
            seq: 0,
            log: Default::default(),
            alive: true,
            mseq: 0,
            live: Default::default(),
        })
    }

    /// When its control thread wants to run next (None: the process is gone).
    pub fn wake(&self) -> Option<Duration> {
        self.alive.then_some(self.baton.wake).flatten()
    }

    /// Runs its control thread at `now`, then collects what it said.
    pub fn step(&mut self, now: Duration, horizon: Option<Duration>) -> Said {
        self.baton.resume(now, horizon);
        let mut said = Said::default();
        while let Ok(o) = self.out.try_recv() {
            match o {
                Out::State(s) => {
                    let mut s = *s;
                    s.event_seq = self.seq;
                    self.latest = s.clone();
                    said.states.push(s);
                }
                Out::Event { id, event } => {
                    self.seq += 1;
                    let ev = HandWire::event(
                        &self.name,
                        self.latest.t_s,
                        self.seq,
                        id,
                        event,
                        now.as_secs_f64(),
                    );
                    self.log.push(self.seq, ev.clone());
                    said.events.push(ev);
                }
                Out::Ended { fatal, why } => said.ended = Some((fatal, why)),
            }
        }
        let mut still = vec![];
        for mut p in std::mem::take(&mut self.pending) {
            match p.rx.try_recv() {
                Ok(a) => {
                    let ok = a.result.is_ok();
                    let r = HandWire::reply(&self.name, &p.id, a.result, Some(a.state));
                    said.replies.push(Reply {
                        qid: p.qid,
                        bytes: protocol::encode(&r),
                        class: p.class,
                        id: p.id,
                        ok,
                        mpos: p.mpos,
                    });
                }
                Err(tokio::sync::oneshot::error::TryRecvError::Empty) => still.push(p),
                Err(_) => {}
            }
        }
        self.pending = still;
        if said.ended.is_some() || self.baton.wake.is_none() {
            self.alive = false;
        }
        said
    }

    /// A command's bytes arrived: refused here, answered at once, or given to the thread
    /// (answered from a later step).
    /// `run_live`: whether a run's orchestrator liveliness is there (the zenoh side asks).
    pub fn command(
        &mut self,
        qid: u64,
        bytes: &[u8],
        run_live: &dyn Fn(&str) -> bool,
    ) -> Option<Reply> {
        let (cfg, lib) = (&self.cfg, &self.lib);
        let check = |c: &Command| hand_agent::agent::static_check(cfg, lib, c);
        match screen::<HandWire>(bytes, Some(&self.token), &check, &self.latest) {
            Screened::Refused { id, why, state } => Some(Reply {
                qid,
                bytes: protocol::encode(&HandWire::reply(&self.name, &id, Err(why), state)),
                class: Class::Status,
                id,
                ok: false,
                mpos: 0,
            }),
            Screened::Status { id, state } => Some(Reply {
                qid,
                bytes: protocol::encode(&HandWire::reply(&self.name, &id, Ok(()), Some(state))),
                class: Class::Status,
                id,
                ok: true,
                mpos: 0,
            }),
            Screened::ToActor(msg) => {
                if let Some(run) =
                    agent_runtime::peer::unknown_run(&msg, &self.live).map(str::to_string)
                {
                    if !run_live(&run) {
                        let why = agent_runtime::peer::not_live(&run);
                        return Some(Reply {
                            qid,
                            bytes: protocol::encode(&HandWire::reply(
                                &self.name,
                                &msg.id,
                                Err(why),
                                None,
                            )),
                            class: msg.command.class(),
                            id: msg.id,
                            ok: false,
                            mpos: 0,
                        });
                    }
                    self.live.insert(run);
                }
                let (tx, rx) = tokio::sync::oneshot::channel();
                let (class, id) = (msg.command.class(), msg.id.clone());
                if self.mbox.send(Msg::Command { msg, reply: tx }).is_ok() {
                    self.mseq += 1;
                    let mpos = self.mseq;
                    self.pending.push(Pending {
                        qid,
                        class,
                        id,
                        mpos,
                        rx,
                    });
                }
                None
            }
        }
    }

    pub fn heartbeat(&mut self, bytes: &[u8]) {
        if let Ok(hb) = protocol::decode::<Heartbeat>(bytes) {
            if self.mbox.send(Msg::Heartbeat(hb)).is_ok() {
                self.mseq += 1;
            }
        }
    }

    /// An e-stop's bytes arrived; its mailbox position if it was one.
    pub fn estop(&mut self, bytes: &[u8]) -> Option<u64> {
        let e = protocol::decode::<EStop>(bytes).ok()?;
        self.mbox.send(Msg::EStop(e)).ok()?;
        self.mseq += 1;
        Some(self.mseq)
    }

    pub fn run_gone(&mut self, run: &str) {
        self.live.remove(run);
        if self.mbox.send(Msg::RunGone(run.to_string())).is_ok() {
            self.mseq += 1;
        }
    }

    /// Its event log after `since`.
    pub fn events(&self, since: u64) -> Vec<u8> {
        protocol::encode(&HandWire::log(&self.name, self.log.since(since)))
    }

    /// The process dies where it stands (its servos keep their last orders).
    pub fn crash(&mut self) {
        self.alive = false;
    }

    /// Ends the thread for good (the run is over, or the process crashed long ago).
    pub fn reap(&mut self) {
        self.alive = false;
        self.baton.kill();
    }
}
