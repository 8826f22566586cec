//! Dispatching a node: its commands fanned out to its hand and arm agents, an arm motion's
//! segments one at a time, and the held segments started again after a pause.

use super::*;

impl Orch {
    pub(super) fn fan_out(&mut self, now: Duration, hand: Command, arm: ArmCommand, what: &str) {
        let lost: Vec<String> = self.sched.lost().to_vec();
        for p in self.agents() {
            if lost.contains(&self.agent_id(p)) {
                continue;
            }
            let id = self.nonce(what);
            self.routes.insert(id.clone(), p);
            let bytes = match p {
                Proc::Hand(_) => self.hand_msg(id, hand.clone()),
                _ => self.arm_msg(id, arm.clone()),
            };
            self.query(now, p, Query::FanOut, bytes);
        }
    }

    pub(super) fn dispatch(&mut self, now: Duration, node: usize, attempt: u32) {
        let nd = self.proto.nodes[node].clone();
        let hand_cmd = |hand: &str, cmd: Command, me: &mut Orch| {
            let Some(h) = me.hands.iter().position(|x| x == hand) else {
                me.finished(now, node, attempt, Err(format!("no hand `{hand}`").into()));
                return;
            };
            let id = me.nonce(&format!("{}/{attempt}", nd.id));
            me.routes.insert(id.clone(), Proc::Hand(h));
            let bytes = me.hand_msg(id.clone(), cmd);
            let qid = me.query(now, Proc::Hand(h), Query::Node(node, attempt), bytes);
            me.jobs.insert(
                node,
                (
                    attempt,
                    Job::Hand {
                        id,
                        qid: Some(qid),
                        deadline: Duration::MAX,
                    },
                ),
            );
        };
        match &nd.action {
            Action::Hand { hand, request } => {
                hand_cmd(hand, Command::RunProcedure(request.clone()), self)
            }
            Action::Release { hand } => hand_cmd(
                hand,
                Command::Release {
                    gripper: protocol::Jaws::Both,
                },
                self,
            ),
            Action::Wait { seconds } => {
                self.jobs.insert(
                    node,
                    (
                        attempt,
                        Job::Wait {
                            until: now.saturating_add(crate::secs(*seconds)),
                        },
                    ),
                );
            }
            Action::Arm { .. } | Action::Pair { .. } | Action::Dip { .. } => {
                self.jobs.insert(
                    node,
                    (
                        attempt,
                        Job::Arm {
                            k: 0,
                            moving: vec![],
                        },
                    ),
                );
                self.segment(now, node, attempt, 0);
            }
        }
    }

    /// Segment `k` of arm node `node`: every arm of it to its `k`-th target, planned from
    /// where its agent last said it stands.
    pub(super) fn segment(&mut self, now: Duration, node: usize, attempt: u32, k: usize) {
        let nd = self.proto.nodes[node].clone();
        let segments = nd
            .arm_targets
            .iter()
            .map(|(_, t)| t.len())
            .max()
            .unwrap_or(0);
        if k >= segments {
            self.finished(now, node, attempt, Ok(Completion::Verified));
            return;
        }
        if self.sched.paused() {
            // A pause takes effect at the next waypoint: the segment starts on resume.
            if let Some((_, Job::Arm { k: kk, .. })) = self.jobs.get_mut(&node) {
                *kk = k;
            }
            return;
        }
        let mut moving = vec![];
        for (arm, targets) in &nd.arm_targets {
            let Some(q) = targets.get(k) else { continue };
            let (Some(a), Some(ai)) = (self.emb.arm(arm), self.arms.iter().position(|x| x == arm))
            else {
                self.finished(now, node, attempt, Err(format!("no arm `{arm}`").into()));
                return;
            };
            let Some(from) = self.arm_latest[ai].as_ref().map(|s| s.q.clone()) else {
                self.finished(
                    now,
                    node,
                    attempt,
                    Err(format!("arm `{arm}`: no state from its agent").into()),
                );
                return;
            };
            let plan = JointTrajectory::plan(&a.chain, &from, q, a.speed_scale);
            let timeout = crate::secs(plan.duration_s * 2.0 + 5.0);
            let id = self.nonce(&format!("{}/{attempt}/{k}", nd.id));
            self.routes.insert(id.clone(), Proc::Arm(ai));
            let bytes = self.arm_msg(
                id.clone(),
                ArmCommand::Follow {
                    trajectory: arm_adapters::trajectory::of_plan(&plan),
                },
            );
            self.query(now, Proc::Arm(ai), Query::Segment(node, attempt), bytes);
            moving.push((ai, id, now.saturating_add(timeout)));
        }
        self.jobs.insert(node, (attempt, Job::Arm { k, moving }));
    }

    /// Arm segments held by a pause start again on resume.
    pub(super) fn restart_held_segments(&mut self, now: Duration) {
        let held: Vec<(usize, u32, usize)> = self
            .jobs
            .iter()
            .filter_map(|(&n, (a, j))| match j {
                Job::Arm { k, moving, .. } if moving.is_empty() => Some((n, *a, *k)),
                _ => None,
            })
            .collect();
        for (n, a, k) in held {
            self.segment(now, n, a, k);
        }
    }
}
