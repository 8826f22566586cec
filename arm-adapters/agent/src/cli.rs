//! `arm-agent run`: the arm agent's command line (the `arm-agent` binary's `run`, and the
//! orchestrator's own `arm-agent run`, so a demo needs no second binary).

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::ValueEnum;

use crate::peer::{ArmAgentOptions, Backend};

#[derive(Clone, Copy, ValueEnum)]
pub enum ArmBackendArg {
    /// The simulated arm, paced by --time-scale.
    Sim,
}

/// `run`'s arguments.
#[derive(clap::Args, Clone)]
pub struct RunArgs {
    /// The arm's name (an arm of the embodiment).
    #[arg(long, value_parser = tasks::name::arg)]
    pub arm: String,
    /// Embodiment file (the arm's kinematics, limits and home).
    #[arg(long)]
    pub embodiment: PathBuf,
    /// Folder with hands/ (the hand agents the embodiment names).
    #[arg(long)]
    pub config_dir: PathBuf,
    #[arg(long, value_enum, default_value = "sim")]
    pub backend: ArmBackendArg,
    /// Simulated arm time per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// Zenoh mode: peer (default) or client (of a router).
    #[arg(long, default_value = "peer")]
    pub mode: String,
    /// Zenoh endpoints to listen on (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Stop where the arm is this long after the served run's last heartbeat.
    #[arg(long, default_value_t = tasks::deploy::DEFAULT_DEADMAN_MS)]
    pub deadman_ms: u64,
}

/// Serves the arm until SIGINT or SIGTERM; an agent that cannot go on is an error. The token
/// comes from CARTESIAN_TOKEN (never a flag: every user of the computer can read a command line).
pub fn run(a: RunArgs) -> Result<()> {
    if !(a.time_scale.is_finite() && (0.01..=1000.0).contains(&a.time_scale)) {
        bail!(
            "--time-scale {}: must be between 0.01 and 1000",
            a.time_scale
        );
    }
    let opts = ArmAgentOptions {
        embodiment_file: a.embodiment,
        config_dir: a.config_dir,
        arm: a.arm,
        backend: match a.backend {
            ArmBackendArg::Sim => Backend::Sim,
        },
        time_scale: a.time_scale,
        zenoh: agent_runtime::net::ZenohOptions {
            mode: a.mode,
            listen: a.listen,
            connect: a.connect,
            ..Default::default()
        },
        token: std::env::var(tasks::deploy::TOKEN_ENV)
            .ok()
            .filter(|t| !t.is_empty())
            .map(tasks::secret::Secret::new),
        deadman_ms: a.deadman_ms,
    };
    let rt = agent_runtime::process::runtime()?;
    rt.block_on(crate::peer::run_agent(
        opts,
        agent_runtime::process::signalled(),
    ))?;
    Ok(())
}
