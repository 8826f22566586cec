//! The arm's control thread: one actor over the shared runtime's [`Core`]. Each tick it reads
//! the joints, lets the core drain the mailbox and check the deadman, then either holds (a stop,
//! an e-stop, a lost run, a fault: where the arm is, the trajectory abandoned), or sends the
//! setpoint of the trajectory it follows, and publishes the arm's state.
//!
//! The arm's rules, on top of the runtime's: a trajectory starts only from where the arm stands
//! and only while its run is not paused (a pause lets the trajectory being followed finish: the
//! arm stops at its next waypoint of the plan); a backend error is a fault (the arm holds, motion
//! is refused until `reset`, and only a `reset` calls the backend's recovery); a backend silent
//! for [`DEAD_BACKEND_S`] or three panics in a row end the thread (the process exits non-zero).
//! [`ArmControl::tick`] does no I/O but the backend's and takes its clocks as arguments, so the
//! rules are tested on the simulated arm with virtual time.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::Duration;

use agent_runtime::actor::{panic_text, Core, JobOutcome, Mailbox, Out};
use agent_runtime::supervisor::{Clean, HomingPhase, Input, Settings, StepGate, Trouble};
use arm_adapters::trajectory::{of_plan, Motion};
use arm_adapters::{Arm, JointTrajectory};
use protocol::arm::{ArmCommand, ArmState, FlangePose, ToArm, Trajectory};
use protocol::{Activity, Event, VERSION};

use crate::backend::{ArmBackend, BackendError, Joints};
use crate::follow::{refuse_start, Following};

/// A backend that has not answered for this long (arm time, s) ends the control thread (the
/// supervisor's `dead_after`, which it sets).
pub const DEAD_BACKEND_S: f64 = 1.0;

/// The control thread's period (wall): the state is published every tick (100 Hz).
pub const PERIOD: Duration = Duration::from_millis(10);

/// Why the control thread cannot go on (the supervisor's words: a backend silent for
/// [`DEAD_BACKEND_S`], or panics in a row).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Fatal(pub String);

/// The state before the first tick.
pub fn initial_state(arm: &str, dof: usize) -> ArmState {
    ArmState {
        version: VERSION,
        arm: arm.into(),
        t_s: 0.0,
        ticks: 0,
        ready: false,
        q: vec![0.0; dof],
        dq: vec![0.0; dof],
        flange: None,
        activity: Activity::Starting,
        command: None,
        run: None,
        reason: None,
        waypoint: None,
        waypoints: None,
        fault: None,
        heartbeat_age_ms: None,
        event_seq: 0,
        tick_jitter_ms: 0.0,
    }
}

/// One arm's control thread.
pub struct ArmControl {
    core: Core<ArmCommand, ArmState>,
    arm: Arm,
    backend: Box<dyn ArmBackend>,
    /// The arm's time (s): wall time times the time scale, injected.
    clock: Box<dyn Fn() -> f64 + Send>,
    /// An accepted command waiting for its run's pause to end.
    pending: Option<ToArm>,
    follow: Option<Following>,
    joints: Joints,
    ticks: u64,
}

impl ArmControl {
    /// `wall` is the deadman's clock, `clock` the arm's time.
    pub fn new(
        arm: Arm,
        settings: Settings,
        backend: Box<dyn ArmBackend>,
        mailbox: Mailbox<ArmCommand, ArmState>,
        out: std::sync::mpsc::Sender<Out<ArmState>>,
        wall: Box<dyn Fn() -> Duration + Send>,
        clock: Box<dyn Fn() -> f64 + Send>,
    ) -> ArmControl {
        let dof = arm.chain.dof();
        let mut settings = settings;
        settings.dead_after = Duration::from_secs_f64(DEAD_BACKEND_S);
        let mut core = Core::new(settings, mailbox, out, wall, initial_state(&arm.name, dof));
        // An arm does not home at start: it stands where it is, and says so.
        core.handle(Input::Homing(HomingPhase::Done));
        ArmControl {
            core,
            backend,
            clock,
            pending: None,
            follow: None,
            joints: Joints {
                q: arm.home.clone(),
                dq: vec![0.0; dof],
                moving: false,
            },
            arm,
            ticks: 0,
        }
    }

