//! The bench world: the workstation's objects with their poses, each arm's joints (its links and
//! hand frame by forward kinematics), and which hand holds what. Pure: the predictor steps it
//! through a protocol before anything moves, and the orchestrator steps it at run time from the
//! arms' motions and the hands' reports.
//!
//! An object a hand takes rides with that hand: its pose in the hand frame is fixed where the
//! hand closed on it (the grasp transform of its object file, checked against where the hand
//! really is). An object let go of stays where it was, back in its holder if it is there, else
//! it falls onto the bench top if it was above it.
//!
//! Liquid lives here too ([`Liquid`], changed by [`Bench::report`]): each vessel (an object's
//! `[vessel]`, or a reservoir of the workstation) holds a volume, open or closed by its cap; a
//! pipette holds what it drew. Where a pipette's tip is, relative to a vessel's mouth, comes from
//! both objects' geometry and their poses ([`Bench::tip_in`]); the goal of a two-hand pose
//! ([`Bench::tip_goal`]) too.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use protocol::Reading;
use serde::Serialize;
use tasks::liquid::Vessel;
use tasks::object::{ObjectSpec, Quantity};

use arm_adapters::collision::{arm_bodies, object_capsules, Body, Capsule};
use arm_adapters::embodiment::{Arm, Embodiment};
use arm_adapters::workstation::{grasp_frames, Reservoir, Workstation};

/// A hand may close on an object this far (m) from the grasp its object file names.
pub const GRASP_TOLERANCE_M: f64 = 0.005;
/// An object let go of this close (m) to its holder's seat is back in the holder.
pub const HOLDER_CATCH_M: f64 = 0.005;

/// Where an object is.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "place", rename_all = "snake_case")]
pub enum Place {
    /// Standing in its holder.
    Holder,
    /// In a hand: carried by the arm.
    Held {
        arm: String,
        #[serde(skip)]
        in_hand: Isometry3<f64>,
    },
    /// Let go of away from its holder: on the bench top, after falling `fell_m`.
    Bench { fell_m: f64 },
}

/// One object of the workstation.
#[derive(Debug, Clone)]
pub struct BenchObject {
    pub name: String,
    /// The object frame (its seat, z up its axis) in the workstation frame.
    pub pose: Isometry3<f64>,
    pub holder: Isometry3<f64>,
    pub place: Place,
    /// The hand frame in the object frame at grasp (the object file's approach).
    pub grasp: Isometry3<f64>,
    /// The object file (geometry, vessel, pipette).
    pub spec: ObjectSpec,
}

/// An object's pose, as the run record logs it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectPose {
    pub object: String,
    pub xyz_m: [f64; 3],
    pub rpy_deg: [f64; 3],
    #[serde(flatten)]
    pub place: Place,
}

/// Why the bench world refused a change.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BenchError {
    #[error("no arm `{0}` on this embodiment")]
    NoArm(String),
    #[error("no object `{0}` on this workstation")]
    NoObject(String),
    #[error("arm `{arm}`: {got} joint values for {want} joints")]
    Joints {
        arm: String,
        got: usize,
        want: usize,
    },
    #[error("hand on arm `{arm}` closed on `{object}` {off_mm:.1} mm from the grasp its object file names (at most {:.0} mm): the object is not where the hand is", GRASP_TOLERANCE_M * 1000.0)]
    NotAtGrasp {
        arm: String,
        object: String,
        off_mm: f64,
    },
    #[error("`{object}` is already in the hand on arm `{by}`")]
    AlreadyHeld { object: String, by: String },
    #[error("`{0}` is not a pipette (no [pipette] table in its object file)")]
    NotPipette(String),
    #[error("`{0}` is not a vessel (no [vessel] table, and no reservoir of that name)")]
    NotVessel(String),
    #[error("`{object}` is not in a hand: {why}")]
    NotHeld { object: String, why: String },
}

