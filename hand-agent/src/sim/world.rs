//! The simulated world of one object in one hand: which part each gripper touches, the normal
//! force it presses with, and what the object's mechanisms (thread, rotary, linear, squeeze) do
//! under the fingertips, coupled through contact and friction (tangential force up to mu times
//! the grip force, slip beyond). Success is read from this state, never from a procedure.
//!
//! Each 1 ms physics step the bank asks [`ObjectWorld::loads`] for the barriers and loads the
//! object puts on the seven joints (from the joint positions before the step), steps the
//! servos, then calls [`ObjectWorld::advance`] with the positions before and after, which moves
//! the mechanisms by what the fingertips did while they stuck.
//!
//! Simplifications, stated: parts are rigid cylinders except a squeeze part; a cap's axial rise
//! as it unscrews is absorbed by the pads (no force on q3); pads never collide with parts while
//! sweeping, only contact when the jaw closes on the part its band overlaps.

use serde::Serialize;
use tasks::object::{Criterion, Mechanism, ObjectSpec, Quantity};
use tasks::JOINT_COUNT;

use super::diagnosis::{Diagnosis, Interference, JointObs, Slip, SlipKind};
use super::physics::{Barrier, BarrierKind, Load};

/// Standard gravity.
const G: f64 = 9.81;
/// A pad touches a part only if their z ranges overlap by this much.
const MIN_OVERLAP_MM: f64 = 3.0;
/// A contact line must be this far inside a pad's ends along x.
const PAD_MARGIN_MM: f64 = 2.0;
/// Torque of a part spinning free (no thread left, a clutch slipping).
const FREE_TORQUE_NM: f64 = 0.002;
/// The object is lifted (the arm takes it off its holder) once held at this multiple of its weight ...
const LIFT_MARGIN: f64 = 1.5;
/// ... for this long; dropped if held below its weight this long.
const LIFT_S: f64 = 0.2;
const DROP_S: f64 = 0.1;
/// A detached cap turned closed within this height of its seat catches the thread.
const CAP_REST_MM: f64 = 2.0;
/// A detached cap let go of within this height of its seat drops back onto it.
const CAP_DROP_MM: f64 = 10.0;
/// A thread seated within this many turns is closed.
pub const SEATED_TURNS: f64 = 0.02;

/// The fingertip pads' geometry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pads {
    pub length_mm: f64,
    pub height_mm: f64,
}

/// The state of one part's mechanism.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct PartState {
    /// Thread: turns out from seated; rotary: turns turned (positive counter-clockwise).
    pub turns: f64,
    /// Linear: displacement (mm); thread with a press: axial press depth (negative).
    pub disp_mm: f64,
    pub max_disp_mm: f64,
    pub min_disp_mm: f64,
    /// Squeeze: travel now and the most reached.
    pub travel_mm: f64,
    pub max_travel_mm: f64,
    pub detached: bool,
    /// A detached cap carried by the aux gripper: how far above its seat it is (mm) ...
    pub z_offset_mm: f64,
    /// ... and how far off the object's axis, along the fingertips' slide (mm).
    pub x_offset_mm: f64,
    /// A detached part let go of too high above its seat: it fell off.
    pub fallen: bool,
    /// Seconds the fingertips spent slipping on this part while driving it.
    pub slip_s: f64,
    /// Rotary: turns when the current command began (its verdict counts turns since then).
    pub turns_base: f64,
    /// Linear, held against the body at an end of its range: how far the separation has pushed
    /// past that end stop (mm, signed like the displacement); the stop pushes back by it.
    pub over_mm: f64,
    /// Thread: turns the cap was turned open after it came free (how much the procedure's
    /// turns exceeded what the thread needed).
    pub spare_turns: f64,
}

/// What a gripper holds this step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Grip {
    pub part: usize,
    pub normal_n: f64,
}

/// One object in one hand.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectWorld {
    pub spec: ObjectSpec,
    pub pads: Pads,
    pub parts: Vec<PartState>,
    pub grips: [Option<Grip>; 2],
    pub lifted: bool,
    pub dropped: bool,
    /// Notes of what went wrong, in order (first of each kind).
    pub events: Vec<String>,
    /// Whether a gripper has ever pressed on each part.
    pub held_ever: Vec<bool>,
    /// What held joints short, which pads slipped or met two parts, during this command.
    pub diagnosis: Diagnosis,
    pub t_s: f64,
    lift_s: f64,
    drop_s: f64,
}

/// What a gripper's pads overlap: the part the jaw closes on, by how much, and a second part.
#[derive(Debug, Clone, Copy)]
struct Met {
    part: usize,
    overlap_mm: f64,
    also: Option<(usize, f64)>,
    band: [f64; 2],
}

