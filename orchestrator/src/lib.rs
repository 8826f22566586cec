//! `orchestrator`: the task DAG over hand agents and arms.
//!
//! - [`plan`]: protocol files as a petgraph DAG (`raw`: the file as serde reads it, and each
//!   node's kind; `resolve`: a node's names looked up and its fields checked, what it holds;
//!   `validate`: the DAG checked (acyclic, resources), deadlines, the timeline and critical
//!   path, the sweep; `predict`: a local simulation of every hand node and the world's checks;
//!   `route`: an arm move around the fixed world, straight when clear, else a searched path;
//!   `sweep`: the predicted arm motions swept for collisions before anything moves);
//! - [`scheduler`]: the run's pure state machine (dispatch, retries, deadlines, loss, pause,
//!   resume, abort, e-stop, freeze, record failure, the agents' check at the end), the one
//!   copy of each node's status; [`verdict`]: a node's end from its agent's events;
//! - [`exec`]: the I/O around it: zenoh commands, events, the run's heartbeat (the agents'
//!   deadman), run control and e-stop subscriptions, node tasks and their deadlines;
//! - [`deploy`]: deployment files (zenoh endpoints, agents, time scale, router, TLS, access control);
//! - [`certs`]: `orchestrator certs`, a CA and one certificate per role (rcgen);
//! - [`seqs`]: which agent events the record has, and the gaps to fetch from agents' logs;
//! - [`fill`]: the I/O that keeps the record complete (events checked in, gaps fetched);
//! - [`clocks`]: each agent's clock offset from command round trips (one time base);
//! - [`status`]: the run's status board, published whole on `…/orchestrator/<run>/status`;
//! - [`record`]: the run record (`runs/<id>/events.jsonl`, `summary.json`, `snapshot/`), its
//!   hash chain and durability; [`runs`]: verifying, listing and pruning run directories;
//! - [`mcap`]: `runs/<id>/run.mcap`, the record as MCAP channels with JSON Schemas;
//! - [`foxglove`]: the cell's frames and bodies as Foxglove's FrameTransforms and SceneUpdate
//!   (the 3D panel and run.mcap); [`cell`]: the run's cell geometry and poses, published;
//! - [`report`]: `runs/<id>/report.html` from the record (Gantt, joint plots, verdicts);
//! - [`view`]: the live web page of a run (axum, Server-Sent Events), live or replayed.
//!
//! The binary's `cli/` holds the subcommands, the one-command demo (the agent processes and the
//! orchestrator on loopback) and the fault and load campaigns.

// No `unsafe` in the library: the binary's demo (signals to its children) is the only place.
#![forbid(unsafe_code)]

pub mod arms;
pub mod cell;
pub mod certs;
pub mod clocks;
pub mod control;
pub mod deploy;
pub mod exec;
pub mod fill;
pub mod foxglove;
pub mod gate;
pub mod mcap;
pub mod plan;
pub mod record;
pub mod report;
pub mod runs;
pub mod scheduler;
pub mod seqs;
pub mod status;
pub mod verdict;
pub mod view;
