//! What every run of a campaign shares, loaded once from the configuration folder: the hands,
//! the object library, the embodiment, the bench and the protocol (validated and predicted by
//! the orchestrator's own loader).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use arm_adapters::Embodiment;
use orchestrator::plan::Protocol;
use tasks::object::Library;
use tasks::HandConfig;

/// Why a campaign cannot be set up (the file and what is wrong with it).
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    #[error("{0}")]
    Config(#[from] tasks::ConfigError),
    #[error("{file}: {why}")]
    File { file: PathBuf, why: String },
    #[error("this protocol cannot be simulated: {0}")]
    Unsupported(String),
    /// `--quantum-ms` at or above a hand's control period.
    #[error(
        "--quantum-ms {quantum_ms} is not below hand `{hand}`'s control period ({period_ms} ms): \
         its control loop could run on without ever giving the baton back"
    )]
    Quantum {
        quantum_ms: u128,
        hand: String,
        period_ms: u128,
    },
}

pub struct Setup {
    pub proto: Arc<Protocol>,
    pub emb: Arc<Embodiment>,
    pub hands: BTreeMap<String, HandConfig>,
    pub hand_names: Vec<String>,
    pub arm_names: Vec<String>,
    pub lib: Library,
    pub bench: cell_world::bench::Bench,
    pub token: protocol::secret::Secret,
    pub deadman: Duration,
    /// See [`crate::baton`].
    pub quantum: Duration,
}

impl Setup {
    pub fn load(
        config_dir: &Path,
        embodiment: &Path,
        protocol: &Path,
        deadman: Duration,
        quantum: Duration,
    ) -> Result<Setup, SetupError> {
        let file_err = |file: &Path, e: &dyn std::fmt::Display| SetupError::File {
            file: file.to_path_buf(),
            why: e.to_string(),
        };
        let hands = HandConfig::load_all(config_dir)?;
        let names: Vec<String> = hands.keys().cloned().collect();
        let emb = Embodiment::load(embodiment, &names).map_err(|e| file_err(embodiment, &e))?;
        let first = hands
            .values()
            .next()
            .ok_or_else(|| file_err(&config_dir.join("hands"), &"no hand configs"))?;
        let lib = Library::load(config_dir, &first.spec)?;
        let ws_file = config_dir.join(format!("workstations/{}.toml", emb.workstation));
        let ws = arm_adapters::workstation::Workstation::load(&ws_file, &emb, &lib.objects)
            .map_err(|e| file_err(&ws_file, &e))?;
        let ctx = orchestrator::plan::Context {
            embodiment: &emb,
            workstation: &ws,
            library: &lib,
            hands: &hands,
        };
        let proto = Protocol::load(protocol, &ctx).map_err(|e| file_err(protocol, &e))?;
        let hand_names: Vec<String> = orchestrator::exec::hands_of(&proto).into_iter().collect();
        for h in &hand_names {
            let Some(cfg) = hands.get(h) else {
                return Err(SetupError::Unsupported(format!("hand `{h}` has no config")));
            };
            // A loop may run ahead of its messages by less than one tick, never more: a larger
            // quantum would let it run on without giving the baton back.
            let period = crate::secs(1.0 / cfg.spec.control.rate_hz);
            if quantum >= period {
                return Err(SetupError::Quantum {
                    quantum_ms: quantum.as_millis(),
                    hand: h.clone(),
                    period_ms: period.as_millis(),
                });
            }
        }
        let arm_names: Vec<String> = orchestrator::exec::arms_of(&proto).into_iter().collect();
        let bench = cell_world::bench::Bench::new(&ws, &emb, &lib.objects);
        Ok(Setup {
            proto: Arc::new(proto),
            emb: Arc::new(emb),
            hands,
            hand_names,
            arm_names,
            lib,
            bench,
            token: protocol::secret::Secret::new(String::from(
                "sim-deployment-token-0123456789abcdef",
            )),
            deadman,
            quantum,
        })
    }
}