/// A gripper's joints: (jaw, fingertip a, fingertip b).
const GRIPPERS: [(usize, usize, usize); 2] = [(0, 1, 2), (4, 5, 6)];

impl ObjectWorld {
    /// The object as placed (already perturbed, if at all), in a hand with these pads.
    pub fn new(spec: ObjectSpec, pads: Pads) -> Self {
        let parts = spec
            .parts
            .iter()
            .map(|p| {
                let mut s = PartState::default();
                if let Some(Mechanism::Thread { initial_turns, .. }) = p.mechanism {
                    s.turns = initial_turns;
                }
                s
            })
            .collect();
        let n = spec.parts.len();
        ObjectWorld {
            held_ever: vec![false; n],
            spec,
            pads,
            parts,
            grips: [None, None],
            lifted: false,
            dropped: false,
            events: vec![],
            diagnosis: Diagnosis::default(),
            t_s: 0.0,
            lift_s: 0.0,
            drop_s: 0.0,
        }
    }

    fn note(&mut self, what: String) {
        if !self.events.iter().any(|e| e == &what) {
            self.events.push(what);
        }
    }

    /// Current z range of a part (a linear part moves with its displacement).
    fn part_z(&self, i: usize) -> [f64; 2] {
        let p = &self.spec.parts[i];
        let dz = match p.mechanism {
            Some(Mechanism::Linear { .. }) => self.parts[i].disp_mm,
            Some(Mechanism::Thread { .. }) => self.parts[i].z_offset_mm,
            _ => 0.0,
        };
        [p.z_mm[0] + dz, p.z_mm[1] + dz]
    }

    /// The part a gripper's pads would close on (the widest one inside its band and pads) with
    /// its overlap, the next widest if the pads meet a second part, and the band.
    fn candidate(&self, g: usize, q: &[f64; JOINT_COUNT]) -> Option<Met> {
        let (_, a, b) = GRIPPERS[g];
        let z0 = if g == 0 { 0.0 } else { q[3] };
        let band = [z0, z0 + self.pads.height_mm];
        let covers = |qi: f64, x: f64| {
            x >= qi + PAD_MARGIN_MM && x <= qi + self.pads.length_mm - PAD_MARGIN_MM
        };
        let mut met: Vec<(usize, f64)> = (0..self.spec.parts.len())
            .filter_map(|i| {
                let z = self.part_z(i);
                let overlap = band[1].min(z[1]) - band[0].max(z[0]);
                let x = self.spec.parts[i].x_mm + self.parts[i].x_offset_mm;
                // A detached part that fell off is gone; one let go just above its seat dropped
                // back onto it and is still there.
                let gone = self.parts[i].fallen && self.grips[g].is_none_or(|h| h.part != i);
                (overlap >= MIN_OVERLAP_MM && covers(q[a], x) && covers(q[b], x) && !gone)
                    .then_some((i, overlap))
            })
            .collect();
        // Widest first; among equals the last listed (as `max_by` picked before).
        met.sort_by(|&(i, _), &(j, _)| {
            self.spec.parts[j]
                .diameter_mm
                .total_cmp(&self.spec.parts[i].diameter_mm)
                .then(j.cmp(&i))
        });
        let &(part, overlap_mm) = met.first()?;
        Some(Met {
            part,
            overlap_mm,
            also: met.get(1).copied(),
            band,
        })
    }

    /// Jaw barriers, bias and grip normal force for gripper `g` on part `i` at jaw position `x`.
    fn jaw_contact(&self, i: usize, x: f64) -> (Vec<Barrier>, Load, f64) {
        let p = &self.spec.parts[i];
        let r = p.diameter_mm / 2.0;
        match p.mechanism {
            Some(Mechanism::Squeeze {
                travel_mm,
                preload_n,
                spring_n_per_mm,
            }) => {
                let hard = (p.diameter_mm - travel_mm) / 2.0;
                let soft = Barrier {
                    at_mm: r,
                    blocks_below: true,
                    // travel = 2 (r - x): force = k * travel
                    stiffness_n_per_mm: 2.0 * spring_n_per_mm,
                    kind: BarrierKind::Part(i),
                };
                let stop = Barrier {
                    at_mm: hard,
                    blocks_below: true,
                    stiffness_n_per_mm: p.stiffness_n_per_mm,
                    kind: BarrierKind::EndStop(i),
                };
                let inside = x < r;
                let bias = if inside { preload_n } else { 0.0 };
                let n = if inside {
                    preload_n
                        + 2.0 * spring_n_per_mm * (r - x)
                        + p.stiffness_n_per_mm * (hard - x).max(0.0)
                } else {
                    0.0
                };
                (
                    vec![soft, stop],
                    Load {
                        drag_n: 0.0,
                        bias_n: bias,
                        part: Some(i),
                    },
                    n,
                )
            }
            _ => (
                vec![Barrier {
                    at_mm: r,
                    blocks_below: true,
                    stiffness_n_per_mm: p.stiffness_n_per_mm,
                    kind: BarrierKind::Part(i),
                }],
                Load::default(),
                (p.stiffness_n_per_mm * (r - x)).max(0.0),
            ),
        }
    }

