//! A hand as a zenoh peer (`hand-agent run`): the hand's backends (simulated, the servo
//! emulator, a real serial bus), its static checks (a procedure that does not load, a move
//! outside the hand's limits), and its control thread, served by the shared runtime's
//! [`agent_runtime::peer::serve`] (commands, state, events, liveliness, deadman, watchdog).

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use agent_runtime::peer::PeerSpec;
use agent_runtime::supervisor;
use agent_runtime::wire::HandWire;
use protocol::{self, Command};
use tasks::config::BackendKind;
use tasks::object::Library;
use tasks::HandConfig;

pub use super::actor::FaultInjection;
use super::actor::{ActorConfig, Built};
use super::{actor, prepare};
use crate::backend;
use crate::clock::{PacedClock, SimClock};
use crate::control::Hand;
use crate::emulator::EmulatorThread;
use crate::sim::MemoryLink;
pub use agent_runtime::net::ZenohOptions;
pub use agent_runtime::peer::clock_s;
use feetech::FeetechBus;

/// Which hardware the agent drives: the deployment file's own type (one backend type for the
/// file and the agent).
pub use protocol::deploy::BackendSpec as Backend;

#[derive(Debug, Clone)]
pub struct AgentOptions {
    pub hand_file: PathBuf,
    /// Folder with procedures/ and objects/.
    pub config_dir: PathBuf,
    pub backend: Backend,
    pub time_scale: f64,
    pub zenoh: ZenohOptions,
    pub home_on_start: bool,
    /// If set, commands must carry this token; others are dropped and logged.
    pub token: Option<protocol::secret::Secret>,
    /// Stop (grasps kept) this long after the served run's last heartbeat.
    pub deadman_ms: u64,
    /// For tests of the supervision: a fault injected into the control thread.
    pub inject: Option<FaultInjection>,
    /// Where the e-stop latch is kept across a restart (none: in memory only).
    pub state_dir: Option<PathBuf>,
}

fn build_hand(opts: &AgentOptions, cfg: &HandConfig) -> Result<Built, actor::EndError> {
    let cal = backend::calibration(cfg)?;
    Ok(match &opts.backend {
        Backend::Sim => {
            let bank = Arc::new(Mutex::new(backend::sim_bank(cfg, cal.as_ref())));
            let sim = SimClock::new();
            let b = &cfg.spec.bus;
            let bus = FeetechBus::new(
                MemoryLink::new(bank.clone(), sim.clone()),
                Duration::from_millis(b.timeout_ms),
                b.retries,
            );
            let hand = Hand::connect(
                cfg.spec.clone(),
                cal,
                Box::new(bus) as Box<dyn feetech::ServoBus>,
                Box::new(PacedClock::new(sim, opts.time_scale)) as Box<dyn crate::clock::Clock>,
                BackendKind::Simulated,
            )?;
            (hand, Some(bank), Box::new(()))
        }
        Backend::Pty => {
            let link = std::env::temp_dir().join(format!(
                "hand-{}-{}.pty",
                cfg.spec.name,
                std::process::id()
            ));
            let emu = EmulatorThread::spawn(&link, backend::sim_bank(cfg, cal.as_ref()))?;
            let hand = backend::connect_serial(cfg, &link, BackendKind::Emulated)?;
            let bank = emu.bank.clone();
            (hand, Some(bank), Box::new(emu))
        }
        Backend::Serial(port) => (
            backend::connect_serial(cfg, port, BackendKind::Hardware)?,
            None,
            Box::new(()),
        ),
    })
}

/// Why the agent could not start or stopped serving.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Config(#[from] tasks::ConfigError),
    #[error(transparent)]
    Latch(#[from] agent_runtime::latch::LatchError),
    #[error(transparent)]
    Peer(#[from] agent_runtime::peer::AgentError),
}

/// Refuses what cannot run before it reaches the hand (nothing changes).
/// The hand's own checks of a command before its control thread sees it: a procedure request
/// against the hand and the library, a move against the joint's limits.
pub fn static_check(cfg: &HandConfig, lib: &Library, cmd: &Command) -> Option<String> {
    match cmd {
        Command::RunProcedure(req) => prepare(cfg, lib, req).err().map(|e| e.to_string()),
        Command::Move {
            joint,
            target_mm,
            speed_mm_s,
            effort,
            ..
        } => cfg
            .spec
            .check_move(*joint, *target_mm, *speed_mm_s, *effort)
            .err()
            .map(|e| e.to_string()),
        _ => None,
    }
}

/// Runs the agent until `shutdown` resolves. Refuses to start if another agent serves the hand.
/// Returns an error (the process exits non-zero) if the control thread cannot go on.
pub async fn run_agent(
    opts: AgentOptions,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), RunError> {
    let cfg = HandConfig::load(&opts.hand_file)?;
    let lib = Library::load(&opts.config_dir, &cfg.spec)?;
    let fingerprint = tasks::fingerprint::fingerprint(&opts.config_dir, &opts.hand_file)?;
    let name = cfg.spec.name.clone();
    let (latch_file, latched) =
        agent_runtime::latch::at_start(opts.state_dir.as_deref(), "hand", &name)?;
    let spec = PeerSpec::<HandWire> {
        latch_file,
        name: name.clone(),
        zenoh: opts.zenoh.clone(),
        token: opts.token.clone(),
        fingerprint,
        info: protocol::AgentInfo {
            software: format!("hand-agent {}", env!("CARGO_PKG_VERSION")),
            backend: match &opts.backend {
                Backend::Sim => "sim".into(),
                Backend::Pty => "pty".into(),
                Backend::Serial(p) => format!("serial:{}", p.display()),
            },
        },
        initial: super::initial_state(&name),
        check: {
            let (cfg, lib) = (cfg.clone(), lib.clone());
            Box::new(move |c: &Command| static_check(&cfg, &lib, c))
        },
    };
    let wall0 = Instant::now();
    let ac = ActorConfig {
        cfg: cfg.clone(),
        lib,
        settings: supervisor::Settings {
            latched,
            ..supervisor::Settings::new(
                "hand",
                name.clone(),
                Duration::from_millis(opts.deadman_ms),
            )
        },
        home_on_start: opts.home_on_start,
        inject: opts.inject,
        wall: Box::new(move || wall0.elapsed()),
    };
    let start = move |mailbox, out| {
        std::thread::Builder::new()
            .name(format!("hand-{name}"))
            .spawn(move || {
                // A real hand's control tick is light and must be on time: real-time priority
                // where allowed. A simulated one does the simulation's work in its tick, which
                // at real-time priority could starve the computer: only a lower nice value.
                let fifo = matches!(opts.backend, Backend::Serial(_)).then_some(20);
                let prio = agent_runtime::heartbeat::raise_priority(fifo, -5);
                tracing::info!("the control thread runs at {prio}");
                actor::run(ac, mailbox, out, || build_hand(&opts, &cfg))
            })
            .map(|_| ())
    };
    Ok(agent_runtime::peer::serve(spec, start, shutdown).await?)
}
