//! `run`: the hand agent's command line (the `hand-agent` binary's `run`, and the
//! orchestrator's own `hand-agent run`, so a demo needs no second binary): its arguments, a
//! deployment's entry for the hand, the token from the environment or the deployment, then
//! [`super::run_agent`] until SIGINT or SIGTERM.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::ValueEnum;
use tasks::HandConfig;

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
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(crate::DEFAULT_CONFIG_DIR))]
    pub config_dir: PathBuf,
    #[arg(long, value_enum, default_value = "sim")]
    pub backend: AgentBackend,
    /// Serial device for `--backend serial`.
    #[arg(long)]
    pub port: Option<PathBuf>,
    /// Simulated hand time per wall second (sim backend).
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    /// Zenoh mode: peer (default) or client (of a router).
    #[arg(long, default_value = "peer")]
    pub mode: String,
    /// Zenoh endpoints to listen on (repeatable), e.g. tcp/127.0.0.1:7451.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Enable multicast scouting (off by default: endpoints are explicit).
    #[arg(long)]
    pub multicast: bool,
    /// Trust the calibration instead of homing at start.
    #[arg(long)]
    pub no_home: bool,
    /// Stop (grasps kept) this long after the served run's last heartbeat (overrides the
    /// deployment's `deadman_ms`; default 300).
    #[arg(long)]
    pub deadman_ms: Option<u64>,
    /// Test hook: inject a fault into the control thread (panic-in-job, panic-always,
    /// hang-in-job) to exercise its supervision. Never use it on a real hand.
    #[arg(long, hide = true)]
    pub inject_fault: Option<super::FaultInjection>,
}

/// Serves the hand until SIGINT or SIGTERM; an agent that cannot go on is an error.
pub fn run(a: RunArgs) -> Result<()> {
    let RunArgs {
        hand,
        config,
        deployment,
        config_dir,
        backend,
        port,
        time_scale,
        mode,
        listen,
        connect,
        multicast,
        no_home,
        deadman_ms,
        inject_fault,
    } = a;

    let mut opts = crate::agent::AgentOptions {
        hand_file: config.clone().unwrap_or_default(),
        config_dir: config_dir.clone(),
        backend: match (backend, port) {
            (AgentBackend::Sim, _) => crate::agent::Backend::Sim,
            (AgentBackend::Pty, _) => crate::agent::Backend::Pty,
            (AgentBackend::Serial, Some(p)) => crate::agent::Backend::Serial(p),
            (AgentBackend::Serial, None) => bail!("--backend serial needs --port"),
        },
        time_scale,
        zenoh: crate::agent::ZenohOptions {
            mode,
            listen,
            connect,
            multicast,
            ..Default::default()
        },
        home_on_start: !no_home,
        token: std::env::var(tasks::deploy::TOKEN_ENV)
            .ok()
            .filter(|t| !t.is_empty())
            .map(tasks::secret::Secret::new),
        deadman_ms: deadman_ms.unwrap_or(tasks::deploy::DEFAULT_DEADMAN_MS),
        inject: inject_fault,
    };
    if !(time_scale.is_finite() && (0.01..=1000.0).contains(&time_scale)) {
        bail!("--time-scale {time_scale}: must be between 0.01 and 1000");
    }
    if let Some(d) = deployment {
        let dep = tasks::deploy::Deployment::load(&d, &config_dir)?;
        let e = dep
            .agent(&hand)
            .with_context(|| format!("{}: no agent for hand `{hand}`", d.display()))?;
        if config.is_none() {
            opts.hand_file = e.config.clone();
        }
        opts.backend = match &e.backend {
            tasks::deploy::BackendSpec::Sim => crate::agent::Backend::Sim,
            tasks::deploy::BackendSpec::Pty => crate::agent::Backend::Pty,
            tasks::deploy::BackendSpec::Serial(p) => crate::agent::Backend::Serial(p.clone()),
        };
        let mut z =
            agent_runtime::net::options_for(&dep, &tasks::deploy::Role::Agent(hand.clone()))?;
        if !opts.zenoh.listen.is_empty() {
            z.listen = opts.zenoh.listen.clone();
        }
        opts.zenoh = z;
        opts.time_scale = dep.time_scale;
        if deadman_ms.is_none() {
            opts.deadman_ms = dep.deadman_ms;
        }
        for w in &dep.warnings {
            tracing::warn!("{w}");
        }
        if opts.token.is_none() {
            opts.token = dep.token.clone();
        }
    } else if config.is_none() {
        bail!("give --config or --deployment");
    }
    serve(&hand, opts)
}

/// Serves the hand on its own runtime until SIGINT or SIGTERM.
fn serve(hand: &str, opts: super::AgentOptions) -> Result<()> {
    let cfg = HandConfig::load(&opts.hand_file)?;
    if cfg.spec.name != hand {
        bail!(
            "{}: this config is hand `{}`, not `{hand}`",
            opts.hand_file.display(),
            cfg.spec.name
        );
    }
    // The runtime at nice −5 where the system allows, made before any other thread: every
    // thread of the agent inherits it; the control and heartbeat threads raise themselves
    // further.
    let rt = agent_runtime::process::runtime()?;
    rt.block_on(async {
        let shutdown = agent_runtime::process::signalled();
        super::run_agent(opts, shutdown).await
    })
}
