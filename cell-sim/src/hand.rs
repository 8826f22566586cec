//! One hand agent's process in the simulation: the real control thread (the hand agent's actor,
//! its supervisor, procedure runner and simulated servos) on a [`Baton`], and around it what the
//! zenoh side of `hand-agent run` does: the static checks of each command
//! ([`agent_runtime::peer::screen`]), the event numbering and bounded event log, and the replies.
//! A crashed process is never resumed again; a restart is a new process on the same servos (the
//! same simulated bank, whose grip the crash did not change).

use std::sync::mpsc::channel;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use agent_runtime::wire::HandWire;
use hand_agent::agent::actor::{ActorConfig, Built};
use hand_agent::clock::SimClock;
use hand_agent::sim::ServoBank;
use protocol::Command;
use tasks::object::Library;
use tasks::HandConfig;

use crate::baton::Baton;
use crate::shell::{Said, Shell};

/// One hand agent process.
pub struct HandProc {
    pub name: String,
    pub first_id: u8,
    pub bank: Arc<Mutex<ServoBank>>,
    baton: Baton,
    /// Its zenoh side.
    pub shell: Shell<HandWire>,
    pub alive: bool,
}

/// What a hand agent's process outlives: its servos (the simulated bank) and its e-stop latch
/// file.
pub struct Kept {
    pub bank: Arc<Mutex<ServoBank>>,
    pub latched: Option<String>,
}

impl HandProc {
    /// Starts a hand agent process at virtual time `now` on what the process it replaces kept
    /// (a first start: a fresh bank and no latch).
    pub fn start(
        cfg: &HandConfig,
        lib: &Library,
        token: &protocol::secret::Secret,
        sup: crate::Supervision,
        kept: Kept,
        now: Duration,
        quantum: Duration,
    ) -> HandProc {
        let Kept { bank, latched } = kept;
        let name = cfg.spec.name.clone();
        let (mtx, mrx) = channel();
        let (otx, orx) = channel();
        let clock = SimClock::new();
        clock.advance(now);
        let wall_clock = clock.clone();
        let ac = ActorConfig {
            cfg: cfg.clone(),
            lib: lib.clone(),
            settings: sup.settings("hand", &name, latched.clone()),
            home_on_start: true,
            inject: None,
            wall: Box::new(move || hand_agent::clock::Clock::now(&wall_clock)),
        };
        let (c, b, sim) = (cfg.clone(), bank.clone(), clock.clone());
        let mailbox = (mtx.clone(), mrx);
        let baton = Baton::spawn(clock, quantum, move |bc| {
            let build = move || -> Result<Built, hand_agent::agent::actor::EndError> {
                let hand =
                    hand_agent::backend::connect_sim_clocked(&c, b.clone(), sim, Box::new(bc))?;
                Ok((hand, Some(b), Box::new(())))
            };
            hand_agent::agent::actor::run(ac, mailbox, otx, build);
        });
        let (c, l) = (cfg.clone(), lib.clone());
        let check = Box::new(move |cmd: &Command| hand_agent::agent::static_check(&c, &l, cmd));
        HandProc {
            first_id: cfg.spec.first_id,
            shell: Shell::new(
                &name,
                token,
                check,
                mtx,
                orx,
                hand_agent::agent::initial_state(&name),
            )
            .keeping(latched),
            name,
            bank,
            baton,
            alive: true,
        }
    }

    /// When its control loop wants to run next (None: the process is gone).
    pub fn wake(&self) -> Option<Duration> {
        self.alive.then_some(self.baton.wake).flatten()
    }

    /// Runs its control loop at `now`, then collects what it said.
    pub fn step(&mut self, now: Duration, horizon: Option<Duration>) -> Said<HandWire> {
        self.baton.resume(now, horizon);
        let said = self.shell.collect(now.as_secs_f64());
        if said.ended.is_some() || self.baton.wake.is_none() {
            self.alive = false;
        }
        said
    }

    /// The process dies where it stands (its servos keep their last orders).
    pub fn crash(&mut self) {
        self.alive = false;
    }

    /// Ends the control loop for good (the run is over, or the process crashed long ago).
    pub fn reap(&mut self) {
        self.alive = false;
        self.baton.kill();
    }
}
