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
    #[command(flatten)]
    pub zenoh: agent_runtime::settings::ZenohArgs,
    /// Stop where the arm is this long after the served run's last heartbeat (overrides the
    /// deployment's `deadman_ms`; default 300).
    #[arg(long)]
    pub deadman_ms: Option<u64>,
}

/// Serves the arm until SIGINT or SIGTERM; an agent that cannot go on is an error. The token
/// comes from CARTESIAN_TOKEN (never a flag: every user of the computer can read a command line).
pub fn run(a: RunArgs) -> Result<()> {
    let mut settings =
        agent_runtime::settings::AgentSettings::from_flags(&a.zenoh, a.time_scale, a.deadman_ms)?;
    let mut embodiment_file = a.embodiment.clone().unwrap_or_default();
    let mut backend = match a.backend {
        ArmBackendArg::Sim => Backend::Sim,
    };
    match &a.deployment {
        Some(d) => {
            let dep = tasks::deploy::Deployment::load(d, &a.config_dir)?;
            let e = dep.arm(&a.arm).with_context(|| {
                format!("{}: no [[arms]] entry for arm `{}`", d.display(), a.arm)
            })?;
            if a.embodiment.is_none() {
                embodiment_file = e.embodiment.clone();
            }
            backend = match e.backend {
                tasks::deploy::ArmBackendSpec::Sim => Backend::Sim,
            };
            settings = settings.with_deployment(
                &dep,
                &tasks::deploy::Role::Arm(a.arm.clone()),
                a.deadman_ms,
            )?;
        }
        None if a.embodiment.is_none() => bail!("give --embodiment or --deployment"),
        None => {}
    }
    let opts = ArmAgentOptions {
        embodiment_file,
        config_dir: a.config_dir,
        arm: a.arm,
        backend,
        time_scale: settings.time_scale,
        zenoh: settings.zenoh,
        token: settings.token,
        deadman_ms: settings.deadman_ms,
    };
    let rt = agent_runtime::process::runtime()?;
    rt.block_on(crate::peer::run_agent(
        opts,
        agent_runtime::process::signalled(),
    ))?;
    Ok(())
}
