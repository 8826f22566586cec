//! One raw node resolved: its role, hand, arm, object, holder, pair and vessel names looked up in
//! the embodiment, the workstation and the object library, its fields checked, and what it holds
//! while it runs ([`Resource`]s). Errors name the file, line, field and node.

use std::ops::Range;

use super::raw::{RawKind, RawNode};
use super::*;

/// Where a node is in its file, for its errors.
pub(super) struct At<'a> {
    pub(super) src: &'a Source<'a>,
    pub(super) span: Range<usize>,
    pub(super) id: &'a str,
}

impl At<'_> {
    pub(super) fn err(&self, field: &str, msg: impl Into<String>) -> ProtocolError {
        let msg = msg.into();
        self.src
            .error(
                self.span.clone(),
                field,
                format!("node `{}`: {msg}", self.id),
            )
            .into()
    }
}

/// Names resolved against the context.
struct Names<'a>(&'a Context<'a>);

impl Names<'_> {
    /// The hand a node names: a role the embodiment maps (`tube_hand`), or a hand directly.
    fn hand(&self, h: &str) -> Option<String> {
        let emb = self.0.embodiment;
        match emb.roles.get(h) {
            Some(arm) => emb.arm(arm).map(|a| a.hand.clone()),
            None => self.0.hands.contains_key(h).then(|| h.to_string()),
        }
    }

    /// The arm that carries hand `h`.
    fn arm_of_hand(&self, h: &str) -> Option<String> {
        let emb = self.0.embodiment;
        emb.arms
            .iter()
            .find(|a| a.hand == h)
            .map(|a| a.name.clone())
    }

    fn unknown(&self, what: &str, h: &str) -> String {
        let emb = self.0.embodiment;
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
    }

    fn is_vessel(&self, v: &str) -> bool {
        let ctx = self.0;
        ctx.workstation.reservoirs.iter().any(|r| r.name == v)
            || ctx
                .library
                .objects
                .iter()
                .any(|o| o.name == v && o.vessel.is_some())
    }

    /// A hand node's or a release's hand and the arm that carries it.
    fn hand_and_arm(
        &self,
        at: &At,
        field: &str,
        h: &str,
    ) -> Result<(String, String), ProtocolError> {
        let hand = self
            .hand(h)
            .ok_or_else(|| at.err(field, self.unknown("hand or role", h)))?;
        let arm = self.arm_of_hand(&hand).ok_or_else(|| {
            at.err(
                field,
                format!(
                    "no arm of embodiment `{}` carries hand `{hand}`",
                    self.0.embodiment.name
                ),
            )
        })?;
        Ok((hand, arm))
    }
}

/// Resolves and checks one node of the file.
pub(super) fn node(at: &At, n: &RawNode, ctx: &Context) -> Result<Node, ProtocolError> {
    let names = Names(ctx);
    let kind = n.kind().ok_or_else(|| {
        at.err(
            "hand",
            "a node is exactly one of: hand (+object), arm (+object, to), pair, wait_s, release (a hand)",
        )
    })?;
    let (action, holds) = match kind {
        RawKind::Release { hand } => {
            let (hand, arm) = names.hand_and_arm(at, "release", hand)?;
            let holds = Resource::hand_and_arm(&hand, &arm);
            (
                Action::Release {
                    hand: HandName::resolved(hand),
                },
                holds,
            )
        }
        RawKind::Hand { hand } => hand_node(at, n, &names, hand)?,
        RawKind::Arm { arm } => arm_node(at, n, &names, arm)?,
        RawKind::Pair { pair } => pair_node(at, n, &names, pair)?,
        RawKind::Wait { seconds } => {
            if !(seconds.is_finite() && seconds >= 0.0) {
                return Err(at.err("wait_s", "must be >= 0"));
            }
            (Action::Wait { seconds }, BTreeSet::new())
        }
    };
    check_fields(at, n, &names)?;
    Ok(Node {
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
    })
}

type Resolved = (Action, BTreeSet<Resource>);

fn hand_node(at: &At, n: &RawNode, names: &Names, hand: &str) -> Result<Resolved, ProtocolError> {
    let object = n
        .object
        .clone()
        .ok_or_else(|| at.err("object", "a hand node needs `object`"))?;
    let (hand, arm) = names.hand_and_arm(at, "hand", hand)?;
    if !names.0.library.objects.iter().any(|o| o.name == object) {
        return Err(at.err("object", format!("unknown object `{object}`")));
    }
    let holds = Resource::hand_and_arm(&hand, &arm);
    let action = Action::Hand {
        hand: HandName::resolved(hand),
        request: ProcedureRequest {
            object,
            procedure: n.procedure.clone(),
            reverse: n.reverse,
            success: n.success.clone(),
            params: n.params.clone(),
            // A protocol goes on with what the arm presented, never a new unit.
            fresh: false,
        },
    };
    Ok((action, holds))
}

