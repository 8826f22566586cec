//! The cell in 3D on the wire: what a run's orchestrator publishes so that a view (the live
//! page, `orchestrator replay`, Foxglove through `run.mcap`) can draw where the arms, hands and
//! objects are.
//!
//! - [`CellGeometry`] (on [`super::run_geometry`], every 2 s and once in the record): every body
//!   of the cell as a box, cylinder or sphere fixed in a named frame: the bench and its holders,
//!   each arm's links (the embodiment's collision capsules), each hand's grippers and
//!   fingertips, each object's parts, pipette tips and vessel mouths.
//! - [`CellPose`] (on [`super::run_cell`], at most 20 times a second while something moves):
//!   the frames that move, as parent → child transforms (world → arm base → joints → flange →
//!   hand; world → each object), each arm's joints and where they came from, the liquid.
//!
//! A hand's fingertip frames are not in it: a view computes them from the hand's own state
//! stream (`q_mm`, 50 Hz), with the hand model's p = Jq.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The frame every other frame hangs from: the workstation frame (z up, m).
pub const WORLD: &str = "world";

/// A rigid transform from `parent` to `child`: a point at `xyz_m` in the parent is the
/// child's origin, and the child's axes are the parent's rotated by `quat_xyzw`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Frame {
    pub parent: String,
    pub child: String,
    pub xyz_m: [f64; 3],
    /// A unit quaternion (x, y, z, w), as Foxglove and ROS write them.
    pub quat_xyzw: [f64; 4],
}

/// A body's shape, centred on its pose (a cylinder's axis is its z).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "shape", rename_all = "snake_case")]
pub enum Shape {
    Box { size_m: [f64; 3] },
    Cylinder { diameter_m: f64, height_m: f64 },
    Sphere { diameter_m: f64 },
}

/// What a body is: a view colours it by this and by its owner's state.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum BodyKind {
    Bench,
    Holder,
    /// A fixed body of the embodiment (a humanoid's torso).
    Fixed,
    /// An arm link (a capsule: a cylinder and two spheres).
    Link,
    /// A hand's palm (the base gripper's block) or its auxiliary stage.
    Gripper,
    Fingertip,
    /// A part of an object.
    Part,
    /// A pipette's tip.
    Tip,
    /// A vessel's mouth (or a reservoir's rim).
    Mouth,
}

/// One body, fixed in its frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Body {
    /// Unique in the geometry.
    pub id: String,
    pub frame: String,
    pub kind: BodyKind,
    /// The arm, hand, object or vessel it belongs to ("" for the bench).
    pub owner: String,
    /// The hand joints (0..7) that move it: it shows contact when one of them is in contact.
    #[serde(default)]
    pub joints: Vec<usize>,
    #[serde(flatten)]
    pub shape: Shape,
    /// The body's centre in its frame.
    pub xyz_m: [f64; 3],
    pub quat_xyzw: [f64; 4],
}

/// Every body of a run's cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CellGeometry {
    pub version: u32,
    pub run: String,
    pub embodiment: String,
    pub workstation: String,
    /// Each arm's hand (arm name → hand name): the hand's frame is named for the hand.
    pub hands: BTreeMap<String, String>,
    pub bodies: Vec<Body>,
    /// The frames that never move (the bench's holders, the arms' bases).
    pub fixed: Vec<Frame>,
}

/// Where an arm's joints in a [`CellPose`] came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ArmSource {
    /// The arm's agent said so (its state stream).
    Agent,
    /// No agent has reported: the orchestrator's plan (its bench world).
    Plan,
}

/// One arm in a [`CellPose`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ArmPose {
    /// Joint positions (rad), in the chain's order.
    pub q: Vec<f64>,
    pub from: ArmSource,
}

/// The moving frames of a run's cell at one time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CellPose {
    pub version: u32,
    pub run: String,
    /// Increases with every pose of this run.
    pub seq: u64,
    /// Robot seconds since the run started.
    pub t_s: f64,
    pub arms: BTreeMap<String, ArmPose>,
    /// Arm chains and every object, from the world frame.
    pub frames: Vec<Frame>,
    /// Each object in a hand: object name → arm.
    #[serde(default)]
    pub held: BTreeMap<String, String>,
    /// Each vessel's volume (µL).
    #[serde(default)]
    pub vessels_ul: BTreeMap<String, f64>,
    /// Each pipette: what it holds (µL).
    #[serde(default)]
    pub pipettes_ul: BTreeMap<String, f64>,
}

/// Most bodies and frames a message may carry (a view refuses more).
pub const MAX_ITEMS: usize = 2000;

/// Why a cell message is not believed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CellError {
    #[error("{0} items, more than {MAX_ITEMS}")]
    TooMany(usize),
    #[error("frame name {0:?}: {1}")]
    Name(String, String),
    #[error("{what} `{id}` has a number that is not finite or out of range")]
    Number { what: &'static str, id: String },
    #[error("frame `{0}`: its rotation is not a unit quaternion")]
    Rotation(String),
}