/// The liquid state of the bench.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Liquid {
    /// Each vessel's volume (µL), by object or reservoir name.
    pub vessels: BTreeMap<String, f64>,
    /// Vessels whose cap is on.
    pub closed: Vec<String>,
    /// Vessels whose cap is off but still over the mouth (the hand holds it on the axis).
    pub covered: Vec<String>,
    /// Each pipette: the volume set by its knob, and what it holds (µL).
    pub pipettes: BTreeMap<String, PipetteState>,
    /// Liquid let out anywhere but into a vessel (µL).
    pub spilled_ul: f64,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct PipetteState {
    pub set_ul: f64,
    pub holds_ul: f64,
}

/// Where a pipette's tip is relative to a vessel's mouth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TipPlace {
    /// The tip's distance from the vessel's axis (mm).
    pub lateral_mm: f64,
    /// How far below the rim the tip is (mm; negative: above it).
    pub depth_mm: f64,
    /// Between the tip's axis (pointing out of the tip) and the vessel's axis pointing down.
    pub angle_deg: f64,
    /// The liquid's surface below the rim (mm).
    pub surface_mm: f64,
    /// The tip is inside the bore, below the rim, above the bottom.
    pub inside: bool,
    /// Inside and below the liquid's surface.
    pub in_liquid: bool,
    /// The bore's radius less the tip's (mm): how far off the axis the tip may be.
    pub room_mm: f64,
    /// The mouth is open (its cap off, or it has none) ...
    pub open: bool,
    /// ... and nothing hangs over it (a cap that came off, still on the axis).
    pub covered: bool,
}

/// A detached cap clears a mouth once carried this far beyond its own radius (mm).
pub const CAP_CLEAR_MM: f64 = 2.0;

/// What a pipette's stroke did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stroke {
    pub pipette: String,
    /// Let out on the press (µL), and into which vessel (None: spilled).
    pub dispensed_ul: f64,
    pub into: Option<String>,
    /// Drawn on the release (µL), and from which vessel.
    pub drawn_ul: f64,
    pub from: Option<String>,
}

/// The bench: objects, arms, bench top, reservoirs and liquid.
#[derive(Debug, Clone)]
pub struct Bench {
    pub bench_top_z_m: f64,
    pub objects: Vec<BenchObject>,
    pub reservoirs: Vec<Reservoir>,
    pub liquid: Liquid,
    arms: BTreeMap<String, (Arm, Vec<f64>)>,
}

impl Bench {
    /// Every holder's object standing in it, every arm at home.
    pub fn new(ws: &Workstation, emb: &Embodiment, objects: &[ObjectSpec]) -> Bench {
        let objects = ws
            .holders
            .iter()
            .filter_map(|h| {
                let o = objects.iter().find(|o| o.name == h.object)?;
                Some(BenchObject {
                    name: h.object.clone(),
                    pose: h.pose,
                    holder: h.pose,
                    place: Place::Holder,
                    grasp: grasp_frames(&o.approach).0,
                    spec: o.clone(),
                })
            })
            .collect();
        let arms = emb
            .arms
            .iter()
            .map(|a| (a.name.clone(), (a.clone(), a.home.clone())))
            .collect();
        let mut liquid = Liquid::default();
        for o in &objects {
            let o: &BenchObject = o;
            if let Some(v) = &o.spec.vessel {
                liquid.vessels.insert(o.name.clone(), v.liquid_ul);
                if v.closed_by.is_some() {
                    liquid.closed.push(o.name.clone());
                }
            }
            if let Some(p) = &o.spec.pipette {
                liquid.pipettes.insert(
                    o.name.clone(),
                    PipetteState {
                        set_ul: p.set_ul,
                        holds_ul: 0.0,
                    },
                );
            }
        }
        for r in &ws.reservoirs {
            liquid.vessels.insert(r.name.clone(), r.vessel.liquid_ul);
        }
        Bench {
            bench_top_z_m: ws.bench_top_z_m,
            objects,
            reservoirs: ws.reservoirs.clone(),
            liquid,
            arms,
        }
    }

