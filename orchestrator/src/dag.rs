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

use arm_adapters::bench::{Bench, Liquid, ObjectPose, Place, TipPlace};
use arm_adapters::kinematics::{IkOptions, JointTrajectory};
use arm_adapters::workstation::{grasp_frames, Workstation};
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
        /// "pre-grasp", "grasp" (via pre-grasp), "lift" or "place" (the grasp pose straight).
        to: String,
    },
    Pair {
        pair: String,
        /// A deliberate offset of the tip from the geometric goal (workstation frame, mm).
        offset_mm: [f64; 3],
    },
    /// The arm puts the tip of the pipette its hand holds into a vessel (a reservoir).
    Dip {
        arm: String,
        object: String,
        vessel: String,
        /// Below the rim; None: 5 mm below the liquid's surface.
        depth_mm: Option<f64>,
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
    /// The deadline is the node's own `deadline_s` (kept exactly), not the default.
    pub deadline_explicit: bool,
    /// Resources held while it runs ("hand:left", "arm:left").
    pub holds: BTreeSet<String>,
    /// Predicted duration in robot time (s).
    pub predicted_s: f64,
    /// Arm joint targets, for arm and pair nodes: (arm, waypoints).
    #[serde(skip)]
    pub arm_targets: Vec<(String, Vec<Vec<f64>>)>,
    /// The predicted bench after this node: the objects out of their holders, with poses.
    pub predicted_objects: Vec<ObjectPose>,
    /// A tip this node's motion puts into a vessel's mouth, checked by the world after it.
    pub tip_check: Option<TipCheck>,
    /// Liquid this node must leave in a vessel, judged by the bench world after it.
    pub expect_liquid: Option<LiquidExpect>,
    /// The predicted liquid after this node.
    pub predicted_liquid: Liquid,
    /// A hand node that works its object while the holder supports it (not lifted first).
    pub in_holder: bool,
}

/// The procedure that only grasps: the one hand node allowed on an object still in its holder.
pub const GRASP: &str = "grasp";

/// A tip goes into a mouth straight down its axis from this far above its goal (m).
pub const APPROACH_M: f64 = 0.10;

/// Largest angle between a tip's axis and the mouth's axis for the tip to count as in it.
pub const TIP_ANGLE_TOL_DEG: f64 = 5.0;

/// What a motion must achieve with a pipette's tip.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TipCheck {
    pub pipette: String,
    pub vessel: String,
    /// In the liquid (drawing), or inside the mouth above the liquid (dispensing).
    pub in_liquid: bool,
}

impl TipCheck {
    /// None if the tip is where it must be; else what the world measured.
    pub fn judge(&self, t: &TipPlace) -> Option<String> {
        let mut why = vec![];
        if !t.open {
            why.push(format!(
                "`{}` is closed (its cap is on): the tip cannot enter it",
                self.vessel
            ));
        } else if t.covered {
            why.push(format!(
                "the cap that came off `{}` is still over its mouth (carry it aside first: procedure `cap_aside`)",
                self.vessel
            ));
        }
        if t.angle_deg > TIP_ANGLE_TOL_DEG {
            why.push(format!(
                "tip axis {:.1} deg off the mouth's (at most {TIP_ANGLE_TOL_DEG})",
                t.angle_deg
            ));
        }
        if t.lateral_mm > t.room_mm {
            why.push(format!(
                "tip {:.1} mm off `{}`'s axis, beside its mouth (the bore leaves {:.1} mm)",
                t.lateral_mm, self.vessel, t.room_mm
            ));
        }
        if t.depth_mm <= 0.0 {
            why.push(format!("tip {:.1} mm above the rim", -t.depth_mm));
        }
        if self.in_liquid && t.depth_mm <= t.surface_mm {
            why.push(format!(
                "tip {:.1} mm below the rim, above the liquid at {:.1} mm",
                t.depth_mm, t.surface_mm
            ));
        }
        if !self.in_liquid && t.depth_mm >= t.surface_mm {
            why.push(format!(
                "tip {:.1} mm below the rim, in the liquid (its surface at {:.1} mm)",
                t.depth_mm, t.surface_mm
            ));
        }
        (!why.is_empty()).then(|| {
            format!(
                "`{}`'s tip in `{}`: {}",
                self.pipette,
                self.vessel,
                why.join("; ")
            )
        })
    }
}

