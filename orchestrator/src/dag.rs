//! Protocol files (`config/protocols/*.toml`) as a task DAG (petgraph), validated before anything
//! moves, with a predicted timeline and critical path.
//!
//! A node is one of: a hand procedure on an object (holds its hand and the arm carrying it: the
//! arm stays still during in-hand manipulation), an arm motion to an object's approach waypoint
//! (holds the arm and its hand), a two-hand relative pose (holds both arms and hands), or a wait.
//! Validation: unique ids, known dependencies, acyclic, every hand/arm/object/pair known to the
//! embodiment and workstation, no two nodes that can run at the same time share a resource,
//! every pose reachable, every hand node accepted by its procedure's checks and run once in a
//! local simulation (which also gives its duration).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use arm_adapters::bench::{Bench, ObjectPose};
use arm_adapters::kinematics::{IkOptions, JointTrajectory};
use arm_adapters::workstation::{grasp_frames, plan_pair, Workstation};
use arm_adapters::Embodiment;
use hand_agent::agent::ProcedureRequest;
use hand_agent::sim::SimulatedHand;
use nalgebra::{Isometry3, Translation3};
use petgraph::algo::{has_path_connecting, toposort};
use petgraph::graph::{DiGraph, NodeIndex};
use serde::{Deserialize, Serialize};
use tasks::config::{read, ConfigError, Source};
use tasks::object::{Criterion, Library};
use tasks::protocol::Jaws;
use tasks::HandConfig;
use toml::Spanned;

/// What a node does.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Action {
    Hand {
        hand: String,
        #[serde(flatten)]
        request: ProcedureRequest,
    },
    Arm {
        arm: String,
        object: String,
        /// "pre-grasp", "grasp" (via pre-grasp) or "lift".
        to: String,
    },
    Pair {
        pair: String,
    },
    Wait {
        seconds: f64,
    },
    /// Open both grippers of a hand: put the object back in its holder (deliberately).
    Release {
        hand: String,
    },
}

#[derive(Debug, Clone, Serialize)]
pub struct Node {
    pub id: String,
    pub action: Action,
    pub after: Vec<String>,
    pub retries: u32,
    /// A completion nothing could judge (hardware without a world) fails this node.
    pub verify: bool,
    /// Robot seconds the node may take before the run is aborted: the predicted duration x the
    /// protocol's `deadline_factor` + `deadline_margin_s`, or the node's own `deadline_s`.
    pub deadline_s: f64,
    /// Resources held while it runs ("hand:left", "arm:left").
    pub holds: BTreeSet<String>,
    /// Predicted duration in robot time (s).
    pub predicted_s: f64,
    /// Arm joint targets, for arm and pair nodes: (arm, waypoints).
    #[serde(skip)]
    pub arm_targets: Vec<(String, Vec<Vec<f64>>)>,
    /// The predicted bench after this node: the objects out of their holders, with poses.
    pub predicted_objects: Vec<ObjectPose>,
}

