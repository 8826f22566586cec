//! A refusal drawn in 3D (`orchestrator check --show`), pure: the cell's geometry, the bodies to
//! draw red with a label, and the poses to play in a loop. A collision plays the planned
//! motions from 2.5 s before it to 0.5 s after, holding 1 s at the deepest point; a tip that
//! misses a mouth is the bench world where the plan put it, tip and mouth red, the offset as
//! the label.

use std::collections::BTreeMap;

use arm_adapters::workstation::Workstation;
use arm_adapters::Embodiment;
use cell_world::bench::Bench;
use cell_world::scene::{self, hand_frame, object_frame};
use protocol::cell::{ArmSource, CellGeometry, CellPose, Frame};
use tasks::hand::HandSpec;

use crate::foxglove::marks_of;
use crate::plan::Shown;

/// Robot seconds between two poses of a collision's loop ...
pub const STEP_S: f64 = 0.05;
/// ... played at real time.
pub const STEP: std::time::Duration = std::time::Duration::from_millis(50);

/// What the page is given.
pub struct Drawn {
    pub geometry: CellGeometry,
    pub marked: Vec<String>,
    pub notes: Vec<(String, [f64; 3], String)>,
    pub poses: Vec<CellPose>,
}

/// Where to put a label on the first body `mark` names: its frame and a point above it.
fn label_at(g: &CellGeometry, mark: &str) -> (String, [f64; 3]) {
    g.bodies
        .iter()
        .find(|b| b.id == mark || (mark.ends_with('/') && b.id.starts_with(mark)))
        .map(|b| (b.frame.clone(), [b.xyz_m[0], b.xyz_m[1], b.xyz_m[2] + 0.04]))
        .unwrap_or_else(|| (protocol::cell::WORLD.to_string(), [0.0, 0.0, 0.5]))
}

/// The refusal `shown` on the cell (`bench`: every object in its holder, every arm at home).
pub fn draw(
    shown: &Shown,
    run: &str,
    ws: &Workstation,
    emb: &Embodiment,
    bench: &Bench,
    hands: &BTreeMap<String, HandSpec>,
) -> Drawn {
    let geometry = scene::geometry(run, ws, emb, bench, hands);
    let plan = |_: &str| ArmSource::Plan;
    match shown {
        Shown::Collision(c) => {
            let marked = vec![marks_of(&geometry, &c.a), marks_of(&geometry, &c.b)];
            let depth = if c.distance_m < 0.0 {
                format!("{:.1} mm into each other", -c.distance_m * 1000.0)
            } else {
                format!("{:.1} mm apart", c.distance_m * 1000.0)
            };
            let (frame, xyz) = label_at(&geometry, &marked[0]);
            let below = [xyz[0], xyz[1], xyz[2] - 0.03];
            let notes = vec![
                (
                    frame.clone(),
                    xyz,
                    format!("collision at t = {:.2} s, {depth}", c.t_s),
                ),
                (frame, below, format!("{} and {}", c.a, c.b)),
            ];
            let t0 = (c.t_s - 2.5).max(0.0);
            let steps = ((c.t_s + 0.5 - t0) / STEP_S).ceil() as usize;
            let mut poses = vec![];
            for k in 0..=steps {
                let t = (t0 + k as f64 * STEP_S).min(c.t_s + 0.5);
                poses.push(pose_at(c, t, run, 0, emb, bench));
            }
            // Exactly the collision's time (the deepest point), held for a second.
            let at = pose_at(c, c.t_s, run, 0, emb, bench);
            if let Some(i) = poses.iter().position(|p| p.t_s >= c.t_s) {
                poses.splice(i..i, std::iter::repeat_n(at, 20));
            }
            for (i, p) in poses.iter_mut().enumerate() {
                p.seq = i as u64 + 1;
                p.frames.extend(neutral_hands(hands));
            }
            Drawn {
                geometry,
                marked,
                notes,
                poses,
            }
        }
        Shown::Tip { bench, check, why } => {
            let mouth = if bench.reservoirs.iter().any(|r| r.name == check.vessel) {
                format!("reservoir/{}/mouth", check.vessel)
            } else {
                format!("{}/mouth", object_frame(&check.vessel))
            };
            let tip = format!("{}/tip_end", object_frame(&check.pipette));
            let marked = vec![
                tip.clone(),
                format!("{}/tip", object_frame(&check.pipette)),
                mouth.clone(),
            ];
            let (tf, txyz) = label_at(&geometry, &tip);
            let (mf, mxyz) = label_at(&geometry, &mouth);
            let place = bench
                .tip_in(&check.pipette, &check.vessel)
                .map(|t| {
                    format!(
                        "tip {:.1} mm off the axis (room {:.1} mm), {:.1} mm below the rim",
                        t.lateral_mm, t.room_mm, t.depth_mm
                    )
                })
                .unwrap_or_default();
            let notes = vec![
                (tf, txyz, why.clone()),
                (mf, mxyz, format!("mouth of {}: {place}", check.vessel)),
            ];
            let mut pose = scene::cell_pose(run, 1, 0.0, emb, bench, &plan);
            pose.frames.extend(neutral_hands(hands));
            let poses = vec![pose];
            Drawn {
                geometry,
                marked,
                notes,
                poses,
            }
        }
    }
}

/// Each hand's fingertip frames with every joint mid-travel (a plan has no hand states).
fn neutral_hands(hands: &BTreeMap<String, HandSpec>) -> Vec<Frame> {
    hands
        .iter()
        .flat_map(|(h, spec)| {
            let q: [f64; tasks::JOINT_COUNT] =
                std::array::from_fn(|j| (spec.joints[j].min_mm + spec.joints[j].max_mm) / 2.0);
            scene::hand_frames(h, &q)
        })
        .collect()
}