/// "The tube holds V ± tol µL", judged from the bench world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LiquidExpect {
    pub vessel: String,
    pub ul: f64,
    pub tolerance_ul: f64,
}

impl LiquidExpect {
    pub fn judge(&self, liquid: &Liquid) -> Option<String> {
        let v = liquid.vessels.get(&self.vessel).copied().unwrap_or(0.0);
        // Fail closed: a volume that is not a number is not within any tolerance.
        let within = (v - self.ul).abs() <= self.tolerance_ul;
        (!within).then(|| {
            format!(
                "`{}` holds {v:.1} µL, needs {} ± {} µL",
                self.vessel, self.ul, self.tolerance_ul
            )
        })
    }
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
    #[serde(deserialize_with = "tasks::name::de")]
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
    #[serde(deserialize_with = "tasks::name::de")]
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
    #[serde(default)]
    offset_mm: Option<[f64; 3]>,
    // dip (with arm + object)
    #[serde(default)]
    dip: Option<String>,
    #[serde(default)]
    depth_mm: Option<f64>,
    // any node
    #[serde(default)]
    expect_liquid: Option<LiquidExpect>,
    // hand: the holder must support the object while the hand works it
    #[serde(default)]
    in_holder: bool,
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
    /// Refused for a motion the world would not allow: what to draw of it.
    #[error("{file}: {message}")]
    Refused {
        file: String,
        message: String,
        shown: Box<Shown>,
    },
}

