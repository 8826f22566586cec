//! The protocol file as written: what serde reads, before any name is resolved, and which kind
//! of node each is ([`RawNode::kind`]).
//!
//! A node's kind is given by its key (`hand = …`, `arm = …`, `pair = …`, `wait_s = …`,
//! `release = …`), not by a `kind` tag: every protocol file is written so, and a tag would change
//! them all. [`RawKind`] is that choice made once, as a closed enum, so nothing after this module
//! asks again which `Option` is set.

use super::*;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawProtocol {
    #[serde(deserialize_with = "tasks::name::de")]
    pub(super) name: String,
    pub(super) description: String,
    #[serde(default)]
    pub(super) deadline_factor: Option<Spanned<f64>>,
    #[serde(default)]
    pub(super) deadline_margin_s: Option<Spanned<f64>>,
    pub(super) nodes: Vec<Spanned<RawNode>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawNode {
    #[serde(deserialize_with = "tasks::name::de")]
    pub(super) id: String,
    #[serde(default)]
    pub(super) after: Vec<String>,
    #[serde(default)]
    pub(super) retries: u32,
    #[serde(default)]
    pub(super) deadline_s: Option<f64>,
    #[serde(default)]
    pub(super) verify: bool,
    // hand
    #[serde(default)]
    pub(super) hand: Option<String>,
    #[serde(default)]
    pub(super) object: Option<String>,
    #[serde(default)]
    pub(super) procedure: Option<String>,
    #[serde(default)]
    pub(super) reverse: bool,
    #[serde(default)]
    pub(super) success: Option<Vec<Criterion>>,
    #[serde(default)]
    pub(super) params: BTreeMap<String, f64>,
    // arm
    #[serde(default)]
    pub(super) arm: Option<String>,
    #[serde(default)]
    pub(super) to: Option<String>,
    // pair
    #[serde(default)]
    pub(super) pair: Option<String>,
    #[serde(default)]
    pub(super) offset_mm: Option<[f64; 3]>,
    // dip (with arm + object)
    #[serde(default)]
    pub(super) dip: Option<String>,
    #[serde(default)]
    pub(super) depth_mm: Option<f64>,
    // any node
    #[serde(default)]
    pub(super) expect_liquid: Option<LiquidExpect>,
    // hand: the holder must support the object while the hand works it
    #[serde(default)]
    pub(super) in_holder: bool,
    // wait
    #[serde(default)]
    pub(super) wait_s: Option<f64>,
    // release
    #[serde(default)]
    pub(super) release: Option<String>,
}

/// Which node a raw node is, with the fields of its kind.
pub(super) enum RawKind<'a> {
    /// A hand procedure on an object.
    Hand {
        hand: &'a str,
    },
    /// An arm motion to an object's approach waypoint, or a dip of a pipette's tip.
    Arm {
        arm: &'a str,
    },
    /// A two-hand relative pose.
    Pair {
        pair: &'a str,
    },
    Wait {
        seconds: f64,
    },
    /// Both grippers of a hand open.
    Release {
        hand: &'a str,
    },
}

impl RawNode {
    /// The node's kind: exactly one of its kind keys is set.
    pub(super) fn kind(&self) -> Option<RawKind<'_>> {
        let kinds = [
            self.hand.as_deref().map(|hand| RawKind::Hand { hand }),
            self.arm.as_deref().map(|arm| RawKind::Arm { arm }),
            self.pair.as_deref().map(|pair| RawKind::Pair { pair }),
            self.wait_s.map(|seconds| RawKind::Wait { seconds }),
            self.release
                .as_deref()
                .map(|hand| RawKind::Release { hand }),
        ];
        let mut set = kinds.into_iter().flatten();
        match (set.next(), set.next()) {
            (Some(k), None) => Some(k),
            _ => None,
        }
    }
}