    /// Whether it was asked to end (a shutdown, or its mailbox closed).
    pub fn shut_down(&self) -> bool {
        self.core.shutdown
    }

    /// Between ticks, for up to `timeout`: commands are answered as they arrive; true if one
    /// asks for a hold now (then tick at once).
    pub fn wait(&mut self, timeout: Duration) -> bool {
        self.core.wait(timeout)
    }

    /// One control tick. A panic inside is caught: the arm holds and faults.
    pub fn tick(&mut self) -> Result<(), Fatal> {
        match catch_unwind(AssertUnwindSafe(|| self.tick_inner())) {
            Ok(r) => {
                self.core.clean(Clean::Tick);
                r
            }
            Err(p) => {
                let msg = panic_text(&*p);
                tracing::error!("arm control thread panicked: {msg}; holding");
                let _ = self.backend.hold();
                self.core
                    .trouble(Trouble::Panic(msg.clone()))
                    .map_err(Fatal)?;
                self.abandon(format!("control thread panicked: {msg}"));
                Ok(())
            }
        }
    }

    fn tick_inner(&mut self) -> Result<(), Fatal> {
        let t = (self.clock)();
        self.ticks += 1;
        match self.backend.read(t) {
            Ok(j) => {
                self.joints = j;
                self.core.clean(Clean::Answer);
            }
            Err(e @ BackendError::Silent(_)) => {
                let at = Duration::try_from_secs_f64(t).unwrap_or_default();
                self.trouble(Trouble::Silent {
                    error: e.to_string(),
                    at,
                })?;
            }
            Err(e @ BackendError::Robot(_)) => {
                self.core.clean(Clean::Answer);
                self.trouble(Trouble::Hardware(e.to_string()))?;
            }
        }
        self.core.tick();
        if let Some(why) = self.core.take_hold() {
            if let Err(e) = self.backend.hold() {
                self.fault(format!("hold: {e}"));
            }
            self.abandon(why);
        }
        if self.core.sup.take_reset() {
            if let Err(e) = self.backend.recover() {
                self.fault(format!("reset: {e}"));
            }
        }
        self.follow_on(t);
        self.start_next(t);
        self.publish(t);
        Ok(())
    }

    /// A backend's trouble: the arm holds; the supervisor says whether it faults or ends.
    fn trouble(&mut self, t: Trouble) -> Result<(), Fatal> {
        let why = match &t {
            Trouble::Silent { error, .. } => error.clone(),
            Trouble::Hardware(w) | Trouble::Panic(w) => w.clone(),
        };
        tracing::error!("arm `{}`: {why}", self.arm.name);
        let _ = self.backend.hold();
        self.core.trouble(t).map_err(Fatal)?;
        self.abandon(why);
        Ok(())
    }

    /// A backend error: the arm holds and faults.
    fn fault(&mut self, why: String) {
        tracing::error!("arm `{}`: {why}", self.arm.name);
        let _ = self.backend.hold();
        self.core.handle(Input::Fault(why.clone()));
        self.abandon(why);
    }

    /// The trajectory being followed (or waiting) is over without arriving.
    fn abandon(&mut self, why: String) {
        if let Some(f) = self.follow.take() {
            self.core.end_job(f.id, JobOutcome::Failed(why.clone()));
        }
        if let Some(j) = self.pending.take() {
            self.core.end_job(j.id, JobOutcome::Failed(why));
        }
    }

    fn follow_on(&mut self, t: f64) {
        let Some(f) = &self.follow else { return };
        let past = f.past_end(t);
        if past < 0.0 || self.joints.moving {
            if past > f.grace_s() {
                self.fault(format!(
                    "the backend was still moving {past:.2} s after the trajectory's end"
                ));
            }
            return;
        }
        let Some(f) = self.follow.take() else { return };
        // Arrived is what the arm's own joints say, read after the motion ended; the state
        // published at this tick carries that reading (what the orchestrator's bench takes as
        // where the arm arrived).
        let verdict = f.arrived(&self.joints.q);
        let event = Event::Finished {
            success: Some(verdict.is_ok()),
            reasons: verdict.err().into_iter().collect(),
            hand_s: f.trajectory.duration_s(),
            readings: vec![],
        };
        self.core.end_job(f.id, JobOutcome::Done(event));
    }

