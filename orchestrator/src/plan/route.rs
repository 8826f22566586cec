//! An arm move around the fixed world, as the plan's prediction makes it: the straight joint
//! move when the arm, its hand and what it carries stay clear of the bench top and the
//! embodiment's fixed bodies (a humanoid's torso) all the way, else a path from
//! [`arm_adapters::path`] (RRT-Connect, shortcut), each of its segments a rest-to-rest planned
//! move. The protocol's sweep then checks the whole timeline, the other arm included.

use std::time::Instant;

use arm_adapters::collision::{object_capsules, Capsule, Scene};
use arm_adapters::path::{self, arm_is_clear, PathOptions};
use arm_adapters::{Arm, IkError, IkOptions, IkSolution, JointTrajectory};
use nalgebra::Isometry3;

use crate::plan::Context;

/// Clearance a searched path keeps from the fixed world (m), away from its two ends (where a
/// hand may reach into a holder, and the sweep's own contact rule applies).
pub const CLEARANCE_M: f64 = 0.01;
/// How near (rad, any joint) a configuration must be to an end of the move for the exact rule.
pub const END_ZONE_RAD: f64 = 0.05;

/// A routed move.
#[derive(Debug, Clone)]
pub struct Route {
    /// The configurations after the start, the goal last.
    pub targets: Vec<Vec<f64>>,
    /// The planned moves' durations, summed (s).
    pub duration_s: f64,
    /// The straight move was clear.
    pub straight: bool,
    /// How long the search took (s).
    pub search_s: f64,
}

/// IK seeds tried for a clear solution when the usual one is not.
pub const CLEAR_IK_SEEDS: usize = 64;
/// Clear solutions gathered before the nearest is taken.
pub const CLEAR_IK_CANDIDATES: usize = 8;

fn scene_of(ctx: &Context) -> Scene {
    Scene {
        bench_top_z_m: ctx.workstation.bench_top_z_m,
        fixed: ctx.embodiment.fixed.clone(),
    }
}

fn capsules_of(ctx: &Context, held: Option<&str>) -> Option<(String, Vec<Capsule>)> {
    let h = held?;
    let o = ctx.library.objects.iter().find(|o| o.name == h)?;
    Some((h.to_string(), object_capsules(o)))
}

/// A configuration putting `arm`'s flange at `target` that keeps the arm, its hand and what it
/// carries clear of the fixed world: the usual IK solution (nearest the reference) when it is
/// clear; else, of the clear solutions from further seeds (a 7-joint arm reaches a pose with
/// many elbow positions), the one nearest the reference; the usual one if none is clear (the
/// protocol's sweep then refuses it, naming the bodies).
pub fn clear_ik(
    ctx: &Context,
    arm: &Arm,
    held: Option<&str>,
    target: &Isometry3<f64>,
    reference: &[f64],
    opts: &IkOptions,
) -> Result<IkSolution, IkError> {
    let usual = arm.chain.ik(target, reference, &arm.home, opts)?;
    let scene = scene_of(ctx);
    let caps = capsules_of(ctx, held);
    let held = caps.as_ref().map(|(h, c)| (h.as_str(), c.as_slice()));
    let clear = |q: &[f64]| arm_is_clear(&scene, arm, &arm.geometry, held, 0.0, q);
    if clear(&usual.q) {
        return Ok(usual);
    }
    let limits: Vec<(f64, f64)> = arm.chain.joints.iter().map(|j| (j.min, j.max)).collect();
    let one = IkOptions {
        extra_seeds: 0,
        ..*opts
    };
    let mut found: Vec<IkSolution> = vec![];
    for seed in path::seeds(&limits, CLEAR_IK_SEEDS, PathOptions::default().seed) {
        if let Ok(s) = arm.chain.ik(target, &seed, &seed, &one) {
            if clear(&s.q) {
                found.push(s);
                if found.len() >= CLEAR_IK_CANDIDATES {
                    break;
                }
            }
        }
    }
    let gap = |s: &IkSolution| {
        s.q.iter()
            .zip(reference)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
    };
    Ok(found
        .into_iter()
        .min_by(|a, b| gap(a).total_cmp(&gap(b)))
        .unwrap_or(usual))
}