/// What `orchestrator check --show` draws of a refusal.
#[derive(Debug, Clone)]
pub enum Shown {
    /// Two bodies collide along the planned motions.
    Collision(crate::sweep::Collided),
    /// A pipette's tip where the world says it misses a mouth.
    Tip {
        /// The bench world when the tip got there.
        bench: Box<Bench>,
        check: TipCheck,
        why: String,
    },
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
        let is_vessel = |v: &str| {
            ctx.workstation.reservoirs.iter().any(|r| r.name == v)
                || ctx
                    .library
                    .objects
                    .iter()
                    .any(|o| o.name == v && o.vessel.is_some())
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
                if let Some(vessel) = &n.dip {
                    if n.to.is_some() {
                        return Err(err(
                            "to",
                            "a dip node moves the tip into `dip`; it has no `to`".into(),
                        )
                        .into());
                    }
                    let obj = ctx.library.objects.iter().find(|o| o.name == object);
                    if obj.is_none_or(|o| o.pipette.is_none()) {
                        return Err(err(
                            "object",
                            format!("`{object}` has no [pipette] table (its tip and volume scale): it cannot dip"),
                        )
                        .into());
                    }
                    if !is_vessel(vessel) {
                        return Err(err(
                            "dip",
                            format!(
                                "`{vessel}` is neither a reservoir of workstation `{}` nor an object with a [vessel] table",
                                ctx.workstation.name
                            ),
                        )
                        .into());
                    }
                    if let Some(d) = n.depth_mm {
                        if !(d.is_finite() && d > 0.0 && d <= 1000.0) {
                            return Err(err(
                                "depth_mm",
                                "must be between 0 and 1000 mm below the rim".into(),
                            )
                            .into());
                        }
                    }
                    holds.insert(format!("arm:{a}"));
                    holds.insert(format!("hand:{}", arm.hand));
                    Action::Dip {
                        arm: a.clone(),
                        object,
                        vessel: vessel.clone(),
                        depth_mm: n.depth_mm,
                    }
                } else {
                    let to = n.to.clone().unwrap_or_else(|| "grasp".into());
                    if !["pre-grasp", "grasp", "lift", "place"].contains(&to.as_str()) {
                        return Err(err(
                            "to",
                            format!("`to` must be pre-grasp, grasp, lift or place (straight to the grasp pose, carrying the object: back into its holder), not `{to}`"),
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
                let offset_mm = n.offset_mm.unwrap_or([0.0; 3]);
                if !offset_mm.iter().all(|v| v.is_finite() && v.abs() <= 500.0) {
                    return Err(err("offset_mm", "each value must be within ±500 mm".into()).into());
                }
                Action::Pair {
                    pair: p.clone(),
                    offset_mm,
                }
            } else {
                let s = n.wait_s.unwrap_or(0.0);
                if !(s.is_finite() && s >= 0.0) {
                    return Err(err("wait_s", "must be >= 0".into()).into());
                }
                Action::Wait { seconds: s }
            };
            if n.offset_mm.is_some() && n.pair.is_none() {
                return Err(err("offset_mm", "`offset_mm` belongs to a pair node".into()).into());
            }
            if (n.dip.is_some() || n.depth_mm.is_some()) && n.arm.is_none() {
                return Err(err("dip", "`dip` and `depth_mm` belong to an arm node".into()).into());
            }
            if n.depth_mm.is_some() && n.dip.is_none() {
                return Err(err("depth_mm", "`depth_mm` needs `dip` (the vessel)".into()).into());
            }
            if let Some(x) = &n.expect_liquid {
                if !is_vessel(&x.vessel) {
                    return Err(err(
                        "expect_liquid",
                        format!(
                            "`{}` is neither a reservoir nor an object with a [vessel] table",
                            x.vessel
                        ),
                    )
                    .into());
                }
                let ok = |v: f64| v.is_finite() && (0.0..=1e7).contains(&v);
                if !(ok(x.ul) && ok(x.tolerance_ul) && x.tolerance_ul > 0.0) {
                    return Err(err(
                        "expect_liquid",
                        "`ul` and `tolerance_ul` must be volumes (µL, tolerance > 0)".into(),
                    )
                    .into());
                }
            }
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
                deadline_explicit: n.deadline_s.is_some(),
                holds,
                predicted_s: 0.0,
                arm_targets: vec![],
                predicted_objects: vec![],
                tip_check: None,
                expect_liquid: n.expect_liquid.clone(),
                predicted_liquid: Liquid::default(),
                in_holder: n.in_holder,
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
        crate::sweep::check(ctx, &nodes, &start).map_err(|r| match r.1 {
            Some(c) => ProtocolError::Refused {
                file: file.display().to_string(),
                message: r.0,
                shown: Box::new(Shown::Collision(*c)),
            },
            None => invalid(file, r.0),
        })?;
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
                    "place" => vec!["grasp"],
                    other => vec![other],
                };
                let mut q = arm_q[&arm].clone();
                let mut targets = vec![];
                let mut total = 0.0;
                let held = bench.held_by(&arm).map(|o| o.name.clone());
                for w in seq {
                    let s = crate::route::clear_ik(
                        ctx,
                        a,
                        held.as_deref(),
                        &a.flange_target(&pose(w)),
                        &q,
                        &opts,
                    )
                    .map_err(|e| {
                        invalid(
                            file,
                            format!(
                                "node `{}`: arm `{arm}` cannot reach the {w} of `{object}`: {e}",
                                n.id
                            ),
                        )
                    })?;
                    let r = crate::route::route_or_straight(ctx, a, held.as_deref(), &q, &s.q);
                    total += r.duration_s;
                    q = s.q;
                    targets.extend(r.targets);
                }
                bench
                    .set_arm(&arm, &q)
                    .map_err(|e| invalid(file, format!("node `{}`: {e}", n.id)))?;
                arm_q.insert(arm.clone(), q);
                n.predicted_s = total;
                n.arm_targets = vec![(arm, targets)];
            }
            Action::Pair { pair, offset_mm } => {
                let p = ctx
                    .workstation
                    .pairs
                    .iter()
                    .find(|x| x.name == pair)
                    .expect("checked");
                let bad = |m: String| invalid(file, format!("node `{}`: pair `{pair}`: {m}", n.id));
                for (arm, object) in [(&p.first_arm, &p.mouth), (&p.second_arm, &p.tip)] {
                    let held = bench.held_by(arm).map(|o| o.name.clone());
                    if held.as_deref() != Some(object.as_str()) {
                        return Err(bad(format!(
                            "arm `{arm}` must hold `{object}` here; it holds {}",
                            held.map_or("nothing".into(), |h| format!("`{h}`"))
                        )));
                    }
                }
                // The first hand where the workstation puts it; the second where the geometry
                // puts the tip, 'relative' only seeding its turn about the mouth's axis.
                let a1 = emb.arm(&p.first_arm).expect("checked");
                let q1 = a1
                    .chain
                    .ik(
                        &a1.flange_target(&p.first),
                        &arm_q[&p.first_arm],
                        &a1.home,
                        &opts,
                    )
                    .map_err(|e| bad(format!("arm `{}` cannot reach its pose: {e}", p.first_arm)))?
                    .q;
                bench
                    .set_arm(&p.first_arm, &q1)
                    .map_err(|e| bad(e.to_string()))?;
                let goal = bench
                    .tip_goal(
                        &p.tip,
                        &p.mouth,
                        p.depth_mm,
                        offset_mm,
                        &(p.first * p.relative),
                    )
                    .map_err(|e| bad(e.to_string()))?;
                // The tip comes down the mouth's axis from APPROACH_M above its goal.
                let (_, up, _) = bench.mouth(&p.mouth).map_err(|e| bad(e.to_string()))?;
                let above = Isometry3::from_parts(
                    Translation3::from(goal.translation.vector + up * APPROACH_M),
                    goal.rotation,
                );
                let a2 = emb.arm(&p.second_arm).expect("checked");
                let mut q2 = arm_q[&p.second_arm].clone();
                let mut second = vec![];
                for (what, pose) in [("above", above), ("into", goal)] {
                    q2 = a2
                        .chain
                        .ik(&a2.flange_target(&pose), &q2, &a2.home, &opts)
                        .map_err(|e| {
                            bad(format!(
                                "arm `{}` cannot put `{}`'s tip {what} `{}`'s mouth: {e}",
                                p.second_arm, p.tip, p.mouth
                            ))
                        })?
                        .q;
                    second.push(q2.clone());
                }
                bench
                    .set_arm(&p.second_arm, &q2)
                    .map_err(|e| bad(e.to_string()))?;
                let check = TipCheck {
                    pipette: p.tip.clone(),
                    vessel: p.mouth.clone(),
                    in_liquid: false,
                };
                verify_tip(&bench, &check)
                    .map_err(|why| tip_refused(bad(why.clone()), &bench, &check, why))?;
                // Waypoint by waypoint, both arms at once: the node takes the slower of each.
                let a1_d =
                    JointTrajectory::plan(&a1.chain, &arm_q[&p.first_arm], &q1, a1.speed_scale)
                        .duration_s;
                let mut from = arm_q[&p.second_arm].clone();
                let mut d2 = vec![];
                for q in &second {
                    d2.push(JointTrajectory::plan(&a2.chain, &from, q, a2.speed_scale).duration_s);
                    from = q.clone();
                }
                let longest = a1_d.max(d2[0]) + d2[1..].iter().sum::<f64>();
                arm_q.insert(p.first_arm.clone(), q1.clone());
                arm_q.insert(p.second_arm.clone(), q2.clone());
                n.arm_targets = vec![
                    (p.first_arm.clone(), vec![q1]),
                    (p.second_arm.clone(), second),
                ];
                n.tip_check = Some(check);
                n.predicted_s = longest;
            }
            Action::Dip {
                arm,
                object,
                vessel,
                depth_mm,
            } => {
                let bad = |m: String| invalid(file, format!("node `{}`: {m}", n.id));
                if bench.held_by(&arm).map(|o| o.name.as_str()) != Some(object.as_str()) {
                    return Err(bad(format!("arm `{arm}` does not hold `{object}` here")));
                }
                let (_, _, v) = bench.mouth(&vessel).map_err(|e| bad(e.to_string()))?;
                let liquid = bench.liquid.vessels.get(&vessel).copied().unwrap_or(0.0);
                let depth = depth_mm.unwrap_or(v.surface_below_rim_mm(liquid) + 5.0);
                let a = emb.arm(&arm).expect("checked");
                let seed = bench.hand_frame(&arm).map_err(|e| bad(e.to_string()))?;
                let goal = bench
                    .tip_goal(&object, &vessel, depth, [0.0; 3], &seed)
                    .map_err(|e| bad(e.to_string()))?;
                // Above the vessel first, then straight down into it.
                let above = Isometry3::from_parts(
                    Translation3::from(
                        goal.translation.vector + nalgebra::Vector3::z() * APPROACH_M,
                    ),
                    goal.rotation,
                );
                let mut q = arm_q[&arm].clone();
                let mut targets = vec![];
                let mut total = 0.0;
                let held = bench.held_by(&arm).map(|o| o.name.clone());
                for (what, pose) in [("above", above), ("into", goal)] {
                    let s = crate::route::clear_ik(
                        ctx,
                        a,
                        held.as_deref(),
                        &a.flange_target(&pose),
                        &q,
                        &opts,
                    )
                    .map_err(|e| {
                        bad(format!(
                            "arm `{arm}` cannot put `{object}`'s tip {what} `{vessel}`: {e}"
                        ))
                    })?;
                    let r = crate::route::route_or_straight(ctx, a, held.as_deref(), &q, &s.q);
                    total += r.duration_s;
                    q = s.q;
                    targets.extend(r.targets);
                }
                bench.set_arm(&arm, &q).map_err(|e| bad(e.to_string()))?;
                let check = TipCheck {
                    pipette: object.clone(),
                    vessel: vessel.clone(),
                    in_liquid: true,
                };
                verify_tip(&bench, &check)
                    .map_err(|why| tip_refused(bad(why.clone()), &bench, &check, why))?;
                arm_q.insert(arm.clone(), q);
                n.tip_check = Some(check);
                n.predicted_s = total;
                n.arm_targets = vec![(arm, targets)];
            }
            Action::Hand { hand, request: req } => {
                let object = req.object.clone();
                let cfg = &ctx.hands[&hand];
                // The paper's order: grasp, lift, then work the object in the hand. Only a
                // grasp, or a node that says the holder must support the object, works it there.
                let in_its_holder = bench
                    .object(&object)
                    .is_some_and(|o| o.place == Place::Holder);
                if in_its_holder && req.procedure.as_deref() != Some(GRASP) && !n.in_holder {
                    return Err(invalid(
                        file,
                        format!(
                            "node `{}` works `{object}` while it stands in its holder: grasp it (`procedure = \"{GRASP}\"`) and lift it (an arm node `to = \"lift\"`) first, or say `in_holder = true` if the holder must support it",
                            n.id
                        ),
                    ));
                }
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
                // What the hand's world did to the object: a cap off, liquid drawn or let out.
                bench.report(&object, &done.readings);
            }
        }
        n.predicted_objects = bench.moved();
        if let Some(x) = &n.expect_liquid {
            if let Some(why) = x.judge(&bench.liquid) {
                return Err(invalid(
                    file,
                    format!("node `{}` fails in simulation: {why}", n.id),
                ));
            }
        }
        n.predicted_liquid = bench.liquid.clone();
    }
    Ok(())
}

