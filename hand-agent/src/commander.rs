//! What every process that commands hands shares (the orchestrator's runs and `hand-agent
//! setup`): one command with its reply ([`command`]). A run's heartbeat, the agents' deadman
//! input, is [`crate::heartbeat`]'s, on a thread of its own.

use std::time::Duration;

use tasks::protocol::{self, FromAgent, ToAgent};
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
