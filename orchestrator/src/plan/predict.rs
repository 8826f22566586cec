//! The predicted timeline: every arm move planned and every hand node run once in a local
//! simulation, in topological order, on the bench world; the tip and liquid checks.

use super::*;

/// Plans every arm move and runs every hand node once in a local simulation, in topological
/// order, recording durations (robot time) and arm targets. Any refusal fails validation.
pub(super) fn predict(
    file: &Path,
    ctx: &Context,
    nodes: &mut [Node],
    order: &[usize],
) -> Result<(), ProtocolError> {
    let mut p = Predictor::new(file, ctx);
    for &i in order {
        p.node(&mut nodes[i])?;
    }
    Ok(())
}

/// What the prediction carries from node to node: each arm's joints, one simulated hand per
/// hand (homed as its agent is at start), and the bench world (what each hand takes rides with
/// its arm from then on).
struct Predictor<'a> {
    file: &'a Path,
    ctx: Context<'a>,
    opts: IkOptions,
    arm_q: BTreeMap<String, Vec<f64>>,
    sims: BTreeMap<String, SimulatedHand>,
    bench: Bench,
}

/// Where an arm ends, the joint targets on its way, and how long it takes (robot s).
type Reached = (Vec<f64>, Vec<Vec<f64>>, f64);

/// The arm that carries `hand`.
fn arm_of_hand(emb: &Embodiment, hand: &str) -> Option<String> {
    emb.arms
        .iter()
        .find(|a| a.hand == hand)
        .map(|a| a.name.clone())
}

