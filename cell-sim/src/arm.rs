//! One arm agent's process in the simulation: the real arm control loop ([`ArmControl`], its
//! supervisor and the simulated arm backend), ticked at its period on the virtual clock (it
//! needs no thread: its tick takes its clocks as arguments), with the zenoh side's static checks,
//! event numbering and log around it, as [`crate::hand::HandProc`] has for a hand.

use std::sync::mpsc::channel;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use agent_runtime::wire::ArmWire;
use arm_adapters::Arm;
use arm_agent::actor::{ArmControl, PERIOD};
use arm_agent::backend::SimArm;
use protocol::arm::ArmCommand;

use crate::shell::{Said, Shell};

pub struct ArmProc {
    pub name: String,
    control: ArmControl,
    time: Arc<Mutex<Duration>>,
    /// Its zenoh side.
    pub shell: Shell<ArmWire>,
    pub next_tick: Duration,
    pub alive: bool,
}

impl ArmProc {
    pub fn start(
        arm: &Arm,
        token: &protocol::secret::Secret,
        sup: crate::Supervision,
        now: Duration,
        latched: Option<String>,
    ) -> ArmProc {
        let (mtx, mrx) = channel();
        let (otx, orx) = channel();
        let time = Arc::new(Mutex::new(now));
        let (t1, t2) = (time.clone(), time.clone());
        let lock = |t: &Mutex<Duration>| *t.lock().unwrap_or_else(|e| e.into_inner());
        let control = ArmControl::new(
            arm.clone(),
            sup.settings("arm", &arm.name, latched.clone()),
            Box::new(SimArm::new(arm.home.clone())),
            (mtx.clone(), mrx),
            otx,
            Box::new(move || lock(&t1)),
            Box::new(move || lock(&t2).as_secs_f64()),
        );
        let a = arm.clone();
        let check = Box::new(move |c: &ArmCommand| arm_agent::peer::static_check(&a, c));
        let initial = arm_agent::actor::initial_state(&arm.name, arm.chain.dof());
        ArmProc {
            name: arm.name.clone(),
            shell: Shell::new(&arm.name, token, check, mtx, orx, initial).keeping(latched),
            control,
            time,
            next_tick: now,
            alive: true,
        }
    }

    pub fn wake(&self) -> Option<Duration> {
        self.alive.then_some(self.next_tick)
    }

    /// One control tick at `now`.
    pub fn step(&mut self, now: Duration) -> Said<ArmWire> {
        *self.time.lock().unwrap_or_else(|e| e.into_inner()) = now;
        let fatal = self.control.tick().err();
        if self.control.shut_down() {
            self.alive = false;
        }
        self.next_tick = now + PERIOD;
        let mut said = self.shell.collect(now.as_secs_f64());
        if let Some(e) = fatal {
            said.ended.get_or_insert((true, e.to_string()));
        }
        if said.ended.is_some() {
            self.alive = false;
        }
        said
    }
}