    /// Starts the accepted command, once its run is not paused.
    fn start_next(&mut self, t: f64) {
        if self.follow.is_some() {
            return;
        }
        if self.pending.is_none() {
            self.pending = self.core.sup.take_job_to_start();
        }
        let Some(job) = &self.pending else { return };
        if let Some(why) = self.core.sup.stop_reason().map(str::to_string) {
            let id = job.id.clone();
            self.pending = None;
            self.core.end_job(id, JobOutcome::Failed(why));
            return;
        }
        if self.core.gate() == StepGate::Hold {
            return;
        }
        let Some(job) = self.pending.take() else {
            return;
        };
        let trajectory = match &job.command {
            ArmCommand::Follow { trajectory } => trajectory.clone(),
            ArmCommand::Home => self.home_trajectory(),
            _ => {
                self.core.end_job(
                    job.id,
                    JobOutcome::Done(Event::Finished {
                        success: Some(true),
                        reasons: vec![],
                        hand_s: 0.0,
                        readings: vec![],
                    }),
                );
                return;
            }
        };
        if let Some(why) = refuse_start(&trajectory, &self.joints.q) {
            self.core.end_job(job.id, JobOutcome::Failed(why));
            return;
        }
        if let Err(e) = self.backend.follow(&trajectory, t) {
            self.core.end_job(job.id, JobOutcome::Failed(e.to_string()));
            self.fault(e.to_string());
            return;
        }
        self.follow = Some(Following {
            id: job.id,
            trajectory,
            t0: t,
        });
    }

    /// A planned joint move from where the arm stands to its home.
    fn home_trajectory(&self) -> Trajectory {
        of_plan(&JointTrajectory::plan(
            &self.arm.chain,
            &self.joints.q,
            &self.arm.home,
            self.arm.speed_scale,
        ))
    }

    fn publish(&mut self, t: f64) {
        let q = &self.joints.q;
        let flange = (q.len() == self.arm.chain.dof()).then(|| {
            let p = self.arm.base * self.arm.chain.fk(q);
            let r = p.rotation.quaternion();
            FlangePose {
                xyz_m: [p.translation.x, p.translation.y, p.translation.z],
                quat_wxyz: [r.w, r.i, r.j, r.k],
            }
        });
        let sup = &self.core.sup;
        let following = self.follow.as_ref();
        let state = ArmState {
            version: VERSION,
            arm: self.arm.name.clone(),
            t_s: t,
            ticks: self.ticks,
            ready: sup.activity().ready(),
            q: q.clone(),
            dq: self.joints.dq.clone(),
            flange,
            activity: sup.activity(),
            command: sup.job().map(|j| j.id.clone()),
            run: self.core.state_run(),
            reason: sup.reason().map(str::to_string),
            waypoint: following.map(|f| f.waypoint(t)),
            waypoints: following.map(|f| f.trajectory.waypoints.len()),
            fault: sup.fault().map(str::to_string),
            heartbeat_age_ms: self.core.heartbeat_age_ms(),
            event_seq: 0,
            tick_jitter_ms: self.core.jitter_ms(),
        };
        self.core.publish(state);
    }
}