/// A validated protocol with its prediction.
#[derive(Debug, Clone, Serialize)]
pub struct Protocol {
    pub name: String,
    pub description: String,
    #[serde(skip)]
    pub file: PathBuf,
    pub nodes: Vec<Node>,
    /// Predicted start of each node (robot s), in node order.
    pub predicted_start: Vec<f64>,
    pub predicted_makespan_s: f64,
    /// Node ids along the critical path.
    pub critical_path: Vec<String>,
    /// The sum of every node's duration (running them one after another).
    pub serial_s: f64,
    #[serde(skip)]
    pub graph: DiGraph<usize, ()>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawProtocol {
    name: String,
    description: String,
    #[serde(default)]
    deadline_factor: Option<Spanned<f64>>,
    #[serde(default)]
    deadline_margin_s: Option<Spanned<f64>>,
    nodes: Vec<Spanned<RawNode>>,
}

/// Default node deadline: predicted duration x this ...
pub const DEADLINE_FACTOR: f64 = 1.5;
/// ... + this many robot seconds.
pub const DEADLINE_MARGIN_S: f64 = 5.0;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNode {
    id: String,
    #[serde(default)]
    after: Vec<String>,
    #[serde(default)]
    retries: u32,
    #[serde(default)]
    deadline_s: Option<f64>,
    #[serde(default)]
    verify: bool,
    // hand
    #[serde(default)]
    hand: Option<String>,
    #[serde(default)]
    object: Option<String>,
    #[serde(default)]
    procedure: Option<String>,
    #[serde(default)]
    reverse: bool,
    #[serde(default)]
    success: Option<Vec<Criterion>>,
    #[serde(default)]
    params: BTreeMap<String, f64>,
    // arm
    #[serde(default)]
    arm: Option<String>,
    #[serde(default)]
    to: Option<String>,
    // pair
    #[serde(default)]
    pair: Option<String>,
    // wait
    #[serde(default)]
    wait_s: Option<f64>,
    // release
    #[serde(default)]
    release: Option<String>,
}

/// Everything a protocol is checked against.
#[derive(Clone, Copy)]
pub struct Context<'a> {
    pub embodiment: &'a Embodiment,
    pub workstation: &'a Workstation,
    pub library: &'a Library,
    /// Hand configs by hand name.
    pub hands: &'a BTreeMap<String, HandConfig>,
}

/// Why a protocol was refused.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{file}: {message}")]
    Invalid { file: String, message: String },
}

fn invalid(file: &Path, message: impl Into<String>) -> ProtocolError {
    ProtocolError::Invalid {
        file: file.display().to_string(),
        message: message.into(),
    }
}

impl Protocol {
    pub fn load(file: impl AsRef<Path>, ctx: &Context) -> Result<Protocol, ProtocolError> {
        let file = file.as_ref();
        Self::parse(&read(file)?, file, ctx)
    }

