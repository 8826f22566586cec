//! The cell as frames and bodies (pure): the [`CellGeometry`] of a bench world (the bench top and
//! holders, each arm's link capsules, each hand's grippers and fingertips, each object's parts,
//! pipette tips and vessel mouths, each in a named frame), its moving frames now ([`cell_pose`]:
//! the arm chains by forward kinematics, the objects where the bench world puts them), and a
//! hand's fingertip frames from its joints ([`hand_frames`], the hand model's p = Jq).
//!
//! Frame names: `world`; `arm/<a>/base`, `arm/<a>/j1` … `arm/<a>/j7` (each joint's frame after
//! its rotation), `arm/<a>/flange`; `hand/<h>` (the hand frame, on its arm's flange by the
//! mount), `hand/<h>/aux` (the auxiliary gripper at z = q3), `hand/<h>/tip1` … `tip4` (the
//! paper's p1..p4); `object/<o>` (the hand frame at grasp, in which the object's parts are
//! given); `holder/<o>`, `reservoir/<r>`.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use protocol::cell::{
    ArmPose, ArmSource, Body, BodyKind, CellGeometry, CellPose, Frame, Shape, WORLD,
};
use tasks::hand::{fingertips, HandSpec};

use crate::bench::{Bench, Place};
use arm_adapters::collision::Capsule;
use arm_adapters::embodiment::Embodiment;
use arm_adapters::workstation::Workstation;

pub fn arm_frame(arm: &str, what: &str) -> String {
    format!("arm/{arm}/{what}")
}
pub fn hand_frame(hand: &str) -> String {
    format!("hand/{hand}")
}
pub fn object_frame(object: &str) -> String {
    format!("object/{object}")
}
/// The frame of fingertip `k` (1..=4: p1, p2 on the base gripper, p3, p4 on the auxiliary).
pub fn tip_frame(hand: &str, k: usize) -> String {
    format!("hand/{hand}/tip{k}")
}

/// The hand joints that move fingertip p1..p4 (contact on one of them colours it).
pub const TIP_JOINTS: [&[usize]; 4] = [&[0, 1], &[0, 2], &[3, 4, 5], &[3, 4, 6]];
/// The side of each fingertip's carriage across the jaws (-1: left, +1: right).
const TIP_SIDE: [f64; 4] = [-1.0, 1.0, -1.0, 1.0];

fn frame(parent: &str, child: String, t: &Isometry3<f64>) -> Frame {
    let v = t.translation.vector;
    let q = t.rotation.quaternion();
    Frame {
        parent: parent.to_string(),
        child,
        xyz_m: [v.x, v.y, v.z],
        quat_xyzw: [q.i, q.j, q.k, q.w],
    }
}

fn xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let q = q.quaternion();
    [q.i, q.j, q.k, q.w]
}

const IDENTITY: [f64; 4] = [0.0, 0.0, 0.0, 1.0];

fn body(id: String, frame: String, kind: BodyKind, owner: &str, shape: Shape) -> Body {
    Body {
        id,
        frame,
        kind,
        owner: owner.to_string(),
        joints: vec![],
        shape,
        xyz_m: [0.0; 3],
        quat_xyzw: IDENTITY,
    }
}

/// A capsule as a cylinder between its ends and a sphere on each (its frame's coordinates).
fn capsule(id: &str, frame: &str, kind: BodyKind, owner: &str, c: &Capsule) -> Vec<Body> {
    let d = c.b - c.a;
    let len = d.norm();
    let mid = c.a + d / 2.0;
    let rot = if len > 1e-9 {
        UnitQuaternion::rotation_between(&Vector3::z(), &d).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        })
    } else {
        UnitQuaternion::identity()
    };
    let dia = 2.0 * c.radius;
    let mut out = vec![];
    if len > 1e-9 {
        let mut cyl = body(
            format!("{id}/shaft"),
            frame.to_string(),
            kind,
            owner,
            Shape::Cylinder {
                diameter_m: dia,
                height_m: len,
            },
        );
        cyl.xyz_m = [mid.x, mid.y, mid.z];
        cyl.quat_xyzw = xyzw(&rot);
        out.push(cyl);
    }
    for (end, p) in [("a", c.a), ("b", c.b)] {
        let mut s = body(
            format!("{id}/{end}"),
            frame.to_string(),
            kind,
            owner,
            Shape::Sphere { diameter_m: dia },
        );
        s.xyz_m = [p.x, p.y, p.z];
        out.push(s);
    }
    out
}