    /// Index of the body (the part with no mechanism), if any.
    fn body(&self) -> Option<usize> {
        self.spec.parts.iter().position(|p| p.mechanism.is_none())
    }

    fn gripper_on(&self, part: usize) -> Option<usize> {
        (0..2).find(|&g| self.grips[g].is_some_and(|h| h.part == part && h.normal_n > 0.0))
    }

    /// Tangential friction capacity of gripper g (two pads): 2 mu N.
    fn capacity(&self, g: usize) -> f64 {
        self.grips[g].map_or(0.0, |h| 2.0 * self.spec.mu * h.normal_n)
    }

    /// Barriers and loads on each joint for this step.
    #[allow(clippy::needless_range_loop)] // g indexes grips, GRIPPERS and the output alike
    pub fn loads(
        &mut self,
        q: &[f64; JOINT_COUNT],
        v: &[f64; JOINT_COUNT],
    ) -> [(Vec<Barrier>, Load); JOINT_COUNT] {
        let mut out: [(Vec<Barrier>, Load); JOINT_COUNT] = Default::default();
        for g in 0..2 {
            let jaw = GRIPPERS[g].0;
            let met = self.candidate(g, q);
            let before = self.grips[g].filter(|h| h.normal_n > 0.0);
            self.grips[g] = met.map(|Met { part: i, .. }| {
                let (bars, load, n) = self.jaw_contact(i, q[jaw]);
                out[jaw] = (bars, load);
                Grip {
                    part: i,
                    normal_n: n,
                }
            });
            // Interference: pads that held one part meet a wider one and close on it instead;
            // or pads mostly on one part close on a wider one they only reach the edge of.
            if let (Some(m), Some(grip), Some((also, also_mm))) =
                (met, self.grips[g], met.and_then(|m| m.also))
            {
                let switched = before.is_some_and(|was| was.part == also && m.part != was.part);
                let edge = before.is_none() && m.overlap_mm < also_mm;
                if grip.normal_n > 0.0 && (switched || edge) {
                    self.diagnosis.interfere(Interference {
                        gripper: g,
                        closed_on: m.part,
                        overlap_mm: m.overlap_mm,
                        also,
                        closing_on_mm: edge.then_some(also_mm),
                        band_mm: m.band,
                        part_z_mm: self.part_z(m.part),
                    });
                }
            }
        }
        for g in 0..2 {
            let Some(grip) = self.grips[g] else { continue };
            if grip.normal_n <= 0.0 {
                continue;
            }
            let (_, a, b) = GRIPPERS[g];
            if let Some((drag, _)) = self.rotary_drag(g, grip.part, v[a] - v[b]) {
                out[a].1.drag_n += drag;
                out[b].1.drag_n += drag;
                out[a].1.part = Some(grip.part);
                out[b].1.part = Some(grip.part);
            }
        }
        if let Some((bars, load)) = self.linear_load(q) {
            out[3].0.extend(bars);
            out[3].1.drag_n += load.drag_n;
            out[3].1.bias_n += load.bias_n;
            out[3].1.part = load.part;
        }
        out
    }

    /// A screw whose head has reached its seat.
    fn seated(&self, i: usize) -> bool {
        match self.spec.parts[i].mechanism {
            Some(Mechanism::Rotary {
                depth_per_rev_mm,
                seat_mm: Some(seat),
                ..
            }) => self.parts[i].turns * depth_per_rev_mm >= seat - 1e-9,
            _ => false,
        }
    }

