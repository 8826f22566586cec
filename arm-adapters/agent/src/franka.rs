//! The Franka backend: one FR3 (FCI v10) or Panda (FCI v5) through franka-rs. The FCI's 1 kHz
//! loop runs on a thread of its own: between motions it streams the robot's state; given a
//! trajectory it plays it as joint positions (the robot's joint impedance controller tracking,
//! libfranka's rate limiter and low-pass filter on). The agent's 100 Hz tick reads the latest
//! state from it.
//!
//! - A hold stops the motion generator (`stop`): the robot goes to idle and holds where it is,
//!   brakes off.
//! - A reflex or control exception ends the motion; the next read reports it once, with the
//!   robot's error names, and the agent faults and holds. Franka's automatic error recovery
//!   runs only from [`ArmBackend::recover`], on an explicit `reset`.
//! - The FCI's own watchdog stays on: when this process dies mid-motion the robot stops by
//!   itself after 20 lost cycles.
//! - No state for [`STALE`] is silence: the agent faults, and exits if it lasts.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use arm_adapters::trajectory::Motion;
use franka::{
    motion_finished, ControllerMode, FciVersion, FrankaError, JointPositions, MoveStatus,
    RealtimeConfig, Robot, RobotMode, RobotOptions, RobotState, VersionPolicy,
    DEFAULT_CUTOFF_FREQUENCY,
};
use tasks::deploy::{FrankaSpec, Realtime};
use tasks::protocol::arm::Trajectory;

use crate::backend::{ArmBackend, BackendError, Joints};

/// A Franka arm has seven joints.
pub const DOF: usize = 7;
/// The latest state older than this (wall) is silence.
pub const STALE: Duration = Duration::from_millis(100);
/// The start of each motion blends from where the robot is commanded to the trajectory's first
/// waypoint (at most the agent's start tolerance away) over this long (s), so the first
/// command is no step.
pub const BLEND_S: f64 = 0.2;

/// Why a Franka cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConnectError {
    #[error(
        "franka:{host}: {why} (is the robot's controller on, FCI activated in Desk, and the \
         address right?)"
    )]
    Unreachable { host: String, why: String },
    #[error("franka:{host}: {why} (the robot speaks another FCI version: set `fci` to 10 for an FR3, 5 for a Panda)")]
    Version { host: String, why: String },
    #[error("franka:{host}: {why} (the 1 kHz loop needs a PREEMPT_RT kernel and realtime priority; `realtime = \"ignore\"` is for a simulator)")]
    Realtime { host: String, why: String },
    #[error("franka:{host}: {why}")]
    Other { host: String, why: String },
    #[error("the embodiment's arm has {0} joints; a Franka has 7")]
    Joints(usize),
}

/// One state of the robot, as the loop last read it.
#[derive(Debug, Clone)]
pub struct Snapshot {
    pub q: [f64; DOF],
    pub dq: [f64; DOF],
    /// The commanded position the robot holds (`q_d`).
    pub q_d: [f64; DOF],
    pub mode: RobotMode,
    /// The robot's current error flags, by libfranka name.
    pub errors: Vec<&'static str>,
    /// The FCI's own count of commands that arrived (1.0: none lost).
    pub success_rate: f64,
    pub at: Instant,
}

impl Snapshot {
    fn of(s: &RobotState) -> Snapshot {
        Snapshot {
            q: s.q,
            dq: s.dq,
            q_d: s.q_d,
            mode: s.robot_mode,
            errors: s.current_errors.names(),
            success_rate: s.control_command_success_rate,
            at: Instant::now(),
        }
    }
}