/// Every body of the cell, and its frames that never move.
pub fn geometry(
    run: &str,
    ws: &Workstation,
    emb: &Embodiment,
    bench: &Bench,
    hands: &BTreeMap<String, HandSpec>,
) -> CellGeometry {
    let mut bodies = vec![];
    let mut fixed = vec![];
    // The bench top: a slab under everything on it and every arm's base.
    let mut lo = Vector3::new(f64::MAX, f64::MAX, 0.0);
    let mut hi = Vector3::new(f64::MIN, f64::MIN, 0.0);
    let mut grow = |p: Vector3<f64>| {
        lo = lo.inf(&p);
        hi = hi.sup(&p);
    };
    ws.holders
        .iter()
        .for_each(|h| grow(h.pose.translation.vector));
    ws.reservoirs
        .iter()
        .for_each(|r| grow(r.rim.translation.vector));
    emb.arms
        .iter()
        .for_each(|a| grow(a.base.translation.vector));
    if lo.x > hi.x {
        lo = Vector3::new(-0.3, -0.3, 0.0);
        hi = Vector3::new(0.3, 0.3, 0.0);
    }
    let pad = 0.15;
    let mut top = body(
        "bench".into(),
        WORLD.into(),
        BodyKind::Bench,
        "",
        Shape::Box {
            size_m: [hi.x - lo.x + 2.0 * pad, hi.y - lo.y + 2.0 * pad, 0.02],
        },
    );
    top.xyz_m = [
        (lo.x + hi.x) / 2.0,
        (lo.y + hi.y) / 2.0,
        ws.bench_top_z_m - 0.01,
    ];
    bodies.push(top);
    for h in &ws.holders {
        let f = format!("holder/{}", h.object);
        fixed.push(frame(WORLD, f.clone(), &h.pose));
        let dia = bench
            .object(&h.object)
            .map(|o| {
                o.spec
                    .parts
                    .iter()
                    .map(|p| p.diameter_mm)
                    .fold(0.0, f64::max)
            })
            .unwrap_or(20.0)
            / 1000.0
            + 0.012;
        let mut b = body(
            f.clone(),
            f,
            BodyKind::Holder,
            &h.object,
            Shape::Cylinder {
                diameter_m: dia,
                height_m: 0.012,
            },
        );
        b.xyz_m = [0.0, 0.0, 0.006];
        bodies.push(b);
    }
    for r in &ws.reservoirs {
        let f = format!("reservoir/{}", r.name);
        fixed.push(frame(WORLD, f.clone(), &r.rim));
        let dia = r.vessel.inner_diameter_mm / 1000.0;
        let depth = r.vessel.depth_mm / 1000.0;
        let mut wall = body(
            format!("{f}/body"),
            f.clone(),
            BodyKind::Part,
            &r.name,
            Shape::Cylinder {
                diameter_m: dia + 0.004,
                height_m: depth,
            },
        );
        wall.xyz_m = [0.0, 0.0, -depth / 2.0];
        bodies.push(wall);
        bodies.push(body(
            format!("{f}/mouth"),
            f,
            BodyKind::Mouth,
            &r.name,
            Shape::Cylinder {
                diameter_m: dia,
                height_m: 0.001,
            },
        ));
    }
    for (name, c) in &emb.fixed {
        bodies.extend(capsule(
            &format!("fixed/{name}"),
            WORLD,
            BodyKind::Fixed,
            name,
            c,
        ));
    }
    let mut arm_hands = BTreeMap::new();
    for a in &emb.arms {
        arm_hands.insert(a.name.clone(), a.hand.clone());
        fixed.push(frame(WORLD, arm_frame(&a.name, "base"), &a.base));
        // Link i runs from the origin of frame i-1 (the base for link 0) to the origin of the
        // next joint's frame, or of the flange for the last.
        let n = a.chain.joints.len();
        for i in 0..=n {
            let from = if i == 0 {
                arm_frame(&a.name, "base")
            } else {
                arm_frame(&a.name, &format!("j{i}"))
            };
            let to = if i < n {
                a.chain.joints[i].fixed.translation.vector
            } else {
                a.chain.tool.translation.vector
            };
            let c = Capsule {
                a: Point3::origin(),
                b: Point3::from(to),
                radius: a.geometry.link_radii_m.get(i).copied().unwrap_or(0.03),
            };
            bodies.extend(capsule(
                &format!("arm/{}/link{i}", a.name),
                &from,
                BodyKind::Link,
                &a.name,
                &c,
            ));
        }
        if let Some(spec) = hands.get(&a.hand) {
            bodies.extend(hand_bodies(&a.hand, spec));
        }
    }
    for o in &bench.objects {
        let f = object_frame(&o.name);
        for p in &o.spec.parts {
            let mut b = body(
                format!("{f}/{}", p.name),
                f.clone(),
                BodyKind::Part,
                &o.name,
                Shape::Cylinder {
                    diameter_m: p.diameter_mm / 1000.0,
                    height_m: (p.z_mm[1] - p.z_mm[0]).abs() / 1000.0,
                },
            );
            b.xyz_m = [p.x_mm / 1000.0, 0.0, (p.z_mm[0] + p.z_mm[1]) / 2000.0];
            bodies.push(b);
        }
        if let (Some(v), Some(p)) = (
            &o.spec.vessel,
            o.spec.parts.iter().find(|p| {
                o.spec
                    .vessel
                    .as_ref()
                    .is_some_and(|v| v.mouth_part == p.name)
            }),
        ) {
            let mut b = body(
                format!("{f}/mouth"),
                f.clone(),
                BodyKind::Mouth,
                &o.name,
                Shape::Cylinder {
                    diameter_m: v.inner_diameter_mm / 1000.0,
                    height_m: 0.001,
                },
            );
            b.xyz_m = [p.x_mm / 1000.0, 0.0, p.z_mm[1] / 1000.0 + 0.0006];
            bodies.push(b);
        }
        if let Some(pip) = &o.spec.pipette {
            if let Some(part) = o.spec.parts.iter().find(|q| q.name == pip.tip_part) {
                let top = (part.z_mm[0]) / 1000.0;
                let len = pip.tip_length_mm / 1000.0;
                let mut cone = body(
                    format!("{f}/tip"),
                    f.clone(),
                    BodyKind::Tip,
                    &o.name,
                    Shape::Cylinder {
                        diameter_m: (pip.tip_diameter_mm / 1000.0).max(0.001) * 1.5,
                        height_m: len,
                    },
                );
                cone.xyz_m = [part.x_mm / 1000.0, 0.0, top - len / 2.0];
                bodies.push(cone);
                let mut end = body(
                    format!("{f}/tip_end"),
                    f.clone(),
                    BodyKind::Tip,
                    &o.name,
                    Shape::Sphere {
                        diameter_m: (pip.tip_diameter_mm / 1000.0).max(0.002),
                    },
                );
                end.xyz_m = [part.x_mm / 1000.0, 0.0, top - len];
                bodies.push(end);
            }
        }
    }
    CellGeometry {
        version: protocol::VERSION,
        run: run.to_string(),
        embodiment: emb.name.clone(),
        workstation: ws.name.clone(),
        hands: arm_hands,
        bodies,
        fixed,
    }
}

