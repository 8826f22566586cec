//! Contact-aware joint control of one hand, over any [`ServoBus`] and any [`Clock`].
//!
//! Each tick (50 Hz by default) is one sync-read of position/speed/load from all seven servos
//! and one sync-write of every joint's standing order (goal, effort, speed). A move gives some
//! joints a target, a speed and an effort limit and ticks until each one ends:
//! - *reached*: within the tolerance of its goal (a probe that does this has failed: nothing
//!   was there);
//! - *contact*: the windowed speed (over `contact_ticks` ticks) stays below
//!   `contact_speed_mm_s` for `contact_ticks` consecutive ticks while the joint is more than
//!   `contact_min_distance_mm` from its goal. For a probe that is the contact, and its position
//!   is returned (a jaw's contact position is half the object's width); for a free move it is a
//!   fault once the start-up grace has passed.
//!
//! A finished joint keeps a standing order: at its goal, or after contact at a bounded bite
//! (`bite_mm` past the contact point) so a grasp stays held without tripping the overload
//! cut-out. On any stop or fault every joint that holds nothing stops where it is (its goal
//! becomes its present position); a joint that holds something (in contact, or stalled against
//! it by the contact rule) keeps its squeeze: nothing here opens a gripper, or lets a jaw close
//! through free space, because something went wrong.
//!
//! A [`Monitor`] (the hand agent's actor) is asked after every tick's read and before its write
//! whether the move goes on; a stop is applied in that same tick's write ([`Hand::hold_here`]).
//! A servo that reports a fault or stays silent through the bus's retries is named in a typed
//! error within that tick and gets no further goals (it is *disabled*) until [`Hand::reset`].

use std::any::Any;
use std::collections::VecDeque;
use std::time::Duration;

use tasks::config::BackendKind;
use tasks::{Calibration, HandError, HandSpec, Joint, JOINT_COUNT};

use crate::clock::Clock;
use feetech::table::{addr, decode_sign_magnitude, position_write, u16_le, Faults, Feedback};
use feetech::{BusError, ServoBus};

/// Highest servo ID scanned for a second hand on the same bus (three ID blocks).
pub const SCAN_MAX_ID: u8 = 20;

/// Why a hand operation stopped.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error(transparent)]
    Refused(#[from] HandError),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Config(#[from] tasks::ConfigError),
    #[error("hand `{hand}`: servo ID(s) {missing:?} of its block {first}..={last} do not answer")]
    NotFound {
        hand: String,
        first: u8,
        last: u8,
        missing: Vec<u8>,
    },
    #[error("hand `{hand}`: servos {others:?} outside its ID block also answer on this bus: two hands on one bus are refused")]
    ForeignServos { hand: String, others: Vec<u8> },
    #[error("hand `{0}` is not homed: no joint zero is known")]
    NotHomed(String),
    #[error("dead bus: no servo has answered for {silent_s:.2} s")]
    DeadBus { silent_s: f64 },
    #[error("joint {joint} (servo ID {id}) has not answered for {silent_s:.2} s")]
    ServoSilent { joint: Joint, id: u8, silent_s: f64 },
    #[error("joint {joint} (servo ID {id}) reports {faults}")]
    ServoFault {
        joint: Joint,
        id: u8,
        faults: Faults,
    },
    #[error("joint {joint}: free move stalled at {at_mm:.2} mm, {target_mm:.2} mm commanded")]
    Stalled {
        joint: Joint,
        at_mm: f64,
        target_mm: f64,
    },
    #[error("joint {joint}: probe reached {target_mm:.2} mm without contact: nothing was there")]
    NoContact { joint: Joint, target_mm: f64 },
    #[error("joint {joint}: move did not finish within {after_s:.1} s")]
    Timeout { joint: Joint, after_s: f64 },
    #[error("joint {joint}: homing found no hard stop")]
    HomingNoStop { joint: Joint },
    #[error("joint {joint}: homed zero is {residual_mm:.2} mm off the calibration (not a whole turn): is something in the way?")]
    HomingMismatch { joint: Joint, residual_mm: f64 },
    #[error("stopped: {0}")]
    Aborted(String),
}

/// How a move ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MoveKind {
    /// Must reach its target; a stall is a fault.
    Free,
    /// Must stop on contact before its target; reaching it is a failure.
    Probe,
    /// Ends at its target or at a stall; neither is a failure (turning a cap onto its seat).
    Stop,
}

/// One joint's part of a move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointMove {
    pub joint: Joint,
    pub target_mm: f64,
    pub speed_mm_s: f64,
    /// Effort limit, 0..1000 of stall (the goal-torque register).
    pub effort: u16,
    pub kind: MoveKind,
    /// Overrides the configured goal tolerance (fingers under load stop 2-3 mm short).
    pub tolerance_mm: Option<f64>,
}

