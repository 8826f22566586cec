//! Why a part did not get where the task needed it, read from the world, never from the
//! procedure: what held each joint short of its goal (a part's surface, a mechanism's end
//! stop, the joint's own travel, or a stall at its effort cap against friction and the
//! mechanism's load), which pads slipped (friction capacity against the load), and which pads
//! met more than one part. The world feeds it every physics step; a failed verdict reads it.
//!
//! Pure bookkeeping: no clock but the world's time, no I/O.

use serde::Serialize;
use tasks::object::{Criterion, Mechanism, ObjectSpec};
use tasks::JOINT_COUNT;

use super::physics::{BarrierKind, Held};

/// A joint is held short when its goal is this much farther away than the position loop's dead
/// band (the error at which its push just beats the rail's friction and the mechanism's drag) ...
pub const SHORT_MM: f64 = 1.0;
/// ... it moves slower than this ...
const STILL_MM_S: f64 = 0.5;
/// ... and it stays so this long.
const HELD_S: f64 = 0.05;
/// A slip is a cause once it has lasted this long in all (a grip settling is not).
const SLIP_S: f64 = 0.2;
/// At most this many distinct stops and slips are kept (the first ones, then updates).
const KEEP: usize = 32;

/// The joints as a technician calls them.
pub const JOINT_NAMES: [&str; JOINT_COUNT] = [
    "base jaw",
    "base fingertip a",
    "base fingertip b",
    "separation",
    "aux jaw",
    "aux fingertip a",
    "aux fingertip b",
];

/// The grippers as a technician calls them.
pub const GRIPPER_NAMES: [&str; 2] = ["base", "aux"];

/// What held a joint short of its goal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Stop {
    /// The joint's own end of travel (`upper`: the far end).
    Travel { upper: bool },
    /// The surface of a part (its index in the object's parts).
    Contact { part: usize },
    /// A mechanism's end stop, through the part that is held.
    EndStop { part: usize },
    /// The motor at its effort cap with no barrier in the way: the rail's friction and the
    /// mechanism's load (`part`'s friction, spring, preload, thread torque) beat it.
    Stall {
        friction_n: f64,
        load_n: f64,
        part: Option<usize>,
    },
    /// A test rig's block between the jaws.
    Fixture,
}

impl Stop {
    /// Two stops are the same kind of episode if they differ only in figures.
    fn key(&self) -> (u8, Option<usize>) {
        match *self {
            Stop::Travel { upper } => (0, Some(usize::from(upper))),
            Stop::Contact { part } => (1, Some(part)),
            Stop::EndStop { part } => (2, Some(part)),
            Stop::Stall { part, .. } => (3, part),
            Stop::Fixture => (4, None),
        }
    }
}

/// One episode of a joint held short of its goal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ShortStop {
    pub joint: usize,
    pub stop: Stop,
    pub at_mm: f64,
    pub goal_mm: f64,
    /// Motor force (N) and the effort cap as a fraction of stall.
    pub motor_n: f64,
    pub effort: f64,
    pub capped: bool,
    pub since_s: f64,
    pub for_s: f64,
}

/// How a grip failed to carry what it had to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SlipKind {
    /// The fingertips turned on the part without turning it (figures in N·m).
    Turning,
    /// The part turned with the body inside the other gripper's grip (N·m).
    BodyTurned,
    /// A grip slid along its part while the separation moved (N).
    Along,
}

/// A slip: which gripper, on which part, its friction capacity against the load it had to carry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Slip {
    pub gripper: usize,
    pub part: usize,
    pub kind: SlipKind,
    pub capacity: f64,
    pub load: f64,
    /// Grip normal force (N) when the worst of it happened.
    pub normal_n: f64,
    pub for_s: f64,
}

/// A gripper whose pads met a wider part and closed on it instead of the one they were on:
/// holding one part, they reached a wider one; or closing, they were mostly on one part but
/// reached a wider one by less.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Interference {
    pub gripper: usize,
    /// The widest part in the pads' band, which the jaw closed on, and how far they overlap it.
    pub closed_on: usize,
    pub overlap_mm: f64,
    /// The part the pads held until then, or (closing) the one they overlapped most.
    pub also: usize,
    /// Met while closing (not while holding `also`): how far the pads overlapped `also`.
    pub closing_on_mm: Option<f64>,
    /// The pads' band along z and the part's z range then (hand frame).
    pub band_mm: [f64; 2],
    pub part_z_mm: [f64; 2],
}

