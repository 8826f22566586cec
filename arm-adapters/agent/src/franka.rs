//! The Franka backend: one FR3 (FCI v10) or Panda (FCI v5) through franka-rs. The FCI's 1 kHz
//! loop runs on a thread of its own: between motions it streams the robot's state; given a
//! trajectory it plays it as joint positions (the robot's joint impedance controller tracking,
//! libfranka's rate limiter and low-pass filter on). The agent's 100 Hz tick reads the latest
//! state from it.
//!
//! - A hold brings the motion to rest along its path within the arm's acceleration limit
//!   ([`Stop`]) and finishes it: the robot goes to idle and holds where it came to rest, brakes
//!   off. (Preempting the motion with FCI's `stop` instead leaves the arm to overshoot and be
//!   pulled back by the idle hold: on franka-sim it was still moving at 0.02 rad/s 200 ms later.)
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
    motion_finished, ControllerMode, FciVersion, FrankaError, JointPositions, RealtimeConfig,
    Robot, RobotMode, RobotOptions, RobotState, VersionPolicy, DEFAULT_CUTOFF_FREQUENCY,
};
use protocol::arm::Trajectory;
use protocol::deploy::{FrankaSpec, Realtime};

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
    /// [`ArmBackend::hold`] asked the running motion to come to rest.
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
    /// Connects and starts the loop's thread for an arm with these joints (seven, or it is
    /// refused); a hold decelerates at [`STOP_SHARE`] of their lowest acceleration limit.
    pub fn connect(
        spec: &FrankaSpec,
        joints: &[arm_adapters::kinematics::Joint],
    ) -> Result<FrankaArm, ConnectError> {
        if joints.len() != DOF {
            return Err(ConnectError::Joints(joints.len()));
        }
        let decel = joints
            .iter()
            .filter_map(|j| j.max_acceleration)
            .reduce(f64::min)
            .map_or(STOP_ACCELERATION, |a| STOP_SHARE * a);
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
            let own_priority = spec.realtime == Realtime::Ignore;
            std::thread::Builder::new()
                .name("fci".into())
                .spawn(move || {
                    if own_priority {
                        // franka-rs sets realtime priority itself only when it enforces it;
                        // without, the 1 kHz loop still asks for it, then for a high nice.
                        let p = agent_runtime::heartbeat::raise_priority(Some(80), -10);
                        tracing::info!("the FCI loop runs at {p}");
                    }
                    fci_loop(&robot, &shared, decel)
                })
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
fn fci_loop(robot: &Robot, shared: &Shared, decel: f64) {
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
            play(robot, shared, &t, decel);
        }
    }
}

/// Plays one trajectory through the FCI's joint-position motion generator. A hold (or the
/// agent ending) mid-motion slows the trajectory's own clock to a stop ([`Stop`]) and finishes
/// the motion there: the arm comes to rest on its planned (collision-checked) path, and the
/// robot is left idle, holding where it came to rest.
fn play(robot: &Robot, shared: &Shared, traj: &Trajectory, decel: f64) {
    let duration = traj.duration_s();
    let wall0 = Instant::now();
    let first = traj
        .waypoints
        .first()
        .map(|w| w.q.clone())
        .unwrap_or_default();
    let mut offset: Option<[f64; DOF]> = None;
    let mut last = [0.0; DOF];
    let mut speed = 0.0f64;
    let mut stop: Option<Stop> = None;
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
            let halt =
                shared.stopping.load(Ordering::Acquire) || shared.quit.load(Ordering::Acquire);
            if halt && stop.is_none() {
                stop = Some(Stop::new(t, t.min(duration), speed, decel));
            }
            let (clock, done) = match &stop {
                Some(st) => st.clock(t),
                None => (t.min(duration), t >= duration),
            };
            if let Some((q, dq)) = traj.sample(clock.min(duration)) {
                let w = blend_weight(t);
                for (j, v) in last.iter_mut().enumerate() {
                    *v = q.get(j).copied().unwrap_or(*v) + off[j] * w;
                }
                speed = dq.iter().fold(0.0, |m, v| m.max(v.abs()));
            }
            let out = JointPositions::new(last);
            if done {
                motion_finished(out)
            } else {
                out
            }
        },
        ControllerMode::JointImpedance,
        true,
        DEFAULT_CUTOFF_FREQUENCY,
    );
    shared.stopping.store(false, Ordering::Release);
    let wall = wall0.elapsed().as_secs_f64();
    tracing::info!(
        "FCI: a {duration:.2} s trajectory {} after {t:.2} s of robot time, {wall:.2} s of wall \
         time (the robot's clock at {:.2}x)",
        if stop.is_some() {
            "came to rest"
        } else {
            "ended"
        },
        if wall > 0.0 { t / wall } else { 1.0 }
    );
    match r {
        Ok(()) => {}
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

/// The share of the arm's lowest joint acceleration limit a hold may ask of the fastest joint
/// (FR3: 9 of 10 rad/s²; Panda: 6.75 of 7.5).
pub const STOP_SHARE: f64 = 0.9;
/// The deceleration (rad/s²) a hold asks when the embodiment gives no acceleration limits.
pub const STOP_ACCELERATION: f64 = 6.0;

/// Coming to rest on the trajectory's own path: from motion time `t0`, where the trajectory's
/// clock stood at `s0`, the clock's rate falls from 1 to 0 as 1 − smoothstep(τ/T). At the start
/// the arm's acceleration is the trajectory's (no jump), at the end it is zero; `T` keeps the
/// fastest joint's deceleration (peak 1.5·speed/T) at [`STOP_ACCELERATION`].
#[derive(Debug, Clone)]
pub struct Stop {
    t0: f64,
    s0: f64,
    /// How long it takes (s).
    pub duration_s: f64,
}

impl Stop {
    /// `speed`: the fastest joint's speed (rad/s) when the hold came; `decel` the deceleration
    /// (rad/s²) it may use.
    pub fn new(t0: f64, s0: f64, speed: f64, decel: f64) -> Stop {
        Stop {
            t0,
            s0,
            duration_s: (1.5 * speed / decel).max(0.002),
        }
    }

    /// The trajectory's clock at motion time `t`, and whether the arm is at rest.
    pub fn clock(&self, t: f64) -> (f64, bool) {
        let big_t = self.duration_s;
        let tau = (t - self.t0).clamp(0.0, big_t);
        // ∫ (1 − 3x² + 2x³) dτ with x = τ/T: T·(x − x³ + x⁴/2).
        let x = tau / big_t;
        (
            self.s0 + big_t * (x - x.powi(3) + 0.5 * x.powi(4)),
            tau >= big_t,
        )
    }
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
        if queued {
            self.shared.moving.store(false, Ordering::Release);
        }
        // A motion playing comes to rest at its next cycles (`Stop`); `moving` says when.
        self.shared.stopping.store(true, Ordering::Release);
        if !self.shared.moving.load(Ordering::Acquire) {
            self.shared.stopping.store(false, Ordering::Release);
        }
        Ok(())
    }

    fn recover(&mut self) -> Result<(), BackendError> {
        lock(&self.shared.fault).take();
        self.robot
            .automatic_error_recovery()
            .map_err(|e| BackendError::Robot(format!("automatic error recovery: {e}")))
    }
}

