//! The zenoh side of one agent process, as `agent_runtime::peer` does it, over the simulated
//! network instead of zenoh: the static checks of each command ([`screen`]), the mailbox into
//! the control thread, the
//! event numbering and bounded log, and the replies. One generic shell for both bodies.

use std::collections::BTreeSet;
use std::sync::mpsc::{Receiver, Sender};

use agent_runtime::actor::{Answer, Msg, Out};
use agent_runtime::peer::{not_live, screen, unknown_run, Screened};
use agent_runtime::supervisor::{AgentCommand, Class};
use agent_runtime::wire::Wire;
use protocol::{self, EStop, Heartbeat};

/// A body's own check of a command (limits, objects).
pub type Check<C> = Box<dyn Fn(&C) -> Option<String> + Send + Sync>;

/// A reply leaving an agent.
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

/// What the simulator learns from one step of an agent.
pub struct Said<W: Wire> {
    pub states: Vec<W::State>,
    /// Each event with its `seq`.
    pub events: Vec<(u64, W::Event)>,
    pub replies: Vec<Reply>,
    /// The process ended (whether it was an error, and why).
    pub ended: Option<(bool, String)>,
}

/// What a packet for the agent asks of the simulator.
#[derive(Debug, Default)]
pub struct Handled {
    pub reply: Option<Reply>,
    /// An e-stop went into the mailbox at this place.
    pub estop_at: Option<u64>,
}

struct Pending<S> {
    qid: u64,
    class: Class,
    id: String,
    mpos: u64,
    rx: tokio::sync::oneshot::Receiver<Answer<S>>,
}

pub struct Shell<W: Wire> {
    pub name: String,
    token: protocol::secret::Secret,
    check: Check<W::Command>,
    mbox: Sender<Msg<W::Command, W::State>>,
    out: Receiver<Out<W::State>>,
    pending: Vec<Pending<W::State>>,
    pub latest: W::State,
    seq: u64,
    log: agent_runtime::log::Log<W::Event>,
    /// Messages put in the mailbox so far.
    pub mseq: u64,
    /// Runs seen live (as the zenoh side's `LiveRuns`).
    live: BTreeSet<String>,
    /// The e-stop latch as its latch file keeps it (`--state-dir`): what a restart finds.
    pub latch: Option<String>,
}

impl<W: Wire> Shell<W> {
    pub fn new(
        name: &str,
        token: &protocol::secret::Secret,
        check: Check<W::Command>,
        mbox: Sender<Msg<W::Command, W::State>>,
        out: Receiver<Out<W::State>>,
        initial: W::State,
    ) -> Shell<W> {
        Shell {
            name: name.to_string(),
            token: token.clone(),
            check,
            mbox,
            out,
            pending: vec![],
            latest: initial,
            seq: 0,
            log: Default::default(),
            mseq: 0,
            live: BTreeSet::new(),
            latch: None,
        }
    }

    /// The latch its latch file held when the process started.
    pub fn keeping(mut self, latch: Option<String>) -> Shell<W> {
        self.latch = latch;
        self
    }