/// A hand's grippers and fingertips: the base gripper's block under p1, p2; the auxiliary
/// stage (frame `hand/<h>/aux`, moved by q3) over p3, p4; a box per fingertip, running +x along
/// its slide from its reference point, outward across the jaws, up by its height.
pub fn hand_bodies(hand: &str, spec: &HandSpec) -> Vec<Body> {
    let f = &spec.fingertip;
    let (len, height) = (f.length_mm / 1000.0, f.height_mm / 1000.0);
    let thick = (f.thickness_mm / 1000.0).max(tasks::urdf::VISUAL_THICKNESS_M);
    let j = &spec.joints;
    let span_y = (j[0].max_mm.max(j[4].max_mm)) / 1000.0 * 2.0 + 2.0 * thick;
    let x0 = j[1].min_mm.min(j[5].min_mm) / 1000.0;
    let x1 = j[1].max_mm.max(j[5].max_mm) / 1000.0 + len;
    let hf = hand_frame(hand);
    let mut out = vec![];
    let plate = 0.008;
    let mut palm = body(
        format!("{hf}/palm"),
        hf.clone(),
        BodyKind::Gripper,
        hand,
        Shape::Box {
            size_m: [x1 - x0, span_y, plate],
        },
    );
    palm.xyz_m = [(x0 + x1) / 2.0, 0.0, -plate / 2.0];
    palm.joints = vec![0, 1, 2];
    out.push(palm);
    let mut aux = body(
        format!("{hf}/aux"),
        format!("{hf}/aux"),
        BodyKind::Gripper,
        hand,
        Shape::Box {
            size_m: [x1 - x0, span_y, plate],
        },
    );
    aux.xyz_m = [(x0 + x1) / 2.0, 0.0, height + plate / 2.0];
    aux.joints = vec![3, 4, 5, 6];
    out.push(aux);
    for k in 0..4 {
        let side = TIP_SIDE[k];
        let mut b = body(
            tip_frame(hand, k + 1),
            tip_frame(hand, k + 1),
            BodyKind::Fingertip,
            hand,
            Shape::Box {
                size_m: [len, thick, height],
            },
        );
        b.xyz_m = [len / 2.0, side * thick / 2.0, height / 2.0];
        b.joints = TIP_JOINTS[k].to_vec();
        out.push(b);
    }
    out
}