    fn object_mut(&mut self, name: &str) -> Result<&mut BenchObject, BenchError> {
        self.objects
            .iter_mut()
            .find(|o| o.name == name)
            .ok_or_else(|| BenchError::NoObject(name.into()))
    }

    pub fn object(&self, name: &str) -> Option<&BenchObject> {
        self.objects.iter().find(|o| o.name == name)
    }

    /// The arm's joints now.
    pub fn joints(&self, arm: &str) -> Option<&[f64]> {
        self.arms.get(arm).map(|(_, q)| q.as_slice())
    }

    /// The hand frame on `arm` in the workstation frame.
    pub fn hand_frame(&self, arm: &str) -> Result<Isometry3<f64>, BenchError> {
        let (a, q) = self
            .arms
            .get(arm)
            .ok_or_else(|| BenchError::NoArm(arm.into()))?;
        Ok(a.hand_pose(q))
    }

    /// The arm's links, hand and what it carries now, as the collision model's capsules
    /// (workstation frame, from forward kinematics).
    pub fn bodies(&self, arm: &str) -> Result<Vec<(Body, Capsule)>, BenchError> {
        let (a, q) = self
            .arms
            .get(arm)
            .ok_or_else(|| BenchError::NoArm(arm.into()))?;
        let held = self
            .held_by(arm)
            .map(|o| (o.name.clone(), object_capsules(&o.spec)));
        Ok(arm_bodies(
            a,
            &a.geometry,
            q,
            held.as_ref().map(|(n, c)| (n.as_str(), c.as_slice())),
        ))
    }

    /// What the hand on `arm` holds.
    pub fn held_by(&self, arm: &str) -> Option<&BenchObject> {
        self.objects
            .iter()
            .find(|o| matches!(&o.place, Place::Held { arm: a, .. } if a == arm))
    }

    /// Moves `arm` to `q`; what its hand holds moves with it.
    pub fn set_arm(&mut self, arm: &str, q: &[f64]) -> Result<(), BenchError> {
        let (a, now) = self
            .arms
            .get_mut(arm)
            .ok_or_else(|| BenchError::NoArm(arm.into()))?;
        if q.len() != a.chain.joints.len() {
            return Err(BenchError::Joints {
                arm: arm.into(),
                got: q.len(),
                want: a.chain.joints.len(),
            });
        }
        now.clear();
        now.extend_from_slice(q);
        let hand = a.hand_pose(q);
        for o in &mut self.objects {
            if let Place::Held { arm: by, in_hand } = &o.place {
                if by == arm {
                    o.pose = hand * in_hand;
                }
            }
        }
        Ok(())
    }

    /// The hand on `arm` closed on `object` (its world says it holds it): from now on the
    /// object rides with the hand, where the hand closed on it. Refused if the hand is not at
    /// the object's grasp, within [`GRASP_TOLERANCE_M`]. Returns how far off it was (m).
    pub fn take(&mut self, arm: &str, object: &str) -> Result<f64, BenchError> {
        let hand = self.hand_frame(arm)?;
        let o = self.object_mut(object)?;
        if let Place::Held { arm: by, .. } = &o.place {
            if by == arm {
                return Ok(0.0);
            }
            return Err(BenchError::AlreadyHeld {
                object: object.into(),
                by: by.clone(),
            });
        }
        let off = ((o.pose * o.grasp).translation.vector - hand.translation.vector).norm();
        if off > GRASP_TOLERANCE_M {
            return Err(BenchError::NotAtGrasp {
                arm: arm.into(),
                object: object.into(),
                off_mm: off * 1000.0,
            });
        }
        o.place = Place::Held {
            arm: arm.into(),
            in_hand: hand.inverse() * o.pose,
        };
        Ok(off)
    }