    /// What the control thread said since the last call (at virtual time `now`).
    pub fn collect(&mut self, now_s: f64) -> Said<W> {
        let mut said = Said {
            states: vec![],
            events: vec![],
            replies: vec![],
            ended: None,
        };
        while let Ok(o) = self.out.try_recv() {
            match o {
                Out::State(s) => {
                    let mut s = *s;
                    W::set_event_seq(&mut s, self.seq);
                    self.latest = s.clone();
                    said.states.push(s);
                }
                Out::Event { id, event } => {
                    self.seq += 1;
                    let t_s = W::view(&self.latest).0;
                    let ev = W::event(&self.name, t_s, self.seq, id, event, now_s);
                    self.log.push(self.seq, ev.clone());
                    said.events.push((self.seq, ev));
                }
                Out::Ended { fatal, why } => said.ended = Some((fatal, why)),
                Out::Latch(l) => self.latch = l,
            }
        }
        let mut still = vec![];
        for mut p in std::mem::take(&mut self.pending) {
            match p.rx.try_recv() {
                Ok(a) => {
                    let ok = a.result.is_ok();
                    let r = W::reply(&self.name, &p.id, a.result, Some(a.state));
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
        said
    }

    fn put(&mut self, m: Msg<W::Command, W::State>) -> Option<u64> {
        self.mbox.send(m).ok()?;
        self.mseq += 1;
        Some(self.mseq)
    }

    fn refusal(
        &self,
        qid: u64,
        id: String,
        why: String,
        state: Option<W::State>,
        class: Class,
    ) -> Reply {
        Reply {
            qid,
            bytes: protocol::encode(&W::reply(&self.name, &id, Err(why), state)),
            class,
            id,
            ok: false,
            mpos: 0,
        }
    }

    /// A command's bytes arrived: refused here, answered at once, or given to the thread
    /// (answered from a later step). `run_live`: whether a run's orchestrator liveliness is
    /// there (the zenoh side asks the network).
    pub fn command(
        &mut self,
        qid: u64,
        bytes: &[u8],
        run_live: &dyn Fn(&str) -> bool,
    ) -> Option<Reply> {
        match screen::<W>(bytes, Some(&self.token), &*self.check, &self.latest) {
            Screened::Refused { id, why, state } => {
                Some(self.refusal(qid, id, why, state, Class::Status))
            }
            Screened::Status { id, state } => Some(Reply {
                qid,
                bytes: protocol::encode(&W::reply(&self.name, &id, Ok(()), Some(state))),
                class: Class::Status,
                id,
                ok: true,
                mpos: 0,
            }),
            Screened::ToActor(msg) => {
                let class = msg.command.class();
                if let Some(run) = unknown_run(&msg, &self.live).map(str::to_string) {
                    if !run_live(&run) {
                        return Some(self.refusal(qid, msg.id, not_live(&run), None, class));
                    }
                    self.live.insert(run);
                }
                let (tx, rx) = tokio::sync::oneshot::channel();
                let id = msg.id.clone();
                let mpos = self.put(Msg::Command { msg, reply: tx })?;
                self.pending.push(Pending {
                    qid,
                    class,
                    id,
                    mpos,
                    rx,
                });
                None
            }
        }
    }

    pub fn heartbeat(&mut self, bytes: &[u8]) {
        if let Ok(hb) = protocol::decode::<Heartbeat>(bytes) {
            self.put(Msg::Heartbeat(hb));
        }
    }

    /// An e-stop's bytes arrived; its mailbox position if it was one.
    pub fn estop(&mut self, bytes: &[u8]) -> Option<u64> {
        let e = protocol::decode::<EStop>(bytes).ok()?;
        self.put(Msg::EStop(e))
    }

    pub fn run_gone(&mut self, run: &str) {
        self.live.remove(run);
        self.put(Msg::RunGone(run.to_string()));
    }

    /// Its event log after `since`.
    pub fn events(&self, since: u64) -> Vec<u8> {
        protocol::encode(&W::log(&self.name, self.log.since(since)))
    }
}

/// What the simulator asks of any agent's shell (a hand's or an arm's), object-safe.
pub trait AgentShell {
    fn command(&mut self, qid: u64, bytes: &[u8], run_live: &dyn Fn(&str) -> bool)
        -> Option<Reply>;
    fn heartbeat(&mut self, bytes: &[u8]);
    fn estop(&mut self, bytes: &[u8]) -> Option<u64>;
    fn run_gone(&mut self, run: &str);
    fn events(&self, since: u64) -> Vec<u8>;
    fn mseq(&self) -> u64;
}

impl<W: Wire> AgentShell for Shell<W> {
    fn command(
        &mut self,
        qid: u64,
        bytes: &[u8],
        run_live: &dyn Fn(&str) -> bool,
    ) -> Option<Reply> {
        Shell::command(self, qid, bytes, run_live)
    }
    fn heartbeat(&mut self, bytes: &[u8]) {
        Shell::heartbeat(self, bytes)
    }
    fn estop(&mut self, bytes: &[u8]) -> Option<u64> {
        Shell::estop(self, bytes)
    }
    fn run_gone(&mut self, run: &str) {
        Shell::run_gone(self, run)
    }
    fn events(&self, since: u64) -> Vec<u8> {
        Shell::events(self, since)
    }
    fn mseq(&self) -> u64 {
        self.mseq
    }
}