/// What one joint did in one physics step, as the diagnosis needs it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointObs {
    pub x_mm: f64,
    pub v_mm_s: f64,
    pub goal_mm: f64,
    /// Effort cap as a fraction of stall (0 with torque off).
    pub effort: f64,
    pub held: Held,
}

/// The world's account of what held things back during the current command.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Diagnosis {
    /// Finished episodes (one per joint and kind of stop, latest figures).
    pub stops: Vec<ShortStop>,
    pub slips: Vec<Slip>,
    pub interference: Vec<Interference>,
    #[serde(skip)]
    current: [Option<ShortStop>; JOINT_COUNT],
}

impl Diagnosis {
    /// Forgets everything (a new command is judged on its own).
    pub fn clear(&mut self) {
        *self = Diagnosis::default();
    }

    /// Takes one physics step's joints at world time `t_s`.
    pub fn observe(&mut self, t_s: f64, dt: f64, joints: &[JointObs; JOINT_COUNT]) {
        for (j, o) in joints.iter().enumerate() {
            let h = &o.held;
            let dead_band = if h.settle_mm.is_finite() {
                h.settle_mm
            } else {
                0.0
            };
            let short = (o.goal_mm - o.x_mm).abs() > SHORT_MM + dead_band;
            let still = o.v_mm_s.abs() < STILL_MM_S;
            let stop = (short && still && o.effort > 0.0)
                .then(|| classify(o))
                .flatten();
            let Some(stop) = stop else {
                if let Some(done) = self.current[j].take() {
                    self.keep_stop(done);
                }
                continue;
            };
            match &mut self.current[j] {
                Some(c) if c.stop.key() == stop.key() => {
                    c.stop = stop;
                    c.at_mm = o.x_mm;
                    c.goal_mm = o.goal_mm;
                    c.motor_n = o.held.motor_n;
                    c.effort = o.effort;
                    c.capped = o.held.capped;
                    c.for_s += dt;
                }
                c => {
                    if let Some(done) = c.take() {
                        self.keep_stop(done);
                    }
                    self.current[j] = Some(ShortStop {
                        joint: j,
                        stop,
                        at_mm: o.x_mm,
                        goal_mm: o.goal_mm,
                        motor_n: o.held.motor_n,
                        effort: o.effort,
                        capped: o.held.capped,
                        since_s: t_s,
                        for_s: dt,
                    });
                }
            }
        }
    }

    fn keep_stop(&mut self, s: ShortStop) {
        if s.for_s < HELD_S {
            return;
        }
        match self
            .stops
            .iter_mut()
            .find(|k| k.joint == s.joint && k.stop.key() == s.stop.key())
        {
            Some(k) => {
                let total = k.for_s + s.for_s;
                *k = s;
                k.for_s = total;
            }
            None => {
                if self.stops.len() < KEEP {
                    self.stops.push(s);
                }
            }
        }
    }

    /// Records `dt` seconds of a slip; keeps the worst shortfall's figures.
    pub fn slip(&mut self, s: Slip, dt: f64) {
        match self
            .slips
            .iter_mut()
            .find(|k| k.gripper == s.gripper && k.part == s.part && k.kind == s.kind)
        {
            Some(k) => {
                let total = k.for_s + dt;
                if s.load - s.capacity > k.load - k.capacity {
                    *k = s;
                }
                k.for_s = total;
            }
            None => {
                if self.slips.len() < KEEP {
                    self.slips.push(Slip { for_s: dt, ..s });
                }
            }
        }
    }

    /// Records that a gripper's pads met a second part.
    pub fn interfere(&mut self, i: Interference) {
        let known = self
            .interference
            .iter()
            .any(|k| k.gripper == i.gripper && k.closed_on == i.closed_on && k.also == i.also);
        if !known && self.interference.len() < KEEP {
            self.interference.push(i);
        }
    }

    /// Every stop episode, the ones still going included.
    pub fn all_stops(&self) -> Vec<ShortStop> {
        let mut v = self.stops.clone();
        for c in self.current.iter().flatten() {
            if c.for_s < HELD_S {
                continue;
            }
            match v
                .iter_mut()
                .find(|k| k.joint == c.joint && k.stop.key() == c.stop.key())
            {
                Some(k) => {
                    let total = k.for_s + c.for_s;
                    *k = *c;
                    k.for_s = total;
                }
                None => v.push(*c),
            }
        }
        v.sort_by(|a, b| a.since_s.total_cmp(&b.since_s));
        v
    }

