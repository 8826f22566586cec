//! The argument groups the subcommands share (how to reach the cell, the live page, run
//! control), and where the binaries look for `config/` when no `--config-dir` is given.

use std::path::PathBuf;

use anyhow::{bail, Result};

pub(crate) const DEFAULT_CONFIG_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../config");

/// How to reach the cell: a deployment, or endpoints.
#[derive(clap::Args, Clone)]
pub(crate) struct NetArgs {
    /// Deployment file: the cell's agents, zenoh endpoints and certificates, time scale, deadman
    /// and token.
    #[arg(long)]
    pub(crate) deployment: Option<PathBuf>,
    /// Zenoh endpoints to connect to (repeatable; instead of a deployment).
    #[arg(long)]
    pub(crate) connect: Vec<String>,
    /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
    /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
    /// checkout the binary was built from (the first of these that has hands/).
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR), hide_default_value = true)]
    pub(crate) config_dir: PathBuf,
    /// Which of the deployment's roles (certificates) this process is (default: orchestrator;
    /// operator for `view`).
    #[arg(long, value_enum)]
    pub(crate) role: Option<CliRole>,
}

/// The deployment roles a command line may take.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum CliRole {
    /// The run's owner: it may command the agents.
    Orchestrator,
    /// An operator: it observes, and may pause, abort and e-stop.
    Operator,
}

impl CliRole {
    pub(crate) fn role(self) -> protocol::deploy::Role {
        match self {
            CliRole::Orchestrator => protocol::deploy::Role::Orchestrator,
            CliRole::Operator => protocol::deploy::Role::Operator,
        }
    }

    pub(crate) fn name(self) -> &'static str {
        match self {
            CliRole::Orchestrator => "orchestrator",
            CliRole::Operator => "operator",
        }
    }
}

/// The live view of a run.
#[derive(clap::Args, Clone)]
pub(crate) struct ServeArgs {
    /// Serve the live web page of this run on ADDR (e.g. 127.0.0.1:8080).
    #[arg(long, value_name = "ADDR")]
    pub(crate) serve: Option<String>,
    /// With --serve: enable the pause, resume, abort and e-stop buttons.
    #[arg(long, requires = "serve")]
    pub(crate) control: bool,
}

#[derive(clap::Args, Clone)]
pub(crate) struct RunControlArgs {
    /// The run id (printed when the run starts; also its record folder's name).
    #[arg(value_parser = tasks::name::arg)]
    pub(crate) run: String,
    /// Why, in words: said to the agents and written in the record.
    #[arg(long)]
    pub(crate) reason: Option<String>,
    #[command(flatten)]
    pub(crate) net: NetArgs,
}

impl NetArgs {
    /// The zenoh options and the token.
    pub(crate) fn resolve(
        &self,
    ) -> Result<(
        hand_agent::agent::ZenohOptions,
        Option<protocol::secret::Secret>,
    )> {
        self.resolve_as(CliRole::Orchestrator)
    }

    /// The zenoh options of this role, and the deployment's token (or CARTESIAN_TOKEN's, with
    /// --connect).
    pub(crate) fn resolve_as(
        &self,
        default_role: CliRole,
    ) -> Result<(
        hand_agent::agent::ZenohOptions,
        Option<protocol::secret::Secret>,
    )> {
        match &self.deployment {
            Some(d) => {
                let role = self.role.unwrap_or(default_role).role();
                let dep = orchestrator::deploy::Deployment::load(d, &self.config_dir)?;
                for w in &dep.warnings {
                    tracing::warn!("{w}");
                }
                Ok((agent_runtime::net::options_for(&dep, &role)?, dep.token))
            }
            None if self.connect.is_empty() => {
                bail!("give --deployment or --connect to reach the cell")
            }
            None => Ok((
                hand_agent::agent::ZenohOptions {
                    connect: self.connect.clone(),
                    ..Default::default()
                },
                std::env::var(protocol::deploy::TOKEN_ENV)
                    .ok()
                    .filter(|t| !t.is_empty())
                    .map(protocol::secret::Secret::new),
            )),
        }
    }
}