    /// The torque resisting rotation of part `i` now, and the torque the reacting grip can give.
    fn rotary_torques(&self, g: usize, i: usize, closing: bool) -> Option<(f64, f64)> {
        let p = &self.spec.parts[i];
        let s = &self.parts[i];
        let other = 1 - g;
        // A second gripper on the same part holds it still: its grip must slip for it to turn.
        let held_by_other = self.grips[other]
            .filter(|h| h.part == i && h.normal_n > 0.0)
            .map_or(0.0, |_| self.capacity(other) * p.diameter_mm / 2000.0);
        let body_reaction = || {
            self.body()
                .and_then(|b| self.gripper_on(b).filter(|&gb| gb != g).map(|gb| (gb, b)))
                .map_or(0.0, |(gb, b)| {
                    self.capacity(gb) * self.spec.parts[b].diameter_mm / 2000.0
                })
        };
        match p.mechanism {
            Some(Mechanism::Thread {
                torque_nm,
                breakaway_nm,
                press_n,
                ..
            }) => {
                if s.detached {
                    return Some((FREE_TORQUE_NM + held_by_other, f64::INFINITY));
                }
                let pressed = press_n <= 0.0 || self.press_force(i) >= press_n;
                let t = if !pressed {
                    FREE_TORQUE_NM
                } else if s.turns <= SEATED_TURNS {
                    if closing {
                        4.0 * breakaway_nm
                    } else {
                        breakaway_nm
                    }
                } else {
                    torque_nm
                };
                Some((t + held_by_other, body_reaction()))
            }
            Some(Mechanism::Rotary {
                torque_nm,
                against_body,
                ..
            }) => {
                let react = if against_body {
                    body_reaction()
                } else {
                    f64::INFINITY
                };
                let t = if self.seated(i) {
                    SEATED_SCREW_NM
                } else {
                    torque_nm
                };
                Some((t + held_by_other, react))
            }
            _ => None,
        }
    }

    /// Fingertip drag (per pad) for gripper g rolling part i; `dv` = v_a - v_b.
    fn rotary_drag(&self, g: usize, i: usize, dv: f64) -> Option<(f64, bool)> {
        let r_m = self.spec.parts[i].diameter_mm / 2000.0;
        let (t, react) = self.rotary_torques(g, i, dv < 0.0)?;
        let cap = self.capacity(g) * r_m;
        // Drag per pad: torque / (2 r), in N.
        let per_pad = |torque: f64| torque / (2.0 * r_m);
        Some(if t <= cap && t <= react {
            (per_pad(t), true)
        } else if cap <= react {
            (
                self.spec.mu * self.grips[g].map_or(0.0, |h| h.normal_n),
                false,
            )
        } else {
            (per_pad(react), false)
        })
    }

    /// Axial force pressing part i (a child-safe cap) onto its body.
    fn press_force(&self, i: usize) -> f64 {
        match self.spec.parts[i].mechanism {
            Some(Mechanism::Thread { press_n, .. }) if press_n > 0.0 => {
                (-self.parts[i].disp_mm).max(0.0) * press_stiffness(press_n)
            }
            _ => 0.0,
        }
    }

    /// The linear coupling through q3: a part held by one gripper, the body by the other.
    /// Returns barriers and load on q3, and remembers nothing (advance recomputes).
    fn linear_load(&self, q: &[f64; JOINT_COUNT]) -> Option<(Vec<Barrier>, Load)> {
        let (i, s, range, cfg) = self.linear_pair()?;
        // Past an end stop the stop is where the part met it, behind the joint by the overtravel.
        let d = self.parts[i].disp_mm + self.parts[i].over_mm;
        let cap = self.pair_capacity(i)?;
        let (friction, _, _, hold) = cfg;
        let (need, f_part) = self.linear_need(i, cfg);
        if need > cap {
            return Some((
                vec![],
                Load {
                    drag_n: cap,
                    bias_n: 0.0,
                    part: Some(i),
                },
            ));
        }
        let lim = |d_lim: f64| q[3] + (d_lim - d) / s;
        let stiff = 2000.0;
        let (lo, hi) = (lim(range[0]), lim(range[1]));
        let (qmin, qmax) = if s > 0.0 { (lo, hi) } else { (hi, lo) };
        Some((
            vec![
                Barrier {
                    at_mm: qmin,
                    blocks_below: true,
                    stiffness_n_per_mm: stiff,
                    kind: BarrierKind::EndStop(i),
                },
                Barrier {
                    at_mm: qmax,
                    blocks_below: false,
                    stiffness_n_per_mm: stiff,
                    kind: BarrierKind::EndStop(i),
                },
            ],
            Load {
                drag_n: friction + hold,
                bias_n: s * f_part,
                part: Some(i),
            },
        ))
    }

    /// The linearly coupled part held against the body: (part, sign of d per q3, range,
    /// (friction, spring, preload, hold)).
    #[allow(clippy::type_complexity)]
    fn linear_pair(&self) -> Option<(usize, f64, [f64; 2], (f64, f64, f64, f64))> {
        let body = self.body()?;
        let gb = self.gripper_on(body)?;
        let (gp, gh) = (1 - gb, self.grips[1 - gb]?);
        if gh.normal_n <= 0.0 {
            return None;
        }
        let i = gh.part;
        let s = if gp == 1 { 1.0 } else { -1.0 };
        match self.spec.parts[i].mechanism {
            Some(Mechanism::Linear {
                range_mm,
                friction_n,
                spring_n_per_mm,
                preload_n,
                hold_n,
                release_mm,
                ..
            }) if !self.parts[i].detached => {
                let hold = if release_mm.is_some() { hold_n } else { 0.0 };
                Some((
                    i,
                    s,
                    range_mm,
                    (friction_n, spring_n_per_mm, preload_n, hold),
                ))
            }
            Some(Mechanism::Thread { press_n, .. }) if press_n > 0.0 && !self.parts[i].detached => {
                Some((
                    i,
                    s,
                    [-PRESS_TRAVEL_MM, 0.0],
                    (0.0, press_stiffness(press_n), 0.0, 0.0),
                ))
            }
            _ => None,
        }
    }

