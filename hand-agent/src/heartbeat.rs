//! A run's heartbeat (the agents' deadman input), published by whatever commands hands: the
//! orchestrator's run and `hand-agent setup` share this loop.

use std::time::{Duration, Instant};

use tasks::protocol::{self, Heartbeat, RunPhase, VERSION};
use tokio::sync::watch;

/// Publishes run `run`'s heartbeat every `period` (and at once on a phase change) until the
/// phase is `Ended`, which is published too. After each wait, `gap` gets the wall time since
/// the previous heartbeat: a caller frozen longer than the agents' deadman knows they stopped.
pub async fn publish(
    publisher: &zenoh::pubsub::Publisher<'_>,
    run: &str,
    period: Duration,
    phase: &mut watch::Receiver<RunPhase>,
    mut gap: impl FnMut(Duration),
) {
    let mut seq = 0u64;
    let mut last = Instant::now();
    loop {
        let p = *phase.borrow_and_update();
        let hb = Heartbeat {
            version: VERSION,
            run: run.to_string(),
            seq,
            phase: p,
        };
        seq += 1;
        let _ = publisher.put(protocol::encode(&hb)).await;
        if p == RunPhase::Ended {
            return;
        }
        let _ = tokio::time::timeout(period, phase.changed()).await;
        gap(last.elapsed());
        last = Instant::now();
    }
}
