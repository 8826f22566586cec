//! Running one node of the DAG: a hand node is a command whose progress and verdict come back
//! as events ([`crate::verdict`] decides the end), an arm node moves its arms waypoint by
//! waypoint as checked trajectories from where their agents say they stand (the bench world
//! follows), a wait waits. Also the commands to every agent at once (stop, pause, resume).

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use arm_adapters::Embodiment;
use arm_adapters::JointTrajectory;
use cell_world::bench::Bench;
use protocol::arm::{ArmCommand, ToArm};
use protocol::{AgentEvent, Command, Event, ToAgent};
use serde::Serialize;
use tokio::sync::{mpsc, watch};
use tokio::task::JoinSet;
use zenoh::Session;

use super::discover::command_clocked;
use super::{command, BENCH_TICK_S};
use crate::arms::Arms;
use crate::fill::Shared;
use crate::gate::Routes;
use crate::plan::{Action, Protocol};
use crate::record::Record;
use crate::scheduler::{Completion, NodeError};
use crate::status::Board;

pub(super) struct Exec {
    pub(super) session: Session,
    pub(super) proto: Arc<Protocol>,
    pub(super) record: Arc<Record>,
    pub(super) routes: Routes,
    /// The run's arm agents.
    pub(super) arms: Arc<Arms>,
    /// The embodiment (each arm's chain, for planning its motions).
    pub(super) emb: Arc<Embodiment>,
    pub(super) start: Instant,
    pub(super) scale: f64,
    pub(super) run: String,
    pub(super) live: bool,
    pub(super) token: Option<protocol::secret::Secret>,
    /// The run's secret: sent inside its commands, the key of its heartbeats' tags; never
    /// published, logged or recorded.
    pub(super) secret: protocol::secret::Secret,
    /// Who sends the commands (the record names it on each).
    pub(super) subject: String,
    /// True while the run is paused: arms stop at their next waypoint.
    pub(super) paused: watch::Receiver<bool>,
    pub(super) books: Shared,
    /// The run's status snapshot (node states, arm progress) for live views.
    pub(super) board: Board,
    /// The bench world: arms from their motions, objects riding with the hands that hold them.
    pub(super) bench: SharedBench,
    /// Each tip the run put into a mouth, as the world measured it.
    pub(super) tips: Tips,
}

pub(super) type Tips =
    Arc<Mutex<Vec<(String, crate::plan::TipCheck, cell_world::bench::TipPlace)>>>;

/// A tip in a mouth after a motion: how far off the axis, how deep, how tilted.
#[derive(Debug, Clone, Serialize)]
pub struct TipReport {
    pub node: String,
    pub pipette: String,
    pub vessel: String,
    pub lateral_mm: f64,
    pub depth_mm: f64,
    pub angle_deg: f64,
}

/// The bench world, shared by the arm motions and the agents' state stream.
pub(super) type SharedBench = Arc<Mutex<Bench>>;

/// What a hand's world now holds, on the bench: taken by the arm that carries the hand, or let
/// go of. The record gets the change and the objects' poses; a hand that says it holds an
/// object its arm is not at is said loudly (the bench does not pretend it follows).
pub(super) fn bench_holding(bench: &SharedBench, rec: &Record, arm: &str, holding: Option<&str>) {
    let mut b = bench.lock().unwrap_or_else(|e| e.into_inner());
    let held = b.held_by(arm).map(|o| o.name.clone());
    if held.as_deref() == holding {
        return;
    }
    if held.is_some() {
        if let Some((object, place)) = b.let_go(arm) {
            rec.log(
                "object_released",
                &serde_json::json!({"arm": arm, "object": object, "place": place}),
            );
        }
    }
    if let Some(o) = holding {
        match b.take(arm, o) {
            Ok(off) => rec.log(
                "object_taken",
                &serde_json::json!({"arm": arm, "object": o, "off_grasp_mm": off * 1000.0}),
            ),
            Err(e) => {
                tracing::error!("bench world: {e}");
                rec.log("bench_error", &e.to_string());
            }
        }
    }
    rec.log("objects", &b.moved());
}

impl Exec {
    pub(super) fn robot_now(&self) -> f64 {
        self.start.elapsed().as_secs_f64() * self.scale
    }

    pub(super) fn say(&self, msg: String) {
        if self.live {
            // Printed by the record's writer once what came before is on disk.
            self.record
                .say(format!("[{:>7.2} s] {msg}", self.robot_now()));
        }
    }

    pub(super) fn wall(&self, robot_s: f64) -> Duration {
        Duration::try_from_secs_f64(robot_s / self.scale).unwrap_or(Duration::MAX)
    }

    /// Waits while the run is paused.
    async fn unpaused(&self) {
        let mut p = self.paused.clone();
        let _ = p.wait_for(|paused| !paused).await;
    }