    /// The force a linear part needs to move (friction, press fit, spring and preload), and the
    /// part's own force along its axis.
    fn linear_need(&self, i: usize, cfg: (f64, f64, f64, f64)) -> (f64, f64) {
        let d = self.parts[i].disp_mm;
        let (friction, spring, preload, hold) = cfg;
        let f_part = -(spring * d
            + if d.abs() > 1e-9 {
                preload.copysign(d)
            } else {
                0.0
            });
        (friction + hold + f_part.abs(), f_part)
    }

    /// The weaker of the two grips of a linear pair that slid, with its capacity and the load.
    fn linear_slip(&self, i: usize) -> Option<Slip> {
        let (_, _, _, cfg) = self.linear_pair()?;
        let body = self.body()?;
        let gb = self.gripper_on(body)?;
        let gp = self.gripper_on(i)?;
        let g = if self.capacity(gb) <= self.capacity(gp) {
            gb
        } else {
            gp
        };
        Some(Slip {
            gripper: g,
            part: self.grips[g]?.part,
            kind: SlipKind::Along,
            capacity: self.capacity(g),
            load: self.linear_need(i, cfg).0,
            normal_n: self.grips[g]?.normal_n,
            for_s: 0.0,
        })
    }

    fn pair_capacity(&self, i: usize) -> Option<f64> {
        let body = self.body()?;
        let gb = self.gripper_on(body)?;
        let gp = self.gripper_on(i)?;
        Some(self.capacity(gb).min(self.capacity(gp)))
    }