fn arm_node(at: &At, n: &RawNode, names: &Names, a: &str) -> Result<Resolved, ProtocolError> {
    let ctx = names.0;
    let arm = ctx
        .embodiment
        .arm_for(a)
        .ok_or_else(|| at.err("arm", names.unknown("arm or role", a)))?;
    let a = &arm.name;
    let object = n.object.clone().ok_or_else(|| {
        at.err(
            "object",
            "an arm node needs `object` (whose approach it moves to)",
        )
    })?;
    let ws = &ctx.workstation.name;
    let holder = ctx
        .workstation
        .holders
        .iter()
        .find(|h| h.object == object)
        .ok_or_else(|| {
            at.err(
                "object",
                format!("workstation `{ws}` has no holder for `{object}`"),
            )
        })?;
    if let Some(ha) = holder.arm.as_ref().filter(|ha| *ha != a) {
        return Err(at.err(
            "arm",
            format!("workstation `{ws}` gives `{object}` to arm `{ha}`, not `{a}`"),
        ));
    }
    let holds = Resource::hand_and_arm(&arm.hand, a);
    let Some(vessel) = &n.dip else {
        let to = n.to.clone().unwrap_or_else(|| "grasp".into());
        if !["pre-grasp", "grasp", "lift", "place"].contains(&to.as_str()) {
            return Err(at.err(
                "to",
                format!("`to` must be pre-grasp, grasp, lift or place (straight to the grasp pose, carrying the object: back into its holder), not `{to}`"),
            ));
        }
        let action = Action::Arm {
            arm: ArmName::resolved(a.as_str()),
            object,
            to,
        };
        return Ok((action, holds));
    };
    if n.to.is_some() {
        return Err(at.err("to", "a dip node moves the tip into `dip`; it has no `to`"));
    }
    let obj = ctx.library.objects.iter().find(|o| o.name == object);
    if obj.is_none_or(|o| o.pipette.is_none()) {
        return Err(at.err(
            "object",
            format!("`{object}` has no [pipette] table (its tip and volume scale): it cannot dip"),
        ));
    }
    if !names.is_vessel(vessel) {
        return Err(at.err(
            "dip",
            format!(
                "`{vessel}` is neither a reservoir of workstation `{ws}` nor an object with a [vessel] table"
            ),
        ));
    }
    if let Some(d) = n.depth_mm {
        if !(d.is_finite() && d > 0.0 && d <= 1000.0) {
            return Err(at.err("depth_mm", "must be between 0 and 1000 mm below the rim"));
        }
    }
    let action = Action::Dip {
        arm: ArmName::resolved(a.as_str()),
        object,
        vessel: vessel.clone(),
        depth_mm: n.depth_mm,
    };
    Ok((action, holds))
}

fn pair_node(at: &At, n: &RawNode, names: &Names, p: &str) -> Result<Resolved, ProtocolError> {
    let ctx = names.0;
    let pp = ctx
        .workstation
        .pairs
        .iter()
        .find(|x| x.name == p)
        .ok_or_else(|| {
            at.err(
                "pair",
                format!("workstation `{}` has no pair `{p}`", ctx.workstation.name),
            )
        })?;
    let mut holds = BTreeSet::new();
    for a in [&pp.first_arm, &pp.second_arm] {
        let arm = ctx.embodiment.arm(a).ok_or_else(|| {
            at.err(
                "pair",
                format!("pair `{p}` names arm `{a}`, which the embodiment has not"),
            )
        })?;
        holds.extend(Resource::hand_and_arm(&arm.hand, a));
    }
    let offset_mm = n.offset_mm.unwrap_or([0.0; 3]);
    if !offset_mm.iter().all(|v| v.is_finite() && v.abs() <= 500.0) {
        return Err(at.err("offset_mm", "each value must be within ±500 mm"));
    }
    let action = Action::Pair {
        pair: p.to_string(),
        offset_mm,
    };
    Ok((action, holds))
}

/// Fields that belong to one kind of node only, and those any node may have.
fn check_fields(at: &At, n: &RawNode, names: &Names) -> Result<(), ProtocolError> {
    if n.offset_mm.is_some() && n.pair.is_none() {
        return Err(at.err("offset_mm", "`offset_mm` belongs to a pair node"));
    }
    if (n.dip.is_some() || n.depth_mm.is_some()) && n.arm.is_none() {
        return Err(at.err("dip", "`dip` and `depth_mm` belong to an arm node"));
    }
    if n.depth_mm.is_some() && n.dip.is_none() {
        return Err(at.err("depth_mm", "`depth_mm` needs `dip` (the vessel)"));
    }
    if let Some(x) = &n.expect_liquid {
        if !names.is_vessel(&x.vessel) {
            return Err(at.err(
                "expect_liquid",
                format!(
                    "`{}` is neither a reservoir nor an object with a [vessel] table",
                    x.vessel
                ),
            ));
        }
        let ok = |v: f64| v.is_finite() && (0.0..=1e7).contains(&v);
        if !(ok(x.ul) && ok(x.tolerance_ul) && x.tolerance_ul > 0.0) {
            return Err(at.err(
                "expect_liquid",
                "`ul` and `tolerance_ul` must be volumes (µL, tolerance > 0)",
            ));
        }
    }
    if let Some(d) = n.deadline_s {
        if !(d.is_finite() && d > 0.0 && d <= 86_400.0) {
            return Err(at.err("deadline_s", "must be between 0 and 86400 s"));
        }
    }
    Ok(())
}