impl<'a> Predictor<'a> {
    fn new(file: &'a Path, ctx: &Context<'a>) -> Predictor<'a> {
        let emb = ctx.embodiment;
        Predictor {
            file,
            ctx: *ctx,
            opts: IkOptions::default(),
            arm_q: emb
                .arms
                .iter()
                .map(|a| (a.name.clone(), a.home.clone()))
                .collect(),
            sims: BTreeMap::new(),
            bench: Bench::new(ctx.workstation, emb, &ctx.library.objects),
        }
    }

    /// What `parse` resolved is there; were it not, the plan is refused, never a panic.
    fn gone(&self, id: &str, what: String) -> ProtocolError {
        invalid(
            self.file,
            format!("node `{id}`: {what} is not in the embodiment or the workstation"),
        )
    }

    /// Where arm `arm` is now.
    fn q(&self, id: &str, arm: &str) -> Result<Vec<f64>, ProtocolError> {
        self.arm_q
            .get(arm)
            .cloned()
            .ok_or_else(|| self.gone(id, format!("arm `{arm}`")))
    }

    /// Arm `a` through `poses` in turn (each solved clear of the fixed world, and routed around
    /// it from the last): its joints at the end, the joint targets and the duration. Which pose
    /// could not be reached, and why, is the error.
    fn reach<'p>(
        &self,
        a: &arm_adapters::Arm,
        from: Vec<f64>,
        poses: &[(&'p str, Isometry3<f64>)],
    ) -> Result<Reached, (&'p str, arm_adapters::IkError)> {
        let ctx = &self.ctx;
        let held = self.bench.held_by(&a.name).map(|o| o.name.clone());
        let (mut q, mut targets, mut total) = (from, vec![], 0.0);
        for &(what, pose) in poses {
            let s = crate::plan::route::clear_ik(
                ctx,
                a,
                held.as_deref(),
                &a.flange_target(&pose),
                &q,
                &self.opts,
            )
            .map_err(|e| (what, e))?;
            let r = crate::plan::route::route_or_straight(ctx, a, held.as_deref(), &q, &s.q);
            total += r.duration_s;
            q = s.q;
            targets.extend(r.targets);
        }
        Ok((q, targets, total))
    }

    /// One node, predicted; then the bench's objects and liquid after it.
    fn node(&mut self, n: &mut Node) -> Result<(), ProtocolError> {
        match n.action.clone() {
            Action::Wait { seconds } => n.predicted_s = seconds,
            Action::Release { hand } => self.release(n, hand.into())?,
            Action::Arm { arm, object, to } => self.arm(n, arm.into(), object, to)?,
            Action::Pair { pair, offset_mm } => self.pair(n, pair, offset_mm)?,
            Action::Dip {
                arm,
                object,
                vessel,
                depth_mm,
            } => self.dip(n, arm.into(), object, vessel, depth_mm)?,
            Action::Hand { hand, request } => self.hand(n, hand.into(), request)?,
        }
        n.predicted_objects = self.bench.moved();
        if let Some(x) = &n.expect_liquid {
            if let Some(why) = x.judge(&self.bench.liquid) {
                return Err(invalid(
                    self.file,
                    format!("node `{}` fails in simulation: {why}", n.id),
                ));
            }
        }
        n.predicted_liquid = self.bench.liquid.clone();
        Ok(())
    }

    /// Both jaws opened fully.
    fn release(&mut self, n: &mut Node, hand: String) -> Result<(), ProtocolError> {
        let (ctx, emb) = (&self.ctx, self.ctx.embodiment);
        // Open both jaws fully (a free move at 30 mm/s from wherever they are).
        let cfg = ctx
            .hands
            .get(&hand)
            .ok_or_else(|| self.gone(&n.id, format!("hand `{hand}`")))?;
        n.predicted_s = 2.0 * cfg.spec.joints[0].max_mm / 30.0 / 2.0 + 0.1;
        if let Some(sim) = self.sims.get_mut(&hand) {
            let t0 = sim.now_s();
            sim.release(Jaws::Both)
                .map_err(|e| invalid(self.file, format!("node `{}`: {e}", n.id)))?;
            n.predicted_s = sim.now_s() - t0;
        }
        if let Some(arm) = arm_of_hand(emb, &hand) {
            self.bench.let_go(&arm);
        }
        Ok(())
    }

    /// An arm to an object's approach waypoint.
    fn arm(
        &mut self,
        n: &mut Node,
        arm: String,
        object: String,
        to: String,
    ) -> Result<(), ProtocolError> {
        let (ctx, emb) = (&self.ctx, self.ctx.embodiment);
        let a = emb
            .arm(&arm)
            .ok_or_else(|| self.gone(&n.id, format!("arm `{arm}`")))?;
        let holder = ctx
            .workstation
            .holders
            .iter()
            .find(|h| h.object == object)
            .ok_or_else(|| self.gone(&n.id, format!("the holder of `{object}`")))?;
        let obj = ctx
            .library
            .objects
            .iter()
            .find(|o| o.name == object)
            .ok_or_else(|| self.gone(&n.id, format!("object `{object}`")))?;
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
        let poses: Vec<(&str, Isometry3<f64>)> = seq.into_iter().map(|w| (w, pose(w))).collect();
        let from = self.q(&n.id, &arm)?;
        let (q, targets, total) = self.reach(a, from, &poses).map_err(|(w, e)| {
            invalid(
                self.file,
                format!(
                    "node `{}`: arm `{arm}` cannot reach the {w} of `{object}`: {e}",
                    n.id
                ),
            )
        })?;
        self.bench
            .set_arm(&arm, &q)
            .map_err(|e| invalid(self.file, format!("node `{}`: {e}", n.id)))?;
        self.arm_q.insert(arm.clone(), q);
        n.predicted_s = total;
        n.arm_targets = vec![(arm, targets)];
        Ok(())
    }

    /// Two arms to a two-hand relative pose: the second puts a tip into the first's mouth.
    fn pair(
        &mut self,
        n: &mut Node,
        pair: String,
        offset_mm: [f64; 3],
    ) -> Result<(), ProtocolError> {
        let (ctx, emb) = (&self.ctx, self.ctx.embodiment);
        let p = ctx
            .workstation
            .pairs
            .iter()
            .find(|x| x.name == pair)
            .ok_or_else(|| self.gone(&n.id, format!("pair `{pair}`")))?;
        let bad = |m: String| invalid(self.file, format!("node `{}`: pair `{pair}`: {m}", n.id));
        for (arm, object) in [(&p.first_arm, &p.mouth), (&p.second_arm, &p.tip)] {
            let held = self.bench.held_by(arm).map(|o| o.name.clone());
            if held.as_deref() != Some(object.as_str()) {
                return Err(bad(format!(
                    "arm `{arm}` must hold `{object}` here; it holds {}",
                    held.map_or("nothing".into(), |h| format!("`{h}`"))
                )));
            }
        }
        // The first hand where the workstation puts it; the second where the geometry
        // puts the tip, 'relative' only seeding its turn about the mouth's axis.
        let a1 = emb
            .arm(&p.first_arm)
            .ok_or_else(|| self.gone(&n.id, format!("arm `{}`", p.first_arm)))?;
        let (q1_start, q2_start) = (self.q(&n.id, &p.first_arm)?, self.q(&n.id, &p.second_arm)?);
        let q1 = a1
            .chain
            .ik(&a1.flange_target(&p.first), &q1_start, &a1.home, &self.opts)
            .map_err(|e| bad(format!("arm `{}` cannot reach its pose: {e}", p.first_arm)))?
            .q;
        self.bench
            .set_arm(&p.first_arm, &q1)
            .map_err(|e| bad(e.to_string()))?;
        let goal = self
            .bench
            .tip_goal(
                &p.tip,
                &p.mouth,
                p.depth_mm,
                offset_mm,
                &(p.first * p.relative),
            )
            .map_err(|e| bad(e.to_string()))?;
        // The tip comes down the mouth's axis from APPROACH_M above its goal.
        let (_, up, _) = self.bench.mouth(&p.mouth).map_err(|e| bad(e.to_string()))?;
        let above = Isometry3::from_parts(
            Translation3::from(goal.translation.vector + up * APPROACH_M),
            goal.rotation,
        );
        let a2 = emb
            .arm(&p.second_arm)
            .ok_or_else(|| self.gone(&n.id, format!("arm `{}`", p.second_arm)))?;
        let mut q2 = q2_start.clone();
        let mut second = vec![];
        for (what, pose) in [("above", above), ("into", goal)] {
            q2 = a2
                .chain
                .ik(&a2.flange_target(&pose), &q2, &a2.home, &self.opts)
                .map_err(|e| {
                    bad(format!(
                        "arm `{}` cannot put `{}`'s tip {what} `{}`'s mouth: {e}",
                        p.second_arm, p.tip, p.mouth
                    ))
                })?
                .q;
            second.push(q2.clone());
        }
        self.bench
            .set_arm(&p.second_arm, &q2)
            .map_err(|e| bad(e.to_string()))?;
        let check = TipCheck {
            pipette: p.tip.clone(),
            vessel: p.mouth.clone(),
            in_liquid: false,
        };
        verify_tip(&self.bench, &check)
            .map_err(|why| tip_refused(bad(why.clone()), &self.bench, &check, why))?;
        // Waypoint by waypoint, both arms at once: the node takes the slower of each.
        let a1_d = JointTrajectory::plan(&a1.chain, &q1_start, &q1, a1.speed_scale).duration_s;
        let mut from = q2_start;
        let mut d2 = vec![];
        for q in &second {
            d2.push(JointTrajectory::plan(&a2.chain, &from, q, a2.speed_scale).duration_s);
            from = q.clone();
        }
        let longest = a1_d.max(d2[0]) + d2[1..].iter().sum::<f64>();
        self.arm_q.insert(p.first_arm.clone(), q1.clone());
        self.arm_q.insert(p.second_arm.clone(), q2.clone());
        n.arm_targets = vec![
            (p.first_arm.clone(), vec![q1]),
            (p.second_arm.clone(), second),
        ];
        n.tip_check = Some(check);
        n.predicted_s = longest;
        Ok(())
    }

    /// An arm puts its pipette's tip into a vessel's liquid.
    fn dip(
        &mut self,
        n: &mut Node,
        arm: String,
        object: String,
        vessel: String,
        depth_mm: Option<f64>,
    ) -> Result<(), ProtocolError> {
        let emb = self.ctx.embodiment;
        let bad = |m: String| invalid(self.file, format!("node `{}`: {m}", n.id));
        if self.bench.held_by(&arm).map(|o| o.name.as_str()) != Some(object.as_str()) {
            return Err(bad(format!("arm `{arm}` does not hold `{object}` here")));
        }
        let (_, _, v) = self.bench.mouth(&vessel).map_err(|e| bad(e.to_string()))?;
        let liquid = self
            .bench
            .liquid
            .vessels
            .get(&vessel)
            .copied()
            .unwrap_or(0.0);
        let depth = depth_mm.unwrap_or(v.surface_below_rim_mm(liquid) + 5.0);
        let a = emb
            .arm(&arm)
            .ok_or_else(|| self.gone(&n.id, format!("arm `{arm}`")))?;
        let seed = self
            .bench
            .hand_frame(&arm)
            .map_err(|e| bad(e.to_string()))?;
        let goal = self
            .bench
            .tip_goal(&object, &vessel, depth, [0.0; 3], &seed)
            .map_err(|e| bad(e.to_string()))?;
        // Above the vessel first, then straight down into it.
        let above = Isometry3::from_parts(
            Translation3::from(goal.translation.vector + nalgebra::Vector3::z() * APPROACH_M),
            goal.rotation,
        );
        let from = self.q(&n.id, &arm)?;
        let (q, targets, total) = self
            .reach(a, from, &[("above", above), ("into", goal)])
            .map_err(|(what, e)| {
                bad(format!(
                    "arm `{arm}` cannot put `{object}`'s tip {what} `{vessel}`: {e}"
                ))
            })?;
        self.bench
            .set_arm(&arm, &q)
            .map_err(|e| bad(e.to_string()))?;
        let check = TipCheck {
            pipette: object.clone(),
            vessel: vessel.clone(),
            in_liquid: true,
        };
        verify_tip(&self.bench, &check)
            .map_err(|why| tip_refused(bad(why.clone()), &self.bench, &check, why))?;
        self.arm_q.insert(arm.clone(), q);
        n.tip_check = Some(check);
        n.predicted_s = total;
        n.arm_targets = vec![(arm, targets)];
        Ok(())
    }

    /// A hand procedure, run once on the hand's simulated copy and judged by its world.
    fn hand(
        &mut self,
        n: &mut Node,
        hand: String,
        req: ProcedureRequest,
    ) -> Result<(), ProtocolError> {
        let (ctx, emb) = (&self.ctx, self.ctx.embodiment);
        let object = req.object.clone();
        let cfg = ctx
            .hands
            .get(&hand)
            .ok_or_else(|| self.gone(&n.id, format!("hand `{hand}`")))?;
        // The paper's order: grasp, lift, then work the object in the hand. Only a
        // grasp, or a node that says the holder must support the object, works it there.
        let in_its_holder = self
            .bench
            .object(&object)
            .is_some_and(|o| o.place == Place::Holder);
        if in_its_holder && req.procedure.as_deref() != Some(GRASP) && !n.in_holder {
            return Err(invalid(
                self.file,
                format!(
                    "node `{}` works `{object}` while it stands in its holder: grasp it (`procedure = \"{GRASP}\"`) and lift it (an arm node `to = \"lift\"`) first, or say `in_holder = true` if the holder must support it",
                    n.id
                ),
            ));
        }
        let sim = match self.sims.entry(hand.clone()) {
            std::collections::btree_map::Entry::Occupied(o) => o.into_mut(),
            std::collections::btree_map::Entry::Vacant(v) => {
                let mut h = SimulatedHand::new(cfg)
                    .map_err(|e| invalid(self.file, format!("simulating hand `{hand}`: {e}")))?;
                h.home()
                    .map_err(|e| invalid(self.file, format!("simulating hand `{hand}`: {e}")))?;
                v.insert(h)
            }
        };
        let t0 = sim.now_s();
        let done = sim.run(ctx.library, &req).map_err(|e| {
            invalid(
                self.file,
                format!("node `{}` (hand `{hand}`, `{object}`): {e}", n.id),
            )
        })?;
        if done.success != Some(true) {
            return Err(invalid(
                self.file,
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
        let holding = sim.holding();
        if let (Some(held), Some(arm)) = (holding, arm_of_hand(emb, &hand)) {
            self.bench.take(&arm, &held).map_err(|e| {
                invalid(
                    self.file,
                    format!("node `{}` (hand `{hand}`, `{object}`): {e}", n.id),
                )
            })?;
        }
        // What the hand's world did to the object: a cap off, liquid drawn or let out.
        self.bench.report(&object, &done.readings);
        Ok(())
    }
}

/// A tip check's refusal, with the bench to draw it on.
pub(super) fn tip_refused(
    e: ProtocolError,
    bench: &Bench,
    check: &TipCheck,
    why: String,
) -> ProtocolError {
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
