//! Deployment files (`config/deployments/*.toml`): how the processes of one robot find each
//! other (zenoh mode, endpoints, scouting), the robot's time scale (robot seconds per wall
//! second: 1 on real hardware, faster for simulated hands), an optional shared token commands
//! must carry, and per hand agent its config, backend and listen endpoints. Both the
//! orchestrator and `hand-agent run --deployment` read it, so one file describes a deployment
//! across several computers. Optional sections make it a secured deployment: `[router]` (every
//! process a zenoh client of one router), `[tls]` (mutual TLS, one certificate per role) and
//! `[acl]` (which roles may command hands and publish the e-stop). Errors name the file, line
//! and field; certificate files are checked ([`tls`]) before a session opens.

#[cfg(feature = "tls")]
pub mod tls;

use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Spanned;

use tasks::config::{read, ConfigError, Source};
#[cfg(feature = "tls")]
pub use tls::TlsError;

/// The three files one process needs for mutual TLS (checked by [`Deployment::tls_files`] with
/// the `tls` feature).
#[derive(Debug, Clone, PartialEq)]
pub struct TlsFiles {
    pub ca: PathBuf,
    pub cert: PathBuf,
    pub key: PathBuf,
}

/// Who a process is in a deployment. Its certificate's common name is [`Role::cn`], and the
/// access-control lists name roles by it.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Role {
    Router,
    Orchestrator,
    /// A person's tools: e-stop, pause, status.
    Operator,
    /// The agent of one hand.
    Agent(String),
    /// The agent of one arm.
    Arm(String),
}

impl Role {
    pub fn cn(&self) -> String {
        match self {
            Role::Router => "router".into(),
            Role::Orchestrator => "orchestrator".into(),
            Role::Operator => "operator".into(),
            Role::Agent(h) => format!("agent-{h}"),
            Role::Arm(a) => format!("arm-{a}"),
        }
    }
}

/// The router every process is a client of.
#[derive(Debug, Clone, PartialEq)]
pub struct RouterSpec {
    /// Where the router listens (on its own computer).
    pub listen: Vec<String>,
    /// What clients dial to reach it (defaults to `listen`).
    pub connect: Vec<String>,
}

/// Mutual TLS: one CA; each role's certificate `<certs>/<cn>.pem` and key `<certs>/<cn>-key.pem`.
#[derive(Debug, Clone, PartialEq)]
pub struct TlsSpec {
    pub ca: PathBuf,
    pub certs: PathBuf,
    /// Where `[tls]` is in the file, for errors found when the files are checked.
    at: (usize, usize),
}

/// Access control, enforced by zenoh on the router and on each agent. Subjects are roles.
#[derive(Debug, Clone, PartialEq)]
pub struct AclSpec {
    /// Roles that may command hands, declare run tokens and publish heartbeats.
    pub command: Vec<Role>,
    /// Roles that may publish the e-stop and run control.
    pub estop: Vec<Role>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ZenohSpec {
    /// "peer" or "client" (of a router).
    pub mode: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub multicast: bool,
}

/// Which hardware a hand agent drives (a deployment's `backend`, or `hand-agent run`'s flags).
#[derive(Debug, Clone, PartialEq)]
pub enum BackendSpec {
    /// In-memory simulated bus, paced to `time_scale` x real time.
    Sim,
    /// The servo emulator on a pseudo-terminal in the agent's process (wall clock).
    Pty,
    /// A real serial device.
    Serial(PathBuf),
}

#[derive(Debug, Clone, PartialEq)]
pub struct AgentEntry {
    pub hand: String,
    /// The hand config, resolved against the config folder.
    pub config: PathBuf,
    pub backend: BackendSpec,
    /// Where this agent listens (its computer's address).
    pub listen: Vec<String>,
}

/// Which arm an arm agent drives (a deployment's `backend`, or `arm-agent run`'s flags).
#[derive(Debug, Clone, PartialEq)]
pub enum ArmBackendSpec {
    /// The simulated arm (ideal tracking), paced by the time scale.
    Sim,
    /// A Franka FR3 or Panda over the Franka Control Interface.
    Franka(FrankaSpec),
}

/// A Franka arm: its controller's address, which FCI it speaks, and how the 1 kHz loop is
/// scheduled.
#[derive(Debug, Clone, PartialEq)]
pub struct FrankaSpec {
    /// The robot controller's host name or address (optionally `:port`).
    pub host: String,
    /// The FCI version: 10 (FR3) or 5 (Panda/FER); `None` probes 10, then 5.
    pub fci: Option<u16>,
    /// Whether the loop must run with realtime priority (a PREEMPT_RT kernel), as on a real
    /// robot, or may run without it (a simulator, a development machine).
    pub realtime: Realtime,
}

/// The 1 kHz loop's scheduling requirement.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Realtime {
    /// Refuse to start without realtime priority (libfranka's default).
    Enforce,
    /// Run without it (a simulator on loopback).
    Ignore,
}

