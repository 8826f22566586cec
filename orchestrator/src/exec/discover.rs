//! Finding a run's agents before anything moves: their liveliness, their readiness (with the
//! configuration fingerprint each runs, the event baseline and clock samples), and at the end
//! whether each is still there.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use protocol::{self, Command, FromAgent, ToAgent};
use zenoh::Session;

use super::{command, CommandError, DiscoveryError, RunOptions};
use crate::fill::{self, Shared};

/// Waits until every hand's liveliness token is seen.
pub async fn discover(
    session: &Session,
    hands: &BTreeSet<String>,
    timeout: Duration,
) -> Result<(), DiscoveryError> {
    let t0 = Instant::now();
    let mut missing: BTreeSet<String> = hands.clone();
    while !missing.is_empty() {
        let replies = session
            .liveliness()
            .get(protocol::ALL_HANDS_ALIVE)
            .timeout(Duration::from_millis(300))
            .await
            .map_err(|e| DiscoveryError::Zenoh(e.to_string()))?;
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                let k = s.key_expr().as_str();
                missing.retain(|h| protocol::hand_alive(h) != k);
            }
        }
        if missing.is_empty() {
            break;
        }
        if t0.elapsed() > timeout {
            return Err(DiscoveryError::NotFound {
                timeout_s: timeout.as_secs_f64(),
                missing: missing.into_iter().collect::<Vec<_>>().join(", "),
            });
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Ok(())
}

/// Waits until every hand's agent says it is ready (not starting or homing), printing which one
/// it waits for; bounded by `timeout` from `t0`.
/// Also checks each agent's configuration fingerprint against `opts.fingerprints`, takes the
/// event baseline, and samples clock offsets. Returns what each agent said it is (software,
/// backend, fingerprint), for the record.
pub async fn wait_ready(
    session: &Session,
    hands: &BTreeSet<String>,
    t0: Instant,
    opts: &RunOptions,
    books: &Shared,
) -> Result<BTreeMap<String, serde_json::Value>, DiscoveryError> {
    let mut seen = BTreeMap::new();
    let (token, timeout, live, fingerprints) = (
        opts.token.clone(),
        opts.discovery_timeout,
        opts.live,
        &opts.fingerprints,
    );
    let mut said: BTreeMap<String, String> = BTreeMap::new();
    for h in hands {
        loop {
            let msg = ToAgent {
                token: token.as_ref().map(|t| t.expose().to_string()),
                ..ToAgent::new("ready?", Command::Status)
            };
            let why = match command_clocked(session, h, &msg, Duration::from_secs(2), books).await {
                Ok(r) => match r.state {
                    Some(s) if s.ready => {
                        if let (Some(want), Some(got)) = (fingerprints.get(h), &r.fingerprint) {
                            let d = tasks::fingerprint::differences(want, got);
                            if !d.is_empty() {
                                return Err(DiscoveryError::ConfigMismatch {
                                    hand: h.clone(),
                                    files: d
                                        .iter()
                                        .map(|(f, why)| format!("{f} ({why})"))
                                        .collect::<Vec<_>>()
                                        .join(", "),
                                });
                            }
                        }
                        seen.insert(
                            h.clone(),
                            serde_json::json!({
                                "software": r.agent.as_ref().map(|a| &a.software),
                                "backend": r.agent.as_ref().map(|a| &a.backend),
                                "fingerprint": r.fingerprint,
                            }),
                        );
                        fill::lock(books).seqs.baseline(h, s.event_seq);
                        // A few more round trips for the clock offset (the shortest wins).
                        for _ in 0..4 {
                            let _ =
                                command_clocked(session, h, &msg, Duration::from_secs(1), books)
                                    .await;
                        }
                        break;
                    }
                    Some(s) => s.activity.to_string(),
                    None => r.error.unwrap_or_else(|| "no state".into()),
                },
                Err(e) => e.to_string(),
            };
            if t0.elapsed() > timeout {
                return Err(DiscoveryError::NotReady {
                    hand: h.clone(),
                    timeout_s: timeout.as_secs_f64(),
                    why,
                });
            }
            if live && said.get(h) != Some(&why) {
                use std::io::Write;
                let _ = writeln!(std::io::stdout(), "waiting for agent `{h}` ({why}) ...");
                said.insert(h.clone(), why);
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
    Ok(seen)
}

/// [`command`], with the round trip and the agent's clock given to the run's clock estimate.
pub async fn command_clocked(
    session: &Session,
    hand: &str,
    msg: &ToAgent,
    timeout: Duration,
    books: &Shared,
) -> Result<FromAgent, CommandError> {
    let t0 = hand_agent::agent::clock_s();
    let r = command(session, hand, msg, timeout).await?;
    let t1 = hand_agent::agent::clock_s();
    if let Some(c) = r.clock_s {
        fill::lock(books).clocks.sample(hand, t0, t1, c);
    }
    Ok(r)
}

/// A hand of the run whose liveliness token is gone, if any.
pub(super) async fn missing_agent(session: &Session, hands: &BTreeSet<String>) -> Option<String> {
    let replies = session
        .liveliness()
        .get(protocol::ALL_HANDS_ALIVE)
        .timeout(Duration::from_millis(500))
        .await
        .ok()?;
    let mut alive = BTreeSet::new();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(s) = r.result() {
            alive.insert(s.key_expr().as_str().to_string());
        }
    }
    hands
        .iter()
        .find(|h| !alive.contains(&protocol::hand_alive(h)))
        .cloned()
}