/// A tip check's refusal, with the bench to draw it on.
fn tip_refused(e: ProtocolError, bench: &Bench, check: &TipCheck, why: String) -> ProtocolError {
    match e {
        ProtocolError::Invalid { file, message } => ProtocolError::Refused {
            file,
            message,
            shown: Box::new(Shown::Tip {
                bench: Box::new(bench.clone()),
                check: check.clone(),
                why,
            }),
        },
        other => other,
    }
}

/// The world's check of a tip after a motion: Err with what it measured.
pub fn verify_tip(bench: &Bench, check: &TipCheck) -> Result<TipPlace, String> {
    let t = bench
        .tip_in(&check.pipette, &check.vessel)
        .map_err(|e| e.to_string())?;
    match check.judge(&t) {
        None => Ok(t),
        Some(why) => Err(why),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The humanoid bench with the tube hand's pair pose 50 mm lower: the tube it holds (its
    /// seat 60 mm below the hand) goes 10 mm into the bench top during `position`.
    pub(crate) fn crossed_workstation(ctx: &Context) -> Workstation {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let wtext = std::fs::read_to_string(dir.join("workstations/humanoid-bench.toml"))
            .unwrap()
            .replace(
                "first = { xyz_m = [0.20, 0.14, 0.10]",
                "first = { xyz_m = [0.20, 0.14, 0.05]",
            );
        Workstation::parse(
            &wtext,
            Path::new("humanoid-bench.toml"),
            ctx.embodiment,
            &ctx.library.objects,
        )
        .unwrap()
    }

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
        // Opening the tube with the arm still at home (the holder to support it): the hand's
        // world would hold a tube that stands in its holder a third of a metre away.
        let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"open\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nin_holder = true\n").unwrap_err();
        let e = e.to_string();
        assert!(
            e.contains("node `open`") && e.contains("mm from the grasp its object file names"),
            "{e}"
        );
        // Approached, grasped, lifted: it is taken, and the lift carries it 50 mm up; then the
        // hand works it in the air.
        let p = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"to\"\narm = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nto = \"grasp\"\n[[nodes]]\nid = \"take\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nprocedure = \"grasp\"\nsuccess = []\nafter = [\"to\"]\n[[nodes]]\nid = \"up\"\narm = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nto = \"lift\"\nafter = [\"take\"]\n[[nodes]]\nid = \"open\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nafter = [\"up\"]\n").unwrap();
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
    fn a_hand_works_an_object_in_its_holder_only_if_the_node_says_the_holder_supports_it() {
        let open_in_holder = "name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"to\"\narm = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\n[[nodes]]\nid = \"open\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nafter = [\"to\"]\n";
        let e = parse(open_in_holder).unwrap_err().to_string();
        assert!(
            e.contains("node `open` works `centrifuge_tube_50ml` while it stands in its holder")
                && e.contains("procedure = \"grasp\"")
                && e.contains("in_holder = true"),
            "{e}"
        );
        parse(&open_in_holder.replace("after = [\"to\"]", "after = [\"to\"]\nin_holder = true"))
            .unwrap();
    }

    fn transfer() -> String {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        std::fs::read_to_string(dir.join("protocols/bimanual-transfer.toml")).unwrap()
    }

    #[test]
    fn the_transfer_moves_the_set_volume_from_the_reservoir_into_the_tube() {
        let p = parse(&transfer()).unwrap();
        let at = |id: &str| {
            let n = p.nodes.iter().find(|n| n.id == id).unwrap();
            (n.predicted_liquid.clone(), n.tip_check.clone())
        };
        // 1.5 knob turns from 500 µL at 100 µL a turn (the simulated knob turns 1.475).
        let (l, _) = at("aspirate");
        let drawn = l.pipettes["pipette_single"].holds_ul;
        assert!((drawn - 650.0).abs() <= 10.0, "{drawn}");
        assert!((l.vessels["reservoir"] - (20_000.0 - drawn)).abs() < 1e-9);
        let (l, tip) = at("dispense");
        assert_eq!(l.vessels["centrifuge_tube_50ml"], drawn);
        assert_eq!(l.pipettes["pipette_single"].holds_ul, 0.0);
        assert_eq!(l.spilled_ul, 0.0);
        assert!(tip.is_none());
        let (_, tip) = at("position");
        assert!(tip.is_some_and(|t| !t.in_liquid && t.vessel == "centrifuge_tube_50ml"));
    }

    #[test]
    fn a_tip_beside_the_mouth_above_it_or_into_a_closed_tube_fails_the_position_check() {
        let offset = |o: &str| {
            transfer().replace(
                "pair = \"pipette-over-tube\"\n",
                &format!("pair = \"pipette-over-tube\"\noffset_mm = {o}\n"),
            )
        };
        let e = parse(&offset("[20.0, 0.0, 0.0]")).unwrap_err().to_string();
        assert!(
            e.contains("node `position`")
                && e.contains("tip 20.0 mm off `centrifuge_tube_50ml`'s axis, beside its mouth"),
            "{e}"
        );
        let e = parse(&offset("[0.0, 0.0, 25.0]")).unwrap_err().to_string();
        assert!(e.contains("tip 10.0 mm above the rim"), "{e}");
        // Deep in: the tip would be below the rim and that is fine until it meets liquid; a
        // 1 mm offset stays inside the 12.75 mm of room.
        parse(&offset("[1.0, 0.0, 0.0]")).unwrap();
        // The tube never opened (no turns, no lift; judged as still capped): nothing goes in.
        let closed = transfer().replace(
            "id = \"open_tube\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\n",
            "id = \"open_tube\"\nhand = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\nparams = { revs = 0.0, lift_mm = 0.0 }\nsuccess = [{ part = \"cap\", quantity = \"detached\", max = 0.0, means = \"cap still on\" }]\n",
        );
        // (Its fingertips still slide aside: nothing comes with them.)
        let closed = closed.replace(
            "success = [{ part = \"cap\", quantity = \"aside_mm\", min = 20.0, means = \"cap clear of the mouth\" }]",
            "success = []",
        );
        assert_ne!(closed, transfer());
        let e = parse(&closed).unwrap_err().to_string();
        assert!(
            e.contains("`centrifuge_tube_50ml` is closed (its cap is on): the tip cannot enter it"),
            "{e}"
        );
    }

    #[test]
    fn a_cap_that_came_off_but_hangs_over_the_mouth_keeps_the_tip_out() {
        let t = transfer();
        let a = t.find("# The cap came off in the aux gripper").unwrap();
        let b = t.find("[[nodes]]\nid = \"approach_pipette\"").unwrap();
        let without = format!("{}{}", &t[..a], &t[b..]).replace(
            "after = [\"cap_aside\", \"withdraw\"]",
            "after = [\"open_tube\", \"withdraw\"]",
        );
        let e = parse(&without).unwrap_err().to_string();
        assert!(
            e.contains("node `position`")
                && e.contains(
                    "the cap that came off `centrifuge_tube_50ml` is still over its mouth"
                ),
            "{e}"
        );
    }

    #[test]
    fn liquid_nodes_with_no_vessel_or_no_pipette_are_refused_with_the_field() {
        let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"d\"\narm = \"tube_hand\"\nobject = \"centrifuge_tube_50ml\"\ndip = \"reservoir\"\n").unwrap_err().to_string();
        assert!(
            e.contains("p.toml:")
                && e.contains("field `object`")
                && e.contains("no [pipette] table"),
            "{e}"
        );
        let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"d\"\narm = \"pipette_hand\"\nobject = \"pipette_single\"\ndip = \"sink\"\n").unwrap_err().to_string();
        assert!(
            e.contains("field `dip`") && e.contains("`sink` is neither a reservoir"),
            "{e}"
        );
        let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"w\"\nwait_s = 1.0\nexpect_liquid = { vessel = \"pipette_single\", ul = 1.0, tolerance_ul = 1.0 }\n").unwrap_err().to_string();
        assert!(e.contains("field `expect_liquid`"), "{e}");
        let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"w\"\nwait_s = 1.0\noffset_mm = [1.0, 0.0, 0.0]\n").unwrap_err().to_string();
        assert!(e.contains("belongs to a pair node"), "{e}");
        // Dipping before the hand holds the pipette.
        let e = parse("name = \"t\"\ndescription = \"\"\n[[nodes]]\nid = \"d\"\narm = \"pipette_hand\"\nobject = \"pipette_single\"\ndip = \"reservoir\"\n").unwrap_err().to_string();
        assert!(e.contains("does not hold `pipette_single`"), "{e}");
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
