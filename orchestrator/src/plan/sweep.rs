//! The protocol's arm motions swept for collisions before anything moves: each arm's moves on
//! the predicted timeline (earliest starts), what its hand carries meanwhile (from the hand node
//! that takes an object to the release of that hand), checked against the other arm, the bench
//! top and the embodiment's fixed bodies by [`arm_adapters::collision::check`].

use std::collections::BTreeMap;

use arm_adapters::collision::{self, object_capsules, Capsule, Move, Scene, Timeline};
use arm_adapters::JointTrajectory;

use crate::plan::{Action, Context, Node};

/// No point of an arm moves more than this between two checks (m).
pub const RESOLUTION_M: f64 = 0.002;

/// Why the motions were refused, and the motions themselves where two bodies collide (for
/// `orchestrator check --show`).
#[derive(Debug, Clone)]
pub struct Refusal(pub String, pub Option<Box<Collided>>);

/// A collision to draw: when, which two bodies, how deep, and every arm's motions.
#[derive(Debug, Clone)]
pub struct Collided {
    pub t_s: f64,
    pub a: collision::Body,
    pub b: collision::Body,
    pub distance_m: f64,
    /// Each arm: its name, where it starts, and its moves.
    pub arms: Vec<(String, Vec<f64>, Vec<PlannedMove>)>,
}

/// A planned move: its start (robot s), its trajectory, the object its hand carries meanwhile.
pub type PlannedMove = (f64, JointTrajectory, Option<String>);

impl Collided {
    /// Each arm's joints at `t` (holding still between moves).
    pub fn joints_at(&self, t: f64) -> Vec<(String, Vec<f64>, Option<String>)> {
        self.arms
            .iter()
            .map(|(arm, start, moves)| {
                let mut q = start.clone();
                let mut held = None;
                for (t0, tr, h) in moves {
                    if t < *t0 {
                        break;
                    }
                    held = h.clone();
                    if t <= t0 + tr.duration_s {
                        q = tr.sample(t - t0).0;
                        break;
                    }
                    q = tr.to.clone();
                }
                (arm.clone(), q, held)
            })
            .collect()
    }
}