/// Routes `arm` from `from` to `to`, carrying `held` (an object's name) if anything.
pub fn route(
    ctx: &Context,
    arm: &Arm,
    held: Option<&str>,
    from: &[f64],
    to: &[f64],
) -> Result<Route, path::PathError> {
    let t0 = Instant::now();
    let scene = scene_of(ctx);
    let caps = capsules_of(ctx, held);
    let held = caps.as_ref().map(|(h, c)| (h.as_str(), c.as_slice()));
    let exact = |q: &[f64]| arm_is_clear(&scene, arm, &arm.geometry, held, 0.0, q);
    let opts = PathOptions::default();
    let plan_of = |w: &[Vec<f64>]| -> f64 {
        w.windows(2)
            .map(|s| JointTrajectory::plan(&arm.chain, &s[0], &s[1], arm.speed_scale).duration_s)
            .sum()
    };
    if path::segment_free(from, to, opts.check_rad, &exact) {
        let w = vec![from.to_vec(), to.to_vec()];
        return Ok(Route {
            targets: vec![to.to_vec()],
            duration_s: plan_of(&w),
            straight: true,
            search_s: t0.elapsed().as_secs_f64(),
        });
    }
    let near = |q: &[f64], e: &[f64]| q.iter().zip(e).all(|(a, b)| (a - b).abs() <= END_ZONE_RAD);
    let free = |q: &[f64]| {
        let c = if near(q, from) || near(q, to) {
            0.0
        } else {
            CLEARANCE_M
        };
        arm_is_clear(&scene, arm, &arm.geometry, held, c, q)
    };
    let limits: Vec<(f64, f64)> = arm.chain.joints.iter().map(|j| (j.min, j.max)).collect();
    let p = path::plan(from, to, &limits, &free, &opts)?;
    tracing::debug!(
        "arm `{}`: a path of {} segments around the fixed world in {} tree growths, {:.1} ms",
        arm.name,
        p.waypoints.len() - 1,
        p.iterations,
        t0.elapsed().as_secs_f64() * 1e3
    );
    Ok(Route {
        duration_s: plan_of(&p.waypoints),
        targets: p.waypoints[1..].to_vec(),
        straight: p.straight,
        search_s: t0.elapsed().as_secs_f64(),
    })
}

/// [`route`], or the straight move when no path is found (the protocol's sweep then refuses it,
/// naming the bodies and the time).
pub fn route_or_straight(
    ctx: &Context,
    arm: &Arm,
    held: Option<&str>,
    from: &[f64],
    to: &[f64],
) -> Route {
    route(ctx, arm, held, from, to).unwrap_or_else(|e| {
        tracing::debug!("arm `{}`: no clear path ({e}): the straight move", arm.name);
        Route {
            targets: vec![to.to_vec()],
            duration_s: JointTrajectory::plan(&arm.chain, from, to, arm.speed_scale).duration_s,
            straight: true,
            search_s: 0.0,
        }
    })
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::plan::tests::with_ctx;
    use crate::plan::Protocol;

    /// The paper's continuous sequence on the humanoid: the usual IK solution for the spray
    /// bottle's pre-grasp puts the left forearm 20 mm into the torso; a clear solution is found
    /// and the protocol checks, every arm pose of it clear of the torso and the bench.
    #[test]
    fn the_continuous_sequence_checks_on_the_humanoid_with_clear_arm_poses() {
        with_ctx(|ctx| {
            let file = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../config/protocols/continuous-sequence.toml");
            let text = std::fs::read_to_string(&file).unwrap();
            let p = Protocol::parse(&text, &file, ctx).unwrap();
            let scene = scene_of(ctx);
            let mut poses = 0;
            for n in &p.nodes {
                for (arm, targets) in &n.arm_targets {
                    let a = ctx.embodiment.arm(arm).unwrap();
                    for q in targets {
                        poses += 1;
                        // What the hand carries is left out: the arm itself must be clear.
                        assert!(
                            arm_is_clear(&scene, a, &a.geometry, None, 0.0, q),
                            "node `{}`: arm `{arm}` at {q:?}",
                            n.id
                        );
                    }
                }
            }
            assert!(poses > 10, "{poses}");
            // The usual solution for the first move really is in the torso.
            let to_spray = p.nodes.iter().find(|n| n.id == "to_spray").unwrap();
            let (arm, targets) = &to_spray.arm_targets[0];
            let a = ctx.embodiment.arm(arm).unwrap();
            let usual = a
                .chain
                .ik(
                    &a.chain.fk(&targets[0]),
                    &a.home,
                    &a.home,
                    &IkOptions::default(),
                )
                .unwrap();
            assert!(!arm_is_clear(&scene, a, &a.geometry, None, 0.0, &usual.q));
        });
    }
}