/// The control thread's loop: a tick every [`PERIOD`] until shut down or it cannot go on.
pub fn run(mut control: ArmControl, out: std::sync::mpsc::Sender<Out<ArmState>>) {
    agent_runtime::actor::run_thread(out, move || {
        let mut next = std::time::Instant::now();
        loop {
            control.tick()?;
            if control.shut_down() {
                return Ok::<(), Fatal>(());
            }
            next += PERIOD;
            // Until the next tick, commands are answered as they come; a stop, an e-stop or a
            // lost run ticks at once (the hold is written now, not at the next period).
            loop {
                let now = std::time::Instant::now();
                if next <= now {
                    next = now;
                    break;
                }
                if control.wait(next - now) {
                    break;
                }
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::{BackendError, SimArm};
    use agent_runtime::actor::{Answer, Msg};
    use protocol::{Heartbeat, RunPhase, ToAgent};
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::{mpsc, Arc, Mutex};

    const SECRET: &str = "run-secret-0123456789abcdef0123456789abcdef";

    fn arm() -> Arm {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
        let hands: Vec<String> = tasks::HandConfig::load_all(&dir)
            .unwrap()
            .into_keys()
            .collect();
        Embodiment::load(dir.join("embodiments/panda.toml"), &hands)
            .unwrap()
            .arms
            .remove(0)
    }
    use arm_adapters::Embodiment;

    /// A simulated arm that reports a reflex once, after `fail_after` reads while moving (as a
    /// Franka's loop does when it aborts), counting recoveries.
    struct Faulty {
        sim: SimArm,
        moving_reads: u32,
        fail_after: u32,
        recovered: Arc<Mutex<u32>>,
    }
    impl ArmBackend for Faulty {
        fn describe(&self) -> String {
            "faulty".into()
        }
        fn read(&mut self, t: f64) -> Result<Joints, BackendError> {
            let j = self.sim.read(t)?;
            if j.moving {
                self.moving_reads += 1;
                if self.moving_reads == self.fail_after {
                    self.sim.hold()?;
                    return Err(BackendError::Robot("joint_velocity_violation".into()));
                }
            }
            Ok(j)
        }
        fn follow(&mut self, trajectory: &Trajectory, t: f64) -> Result<(), BackendError> {
            self.sim.follow(trajectory, t)
        }
        fn hold(&mut self) -> Result<(), BackendError> {
            self.sim.hold()
        }
        fn recover(&mut self) -> Result<(), BackendError> {
            *self.recovered.lock().unwrap() += 1;
            self.fail_after = u32::MAX;
            Ok(())
        }
    }

    struct Rig {
        c: ArmControl,
        tx: mpsc::Sender<Msg<ArmCommand, ArmState>>,
        out: mpsc::Receiver<Out<ArmState>>,
        ms: Arc<AtomicU64>,
        arm: Arm,
        seq: u64,
    }

    fn rig(backend: Box<dyn ArmBackend>) -> Rig {
        let arm = arm();
        let (tx, rx) = mpsc::channel();
        let (otx, orx) = mpsc::channel();
        let ms = Arc::new(AtomicU64::new(0));
        let (m1, m2) = (ms.clone(), ms.clone());
        let c = ArmControl::new(
            arm.clone(),
            Settings::new("arm", arm.name.clone(), Duration::from_millis(300)),
            backend,
            (tx.clone(), rx),
            otx,
            Box::new(move || Duration::from_millis(m1.load(Ordering::SeqCst))),
            Box::new(move || m2.load(Ordering::SeqCst) as f64 / 1000.0),
        );
        Rig {
            c,
            tx,
            out: orx,
            ms,
            arm,
            seq: 0,
        }
    }

    impl Rig {
        /// Advances virtual time by `ms` in 10 ms ticks.
        fn run(&mut self, ms: u64) {
            for _ in 0..ms / 10 {
                self.ms.fetch_add(10, Ordering::SeqCst);
                self.c.tick().unwrap();
            }
        }
        fn send(&mut self, id: &str, run: Option<&str>, command: ArmCommand) -> Result<(), String> {
            let (rtx, mut rrx) = tokio::sync::oneshot::channel::<Answer<ArmState>>();
            let msg = ToAgent {
                run: run.map(str::to_string),
                run_secret: run.map(|_| SECRET.to_string()),
                ..ToAgent::new(id, command)
            };
            self.tx.send(Msg::Command { msg, reply: rtx }).unwrap();
            self.run(10);
            rrx.try_recv().expect("answered within a tick").result
        }
        /// Advances virtual time with the run's heartbeat every 50 ms.
        fn run_beating(&mut self, run: &str, ms: u64) {
            for _ in 0..ms / 50 {
                self.beat(run);
                self.run(50);
            }
        }
        fn beat(&mut self, run: &str) {
            self.seq += 1;
            let h = Heartbeat::signed(run, self.seq, RunPhase::Running, SECRET);
            self.tx.send(Msg::Heartbeat(h)).unwrap();
        }
        fn state(&self) -> ArmState {
            self.c.core.state.clone()
        }
        fn events(&self) -> Vec<(Option<String>, Event)> {
            self.out
                .try_iter()
                .filter_map(|o| match o {
                    Out::Event { id, event } => Some((id, event)),
                    _ => None,
                })
                .collect()
        }
        /// A planned move of every joint by `d` rad from where the arm stands.
        fn move_by(&self, d: f64) -> ArmCommand {
            let from = self.state().q;
            let to: Vec<f64> = from.iter().map(|q| q + d).collect();
            ArmCommand::Follow {
                trajectory: of_plan(&JointTrajectory::plan(
                    &self.arm.chain,
                    &from,
                    &to,
                    self.arm.speed_scale,
                )),
            }
        }
    }

    #[test]
    fn a_trajectory_is_followed_to_its_last_waypoint_and_judged_from_the_joints() {
        let mut r = rig(Box::new(SimArm::new(arm().home)));
        r.run(20);
        let c = r.move_by(0.2);
        let ArmCommand::Follow { trajectory } = c.clone() else {
            unreachable!()
        };
        let last = trajectory.waypoints.last().unwrap().q.clone();
        let n = trajectory.waypoints.len();
        r.send("f1", None, c).unwrap();
        r.run(500);
        let s = r.state();
        assert_eq!(s.activity, Activity::Running);
        assert_eq!(s.waypoints, Some(n));
        assert!(s.waypoint.unwrap() > 0 && s.waypoint.unwrap() < n);
        assert!(s.flange.is_some());
        // The state published in the tick that says `finished` is already where it arrived
        // (the orchestrator's bench takes that state as the arm's end).
        let mut ev = vec![];
        for _ in 0..2000 {
            r.run(10);
            ev.extend(r.events());
            if ev.iter().any(|(_, e)| matches!(e, Event::Finished { .. })) {
                break;
            }
        }
        assert_eq!(r.state().activity, Activity::Idle);
        assert!(crate::follow::max_diff(&r.state().q, &last) < 1e-12);
        assert!(
            ev.iter().any(|(id, e)| id.as_deref() == Some("f1")
                && matches!(
                    e,
                    Event::Finished {
                        success: Some(true),
                        ..
                    }
                )),
            "{ev:?}"
        );
        // One that does not start where the arm stands fails, naming the field; nothing moves.
        let q0 = r.state().q;
        let mut far = trajectory.clone();
        far.waypoints.reverse();
        let span = far.waypoints[0].t_s;
        far.waypoints.iter_mut().for_each(|w| w.t_s = span - w.t_s);
        far.waypoints[0].q = q0.iter().map(|q| q + 0.5).collect();
        r.send("f2", None, ArmCommand::Follow { trajectory: far })
            .unwrap();
        r.run(50);
        let ev = r.events();
        assert!(
            ev.iter().any(|(_, e)| matches!(e, Event::Failed { reason } if reason.starts_with("waypoints[0].q"))),
            "{ev:?}"
        );
        assert_eq!(r.state().q, q0);
    }

    #[test]
    fn a_command_is_answered_between_ticks_and_a_stop_asks_for_a_tick_at_once() {
        let mut r = rig(Box::new(SimArm::new(arm().home)));
        r.run(20);
        let c = r.move_by(0.2);
        let (rtx, mut rrx) = tokio::sync::oneshot::channel::<Answer<ArmState>>();
        r.tx.send(Msg::Command {
            msg: ToAgent::new("f1", c),
            reply: rtx,
        })
        .unwrap();
        // No tick: the wait answers it (virtual time does not move, so it returns at once).
        assert!(!r.c.wait(Duration::from_millis(1)));
        assert!(rrx
            .try_recv()
            .expect("answered without a tick")
            .result
            .is_ok());
        r.run(200);
        let (stx, mut srx) = tokio::sync::oneshot::channel::<Answer<ArmState>>();
        r.tx.send(Msg::Command {
            msg: ToAgent::new("s", ArmCommand::Stop),
            reply: stx,
        })
        .unwrap();
        assert!(
            r.c.wait(Duration::from_millis(1)),
            "a stop must be ticked at once"
        );
        assert!(srx.try_recv().unwrap().result.is_ok());
        r.c.tick().unwrap();
        assert_eq!(r.state().activity, Activity::Stopped);
    }

    #[test]
    fn a_lost_deadman_stops_the_arm_where_it_is_and_nothing_resumes() {
        let mut r = rig(Box::new(SimArm::new(arm().home)));
        r.run(20);
        let c = r.move_by(0.4);
        r.send("f1", Some("r1"), c).unwrap();
        for _ in 0..20 {
            r.beat("r1");
            r.run(50);
        }
        let moving = r.state();
        assert_eq!(moving.activity, Activity::Running);
        // Heartbeats stop: within the deadman and a tick the arm holds where it is.
        r.run(320);
        let stopped = r.state();
        assert_eq!(stopped.activity, Activity::Stopped, "{:?}", stopped.reason);
        assert!(stopped.reason.as_deref().unwrap().starts_with("deadman"));
        assert!(stopped.dq.iter().all(|v| *v == 0.0));
        r.run(2000);
        assert_eq!(r.state().q, stopped.q, "the arm moved after its stop");
        assert!(r
            .events()
            .iter()
            .any(|(id, e)| id.as_deref() == Some("f1") && matches!(e, Event::Stopped { .. })));
        // Heartbeats come back: nothing resumes, and the run's commands are refused.
        r.beat("r1");
        r.run(100);
        assert_eq!(r.state().q, stopped.q);
        let c = r.move_by(0.1);
        assert!(r
            .send("f2", Some("r1"), c)
            .unwrap_err()
            .contains("was stopped"));
    }

    #[test]
    fn a_backend_error_holds_faults_and_only_a_reset_recovers() {
        let recovered = Arc::new(Mutex::new(0));
        let mut r = rig(Box::new(Faulty {
            sim: SimArm::new(arm().home),
            moving_reads: 0,
            fail_after: 30,
            recovered: recovered.clone(),
        }));
        r.run(20);
        let c = r.move_by(0.3);
        r.send("f1", None, c).unwrap();
        r.run(1000);
        let s = r.state();
        assert_eq!(s.activity, Activity::Fault);
        assert!(s
            .fault
            .as_deref()
            .unwrap()
            .contains("joint_velocity_violation"));
        let held = s.q.clone();
        r.run(2000);
        assert_eq!(r.state().q, held);
        assert_eq!(*recovered.lock().unwrap(), 0, "recovery ran by itself");
        let c = r.move_by(0.1);
        assert!(r.send("f2", None, c).unwrap_err().contains("reset first"));
        r.send("x", None, ArmCommand::Reset).unwrap();
        r.run(20);
        assert_eq!(*recovered.lock().unwrap(), 1);
        assert_eq!(r.state().activity, Activity::Idle);
        let c = r.move_by(0.1);
        r.send("f3", None, c).unwrap();
        r.run(20_000);
        assert!(r.events().iter().any(|(id, e)| id.as_deref() == Some("f3")
            && matches!(
                e,
                Event::Finished {
                    success: Some(true),
                    ..
                }
            )));
    }

    #[test]
    fn an_estop_mid_motion_stops_the_arm_and_latches() {
        let mut r = rig(Box::new(SimArm::new(arm().home)));
        r.run(20);
        let c = r.move_by(0.4);
        r.send("f1", None, c).unwrap();
        r.run(600);
        r.tx.send(Msg::EStop(protocol::EStop {
            version: VERSION,
            reason: "test".into(),
            by: None,
        }))
        .unwrap();
        r.run(10);
        let s = r.state();
        assert_eq!(s.activity, Activity::Estop);
        r.run(1000);
        assert_eq!(r.state().q, s.q);
        let c = r.move_by(0.1);
        assert!(r.send("f2", None, c).unwrap_err().contains("latched"));
    }

    #[test]
    fn a_paused_run_starts_no_trajectory_until_resumed() {
        let mut r = rig(Box::new(SimArm::new(arm().home)));
        r.run(20);
        r.beat("r1");
        let c = r.move_by(0.1);
        r.send("f1", Some("r1"), c).unwrap();
        r.run_beating("r1", 20_000);
        r.beat("r1");
        r.send("p", Some("r1"), ArmCommand::Pause).unwrap();
        let q0 = r.state().q;
        let c = r.move_by(0.1);
        r.beat("r1");
        r.send("f2", Some("r1"), c).unwrap();
        r.run_beating("r1", 1000);
        assert_eq!(r.state().q, q0, "a trajectory started while paused");
        assert_eq!(r.state().activity, Activity::Paused);
        r.beat("r1");
        r.send("g", Some("r1"), ArmCommand::Resume).unwrap();
        r.run_beating("r1", 10_000);
        assert_ne!(r.state().q, q0);
        assert!(r.events().iter().any(|(id, e)| id.as_deref() == Some("f2")
            && matches!(
                e,
                Event::Finished {
                    success: Some(true),
                    ..
                }
            )));
    }
}
