//! The hand agent: one hand as a zenoh peer (`hand-agent run`), a body of the shared
//! [`agent_runtime`] (its supervisor, mailbox, event log and zenoh peer).
//!
//! - [`actor`]: the control thread, one actor: the hand, the runtime's core and the world, one
//!   mailbox in, state and events out, panics and errors ending in a hold at the servos;
//! - `peer` (feature `net`, on by default): the hand's backends and `run_agent`;
//! - [`run_cli`] (feature `net`): `run`'s command line, shared by both binaries.
//!
//! Without the `net` feature (the fuzz targets build so) nothing here links zenoh or tokio.

pub mod actor;
pub use agent_runtime::supervisor;

#[cfg(feature = "net")]
mod peer;
#[cfg(feature = "net")]
pub mod run_cli;
pub use crate::request::{execute_procedure, prepare, Done, ExecError, RequestError};
#[cfg(feature = "net")]
pub use peer::*;
pub use protocol::ProcedureRequest;

use protocol::{Activity, AgentState, VERSION};
use tasks::JOINT_COUNT;

/// The state before the first tick.
pub fn initial_state(hand: &str) -> AgentState {
    AgentState {
        version: VERSION,
        hand: hand.into(),
        t_s: 0.0,
        ticks: 0,
        ready: false,
        homed: false,
        q_mm: [0.0; JOINT_COUNT],
        speed_mm_s: [0.0; JOINT_COUNT],
        effort: [0; JOINT_COUNT],
        load: [0; JOINT_COUNT],
        contact: [false; JOINT_COUNT],
        disabled: [false; JOINT_COUNT],
        activity: Activity::Starting,
        command: None,
        run: None,
        reason: None,
        step: None,
        holding: None,
        loaded_jaws: vec![],
        grip: None,
        fault: None,
        heartbeat_age_ms: None,
        event_seq: 0,
        tick_jitter_ms: 0.0,
    }
}