    /// The hand on `arm` opened: what it held stays where it is, back in its holder if it is
    /// there, else on the bench top (upright, where it was over the bench), having fallen if it
    /// was above it. Returns the object and where it ended up.
    pub fn let_go(&mut self, arm: &str) -> Option<(String, Place)> {
        let top = self.bench_top_z_m;
        let o = self
            .objects
            .iter_mut()
            .find(|o| matches!(&o.place, Place::Held { arm: a, .. } if a == arm))?;
        let off = (o.pose.translation.vector - o.holder.translation.vector).norm();
        o.place = if off <= HOLDER_CATCH_M {
            o.pose = o.holder;
            Place::Holder
        } else {
            let t = o.pose.translation.vector;
            let fell_m = (t.z - top).max(0.0);
            let yaw = o.pose.rotation.euler_angles().2;
            o.pose = Isometry3::from_parts(
                Translation3::new(t.x, t.y, top),
                UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
            );
            Place::Bench { fell_m }
        };
        Some((o.name.clone(), o.place.clone()))
    }

    /// A pipette's tip (workstation frame) and the direction it points (out of the tip).
    pub fn tip(&self, pipette: &str) -> Result<(Point3<f64>, Vector3<f64>), BenchError> {
        let o = self
            .object(pipette)
            .ok_or_else(|| BenchError::NoObject(pipette.into()))?;
        let p = o
            .spec
            .pipette
            .as_ref()
            .ok_or_else(|| BenchError::NotPipette(pipette.into()))?;
        let part = o
            .spec
            .parts
            .iter()
            .find(|q| q.name == p.tip_part)
            .ok_or_else(|| BenchError::NotPipette(pipette.into()))?;
        // Part coordinates are in the hand frame at grasp; the grasp takes them to the object's.
        let local = Point3::new(
            part.x_mm / 1000.0,
            0.0,
            (part.z_mm[0] - p.tip_length_mm) / 1000.0,
        );
        let f = o.pose * o.grasp;
        Ok((f * local, -(f.rotation * Vector3::z())))
    }

    /// A vessel's rim centre (workstation frame), its axis pointing up out of it, its geometry
    /// and the liquid in it.
    pub fn mouth(&self, vessel: &str) -> Result<(Point3<f64>, Vector3<f64>, Vessel), BenchError> {
        if let Some(r) = self.reservoirs.iter().find(|r| r.name == vessel) {
            return Ok((r.rim * Point3::origin(), Vector3::z(), r.vessel.clone()));
        }
        let o = self
            .object(vessel)
            .ok_or_else(|| BenchError::NoObject(vessel.into()))?;
        let v = o
            .spec
            .vessel
            .as_ref()
            .ok_or_else(|| BenchError::NotVessel(vessel.into()))?;
        let part = o
            .spec
            .parts
            .iter()
            .find(|q| q.name == v.mouth_part)
            .ok_or_else(|| BenchError::NotVessel(vessel.into()))?;
        let f = o.pose * o.grasp;
        let local = Point3::new(part.x_mm / 1000.0, 0.0, part.z_mm[1] / 1000.0);
        Ok((f * local, f.rotation * Vector3::z(), v.clone()))
    }

