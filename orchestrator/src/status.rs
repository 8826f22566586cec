//! The run's status board: one [`RunStatus`] snapshot (every node, every arm, the stage), updated
//! by the executor and published whole on `…/orchestrator/<run>/status` on every change and at
//! least once a second. Live views read only this and the hands' own streams.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use protocol::{self, ArmView, NodeStatus, NodeView, RunStage, RunStatus, VERSION};
use tokio::sync::watch;
use zenoh::Session;

use crate::plan::{Action, Protocol, Resource};

/// The snapshot of a run before it starts (pure).
pub fn initial(
    run: &str,
    proto: &Protocol,
    embodiment: &str,
    arms: &[String],
    time_scale: f64,
) -> RunStatus {
    let mut hands = std::collections::BTreeSet::new();
    let nodes = proto
        .nodes
        .iter()
        .enumerate()
        .map(|(i, n)| {
            let (mut nh, mut na) = (vec![], vec![]);
            for r in &n.holds {
                match r {
                    Resource::Hand(x) => {
                        nh.push(x.to_string());
                        hands.insert(x.to_string());
                    }
                    Resource::Arm(x) => na.push(x.to_string()),
                }
            }
            if let Action::Hand { hand, .. } | Action::Release { hand } = &n.action {
                hands.insert(hand.to_string());
            }
            NodeView {
                id: n.id.clone(),
                after: n.after.clone(),
                what: n.action.describe(),
                hands: nh,
                arms: na,
                status: NodeStatus::NotRun,
                attempt: 0,
                reason: None,
                start_s: None,
                end_s: None,
                predicted_start_s: proto.predicted_start.get(i).copied().unwrap_or(0.0),
                predicted_s: n.predicted_s,
                critical: proto.critical_path.contains(&n.id),
            }
        })
        .collect();
    RunStatus {
        version: VERSION,
        run: run.to_string(),
        protocol: proto.name.clone(),
        embodiment: embodiment.to_string(),
        t_s: 0.0,
        time_scale,
        stage: RunStage::Starting,
        reason: None,
        hands: hands.into_iter().collect(),
        nodes,
        arms: arms
            .iter()
            .map(|a| ArmView {
                name: a.clone(),
                node: None,
                fraction: 0.0,
            })
            .collect(),
        seq: 0,
    }
}

/// The executor's handle on the snapshot.
#[derive(Clone)]
pub struct Board {
    inner: Arc<Mutex<RunStatus>>,
    changed: Arc<watch::Sender<u64>>,
}

impl Board {
    pub fn new(first: RunStatus) -> Board {
        Board {
            inner: Arc::new(Mutex::new(first)),
            changed: Arc::new(watch::channel(0).0),
        }
    }

    /// Changes the snapshot (its `seq` goes up) and wakes the publisher.
    pub fn update(&self, t_s: f64, f: impl FnOnce(&mut RunStatus)) {
        let seq = {
            let mut s = self.inner.lock().unwrap_or_else(|e| e.into_inner());
            f(&mut s);
            s.t_s = t_s;
            s.seq += 1;
            s.seq
        };
        self.changed.send_replace(seq);
    }

    /// Changes one node.
    pub fn node(&self, t_s: f64, i: usize, f: impl FnOnce(&mut NodeView)) {
        self.update(t_s, |s| {
            if let Some(n) = s.nodes.get_mut(i) {
                f(n)
            }
        })
    }

    /// Sets an arm's progress.
    pub fn arm(&self, t_s: f64, arm: &str, node: Option<&str>, fraction: f64) {
        self.update(t_s, |s| {
            if let Some(a) = s.arms.iter_mut().find(|a| a.name == arm) {
                a.node = node.map(str::to_string);
                a.fraction = fraction.clamp(0.0, 1.0);
            }
        })
    }

    pub fn snapshot(&self) -> RunStatus {
        self.inner.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Publishes the snapshot on every change (at most every 50 ms) and at least once a second,
    /// until the stage is over (then once more, the last word).
    pub async fn publish(self, session: Session) {
        let key = protocol::run_status(&self.snapshot().run);
        let Ok(publisher) = session.declare_publisher(key.clone()).await else {
            tracing::warn!("cannot publish the run status on {key}");
            return;
        };
        let mut rx = self.changed.subscribe();
        loop {
            let s = self.snapshot();
            if let Err(e) = publisher.put(protocol::encode(&s)).await {
                tracing::warn!("run status not published: {e}");
            }
            if s.stage.over() {
                return;
            }
            let _ = tokio::time::timeout(Duration::from_secs(1), rx.changed()).await;
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn the_demo_protocol_starts_with_every_node_not_run_and_its_critical_path_marked() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let (proto, arms) = crate::plan::tests::with_ctx(|ctx| {
            let p = Protocol::load(root.join("protocols/bimanual-transfer.toml"), ctx).unwrap();
            let arms: Vec<String> = ctx.embodiment.arms.iter().map(|a| a.name.clone()).collect();
            (p, arms)
        });
        let s = initial("r", &proto, "humanoid", &arms, 10.0);
        assert_eq!(s.nodes.len(), proto.nodes.len());
        assert!(s.nodes.iter().all(|n| n.status == NodeStatus::NotRun));
        assert_eq!(
            s.nodes.iter().filter(|n| n.critical).count(),
            proto.critical_path.len()
        );
        assert_eq!(s.hands, vec!["left".to_string(), "right".to_string()]);
        let b = Board::new(s);
        b.node(1.0, 0, |n| n.status = NodeStatus::Running);
        b.arm(1.0, &arms[0], Some("x"), 2.0);
        let s = b.snapshot();
        assert_eq!((s.seq, s.t_s), (2, 1.0));
        assert_eq!(s.nodes[0].status, NodeStatus::Running);
        assert_eq!(s.arms[0].fraction, 1.0);
    }
}