/// The cell at `t` along a collision's planned motions: each arm where its moves put it, each
/// carried object in its hand (at the grasp: the object frame is the hand frame).
fn pose_at(
    c: &crate::plan::sweep::Collided,
    t: f64,
    run: &str,
    seq: u64,
    emb: &Embodiment,
    bench: &Bench,
) -> CellPose {
    let mut b = bench.clone();
    let mut held = vec![];
    for (arm, q, h) in c.joints_at(t) {
        let _ = b.set_arm(&arm, &q);
        if let (Some(o), Some(a)) = (h, emb.arm(&arm)) {
            held.push((o, arm.clone(), a.hand.clone()));
        }
    }
    let mut p = scene::cell_pose(run, seq, t, emb, &b, &|_| ArmSource::Plan);
    for (o, arm, hand) in held {
        let f = object_frame(&o);
        p.frames.retain(|x| x.child != f);
        p.frames.push(Frame {
            parent: hand_frame(&hand),
            child: f,
            xyz_m: [0.0; 3],
            quat_xyzw: [0.0, 0.0, 0.0, 1.0],
        });
        p.held.insert(o, arm);
    }
    p
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::plan::tests::with_ctx;
    use crate::plan::{Context, Protocol, ProtocolError};

    fn config() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
    }

    fn refused(ctx: &Context, text: &str) -> Shown {
        match Protocol::parse(text, Path::new("p.toml"), ctx) {
            Err(ProtocolError::Refused { shown, .. }) => *shown,
            Err(e) => panic!("refused without a motion to show: {e}"),
            Ok(_) => panic!("not refused"),
        }
    }

    fn specs(ctx: &Context) -> BTreeMap<String, HandSpec> {
        ctx.hands
            .iter()
            .map(|(h, c)| (h.clone(), c.spec.clone()))
            .collect()
    }

    #[test]
    fn a_collision_plays_the_planned_motion_with_both_bodies_red_and_its_time_and_depth() {
        with_ctx(|ctx| {
            let transfer =
                std::fs::read_to_string(config().join("protocols/bimanual-transfer.toml")).unwrap();
            let ws = crate::plan::tests::crossed_workstation(ctx);
            let crossed = Context {
                workstation: &ws,
                ..*ctx
            };
            let shown = refused(&crossed, &transfer);
            let bench = Bench::new(&ws, ctx.embodiment, &ctx.library.objects);
            let d = draw(&shown, "r", &ws, ctx.embodiment, &bench, &specs(ctx));
            assert!(d.geometry.check().is_ok());
            assert_eq!(
                d.marked,
                vec!["object/centrifuge_tube_50ml/".to_string(), "bench".into()]
            );
            assert!(
                d.notes[0]
                    .2
                    .contains("collision at t = 31.51 s, 10.0 mm into each other"),
                "{:?}",
                d.notes
            );
            // 2.5 s before to 0.5 s after at 20 poses a second, the collision held a second.
            assert!(
                d.poses.len() >= 60 + 20 && d.poses.len() <= 62 + 20,
                "{}",
                d.poses.len()
            );
            assert!(d.poses.iter().all(|p| p.check().is_ok()));
            let held = &d.poses[d.poses.len() / 2];
            let tube = held
                .frames
                .iter()
                .find(|f| f.child == "object/centrifuge_tube_50ml")
                .unwrap();
            assert_eq!(tube.parent, "hand/left", "the tube rides in the left hand");
            assert!(held.frames.iter().any(|f| f.child == "hand/left/tip1"));
            // Every marked body is in the geometry, and the page colours it red.
            let look = crate::foxglove::Look {
                marked: d.marked.clone(),
                ..Default::default()
            };
            let red = d
                .geometry
                .bodies
                .iter()
                .filter(|b| {
                    crate::foxglove::colour_of(b, &d.geometry, &look)
                        == crate::foxglove::colour::FAULT
                })
                .count();
            assert!(red >= 3, "{red}");
        })
    }

    #[test]
    fn a_tip_beside_the_mouth_is_drawn_with_the_tip_and_mouth_red_and_the_offset() {
        with_ctx(|ctx| {
            let text = std::fs::read_to_string(config().join("protocols/bimanual-transfer.toml"))
                .unwrap()
                .replace(
                    "pair = \"pipette-over-tube\"\n",
                    "pair = \"pipette-over-tube\"\noffset_mm = [20.0, 0.0, 0.0]\n",
                );
            let shown = refused(ctx, &text);
            assert!(matches!(shown, Shown::Tip { .. }));
            let bench = Bench::new(ctx.workstation, ctx.embodiment, &ctx.library.objects);
            let d = draw(
                &shown,
                "r",
                ctx.workstation,
                ctx.embodiment,
                &bench,
                &specs(ctx),
            );
            for m in &d.marked {
                assert!(d.geometry.bodies.iter().any(|b| &b.id == m), "{m}");
            }
            assert!(d
                .marked
                .contains(&"object/centrifuge_tube_50ml/mouth".to_string()));
            assert!(d.notes[0].2.contains("20.0 mm off"), "{:?}", d.notes);
            assert!(d.notes[1].2.contains("off the axis"), "{:?}", d.notes);
            assert_eq!(d.poses.len(), 1);
            assert_eq!(STEP.as_secs_f64(), STEP_S, "played at real time");
        })
    }
}
