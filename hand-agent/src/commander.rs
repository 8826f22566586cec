//! What every process that commands hands shares (the orchestrator's runs and `hand-agent
//! setup`): one command to a hand with its reply ([`command`], the runtime's for a hand). A run's
//! heartbeat, the agents' deadman input, is `agent_runtime::heartbeat`'s, on a thread of its own.

use std::time::Duration;

pub use agent_runtime::client::CommandError;
use agent_runtime::wire::HandWire;
use protocol::{FromAgent, ToAgent};
use zenoh::Session;

/// Sends one command to a hand and returns its reply.
pub async fn command(
    session: &Session,
    hand: &str,
    msg: &ToAgent,
    timeout: Duration,
) -> Result<FromAgent, CommandError> {
    agent_runtime::client::command::<HandWire>(session, hand, msg, timeout).await
}
