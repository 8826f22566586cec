//! Embodiment files (`config/embodiments/*.toml`): one or more arms, each a kinematic chain
//! (modified DH rows, Craig's convention as in Franka's published table, or a URDF-style joint
//! list with origins and axes), joint and velocity limits, the base pose in the workstation
//! frame, the mount from flange to hand frame, a home configuration, and the hand agent it
//! carries. Errors name the file, line, arm and joint.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::Deserialize;
use tasks::config::{read, ConfigError, Source};
use toml::Spanned;

use crate::kinematics::{Chain, Joint};
use crate::pose::PoseSpec;
use crate::shape::{point, ArmGeometry, Capsule};

/// Degrees of freedom every arm here has (the Panda's and the humanoid's arms).
pub const ARM_DOF: usize = 7;

/// One arm, validated.
#[derive(Debug, Clone)]
pub struct Arm {
    pub name: String,
    /// The hand agent on this arm (a hand config's `name`).
    pub hand: String,
    pub chain: Chain,
    /// Arm base in the workstation frame.
    pub base: Isometry3<f64>,
    /// Flange to hand frame.
    pub mount: Isometry3<f64>,
    pub home: Vec<f64>,
    /// Fraction of the velocity limits used for moves (the facts file: 10 % on hardware).
    pub speed_scale: f64,
    /// Capsules per link and the hand's, for collision checking.
    pub geometry: ArmGeometry,
}

impl Arm {
    /// Hand frame in the workstation frame for joints `q`.
    pub fn hand_pose(&self, q: &[f64]) -> Isometry3<f64> {
        self.base * self.chain.fk(q) * self.mount
    }

    /// The flange target (arm base frame) that puts the hand frame at `hand_ws`.
    pub fn flange_target(&self, hand_ws: &Isometry3<f64>) -> Isometry3<f64> {
        self.base.inverse() * hand_ws * self.mount.inverse()
    }
}

/// A loaded embodiment.
#[derive(Debug, Clone)]
pub struct Embodiment {
    pub name: String,
    pub description: String,
    pub file: PathBuf,
    pub arms: Vec<Arm>,
    /// Fixed bodies (a humanoid's torso) in the workstation frame.
    pub fixed: Vec<(String, Capsule)>,
    /// Protocol roles (`tube_hand`, `pipette_hand`) to arm names: one protocol file runs on every
    /// embodiment that maps its roles.
    pub roles: std::collections::BTreeMap<String, String>,
    /// The workstation it stands at by default: `workstations/<workstation>.toml` in the
    /// config folder (`<name>-bench` unless the file says).
    pub workstation: String,
}

impl Embodiment {
    pub fn arm(&self, name: &str) -> Option<&Arm> {
        self.arms.iter().find(|a| a.name == name)
    }

    /// The arm a protocol names: a role this embodiment maps, or an arm's own name.
    pub fn arm_for(&self, role_or_arm: &str) -> Option<&Arm> {
        match self.roles.get(role_or_arm) {
            Some(a) => self.arm(a),
            None => self.arm(role_or_arm),
        }
    }