/// The only moves that let go: the jaws of `gripper` opened to their travel, at 30 mm/s under
/// a 300/1000 effort cap (an agent's `release`, the predictor's, the setup's).
pub fn release_moves(spec: &tasks::HandSpec, gripper: protocol::Jaws) -> Vec<JointMove> {
    gripper
        .joints()
        .iter()
        .map(|&j| JointMove::free(j, spec.joints[j].max_mm, 30.0, 300))
        .collect()
}

/// The arm's approach: both grippers wide open (40 mm/s, effort 300) before the object comes
/// between them (the agent placing an object in its world, the evaluation, the predictor).
pub fn approach_moves(spec: &tasks::HandSpec) -> Vec<JointMove> {
    [0, 4]
        .iter()
        .map(|&j| JointMove::free(j, spec.joints[j].max_mm, 40.0, 300))
        .collect()
}

impl JointMove {
    pub fn free(joint: Joint, target_mm: f64, speed_mm_s: f64, effort: u16) -> Self {
        JointMove {
            joint,
            target_mm,
            speed_mm_s,
            effort,
            kind: MoveKind::Free,
            tolerance_mm: None,
        }
    }
    pub fn probe(joint: Joint, target_mm: f64, speed_mm_s: f64, effort: u16) -> Self {
        JointMove {
            kind: MoveKind::Probe,
            ..Self::free(joint, target_mm, speed_mm_s, effort)
        }
    }
    /// The move a wire `move` command asks for (a probe if `probe = true`), if it is one.
    pub fn of_command(c: &protocol::Command) -> Option<Self> {
        let protocol::Command::Move {
            joint,
            target_mm,
            speed_mm_s,
            effort,
            probe,
        } = *c
        else {
            return None;
        };
        Some(if probe {
            Self::probe(joint, target_mm, speed_mm_s, effort)
        } else {
            Self::free(joint, target_mm, speed_mm_s, effort)
        })
    }
}

/// Where a joint's move ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MoveOutcome {
    Reached { at_mm: f64 },
    Contact { at_mm: f64 },
}

impl MoveOutcome {
    pub fn at_mm(&self) -> f64 {
        match *self {
            MoveOutcome::Reached { at_mm } | MoveOutcome::Contact { at_mm } => at_mm,
        }
    }
}

/// A joint's standing order: what is written to it every tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Order {
    pub goal: i32,
    pub effort: u16,
    pub speed: u16,
}

/// Latest feedback of one servo.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct JointFeedback {
    pub raw: i32,
    pub speed_raw: i32,
    pub load: i32,
    pub faults: Faults,
    /// Whether the last sync-read got this servo's reply.
    pub fresh: bool,
}

/// What homing found for one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomedJoint {
    pub stop_raw: i32,
    pub zero_raw: i32,
    /// Whole-turn shift against the calibration (multi-turn counter after a power cycle).
    pub turns_vs_calibration: Option<i32>,
    pub residual_mm: Option<f64>,
}

/// What an active joint is doing during a move.
#[derive(Debug, Clone, Copy)]
struct Active {
    joint: Joint,
    goal: i32,
    kind: MoveKind,
    tol_counts: f64,
    start: Duration,
    deadline: Duration,
    stall_ticks: u32,
    done: Option<(bool, i32)>, // (contact, raw)
}

/// What the hand looks like after a control tick (for state streams).
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub t: Duration,
    pub q_mm: Option<[f64; JOINT_COUNT]>,
    pub speed_mm_s: [f64; JOINT_COUNT],
    pub orders: [Order; JOINT_COUNT],
    pub contact: [bool; JOINT_COUNT],
    pub disabled: [bool; JOINT_COUNT],
    /// Each servo's present load from the last read (signed, 0.1 % of stall torque).
    pub load: [i32; JOINT_COUNT],
    pub ticks: u64,
}

/// What a [`Monitor`] says after a tick's read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Verdict {
    Continue,
    /// Stop the move in progress now: the hold is written in this tick.
    Stop(String),
}

/// What a [`Monitor`] says at a procedure step boundary.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Gate {
    Go,
    /// Hold here (ticking) and ask again.
    Hold,
    Stop(String),
}

/// Watches every tick of a hand and may stop it: the hand agent's actor implements this.
pub trait Monitor: Send {
    /// After the tick's read, before its write.
    fn after_read(&mut self, snap: &Snapshot) -> Verdict;
    /// Between ticks of a move, at hand time `now`: whether something urgent has arrived that
    /// the next tick must act on at once (it then comes early).
    fn urgent(&mut self, _now: Duration) -> bool {
        false
    }
    /// Before each procedure step.
    fn gate(&mut self) -> Gate {
        Gate::Go
    }
    /// For [`Hand::monitor_mut`].
    fn as_any(&mut self) -> &mut dyn Any;
}

/// What a connection found on servos that were already powered and enabled (a restart).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Inherited {
    /// Torque was on: the servo's goal was kept, not replaced by its present position.
    pub kept_goal: bool,
    /// The servo was pushing against something (goal beyond the tolerance, current drawn).
    pub loaded: bool,
}

/// Present current (6.5 mA units) above which a servo holding its goal is pushing on something.
pub const LOADED_CURRENT: u16 = 60;