impl ArmBackendSpec {
    /// `sim` or `franka:<host>`, with the FCI version (10 or 5) and `enforce` or `ignore`.
    pub fn parse(
        backend: Option<&str>,
        fci: Option<u16>,
        realtime: Option<&str>,
    ) -> Result<ArmBackendSpec, (&'static str, String)> {
        let realtime = match realtime {
            None | Some("enforce") => Realtime::Enforce,
            Some("ignore") => Realtime::Ignore,
            Some(other) => {
                return Err((
                    "realtime",
                    format!("realtime must be `enforce` or `ignore`, not `{other}`"),
                ))
            }
        };
        if let Some(v) = fci {
            if v != 5 && v != 10 {
                return Err(("fci", format!("fci must be 10 (FR3) or 5 (Panda), not {v}")));
            }
        }
        match backend {
            None | Some("sim") => {
                if fci.is_some() {
                    return Err(("fci", "fci is for a franka backend, not sim".into()));
                }
                Ok(ArmBackendSpec::Sim)
            }
            Some(s) if s.starts_with("franka:") => {
                let host = &s["franka:".len()..];
                let ok = !host.is_empty()
                    && host.len() <= 253
                    && host
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || ".-:[]_".contains(c));
                if !ok {
                    return Err((
                        "backend",
                        format!("`{s}`: franka:<host> needs the robot's host name or address"),
                    ));
                }
                Ok(ArmBackendSpec::Franka(FrankaSpec {
                    host: host.to_string(),
                    fci,
                    realtime,
                }))
            }
            Some(other) => Err((
                "backend",
                format!("backend must be sim or franka:<host>, not `{other}`"),
            )),
        }
    }
}

/// An arm agent (`[[arms]]`): the arm of an embodiment, on its own computer.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmEntry {
    pub arm: String,
    /// The embodiment file the arm is in, resolved against the config folder.
    pub embodiment: PathBuf,
    pub backend: ArmBackendSpec,
    /// Where this agent listens (its computer's address).
    pub listen: Vec<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Deployment {
    pub name: String,
    pub file: PathBuf,
    /// The orchestrator's session.
    pub zenoh: ZenohSpec,
    pub time_scale: f64,
    pub discovery_timeout_s: f64,
    /// If set, agents drop commands that do not carry it, and the orchestrator run-control
    /// requests not tagged with it. From `CARTESIAN_TOKEN`, else `token_file` (made 0600 with a
    /// fresh random token if missing; refused if others may read it), else a literal `token`
    /// (loads, with a warning).
    pub token: Option<crate::secret::Secret>,
    /// What loading the file warned about (the binaries log each line).
    pub warnings: Vec<String>,
    /// The Ed25519 key that signs run records' chain heads (`record_key`, relative to the
    /// file), kept outside the runs folder.
    pub record_key: Option<PathBuf>,
    /// An agent executing or holding for a run stops (grasps kept) this long after the run's
    /// last heartbeat.
    pub deadman_ms: u64,
    /// How often an orchestrator publishes its run's heartbeat.
    pub heartbeat_hz: f64,
    /// zenoh's link lease (`transport/link/tx/lease`): a silent peer is declared lost after it.
    /// Keep-alives go out four times per lease.
    pub lease_ms: u64,
    /// At a run's end, how long the orchestrator keeps trying to read the event logs of agents
    /// that do not answer (one behind a partition may come back) before it calls the record
    /// incomplete.
    pub record_patience_s: f64,
    pub agents: Vec<AgentEntry>,
    /// Arm agents. Without any, an orchestrator serves simulated arms in its own process.
    pub arms: Vec<ArmEntry>,
    pub router: Option<RouterSpec>,
    pub tls: Option<TlsSpec>,
    pub acl: Option<AclSpec>,
}

