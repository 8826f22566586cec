//! What every process that commands hands shares (the orchestrator's runs and `hand-agent
//! setup`): one command with its reply ([`command`]) and a run's heartbeat, the agents' deadman
//! input ([`publish`]).

use std::time::{Duration, Instant};

use tasks::protocol::{self, FromAgent, Heartbeat, RunPhase, ToAgent};
use tokio::sync::watch;
use zenoh::Session;

/// Why a command got no usable reply.
#[derive(Debug, Clone, thiserror::Error)]
pub enum CommandError {
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("agent `{hand}` did not answer within {timeout_s:.1} s")]
    NoReply { hand: String, timeout_s: f64 },
    #[error("agent `{hand}` replied with an error: {message}")]
    ErrorReply { hand: String, message: String },
    #[error("agent `{hand}`: {source}")]
    Decode {
        hand: String,
        #[source]
        source: protocol::WireError,
    },
}

/// Sends one command and returns the agent's reply.
pub async fn command(
    session: &Session,
    hand: &str,
    msg: &ToAgent,
    timeout: Duration,
) -> Result<FromAgent, CommandError> {
    let replies = session
        .get(protocol::hand_cmd(hand))
        .payload(protocol::encode(msg))
        .timeout(timeout)
        .await
        .map_err(|e| CommandError::Zenoh(e.to_string()))?;
    match replies.recv_async().await {
        Ok(r) => match r.result() {
            Ok(s) => protocol::decode::<FromAgent>(&s.payload().to_bytes()).map_err(|source| {
                CommandError::Decode {
                    hand: hand.into(),
                    source,
                }
            }),
            Err(e) => Err(CommandError::ErrorReply {
                hand: hand.into(),
                message: e.payload().try_to_string().unwrap_or_default().to_string(),
            }),
        },
        Err(_) => Err(CommandError::NoReply {
            hand: hand.into(),
            timeout_s: timeout.as_secs_f64(),
        }),
    }
}

/// Publishes run `run`'s heartbeat every `period` (and at once on a phase change) until the
/// phase is `Ended`, which is published too. Each carries a rising `seq` and its tag under the
/// run's `secret` (sent to the agents only inside the run's commands). After each wait, `gap`
/// gets the wall time since the previous heartbeat: a caller frozen longer than the agents'
/// deadman knows they stopped.
pub async fn publish(
    publisher: &zenoh::pubsub::Publisher<'_>,
    run: &str,
    secret: &tasks::secret::Secret,
    period: Duration,
    phase: &mut watch::Receiver<RunPhase>,
    mut gap: impl FnMut(Duration),
) {
    let mut seq = 1u64;
    let mut last = Instant::now();
    loop {
        let p = *phase.borrow_and_update();
        let hb = Heartbeat::signed(run, seq, p, secret.expose());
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
