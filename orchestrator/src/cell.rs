//! The run's cell in 3D, published for views and kept in the record: its geometry on
//! `…/orchestrator/<run>/geometry` every 2 s (and once in the record, `cell_geometry`), its
//! moving frames ([`CellPose`]: the arms at the joints the bench world follows, each object
//! where the bench world puts it, the liquid) on `…/orchestrator/<run>/cell` whenever they
//! change, at most every 50 ms and at least once a second, and in the record (`cell`) at most
//! every 100 ms while they change. Ends once the run's stage is over, after a last word.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use arm_adapters::Embodiment;
use cell_world::bench::Bench;
use protocol::cell::{ArmSource, CellGeometry, CellPose};
use protocol::{self};
use zenoh::Session;

use crate::arms::Arms;
use crate::record::Record;
use crate::status::Board;

/// How often a view is sent the geometry again (a view that starts late has it this soon).
pub const GEOMETRY_EVERY: Duration = Duration::from_secs(2);
/// The fastest the moving frames are published, and recorded.
pub const POSE_PERIOD: Duration = Duration::from_millis(50);
pub const RECORD_PERIOD: Duration = Duration::from_millis(100);

/// What the publisher reads.
pub struct Sources {
    pub geometry: CellGeometry,
    pub emb: Arc<Embodiment>,
    pub bench: Arc<Mutex<Bench>>,
    pub arms: Arc<Arms>,
    pub board: Board,
    pub record: Arc<Record>,
    /// Robot seconds per wall second, from `start`.
    pub scale: f64,
    pub start: Instant,
}

/// Whether two poses show the same cell (time and sequence aside).
pub fn same_cell(a: &CellPose, b: &CellPose) -> bool {
    a.frames == b.frames
        && a.held == b.held
        && a.vessels_ul == b.vessels_ul
        && a.pipettes_ul == b.pipettes_ul
        && a.arms
            .iter()
            .map(|(k, p)| (k, p.from))
            .eq(b.arms.iter().map(|(k, p)| (k, p.from)))
}

impl Sources {
    /// The cell now.
    pub fn pose(&self, seq: u64) -> CellPose {
        let t_s = self.start.elapsed().as_secs_f64() * self.scale;
        let b = self.bench.lock().unwrap_or_else(|e| e.into_inner());
        let from = |arm: &str| {
            if self.arms.latest(arm).is_some() {
                ArmSource::Agent
            } else {
                ArmSource::Plan
            }
        };
        cell_world::scene::cell_pose(&self.geometry.run, seq, t_s, &self.emb, &b, &from)
    }
}

/// Publishes until the run's stage is over.
pub async fn publish(session: Session, s: Arc<Sources>) {
    let run = s.geometry.run.clone();
    let (Ok(geo_pub), Ok(cell_pub)) = (
        session
            .declare_publisher(protocol::run_geometry(&run))
            .await,
        session.declare_publisher(protocol::run_cell(&run)).await,
    ) else {
        tracing::warn!("cannot publish the cell of run {run}: the 3D views will be empty");
        return;
    };
    s.record.log("cell_geometry", &s.geometry);
    let geometry = protocol::encode(&s.geometry);
    let mut seq = 0;
    let mut last: Option<CellPose> = None;
    let (mut sent_at, mut recorded_at, mut geo_at) =
        (Instant::now(), None::<Instant>, None::<Instant>);
    loop {
        let over = s.board.snapshot().stage.over();
        if geo_at.is_none_or(|t| t.elapsed() >= GEOMETRY_EVERY) {
            if let Err(e) = geo_pub.put(geometry.clone()).await {
                tracing::warn!("cell geometry not published: {e}");
            }
            geo_at = Some(Instant::now());
        }
        seq += 1;
        let p = s.pose(seq);
        let changed = last.as_ref().is_none_or(|l| !same_cell(l, &p));
        if changed || sent_at.elapsed() >= Duration::from_secs(1) || over {
            if let Err(e) = cell_pub.put(protocol::encode(&p)).await {
                tracing::warn!("cell pose not published: {e}");
            }
            sent_at = Instant::now();
        }
        if (changed && recorded_at.is_none_or(|t| t.elapsed() >= RECORD_PERIOD)) || over {
            s.record.log("cell", &p);
            recorded_at = Some(Instant::now());
            last = Some(p);
        } else if last.is_none() {
            last = Some(p);
        }
        if over {
            return;
        }
        tokio::time::sleep(POSE_PERIOD).await;
    }
}
