//! `orchestrator`: the task DAG over hand agents and arms.
//!
//! - [`dag`]: protocol files as a petgraph DAG, validated (acyclic, resources, reachability,
//!   parameters, a local simulation of every hand node) with a predicted timeline and critical path;
//! - [`exec`]: dispatching ready nodes concurrently over zenoh, tracking them from events, aborting
//!   to a safe hold on a failure or a lost agent;
//! - [`deploy`]: deployment files (zenoh endpoints, agents, time scale);
//! - [`record`]: the run record (`runs/<id>/events.jsonl`, `summary.json`);
//! - [`demo`]: the one-command demo (two agent processes and the orchestrator on loopback).

pub mod dag;
pub mod demo;
pub mod deploy;
pub mod exec;
pub mod record;