    /// The causes in words, for a failed verdict judged by `criteria`. A jaw resting on the
    /// part it grasps is the grasp, not a cause, unless the part is a squeeze mechanism (the jaw
    /// is what moves it). Pads that closed on the edge of a wider part count only if the task
    /// does not work on that part but does on the one they were mostly on (an aux jaw meant
    /// for a cap that closed on the body's rim; not one meant for an ejector above a plunger).
    pub fn lines(&self, spec: &ObjectSpec, criteria: &[Criterion]) -> Vec<String> {
        let name = |i: usize| spec.parts.get(i).map_or("?", |p| p.name.as_str());
        let judged = |i: usize| criteria.iter().any(|c| c.part == name(i));
        let mut out = vec![];
        for i in &self.interference {
            if i.closing_on_mm.is_some() && (judged(i.closed_on) || !judged(i.also)) {
                continue;
            }
            if let Some(on) = i.closing_on_mm {
                out.push(format!(
                    "{} pads (z {:.1} to {:.1} mm) were on `{}` by {:.1} mm but reached `{}` (z {:.1} to {:.1} mm) by {:.1} mm: the jaw closed on the wider `{}`",
                    GRIPPER_NAMES[i.gripper],
                    i.band_mm[0],
                    i.band_mm[1],
                    name(i.also),
                    on,
                    name(i.closed_on),
                    i.part_z_mm[0],
                    i.part_z_mm[1],
                    i.overlap_mm,
                    name(i.closed_on)
                ));
                continue;
            }
            out.push(format!(
                "{} pads (z {:.1} to {:.1} mm) overlapped `{}` (z {:.1} to {:.1} mm) by {:.1} mm while holding `{}`: the jaw closed on the wider `{}`",
                GRIPPER_NAMES[i.gripper],
                i.band_mm[0],
                i.band_mm[1],
                name(i.closed_on),
                i.part_z_mm[0],
                i.part_z_mm[1],
                i.overlap_mm,
                name(i.also),
                name(i.closed_on)
            ));
        }
        for s in self.all_stops() {
            let jaw = s.joint == 0 || s.joint == 4;
            if let Stop::Contact { part } = s.stop {
                let squeeze = matches!(
                    spec.parts.get(part).and_then(|p| p.mechanism.as_ref()),
                    Some(Mechanism::Squeeze { .. })
                );
                if jaw && !squeeze {
                    continue;
                }
            }
            out.push(stop_line(&s, spec));
        }
        for s in self.slips.iter().filter(|s| s.for_s >= SLIP_S) {
            let g = GRIPPER_NAMES[s.gripper];
            out.push(match s.kind {
                SlipKind::Turning => format!(
                    "{g} fingertips slipped on `{}` for {:.2} s: friction capacity {:.3} N·m (2 × μ {} × {:.1} N at its radius) against {:.3} N·m to turn it",
                    name(s.part), s.for_s, s.capacity, spec.mu, s.normal_n, s.load
                ),
                SlipKind::BodyTurned => format!(
                    "`{}` turned with the body for {:.2} s: the {} grip on the body holds {:.3} N·m against {:.3} N·m",
                    name(s.part),
                    s.for_s,
                    GRIPPER_NAMES[1 - s.gripper],
                    s.capacity,
                    s.load
                ),
                SlipKind::Along => format!(
                    "{g} grip slid along `{}` for {:.2} s while the separation moved: friction capacity {:.1} N (2 × μ {} × {:.1} N) against {:.1} N of load",
                    name(s.part), s.for_s, s.capacity, spec.mu, s.normal_n, s.load
                ),
            });
        }
        out
    }
}