    pub fn parse(text: &str, file: &Path, ctx: &Context) -> Result<Protocol, ProtocolError> {
        let src = Source { file, text };
        let raw: RawProtocol = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let emb = ctx.embodiment;
        let arm_of_hand = |h: &str| {
            emb.arms
                .iter()
                .find(|a| a.hand == h)
                .map(|a| a.name.clone())
        };
        // A node names a role the embodiment maps (`tube_hand`), or an arm or a hand directly.
        let hand_for = |h: &str| -> Option<String> {
            match emb.roles.get(h) {
                Some(arm) => emb.arm(arm).map(|a| a.hand.clone()),
                None => ctx.hands.contains_key(h).then(|| h.to_string()),
            }
        };
        let unknown = |what: &str, h: &str| {
            format!(
                "unknown {what} `{h}`: embodiment `{}` maps roles {} (arms: {})",
                emb.name,
                emb.roles_text(),
                emb.arms
                    .iter()
                    .map(|a| a.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        };
        let mut nodes = vec![];
        let mut ids = BTreeSet::new();
        for rn in &raw.nodes {
            let (span, n) = (rn.span(), rn.get_ref());
            let err = |field: &str, msg: String| {
                src.error(span.clone(), field, format!("node `{}`: {msg}", n.id))
            };
            if !ids.insert(n.id.clone()) {
                return Err(err("id", "two nodes have this id".into()).into());
            }
            let kinds = [
                n.hand.is_some(),
                n.arm.is_some(),
                n.pair.is_some(),
                n.wait_s.is_some(),
                n.release.is_some(),
            ];
            if kinds.iter().filter(|k| **k).count() != 1 {
                return Err(err("hand", "a node is exactly one of: hand (+object), arm (+object, to), pair, wait_s, release (a hand)".into()).into());
            }
            let mut holds = BTreeSet::new();
            let action = if let Some(h) = &n.release {
                let Some(h) = &hand_for(h) else {
                    return Err(err("release", unknown("hand or role", h)).into());
                };
                let arm = arm_of_hand(h).ok_or_else(|| {
                    err(
                        "release",
                        format!("no arm of embodiment `{}` carries hand `{h}`", emb.name),
                    )
                })?;
                holds.insert(format!("hand:{h}"));
                holds.insert(format!("arm:{arm}"));
                Action::Release { hand: h.clone() }
            } else if let Some(h) = &n.hand {
                let object = n
                    .object
                    .clone()
                    .ok_or_else(|| err("object", "a hand node needs `object`".into()))?;
                let Some(h) = &hand_for(h) else {
                    return Err(err("hand", unknown("hand or role", h)).into());
                };
                let arm = arm_of_hand(h).ok_or_else(|| {
                    err(
                        "hand",
                        format!("no arm of embodiment `{}` carries hand `{h}`", emb.name),
                    )
                })?;
                if !ctx.library.objects.iter().any(|o| o.name == object) {
                    return Err(err("object", format!("unknown object `{object}`")).into());
                }
                holds.insert(format!("hand:{h}"));
                holds.insert(format!("arm:{arm}"));
                Action::Hand {
                    hand: h.clone(),
                    request: ProcedureRequest {
                        object,
                        procedure: n.procedure.clone(),
                        reverse: n.reverse,
                        success: n.success.clone(),
                        params: n.params.clone(),
                        // A protocol goes on with what the arm presented, never a new unit.
                        fresh: false,
                    },
                }
            } else if let Some(a) = &n.arm {
                let arm = emb
                    .arm_for(a)
                    .ok_or_else(|| err("arm", unknown("arm or role", a)))?;
                let a = &arm.name;
                let object = n.object.clone().ok_or_else(|| {
                    err(
                        "object",
                        "an arm node needs `object` (whose approach it moves to)".into(),
                    )
                })?;
                if !ctx.workstation.holders.iter().any(|h| h.object == object) {
                    return Err(err(
                        "object",
                        format!(
                            "workstation `{}` has no holder for `{object}`",
                            ctx.workstation.name
                        ),
                    )
                    .into());
                }
                let holder = ctx
                    .workstation
                    .holders
                    .iter()
                    .find(|h| h.object == object)
                    .expect("just checked");
                if let Some(ha) = &holder.arm {
                    if ha != a {
                        return Err(err(
                            "arm",
                            format!(
                                "workstation `{}` gives `{object}` to arm `{ha}`, not `{a}`",
                                ctx.workstation.name
                            ),
                        )
                        .into());
                    }
                }
                let to = n.to.clone().unwrap_or_else(|| "grasp".into());
                if !["pre-grasp", "grasp", "lift"].contains(&to.as_str()) {
                    return Err(err(
                        "to",
                        format!("`to` must be pre-grasp, grasp or lift, not `{to}`"),
                    )
                    .into());
                }
                holds.insert(format!("arm:{a}"));
                holds.insert(format!("hand:{}", arm.hand));
                Action::Arm {
                    arm: a.clone(),
                    object,
                    to,
                }
            } else if let Some(p) = &n.pair {
                let pp = ctx
                    .workstation
                    .pairs
                    .iter()
                    .find(|x| &x.name == p)
                    .ok_or_else(|| {
                        err(
                            "pair",
                            format!("workstation `{}` has no pair `{p}`", ctx.workstation.name),
                        )
                    })?;
                for a in [&pp.first_arm, &pp.second_arm] {
                    holds.insert(format!("arm:{a}"));
                    holds.insert(format!(
                        "hand:{}",
                        emb.arm(a).expect("checked by the workstation").hand
                    ));
                }
                Action::Pair { pair: p.clone() }
            } else {
                let s = n.wait_s.unwrap_or(0.0);
                if !(s.is_finite() && s >= 0.0) {
                    return Err(err("wait_s", "must be >= 0".into()).into());
                }
                Action::Wait { seconds: s }
            };
            if let Some(d) = n.deadline_s {
                if !(d.is_finite() && d > 0.0 && d <= 86_400.0) {
                    return Err(err("deadline_s", "must be between 0 and 86400 s".into()).into());
                }
            }
            nodes.push(Node {
                id: n.id.clone(),
                action,
                after: n.after.clone(),
                retries: n.retries,
                verify: n.verify,
                deadline_s: n.deadline_s.unwrap_or(0.0),
                holds,
                predicted_s: 0.0,
                arm_targets: vec![],
                predicted_objects: vec![],
            });
        }
        // The graph.
        let mut g = DiGraph::<usize, ()>::new();
        let idx: Vec<NodeIndex> = (0..nodes.len()).map(|i| g.add_node(i)).collect();
        let by_id: BTreeMap<String, usize> = nodes
            .iter()
            .enumerate()
            .map(|(i, n)| (n.id.clone(), i))
            .collect();
        for (i, n) in nodes.iter().enumerate() {
            for d in &n.after {
                let j = *by_id.get(d).ok_or_else(|| {
                    invalid(
                        file,
                        format!("node `{}` comes after `{d}`, which is not a node", n.id),
                    )
                })?;
                g.add_edge(idx[j], idx[i], ());
            }
        }
        let order = toposort(&g, None).map_err(|c| {
            invalid(
                file,
                format!(
                    "the protocol has a cycle through node `{}`",
                    nodes[g[c.node_id()]].id
                ),
            )
        })?;
        // Resources: nodes that can run at the same time must not share one.
        for a in 0..nodes.len() {
            for b in a + 1..nodes.len() {
                let ordered = has_path_connecting(&g, idx[a], idx[b], None)
                    || has_path_connecting(&g, idx[b], idx[a], None);
                if ordered {
                    continue;
                }
                if let Some(r) = nodes[a].holds.intersection(&nodes[b].holds).next() {
                    return Err(invalid(file, format!(
                        "nodes `{}` and `{}` can run at the same time and both hold {}: order them with `after`",
                        nodes[a].id, nodes[b].id, r.replace(':', " `") + "`"
                    )));
                }
            }
        }
        let order: Vec<usize> = order.into_iter().map(|n| g[n]).collect();
        predict(file, ctx, &mut nodes, &order)?;
        let positive = |v: &Option<Spanned<f64>>, field: &str, default: f64, lo: f64| match v {
            Some(x) if !(x.get_ref().is_finite() && *x.get_ref() >= lo && *x.get_ref() <= 1e4) => {
                Err(src.error(x.span(), field, format!("must be between {lo} and 10000")))
            }
            Some(x) => Ok(*x.get_ref()),
            None => Ok(default),
        };
        let factor = positive(
            &raw.deadline_factor,
            "deadline_factor",
            DEADLINE_FACTOR,
            1.0,
        )?;
        let margin = positive(
            &raw.deadline_margin_s,
            "deadline_margin_s",
            DEADLINE_MARGIN_S,
            0.0,
        )?;
        for (rn, n) in raw.nodes.iter().zip(nodes.iter_mut()) {
            n.deadline_s = rn
                .get_ref()
                .deadline_s
                .unwrap_or(n.predicted_s * factor + margin);
        }
        // Timeline: earliest starts, critical path.
        let mut start = vec![0.0; nodes.len()];
        let mut via: Vec<Option<usize>> = vec![None; nodes.len()];
        for &i in &order {
            for d in &nodes[i].after {
                let j = by_id[d];
                let end = start[j] + nodes[j].predicted_s;
                if end > start[i] {
                    start[i] = end;
                    via[i] = Some(j);
                }
            }
        }
        // Every arm motion on that timeline, swept for collisions.
        crate::sweep::check(ctx, &nodes, &start).map_err(|r| invalid(file, r.0))?;
        let (last, makespan) = (0..nodes.len())
            .map(|i| (i, start[i] + nodes[i].predicted_s))
            .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
        let mut path = vec![];
        let mut cur = (!nodes.is_empty()).then_some(last);
        while let Some(i) = cur {
            path.push(nodes[i].id.clone());
            cur = via[i];
        }
        path.reverse();
        let serial_s = nodes.iter().map(|n| n.predicted_s).sum();
        Ok(Protocol {
            name: raw.name,
            description: raw.description,
            file: file.to_path_buf(),
            nodes,
            predicted_start: start,
            predicted_makespan_s: makespan,
            critical_path: path,
            serial_s,
            graph: g,
        })
    }

    /// Indices of the nodes that depend on `i`, directly or not.
    pub fn dependents(&self, i: usize) -> Vec<usize> {
        let idx = |k: usize| NodeIndex::new(k);
        (0..self.nodes.len())
            .filter(|&k| k != i && has_path_connecting(&self.graph, idx(i), idx(k), None))
            .collect()
    }
}

/// Plans every arm move and runs every hand node once in a local simulation, in topological
/// order, recording durations (robot time) and arm targets. Any refusal fails validation.
fn predict(
    file: &Path,
    ctx: &Context,
    nodes: &mut [Node],
    order: &[usize],
) -> Result<(), ProtocolError> {
    let emb = ctx.embodiment;
    let opts = IkOptions::default();
    let mut arm_q: BTreeMap<String, Vec<f64>> = emb
        .arms
        .iter()
        .map(|a| (a.name.clone(), a.home.clone()))
        .collect();
    // One simulated hand per hand, homed as its agent is at start.
    let mut sims: BTreeMap<String, SimulatedHand> = BTreeMap::new();
    // The bench world: what each hand takes rides with its arm from then on.
    let mut bench = Bench::new(ctx.workstation, emb, &ctx.library.objects);
    let arm_of_hand = |hand: &str| {
        emb.arms
            .iter()
            .find(|a| a.hand == hand)
            .map(|a| a.name.clone())
    };
    for &i in order {
        let n = &mut nodes[i];
        match n.action.clone() {
            Action::Wait { seconds } => n.predicted_s = seconds,
            Action::Release { hand } => {
                // Open both jaws fully (a free move at 30 mm/s from wherever they are).
                let cfg = &ctx.hands[&hand];
                n.predicted_s = 2.0 * cfg.spec.joints[0].max_mm / 30.0 / 2.0 + 0.1;
                if let Some(sim) = sims.get_mut(&hand) {
                    let t0 = sim.now_s();
                    sim.release(Jaws::Both)
                        .map_err(|e| invalid(file, format!("node `{}`: {e}", n.id)))?;
                    n.predicted_s = sim.now_s() - t0;
                }
                if let Some(arm) = arm_of_hand(&hand) {
                    bench.let_go(&arm);
                }
            }
            Action::Arm { arm, object, to } => {
                let a = emb.arm(&arm).expect("checked");
                let holder = ctx
                    .workstation
                    .holders
                    .iter()
                    .find(|h| h.object == object)
                    .expect("checked");
                let obj = ctx
                    .library
                    .objects
                    .iter()
                    .find(|o| o.name == object)
                    .expect("checked");
                let (grasp, pre, lift) = grasp_frames(&obj.approach);
                let g = holder.pose * grasp;
                let pose = |name: &str| -> Isometry3<f64> {
                    match name {
                        "pre-grasp" => holder.pose * pre,
                        "grasp" => g,
                        _ => Isometry3::from_parts(
                            Translation3::from(g.translation.vector + lift),
                            g.rotation,
                        ),
                    }
                };
                let seq: Vec<&str> = match to.as_str() {
                    "grasp" => vec!["pre-grasp", "grasp"],
                    other => vec![other],
                };
                let mut q = arm_q[&arm].clone();
                let mut targets = vec![];
                let mut total = 0.0;
                for w in seq {
                    let s = a.chain.ik(&a.flange_target(&pose(w)), &q, &a.home, &opts).map_err(|e| {
                        invalid(file, format!("node `{}`: arm `{arm}` cannot reach the {w} of `{object}`: {e}", n.id))
                    })?;
                    total += JointTrajectory::plan(&a.chain, &q, &s.q, a.speed_scale).duration_s;
                    q = s.q;
                    targets.push(q.clone());
                }
                bench
                    .set_arm(&arm, &q)
                    .map_err(|e| invalid(file, format!("node `{}`: {e}", n.id)))?;
                arm_q.insert(arm.clone(), q);
                n.predicted_s = total;
                n.arm_targets = vec![(arm, targets)];
            }
            Action::Pair { pair } => {
                let p = ctx
                    .workstation
                    .pairs
                    .iter()
                    .find(|x| x.name == pair)
                    .expect("checked");
                let plan = plan_pair(ctx.workstation, emb, p)
                    .map_err(|e| invalid(file, format!("node `{}`: {e}", n.id)))?;
                let mut longest: f64 = 0.0;
                n.arm_targets.clear();
                for (arm, wp) in [(&p.first_arm, &plan.first), (&p.second_arm, &plan.second)] {
                    let a = emb.arm(arm).expect("checked");
                    let d = JointTrajectory::plan(&a.chain, &arm_q[arm], &wp.joints, a.speed_scale)
                        .duration_s;
                    longest = longest.max(d);
                    bench
                        .set_arm(arm, &wp.joints)
                        .map_err(|e| invalid(file, format!("node `{}`: {e}", n.id)))?;
                    arm_q.insert(arm.clone(), wp.joints.clone());
                    n.arm_targets.push((arm.clone(), vec![wp.joints.clone()]));
                }
                n.predicted_s = longest;
            }
            Action::Hand { hand, request: req } => {
                let object = req.object.clone();
                let cfg = &ctx.hands[&hand];
                if !sims.contains_key(&hand) {
                    let mut h = SimulatedHand::new(cfg)
                        .map_err(|e| invalid(file, format!("simulating hand `{hand}`: {e}")))?;
                    h.home()
                        .map_err(|e| invalid(file, format!("simulating hand `{hand}`: {e}")))?;
                    sims.insert(hand.clone(), h);
                }
                let sim = sims.get_mut(&hand).expect("inserted");
                let t0 = sim.now_s();
                let done = sim.run(ctx.library, &req).map_err(|e| {
                    invalid(
                        file,
                        format!("node `{}` (hand `{hand}`, `{object}`): {e}", n.id),
                    )
                })?;
                if done.success != Some(true) {
                    return Err(invalid(
                        file,
                        format!(
                            "node `{}` (hand `{hand}`, `{object}`) fails in simulation: {}",
                            n.id,
                            done.reasons.join("; ")
                        ),
                    ));
                }
                n.predicted_s = sim.now_s() - t0;
                // The hand's world holds the object: it rides with the arm, if the arm has the
                // hand at the object's grasp (a hand on no arm works at a fixed station).
                if let (Some(held), Some(arm)) = (sim.holding(), arm_of_hand(&hand)) {
                    bench.take(&arm, &held).map_err(|e| {
                        invalid(
                            file,
                            format!("node `{}` (hand `{hand}`, `{object}`): {e}", n.id),
                        )
                    })?;
                }
            }
        }
        n.predicted_objects = bench.moved();
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn with_ctx<R>(f: impl FnOnce(&Context) -> R) -> R {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let mut hands = BTreeMap::new();
        for h in ["left", "right"] {
            let c = HandConfig::load(dir.join(format!("hands/{h}.toml"))).unwrap();
            hands.insert(h.to_string(), c);
        }
        let names: Vec<String> = hands.keys().cloned().collect();
        let emb = Embodiment::load(dir.join("embodiments/humanoid.toml"), &names).unwrap();
        let lib = Library::load(&dir, &hands["left"].spec).unwrap();
        let ws = Workstation::load(
            dir.join("workstations/humanoid-bench.toml"),
            &emb,
            &lib.objects,
        )
        .unwrap();
        f(&Context {
            embodiment: &emb,
            workstation: &ws,
            library: &lib,
            hands: &hands,
        })
    }

    fn parse(text: &str) -> Result<Protocol, ProtocolError> {
        with_ctx(|ctx| Protocol::parse(text, Path::new("p.toml"), ctx))
    }

    #[test]
    fn the_timeline_and_critical_path_follow_the_longest_chain() {
        let p = parse(
            r#"
name = "t"
description = "waits only"
[[nodes]]
id = "a"
wait_s = 2.0
[[nodes]]
id = "b"
wait_s = 5.0
[[nodes]]
id = "c"
wait_s = 1.0
after = ["a", "b"]
[[nodes]]
id = "d"
wait_s = 0.5
after = ["a"]
"#,
        )
        .unwrap();
        assert_eq!(p.critical_path, ["b", "c"]);
        assert!((p.predicted_makespan_s - 6.0).abs() < 1e-12);
        assert!((p.serial_s - 8.5).abs() < 1e-12);
        assert_eq!(p.predicted_start, [0.0, 0.0, 5.0, 2.0]);
        assert_eq!(p.dependents(0), [2, 3]);
    }

    #[test]
    fn structure_errors_are_named() {
        let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"a\"\nwait_s = 1.0\nafter = [\"zz\"]\n").unwrap_err();
        assert!(e.to_string().contains("comes after `zz`"), "{e}");
        let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"a\"\nwait_s = 1.0\nafter = [\"b\"]\n[[nodes]]\nid = \"b\"\nwait_s = 1.0\nafter = [\"a\"]\n").unwrap_err();
        assert!(e.to_string().contains("cycle"), "{e}");
        let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"a\"\nwait_s = 1.0\nhand = \"left\"\n").unwrap_err();
        assert!(e.to_string().contains("exactly one of"), "{e}");
        let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"a\"\nrelease = \"left\"\n[[nodes]]\nid = \"b\"\narm = \"left\"\nobject = \"centrifuge_tube_50ml\"\n").unwrap_err();
        assert!(e.to_string().contains("can run at the same time"), "{e}");
    }

    #[test]
    fn a_hand_cannot_hold_what_its_arm_never_brought_it_to_and_held_objects_ride() {
        // Opening the tube with the arm still at home: the hand's world would hold a tube that
        // stands in its holder half a metre away.
        let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"open\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\n").unwrap_err();
        let e = e.to_string();
        assert!(
            e.contains("node `open`") && e.contains("mm from the grasp its object file names"),
            "{e}"
        );
        // Approached first, it is taken, and the lift carries it 50 mm up.
        let p = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"to\"\narm = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nto = \"grasp\"\n[[nodes]]\nid = \"open\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nafter = [\"to\"]\n[[nodes]]\nid = \"up\"\narm = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nto = \"lift\"\nafter = [\"open\"]\n").unwrap();
        assert!(p.nodes[0].predicted_objects.is_empty());
        let held = &p.nodes[1].predicted_objects;
        assert_eq!(held.len(), 1);
        assert!(
            matches!(&held[0].place, arm_adapters::bench::Place::Held { arm, .. } if arm == "left")
        );
        let up = &p.nodes[2].predicted_objects[0];
        assert!(
            (up.xyz_m[2] - held[0].xyz_m[2] - 0.05).abs() < 1e-3,
            "{up:?}"
        );
    }

    #[test]
    fn roles_resolve_to_the_embodiments_arms_and_an_unknown_one_lists_them() {
        // `tube_hand` is the humanoid's left arm (and its hand `left`): the same resource.
        let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"a\"\nrelease = \"tube_hand\"\n[[nodes]]\nid = \"b\"\narm = \"left\"\nobject = \"centrifuge_tube_50ml\"\n").unwrap_err();
        assert!(e.to_string().contains("can run at the same time"), "{e}");
        let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"a\"\narm = \"cap_hand\"\nobject = \"centrifuge_tube_50ml\"\n").unwrap_err();
        let e = e.to_string();
        assert!(
            e.contains("unknown arm or role `cap_hand`") && e.contains("tube_hand = left"),
            "{e}"
        );
    }
}
