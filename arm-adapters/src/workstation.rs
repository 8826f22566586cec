//! Workstations (`config/workstations/*.toml`) and approach planning.
//!
//! A workstation places each object's holder in the workstation frame. An object's grasp pose
//! (the hand frame in the object frame) and pre-grasp offset come from its object file. The
//! adapter composes workstation -> holder -> grasp -> hand frame -> flange and solves the arm's
//! joints for pre-grasp, grasp and lift, each from the previous configuration, with trajectory
//! durations. For two hands it solves a relative pose between the hands' frames for both arms.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use tasks::config::{read, ConfigError, Source};
use tasks::object::{Approach, ObjectSpec};
use toml::Spanned;

use crate::embodiment::{Arm, Embodiment};
use crate::kinematics::{IkError, IkOptions, JointTrajectory};
use crate::pose::{PoseOut, PoseSpec};

/// Where an object sits.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Holder {
    pub object: String,
    /// Holder (object frame) in the workstation frame.
    #[serde(skip)]
    pub pose: Isometry3<f64>,
    /// The arm that takes it, if the workstation says; otherwise any arm that reaches.
    pub arm: Option<String>,
}

/// Two hands in a relative pose (e.g. a pipette tip above an open tube).
#[derive(Debug, Clone, PartialEq)]
pub struct PairPose {
    pub name: String,
    pub first_arm: String,
    pub second_arm: String,
    /// The first hand's frame in the workstation frame.
    pub first: Isometry3<f64>,
    /// The second hand's frame in the first hand's frame: a seed only (its rotation about the
    /// mouth's axis is kept); the goal comes from the geometry.
    pub relative: Isometry3<f64>,
    /// The object the second hand holds whose tip goes into ...
    pub tip: String,
    /// ... the mouth of the object the first hand holds ...
    pub mouth: String,
    /// ... this far below its rim.
    pub depth_mm: f64,
}

/// A container standing on the bench (a reagent reservoir): always open.
#[derive(Debug, Clone, PartialEq)]
pub struct Reservoir {
    pub name: String,
    /// The centre of its rim in the workstation frame; its axis is the workstation's z.
    pub rim: Isometry3<f64>,
    pub vessel: tasks::liquid::Vessel,
}

