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

use arm_adapters::kinematics::{IkOptions, JointTrajectory};
use arm_adapters::workstation::{grasp_frames, Workstation};
use arm_adapters::Embodiment;
use cell_world::bench::{Bench, Liquid, ObjectPose, Place, TipPlace};
use hand_agent::agent::ProcedureRequest;
use hand_agent::simulated::SimulatedHand;
use nalgebra::{Isometry3, Translation3};
use petgraph::algo::{has_path_connecting, toposort};
use petgraph::graph::{DiGraph, NodeIndex};
use protocol::Jaws;
use serde::{Deserialize, Serialize};
use tasks::config::{read, ConfigError, Source};
use tasks::object::{Criterion, Library};
use tasks::HandConfig;
use toml::Spanned;

mod predict;
mod raw;
mod resolve;
pub mod route;
pub mod sweep;
#[cfg(test)]
pub(crate) mod tests;
mod validate;

use predict::predict;
pub use predict::verify_tip;

/// A name the plan resolved against the embodiment: a hand's ([`HandName`]) or an arm's
/// ([`ArmName`]), never a role and never the other kind. Only `resolve` makes them, so a node's
/// hand is a hand the embodiment has.
macro_rules! resolved_name {
    ($name:ident, $what:literal) => {
        #[doc = concat!("The name of ", $what, " of the embodiment, as the plan resolved it.")]
        #[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
        #[serde(transparent)]
        pub struct $name(String);

        impl $name {
            fn resolved(name: impl Into<String>) -> Self {
                $name(name.into())
            }
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl std::ops::Deref for $name {
            type Target = str;
            fn deref(&self) -> &str {
                &self.0
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(&self.0)
            }
        }

        impl PartialEq<str> for $name {
            fn eq(&self, other: &str) -> bool {
                self.0 == other
            }
        }

        impl PartialEq<&str> for $name {
            fn eq(&self, other: &&str) -> bool {
                self.0 == *other
            }
        }

        impl From<$name> for String {
            fn from(n: $name) -> String {
                n.0
            }
        }
    };
}
resolved_name!(HandName, "a hand");
resolved_name!(ArmName, "an arm");

/// What a node does.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Action {
    Hand {
        hand: HandName,
        #[serde(flatten)]
        request: ProcedureRequest,
    },
    Arm {
        arm: ArmName,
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
        arm: ArmName,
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
        hand: HandName,
    },
}

impl Action {
    /// In a line of the run's progress: `hand left: grasp on tube`.
    pub fn describe(&self) -> String {
        match self {
            Action::Hand { hand, request: r } => format!(
                "hand {hand}: {}{}{}",
                r.procedure
                    .as_ref()
                    .map(|p| format!("{p} on "))
                    .unwrap_or_default(),
                r.object,
                if r.reverse { " (reverse)" } else { "" }
            ),
            Action::Arm { arm, object, to } => format!("arm {arm}: {to} of {object}"),
            Action::Pair { pair, .. } => format!("both arms: {pair}"),
            Action::Dip {
                arm,
                object,
                vessel,
                ..
            } => format!("arm {arm}: {object}'s tip into {vessel}"),
            Action::Wait { seconds } => format!("wait {seconds} s"),
            Action::Release { hand } => format!("hand {hand}: release (put the object back)"),
        }
    }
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
    /// Resources held while it runs.
    pub holds: BTreeSet<Resource>,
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

/// What a node holds while it runs: no two nodes that may run at once hold the same one.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Resource {
    Arm(ArmName),
    Hand(HandName),
}

impl Resource {
    /// A hand and the arm that carries it (an arm stays still while its hand works).
    pub fn hand_and_arm(hand: &str, arm: &str) -> BTreeSet<Resource> {
        [
            Resource::Hand(HandName::resolved(hand)),
            Resource::Arm(ArmName::resolved(arm)),
        ]
        .into()
    }

    /// The hand's name, if this is a hand.
    pub fn hand(&self) -> Option<&str> {
        match self {
            Resource::Hand(h) => Some(h),
            Resource::Arm(_) => None,
        }
    }

    /// The arm's name, if this is an arm.
    pub fn arm(&self) -> Option<&str> {
        match self {
            Resource::Arm(a) => Some(a),
            Resource::Hand(_) => None,
        }
    }

    /// In a sentence: hand `left`.
    pub fn describe(&self) -> String {
        match self {
            Resource::Arm(a) => format!("arm `{a}`"),
            Resource::Hand(h) => format!("hand `{h}`"),
        }
    }
}

/// As written in plans and records: `hand:left`, `arm:left`.
impl std::fmt::Display for Resource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Resource::Arm(a) => write!(f, "arm:{a}"),
            Resource::Hand(h) => write!(f, "hand:{h}"),
        }
    }
}

impl Serialize for Resource {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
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

/// Default node deadline: predicted duration x this ...
pub const DEADLINE_FACTOR: f64 = 1.5;
/// ... + this many robot seconds.
pub const DEADLINE_MARGIN_S: f64 = 5.0;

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
    Collision(sweep::Collided),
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

    /// Indices of the nodes that depend on `i`, directly or not.
    pub fn dependents(&self, i: usize) -> Vec<usize> {
        let idx = |k: usize| NodeIndex::new(k);
        (0..self.nodes.len())
            .filter(|&k| k != i && has_path_connecting(&self.graph, idx(i), idx(k), None))
            .collect()
    }
}