impl Drop for FrankaArm {
    /// Brings a motion to rest (as a hold does), then ends the loop and the connection.
    fn drop(&mut self) {
        self.shared.quit.store(true, Ordering::Release);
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
    fn a_stop_slows_the_trajectorys_clock_to_rest_within_the_deceleration() {
        let st = Stop::new(1.0, 0.4, 0.7, STOP_ACCELERATION);
        assert!((st.duration_s - 1.5 * 0.7 / STOP_ACCELERATION).abs() < 1e-12);
        let dt = 0.001;
        let n = (st.duration_s / dt).ceil() as usize + 2;
        let s: Vec<f64> = (0..=n).map(|i| st.clock(1.0 + i as f64 * dt).0).collect();
        let rate = |i: usize| (s[i + 1] - s[i]) / dt;
        // The clock runs at 1 when the hold comes and at 0 at rest, and the fastest joint's
        // deceleration (speed · the rate's change) stays within the limit.
        assert!((rate(0) - 1.0).abs() < 0.01, "{}", rate(0));
        assert!(rate(n - 1).abs() < 1e-9);
        for i in 0..n - 1 {
            let a = 0.7 * (rate(i + 1) - rate(i)) / dt;
            assert!(a.abs() <= STOP_ACCELERATION * 1.01, "{a} at {i}");
        }
        // It rests T/2 of trajectory time further on, and says it is done.
        let (c, done) = st.clock(10.0);
        assert!(done && (c - (0.4 + st.duration_s / 2.0)).abs() < 1e-12);
        assert!(!st.clock(1.0 + st.duration_s / 2.0).1);
    }

    #[test]
    fn a_host_where_nothing_listens_is_a_clear_error_within_five_seconds() {
        // 127.0.0.1:9 (discard) has no FCI.
        let spec = FrankaSpec {
            host: "127.0.0.1:9".into(),
            fci: Some(10),
            realtime: Realtime::Ignore,
        };
        let arm = |n: usize| {
            let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
            let e =
                arm_adapters::Embodiment::load(dir.join("embodiments/fr3.toml"), &["left".into()])
                    .unwrap();
            let mut j = e.arms[0].chain.joints.clone();
            j.truncate(n);
            j
        };
        let t = Instant::now();
        let e = FrankaArm::connect(&spec, &arm(7))
            .err()
            .expect("no robot there");
        assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
        assert!(matches!(e, ConnectError::Unreachable { .. }), "{e}");
        assert!(e.to_string().contains("FCI activated"), "{e}");
        assert!(matches!(
            FrankaArm::connect(&spec, &arm(6)),
            Err(ConnectError::Joints(6))
        ));
    }
}
