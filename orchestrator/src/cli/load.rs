//! Loading what a run is planned from: hands, embodiment, workstation, library, protocol.

use std::path::Path;

use anyhow::{Context, Result};
use arm_adapters::workstation::Workstation;
use arm_adapters::Embodiment;
use tasks::object::Library;
use tasks::HandConfig;

/// Every hand config under `<config_dir>/hands`, by hand name.
pub(crate) fn load_hands(
    config_dir: &Path,
) -> Result<std::collections::BTreeMap<String, HandConfig>> {
    Ok(HandConfig::load_all(config_dir)?)
}

/// Hand agent names: the `name` of every hand config.
pub(crate) fn hand_names(config_dir: &Path) -> Result<Vec<String>> {
    Ok(load_hands(config_dir)?.into_keys().collect())
}

pub(crate) fn embodiment(file: &Path, config_dir: &Path) -> Result<Embodiment> {
    Ok(Embodiment::load(file, &hand_names(config_dir)?)?)
}

pub(crate) fn arm_of<'a>(emb: &'a Embodiment, arm: &str) -> Result<&'a arm_adapters::Arm> {
    emb.arm(arm)
        .with_context(|| format!("embodiment `{}` has no arm `{arm}`", emb.name))
}

pub(crate) fn parse_joints(s: &str) -> Result<Vec<f64>> {
    s.split(',')
        .map(|x| {
            x.trim()
                .parse::<f64>()
                .with_context(|| format!("joint value `{x}`"))
        })
        .collect()
}

/// Loads everything a protocol is checked against.
pub(crate) struct Loaded {
    pub(crate) emb: Embodiment,
    pub(crate) ws: Workstation,
    pub(crate) lib: Library,
    pub(crate) hands: std::collections::BTreeMap<String, HandConfig>,
}

pub(crate) fn load_all(
    embodiment: &Path,
    workstation: Option<&Path>,
    config_dir: &Path,
) -> Result<Loaded> {
    let hands = load_hands(config_dir)?;
    let names: Vec<String> = hands.keys().cloned().collect();
    let emb = Embodiment::load(embodiment, &names)?;
    let first = hands.values().next().context("no hand configs")?;
    let lib = Library::load(config_dir, &first.spec)?;
    let ws_file = match workstation {
        Some(w) => w.to_path_buf(),
        None => config_dir.join(format!("workstations/{}.toml", emb.workstation)),
    };
    let ws = Workstation::load(&ws_file, &emb, &lib.objects)?;
    Ok(Loaded {
        emb,
        ws,
        lib,
        hands,
    })
}

pub(crate) fn protocol(file: &Path, l: &Loaded) -> Result<orchestrator::plan::Protocol> {
    let ctx = orchestrator::plan::Context {
        embodiment: &l.emb,
        workstation: &l.ws,
        library: &l.lib,
        hands: &l.hands,
    };
    Ok(orchestrator::plan::Protocol::load(file, &ctx)?)
}

pub(crate) fn print_plan(p: &orchestrator::plan::Protocol) {
    out!("protocol `{}`: {} nodes", p.name, p.nodes.len());
    out!(
        "{:<18} {:>9} {:>9} {:>9}  holds",
        "node",
        "start s",
        "dur s",
        "end s"
    );
    for (i, n) in p.nodes.iter().enumerate() {
        let crit = if p.critical_path.contains(&n.id) {
            " *"
        } else {
            ""
        };
        out!(
            "{:<18} {:>9.1} {:>9.1} {:>9.1}  {}{crit}",
            n.id,
            p.predicted_start[i],
            n.predicted_s,
            p.predicted_start[i] + n.predicted_s,
            n.holds
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(" ")
        );
    }
    out!(
        "predicted makespan {:.1} s (critical path *: {}); one after another {:.1} s",
        p.predicted_makespan_s,
        p.critical_path.join(" -> "),
        p.serial_s
    );
}