    /// The roles, as `role = arm` for messages.
    pub fn roles_text(&self) -> String {
        if self.roles.is_empty() {
            return "none".into();
        }
        self.roles
            .iter()
            .map(|(r, a)| format!("{r} = {a}"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEmbodiment {
    #[serde(deserialize_with = "tasks::name::de")]
    name: String,
    description: String,
    arms: Vec<Spanned<RawArm>>,
    #[serde(default)]
    fixed: Vec<Spanned<RawCapsule>>,
    #[serde(default)]
    roles: std::collections::BTreeMap<String, Spanned<String>>,
    #[serde(default, deserialize_with = "tasks::name::de_opt")]
    workstation: Option<String>,
}

/// A capsule in a file: a segment and a radius (m).
#[derive(Deserialize, Clone)]
#[serde(deny_unknown_fields)]
struct RawCapsule {
    #[serde(default)]
    name: String,
    from_m: [f64; 3],
    to_m: [f64; 3],
    radius_m: f64,
}

/// A capsule a file gives that is no capsule.
const BAD_CAPSULE: &str = "a capsule needs finite from_m, to_m and a radius_m > 0";

impl RawCapsule {
    /// The capsule, or None (then [`BAD_CAPSULE`] is the error at its field).
    fn capsule(&self) -> Option<Capsule> {
        let finite = self.from_m.iter().chain(&self.to_m).all(|v| v.is_finite());
        if !(finite && self.radius_m.is_finite() && self.radius_m > 0.0) {
            return None;
        }
        Some(Capsule {
            a: point(self.from_m),
            b: point(self.to_m),
            radius: self.radius_m,
        })
    }
}

/// An arm's collision model in a file.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCollision {
    /// One radius per link: base to the first joint, joint to joint, the last joint to the
    /// flange (joints + 1 values).
    link_radii_m: Vec<f64>,
    /// The hand's envelope in the hand frame.
    hand: RawCapsule,
}

#[derive(Deserialize, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
enum ChainKind {
    Mdh,
    Joints,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawArm {
    #[serde(deserialize_with = "tasks::name::de")]
    name: String,
    hand: Spanned<String>,
    chain: ChainKind,
    #[serde(default)]
    base: PoseSpec,
    #[serde(default)]
    mount: PoseSpec,
    /// Modified DH: the flange's d after the last joint.
    #[serde(default)]
    flange_d_m: Option<f64>,
    /// Joint list: the flange's pose in the last joint's frame.
    #[serde(default)]
    flange: Option<PoseSpec>,
    home: Spanned<Vec<f64>>,
    #[serde(default = "default_scale")]
    speed_scale: f64,
    joints: Vec<Spanned<RawJoint>>,
    /// Required: a motion is never planned without knowing what it could hit.
    #[serde(default)]
    collision: Option<Spanned<RawCollision>>,
}

fn default_scale() -> f64 {
    0.1
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawJoint {
    name: String,
    // Modified DH (Craig): a_{i-1}, d_i, alpha_{i-1}, theta offset.
    #[serde(default)]
    a_m: Option<f64>,
    #[serde(default)]
    d_m: Option<f64>,
    #[serde(default)]
    alpha_rad: Option<f64>,
    #[serde(default)]
    theta_offset_rad: f64,
    // Joint list.
    #[serde(default)]
    origin: Option<PoseSpec>,
    #[serde(default)]
    axis: Option<[f64; 3]>,
    min_rad: f64,
    max_rad: f64,
    max_velocity_rad_s: f64,
    #[serde(default)]
    max_acceleration_rad_s2: Option<f64>,
    #[serde(default)]
    max_jerk_rad_s3: Option<f64>,
}

/// Modified DH: RotX(alpha) TransX(a) TransZ(d) RotZ(theta0), then the joint about z.
fn mdh(a: f64, d: f64, alpha: f64, theta0: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha),
    ) * Isometry3::translation(a, 0.0, 0.0)
        * Isometry3::translation(0.0, 0.0, d)
        * Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta0),
        )
}

impl Embodiment {
    pub fn load(file: impl AsRef<Path>, hands: &[String]) -> Result<Embodiment, ConfigError> {
        let file = file.as_ref();
        Self::parse(&read(file)?, file, hands)
    }