/// What the agent's thread and the loop's thread share.
struct Shared {
    latest: Mutex<Snapshot>,
    /// The trajectory the loop is to play next.
    next: Mutex<Option<Trajectory>>,
    /// `next` holds one (the idle loop's cue to stop streaming).
    pending: AtomicBool,
    /// A motion is asked for or playing.
    moving: AtomicBool,
    /// The running motion was stopped by [`ArmBackend::hold`]: its preemption is no fault.
    stopping: AtomicBool,
    /// A reflex or control exception, not yet reported.
    fault: Mutex<Option<String>>,
    /// The loop ended for good, and why.
    dead: Mutex<Option<String>>,
    quit: AtomicBool,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A connected Franka.
pub struct FrankaArm {
    robot: Arc<Robot>,
    shared: Arc<Shared>,
    host: String,
    fci: FciVersion,
    thread: Option<JoinHandle<()>>,
}

/// Connects to the robot and reads one state (within the FCI's 1 s connect timeout and one
/// state timeout).
pub fn connect_robot(spec: &FrankaSpec) -> Result<(Robot, RobotState), ConnectError> {
    let host = spec.host.clone();
    let realtime = match spec.realtime {
        Realtime::Enforce => RealtimeConfig::Enforce,
        Realtime::Ignore => RealtimeConfig::Ignore,
    };
    let version = match spec.fci {
        Some(5) => VersionPolicy::Exact(FciVersion::V5),
        Some(_) => VersionPolicy::Exact(FciVersion::V10),
        None => VersionPolicy::Auto,
    };
    let options = RobotOptions::new(realtime)
        .with_version(version)
        .with_log_size(0);
    let classify = |e: FrankaError| {
        let why = e.to_string();
        let host = host.clone();
        match e {
            FrankaError::Network(_) => ConnectError::Unreachable { host, why },
            FrankaError::IncompatibleVersion { .. } => ConnectError::Version { host, why },
            FrankaError::Realtime(_) => ConnectError::Realtime { host, why },
            _ => ConnectError::Other { host, why },
        }
    };
    let robot = Robot::with_options(&spec.host, options).map_err(classify)?;
    let state = robot.read_once().map_err(classify)?;
    Ok((robot, state))
}

impl FrankaArm {
    /// Connects and starts the loop's thread. An arm of `dof` joints other than 7 is refused.
    pub fn connect(spec: &FrankaSpec, dof: usize) -> Result<FrankaArm, ConnectError> {
        if dof != DOF {
            return Err(ConnectError::Joints(dof));
        }
        let (robot, state) = connect_robot(spec)?;
        let fci = robot.fci_version();
        let robot = Arc::new(robot);
        let shared = Arc::new(Shared {
            latest: Mutex::new(Snapshot::of(&state)),
            next: Mutex::new(None),
            pending: AtomicBool::new(false),
            moving: AtomicBool::new(false),
            stopping: AtomicBool::new(false),
            fault: Mutex::new(None),
            dead: Mutex::new(None),
            quit: AtomicBool::new(false),
        });
        let thread = {
            let (robot, shared) = (robot.clone(), shared.clone());
            std::thread::Builder::new()
                .name("fci".into())
                .spawn(move || fci_loop(&robot, &shared))
                .map_err(|e| ConnectError::Other {
                    host: spec.host.clone(),
                    why: format!("cannot start the FCI thread: {e}"),
                })?
        };
        Ok(FrankaArm {
            robot,
            shared,
            host: spec.host.clone(),
            fci,
            thread: Some(thread),
        })
    }

    /// The latest state the loop read.
    pub fn snapshot(&self) -> Snapshot {
        lock(&self.shared.latest).clone()
    }
}

/// The loop's thread: stream states while idle, play each trajectory given, until told to quit
/// or the connection is lost.
fn fci_loop(robot: &Robot, shared: &Shared) {
    loop {
        if shared.quit.load(Ordering::Acquire) {
            return;
        }
        let r = robot.read(|s| {
            *lock(&shared.latest) = Snapshot::of(s);
            !(shared.quit.load(Ordering::Acquire) || shared.pending.load(Ordering::Acquire))
        });
        if let Err(e) = r {
            *lock(&shared.dead) = Some(format!("reading the robot's state: {e}"));
            shared.moving.store(false, Ordering::Release);
            tracing::error!("FCI: reading the robot's state: {e}; the FCI loop ends");
            return;
        }
        let next = lock(&shared.next).take();
        shared.pending.store(false, Ordering::Release);
        if let Some(t) = next {
            play(robot, shared, &t);
        }
    }
}

/// Plays one trajectory through the FCI's joint-position motion generator.
fn play(robot: &Robot, shared: &Shared, traj: &Trajectory) {
    let duration = traj.duration_s();
    let first = traj
        .waypoints
        .first()
        .map(|w| w.q.clone())
        .unwrap_or_default();
    let mut offset: Option<[f64; DOF]> = None;
    let mut last = [0.0; DOF];
    let mut t = 0.0;
    let r = robot.control_joint_positions(
        |s: &RobotState, period: franka::Duration| {
            t += period.as_secs_f64();
            *lock(&shared.latest) = Snapshot::of(s);
            let off = *offset.get_or_insert_with(|| {
                last = s.q_d;
                let mut o = [0.0; DOF];
                for (j, v) in o.iter_mut().enumerate() {
                    *v = s.q_d[j] - first.get(j).copied().unwrap_or(s.q_d[j]);
                }
                o
            });
            if let Some((q, _)) = traj.sample(t.min(duration)) {
                let w = blend_weight(t);
                for (j, v) in last.iter_mut().enumerate() {
                    *v = q.get(j).copied().unwrap_or(*v) + off[j] * w;
                }
            }
            let out = JointPositions::new(last);
            // A hold that came before the motion started (its `stop` found nothing to stop)
            // ends it here; one during the motion preempts it through `stop`.
            if t >= duration
                || shared.quit.load(Ordering::Acquire)
                || shared.stopping.load(Ordering::Acquire)
            {
                motion_finished(out)
            } else {
                out
            }
        },
        ControllerMode::JointImpedance,
        true,
        DEFAULT_CUTOFF_FREQUENCY,
    );
    let stopped = shared.stopping.swap(false, Ordering::AcqRel);
    match r {
        Ok(()) => {}
        Err(FrankaError::Control(e)) if stopped && e.move_status == Some(MoveStatus::Preempted) => {
        }
        Err(FrankaError::Control(e)) => {
            let names = e.last_motion_errors.names();
            let text = if names.is_empty() {
                e.message.clone()
            } else {
                format!("{} ({})", e.message, names.join(", "))
            };
            tracing::error!("FCI: {text}");
            *lock(&shared.fault) = Some(text);
        }
        Err(e) => {
            tracing::error!("FCI: {e}");
            *lock(&shared.fault) = Some(e.to_string());
        }
    }
    shared.moving.store(false, Ordering::Release);
}

/// How much of the start offset is left at motion time `t` (1 at 0, 0 from [`BLEND_S`] on,
/// a quintic smoothstep: no step in position, velocity or acceleration).
pub fn blend_weight(t: f64) -> f64 {
    let x = (t / BLEND_S).clamp(0.0, 1.0);
    1.0 - x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)
}

