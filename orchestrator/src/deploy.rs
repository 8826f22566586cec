//! Deployment files (`config/deployments/*.toml`): where the hand agents run and how to reach
//! them over zenoh, and the robot's time scale (robot seconds per wall second: 1 on real
//! hardware, faster for simulated hands).

use std::path::{Path, PathBuf};

use hand_agent::agent::ZenohOptions;
use serde::Deserialize;
use tasks::config::{read, ConfigError, Source};
use toml::Spanned;

#[derive(Debug, Clone)]
pub struct AgentEntry {
    pub hand: String,
    /// The hand config, resolved against the config folder.
    pub config: PathBuf,
}

#[derive(Debug, Clone)]
pub struct Deployment {
    pub name: String,
    pub zenoh: ZenohOptions,
    pub time_scale: f64,
    pub agents: Vec<AgentEntry>,
    /// Seconds to wait for every agent's liveliness before a run.
    pub discovery_timeout_s: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    name: String,
    zenoh: RawZenoh,
    #[serde(default = "one")]
    time_scale: Spanned<f64>,
    #[serde(default = "ten")]
    discovery_timeout_s: f64,
    agents: Vec<RawAgent>,
}

fn one() -> Spanned<f64> {
    Spanned::new(0..0, 1.0)
}
fn ten() -> f64 {
    10.0
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawZenoh {
    #[serde(default = "peer")]
    mode: Spanned<String>,
    #[serde(default)]
    listen: Vec<String>,
    #[serde(default)]
    connect: Vec<String>,
    #[serde(default)]
    multicast: bool,
}

fn peer() -> Spanned<String> {
    Spanned::new(0..0, "peer".into())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAgent {
    hand: String,
    config: PathBuf,
}

impl Deployment {
    pub fn load(file: &Path, config_dir: &Path) -> Result<Deployment, ConfigError> {
        Self::parse(&read(file)?, file, config_dir)
    }

    pub fn parse(text: &str, file: &Path, config_dir: &Path) -> Result<Deployment, ConfigError> {
        let src = Source { file, text };
        let raw: Raw = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let mode = raw.zenoh.mode.get_ref();
        if mode != "peer" && mode != "client" {
            return Err(src.error(
                raw.zenoh.mode.span(),
                "mode",
                format!("zenoh mode must be peer or client, not `{mode}`"),
            ));
        }
        let ts = *raw.time_scale.get_ref();
        if !(ts.is_finite() && ts > 0.0) {
            return Err(src.error(
                raw.time_scale.span(),
                "time_scale",
                "must be a positive number",
            ));
        }
        Ok(Deployment {
            name: raw.name,
            zenoh: ZenohOptions {
                mode: mode.clone(),
                listen: raw.zenoh.listen,
                connect: raw.zenoh.connect,
                multicast: raw.zenoh.multicast,
            },
            time_scale: ts,
            agents: raw
                .agents
                .into_iter()
                .map(|a| AgentEntry {
                    hand: a.hand,
                    config: config_dir.join(a.config),
                })
                .collect(),
            discovery_timeout_s: raw.discovery_timeout_s,
        })
    }
}