    pub(super) async fn run_node(
        self: Arc<Self>,
        i: usize,
        attempt: u32,
    ) -> Result<Completion, NodeError> {
        let node = &self.proto.nodes[i];
        match &node.action {
            Action::Wait { seconds } => {
                tokio::time::sleep(self.wall(*seconds)).await;
                Ok(Completion::Verified)
            }
            Action::Arm { .. } | Action::Pair { .. } | Action::Dip { .. } => {
                // Waypoint by waypoint, every arm of the node at once, each planned from where
                // its agent says it stands; a pause takes effect at the next waypoint.
                let segments = node
                    .arm_targets
                    .iter()
                    .map(|(_, t)| t.len())
                    .max()
                    .unwrap_or(0);
                let t_node = self.robot_now();
                let arms_of: Vec<&String> = node.arm_targets.iter().map(|(a, _)| a).collect();
                for k in 0..segments {
                    for a in &arms_of {
                        let f = k as f64 / segments.max(1) as f64;
                        self.board.arm(self.robot_now(), a, Some(&node.id), f);
                    }
                    self.unpaused().await;
                    self.segment(i, attempt, k).await?;
                }
                self.record.log(
                    "objects",
                    &self.bench.lock().unwrap_or_else(|e| e.into_inner()).moved(),
                );
                // A tip the motion put into a mouth: the world checks where it really is.
                if let Some(check) = &node.tip_check {
                    let b = self.bench.lock().unwrap_or_else(|e| e.into_inner()).clone();
                    let got = crate::plan::verify_tip(&b, check);
                    let place = b.tip_in(&check.pipette, &check.vessel).ok();
                    self.record.log(
                        "tip",
                        &serde_json::json!({"node": node.id, "pipette": check.pipette, "vessel": check.vessel, "place": place, "ok": got.is_ok()}),
                    );
                    if let Some(t) = place {
                        self.tips.lock().unwrap_or_else(|e| e.into_inner()).push((
                            node.id.clone(),
                            check.clone(),
                            t,
                        ));
                    }
                    got?;
                }
                for a in &arms_of {
                    self.board.arm(self.robot_now(), a, None, 1.0);
                }
                self.record.log(
                    "arm_motion",
                    &serde_json::json!({"node": node.id, "robot_s": self.robot_now() - t_node}),
                );
                // Where the arms went is what their agents measured at the end of each motion
                // (each judged within its arrival tolerance of the planned waypoint).
                Ok(Completion::Verified)
            }
            Action::Release { hand } => {
                let cmd = Command::Release {
                    gripper: protocol::Jaws::Both,
                };
                self.command_and_wait(i, attempt, hand, cmd).await
            }
            Action::Hand { hand, request } => {
                let cmd = Command::RunProcedure(request.clone());
                self.command_and_wait(i, attempt, hand, cmd).await
            }
        }
    }

    /// Segment `k` of arm node `i`: every arm of the node to its `k`-th target at once, each
    /// as a trajectory planned from the arm's reported joints. The bench follows the arms'
    /// reported states on the way (what the hands hold rides along) and is where they arrived
    /// at the end.
    async fn segment(&self, i: usize, attempt: u32, k: usize) -> Result<(), NodeError> {
        let node = &self.proto.nodes[i];
        let mut moves = vec![];
        for (arm, targets) in &node.arm_targets {
            let Some(q) = targets.get(k) else { continue };
            let a = self
                .emb
                .arm(arm)
                .ok_or_else(|| format!("no arm `{arm}` in the embodiment"))?;
            let from = self
                .arms
                .latest(arm)
                .ok_or_else(|| format!("arm `{arm}`: no state from its agent"))?
                .q;
            let plan = JointTrajectory::plan(&a.chain, &from, q, a.speed_scale);
            // A real arm plays the trajectory on its own clock, which may run behind this one
            // (a simulator slower than real time): twice as long, and 5 s (the arm agent itself
            // gives up 1.5x and 1 s after the plan's end).
            let timeout = self.wall(plan.duration_s * 2.0) + Duration::from_secs(5);
            let msg = ToArm {
                run: Some(self.run.clone()),
                token: self.token.as_ref().map(|t| t.expose().to_string()),
                run_secret: Some(self.secret.expose().to_string()),
                ..ToArm::new(
                    self.nonce_id(&format!("{}/{attempt}/{k}", node.id)),
                    ArmCommand::Follow {
                        trajectory: arm_adapters::trajectory::of_plan(&plan),
                    },
                )
            };
            let arms = self.arms.clone();
            let rec = self.record.clone();
            let arm = arm.clone();
            moves.push(async move {
                let r = arms.move_and_wait(&arm, msg, &rec, timeout).await;
                (arm, r)
            });
        }
        let names: Vec<String> = node.arm_targets.iter().map(|(a, _)| a.clone()).collect();
        let all = futures::future::join_all(moves);
        tokio::pin!(all);
        let results = loop {
            tokio::select! {
                r = &mut all => break r,
                _ = tokio::time::sleep(self.wall(BENCH_TICK_S)) => {
                    let mut b = self.bench.lock().unwrap_or_else(|e| e.into_inner());
                    for a in &names {
                        if let Some(s) = self.arms.latest(a) {
                            b.set_arm(a, &s.q).map_err(|e| e.to_string())?;
                        }
                    }
                }
            }
        };
        let mut b = self.bench.lock().unwrap_or_else(|e| e.into_inner());
        for (a, r) in results {
            let s = r?;
            b.set_arm(&a, &s.q).map_err(|e| e.to_string())?;
        }
        Ok(())
    }