impl ArmBackend for FrankaArm {
    fn describe(&self) -> String {
        let fci = match self.fci {
            FciVersion::V5 => 5,
            FciVersion::V10 => 10,
        };
        format!("franka:{} (FCI v{fci})", self.host)
    }

    fn read(&mut self, _t: f64) -> Result<Joints, BackendError> {
        if let Some(why) = lock(&self.shared.dead).clone() {
            return Err(BackendError::Silent(why));
        }
        if let Some(why) = lock(&self.shared.fault).take() {
            return Err(BackendError::Robot(why));
        }
        let s = lock(&self.shared.latest).clone();
        let age = s.at.elapsed();
        if age > STALE {
            return Err(BackendError::Silent(format!(
                "no robot state for {} ms",
                age.as_millis()
            )));
        }
        Ok(Joints {
            q: s.q.to_vec(),
            dq: s.dq.to_vec(),
            moving: self.shared.moving.load(Ordering::Acquire),
        })
    }

    fn follow(&mut self, trajectory: &Trajectory, _t: f64) -> Result<(), BackendError> {
        if let Some(why) = lock(&self.shared.dead).clone() {
            return Err(BackendError::Silent(why));
        }
        if trajectory.duration_s() <= 0.0 {
            // One waypoint, where the arm stands: nothing to play.
            return Ok(());
        }
        self.shared.moving.store(true, Ordering::Release);
        *lock(&self.shared.next) = Some(trajectory.clone());
        self.shared.pending.store(true, Ordering::Release);
        Ok(())
    }

    fn hold(&mut self) -> Result<(), BackendError> {
        let queued = lock(&self.shared.next).take().is_some();
        self.shared.pending.store(false, Ordering::Release);
        if queued || !self.shared.moving.load(Ordering::Acquire) {
            self.shared.moving.store(false, Ordering::Release);
            return Ok(());
        }
        self.shared.stopping.store(true, Ordering::Release);
        self.robot
            .stop()
            .map_err(|e| BackendError::Robot(format!("stop: {e}")))
    }

    fn recover(&mut self) -> Result<(), BackendError> {
        lock(&self.shared.fault).take();
        self.robot
            .automatic_error_recovery()
            .map_err(|e| BackendError::Robot(format!("automatic error recovery: {e}")))
    }
}

impl Drop for FrankaArm {
    fn drop(&mut self) {
        self.shared.quit.store(true, Ordering::Release);
        if self.shared.moving.load(Ordering::Acquire) {
            self.shared.stopping.store(true, Ordering::Release);
            let _ = self.robot.stop();
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_start_blend_is_smooth_and_ends() {
        assert_eq!(blend_weight(0.0), 1.0);
        assert_eq!(blend_weight(BLEND_S), 0.0);
        assert_eq!(blend_weight(10.0), 0.0);
        // No step: the weight moves by little per 1 ms cycle.
        let steps: Vec<f64> = (0..=200).map(|i| blend_weight(i as f64 * 0.001)).collect();
        let max_step = steps
            .windows(2)
            .map(|w| (w[1] - w[0]).abs())
            .fold(0.0, f64::max);
        assert!(max_step < 0.01, "{max_step}");
    }

    #[test]
    fn a_host_where_nothing_listens_is_a_clear_error_within_five_seconds() {
        // 127.0.0.1:9 (discard) has no FCI.
        let spec = FrankaSpec {
            host: "127.0.0.1:9".into(),
            fci: Some(10),
            realtime: Realtime::Ignore,
        };
        let t = Instant::now();
        let e = FrankaArm::connect(&spec, DOF)
            .err()
            .expect("no robot there");
        assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
        assert!(matches!(e, ConnectError::Unreachable { .. }), "{e}");
        assert!(e.to_string().contains("FCI activated"), "{e}");
        assert!(matches!(
            FrankaArm::connect(&spec, 6),
            Err(ConnectError::Joints(6))
        ));
    }
}
