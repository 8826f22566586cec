//! What every process that commands agents shares (the orchestrator's runs, `hand-agent
//! setup`): one command with its reply ([`command`]), for any body's [`Wire`].

use std::time::Duration;

use protocol::{self, ToAgent};
use zenoh::Session;

use crate::wire::Wire;

/// Why a command got no usable reply.
#[derive(Debug, Clone, thiserror::Error)]
pub enum CommandError {
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("agent `{name}` did not answer within {timeout_s:.1} s")]
    NoReply { name: String, timeout_s: f64 },
    /// The query ended without a reply before its timeout: nothing serves the agent's commands
    /// any more (the process went away, or was never there).
    #[error("agent `{name}` went away before it replied")]
    Gone { name: String },
    #[error("agent `{name}` replied with an error: {message}")]
    ErrorReply { name: String, message: String },
    #[error("agent `{name}`: {source}")]
    Decode {
        name: String,
        #[source]
        source: protocol::WireError,
    },
}

/// Sends one command to agent `name` and returns its reply.
pub async fn command<W: Wire>(
    session: &Session,
    name: &str,
    msg: &ToAgent<W::Command>,
    timeout: Duration,
) -> Result<W::Reply, CommandError> {
    let t0 = std::time::Instant::now();
    let replies = session
        .get(W::cmd(name))
        .payload(protocol::encode(msg))
        .timeout(timeout)
        .await
        .map_err(|e| CommandError::Zenoh(e.to_string()))?;
    match replies.recv_async().await {
        Ok(r) => match r.result() {
            Ok(s) => protocol::decode::<W::Reply>(&s.payload().to_bytes()).map_err(|source| {
                CommandError::Decode {
                    name: name.into(),
                    source,
                }
            }),
            Err(e) => Err(CommandError::ErrorReply {
                name: name.into(),
                message: e.payload().try_to_string().unwrap_or_default().to_string(),
            }),
        },
        Err(_) if t0.elapsed() < timeout.mul_f64(0.9) => {
            Err(CommandError::Gone { name: name.into() })
        }
        Err(_) => Err(CommandError::NoReply {
            name: name.into(),
            timeout_s: timeout.as_secs_f64(),
        }),
    }
}
