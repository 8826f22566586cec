//! Deployment files (`config/deployments/*.toml`): how the processes of one robot find each
//! other (zenoh mode, endpoints, scouting), the robot's time scale (robot seconds per wall
//! second: 1 on real hardware, faster for simulated hands), an optional shared token commands
//! must carry, and per hand agent its config, backend and listen endpoints. Both the
//! orchestrator and `hand-agent run --deployment` read it, so one file describes a deployment
//! across several computers. Errors name the file, line and field.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Spanned;

use crate::config::{read, ConfigError, Source};

#[derive(Debug, Clone, PartialEq)]
pub struct ZenohSpec {
    /// "peer" or "client" (of a router).
    pub mode: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub multicast: bool,
}

/// Which hardware an agent drives.
#[derive(Debug, Clone, PartialEq)]
pub enum BackendSpec {
    Sim,
    Pty,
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

#[derive(Debug, Clone, PartialEq)]
pub struct Deployment {
    pub name: String,
    pub file: PathBuf,
    /// The orchestrator's session.
    pub zenoh: ZenohSpec,
    pub time_scale: f64,
    pub discovery_timeout_s: f64,
    /// If set, agents drop commands that do not carry it.
    pub token: Option<String>,
    /// An agent executing or holding for a run stops (grasps kept) this long after the run's
    /// last heartbeat.
    pub deadman_ms: u64,
    /// How often an orchestrator publishes its run's heartbeat.
    pub heartbeat_hz: f64,
    /// zenoh's link lease (`transport/link/tx/lease`): a silent peer is declared lost after it.
    /// Keep-alives go out four times per lease.
    pub lease_ms: u64,
    pub agents: Vec<AgentEntry>,
}

/// Default deadman: 300 ms (six heartbeats at 20 Hz).
pub const DEFAULT_DEADMAN_MS: u64 = 300;
/// Default heartbeat rate.
pub const DEFAULT_HEARTBEAT_HZ: f64 = 20.0;
/// Default zenoh lease: a lost peer is seen within about a second on a LAN.
pub const DEFAULT_LEASE_MS: u64 = 1000;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    name: String,
    zenoh: RawZenoh,
    #[serde(default)]
    time_scale: Option<Spanned<f64>>,
    #[serde(default)]
    discovery_timeout_s: Option<Spanned<f64>>,
    #[serde(default)]
    token: Option<String>,
    #[serde(default)]
    deadman_ms: Option<Spanned<u64>>,
    #[serde(default)]
    heartbeat_hz: Option<Spanned<f64>>,
    #[serde(default)]
    lease_ms: Option<Spanned<u64>>,
    agents: Vec<Spanned<RawAgent>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawZenoh {
    #[serde(default)]
    mode: Option<Spanned<String>>,
    #[serde(default)]
    listen: Vec<String>,
    #[serde(default)]
    connect: Vec<String>,
    #[serde(default)]
    multicast: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAgent {
    hand: String,
    config: PathBuf,
    #[serde(default)]
    backend: Option<String>,
    #[serde(default)]
    listen: Vec<String>,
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
            Some(m) => m.get_ref().clone(),
            None => "peer".into(),
        };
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
        let mut agents = vec![];
        for a in &raw.agents {
            let (span, r) = (a.span(), a.get_ref());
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
                listen: r.listen.clone(),
            });
        }
        Ok(Deployment {
            name: raw.name,
            file: file.to_path_buf(),
            zenoh: ZenohSpec {
                mode,
                listen: raw.zenoh.listen,
                connect: raw.zenoh.connect,
                multicast: raw.zenoh.multicast,
            },
            time_scale,
            discovery_timeout_s,
            token: raw.token,
            deadman_ms,
            heartbeat_hz,
            lease_ms,
            agents,
        })
    }

    pub fn agent(&self, hand: &str) -> Option<&AgentEntry> {
        self.agents.iter().find(|a| a.hand == hand)
    }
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
}
