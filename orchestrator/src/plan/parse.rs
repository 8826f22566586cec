//! Reading a protocol: names resolved against the embodiment, the workstation and the object
//! library, the DAG built and checked (unique ids, known dependencies, acyclic, no two nodes
//! that may run at once sharing a resource), then [`super::predict`] run over it.

use super::raw::RawProtocol;
use super::*;

impl Protocol {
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
                let holder = ctx
                    .workstation
                    .holders
                    .iter()
                    .find(|h| h.object == object)
                    .ok_or_else(|| {
                        err(
                            "object",
                            format!(
                                "workstation `{}` has no holder for `{object}`",
                                ctx.workstation.name
                            ),
                        )
                    })?;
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
                    let arm = emb.arm(a).ok_or_else(|| {
                        err(
                            "pair",
                            format!("pair `{p}` names arm `{a}`, which the embodiment has not"),
                        )
                    })?;
                    holds.insert(format!("arm:{a}"));
                    holds.insert(format!("hand:{}", arm.hand));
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
}
