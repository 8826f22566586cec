//! `arm-agent run`: the arm agent's command line (the `arm-agent` binary's `run`, and the
//! orchestrator's own `arm-agent run`, so a demo needs no second binary).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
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
    /// Embodiment file (the arm's kinematics, limits and home); default: the deployment's entry
    /// for this arm.
    #[arg(long)]
    pub embodiment: Option<PathBuf>,
    /// Deployment file: this arm's embodiment, backend and listen endpoints, the zenoh mode and
    /// certificates, time scale, deadman and token (its `token_file`).
    #[arg(long)]
    pub deployment: Option<PathBuf>,
    /// Folder with hands/ (the hand agents the embodiment names) and what the deployment's
    /// paths are relative to.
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
    /// Stop where the arm is this long after the served run's last heartbeat (overrides the
    /// deployment's `deadman_ms`; default 300).
    #[arg(long)]
    pub deadman_ms: Option<u64>,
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
    let mut opts = ArmAgentOptions {
        embodiment_file: a.embodiment.clone().unwrap_or_default(),
        config_dir: a.config_dir.clone(),
        arm: a.arm.clone(),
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
        deadman_ms: a.deadman_ms.unwrap_or(tasks::deploy::DEFAULT_DEADMAN_MS),
    };
    match &a.deployment {
        Some(d) => {
            let dep = tasks::deploy::Deployment::load(d, &a.config_dir)?;
            let e = dep.arm(&a.arm).with_context(|| {
                format!("{}: no [[arms]] entry for arm `{}`", d.display(), a.arm)
            })?;
            if a.embodiment.is_none() {
                opts.embodiment_file = e.embodiment.clone();
            }
            opts.backend = match e.backend {
                tasks::deploy::ArmBackendSpec::Sim => Backend::Sim,
            };
            let mut z =
                agent_runtime::net::options_for(&dep, &tasks::deploy::Role::Arm(a.arm.clone()))?;
            if !opts.zenoh.listen.is_empty() {
                z.listen = opts.zenoh.listen.clone();
            }
            opts.zenoh = z;
            opts.time_scale = dep.time_scale;
            if a.deadman_ms.is_none() {
                opts.deadman_ms = dep.deadman_ms;
            }
            for w in &dep.warnings {
                tracing::warn!("{w}");
            }
            if opts.token.is_none() {
                opts.token = dep.token.clone();
            }
        }
        None if a.embodiment.is_none() => bail!("give --embodiment or --deployment"),
        None => {}
    }
    let rt = agent_runtime::process::runtime()?;
    rt.block_on(crate::peer::run_agent(
        opts,
        agent_runtime::process::signalled(),
    ))?;
    Ok(())
}
