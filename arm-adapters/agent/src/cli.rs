//! `arm-agent run`: the arm agent's command line (the `arm-agent` binary's `run`, and the
//! orchestrator's own `arm-agent run`, so a demo needs no second binary).

use std::path::PathBuf;

use protocol::deploy::ArmBackendSpec;

use crate::peer::{ArmAgentOptions, Backend};

/// What `run` or `check` could not do.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// Flags that do not go together.
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    Settings(#[from] agent_runtime::settings::SettingsError),
    #[error(transparent)]
    Config(#[from] tasks::ConfigError),
    #[error("{file}: {what} `{arm}`")]
    NoArm {
        file: String,
        what: &'static str,
        arm: String,
    },
    #[error("cannot start the async runtime: {0}")]
    Runtime(#[source] std::io::Error),
    #[error(transparent)]
    Start(#[from] crate::peer::StartError),
    #[error(transparent)]
    Connect(#[from] crate::franka::ConnectError),
}

/// `--backend`, `--fci` and `--realtime`, as in a deployment's `[[arms]]` entry.
#[derive(clap::Args, Clone)]
pub struct BackendArgs {
    /// `sim` (the simulated arm, paced by --time-scale) or `franka:<host>` (an FR3 or Panda
    /// over the FCI).
    #[arg(long)]
    pub backend: Option<String>,
    /// A franka backend's FCI version: 10 (FR3) or 5 (Panda); default: try 10, then 5.
    #[arg(long)]
    pub fci: Option<u16>,
    /// A franka backend's 1 kHz loop: `enforce` realtime priority (default, a real robot) or
    /// `ignore` it (a simulator).
    #[arg(long)]
    pub realtime: Option<String>,
}

impl BackendArgs {
    /// The backend the flags name (`None`: no `--backend`).
    pub fn spec(&self) -> Result<Option<ArmBackendSpec>, CliError> {
        if self.backend.is_none() && (self.fci.is_some() || self.realtime.is_some()) {
            return Err(CliError::Usage(
                "--fci and --realtime are for --backend franka:<host>".into(),
            ));
        }
        let Some(b) = &self.backend else {
            return Ok(None);
        };
        ArmBackendSpec::parse(Some(b), self.fci, self.realtime.as_deref())
            .map(Some)
            .map_err(|(field, why)| CliError::Usage(format!("--{field}: {why}")))
    }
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
    /// Overrides the deployment's backend (default: sim).
    #[command(flatten)]
    pub backend: BackendArgs,
    /// Simulated arm time per wall second.
    #[arg(long, default_value_t = 1.0)]
    pub time_scale: f64,
    #[command(flatten)]
    pub zenoh: agent_runtime::settings::ZenohArgs,
    /// Stop where the arm is this long after the served run's last heartbeat (overrides the
    /// deployment's `deadman_ms`; default 300).
    #[arg(long)]
    pub deadman_ms: Option<u64>,
    /// Folder where the agent keeps its e-stop latch across a restart (`arm-<name>.estop`): an
    /// agent restarted after an e-stop starts latched until a reset. Without it the latch lives
    /// in the process only.
    #[arg(long)]
    pub state_dir: Option<PathBuf>,
}

/// Serves the arm until SIGINT or SIGTERM; an agent that cannot go on is an error. The token
/// comes from CARTESIAN_TOKEN (never a flag: every user of the computer can read a command line).
pub fn run(a: RunArgs) -> Result<(), CliError> {
    let mut settings =
        agent_runtime::settings::AgentSettings::from_flags(&a.zenoh, a.time_scale, a.deadman_ms)?;
    let mut embodiment_file = a.embodiment.clone().unwrap_or_default();
    let flagged = a.backend.spec()?;
    let mut backend: Backend = flagged.clone().unwrap_or(ArmBackendSpec::Sim);
    match &a.deployment {
        Some(d) => {
            let dep = protocol::deploy::Deployment::load(d, &a.config_dir)?;
            let e = dep.arm(&a.arm).ok_or_else(|| CliError::NoArm {
                file: d.display().to_string(),
                what: "no [[arms]] entry for arm",
                arm: a.arm.clone(),
            })?;
            if a.embodiment.is_none() {
                embodiment_file = e.embodiment.clone();
            }
            if flagged.is_none() {
                backend = e.backend.clone();
            }
            settings = settings.with_deployment(
                &dep,
                &protocol::deploy::Role::Arm(a.arm.clone()),
                a.deadman_ms,
            )?;
        }
        None if a.embodiment.is_none() => {
            return Err(CliError::Usage("give --embodiment or --deployment".into()))
        }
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
        state_dir: a.state_dir,
    };
    let rt = agent_runtime::process::runtime().map_err(CliError::Runtime)?;
    rt.block_on(crate::peer::run_agent(
        opts,
        agent_runtime::process::signalled(),
    ))?;
    Ok(())
}

/// `check`'s arguments.
#[derive(clap::Args, Clone)]
pub struct CheckArgs {
    /// The robot: `franka:<host>`.
    #[command(flatten)]
    pub backend: BackendArgs,
    /// An embodiment file, to read the joints against its limits (with --arm).
    #[arg(long, requires = "arm")]
    pub embodiment: Option<PathBuf>,
    /// The arm of the embodiment.
    #[arg(long, value_parser = tasks::name::arg, requires = "embodiment")]
    pub arm: Option<String>,
    /// Folder with hands/ (the hand agents the embodiment names).
    #[arg(long, default_value = "config")]
    pub config_dir: PathBuf,
}

/// Connects, reads one state, prints what it found; Ok(false) when the arm cannot move now.
pub fn check(a: CheckArgs) -> Result<bool, CliError> {
    let spec = match a.backend.spec()? {
        Some(ArmBackendSpec::Franka(f)) => f,
        Some(ArmBackendSpec::Sim) | None => {
            return Err(CliError::Usage(
                "check needs --backend franka:<host> (the simulated arm has nothing to check)"
                    .into(),
            ))
        }
    };
    let arm = match (&a.embodiment, &a.arm) {
        (Some(file), Some(name)) => {
            let hands: Vec<String> = tasks::HandConfig::load_all(&a.config_dir)?
                .into_keys()
                .collect();
            let emb = arm_adapters::Embodiment::load(file, &hands)?;
            Some(emb.arm(name).cloned().ok_or_else(|| CliError::NoArm {
                file: file.display().to_string(),
                what: "no arm",
                arm: name.clone(),
            })?)
        }
        _ => None,
    };
    let report = crate::check::check(&spec, arm.as_ref())?;
    print!("{}", report.text);
    Ok(report.ready)
}