#[derive(Debug, Clone)]
pub struct Workstation {
    pub name: String,
    pub file: PathBuf,
    /// The bench top's height in the workstation frame (what the arms must not reach into).
    pub bench_top_z_m: f64,
    pub holders: Vec<Holder>,
    pub pairs: Vec<PairPose>,
    pub reservoirs: Vec<Reservoir>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWorkstation {
    #[serde(deserialize_with = "tasks::name::de")]
    name: String,
    description: String,
    bench_top_z_m: Spanned<f64>,
    #[serde(default)]
    holders: Vec<Spanned<RawHolder>>,
    #[serde(default)]
    pairs: Vec<Spanned<RawPair>>,
    #[serde(default)]
    reservoirs: Vec<Spanned<RawReservoir>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawReservoir {
    #[serde(deserialize_with = "tasks::name::de")]
    name: String,
    rim_xyz_m: [f64; 3],
    inner_diameter_mm: f64,
    depth_mm: f64,
    volume_ul: f64,
    liquid_ul: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHolder {
    object: String,
    xyz_m: [f64; 3],
    #[serde(default)]
    yaw_deg: f64,
    #[serde(default)]
    arm: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPair {
    #[serde(deserialize_with = "tasks::name::de")]
    name: String,
    first_arm: String,
    second_arm: String,
    first: PoseSpec,
    relative: PoseSpec,
    tip: String,
    mouth: String,
    depth_mm: f64,
}

impl Workstation {
    pub fn load(
        file: impl AsRef<Path>,
        emb: &Embodiment,
        objects: &[ObjectSpec],
    ) -> Result<Workstation, ConfigError> {
        let file = file.as_ref();
        Self::parse(&read(file)?, file, emb, objects)
    }

    /// Parses a workstation for `emb`: every object and arm it names must exist.
    pub fn parse(
        text: &str,
        file: &Path,
        emb: &Embodiment,
        objects: &[ObjectSpec],
    ) -> Result<Workstation, ConfigError> {
        let src = Source { file, text };
        let raw: RawWorkstation = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let _ = raw.description;
        let bench_top_z_m = *raw.bench_top_z_m.get_ref();
        if !bench_top_z_m.is_finite() {
            return Err(src.error(
                raw.bench_top_z_m.span(),
                "bench_top_z_m",
                "must be a number (m)",
            ));
        }
        let arm_ok = |a: &str| emb.arm(a).is_some();
        let arms = emb
            .arms
            .iter()
            .map(|a| a.name.as_str())
            .collect::<Vec<_>>()
            .join(", ");
        let mut holders = vec![];
        for h in &raw.holders {
            let (span, r) = (h.span(), h.get_ref());
            if !objects.iter().any(|o| o.name == r.object) {
                return Err(src.error(span, "object", format!("unknown object `{}`", r.object)));
            }
            if let Some(a) = &r.arm {
                if !arm_ok(a) {
                    return Err(src.error(
                        span,
                        "arm",
                        format!(
                            "object `{}`: embodiment `{}` has no arm `{a}` (arms: {arms})",
                            r.object, emb.name
                        ),
                    ));
                }
            }
            holders.push(Holder {
                object: r.object.clone(),
                pose: Isometry3::from_parts(
                    Translation3::new(r.xyz_m[0], r.xyz_m[1], r.xyz_m[2]),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), r.yaw_deg.to_radians()),
                ),
                arm: r.arm.clone(),
            });
        }
        let mut pairs = vec![];
        for p in &raw.pairs {
            let (span, r) = (p.span(), p.get_ref());
            for a in [&r.first_arm, &r.second_arm] {
                if !arm_ok(a) {
                    return Err(src.error(
                        span.clone(),
                        "first_arm",
                        format!(
                            "pair `{}`: embodiment `{}` has no arm `{a}` (arms: {arms})",
                            r.name, emb.name
                        ),
                    ));
                }
            }
            let pose =
                |s: &PoseSpec, f: &str| s.to_isometry().map_err(|m| src.error(span.clone(), f, m));
            let obj = |n: &str, f: &str| {
                objects.iter().find(|o| o.name == n).ok_or_else(|| {
                    src.error(
                        span.clone(),
                        f,
                        format!("pair `{}`: unknown object `{n}`", r.name),
                    )
                })
            };
            if obj(&r.tip, "tip")?.pipette.is_none() {
                return Err(src.error(
                    span.clone(),
                    "tip",
                    format!(
                        "pair `{}`: `{}` has no [pipette] table (its tip and volume scale)",
                        r.name, r.tip
                    ),
                ));
            }
            let Some(v) = &obj(&r.mouth, "mouth")?.vessel else {
                return Err(src.error(
                    span.clone(),
                    "mouth",
                    format!(
                        "pair `{}`: `{}` has no [vessel] table (its mouth, bore and volume)",
                        r.name, r.mouth
                    ),
                ));
            };
            if !(r.depth_mm.is_finite() && r.depth_mm > 0.0 && r.depth_mm < v.depth_mm) {
                return Err(src.error(
                    span.clone(),
                    "depth_mm",
                    format!(
                        "pair `{}`: {} mm is not inside `{}` (its rim is 0, its bottom {} mm down)",
                        r.name, r.depth_mm, r.mouth, v.depth_mm
                    ),
                ));
            }
            pairs.push(PairPose {
                name: r.name.clone(),
                first_arm: r.first_arm.clone(),
                second_arm: r.second_arm.clone(),
                first: pose(&r.first, "first")?,
                relative: pose(&r.relative, "relative")?,
                tip: r.tip.clone(),
                mouth: r.mouth.clone(),
                depth_mm: r.depth_mm,
            });
        }
        let mut reservoirs = vec![];
        for v in &raw.reservoirs {
            let (span, r) = (v.span(), v.get_ref());
            let vessel = tasks::liquid::Vessel {
                mouth_part: "rim".into(),
                closed_by: None,
                inner_diameter_mm: r.inner_diameter_mm,
                depth_mm: r.depth_mm,
                volume_ul: r.volume_ul,
                liquid_ul: r.liquid_ul,
            };
            // Checked as an object's vessel would be, against a wall 2 mm thick.
            let wall = tasks::object::Part {
                name: "rim".into(),
                diameter_mm: r.inner_diameter_mm + 4.0,
                z_mm: [0.0, r.depth_mm],
                x_mm: 0.0,
                stiffness_n_per_mm: 1000.0,
                mechanism: None,
            };
            vessel.validate(std::slice::from_ref(&wall)).map_err(|e| {
                src.error(
                    span.clone(),
                    e.field.trim_start_matches("vessel."),
                    format!("reservoir `{}`: {}", r.name, e.msg),
                )
            })?;
            if !r.rim_xyz_m.iter().all(|v| v.is_finite())
                || r.rim_xyz_m[2] - r.depth_mm / 1000.0 < bench_top_z_m - 1e-9
            {
                return Err(src.error(
                    span,
                    "rim_xyz_m",
                    format!(
                        "reservoir `{}`: its bottom ({} mm below the rim) must stand on or above the bench top",
                        r.name, r.depth_mm
                    ),
                ));
            }
            reservoirs.push(Reservoir {
                name: r.name.clone(),
                rim: Isometry3::translation(r.rim_xyz_m[0], r.rim_xyz_m[1], r.rim_xyz_m[2]),
                vessel,
            });
        }
        Ok(Workstation {
            name: raw.name,
            file: file.to_path_buf(),
            bench_top_z_m,
            holders,
            pairs,
            reservoirs,
        })
    }
}

/// The hand frame in the object frame at grasp, and the pre-grasp and lift offsets.
pub fn grasp_frames(a: &Approach) -> (Isometry3<f64>, Isometry3<f64>, Vector3<f64>) {
    let [x, y, z] = a.grasp_xyz_mm.map(|v| v / 1000.0);
    let [r, p, yw] = a.grasp_rpy_deg.map(f64::to_radians);
    let grasp = Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, p, yw),
    );
    let [px, py, pz] = a.pregrasp_mm.map(|v| v / 1000.0);
    // The pre-grasp offset is in the hand frame (e.g. back off along -x, out of the fingers).
    let pre = grasp * Isometry3::translation(px, py, pz);
    (grasp, pre, Vector3::new(0.0, 0.0, a.lift_mm / 1000.0))
}

