//! An arm as a zenoh peer (`arm-agent run`): its embodiment, its backend, its static check (a
//! trajectory out of the arm's limits is refused in the reply, naming the waypoint and joint),
//! and its control thread, served by the shared runtime's [`agent_runtime::peer::serve`].

use std::path::PathBuf;
use std::time::{Duration, Instant};

use agent_runtime::net::ZenohOptions;
use agent_runtime::peer::PeerSpec;
use agent_runtime::supervisor::Settings;
use agent_runtime::wire::ArmWire;
use arm_adapters::trajectory::Motion;
use arm_adapters::{Arm, Embodiment};
use protocol::arm::ArmCommand;
use protocol::AgentInfo;

use agent_runtime::actor::{Mailbox, Out};
use protocol::arm::ArmState;

use crate::actor::{self, ArmControl};
use crate::backend::{ArmBackend, SimArm};

/// The most waypoints one trajectory may have (a planned move has 100 per second).
pub const MAX_WAYPOINTS: usize = 100_000;

/// Which arm the agent drives: the deployment file's own type (one backend type for the file
/// and the agent).
pub use protocol::deploy::ArmBackendSpec as Backend;

#[derive(Debug, Clone)]
pub struct ArmAgentOptions {
    pub embodiment_file: PathBuf,
    /// The config folder whose hands/ the embodiment names.
    pub config_dir: PathBuf,
    pub arm: String,
    pub backend: Backend,
    pub time_scale: f64,
    pub zenoh: ZenohOptions,
    /// If set, commands must carry this token; others are dropped and logged.
    pub token: Option<protocol::secret::Secret>,
    /// Stop where the arm is this long after the served run's last heartbeat.
    pub deadman_ms: u64,
    /// Where the e-stop latch is kept across a restart (none: in memory only).
    pub state_dir: Option<PathBuf>,
}

/// Why the agent cannot start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(transparent)]
    Config(#[from] tasks::config::ConfigError),
    #[error("{file}: no arm `{arm}` (the embodiment has: {have})")]
    NoArm {
        file: String,
        arm: String,
        have: String,
    },
    #[error(transparent)]
    Agent(#[from] agent_runtime::peer::AgentError),
    #[error(transparent)]
    Franka(#[from] crate::franka::ConnectError),
    #[error(transparent)]
    Latch(#[from] agent_runtime::latch::LatchError),
    #[error("a franka arm moves in real time: the time scale must be 1, not {0}")]
    Scaled(f64),
}

/// Refuses a command that cannot run on `arm`, naming the field.
pub fn static_check(arm: &Arm, c: &ArmCommand) -> Option<String> {
    let ArmCommand::Follow { trajectory } = c else {
        return None;
    };
    if trajectory.waypoints.len() > MAX_WAYPOINTS {
        return Some(format!(
            "trajectory.waypoints: {} waypoints, at most {MAX_WAYPOINTS}",
            trajectory.waypoints.len()
        ));
    }
    trajectory
        .check(&arm.chain.joints)
        .err()
        .map(|e| format!("refused: arm `{}`: trajectory.{e}", arm.name))
}

/// Loads the embodiment and finds the arm.
pub fn load_arm(opts: &ArmAgentOptions) -> Result<Arm, StartError> {
    let hands: Vec<String> = tasks::HandConfig::load_all(&opts.config_dir)?
        .into_keys()
        .collect();
    let emb = Embodiment::load(&opts.embodiment_file, &hands)?;
    emb.arm(&opts.arm)
        .cloned()
        .ok_or_else(|| StartError::NoArm {
            file: opts.embodiment_file.display().to_string(),
            arm: opts.arm.clone(),
            have: emb
                .arms
                .iter()
                .map(|a| a.name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        })
}

/// An agent ready to serve: its zenoh side and how to start its control thread.
pub struct Prepared {
    pub spec: PeerSpec<ArmWire>,
    pub start: StartControl,
}

/// Starts the control thread, given its mailbox and its output.
pub type StartControl = Box<
    dyn FnOnce(
            Mailbox<ArmCommand, ArmState>,
            std::sync::mpsc::Sender<Out<ArmState>>,
        ) -> std::io::Result<()>
        + Send,
>;

/// Loads the arm and builds its backend, spec and control thread.
pub fn prepare(opts: &ArmAgentOptions) -> Result<Prepared, StartError> {
    let arm = load_arm(opts)?;
    let mut fingerprint = std::collections::BTreeMap::new();
    fingerprint.insert(
        tasks::fingerprint::EMBODIMENT.to_string(),
        tasks::fingerprint::hash(&opts.embodiment_file)?,
    );
    let backend: Box<dyn ArmBackend> = match &opts.backend {
        Backend::Sim => Box::new(SimArm::new(arm.home.clone())),
        Backend::Franka(spec) => {
            if opts.time_scale != 1.0 {
                return Err(StartError::Scaled(opts.time_scale));
            }
            Box::new(crate::franka::FrankaArm::connect(spec, &arm.chain.joints)?)
        }
    };
    let (latch_file, latched) =
        agent_runtime::latch::at_start(opts.state_dir.as_deref(), "arm", &arm.name)?;
    let spec = PeerSpec::<ArmWire> {
        latch_file,
        name: arm.name.clone(),
        zenoh: opts.zenoh.clone(),
        token: opts.token.clone(),
        fingerprint,
        info: AgentInfo {
            software: format!("arm-agent {}", env!("CARGO_PKG_VERSION")),
            backend: backend.describe(),
        },
        initial: actor::initial_state(&arm.name, arm.chain.dof()),
        check: {
            let arm = arm.clone();
            Box::new(move |c: &ArmCommand| static_check(&arm, c))
        },
    };
    let settings = Settings {
        latched,
        ..Settings::new(
            "arm",
            arm.name.clone(),
            Duration::from_millis(opts.deadman_ms),
        )
    };
    let scale = opts.time_scale;
    let name = arm.name.clone();
    let start: StartControl = Box::new(move |mailbox, out| {
        let wall0 = Instant::now();
        let control = ArmControl::new(
            arm,
            settings,
            backend,
            mailbox,
            out.clone(),
            Box::new(move || wall0.elapsed()),
            Box::new(move || wall0.elapsed().as_secs_f64() * scale),
        );
        std::thread::Builder::new()
            .name(format!("arm-{name}"))
            .spawn(move || {
                let prio = agent_runtime::heartbeat::raise_priority(None, -5);
                tracing::info!("the arm's control thread runs at {prio}");
                actor::run(control, out)
            })
            .map(|_| ())
    });
    Ok(Prepared { spec, start })
}

/// Runs the agent on a session of its own until `shutdown` resolves. Refuses to start if
/// another agent serves the arm; an error (the process exits non-zero) if the control thread
/// cannot go on.
pub async fn run_agent(
    opts: ArmAgentOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), StartError> {
    let p = prepare(&opts)?;
    Ok(agent_runtime::peer::serve(p.spec, p.start, shutdown).await?)
}

/// Runs the agent on an existing session (a simulated arm served inside the orchestrator's
/// process when the deployment names no arm agents), until `shutdown` resolves.
pub async fn run_on(
    session: &zenoh::Session,
    opts: ArmAgentOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), StartError> {
    let p = prepare(&opts)?;
    Ok(agent_runtime::peer::serve_on(session, p.spec, p.start, shutdown, false).await?)
}
