//! `run`: the hand agent's command line (the `hand-agent` binary's `run`, and the
//! orchestrator's own `hand-agent run`, so a demo needs no second binary): its arguments, a
//! deployment's entry for the hand, the token from the environment or the deployment, then
//! [`super::run_agent`] until SIGINT or SIGTERM.

use std::path::PathBuf;

use clap::ValueEnum;
use tasks::HandConfig;

/// Why `run` could not start the agent, or why it stopped.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// Flags that do not go together.
    #[error("{0}")]
    Usage(&'static str),
    #[error(transparent)]
    Settings(#[from] agent_runtime::settings::SettingsError),
    #[error(transparent)]
    Config(#[from] tasks::ConfigError),
    #[error("{file}: no agent for hand `{hand}`")]
    NoAgent { file: String, hand: String },
    #[error("{file}: this config is hand `{found}`, not `{hand}`")]
    WrongHand {
        file: String,
        found: String,
        hand: String,
    },
    #[error("cannot start the async runtime: {0}")]
    Runtime(#[source] std::io::Error),
    #[error(transparent)]
    Run(#[from] super::RunError),
}

#[derive(Clone, Copy, ValueEnum)]
pub enum AgentBackend {
    /// In-memory simulated hand, paced by --time-scale.
    Sim,
    /// The servo emulator on a real pseudo-terminal (wall clock).
    Pty,
    /// A real hand on --port.
    Serial,
}

/// `run`'s arguments.
#[derive(clap::Args, Clone)]
pub struct RunArgs {
    /// The hand's name (must be the config's `name`).
    #[arg(long, value_parser = tasks::name::arg)]
    pub hand: String,
    /// Hand config file (default: the deployment's entry for this hand).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Deployment file: this hand's config, backend and listen endpoints, the zenoh mode,
    /// scouting, time scale and token (its `token_file`). Commands must carry the token;
    /// the CARTESIAN_TOKEN environment variable sets it with or without a deployment (a
    /// token is never a flag: every user of the computer can read a command line).
    #[arg(long)]
    pub deployment: Option<PathBuf>,
    /// Folder with procedures/ and objects/.
    ///
    /// Default: the folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else
    /// the checkout the binary was built from (the first of these that has hands/).
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(crate::DEFAULT_CONFIG_DIR), hide_default_value = true)]
    pub config_dir: PathBuf,
    /// Where the hand is (a deployment's entry for the hand overrides it).
    #[arg(long, value_enum, default_value = "sim")]
    pub backend: AgentBackend,
    /// Serial device for `--backend serial`.
    #[arg(long)]
    pub port: Option<PathBuf>,
    /// Simulated hand time per wall second (sim backend).
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    #[command(flatten)]
    pub zenoh: agent_runtime::settings::ZenohArgs,
    /// Trust the calibration instead of homing at start.
    #[arg(long)]
    pub no_home: bool,
    /// Stop (grasps kept) this long after the served run's last heartbeat (overrides the
    /// deployment's `deadman_ms`; default 300).
    #[arg(long)]
    pub deadman_ms: Option<u64>,
    /// Folder where the agent keeps its e-stop latch across a restart (`hand-<name>.estop`):
    /// an agent restarted after an e-stop starts latched until a reset. Without it the latch
    /// lives in the process only.
    #[arg(long)]
    pub state_dir: Option<PathBuf>,
    /// Test hook: inject a fault into the control thread (panic-in-job, panic-always,
    /// hang-in-job) to exercise its supervision. Never use it on a real hand.
    #[arg(long, hide = true)]
    pub inject_fault: Option<super::FaultInjection>,
}

/// Serves the hand until SIGINT or SIGTERM; an agent that cannot go on is an error.
pub fn run(a: RunArgs) -> Result<(), StartError> {
    let RunArgs {
        hand,
        config,
        deployment,
        config_dir,
        backend,
        port,
        time_scale,
        zenoh,
        no_home,
        deadman_ms,
        inject_fault,
        state_dir,
    } = a;

    let mut settings =
        agent_runtime::settings::AgentSettings::from_flags(&zenoh, time_scale, deadman_ms)?;
    let mut hand_file = config.clone().unwrap_or_default();
    let mut backend = match (backend, port) {
        (AgentBackend::Sim, _) => crate::agent::Backend::Sim,
        (AgentBackend::Pty, _) => crate::agent::Backend::Pty,
        (AgentBackend::Serial, Some(p)) => crate::agent::Backend::Serial(p),
        (AgentBackend::Serial, None) => {
            return Err(StartError::Usage("--backend serial needs --port"))
        }
    };
    if let Some(d) = deployment {
        let dep = protocol::deploy::Deployment::load(&d, &config_dir)?;
        let e = dep.agent(&hand).ok_or_else(|| StartError::NoAgent {
            file: d.display().to_string(),
            hand: hand.clone(),
        })?;
        if config.is_none() {
            hand_file = e.config.clone();
        }
        backend = e.backend.clone();
        settings = settings.with_deployment(
            &dep,
            &protocol::deploy::Role::Agent(hand.clone()),
            deadman_ms,
        )?;
    } else if config.is_none() {
        return Err(StartError::Usage("give --config or --deployment"));
    }
    let opts = crate::agent::AgentOptions {
        hand_file,
        config_dir,
        backend,
        time_scale: settings.time_scale,
        zenoh: settings.zenoh,
        home_on_start: !no_home,
        token: settings.token,
        deadman_ms: settings.deadman_ms,
        inject: inject_fault,
        state_dir,
    };
    serve(&hand, opts)
}

/// Serves the hand on its own runtime until SIGINT or SIGTERM.
fn serve(hand: &str, opts: super::AgentOptions) -> Result<(), StartError> {
    let cfg = HandConfig::load(&opts.hand_file)?;
    if cfg.spec.name != hand {
        return Err(StartError::WrongHand {
            file: opts.hand_file.display().to_string(),
            found: cfg.spec.name,
            hand: hand.to_string(),
        });
    }
    // The runtime at nice −5 where the system allows, made before any other thread: every
    // thread of the agent inherits it; the control and heartbeat threads raise themselves
    // further.
    let rt = agent_runtime::process::runtime().map_err(StartError::Runtime)?;
    Ok(rt.block_on(async {
        let shutdown = agent_runtime::process::signalled();
        super::run_agent(opts, shutdown).await
    })?)
}