/// What held the joint, from its step's report.
fn classify(o: &JointObs) -> Option<Stop> {
    let h = &o.held;
    if let Some((kind, _)) = h.barrier {
        return Some(match kind {
            BarrierKind::Travel => Stop::Travel {
                upper: o.goal_mm > o.x_mm,
            },
            BarrierKind::Part(part) => Stop::Contact { part },
            BarrierKind::EndStop(part) => Stop::EndStop { part },
            BarrierKind::Fixture => Stop::Fixture,
        });
    }
    // No barrier: the motor's push (at its cap, or what the position loop gives at this error)
    // loses to friction and the load. Drag always resists; a bias only when it pushes back.
    let against = (-h.load.bias_n * h.motor_n.signum()).max(0.0);
    if !h.capped && against <= 0.0 {
        // Still moving off, or settling: nothing holds it.
        return None;
    }
    Some(Stop::Stall {
        friction_n: h.friction_n,
        load_n: h.load.drag_n.max(0.0) + against,
        part: h.load.part,
    })
}

/// For a fingertip that stalled rolling a part that turns (a thread, a screw): the torque the
/// two fingertips could give at the part's radius against the torque it took, in N·m.
fn turning(s: &ShortStop, spec: &ObjectSpec, part: usize, friction_n: f64, load_n: f64) -> String {
    const FINGERTIPS: [usize; 4] = [1, 2, 5, 6];
    let Some(p) = spec.parts.get(part) else {
        return String::new();
    };
    let resisting = match p.mechanism {
        Some(Mechanism::Thread {
            torque_nm,
            breakaway_nm,
            ..
        }) => format!("its thread's breakaway {breakaway_nm:.3} N·m, running {torque_nm:.3} N·m"),
        Some(Mechanism::Rotary { torque_nm, .. }) => {
            format!("its running torque {torque_nm:.3} N·m")
        }
        _ => return String::new(),
    };
    if !FINGERTIPS.contains(&s.joint) {
        return String::new();
    }
    let r_m = p.diameter_mm / 2000.0;
    // Each of the two pads drags the part with what its motor has left over the rail's friction;
    // the part's load is that drag per pad.
    let give = 2.0 * (s.motor_n.abs() - friction_n).max(0.0) * r_m;
    let need = 2.0 * load_n * r_m;
    format!(
        ": the fingertips could turn `{}` with at most {give:.3} N·m (2 × ({:.1} N − {friction_n:.1} N) \
         at {:.1} mm) against {need:.3} N·m to turn it ({resisting})",
        p.name,
        s.motor_n.abs(),
        p.diameter_mm / 2.0
    )
}

