//! What every agent process takes from its command line and its deployment, the same for a
//! hand and an arm: the zenoh flags ([`ZenohArgs`]), and [`AgentSettings`] (session, time
//! scale, deadman, token), from the flags and then, with `--deployment`, from the deployment's
//! entry for the agent's role (a listen flag still wins; a token from the environment wins).

use protocol::deploy::{Deployment, Role};
use protocol::secret::Secret;

use crate::net::ZenohOptions;

/// How an agent's zenoh session joins the cell.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ZenohMode {
    /// A peer: it listens and connects to the endpoints given.
    #[default]
    Peer,
    /// A client of a router (`--connect` names the router).
    Client,
}

impl ZenohMode {
    /// zenoh's word for it.
    pub fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
        }
    }
}

/// The zenoh flags of an agent's `run`.
#[derive(clap::Args, Clone, Debug)]
pub struct ZenohArgs {
    /// Zenoh mode.
    #[arg(long, value_enum, default_value_t = ZenohMode::Peer)]
    pub mode: ZenohMode,
    /// Zenoh endpoints to listen on (repeatable), e.g. tcp/127.0.0.1:7451.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Enable multicast scouting (off by default: endpoints are explicit).
    #[arg(long)]
    pub multicast: bool,
}

/// Why the settings are refused.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    #[error("--time-scale {0}: must be between 0.01 and 1000")]
    TimeScale(f64),
    #[error(transparent)]
    Config(#[from] tasks::config::ConfigError),
}

/// An agent's session and timing.
#[derive(Debug, Clone)]
pub struct AgentSettings {
    pub zenoh: ZenohOptions,
    pub time_scale: f64,
    pub deadman_ms: u64,
    /// Commands must carry it: from CARTESIAN_TOKEN, else the deployment's (never a flag:
    /// every user of the computer can read a command line).
    pub token: Option<Secret>,
}

impl AgentSettings {
    /// From the flags alone.
    pub fn from_flags(
        z: &ZenohArgs,
        time_scale: f64,
        deadman_ms: Option<u64>,
    ) -> Result<AgentSettings, SettingsError> {
        if !(time_scale.is_finite() && (0.01..=1000.0).contains(&time_scale)) {
            return Err(SettingsError::TimeScale(time_scale));
        }
        Ok(AgentSettings {
            zenoh: ZenohOptions {
                mode: z.mode.as_str().into(),
                listen: z.listen.clone(),
                connect: z.connect.clone(),
                multicast: z.multicast,
                ..Default::default()
            },
            time_scale,
            deadman_ms: deadman_ms.unwrap_or(protocol::deploy::DEFAULT_DEADMAN_MS),
            token: std::env::var(protocol::deploy::TOKEN_ENV)
                .ok()
                .filter(|t| !t.is_empty())
                .map(Secret::new),
        })
    }

    /// The deployment's settings for `role` over these: its session (certificates checked),
    /// time scale, deadman (unless `deadman_flag`) and token (unless one came from the
    /// environment); a listen flag is kept. Its warnings are logged.
    pub fn with_deployment(
        self,
        dep: &Deployment,
        role: &Role,
        deadman_flag: Option<u64>,
    ) -> Result<AgentSettings, SettingsError> {
        let mut zenoh = crate::net::options_for(dep, role)?;
        if !self.zenoh.listen.is_empty() {
            zenoh.listen = self.zenoh.listen;
        }
        for w in &dep.warnings {
            tracing::warn!("{w}");
        }
        Ok(AgentSettings {
            zenoh,
            time_scale: dep.time_scale,
            deadman_ms: deadman_flag.unwrap_or(dep.deadman_ms),
            token: self.token.or_else(|| dep.token.clone()),
        })
    }
}