/// A joint short of its goal that moved slower than [`STALLED_MM_S`] over this many ticks is
/// stalled against something (held), for [`Hand::hold_here`].
pub const STALL_TICKS: usize = 2;
/// See [`STALL_TICKS`] (mm/s).
pub const STALLED_MM_S: f64 = 1.0;

/// While a move is in progress, the wait between ticks is cut into this many slices, and the
/// monitor is asked after each whether to tick at once ([`Monitor::urgent`]).
pub const URGENT_SLICES: u32 = 10;

/// Homing attempts at start when the bus goes silent for less than the dead-bus tolerance.
pub const HOMING_ATTEMPTS: u32 = 3;

/// One hand under contact-aware control.
pub struct Hand<B, C> {
    spec: HandSpec,
    bus: B,
    clock: C,
    zero: Option<[i32; JOINT_COUNT]>,
    calibration: Option<Calibration>,
    orders: [Order; JOINT_COUNT],
    fb: [JointFeedback; JOINT_COUNT],
    history: [VecDeque<(Duration, i32)>; JOINT_COUNT],
    last_reply: [Duration; JOINT_COUNT],
    period: Duration,
    next_tick: Duration,
    ticks: u64,
    contact: [bool; JOINT_COUNT],
    /// Joints that get no goals (a fault or silence) until `reset`.
    disabled: [bool; JOINT_COUNT],
    inherited: [Inherited; JOINT_COUNT],
    /// A move (or homing) is in progress: the wait between ticks listens for urgent stops.
    moving: bool,
    monitor: Option<Box<dyn Monitor>>,
    /// A stop the monitor asked for, not yet seen by the move in progress.
    pending_stop: Option<String>,
    /// What the bus is (only real hardware may write a calibration).
    backend: BackendKind,
}

impl<B: ServoBus, C: Clock> Hand<B, C> {
    /// Finds the hand's ID block on the bus, refuses if another hand answers too, lowers the
    /// torque limit, copies present positions into the goals and enables torque (holding still).
    /// `backend` says what the bus is: only real hardware may write a calibration.
    pub fn connect(
        spec: HandSpec,
        calibration: Option<Calibration>,
        mut bus: B,
        clock: C,
        backend: BackendKind,
    ) -> Result<Self, ControlError> {
        let ids = spec.servo_ids();
        let missing: Vec<u8> = ids
            .iter()
            .copied()
            .filter(|&id| bus.ping(id).is_err())
            .collect();
        if !missing.is_empty() {
            return Err(ControlError::NotFound {
                hand: spec.name.clone(),
                first: ids[0],
                last: ids[6],
                missing,
            });
        }
        let mut others = vec![];
        for id in (0..=SCAN_MAX_ID).filter(|id| !ids.contains(id)) {
            if bus.probe(id)? {
                others.push(id);
            }
        }
        if !others.is_empty() {
            return Err(ControlError::ForeignServos {
                hand: spec.name.clone(),
                others,
            });
        }
        let mut orders = [Order {
            goal: 0,
            effort: 0,
            speed: 0,
        }; JOINT_COUNT];
        let mut inherited = [Inherited::default(); JOINT_COUNT];
        for (j, &id) in ids.iter().enumerate() {
            let model = bus.read(id, addr::MODEL, 2)?;
            tracing::debug!(id, model = ?model.params, "servo found");
            let fb = bus.read(id, Feedback::ADDR, Feedback::LEN)?;
            let present = Feedback::parse(&fb.params)
                .ok_or_else(|| BusError::BadReply {
                    id,
                    why: "short feedback block".into(),
                })?
                .position;
            let torque_on = bus.read(id, addr::TORQUE_ENABLE, 1)?.params.first() == Some(&1);
            if torque_on {
                // A restart: the servo is holding its goal (perhaps squeezing an object). Keep
                // it exactly, so nothing moves and nothing is let go.
                let g = bus.read(id, addr::GOAL_POSITION, 6)?;
                let cur = bus.read(id, addr::PRESENT_CURRENT, 2)?;
                let p = &g.params;
                let (goal, torque, speed) = (
                    decode_sign_magnitude(u16_le(&p[0..2]), 15),
                    u16_le(&p[2..4]),
                    decode_sign_magnitude(u16_le(&p[4..6]), 15),
                );
                let off = f64::from((goal - present).abs()) / spec.counts_per_mm;
                let current = u16_le(&cur.params);
                inherited[j] = Inherited {
                    kept_goal: true,
                    loaded: off > spec.joints[j].tolerance_mm && current >= LOADED_CURRENT,
                };
                orders[j] = Order {
                    goal,
                    effort: torque.clamp(spec.joints[j].effort_floor, spec.torque_limit),
                    speed: speed.unsigned_abs().min(u32::from(u16::MAX)) as u16,
                };
                continue;
            }
            bus.write(id, addr::TORQUE_LIMIT, &spec.torque_limit.to_le_bytes())?;
            // Goal = present before torque on, or the servo snaps to its stale goal.
            let order = Order {
                goal: present,
                effort: spec.joints[j].effort_floor,
                speed: spec.speed_to_counts(spec.homing.seek_speed_mm_s),
            };
            bus.write(
                id,
                addr::ACCELERATION,
                &position_write(0, order.goal, order.effort, i32::from(order.speed)),
            )?;
            bus.write(id, addr::TORQUE_ENABLE, &[1])?;
            orders[j] = order;
        }
        let period = Duration::from_secs_f64(1.0 / spec.control.rate_hz);
        let now = clock.now();
        Ok(Hand {
            spec,
            bus,
            clock,
            zero: None,
            calibration,
            orders,
            fb: [JointFeedback::default(); JOINT_COUNT],
            history: Default::default(),
            last_reply: [now; JOINT_COUNT],
            period,
            next_tick: now,
            ticks: 0,
            contact: [false; JOINT_COUNT],
            disabled: [false; JOINT_COUNT],
            inherited,
            moving: false,
            monitor: None,
            pending_stop: None,
            backend,
        })
    }