    /// Moves the mechanisms by what the joints did this step; checks lift and drop.
    #[allow(clippy::needless_range_loop)] // g indexes grips and GRIPPERS alike
    pub fn advance(&mut self, q0: &[f64; JOINT_COUNT], q1: &[f64; JOINT_COUNT], dt: f64) {
        self.t_s += dt;
        for g in self.grips.iter().flatten() {
            if g.normal_n > 0.0 {
                self.held_ever[g.part] = true;
            }
        }
        // Rotation under each gripper.
        for g in 0..2 {
            let Some(grip) = self.grips[g] else { continue };
            if grip.normal_n <= 0.0 {
                continue;
            }
            let (_, a, b) = GRIPPERS[g];
            let dd = (q1[a] - q0[a]) - (q1[b] - q0[b]);
            if dd.abs() < 1e-9 {
                continue;
            }
            let i = grip.part;
            let Some((_, stuck)) = self.rotary_drag(g, i, dd) else {
                continue;
            };
            let r = self.spec.parts[i].diameter_mm / 2.0;
            if !stuck {
                if let Some((t, react)) = self.rotary_torques(g, i, dd < 0.0) {
                    let cap = self.capacity(g) * r / 1000.0;
                    let (kind, capacity) = if cap <= react {
                        (SlipKind::Turning, cap)
                    } else {
                        (SlipKind::BodyTurned, react)
                    };
                    self.diagnosis.slip(
                        Slip {
                            gripper: g,
                            part: i,
                            kind,
                            capacity,
                            load: t,
                            normal_n: grip.normal_n,
                            for_s: 0.0,
                        },
                        dt,
                    );
                }
                self.parts[i].slip_s += dt;
                continue;
            }
            let dturns = dd / (2.0 * r) / std::f64::consts::TAU;
            let mech = self.spec.parts[i].mechanism.clone();
            let press = self.press_force(i);
            let st = &mut self.parts[i];
            match mech {
                Some(Mechanism::Thread {
                    engaged_turns,
                    press_n,
                    ..
                }) => {
                    let pressed = press_n <= 0.0 || press >= press_n;
                    if st.detached
                        && dturns < 0.0
                        && st.z_offset_mm.abs() <= CAP_REST_MM
                        && st.x_offset_mm.abs() <= CAP_REST_MM
                    {
                        // A cap held on the mouth and turned closed catches the thread again.
                        st.detached = false;
                        st.turns = engaged_turns;
                        st.z_offset_mm = 0.0;
                        st.x_offset_mm = 0.0;
                    }
                    if st.detached {
                        st.spare_turns += dturns.max(0.0);
                        continue;
                    }
                    if !pressed {
                        continue;
                    }
                    st.turns = (st.turns + dturns).max(0.0);
                    if st.turns >= engaged_turns {
                        st.detached = true;
                    }
                }
                Some(Mechanism::Rotary {
                    depth_per_rev_mm,
                    seat_mm: Some(seat),
                    ..
                }) if depth_per_rev_mm > 0.0 => {
                    st.turns = (st.turns + dturns).min(seat / depth_per_rev_mm);
                }
                Some(Mechanism::Rotary { .. }) => st.turns += dturns,
                _ => {}
            }
        }
        // A detached cap in the aux gripper moves with the separation axis, and sideways with
        // its two fingertips sliding together.
        if let Some(h) = self.grips[1].filter(|h| h.normal_n > 0.0) {
            let i = h.part;
            if self.parts[i].detached
                && matches!(self.spec.parts[i].mechanism, Some(Mechanism::Thread { .. }))
            {
                let (_, a, b) = GRIPPERS[1];
                self.parts[i].z_offset_mm += q1[3] - q0[3];
                self.parts[i].x_offset_mm += 0.5 * ((q1[a] - q0[a]) + (q1[b] - q0[b]));
            }
        }
        // A detached cap let go of drops onto the mouth if it was just above it, else falls off.
        for i in 0..self.parts.len() {
            let held = self
                .grips
                .iter()
                .flatten()
                .any(|h| h.part == i && h.normal_n > 0.0);
            let st = &mut self.parts[i];
            if st.detached && !held && !st.fallen {
                if st.z_offset_mm <= CAP_DROP_MM && st.x_offset_mm.abs() <= CAP_REST_MM {
                    st.z_offset_mm = 0.0;
                } else {
                    st.fallen = true;
                    let name = self.spec.parts[i].name.clone();
                    self.note(format!(
                        "`{name}` let go of {:.0} mm above its seat and {:.0} mm off its axis: it fell off",
                        self.parts[i].z_offset_mm, self.parts[i].x_offset_mm
                    ));
                }
            }
        }
        // Linear coupling through q3.
        if let Some((i, s, range, _)) = self.linear_pair() {
            let dq3 = q1[3] - q0[3];
            let stuck = self
                .linear_load(q0)
                .is_some_and(|(bars, _)| !bars.is_empty());
            if stuck {
                let st = &mut self.parts[i];
                let raw = st.disp_mm + st.over_mm + s * dq3;
                st.disp_mm = raw.clamp(range[0], range[1]);
                st.over_mm = raw - st.disp_mm;
                st.max_disp_mm = st.max_disp_mm.max(st.disp_mm);
                st.min_disp_mm = st.min_disp_mm.min(st.disp_mm);
                if let Some(Mechanism::Linear {
                    release_mm: Some(rel),
                    ..
                }) = self.spec.parts[i].mechanism
                {
                    if st.disp_mm >= rel {
                        st.detached = true;
                    }
                }
            } else if dq3.abs() > 1e-9 {
                self.parts[i].over_mm = 0.0;
                if let Some(slip) = self.linear_slip(i) {
                    self.diagnosis.slip(slip, dt);
                }
                tracing::trace!(
                    part = i,
                    d = self.parts[i].disp_mm,
                    grips = ?self.grips,
                    "linear coupling slips"
                );
                self.parts[i].slip_s += dt;
            }
        }
        // Springs return parts that nothing holds against the body; squeeze travel follows the jaw.
        for i in 0..self.parts.len() {
            let coupled = self.linear_pair().is_some_and(|(p, ..)| p == i);
            if !coupled {
                self.parts[i].over_mm = 0.0;
            }
            match self.spec.parts[i].mechanism {
                Some(Mechanism::Linear {
                    spring_n_per_mm,
                    preload_n,
                    ..
                }) if !coupled && (spring_n_per_mm > 0.0 || preload_n > 0.0) => {
                    self.parts[i].disp_mm = 0.0;
                }
                Some(Mechanism::Thread { press_n, .. }) if press_n > 0.0 && !coupled => {
                    self.parts[i].disp_mm = 0.0;
                }
                Some(Mechanism::Squeeze { travel_mm, .. }) => {
                    let p = &self.spec.parts[i];
                    let jaw = (0..2)
                        .find(|&g| self.grips[g].is_some_and(|h| h.part == i))
                        .map(|g| q1[GRIPPERS[g].0]);
                    let t = jaw.map_or(0.0, |x| (p.diameter_mm - 2.0 * x).clamp(0.0, travel_mm));
                    let st = &mut self.parts[i];
                    st.travel_mm = t;
                    st.max_travel_mm = st.max_travel_mm.max(t);
                }
                _ => {}
            }
        }
        self.weight(dt);
    }