    /// Where `pipette`'s tip is relative to `vessel`'s mouth.
    pub fn tip_in(&self, pipette: &str, vessel: &str) -> Result<TipPlace, BenchError> {
        let (tip, dir) = self.tip(pipette)?;
        let (rim, up, v) = self.mouth(vessel)?;
        let p = self
            .object(pipette)
            .and_then(|o| o.spec.pipette.clone())
            .ok_or_else(|| BenchError::NotPipette(pipette.into()))?;
        let d = tip - rim;
        let depth = -d.dot(&up);
        let lateral = (d + up * depth).norm();
        let angle = dir.angle(&(-up)).to_degrees();
        let liquid = self.liquid.vessels.get(vessel).copied().unwrap_or(0.0);
        let surface = v.surface_below_rim_mm(liquid);
        let room = (v.inner_diameter_mm - p.tip_diameter_mm) / 2.0;
        let depth_mm = depth * 1000.0;
        let open = !self.liquid.closed.iter().any(|c| c == vessel);
        let covered = self.liquid.covered.iter().any(|c| c == vessel);
        let inside = open
            && !covered
            && lateral * 1000.0 <= room
            && depth_mm > 0.0
            && depth_mm <= v.depth_mm;
        Ok(TipPlace {
            lateral_mm: lateral * 1000.0,
            depth_mm,
            angle_deg: angle,
            surface_mm: surface,
            inside,
            in_liquid: inside && depth_mm > surface,
            room_mm: room,
            open,
            covered,
        })
    }

    /// The hand frame for the arm holding `pipette` that puts its tip on `vessel`'s axis,
    /// `depth_mm` below the rim, pointing down the axis, plus `offset_mm` (in the workstation
    /// frame: a protocol's deliberate offset). The turn about the axis is the one of `seed` (the
    /// hand frame a hand-written pose would give), brought onto the axis by the least rotation.
    pub fn tip_goal(
        &self,
        pipette: &str,
        vessel: &str,
        depth_mm: f64,
        offset_mm: [f64; 3],
        seed: &Isometry3<f64>,
    ) -> Result<Isometry3<f64>, BenchError> {
        let o = self
            .object(pipette)
            .ok_or_else(|| BenchError::NoObject(pipette.into()))?;
        let Place::Held { in_hand, .. } = &o.place else {
            return Err(BenchError::NotHeld {
                object: pipette.into(),
                why: "no hand holds it".into(),
            });
        };
        let (tip, dir) = self.tip(pipette)?;
        let (rim, up, _) = self.mouth(vessel)?;
        // The pipette as the seed would carry it, then turned so its tip points down the axis.
        let at_seed = seed * in_hand;
        let now = o.pose;
        // The tip and its direction in the pipette's own frame.
        let tip_local = now.inverse() * tip;
        let dir_local = now.inverse().rotation * dir;
        let seeded_dir = at_seed.rotation * dir_local;
        let turn = UnitQuaternion::rotation_between(&seeded_dir, &(-up)).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        let rot = turn * at_seed.rotation;
        let off = Vector3::new(offset_mm[0], offset_mm[1], offset_mm[2]) / 1000.0;
        let target = rim - up * (depth_mm / 1000.0) + off;
        let t = target - rot * tip_local;
        let pipette_pose = Isometry3::from_parts(Translation3::from(t), rot);
        Ok(pipette_pose * in_hand.inverse())
    }