/// One solved waypoint.
#[derive(Debug, Clone, Serialize)]
pub struct Waypoint {
    pub name: String,
    pub hand: PoseOut,
    pub joints: Vec<f64>,
    /// Time to reach it from the previous waypoint at the arm's speed scale.
    pub duration_s: f64,
}

/// An approach plan for one object on one arm.
#[derive(Debug, Clone, Serialize)]
pub struct ApproachPlan {
    pub object: String,
    pub arm: String,
    pub waypoints: Vec<Waypoint>,
    pub total_s: f64,
}

/// Why an approach cannot be planned: names the object, the arm and what is at fault.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{file}: object `{object}`, arm `{arm}`, {waypoint}: {source}")]
pub struct ApproachError {
    pub file: String,
    pub object: String,
    pub arm: String,
    pub waypoint: String,
    #[source]
    pub source: IkError,
}

/// Solves pre-grasp, grasp and lift for `obj` in `holder` on `arm`, each from the previous.
pub fn plan_approach(
    ws: &Workstation,
    holder: &Holder,
    obj: &ObjectSpec,
    arm: &Arm,
) -> Result<ApproachPlan, Box<ApproachError>> {
    let (grasp, pre, lift) = grasp_frames(&obj.approach);
    let g = holder.pose * grasp;
    let targets = [
        ("pre-grasp", holder.pose * pre),
        ("grasp", g),
        (
            "lift",
            Isometry3::from_parts(Translation3::from(g.translation.vector + lift), g.rotation),
        ),
    ];
    let opts = IkOptions::default();
    let mut q = arm.home.clone();
    let mut waypoints = vec![];
    for (name, hand_ws) in targets {
        let sol = arm
            .chain
            .ik(&arm.flange_target(&hand_ws), &q, &arm.home, &opts)
            .map_err(|source| {
                Box::new(ApproachError {
                    file: ws.file.display().to_string(),
                    object: obj.name.clone(),
                    arm: arm.name.clone(),
                    waypoint: name.to_string(),
                    source,
                })
            })?;
        let t = JointTrajectory::plan(&arm.chain, &q, &sol.q, arm.speed_scale);
        waypoints.push(Waypoint {
            name: name.into(),
            hand: PoseOut::from(&hand_ws),
            joints: sol.q.clone(),
            duration_s: t.duration_s,
        });
        q = sol.q;
    }
    let total_s = waypoints.iter().map(|w| w.duration_s).sum();
    Ok(ApproachPlan {
        object: obj.name.clone(),
        arm: arm.name.clone(),
        waypoints,
        total_s,
    })
}

/// Plans `holder`'s object on its named arm, or on the first arm that reaches it.
pub fn plan_holder(
    ws: &Workstation,
    emb: &Embodiment,
    holder: &Holder,
    obj: &ObjectSpec,
) -> Result<ApproachPlan, Vec<Box<ApproachError>>> {
    let arms: Vec<&Arm> = match &holder.arm {
        Some(a) => emb.arm(a).into_iter().collect(),
        None => emb.arms.iter().collect(),
    };
    let mut errs = vec![];
    for a in arms {
        match plan_approach(ws, holder, obj, a) {
            Ok(p) => return Ok(p),
            Err(e) => errs.push(e),
        }
    }
    Err(errs)
}

/// Both arms' joints for a relative pose between the two hands.
#[derive(Debug, Clone, Serialize)]
pub struct PairPlan {
    pub name: String,
    pub first: Waypoint,
    pub second: Waypoint,
}

pub fn plan_pair(
    ws: &Workstation,
    emb: &Embodiment,
    p: &PairPose,
) -> Result<PairPlan, Box<ApproachError>> {
    let opts = IkOptions::default();
    let second_ws = p.first * p.relative;
    let solve =
        |arm_name: &str, hand_ws: &Isometry3<f64>| -> Result<Waypoint, Box<ApproachError>> {
            let arm = emb.arm(arm_name).expect("checked at load");
            let sol = arm
                .chain
                .ik(&arm.flange_target(hand_ws), &arm.home, &arm.home, &opts)
                .map_err(|source| {
                    Box::new(ApproachError {
                        file: ws.file.display().to_string(),
                        object: p.name.clone(),
                        arm: arm_name.to_string(),
                        waypoint: "two-hand relative pose".into(),
                        source,
                    })
                })?;
            let t = JointTrajectory::plan(&arm.chain, &arm.home, &sol.q, arm.speed_scale);
            Ok(Waypoint {
                name: p.name.clone(),
                hand: PoseOut::from(hand_ws),
                joints: sol.q,
                duration_s: t.duration_s,
            })
        };
    Ok(PairPlan {
        name: p.name.clone(),
        first: solve(&p.first_arm, &p.first)?,
        second: solve(&p.second_arm, &second_ws)?,
    })
}