    fn msg(&self, id: String, command: Command) -> ToAgent {
        ToAgent {
            run: Some(self.run.clone()),
            token: self.token.as_ref().map(|t| t.expose().to_string()),
            run_secret: Some(self.secret.expose().to_string()),
            // A release node puts an object back: letting go of it is what it is for.
            force: matches!(command, Command::Release { .. }),
            ..ToAgent::new(id, command)
        }
    }

    /// A fresh command id: `<run>/<what>/<nonce>`. The nonce is random and first leaves this
    /// process inside the (token-protected) command, so an id cannot be guessed from the run's
    /// status; the routes remember which hand each id went to.
    fn new_id(
        &self,
        what: &str,
        hand: &str,
        tx: Option<mpsc::UnboundedSender<AgentEvent>>,
    ) -> String {
        let id = self.nonce_id(what);
        self.routes
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(id.clone(), (hand.to_string(), tx));
        id
    }

    /// `<run>/<what>/<nonce>`, the nonce random.
    fn nonce_id(&self, what: &str) -> String {
        let nonce = protocol::secret::random_hex(8).unwrap_or_else(|_| {
            format!(
                "{:x}",
                Instant::now().elapsed().as_nanos() ^ u128::from(std::process::id())
            )
        });
        format!("{}/{what}/{nonce}", self.run)
    }

    /// Sends node `i`'s command to `hand` and follows its events to the verdict.
    async fn command_and_wait(
        &self,
        i: usize,
        attempt: u32,
        hand: &str,
        cmd: Command,
    ) -> Result<Completion, NodeError> {
        let node = &self.proto.nodes[i];
        let (tx, mut rx) = mpsc::unbounded_channel();
        let id = self.new_id(&format!("{}/{attempt}", node.id), hand, Some(tx));
        let msg = self.msg(id, cmd);
        self.record.log(
            "command",
            &serde_json::json!({"hand": hand, "by": self.subject, "message": msg.redacted()}),
        );
        let reply = command_clocked(
            &self.session,
            hand,
            &msg,
            Duration::from_secs(5),
            &self.books,
        )
        .await
        .map_err(|e| e.to_string())?;
        self.record.log("reply", &reply);
        if !reply.ok {
            return Err(NodeError::Failed(format!(
                "agent `{hand}` refused: {}",
                reply.error.unwrap_or_default()
            )));
        }
        while let Some(ev) = rx.recv().await {
            match &ev.event {
                Event::Measurement { name, value } => {
                    self.say(format!("        {:<16} {name} = {value:.2} mm", node.id))
                }
                Event::Paused => self.say(format!("paused {:<16} holding", node.id)),
                Event::Finished { readings, .. } => {
                    // What the hand's world did to its object, on the bench (liquid moved).
                    if let Action::Hand { request, .. } = &node.action {
                        let mut b = self.bench.lock().unwrap_or_else(|e| e.into_inner());
                        if let Some(stroke) = b.report(&request.object, readings) {
                            self.record.log("stroke", &stroke);
                        }
                        self.record.log("liquid", &b.liquid);
                    }
                }
                _ => {}
            }
            let liquid = || {
                let x = node.expect_liquid.as_ref()?;
                x.judge(&self.bench.lock().unwrap_or_else(|e| e.into_inner()).liquid)
            };
            if let Some(end) = crate::verdict::hand_node(&ev.event, node.verify, liquid) {
                return end;
            }
        }
        Err(NodeError::from("event stream ended"))
    }

    /// Sends `cmd` to every arm in `arms` at once, as this run; logs each reply.
    pub(super) async fn to_arms(&self, arms: &[String], what: &str, cmd: ArmCommand) {
        let msg = |_: &str| ToArm {
            run: Some(self.run.clone()),
            token: self.token.as_ref().map(|t| t.expose().to_string()),
            run_secret: Some(self.secret.expose().to_string()),
            ..ToArm::new(self.nonce_id(what), cmd.clone())
        };
        self.arms.to_all(arms, what, msg, &self.record).await;
    }

    /// Sends `cmd` to every hand in `hands` at once; logs each reply.
    pub(super) async fn to_all(&self, hands: &[String], what: &str, cmd: Command) {
        let mut js = JoinSet::new();
        for h in hands {
            let (s, h) = (self.session.clone(), h.clone());
            let msg = self.msg(self.new_id(what, &h, None), cmd.clone());
            js.spawn(async move {
                let r = command(&s, &h, &msg, Duration::from_secs(2)).await;
                (h, r)
            });
        }
        while let Some(Ok((h, r))) = js.join_next().await {
            let (ok, error) = match &r {
                Ok(f) => (f.ok, f.error.clone()),
                Err(e) => (false, Some(e.to_string())),
            };
            self.record.log(
                &format!("{what}_sent"),
                &serde_json::json!({"hand": h, "ok": ok, "error": error}),
            );
        }
    }
}