    /// The grippers' friction capacity on attached parts and the object's weight (N): what
    /// holds the object up, against what pulls it down.
    pub fn support(&self) -> (f64, f64) {
        let w = self.spec.mass_g / 1000.0 * G;
        let cap: f64 = (0..2)
            .filter(|&g| self.grips[g].is_some_and(|h| !self.parts[h.part].detached))
            .map(|g| self.capacity(g))
            .sum();
        (cap, w)
    }

    /// Friction capacity holding the object up, against its weight.
    fn weight(&mut self, dt: f64) {
        if self.dropped {
            return;
        }
        let w = self.spec.mass_g / 1000.0 * G;
        let attached = |i: usize| !self.parts[i].detached;
        let cap: f64 = (0..2)
            .filter(|&g| self.grips[g].is_some_and(|h| attached(h.part)))
            .map(|g| self.capacity(g))
            .sum();
        if !self.lifted {
            self.lift_s = if cap >= LIFT_MARGIN * w {
                self.lift_s + dt
            } else {
                0.0
            };
            if self.lift_s >= LIFT_S {
                self.lifted = true;
            }
            return;
        }
        self.drop_s = if cap < w { self.drop_s + dt } else { 0.0 };
        if self.drop_s >= DROP_S {
            self.dropped = true;
            self.note(format!(
                "dropped: grip held {cap:.1} N of friction against {w:.1} N of weight"
            ));
        }
    }

    /// Starts the record a new command is judged on: the running extremes (displacement,
    /// travel) start again from where each part is, a rotary part counts turns from here, and
    /// earlier notes are dropped. States (a thread's turns, detached, lifted) carry on.
    pub fn begin_command(&mut self) {
        for (i, st) in self.parts.iter_mut().enumerate() {
            st.max_disp_mm = st.disp_mm;
            st.min_disp_mm = st.disp_mm;
            st.max_travel_mm = st.travel_mm;
            st.slip_s = 0.0;
            if let Some(Mechanism::Rotary { .. }) = self.spec.parts[i].mechanism {
                st.turns_base = st.turns;
            }
        }
        self.events.clear();
        self.diagnosis.clear();
    }

    /// Takes one physics step's joints (after [`ObjectWorld::advance`]) for the diagnosis.
    pub fn observe(&mut self, joints: &[JointObs; JOINT_COUNT], dt: f64) {
        self.diagnosis.observe(self.t_s, dt, joints);
    }

    /// Every part's state at the end of a command, for the bench world: whether it came off,
    /// its turns (since the command began, for a rotary part) and its displacements.
    pub fn readings(&self) -> Vec<protocol::Reading> {
        let mut out = vec![];
        for p in &self.spec.parts {
            let qs: &[Quantity] = match p.mechanism {
                None => continue,
                Some(Mechanism::Thread { .. }) => {
                    &[Quantity::Detached, Quantity::Turns, Quantity::AsideMm]
                }
                Some(Mechanism::Rotary { .. }) => &[Quantity::Turns],
                Some(Mechanism::Linear { .. }) => &[
                    Quantity::Detached,
                    Quantity::DisplacementMm,
                    Quantity::MinDisplacementMm,
                    Quantity::MaxDisplacementMm,
                ],
                Some(Mechanism::Squeeze { .. }) => &[Quantity::TravelMm, Quantity::MaxTravelMm],
            };
            for &q in qs {
                if let Some(value) = self.quantity(&p.name, q) {
                    out.push(protocol::Reading {
                        part: p.name.clone(),
                        quantity: q,
                        value,
                    });
                }
            }
        }
        out
    }

    /// A world quantity of a part, by the name success criteria use.
    pub fn quantity(&self, part: &str, q: Quantity) -> Option<f64> {
        let i = self.spec.parts.iter().position(|p| p.name == part)?;
        let s = &self.parts[i];
        let rotary = matches!(self.spec.parts[i].mechanism, Some(Mechanism::Rotary { .. }));
        let turns = if rotary {
            s.turns - s.turns_base
        } else {
            s.turns
        };
        Some(match q {
            Quantity::Turns => turns,
            Quantity::DepthMm => match self.spec.parts[i].mechanism {
                Some(Mechanism::Rotary {
                    depth_per_rev_mm,
                    seat_mm,
                    ..
                }) => {
                    // Depth since the command began; a seated head is at its seat exactly.
                    let at = |t: f64| {
                        let d = t * depth_per_rev_mm;
                        seat_mm.map_or(d, |seat| if d >= seat - 1e-9 { seat } else { d })
                    };
                    at(s.turns) - at(s.turns_base)
                }
                _ => return None,
            },
            Quantity::DisplacementMm => s.disp_mm,
            Quantity::MaxDisplacementMm => s.max_disp_mm,
            Quantity::MinDisplacementMm => s.min_disp_mm,
            Quantity::Detached => f64::from(u8::from(s.detached)),
            Quantity::TravelMm => s.travel_mm,
            Quantity::MaxTravelMm => s.max_travel_mm,
            Quantity::AsideMm => s.x_offset_mm,
            Quantity::AngleDeg => match self.spec.parts[i].mechanism {
                Some(Mechanism::Linear {
                    pivot_arm_mm: Some(l),
                    ..
                }) => (s.disp_mm / l).clamp(-1.0, 1.0).asin().to_degrees(),
                _ => return None,
            },
        })
    }