/// A hand's moving frames for joints `q_mm` (the paper's q0..q6): its auxiliary stage and its
/// four fingertips, in the hand frame.
pub fn hand_frames(hand: &str, q_mm: &[f64; tasks::JOINT_COUNT]) -> Vec<Frame> {
    let hf = hand_frame(hand);
    let tips = fingertips(q_mm);
    let mut out = Vec::with_capacity(5);
    out.push(frame(
        &hf,
        format!("{hf}/aux"),
        &Isometry3::from_parts(
            Translation3::new(0.0, 0.0, q_mm[3] / 1000.0),
            UnitQuaternion::identity(),
        ),
    ));
    for (k, p) in tips.iter().enumerate() {
        out.push(frame(
            &hf,
            tip_frame(hand, k + 1),
            &Isometry3::from_parts(Translation3::from(p / 1000.0), UnitQuaternion::identity()),
        ));
    }
    out
}

/// One arm's chain frames for joints `q`: base → j1 … jn → flange → hand.
pub fn arm_frames(arm: &arm_adapters::embodiment::Arm, q: &[f64]) -> Vec<Frame> {
    let mut out = Vec::with_capacity(arm.chain.joints.len() + 2);
    let mut parent = arm_frame(&arm.name, "base");
    for (i, (j, &qi)) in arm.chain.joints.iter().zip(q).enumerate() {
        let child = arm_frame(&arm.name, &format!("j{}", i + 1));
        let t = j.fixed * UnitQuaternion::from_axis_angle(&j.axis, qi);
        out.push(frame(&parent, child.clone(), &t));
        parent = child;
    }
    let flange = arm_frame(&arm.name, "flange");
    out.push(frame(&parent, flange.clone(), &arm.chain.tool));
    out.push(frame(&flange, hand_frame(&arm.hand), &arm.mount));
    out
}

/// The cell's moving frames now: each arm at the bench world's joints (`from` says whether an
/// agent reported them), each object where the bench world puts it, the liquid.
pub fn cell_pose(
    run: &str,
    seq: u64,
    t_s: f64,
    emb: &Embodiment,
    bench: &Bench,
    from: &dyn Fn(&str) -> ArmSource,
) -> CellPose {
    let mut frames = vec![];
    let mut arms = BTreeMap::new();
    for a in &emb.arms {
        let q = bench
            .joints(&a.name)
            .map(<[f64]>::to_vec)
            .unwrap_or_else(|| a.home.clone());
        frames.extend(arm_frames(a, &q));
        arms.insert(
            a.name.clone(),
            ArmPose {
                q,
                from: from(&a.name),
            },
        );
    }
    let mut held = BTreeMap::new();
    for o in &bench.objects {
        frames.push(frame(WORLD, object_frame(&o.name), &(o.pose * o.grasp)));
        if let Place::Held { arm, .. } = &o.place {
            held.insert(o.name.clone(), arm.clone());
        }
    }
    CellPose {
        version: protocol::VERSION,
        run: run.to_string(),
        seq,
        t_s,
        arms,
        frames,
        held,
        vessels_ul: bench.liquid.vessels.clone(),
        pipettes_ul: bench
            .liquid
            .pipettes
            .iter()
            .map(|(k, p)| (k.clone(), p.holds_ul))
            .collect(),
    }
}

/// Composes frames from `world` to `child` (None: a frame on the way is missing or the chain
/// loops).
pub fn compose(frames: &[Frame], child: &str) -> Option<Isometry3<f64>> {
    let by: BTreeMap<&str, &Frame> = frames.iter().map(|f| (f.child.as_str(), f)).collect();
    let mut t = Isometry3::identity();
    let mut at = child;
    for _ in 0..=frames.len() {
        if at == WORLD {
            return Some(t);
        }
        let f = by.get(at)?;
        let q = nalgebra::Quaternion::new(
            f.quat_xyzw[3],
            f.quat_xyzw[0],
            f.quat_xyzw[1],
            f.quat_xyzw[2],
        );
        let local = Isometry3::from_parts(
            Translation3::new(f.xyz_m[0], f.xyz_m[1], f.xyz_m[2]),
            UnitQuaternion::from_quaternion(q),
        );
        t = local * t;
        at = &f.parent;
    }
    None
}
