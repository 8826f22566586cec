//! What the system benches share: percentiles, and interleaved round trips of a `status`
//! command against a raw zenoh `get` on the same agent's ping queryable (a hand's or an arm's).

#![allow(dead_code)]

use std::time::{Duration, Instant};

use agent_runtime::wire::{HandWire, Wire};
use protocol::ToAgent;

/// The `p` (0..=1) quantile: [`tasks::stats::percentile`] of the values.
pub fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    tasks::stats::percentile(v, p * 100.0)
}

/// `n` command and `n` raw round trips to `hand` (µs), interleaved so both see the same machine
/// state, after 100 of each to warm up.
pub async fn round_trips(
    s: &zenoh::Session,
    hand: &str,
    msg: &ToAgent,
    n: usize,
) -> (Vec<f64>, Vec<f64>) {
    round_trips_of::<HandWire>(s, hand, msg, n).await
}

/// [`round_trips`] to any agent.
pub async fn round_trips_of<W: Wire>(
    s: &zenoh::Session,
    name: &str,
    msg: &ToAgent<W::Command>,
    n: usize,
) -> (Vec<f64>, Vec<f64>) {
    let (mut cmd, mut raw) = (vec![], vec![]);
    for i in 0..n + 100 {
        let t = Instant::now();
        agent_runtime::client::command::<W>(s, name, msg, Duration::from_secs(2))
            .await
            .unwrap();
        let dc = t.elapsed().as_secs_f64() * 1e6;
        let t = Instant::now();
        let replies = s
            .get(W::ping(name))
            .timeout(Duration::from_secs(2))
            .await
            .unwrap();
        let _ = replies.recv_async().await.unwrap();
        let dr = t.elapsed().as_secs_f64() * 1e6;
        if i >= 100 {
            cmd.push(dc);
            raw.push(dr);
        }
    }
    (cmd, raw)
}
