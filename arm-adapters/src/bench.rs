//! The bench world: the workstation's objects with their poses, each arm's joints (its links and
//! hand frame by forward kinematics), and which hand holds what. Pure: the predictor steps it
//! through a protocol before anything moves, and the orchestrator steps it at run time from the
//! arms' motions and the hands' reports.
//!
//! An object a hand takes rides with that hand: its pose in the hand frame is fixed where the
//! hand closed on it (the grasp transform of its object file, checked against where the hand
//! really is). An object let go of stays where it was, back in its holder if it is there, else
//! it falls onto the bench top if it was above it.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::Serialize;
use tasks::object::ObjectSpec;

use crate::embodiment::{Arm, Embodiment};
use crate::workstation::{grasp_frames, Workstation};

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
}

/// The bench: objects, arms, bench top.
#[derive(Debug, Clone)]
pub struct Bench {
    pub bench_top_z_m: f64,
    pub objects: Vec<BenchObject>,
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
                })
            })
            .collect();
        let arms = emb
            .arms
            .iter()
            .map(|a| (a.name.clone(), (a.clone(), a.home.clone())))
            .collect();
        Bench {
            bench_top_z_m: ws.bench_top_z_m,
            objects,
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