/// A frame name: names (the name rule) joined by `/`, at most 4 of them.
pub fn check_frame_name(name: &str) -> Result<(), CellError> {
    let parts: Vec<&str> = name.split('/').collect();
    if parts.len() > 4 {
        return Err(CellError::Name(
            name.chars().take(80).collect(),
            "more than 4 parts".into(),
        ));
    }
    for p in parts {
        tasks::name::check("frame", p)
            .map_err(|e| CellError::Name(name.chars().take(80).collect(), e.to_string()))?;
    }
    Ok(())
}

fn finite(v: &[f64], bound: f64) -> bool {
    v.iter().all(|x| x.is_finite() && x.abs() <= bound)
}

fn check_pose(what: &'static str, id: &str, xyz: &[f64; 3], q: &[f64; 4]) -> Result<(), CellError> {
    if !finite(xyz, 100.0) || !finite(q, 1.0 + 1e-6) {
        return Err(CellError::Number {
            what,
            id: id.chars().take(80).collect(),
        });
    }
    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if (n - 1.0).abs() > 1e-3 {
        return Err(CellError::Rotation(id.chars().take(80).collect()));
    }
    Ok(())
}

/// Checks every frame: names, finite numbers, unit rotations.
pub fn check_frames(frames: &[Frame]) -> Result<(), CellError> {
    if frames.len() > MAX_ITEMS {
        return Err(CellError::TooMany(frames.len()));
    }
    for f in frames {
        check_frame_name(&f.parent)?;
        check_frame_name(&f.child)?;
        check_pose("frame", &f.child, &f.xyz_m, &f.quat_xyzw)?;
    }
    Ok(())
}

impl CellGeometry {
    /// What a view checks before it draws a geometry from the network.
    pub fn check(&self) -> Result<(), CellError> {
        if self.bodies.len() > MAX_ITEMS {
            return Err(CellError::TooMany(self.bodies.len()));
        }
        check_frames(&self.fixed)?;
        for b in &self.bodies {
            check_frame_name(&b.frame)?;
            check_frame_name(&b.id)?;
            if !b.owner.is_empty() {
                check_frame_name(&b.owner)?;
            }
            check_pose("body", &b.id, &b.xyz_m, &b.quat_xyzw)?;
            let dims: Vec<f64> = match b.shape {
                Shape::Box { size_m } => size_m.to_vec(),
                Shape::Cylinder {
                    diameter_m,
                    height_m,
                } => vec![diameter_m, height_m],
                Shape::Sphere { diameter_m } => vec![diameter_m],
            };
            if !finite(&dims, 10.0) || dims.iter().any(|d| *d < 0.0) {
                return Err(CellError::Number {
                    what: "body",
                    id: b.id.chars().take(80).collect(),
                });
            }
            if b.joints.iter().any(|j| *j >= tasks::JOINT_COUNT) {
                return Err(CellError::Number {
                    what: "body",
                    id: b.id.chars().take(80).collect(),
                });
            }
        }
        for (a, h) in &self.hands {
            check_frame_name(a)?;
            check_frame_name(h)?;
        }
        Ok(())
    }
}

impl CellPose {
    /// What a view checks before it moves anything by a pose from the network.
    pub fn check(&self) -> Result<(), CellError> {
        check_frames(&self.frames)?;
        if self.arms.len() > MAX_ITEMS {
            return Err(CellError::TooMany(self.arms.len()));
        }
        for (a, p) in &self.arms {
            check_frame_name(a)?;
            if p.q.len() > 32 || !finite(&p.q, 100.0) {
                return Err(CellError::Number {
                    what: "arm",
                    id: a.clone(),
                });
            }
        }
        for (k, v) in self.vessels_ul.iter().chain(&self.pipettes_ul) {
            check_frame_name(k)?;
            if !v.is_finite() {
                return Err(CellError::Number {
                    what: "vessel",
                    id: k.clone(),
                });
            }
        }
        for (o, a) in &self.held {
            check_frame_name(o)?;
            check_frame_name(a)?;
        }
        if !self.t_s.is_finite() {
            return Err(CellError::Number {
                what: "pose",
                id: self.run.clone(),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(child: &str) -> Frame {
        Frame {
            parent: WORLD.into(),
            child: child.into(),
            xyz_m: [0.1, 0.2, 0.3],
            quat_xyzw: [0.0, 0.0, 0.0, 1.0],
        }
    }

    #[test]
    fn a_frame_from_the_network_is_names_finite_numbers_and_a_unit_rotation() {
        assert!(check_frames(&[frame("left/j1")]).is_ok());
        for bad in ["", "a//b", "<img src=x>", "a/b/c/d/e", "__proto__/x y"] {
            assert!(check_frames(&[frame(bad)]).is_err(), "{bad:?}");
        }
        let mut f = frame("x");
        f.xyz_m[0] = f64::NAN;
        assert!(matches!(check_frames(&[f]), Err(CellError::Number { .. })));
        let mut f = frame("x");
        f.quat_xyzw = [0.0, 0.0, 0.5, 0.5];
        assert!(matches!(check_frames(&[f]), Err(CellError::Rotation(_))));
        let many: Vec<Frame> = (0..MAX_ITEMS + 1).map(|_| frame("x")).collect();
        assert!(matches!(check_frames(&many), Err(CellError::TooMany(_))));
    }
}