fn stop_line(s: &ShortStop, spec: &ObjectSpec) -> String {
    let name = |i: usize| spec.parts.get(i).map_or("?", |p| p.name.as_str());
    let head = format!(
        "{} stopped at {:.2} mm, {:.2} mm short of its goal {:.2} mm (for {:.2} s)",
        JOINT_NAMES[s.joint],
        s.at_mm,
        (s.goal_mm - s.at_mm).abs(),
        s.goal_mm,
        s.for_s
    );
    let effort = format!(
        "{}effort cap {:.0}/1000, {:.1} N",
        if s.capped { "at its " } else { "under its " },
        s.effort * 1000.0,
        s.motor_n.abs()
    );
    match s.stop {
        Stop::Travel { upper } => format!(
            "{head}: at the {} end of its travel ({effort})",
            if upper { "far" } else { "near" }
        ),
        Stop::Contact { part } => format!("{head}: against `{}` ({effort})", name(part)),
        Stop::EndStop { part } => {
            let range = match spec.parts.get(part).and_then(|p| p.mechanism.as_ref()) {
                Some(Mechanism::Linear { range_mm, .. }) => {
                    format!(", range [{}, {}] mm", range_mm[0], range_mm[1])
                }
                _ => String::new(),
            };
            format!(
                "{head}: at the end stop of `{}`'s mechanism{range} ({effort})",
                name(part)
            )
        }
        Stop::Stall {
            friction_n,
            load_n,
            part,
        } => {
            let what = part.map_or(String::new(), |p| {
                format!(" and {load_n:.1} N from `{}`'s mechanism", name(p))
            }) + &part
                .map_or(String::new(), |p| turning(s, spec, p, friction_n, load_n));
            if s.capped {
                format!(
                    "{head}: stalled at its effort cap ({:.0}/1000, {:.1} N) against the rail's {friction_n:.1} N of friction{what}",
                    s.effort * 1000.0,
                    s.motor_n.abs()
                )
            } else {
                format!(
                    "{head}: held by a load its position loop does not beat ({:.1} N at this error, under its cap {:.0}/1000) against the rail's {friction_n:.1} N of friction{what}",
                    s.motor_n.abs(),
                    s.effort * 1000.0
                )
            }
        }
        Stop::Fixture => format!("{head}: against a fixture ({effort})"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::physics::Load;

    fn obs(x: f64, goal: f64, held: Held) -> JointObs {
        JointObs {
            x_mm: x,
            v_mm_s: 0.0,
            goal_mm: goal,
            effort: 0.5,
            held,
        }
    }

    fn run(d: &mut Diagnosis, j: usize, o: JointObs, secs: f64) {
        let free = JointObs {
            x_mm: 1.0,
            goal_mm: 1.0,
            ..JointObs::default()
        };
        for k in 0..(secs / 0.001) as usize {
            let mut all = [free; JOINT_COUNT];
            all[j] = o;
            d.observe(k as f64 * 0.001, 0.001, &all);
        }
    }

    #[test]
    fn a_joint_held_short_is_an_episode_and_a_reached_goal_is_not() {
        let mut d = Diagnosis::default();
        let at_stop = Held {
            capped: true,
            motor_n: 80.0,
            barrier: Some((BarrierKind::EndStop(1), 60.0)),
            settle_mm: 0.5,
            friction_n: 20.0,
            ..Held::default()
        };
        run(&mut d, 3, obs(30.0, 40.0, at_stop), 0.2);
        let s = d.all_stops();
        assert_eq!(s.len(), 1, "{s:?}");
        assert_eq!(s[0].stop, Stop::EndStop { part: 1 });
        assert!((s[0].for_s - 0.2).abs() < 0.002, "{}", s[0].for_s);
        // Within its dead band (0.5 mm) plus 1 mm of its goal: not short.
        let mut d = Diagnosis::default();
        run(&mut d, 3, obs(38.6, 40.0, at_stop), 0.2);
        assert!(d.all_stops().is_empty());
        // Too brief to count.
        let mut d = Diagnosis::default();
        run(&mut d, 3, obs(30.0, 40.0, at_stop), 0.02);
        assert!(d.all_stops().is_empty());
    }

    #[test]
    fn a_stall_counts_the_load_that_pushes_back_only() {
        let spring = Held {
            capped: true,
            motor_n: -50.0,
            friction_n: 20.0,
            load: Load {
                drag_n: 5.0,
                bias_n: 25.0,
                part: Some(1),
            },
            ..Held::default()
        };
        let Some(Stop::Stall { load_n, part, .. }) = classify(&obs(30.0, 20.0, spring)) else {
            panic!("a stall");
        };
        assert_eq!((load_n, part), (30.0, Some(1)));
        let helping = Held {
            motor_n: 50.0,
            ..spring
        };
        let Some(Stop::Stall { load_n, .. }) = classify(&obs(30.0, 40.0, helping)) else {
            panic!("a stall");
        };
        assert_eq!(load_n, 5.0, "a bias along the push does not resist it");
        let travel = Held {
            barrier: Some((BarrierKind::Travel, 10.0)),
            ..spring
        };
        assert_eq!(
            classify(&obs(0.0, -5.0, travel)),
            Some(Stop::Travel { upper: false })
        );
        let free = Held::default();
        assert_eq!(
            classify(&obs(30.0, 40.0, free)),
            None,
            "uncapped, no barrier, no load against it: moving"
        );
        let spring_uncapped = Held {
            capped: false,
            ..spring
        };
        assert!(
            matches!(
                classify(&obs(30.0, 20.0, spring_uncapped)),
                Some(Stop::Stall { .. })
            ),
            "a spring holds it under its cap"
        );
    }

    #[test]
    fn slips_keep_the_worst_figures_and_add_up_time() {
        let mut d = Diagnosis::default();
        let s = Slip {
            gripper: 1,
            part: 1,
            kind: SlipKind::Along,
            capacity: 20.0,
            load: 25.0,
            normal_n: 12.5,
            for_s: 0.0,
        };
        d.slip(s, 0.001);
        d.slip(
            Slip {
                capacity: 18.0,
                ..s
            },
            0.001,
        );
        d.slip(
            Slip {
                capacity: 19.0,
                ..s
            },
            0.001,
        );
        assert_eq!(d.slips.len(), 1);
        assert_eq!(d.slips[0].capacity, 18.0);
        assert!((d.slips[0].for_s - 0.003).abs() < 1e-12);
    }
}
