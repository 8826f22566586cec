//! Deployment files are parsed in `tasks::deploy` (the agents read them too); this module turns
//! one into the orchestrator's zenoh settings.

use hand_agent::agent::ZenohOptions;
pub use tasks::deploy::{AgentEntry, BackendSpec, Deployment};

/// The orchestrator's session settings from a deployment.
pub fn zenoh_options(d: &Deployment) -> ZenohOptions {
    ZenohOptions {
        mode: d.zenoh.mode.clone(),
        listen: d.zenoh.listen.clone(),
        connect: d.zenoh.connect.clone(),
        multicast: d.zenoh.multicast,
        lease_ms: d.lease_ms,
    }
}