    /// Parses an embodiment; `hands` are the hand agents that exist (names from hand configs).
    pub fn parse(text: &str, file: &Path, hands: &[String]) -> Result<Embodiment, ConfigError> {
        let src = Source { file, text };
        let raw: RawEmbodiment = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let mut arms = vec![];
        let mut names = BTreeSet::new();
        let mut used_hands = BTreeSet::new();
        for a in &raw.arms {
            let span = a.span();
            let a = a.get_ref();
            let at = |field: &str, msg: String| {
                src.error(span.clone(), field, format!("arm `{}`: {msg}", a.name))
            };
            if !names.insert(a.name.clone()) {
                return Err(at("name", "two arms have this name".into()));
            }
            if !hands.contains(a.hand.get_ref()) {
                return Err(src.error(
                    a.hand.span(),
                    "hand",
                    format!(
                        "arm `{}`: unknown hand `{}`; hand agents: {}",
                        a.name,
                        a.hand.get_ref(),
                        hands.join(", ")
                    ),
                ));
            }
            if !used_hands.insert(a.hand.get_ref().clone()) {
                return Err(src.error(
                    a.hand.span(),
                    "hand",
                    format!(
                        "arm `{}`: hand `{}` is already on another arm",
                        a.name,
                        a.hand.get_ref()
                    ),
                ));
            }
            if a.joints.len() != ARM_DOF {
                return Err(at(
                    "joints",
                    format!(
                        "has {} joints; every arm here has {ARM_DOF} (is one missing?)",
                        a.joints.len()
                    ),
                ));
            }
            let mut joints = vec![];
            for rj in &a.joints {
                let js = rj.span();
                let j = rj.get_ref();
                let jerr = |field: &str, msg: String| {
                    src.error(
                        js.clone(),
                        field,
                        format!("arm `{}`, joint `{}`: {msg}", a.name, j.name),
                    )
                };
                if j.min_rad.partial_cmp(&j.max_rad) != Some(std::cmp::Ordering::Less) {
                    return Err(jerr(
                        "min_rad",
                        format!("min {} is not below max {}", j.min_rad, j.max_rad),
                    ));
                }
                if j.max_velocity_rad_s.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                    return Err(jerr("max_velocity_rad_s", "must be > 0".into()));
                }
                for (field, v) in [
                    ("max_acceleration_rad_s2", j.max_acceleration_rad_s2),
                    ("max_jerk_rad_s3", j.max_jerk_rad_s3),
                ] {
                    if v.is_some_and(|v| v.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)) {
                        return Err(jerr(field, "must be > 0".into()));
                    }
                }
                let (fixed, axis) = match a.chain {
                    ChainKind::Mdh => {
                        let (Some(am), Some(dm), Some(al)) = (j.a_m, j.d_m, j.alpha_rad) else {
                            return Err(jerr(
                                "a_m",
                                "a modified-DH joint needs a_m, d_m and alpha_rad".into(),
                            ));
                        };
                        if j.origin.is_some() || j.axis.is_some() {
                            return Err(jerr(
                                "origin",
                                "origin/axis belong to `chain = \"joints\"`".into(),
                            ));
                        }
                        (mdh(am, dm, al, j.theta_offset_rad), Vector3::z_axis())
                    }
                    ChainKind::Joints => {
                        let (Some(o), Some(ax)) = (&j.origin, j.axis) else {
                            return Err(jerr(
                                "origin",
                                "a listed joint needs origin and axis".into(),
                            ));
                        };
                        let v = Vector3::new(ax[0], ax[1], ax[2]);
                        if v.norm() < 1e-9 {
                            return Err(jerr("axis", "axis has no direction".into()));
                        }
                        (
                            o.to_isometry().map_err(|m| jerr("origin", m))?,
                            Unit::new_normalize(v),
                        )
                    }
                };
                joints.push(Joint {
                    name: j.name.clone(),
                    fixed,
                    axis,
                    min: j.min_rad,
                    max: j.max_rad,
                    max_velocity: j.max_velocity_rad_s,
                    max_acceleration: j.max_acceleration_rad_s2,
                    max_jerk: j.max_jerk_rad_s3,
                });
            }
            let tool = match (a.chain, a.flange_d_m, &a.flange) {
                (ChainKind::Mdh, Some(d), None) => Isometry3::translation(0.0, 0.0, d),
                (ChainKind::Joints, None, Some(f)) => {
                    f.to_isometry().map_err(|m| at("flange", m))?
                }
                (ChainKind::Mdh, _, _) => {
                    return Err(at(
                        "flange_d_m",
                        "a modified-DH arm needs flange_d_m (and no flange)".into(),
                    ))
                }
                (ChainKind::Joints, _, _) => {
                    return Err(at(
                        "flange",
                        "a joint-list arm needs flange (and no flange_d_m)".into(),
                    ))
                }
            };
            let chain = Chain { joints, tool };
            let home = a.home.get_ref().clone();
            if home.len() != ARM_DOF {
                return Err(src.error(
                    a.home.span(),
                    "home",
                    format!(
                        "arm `{}`: home has {} values, the arm {ARM_DOF} joints",
                        a.name,
                        home.len()
                    ),
                ));
            }
            if let Some((j, v)) = chain
                .joints
                .iter()
                .zip(&home)
                .find(|(j, &v)| v < j.min || v > j.max)
            {
                return Err(src.error(
                    a.home.span(),
                    "home",
                    format!(
                        "arm `{}`: home {v} of joint `{}` is outside [{}, {}]",
                        a.name, j.name, j.min, j.max
                    ),
                ));
            }
            if !(a.speed_scale > 0.0 && a.speed_scale <= 1.0) {
                return Err(at("speed_scale", "must be in (0, 1]".into()));
            }
            let Some(col) = &a.collision else {
                return Err(at(
                    "collision",
                    "no collision geometry: add [arms.collision] with link_radii_m (one per \
                     link: joints + 1) and hand = { from_m, to_m, radius_m }"
                        .into(),
                ));
            };
            let cerr = |field: &str, msg: String| {
                src.error(col.span(), field, format!("arm `{}`: {msg}", a.name))
            };
            let c = col.get_ref();
            if c.link_radii_m.len() != ARM_DOF + 1 {
                return Err(cerr(
                    "collision.link_radii_m",
                    format!(
                        "{} radii; the arm has {} links (base to joint 1, joint to joint, joint \
                         {ARM_DOF} to the flange)",
                        c.link_radii_m.len(),
                        ARM_DOF + 1
                    ),
                ));
            }
            if c.link_radii_m.iter().any(|r| !(r.is_finite() && *r > 0.0)) {
                return Err(cerr(
                    "collision.link_radii_m",
                    "every radius must be a number > 0".into(),
                ));
            }
            let geometry = ArmGeometry {
                link_radii_m: c.link_radii_m.clone(),
                hand: c
                    .hand
                    .capsule()
                    .ok_or_else(|| cerr("collision.hand", BAD_CAPSULE.into()))?,
            };
            arms.push(Arm {
                name: a.name.clone(),
                hand: a.hand.get_ref().clone(),
                chain,
                base: a.base.to_isometry().map_err(|m| at("base", m))?,
                mount: a.mount.to_isometry().map_err(|m| at("mount", m))?,
                home,
                speed_scale: a.speed_scale,
                geometry,
            });
        }
        if arms.is_empty() {
            return Err(src.error(0..0, "arms", "an embodiment needs at least one arm"));
        }
        let mut fixed = vec![];
        for f in &raw.fixed {
            let c = f.get_ref();
            if c.name.is_empty() {
                return Err(src.error(f.span(), "fixed.name", "a fixed body needs a name"));
            }
            let cap = c.capsule().ok_or_else(|| {
                src.error(f.span(), "fixed", format!("`{}`: {BAD_CAPSULE}", c.name))
            })?;
            fixed.push((c.name.clone(), cap));
        }
        let mut roles = std::collections::BTreeMap::new();
        for (role, arm) in &raw.roles {
            if !arms.iter().any(|a| a.name == *arm.get_ref()) {
                return Err(src.error(
                    arm.span(),
                    &format!("roles.{role}"),
                    format!("role `{role}`: no arm `{}`", arm.get_ref()),
                ));
            }
            roles.insert(role.clone(), arm.get_ref().clone());
        }
        Ok(Embodiment {
            workstation: raw
                .workstation
                .unwrap_or_else(|| format!("{}-bench", raw.name)),
            name: raw.name,
            description: raw.description,
            file: file.to_path_buf(),
            arms,
            fixed,
            roles,
        })
    }
}