    /// Judges the trial from the world: every criterion, and the object lifted and not dropped.
    /// Returns the failure reasons (empty on success).
    pub fn judge(&self) -> Vec<String> {
        self.judge_with(&self.spec.success)
    }

    /// [`ObjectWorld::judge`] against other criteria (a protocol node's own, e.g. "cap seated").
    pub fn judge_with(&self, criteria: &[Criterion]) -> Vec<String> {
        let mut why = vec![];
        if !self.lifted {
            why.push("never lifted: the grasp did not hold the object's weight".to_string());
        }
        if self.dropped {
            why.push("object dropped".to_string());
        }
        for c in criteria {
            if let Some(msg) = self.check(c) {
                why.push(msg);
                if let Some(i) = self.spec.parts.iter().position(|p| p.name == c.part) {
                    if !self.held_ever[i] {
                        why.push(format!("no gripper ever held `{}`", c.part));
                    }
                }
            }
        }
        why.dedup();
        if !why.is_empty() {
            why.extend(self.events.iter().cloned());
            why.extend(self.diagnosis.lines(&self.spec, criteria));
        }
        why
    }

    /// A short account of a part's mechanism state, for failure reasons.
    fn describe(&self, part: &str) -> String {
        let Some(i) = self.spec.parts.iter().position(|p| p.name == part) else {
            return String::new();
        };
        let s = &self.parts[i];
        match self.spec.parts[i].mechanism {
            Some(Mechanism::Thread { engaged_turns, .. }) => {
                format!("; turned {:.2} of {engaged_turns} engaged turns", s.turns)
            }
            Some(Mechanism::Rotary { .. }) => format!("; turned {:.3} turns", s.turns),
            Some(Mechanism::Linear { .. }) => format!(
                "; displacement now {:.2} mm, reached [{:.2}, {:.2}] mm",
                s.disp_mm, s.min_disp_mm, s.max_disp_mm
            ),
            Some(Mechanism::Squeeze { .. }) => format!(
                "; travel now {:.2} mm, most {:.2} mm",
                s.travel_mm, s.max_travel_mm
            ),
            None => String::new(),
        }
    }

    /// The failure reason of one criterion, if it fails. A criterion that cannot be judged
    /// fails (with that reason): verdicts fail closed.
    fn check(&self, c: &Criterion) -> Option<String> {
        if let Err(e) = c.validate(&self.spec.parts, &self.spec.figures) {
            return Some(format!("cannot be judged: {e}"));
        }
        let Ok((min, max)) = c.bounds(&self.spec.figures) else {
            return Some(format!("cannot be judged: bounds of `{}`", c.part));
        };
        let Some(v) = self.quantity(&c.part, c.quantity) else {
            return Some(format!(
                "cannot be judged: the world has no `{}` of `{}`",
                c.quantity, c.part
            ));
        };
        let low = min.is_some_and(|m| v < m);
        let high = max.is_some_and(|m| v > m);
        (low || high).then(|| {
            let range = match (min, max) {
                (Some(a), Some(b)) => format!("[{a}, {b}]"),
                (Some(a), None) => format!(">= {a}"),
                (None, Some(b)) => format!("<= {b}"),
                (None, None) => String::new(),
            };
            let figures: Vec<&str> = c.figure_names().collect();
            let from = if figures.is_empty() {
                String::new()
            } else {
                format!(", figure {}", figures.join(", "))
            };
            format!(
                "{} {} is {v:.3}, needs {range} ({}{from}){}",
                c.part,
                c.quantity,
                c.means,
                self.describe(&c.part)
            )
        })
    }
}

/// A seated screw head against its surface: far beyond what fingertip friction can turn (a
/// fingertip grip holds tenths of a N·m), so the grip slips instead.
const SEATED_SCREW_NM: f64 = 5.0;

/// A child-safe cap's press: this far down ...
const PRESS_TRAVEL_MM: f64 = 2.0;
/// ... against a spring that reaches the required press force at 1.5 mm.
fn press_stiffness(press_n: f64) -> f64 {
    press_n / 1.5
}
