//! One arm agent's process in the simulation: the real arm control loop ([`ArmControl`], its
//! supervisor and the simulated arm backend), ticked at its period on the virtual clock (it
//! needs no thread: its tick takes its clocks as arguments), with the zenoh side's static checks,
//! event numbering and log around it, as [`crate::hand::HandProc`] has for a hand.

use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use agent_runtime::actor::{Answer, Msg, Out};
use agent_runtime::peer::{screen, Screened};
use agent_runtime::supervisor::{AgentCommand, Settings};
use agent_runtime::wire::{ArmWire, Wire};
use arm_adapters::Arm;
use arm_agent::actor::{ArmControl, PERIOD};
use arm_agent::backend::SimArm;
use tasks::protocol::arm::{ArmCommand, ArmEvent, ArmState};
use tasks::protocol::{self, EStop, Heartbeat};

use crate::hand::Reply;

/// What one tick of an arm said.
#[derive(Debug, Default)]
pub struct ArmSaid {
    pub states: Vec<ArmState>,
    pub events: Vec<ArmEvent>,
    pub replies: Vec<Reply>,
    pub ended: Option<(bool, String)>,
}

struct Pending {
    qid: u64,
    class: agent_runtime::supervisor::Class,
    id: String,
    mpos: u64,
    rx: tokio::sync::oneshot::Receiver<Answer<ArmState>>,
}

pub struct ArmProc {
    pub name: String,
    arm: Arm,
    token: tasks::secret::Secret,
    control: ArmControl,
    time: Arc<Mutex<Duration>>,
    mbox: Sender<Msg<ArmCommand, ArmState>>,
    out: Receiver<Out<ArmState>>,
    pending: Vec<Pending>,
    pub latest: ArmState,
    seq: u64,
    log: agent_runtime::log::Log<ArmEvent>,
    pub next_tick: Duration,
    pub alive: bool,
    /// Messages put in the mailbox so far.
    pub mseq: u64,
    /// Runs seen live (as the zenoh side's `LiveRuns`).
    live: std::collections::BTreeSet<String>,
}

impl ArmProc {
    pub fn start(
        arm: &Arm,
        token: &tasks::secret::Secret,
        deadman: Duration,
        now: Duration,
    ) -> ArmProc {
        let (mtx, mrx) = channel();
        let (otx, orx) = channel();
        let time = Arc::new(Mutex::new(now));
        let (t1, t2) = (time.clone(), time.clone());
        let lock = |t: &Mutex<Duration>| *t.lock().unwrap_or_else(|e| e.into_inner());
        let control = ArmControl::new(
            arm.clone(),
            Settings {
                kind: "arm",
                name: arm.name.clone(),
                deadman,
                estop_clear: Duration::from_millis(1000),
            },
            Box::new(SimArm::new(arm.home.clone())),
            (mtx.clone(), mrx),
            otx,
            Box::new(move || lock(&t1)),
            Box::new(move || lock(&t2).as_secs_f64()),
        );
        ArmProc {
            name: arm.name.clone(),
            latest: arm_agent::actor::initial_state(&arm.name, arm.chain.dof()),
            arm: arm.clone(),
            token: token.clone(),
            control,
            time,
            mbox: mtx,
            out: orx,
            pending: vec![],
            seq: 0,
            log: Default::default(),
            next_tick: now,
            alive: true,
            mseq: 0,
            live: Default::default(),
        }
    }

    pub fn wake(&self) -> Option<Duration> {
        self.alive.then_some(self.next_tick)
    }

    /// One control tick at `now`.
    pub fn step(&mut self, now: Duration) -> ArmSaid {
        *self.time.lock().unwrap_or_else(|e| e.into_inner()) = now;
        let mut said = ArmSaid::default();
        if let Err(e) = self.control.tick() {
            said.ended = Some((true, e.to_string()));
            self.alive = false;
        }
        if self.control.shut_down() {
            self.alive = false;
        }
        self.next_tick = now + PERIOD;
        while let Ok(o) = self.out.try_recv() {
            match o {
                Out::State(s) => {
                    let mut s = *s;
                    ArmWire::set_event_seq(&mut s, self.seq);
                    self.latest = s.clone();
                    said.states.push(s);
                }
                Out::Event { id, event } => {
                    self.seq += 1;
                    let ev = ArmWire::event(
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
                Out::Ended { fatal, why } => {
                    said.ended = Some((fatal, why));
                    self.alive = false;
                }
            }
        }
        let mut still = vec![];
        for mut p in std::mem::take(&mut self.pending) {
            match p.rx.try_recv() {
                Ok(a) => {
                    let ok = a.result.is_ok();
                    let r = ArmWire::reply(&self.name, &p.id, a.result, Some(a.state));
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

    pub fn command(
        &mut self,
        qid: u64,
        bytes: &[u8],
        run_live: &dyn Fn(&str) -> bool,
    ) -> Option<Reply> {
        let arm = &self.arm;
        let check = |c: &ArmCommand| arm_agent::peer::static_check(arm, c);
        let reply = |id: &str, r: Result<(), String>, st: Option<ArmState>| {
            protocol::encode(&ArmWire::reply(&self.name, id, r, st))
        };
        match screen::<ArmWire>(bytes, Some(&self.token), &check, &self.latest) {
            Screened::Refused { id, why, state } => Some(Reply {
                qid,
                bytes: reply(&id, Err(why), state),
                class: agent_runtime::supervisor::Class::Status,
                id,
                ok: false,
                mpos: 0,
            }),
            Screened::Status { id, state } => Some(Reply {
                qid,
                bytes: reply(&id, Ok(()), Some(state)),
                class: agent_runtime::supervisor::Class::Status,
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
                            bytes: protocol::encode(&ArmWire::reply(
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

    pub fn events(&self, since: u64) -> Vec<u8> {
        protocol::encode(&ArmWire::log(&self.name, self.log.since(since)))
    }
}