    /// What the connection found on servos that were already enabled (a restart).
    pub fn inherited(&self) -> &[Inherited; JOINT_COUNT] {
        &self.inherited
    }

    /// Joints that get no goals until [`Hand::reset`].
    pub fn disabled(&self) -> [bool; JOINT_COUNT] {
        self.disabled
    }

    pub fn spec(&self) -> &HandSpec {
        &self.spec
    }
    pub fn bus(&self) -> &B {
        &self.bus
    }
    pub fn clock(&self) -> &C {
        &self.clock
    }
    pub fn ticks(&self) -> u64 {
        self.ticks
    }
    pub fn orders(&self) -> &[Order; JOINT_COUNT] {
        &self.orders
    }
    pub fn feedback(&self) -> &[JointFeedback; JOINT_COUNT] {
        &self.fb
    }
    pub fn zero(&self) -> Option<[i32; JOINT_COUNT]> {
        self.zero
    }

    /// Installs the monitor asked after every tick (see [`Monitor`]).
    pub fn set_monitor(&mut self, m: Box<dyn Monitor>) {
        self.monitor = Some(m);
    }

    /// The installed monitor, if it is a `T`.
    pub fn monitor_mut<T: 'static>(&mut self) -> Option<&mut T> {
        self.monitor.as_mut()?.as_any().downcast_mut::<T>()
    }

    /// Whether each joint's last move ended in contact.
    pub fn contact(&self) -> [bool; JOINT_COUNT] {
        self.contact
    }

    /// Takes the stop the monitor asked for, if any (the hold is already written).
    pub fn take_stop(&mut self) -> Option<String> {
        self.pending_stop.take()
    }

    /// At a procedure step boundary: asks the monitor whether to go on, holding (ticking) while
    /// it says hold.
    pub fn step_gate(&mut self) -> Result<(), ControlError> {
        loop {
            if let Some(why) = self.take_stop() {
                return Err(ControlError::Aborted(why));
            }
            match self.monitor.as_mut().map_or(Gate::Go, |m| m.gate()) {
                Gate::Go => return Ok(()),
                Gate::Stop(why) => {
                    self.hold_here();
                    self.write_orders()?;
                    return Err(ControlError::Aborted(why));
                }
                Gate::Hold => self.tick()?,
            }
        }
    }

    /// Stops every joint that holds nothing where it is (its goal becomes its present
    /// position); a joint that holds something keeps its order, goal and effort unchanged, so
    /// nothing drops. Changes the standing orders only; the next write sends them.
    pub fn hold_here(&mut self) {
        for j in 0..JOINT_COUNT {
            if !self.holding(j) {
                self.orders[j].goal = self.fb[j].raw;
            }
        }
    }

    /// Whether joint `j` holds something now, by the contact rule: its last move ended in
    /// contact, or it is stalled against something: more than `contact_min_distance_mm` short
    /// of its goal while its last [`STALL_TICKS`] ticks moved it slower than
    /// [`STALLED_MM_S`]. A joint moving through free space, or one that has not yet moved for
    /// that many ticks of its move, holds nothing.
    pub fn holding(&self, j: Joint) -> bool {
        if self.contact[j] {
            return true;
        }
        let c = &self.spec.control;
        let cpm = self.spec.counts_per_mm;
        let short_mm = f64::from((self.orders[j].goal - self.fb[j].raw).abs()) / cpm;
        if short_mm <= c.contact_min_distance_mm {
            return false;
        }
        let h = &self.history[j];
        let n = STALL_TICKS;
        if h.len() < n + 1 {
            return false;
        }
        let (t0, p0) = h[h.len() - 1 - n];
        let (t1, p1) = h[h.len() - 1];
        let dt = (t1 - t0).as_secs_f64().max(1e-6);
        f64::from((p1 - p0).abs()) / cpm / dt < STALLED_MM_S
    }

    /// What the hand looks like now (from the last tick's feedback).
    pub fn snapshot(&self) -> Snapshot {
        self.snapshot_at(self.clock.now())
    }

    fn snapshot_at(&self, t: Duration) -> Snapshot {
        Snapshot {
            t,
            q_mm: self.positions_mm().ok(),
            speed_mm_s: std::array::from_fn(|j| self.window_speed(j).unwrap_or(0.0)),
            orders: self.orders,
            contact: self.contact,
            disabled: self.disabled,
            load: std::array::from_fn(|j| self.feedback()[j].load),
            ticks: self.ticks,
        }
    }

    /// Waits one control period (after a failed tick, so a fault does not spin).
    pub fn wait_period(&mut self) {
        let t = self.clock.now() + self.period;
        self.next_tick = t;
        self.clock.sleep_until(t);
    }

    /// Writes the standing orders now (outside a tick), e.g. a hold after a fault.
    pub fn write_now(&mut self) -> Result<(), ControlError> {
        self.write_orders()
    }

    /// Clears disabled joints after a fault: each must answer a ping with no fault bit. A servo
    /// whose overload cut-out latched gets its torque toggled, unless it is a jaw that was
    /// squeezing (that would let go): then the reset is refused.
    pub fn reset(&mut self) -> Result<(), ControlError> {
        let ids = self.spec.servo_ids();
        let disabled = self.disabled;
        for j in (0..JOINT_COUNT).filter(|&j| disabled[j]) {
            let st = self.bus.ping(ids[j])?;
            if !st.faults.is_empty() {
                let squeezing = self.spec.joints[j].role.is_jaw() && self.contact[j];
                if squeezing {
                    return Err(ControlError::ServoFault {
                        joint: j,
                        id: ids[j],
                        faults: st.faults,
                    });
                }
                let fb = self.bus.read(ids[j], Feedback::ADDR, Feedback::LEN)?;
                if let Some(f) = Feedback::parse(&fb.params) {
                    self.orders[j].goal = f.position;
                    self.fb[j].raw = f.position;
                }
                self.bus.write(ids[j], addr::TORQUE_ENABLE, &[0])?;
                self.bus.write(ids[j], addr::TORQUE_ENABLE, &[1])?;
            }
            self.disabled[j] = false;
        }
        Ok(())
    }

    /// Uses known zeros (e.g. a calibration on a hand that has not lost power) without homing.
    pub fn set_zero(&mut self, zero: [i32; JOINT_COUNT]) {
        self.zero = Some(zero);
    }

    fn zeros(&self) -> Result<[i32; JOINT_COUNT], ControlError> {
        self.zero
            .ok_or_else(|| ControlError::NotHomed(self.spec.name.clone()))
    }

    /// Joint positions in mm (needs a zero).
    pub fn positions_mm(&self) -> Result<[f64; JOINT_COUNT], ControlError> {
        let z = self.zeros()?;
        Ok(std::array::from_fn(|j| {
            self.spec.counts_to_mm(j, self.fb[j].raw, z[j])
        }))
    }

    /// One control tick: read all feedback, check faults and silence, ask the monitor, write all
    /// standing orders, then wait for the next tick. A servo that faults or stays silent is
    /// disabled (no further goals), the others are told to hold, and the error names it.
    pub fn tick(&mut self) -> Result<(), ControlError> {
        let ids = self.spec.servo_ids();
        let live: Vec<usize> = (0..JOINT_COUNT).filter(|&j| !self.disabled[j]).collect();
        if live.is_empty() {
            return Err(ControlError::DeadBus { silent_s: 0.0 });
        }
        let live_ids: Vec<u8> = live.iter().map(|&j| ids[j]).collect();
        let replies = self
            .bus
            .sync_read(Feedback::ADDR, Feedback::LEN, &live_ids)?;
        let now = self.clock.now();
        let mut silent = vec![];
        for (&j, r) in live.iter().zip(&replies) {
            match r
                .as_ref()
                .and_then(|s| Feedback::parse(&s.params).map(|f| (s, f)))
            {
                Some((s, f)) => {
                    self.fb[j] = JointFeedback {
                        raw: f.position,
                        speed_raw: f.speed,
                        load: f.load,
                        faults: s.faults,
                        fresh: true,
                    };
                    self.last_reply[j] = now;
                    let h = &mut self.history[j];
                    h.push_back((now, f.position));
                    while h.len() > self.spec.control.contact_ticks as usize + 1 {
                        h.pop_front();
                    }
                }
                None => {
                    self.fb[j].fresh = false;
                    silent.push(j);
                }
            }
        }
        if !silent.is_empty() && silent.len() == live.len() {
            let silent_s = (now - self.last_reply[silent[0]]).as_secs_f64();
            return Err(ControlError::DeadBus { silent_s });
        }
        if let Some(&joint) = silent.first() {
            // Silent through the bus's retries: no further goals to it; the others hold.
            let silent_s = (now - self.last_reply[joint]).as_secs_f64();
            for &j in &silent {
                self.disabled[j] = true;
            }
            self.hold_here();
            self.write_orders()?;
            return Err(ControlError::ServoSilent {
                joint,
                id: ids[joint],
                silent_s,
            });
        }
        if let Some(j) = live
            .iter()
            .copied()
            .find(|&j| !self.fb[j].faults.is_empty())
        {
            self.disabled[j] = true;
            self.hold_here();
            self.write_orders()?;
            return Err(ControlError::ServoFault {
                joint: j,
                id: ids[j],
                faults: self.fb[j].faults,
            });
        }
        if self.monitor.is_some() {
            let snap = self.snapshot_at(now);
            let verdict = self.monitor.as_mut().map(|m| m.after_read(&snap));
            if let Some(Verdict::Stop(why)) = verdict {
                self.hold_here();
                self.pending_stop.get_or_insert(why);
            }
        }
        self.write_orders()?;
        self.ticks += 1;
        self.next_tick += self.period;
        let now = self.clock.now();
        if self.next_tick < now {
            self.next_tick = now; // fell behind: do not burst to catch up
        }
        self.wait_for_next_tick();
        Ok(())
    }

    /// Sleeps until the next tick. While a move is in progress, in slices of
    /// 1/[`URGENT_SLICES`] of a period, asking the monitor after each whether something urgent
    /// has arrived (an e-stop, a stop, a lost run): then the next tick comes at once, and its
    /// write holds, so a joint moving at v travels about v x (a slice + one bus cycle) after the
    /// stop arrives, not v x a whole period.
    fn wait_for_next_tick(&mut self) {
        if !self.moving || self.monitor.is_none() {
            self.clock.sleep_until(self.next_tick);
            return;
        }
        let slice = self.period / URGENT_SLICES;
        loop {
            let now = self.clock.now();
            if now >= self.next_tick {
                return;
            }
            self.clock.sleep_until((now + slice).min(self.next_tick));
            let now = self.clock.now();
            if self.monitor.as_mut().is_some_and(|m| m.urgent(now)) {
                self.next_tick = now;
                return;
            }
        }
    }

    fn write_orders(&mut self) -> Result<(), ControlError> {
        let items: Vec<(u8, Vec<u8>)> = (0..JOINT_COUNT)
            .filter(|&j| !self.disabled[j])
            .map(|j| {
                let o = self.orders[j];
                let block = position_write(0, o.goal, o.effort, i32::from(o.speed));
                (self.spec.servo_id(j), block.to_vec())
            })
            .collect();
        self.bus.sync_write(addr::ACCELERATION, 7, &items)?;
        Ok(())
    }

    /// Keeps every standing order for `d` (ends early with [`ControlError::Aborted`] if the
    /// monitor stops the hand).
    pub fn hold(&mut self, d: Duration) -> Result<(), ControlError> {
        let end = self.clock.now().saturating_add(d);
        while self.clock.now() < end {
            self.tick()?;
            if let Some(why) = self.take_stop() {
                return Err(ControlError::Aborted(why));
            }
        }
        Ok(())
    }

    /// Windowed speed of a joint in mm/s over the last `contact_ticks` ticks, if enough samples.
    fn window_speed(&self, j: Joint) -> Option<f64> {
        let h = &self.history[j];
        let n = self.spec.control.contact_ticks as usize;
        if h.len() < n + 1 {
            return None;
        }
        let (t0, p0) = h[h.len() - 1 - n];
        let (t1, p1) = h[h.len() - 1];
        let dt = (t1 - t0).as_secs_f64().max(1e-6);
        Some(f64::from((p1 - p0).abs()) / self.spec.counts_per_mm / dt)
    }

    /// Windowed joint speeds (mm/s), for state reports.
    pub fn speeds_mm_s(&self) -> [Option<f64>; JOINT_COUNT] {
        std::array::from_fn(|j| self.window_speed(j))
    }

    /// Runs moves given in raw counts until each ends. The rule is the module doc's.
    fn run(
        &mut self,
        moves: &[(Joint, i32, u16, u16, MoveKind, f64)],
    ) -> Result<Vec<(Joint, bool, i32)>, ControlError> {
        let c = self.spec.control.clone();
        let now = self.clock.now();
        let mut active: Vec<Active> = moves
            .iter()
            .map(|&(joint, goal, speed, effort, kind, tol_mm)| {
                self.orders[joint] = Order {
                    goal,
                    effort,
                    speed,
                };
                self.history[joint].clear();
                self.contact[joint] = false;
                let dist_mm =
                    f64::from((goal - self.fb[joint].raw).abs()) / self.spec.counts_per_mm;
                let speed_mm_s = f64::from(speed) / self.spec.counts_per_mm;
                let budget = 2.0 * dist_mm / speed_mm_s + 2.0;
                Active {
                    joint,
                    goal,
                    kind,
                    tol_counts: tol_mm * self.spec.counts_per_mm,
                    start: now,
                    deadline: now.saturating_add(
                        Duration::try_from_secs_f64(budget).unwrap_or(Duration::MAX),
                    ),
                    stall_ticks: 0,
                    done: None,
                }
            })
            .collect();
        self.moving = true;
        let result = self.run_until_done(&mut active, &c);
        self.moving = false;
        if result.is_err() {
            self.hold_here();
            if let Err(e) = self.write_orders() {
                tracing::warn!("could not write the safe hold: {e}");
            }
        }
        result?;
        Ok(active
            .iter()
            .map(|a| {
                let (contact, raw) = a.done.expect("all done");
                (a.joint, contact, raw)
            })
            .collect())
    }

    fn run_until_done(
        &mut self,
        active: &mut [Active],
        c: &tasks::hand::ControlSpec,
    ) -> Result<(), ControlError> {
        let cpm = self.spec.counts_per_mm;
        while active.iter().any(|a| a.done.is_none()) {
            self.tick()?;
            if let Some(why) = self.take_stop() {
                return Err(ControlError::Aborted(why));
            }
            let now = self.clock.now();
            for slot in active.iter_mut() {
                let a = *slot;
                if a.done.is_some() {
                    continue;
                }
                let raw = self.fb[a.joint].raw;
                let dist = f64::from((a.goal - raw).abs());
                if dist <= a.tol_counts {
                    if a.kind == MoveKind::Probe {
                        return Err(ControlError::NoContact {
                            joint: a.joint,
                            target_mm: self.mm_of(a.joint, a.goal),
                        });
                    }
                    slot.done = Some((false, raw));
                    continue;
                }
                let slow = self
                    .window_speed(a.joint)
                    .is_some_and(|v| v < c.contact_speed_mm_s);
                let stalled = slow && dist / cpm > c.contact_min_distance_mm;
                slot.stall_ticks = if stalled { a.stall_ticks + 1 } else { 0 };
                if slot.stall_ticks >= c.contact_ticks {
                    if a.kind != MoveKind::Free {
                        tracing::debug!(
                            joint = a.joint,
                            kind = ?a.kind,
                            at_mm = self.mm_of(a.joint, raw),
                            goal_mm = self.mm_of(a.joint, a.goal),
                            "stall ends the move"
                        );
                        slot.done = Some((true, raw));
                        self.contact[a.joint] = true;
                        // Bounded bite: hold the goal a little past the contact point.
                        let bite = (c.bite_mm * cpm).round() as i32;
                        let toward = (a.goal - raw).signum();
                        self.orders[a.joint].goal = raw + toward * bite;
                        continue;
                    }
                    if (now - a.start).as_secs_f64() >= c.free_move_grace_s {
                        return Err(ControlError::Stalled {
                            joint: a.joint,
                            at_mm: self.mm_of(a.joint, raw),
                            target_mm: self.mm_of(a.joint, a.goal),
                        });
                    }
                }
                if now > a.deadline {
                    return Err(ControlError::Timeout {
                        joint: a.joint,
                        after_s: (now - a.start).as_secs_f64(),
                    });
                }
            }
        }
        Ok(())
    }

    /// Joint mm of a raw count, or the raw count in mm from 0 when not homed (for messages).
    fn mm_of(&self, j: Joint, raw: i32) -> f64 {
        let z = self.zero.map_or(0, |z| z[j]);
        self.spec.counts_to_mm(j, raw, z)
    }

    /// Moves joints (in mm) under the contact rule. Every target, speed and effort is checked
    /// against the hand's limits before anything is written.
    pub fn execute(
        &mut self,
        moves: &[JointMove],
    ) -> Result<Vec<(Joint, MoveOutcome)>, ControlError> {
        let zero = self.zeros()?;
        for m in moves {
            self.spec
                .check_move(m.joint, m.target_mm, m.speed_mm_s, m.effort)?;
        }
        let raw: Vec<_> = moves
            .iter()
            .map(|m| {
                (
                    m.joint,
                    self.spec.mm_to_counts(m.joint, m.target_mm, zero[m.joint]),
                    self.spec.speed_to_counts(m.speed_mm_s),
                    m.effort,
                    m.kind,
                    m.tolerance_mm
                        .unwrap_or(self.spec.joints[m.joint].tolerance_mm),
                )
            })
            .collect();
        let done = self.run(&raw)?;
        Ok(done
            .into_iter()
            .map(|(j, contact, r)| {
                let at_mm = self.spec.counts_to_mm(j, r, zero[j]);
                let o = if contact {
                    MoveOutcome::Contact { at_mm }
                } else {
                    MoveOutcome::Reached { at_mm }
                };
                (j, o)
            })
            .collect())
    }

    /// [`Hand::home`] as a start does it: a bus fully silent for less than the dead-bus
    /// tolerance (`control.dead_bus_s`: one lost sync-read, a USB adapter's hiccup) homes
    /// again from where the joints are, at most [`HOMING_ATTEMPTS`] times in all. A bus that
    /// stays silent, and every other error, ends it.
    pub fn home_at_start(&mut self) -> Result<[HomedJoint; JOINT_COUNT], ControlError> {
        let mut attempt = 1;
        loop {
            match self.home() {
                Err(ControlError::DeadBus { silent_s })
                    if attempt < HOMING_ATTEMPTS && silent_s < self.spec.control.dead_bus_s =>
                {
                    tracing::warn!(
                        "hand `{}`: homing: no servo answered for {silent_s:.2} s (under the \
                         dead-bus tolerance of {:.2} s); homing again ({}/{HOMING_ATTEMPTS})",
                        self.spec.name,
                        self.spec.control.dead_bus_s,
                        attempt + 1
                    );
                    attempt += 1;
                }
                r => return r,
            }
        }
    }

    /// Homes every joint: seek its hard stop at floor effort, back off, locate it again slowly,
    /// take the stop as the zero (resolving whole-turn shifts against the calibration, and
    /// refusing a stop that is not where the calibration says), then park at mid-travel.
    pub fn home(&mut self) -> Result<[HomedJoint; JOINT_COUNT], ControlError> {
        self.tick()?;
        let s = self.spec.clone();
        let cpm = s.counts_per_mm;
        // +1 if the stop is toward growing raw counts.
        let toward: [i32; JOINT_COUNT] = std::array::from_fn(|j| {
            let up = matches!(s.joints[j].home, tasks::hand::HomeEnd::Max);
            i32::from(s.joints[j].direction) * if up { 1 } else { -1 }
        });
        let beyond =
            |j: Joint, from: i32| from + toward[j] * ((s.joints[j].travel_mm + 10.0) * cpm) as i32;
        let seek = |this: &Self, speed: f64| -> Vec<(Joint, i32, u16, u16, MoveKind, f64)> {
            (0..JOINT_COUNT)
                .map(|j| {
                    (
                        j,
                        beyond(j, this.fb[j].raw),
                        s.speed_to_counts(speed),
                        s.joints[j].effort_floor,
                        MoveKind::Probe,
                        0.5,
                    )
                })
                .collect()
        };
        let no_stop = |e: ControlError| match e {
            ControlError::NoContact { joint, .. } => ControlError::HomingNoStop { joint },
            e => e,
        };
        let first = self
            .run(&seek(self, s.homing.seek_speed_mm_s))
            .map_err(no_stop)?;
        let effort = |j: Joint| s.joints[j].effort_floor.max(300).min(s.torque_limit);
        let back: Vec<_> = first
            .iter()
            .map(|&(j, _, stop)| {
                let goal = stop - toward[j] * (s.homing.backoff_mm * cpm) as i32;
                (
                    j,
                    goal,
                    s.speed_to_counts(s.homing.seek_speed_mm_s),
                    effort(j),
                    MoveKind::Free,
                    s.joints[j].tolerance_mm,
                )
            })
            .collect();
        self.run(&back)?;
        let located = self
            .run(&seek(self, s.homing.locate_speed_mm_s))
            .map_err(no_stop)?;
        let mut out = [HomedJoint {
            stop_raw: 0,
            zero_raw: 0,
            turns_vs_calibration: None,
            residual_mm: None,
        }; JOINT_COUNT];
        for &(j, _, stop) in &located {
            let stop_mm = match s.joints[j].home {
                tasks::hand::HomeEnd::Min => 0.0,
                tasks::hand::HomeEnd::Max => s.joints[j].travel_mm,
            };
            let zero = stop - (f64::from(s.joints[j].direction) * stop_mm * cpm).round() as i32;
            let mut h = HomedJoint {
                stop_raw: stop,
                zero_raw: zero,
                turns_vs_calibration: None,
                residual_mm: None,
            };
            if let Some(cal) = &self.calibration {
                let rev = s.counts_per_rev as i32;
                let diff = zero - cal.zero_counts[j];
                let turns = (f64::from(diff) / f64::from(rev)).round() as i32;
                let residual_mm = f64::from(diff - turns * rev) / cpm;
                if residual_mm.abs() > 1.0 {
                    return Err(ControlError::HomingMismatch {
                        joint: j,
                        residual_mm,
                    });
                }
                h.turns_vs_calibration = Some(turns);
                h.residual_mm = Some(residual_mm);
            }
            out[j] = h;
        }
        self.zero = Some(std::array::from_fn(|j| out[j].zero_raw));
        let park: Vec<JointMove> = (0..JOINT_COUNT)
            .map(|j| {
                let js = &s.joints[j];
                JointMove::free(
                    j,
                    (js.min_mm + js.max_mm) / 2.0,
                    s.homing.seek_speed_mm_s,
                    effort(j),
                )
            })
            .collect();
        self.execute(&park)?;
        Ok(out)
    }

    /// Saves the homed zeros as the calibration. Refused unless the bus is real hardware.
    pub fn save_calibration(&self, file: &std::path::Path) -> Result<(), ControlError> {
        let zero_counts = self.zeros()?;
        let cal = Calibration {
            hand: self.spec.name.clone(),
            zero_counts,
        };
        Ok(cal.save(file, self.backend)?)
    }

    /// Whether this hand runs on simulated hardware.
    pub fn backend(&self) -> BackendKind {
        self.backend
    }
}