/// Default deadman: 300 ms (six heartbeats at 20 Hz).
pub const DEFAULT_DEADMAN_MS: u64 = 300;
/// Default heartbeat rate.
pub const DEFAULT_HEARTBEAT_HZ: f64 = 20.0;
/// Default patience for event logs at a run's end.
pub const DEFAULT_RECORD_PATIENCE_S: f64 = 3.0;
/// Default zenoh lease: a lost peer is seen within about a second on a LAN.
pub const DEFAULT_LEASE_MS: u64 = 1000;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    #[serde(deserialize_with = "tasks::name::de")]
    name: String,
    zenoh: RawZenoh,
    #[serde(default)]
    time_scale: Option<Spanned<f64>>,
    #[serde(default)]
    discovery_timeout_s: Option<Spanned<f64>>,
    #[serde(default)]
    token: Option<Spanned<String>>,
    #[serde(default)]
    token_file: Option<Spanned<PathBuf>>,
    #[serde(default)]
    record_key: Option<PathBuf>,
    #[serde(default)]
    deadman_ms: Option<Spanned<u64>>,
    #[serde(default)]
    heartbeat_hz: Option<Spanned<f64>>,
    #[serde(default)]
    lease_ms: Option<Spanned<u64>>,
    #[serde(default)]
    record_patience_s: Option<Spanned<f64>>,
    #[serde(default)]
    agents: Vec<Spanned<RawAgent>>,
    #[serde(default)]
    arms: Vec<Spanned<RawArm>>,
    #[serde(default)]
    router: Option<RawRouter>,
    #[serde(default)]
    tls: Option<Spanned<RawTls>>,
    #[serde(default)]
    acl: Option<RawAcl>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRouter {
    listen: Vec<Spanned<String>>,
    #[serde(default)]
    connect: Vec<Spanned<String>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTls {
    ca: PathBuf,
    certs: PathBuf,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAcl {
    command: Vec<Spanned<String>>,
    #[serde(default)]
    estop: Vec<Spanned<String>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawZenoh {
    #[serde(default)]
    mode: Option<Spanned<String>>,
    #[serde(default)]
    listen: Vec<Spanned<String>>,
    #[serde(default)]
    connect: Vec<Spanned<String>>,
    #[serde(default)]
    multicast: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAgent {
    #[serde(deserialize_with = "tasks::name::de")]
    hand: String,
    config: PathBuf,
    #[serde(default)]
    backend: Option<String>,
    #[serde(default)]
    listen: Vec<Spanned<String>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawArm {
    #[serde(deserialize_with = "tasks::name::de")]
    arm: String,
    embodiment: PathBuf,
    #[serde(default)]
    backend: Option<String>,
    /// A franka backend's FCI version (10 or 5).
    #[serde(default)]
    fci: Option<u16>,
    /// A franka backend's `enforce` (default) or `ignore`.
    #[serde(default)]
    realtime: Option<String>,
    #[serde(default)]
    listen: Vec<Spanned<String>>,
}

impl Deployment {
    pub fn load(file: &Path, config_dir: &Path) -> Result<Deployment, ConfigError> {
        Self::parse(&read(file)?, file, config_dir)
    }

    pub fn parse(text: &str, file: &Path, config_dir: &Path) -> Result<Deployment, ConfigError> {
        let src = Source { file, text };
        let raw: Raw = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let mode = match &raw.zenoh.mode {
            Some(m) if m.get_ref() != "peer" && m.get_ref() != "client" => {
                return Err(src.error(
                    m.span(),
                    "mode",
                    format!("zenoh mode must be peer or client, not `{}`", m.get_ref()),
                ))
            }
            Some(m) if raw.router.is_some() && m.get_ref() != "client" => {
                return Err(src.error(
                    m.span(),
                    "mode",
                    "with a [router], every process is its client (peers would bypass its access control)",
                ))
            }
            Some(m) => m.get_ref().clone(),
            None if raw.router.is_some() => "client".into(),
            None => "peer".into(),
        };
        let secure = raw.tls.is_some();
        let endpoints =
            |list: &[Spanned<String>], field: &str| -> Result<Vec<String>, ConfigError> {
                list.iter()
                    .map(|e| {
                        check_endpoint(e.get_ref(), secure)
                            .map(|()| e.get_ref().clone())
                            .map_err(|why| src.error(e.span(), field, why.to_string()))
                    })
                    .collect()
            };
        let listen = endpoints(&raw.zenoh.listen, "listen")?;
        let connect = endpoints(&raw.zenoh.connect, "connect")?;
        let router = match &raw.router {
            None => None,
            Some(r) => {
                let listen = endpoints(&r.listen, "router.listen")?;
                if listen.is_empty() {
                    return Err(src.error(0..0, "router.listen", "the router needs an endpoint"));
                }
                let connect = endpoints(&r.connect, "router.connect")?;
                Some(RouterSpec {
                    connect: if connect.is_empty() {
                        listen.clone()
                    } else {
                        connect
                    },
                    listen,
                })
            }
        };
        let tls = raw.tls.as_ref().map(|t| {
            let base = file.parent().unwrap_or(Path::new("."));
            TlsSpec {
                ca: base.join(&t.get_ref().ca),
                certs: base.join(&t.get_ref().certs),
                at: src.line_col(t.span().start),
            }
        });
        let time_scale = match &raw.time_scale {
            Some(t) if !(t.get_ref().is_finite() && *t.get_ref() > 0.0) => {
                return Err(src.error(t.span(), "time_scale", "must be a positive number"))
            }
            Some(t) => *t.get_ref(),
            None => 1.0,
        };
        let discovery_timeout_s = match &raw.discovery_timeout_s {
            Some(t) if !(t.get_ref().is_finite() && (0.1..=3600.0).contains(t.get_ref())) => {
                return Err(src.error(
                    t.span(),
                    "discovery_timeout_s",
                    "must be between 0.1 and 3600 seconds",
                ))
            }
            Some(t) => *t.get_ref(),
            None => 10.0,
        };
        let ranged = |v: &Option<Spanned<u64>>, field: &str, lo: u64, hi: u64, default: u64| match v
        {
            Some(x) if !(lo..=hi).contains(x.get_ref()) => {
                Err(src.error(x.span(), field, format!("must be between {lo} and {hi} ms")))
            }
            Some(x) => Ok(*x.get_ref()),
            None => Ok(default),
        };
        let deadman_ms = ranged(
            &raw.deadman_ms,
            "deadman_ms",
            20,
            60_000,
            DEFAULT_DEADMAN_MS,
        )?;
        let lease_ms = ranged(&raw.lease_ms, "lease_ms", 100, 600_000, DEFAULT_LEASE_MS)?;
        let record_patience_s = match &raw.record_patience_s {
            Some(t) if !(t.get_ref().is_finite() && (0.0..=600.0).contains(t.get_ref())) => {
                return Err(src.error(
                    t.span(),
                    "record_patience_s",
                    "must be between 0 and 600 seconds",
                ))
            }
            Some(t) => *t.get_ref(),
            None => DEFAULT_RECORD_PATIENCE_S,
        };
        let heartbeat_hz = match &raw.heartbeat_hz {
            Some(h) if !(h.get_ref().is_finite() && (1.0..=1000.0).contains(h.get_ref())) => {
                return Err(src.error(h.span(), "heartbeat_hz", "must be between 1 and 1000"))
            }
            Some(h) => *h.get_ref(),
            None => DEFAULT_HEARTBEAT_HZ,
        };
        if 1000.0 / heartbeat_hz * 2.0 > deadman_ms as f64 {
            let span = raw
                .deadman_ms
                .as_ref()
                .map(|d| d.span())
                .or(raw.heartbeat_hz.as_ref().map(|h| h.span()))
                .unwrap_or(0..0);
            return Err(src.error(
                span,
                "deadman_ms",
                format!(
                    "deadman {deadman_ms} ms is shorter than two heartbeats at {heartbeat_hz} Hz"
                ),
            ));
        }
        // An agent's endpoints: none with a [router] (agents are its clients).
        let agent_listen = |list: &[Spanned<String>], who: &str| {
            let listen = endpoints(list, "listen")?;
            match (router.is_some(), list.first()) {
                (true, Some(first)) => Err(src.error(
                    first.span(),
                    "listen",
                    format!("{who}: with a [router], agents are its clients and do not listen"),
                )),
                _ => Ok(listen),
            }
        };
        let mut agents = vec![];
        for a in &raw.agents {
            let (span, r) = (a.span(), a.get_ref());
            let listen = agent_listen(&r.listen, &format!("agent `{}`", r.hand))?;
            let backend = match r.backend.as_deref() {
                None | Some("sim") => BackendSpec::Sim,
                Some("pty") => BackendSpec::Pty,
                Some(s) if s.starts_with("serial:") => BackendSpec::Serial(PathBuf::from(&s[7..])),
                Some(other) => {
                    return Err(src.error(
                        span,
                        "backend",
                        format!(
                        "agent `{}`: backend must be sim, pty or serial:<device>, not `{other}`",
                        r.hand
                    ),
                    ))
                }
            };
            if agents.iter().any(|x: &AgentEntry| x.hand == r.hand) {
                return Err(src.error(span, "hand", format!("agent `{}` is listed twice", r.hand)));
            }
            agents.push(AgentEntry {
                hand: r.hand.clone(),
                config: config_dir.join(&r.config),
                backend,
                listen,
            });
        }
        let mut arms = vec![];
        for a in &raw.arms {
            let (span, r) = (a.span(), a.get_ref());
            let listen = agent_listen(&r.listen, &format!("arm `{}`", r.arm))?;
            let backend = ArmBackendSpec::parse(r.backend.as_deref(), r.fci, r.realtime.as_deref())
                .map_err(|(field, why)| {
                    src.error(span.clone(), field, format!("arm `{}`: {why}", r.arm))
                })?;
            if arms.iter().any(|x: &ArmEntry| x.arm == r.arm) {
                return Err(src.error(span, "arm", format!("arm `{}` is listed twice", r.arm)));
            }
            if matches!(backend, ArmBackendSpec::Franka(_)) && time_scale != 1.0 {
                let at = raw.time_scale.as_ref().map_or(span.clone(), |t| t.span());
                return Err(src.error(
                    at,
                    "time_scale",
                    format!(
                        "arm `{}` is a real arm (franka): it moves in real time, so the \
                         deployment's time_scale must be 1, not {time_scale}",
                        r.arm
                    ),
                ));
            }
            arms.push(ArmEntry {
                arm: r.arm.clone(),
                embodiment: config_dir.join(&r.embodiment),
                backend,
                listen,
            });
        }
        let acl = match &raw.acl {
            None => None,
            Some(a) => {
                if tls.is_none() {
                    return Err(src.error(
                        a.command.first().map(|c| c.span()).unwrap_or(0..0),
                        "acl",
                        "access control names certificate common names: it needs [tls]",
                    ));
                }
                let known: Vec<Role> = [Role::Router, Role::Orchestrator, Role::Operator]
                    .into_iter()
                    .chain(agents.iter().map(|a| Role::Agent(a.hand.clone())))
                    .chain(arms.iter().map(|a| Role::Arm(a.arm.clone())))
                    .collect();
                let roles = |list: &[Spanned<String>], field: &str| {
                    list.iter()
                        .map(|n| {
                            known
                                .iter()
                                .find(|r| r.cn() == *n.get_ref())
                                .cloned()
                                .ok_or_else(|| {
                                    src.error(
                                        n.span(),
                                        field,
                                        format!(
                                            "unknown role `{}` (roles: {})",
                                            n.get_ref(),
                                            known
                                                .iter()
                                                .map(Role::cn)
                                                .collect::<Vec<_>>()
                                                .join(", ")
                                        ),
                                    )
                                })
                        })
                        .collect::<Result<Vec<_>, _>>()
                };
                Some(AclSpec {
                    command: roles(&a.command, "acl.command")?,
                    estop: roles(&a.estop, "acl.estop")?,
                })
            }
        };
        let mut warnings = vec![];
        let token = match (
            std::env::var(TOKEN_ENV).ok().filter(|t| !t.is_empty()),
            &raw.token_file,
            &raw.token,
        ) {
            (Some(t), ..) => Some(crate::secret::Secret::new(t)),
            (None, Some(f), _) => {
                let base = file.parent().unwrap_or(Path::new("."));
                let path = base.join(f.get_ref());
                Some(
                    token_file(&path)
                        .map_err(|why| src.error(f.span(), "token_file", why.to_string()))?,
                )
            }
            (None, None, Some(t)) => {
                let (line, _) = src.line_col(t.span().start);
                warnings.push(format!(
                    "{}:{line}: `token` is written in the deployment file, which others may \
                     read: use `token_file` (made 0600) or the {TOKEN_ENV} environment variable",
                    file.display()
                ));
                Some(crate::secret::Secret::new(t.get_ref().clone()))
            }
            (None, None, None) => None,
        };
        Ok(Deployment {
            name: raw.name,
            file: file.to_path_buf(),
            zenoh: ZenohSpec {
                mode,
                listen,
                connect: match (&router, connect.is_empty()) {
                    (Some(r), true) => r.connect.clone(),
                    _ => connect,
                },
                multicast: raw.zenoh.multicast,
            },
            time_scale,
            discovery_timeout_s,
            token,
            warnings,
            record_key: raw
                .record_key
                .as_ref()
                .map(|k| file.parent().unwrap_or(Path::new(".")).join(k)),
            deadman_ms,
            heartbeat_hz,
            lease_ms,
            record_patience_s,
            agents,
            arms,
            router,
            tls,
            acl,
        })
    }

    pub fn agent(&self, hand: &str) -> Option<&AgentEntry> {
        self.agents.iter().find(|a| a.hand == hand)
    }

    pub fn arm(&self, arm: &str) -> Option<&ArmEntry> {
        self.arms.iter().find(|a| a.arm == arm)
    }

    /// Every role of this deployment.
    pub fn roles(&self) -> Vec<Role> {
        let mut r = vec![Role::Orchestrator, Role::Operator];
        if self.router.is_some() {
            r.insert(0, Role::Router);
        }
        r.extend(self.agents.iter().map(|a| Role::Agent(a.hand.clone())));
        r.extend(self.arms.iter().map(|a| Role::Arm(a.arm.clone())));
        r
    }

    /// The certificate files of one role, checked at `now_unix` (see [`tls::check`]); `None`
    /// without `[tls]`.
    #[cfg(feature = "tls")]
    pub fn tls_files(&self, role: &Role, now_unix: i64) -> Result<Option<TlsFiles>, ConfigError> {
        let Some(t) = &self.tls else { return Ok(None) };
        let cn = role.cn();
        let files = TlsFiles {
            ca: t.ca.clone(),
            cert: t.certs.join(format!("{cn}.pem")),
            key: t.certs.join(format!("{cn}-key.pem")),
        };
        tls::check(&files, &cn, now_unix).map_err(|e| ConfigError::Invalid {
            file: self.file.clone(),
            line: t.at.0,
            column: t.at.1,
            field: "tls".into(),
            message: e.to_string(),
        })?;
        Ok(Some(files))
    }
}

/// The environment variable that overrides a deployment's token.
pub const TOKEN_ENV: &str = "CARTESIAN_TOKEN";

/// Why a token file gives no token.
#[derive(Debug, thiserror::Error)]
pub enum TokenError {
    #[error("{path}: no randomness for a new token: {why}")]
    NoRandomness { path: String, why: String },
    #[error("{path}: {doing}: {source}")]
    Io {
        path: String,
        doing: &'static str,
        source: std::io::Error,
    },
    #[error("{path} may be read by others (mode {mode:o}): `chmod 600 {path}`")]
    Readable { path: String, mode: u32 },
    #[error("{path} holds {len} characters: a token has at least 16")]
    Short { path: String, len: usize },
}

/// Reads a token file; a missing one is made, mode 0600 from its first byte, with 128 random
/// bits (two processes making it at once both end up reading the same one). A file that
/// others may read or write is refused.
pub fn token_file(path: &Path) -> Result<crate::secret::Secret, TokenError> {
    use std::io::Write;
    use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
    let shown = || path.display().to_string();
    let io = |doing: &'static str| {
        move |source: std::io::Error| TokenError::Io {
            path: path.display().to_string(),
            doing,
            source,
        }
    };
    match std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
    {
        Ok(mut f) => {
            let t = crate::secret::random_hex(16).map_err(|e| TokenError::NoRandomness {
                path: shown(),
                why: e.to_string(),
            })?;
            f.write_all(t.as_bytes())
                .and_then(|()| f.sync_all())
                .map_err(io("writing a new token"))?;
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(io("cannot make the token file")(e)),
    }
    let meta = std::fs::metadata(path).map_err(io("reading its mode"))?;
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(TokenError::Readable {
            path: shown(),
            mode,
        });
    }
    // A file another process has just made may not hold its token yet: wait for it briefly.
    let mut text = String::new();
    for _ in 0..50 {
        text = std::fs::read_to_string(path).map_err(io("reading it"))?;
        if text.trim().len() >= 16 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let t = text.trim();
    if t.len() < 16 {
        return Err(TokenError::Short {
            path: shown(),
            len: t.len(),
        });
    }
    Ok(crate::secret::Secret::new(t))
}

/// Why an endpoint is not `<tcp|tls>/<host>:<port>`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EndpointError {
    #[error("endpoint `{0}` is not <protocol>/<host>:<port>")]
    Shape(String),
    #[error("endpoint `{0}`: this deployment uses [tls], so every endpoint is tls/...")]
    NeedsTls(String),
    #[error("endpoint `{0}`: tls/ needs a [tls] section")]
    NoTlsSection(String),
    #[error("endpoint `{0}`: protocol must be tcp or tls, not `{1}`")]
    Protocol(String, String),
    #[error("endpoint `{0}` has no :<port>")]
    NoPort(String),
    #[error("endpoint `{0}`: bad host `{1}`")]
    Host(String, String),
    #[error("endpoint `{0}`: port `{1}` is not 0..65535")]
    Port(String, String),
}

/// `tcp/<host>:<port>` or `tls/<host>:<port>` (only `tls` in a deployment with `[tls]`).
pub fn check_endpoint(e: &str, secure: bool) -> Result<(), EndpointError> {
    let Some((proto, addr)) = e.split_once('/') else {
        return Err(EndpointError::Shape(e.into()));
    };
    match (proto, secure) {
        ("tls", true) | ("tcp", false) => {}
        ("tcp", true) => return Err(EndpointError::NeedsTls(e.into())),
        ("tls", false) => return Err(EndpointError::NoTlsSection(e.into())),
        _ => return Err(EndpointError::Protocol(e.into(), proto.into())),
    }
    let Some((host, port)) = addr.rsplit_once(':') else {
        return Err(EndpointError::NoPort(e.into()));
    };
    if host.is_empty() || host.contains(['/', ' ', '#', '?']) {
        return Err(EndpointError::Host(e.into(), host.into()));
    }
    if port.parse::<u16>().is_err() {
        return Err(EndpointError::Port(e.into(), port.into()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_deployment_loads_and_bad_fields_are_named() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let d = Deployment::load(&root.join("deployments/local.toml"), &root).unwrap();
        assert_eq!(d.agents.len(), 2);
        assert_eq!(d.agent("left").unwrap().listen, ["tcp/127.0.0.1:7451"]);
        let text = std::fs::read_to_string(root.join("deployments/local.toml")).unwrap();
        let bad = text.replace("mode = \"peer\"", "mode = \"router\"");
        let e = Deployment::parse(&bad, Path::new("d.toml"), &root).unwrap_err();
        assert_eq!(e.field(), Some("mode"), "{e}");
        let bad = text.replacen("hand = \"left\"", "hand = \"left\"\nbackend = \"usb\"", 1);
        let e = Deployment::parse(&bad, Path::new("d.toml"), &root).unwrap_err();
        assert_eq!(e.field(), Some("backend"), "{e}");
        let bad = text.replace("discovery_timeout_s = 10.0", "discovery_timeout_s = -1");
        let e = Deployment::parse(&bad, Path::new("d.toml"), &root).unwrap_err();
        assert_eq!(e.field(), Some("discovery_timeout_s"), "{e}");
        let bad = text.replace("deadman_ms = 300", "deadman_ms = 60");
        let e = Deployment::parse(&bad, Path::new("d.toml"), &root).unwrap_err();
        assert_eq!(e.field(), Some("deadman_ms"), "{e}");
        assert!(e.to_string().contains("two heartbeats"), "{e}");
        assert_eq!(d.deadman_ms, 300);
        assert_eq!(d.lease_ms, 1000);
    }

    #[test]
    fn franka_arms_are_parsed_and_their_bad_fields_named() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let text = std::fs::read_to_string(root.join("deployments/local.toml"))
            .unwrap()
            .replace("time_scale = 10.0", "time_scale = 1.0")
            // No token file made in the source tree by this test.
            .replace("token_file = \"local.token\"", "");
        let arm = |extra: &str| {
            format!(
                "{text}\n[[arms]]\narm = \"left\"\nembodiment = \"embodiments/dual-fr3.toml\"\n\
                 listen = [\"tcp/127.0.0.1:7461\"]\n{extra}\n"
            )
        };
        let d = Deployment::parse(
            &arm("backend = \"franka:127.0.0.2\"\nfci = 10\nrealtime = \"ignore\""),
            Path::new("d.toml"),
            &root,
        )
        .unwrap();
        assert_eq!(
            d.arm("left").unwrap().backend,
            ArmBackendSpec::Franka(FrankaSpec {
                host: "127.0.0.2".into(),
                fci: Some(10),
                realtime: Realtime::Ignore,
            })
        );
        for (extra, field) in [
            ("backend = \"franka:\"", "backend"),
            ("backend = \"franka:a b\"", "backend"),
            ("backend = \"ur5:10.0.0.2\"", "backend"),
            ("backend = \"franka:10.0.0.2\"\nfci = 7", "fci"),
            (
                "backend = \"franka:10.0.0.2\"\nrealtime = \"soft\"",
                "realtime",
            ),
            ("fci = 10", "fci"),
        ] {
            let e = Deployment::parse(&arm(extra), Path::new("d.toml"), &root).unwrap_err();
            assert_eq!(e.field(), Some(field), "{extra}: {e}");
        }
        // A real arm moves in real time: a scaled clock is refused.
        let scaled =
            arm("backend = \"franka:10.0.0.2\"").replace("time_scale = 1.0", "time_scale = 10.0");
        let e = Deployment::parse(&scaled, Path::new("d.toml"), &root).unwrap_err();
        assert_eq!(e.field(), Some("time_scale"), "{e}");
    }
}