    /// What a hand's world reported at the end of a command on `object`: a cap that came off
    /// opens its vessel, one back on closes it; a pipette's knob turns set its volume; its
    /// plunger pressed to the first stop lets out what it holds where the tip is, and let back
    /// to rest draws the set volume if the tip is in liquid (an empty pipette only).
    pub fn report(&mut self, object: &str, readings: &[Reading]) -> Option<Stroke> {
        let read = |part: &str, q: Quantity| {
            readings
                .iter()
                .find(|r| r.part == part && r.quantity == q)
                .map(|r| r.value)
        };
        let spec = self.object(object)?.spec.clone();
        if let Some(v) = &spec.vessel {
            if let Some(cap) = &v.closed_by {
                if let Some(off) = read(cap, Quantity::Detached) {
                    self.liquid.closed.retain(|n| n != object);
                    self.liquid.covered.retain(|n| n != object);
                    let r = spec
                        .parts
                        .iter()
                        .find(|p| &p.name == cap)
                        .map_or(0.0, |p| p.diameter_mm / 2.0);
                    let aside = read(cap, Quantity::AsideMm).unwrap_or(0.0).abs();
                    if off < 0.5 {
                        self.liquid.closed.push(object.into());
                    } else if aside < r + CAP_CLEAR_MM {
                        self.liquid.covered.push(object.into());
                    }
                }
            }
        }
        let p = spec.pipette.as_ref()?;
        let state = self.liquid.pipettes.get(object).copied()?;
        let turns = read(&p.knob, Quantity::Turns).unwrap_or(0.0);
        let set_ul = p.volume_after(state.set_ul, turns);
        let first = p.first_stop_mm(&spec.parts);
        let pressed = read(&p.plunger, Quantity::MinDisplacementMm)
            .is_some_and(|d| first < 0.0 && d <= first + 0.5);
        let at_rest = read(&p.plunger, Quantity::DisplacementMm).is_some_and(|d| d >= -0.5);
        let mut stroke = Stroke {
            pipette: object.into(),
            dispensed_ul: 0.0,
            into: None,
            drawn_ul: 0.0,
            from: None,
        };
        let mut holds = state.holds_ul;
        if pressed {
            // Out goes what it holds, into the vessel the tip is inside (if it is open).
            let inside = self.vessel_of_tip(object, |t| t.inside);
            if holds > 0.0 {
                stroke.dispensed_ul = holds;
                match inside {
                    Some(v) => {
                        let cap = self.capacity(&v);
                        let now = self.liquid.vessels.entry(v.clone()).or_default();
                        let fits = (cap - *now).max(0.0).min(holds);
                        *now += fits;
                        self.liquid.spilled_ul += holds - fits;
                        stroke.into = Some(v);
                    }
                    None => self.liquid.spilled_ul += holds,
                }
                holds = 0.0;
            }
            if at_rest {
                if let Some(v) = self.vessel_of_tip(object, |t| t.in_liquid) {
                    let there = self.liquid.vessels.get(&v).copied().unwrap_or(0.0);
                    let take = set_ul.min(there);
                    self.liquid.vessels.insert(v.clone(), there - take);
                    holds = take;
                    stroke.drawn_ul = take;
                    stroke.from = Some(v);
                }
            }
        }
        self.liquid.pipettes.insert(
            object.into(),
            PipetteState {
                set_ul,
                holds_ul: holds,
            },
        );
        Some(stroke)
    }

    /// The open vessel whose mouth the tip of `pipette` is at, by `test`.
    fn vessel_of_tip(&self, pipette: &str, test: impl Fn(&TipPlace) -> bool) -> Option<String> {
        let names = self
            .objects
            .iter()
            .filter(|o| o.spec.vessel.is_some())
            .map(|o| o.name.clone())
            .chain(self.reservoirs.iter().map(|r| r.name.clone()));
        names
            .filter(|n| !self.liquid.closed.contains(n))
            .find(|n| self.tip_in(pipette, n).is_ok_and(|t| test(&t)))
    }

    fn capacity(&self, vessel: &str) -> f64 {
        self.mouth(vessel).map_or(0.0, |(_, _, v)| v.volume_ul)
    }

    /// Every object's pose, for the run record.
    pub fn poses(&self) -> Vec<ObjectPose> {
        self.objects.iter().map(pose_of).collect()
    }

    /// The poses of the objects that are not in their holders (what a run moved).
    pub fn moved(&self) -> Vec<ObjectPose> {
        self.objects
            .iter()
            .filter(|o| o.place != Place::Holder)
            .map(pose_of)
            .collect()
    }
}

fn pose_of(o: &BenchObject) -> ObjectPose {
    let t = o.pose.translation.vector;
    let (r, p, y) = o.pose.rotation.euler_angles();
    let round = |v: f64, k: f64| (v * k).round() / k;
    ObjectPose {
        object: o.name.clone(),
        xyz_m: [t.x, t.y, t.z].map(|v| round(v, 1e5)),
        rpy_deg: [r, p, y].map(|v| round(v.to_degrees(), 1e2)),
        place: o.place.clone(),
    }
}