/// Sweeps the motions of `nodes` started at `start` (robot s); `Err` names the two bodies, the
/// nodes and the time.
pub fn check(ctx: &Context, nodes: &[Node], start: &[f64]) -> Result<(), Refusal> {
    if start.len() != nodes.len() {
        return Err(Refusal(
            format!(
                "{} start times for {} nodes: the timeline does not match the protocol",
                start.len(),
                nodes.len()
            ),
            None,
        ));
    }
    let emb = ctx.embodiment;
    // When each hand takes and lets go of an object.
    let mut holds: BTreeMap<String, Vec<(f64, Option<String>)>> = BTreeMap::new();
    for (i, n) in nodes.iter().enumerate() {
        match &n.action {
            Action::Hand { hand, request } => holds
                .entry(hand.to_string())
                .or_default()
                .push((start[i] + n.predicted_s, Some(request.object.clone()))),
            Action::Release { hand } => holds
                .entry(hand.to_string())
                .or_default()
                .push((start[i] + n.predicted_s, None)),
            _ => {}
        }
    }
    for v in holds.values_mut() {
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    let caps: BTreeMap<&str, Vec<Capsule>> = ctx
        .library
        .objects
        .iter()
        .map(|o| (o.name.as_str(), object_capsules(o)))
        .collect();
    let held_at = |hand: &str, t: f64| -> Option<(String, Vec<Capsule>)> {
        let obj = holds
            .get(hand)?
            .iter()
            .take_while(|(at, _)| *at <= t + 1e-9)
            .last()?
            .1
            .clone()?;
        let c = caps.get(obj.as_str())?.clone();
        Some((obj, c))
    };
    // Each arm's moves, in time order.
    let mut order: Vec<usize> = (0..nodes.len()).collect();
    order.sort_by(|&a, &b| start[a].total_cmp(&start[b]));
    let mut timelines = vec![];
    for arm in &emb.arms {
        let mut q = arm.home.clone();
        let mut moves = vec![];
        for &i in &order {
            let n = &nodes[i];
            let Some((_, targets)) = n.arm_targets.iter().find(|(a, _)| *a == arm.name) else {
                continue;
            };
            let mut t = start[i];
            for target in targets {
                let tr = JointTrajectory::plan(&arm.chain, &q, target, arm.speed_scale);
                let d = tr.duration_s;
                moves.push(Move {
                    start_s: t,
                    held: held_at(&arm.hand, t),
                    trajectory: tr,
                    by: n.id.clone(),
                });
                t += d;
                q = target.clone();
            }
        }
        // A hand that takes or lets go of something while its arm stands still: a zero-length
        // move there carries the change.
        if let Some(events) = holds.get(&arm.hand) {
            for (t, _) in events {
                let q_then = moves
                    .iter()
                    .rev()
                    .find(|m| m.start_s + m.trajectory.duration_s <= *t)
                    .map_or(arm.home.clone(), |m| m.trajectory.to.clone());
                moves.push(Move {
                    start_s: *t,
                    held: held_at(&arm.hand, *t),
                    trajectory: JointTrajectory {
                        from: q_then.clone(),
                        to: q_then,
                        duration_s: 0.0,
                    },
                    by: "(hand)".into(),
                });
            }
        }
        moves.sort_by(|a, b| a.start_s.total_cmp(&b.start_s));
        timelines.push(Timeline {
            arm,
            geometry: &arm.geometry,
            start: arm.home.clone(),
            moves,
        });
    }
    let scene = Scene {
        bench_top_z_m: ctx.workstation.bench_top_z_m,
        fixed: emb.fixed.clone(),
    };
    match collision::check(&scene, &timelines, RESOLUTION_M) {
        None => Ok(()),
        Some(c) => {
            let mut during: Vec<String> = c
                .during
                .iter()
                .filter(|n| n.as_str() != "(hand)")
                .map(|n| format!("`{n}`"))
                .collect();
            during.dedup();
            let gap = if c.contact.distance_m < 0.0 {
                format!("{:.0} mm into each other", -c.contact.distance_m * 1000.0)
            } else {
                format!(
                    "{:.1} mm apart, within the sweep's {:.0} mm resolution",
                    c.contact.distance_m * 1000.0,
                    RESOLUTION_M * 1000.0
                )
            };
            let shown = Collided {
                t_s: c.t_s,
                a: c.contact.a.clone(),
                b: c.contact.b.clone(),
                distance_m: c.contact.distance_m,
                arms: timelines
                    .iter()
                    .map(|tl| {
                        let moves = tl
                            .moves
                            .iter()
                            .map(|m| {
                                (
                                    m.start_s,
                                    m.trajectory.clone(),
                                    m.held.as_ref().map(|(o, _)| o.clone()),
                                )
                            })
                            .collect();
                        (tl.arm.name.clone(), tl.start.clone(), moves)
                    })
                    .collect(),
            };
            Err(Refusal(
                format!(
                    "{} and {} would collide at t = {:.2} s ({gap}) during node{} {}",
                    c.contact.a,
                    c.contact.b,
                    c.t_s,
                    if during.len() == 1 { "" } else { "s" },
                    if during.is_empty() {
                        "(none: the starting poses)".to_string()
                    } else {
                        during.join(" and ")
                    }
                ),
                Some(Box::new(shown)),
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use crate::plan::tests::with_ctx;
    use crate::plan::{Context, Protocol};

    fn config() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
    }

    #[test]
    fn the_shipped_transfer_is_clear_and_a_pair_pose_that_drives_the_tube_into_the_bench_is_refused(
    ) {
        with_ctx(|ctx| {
            let file = config().join("protocols/bimanual-transfer.toml");
            let text = std::fs::read_to_string(&file).unwrap();
            Protocol::parse(&text, &file, ctx).unwrap();
            // The tube hand 50 mm lower: the tube it holds (its seat 60 mm below the hand) goes
            // 10 mm into the bench top.
            let ws = crate::plan::tests::crossed_workstation(ctx);
            let crossed = Context {
                workstation: &ws,
                ..*ctx
            };
            let e = Protocol::parse(&text, &file, &crossed)
                .unwrap_err()
                .to_string();
            eprintln!("{e}");
            assert!(e.contains("would collide at t = "), "{e}");
            assert!(
                e.contains("`centrifuge_tube_50ml` in arm `left`'s hand") && e.contains("bench"),
                "{e}"
            );
            assert!(e.contains("`position`"), "{e}");
        });
    }
}
