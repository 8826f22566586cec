//! Deployment files are parsed in `protocol::deploy` (the agents read them too); this module turns
//! one into the orchestrator's zenoh settings.

use hand_agent::agent::ZenohOptions;
pub use protocol::deploy::{AgentEntry, BackendSpec, Deployment, Role};

/// The orchestrator's session settings from a deployment (its certificate checked).
pub fn zenoh_options(d: &Deployment) -> Result<ZenohOptions, tasks::config::ConfigError> {
    agent_runtime::net::options_for(d, &Role::Orchestrator)
}
