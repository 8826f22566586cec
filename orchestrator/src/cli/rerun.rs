//! `orchestrator rerun RUN_DIR --sim`: a record's snapshot (its protocol, embodiment,
//! workstation, hands, objects and procedures, not today's files) run again on simulated
//! agents, and the rerun's record compared with the original ([`orchestrator::record::compare`]).
//!
//! It refuses, with the reason, a record that does not verify, one of another protocol
//! version, one whose run did not end, and a snapshot this orchestrator can no longer load.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use orchestrator::record::compare::{compare, Trace};

#[derive(clap::Args, Clone)]
pub(crate) struct RerunArgs {
    /// A run's record folder (runs/<id>).
    pub(crate) run_dir: PathBuf,
    /// On simulated agents: the only rerun there is (a rerun never moves real hardware).
    #[arg(long, required = true)]
    pub(crate) sim: bool,
    /// Robot seconds per wall second (default: the record's).
    #[arg(long)]
    pub(crate) time_scale: Option<f64>,
    /// Where the rerun's own record goes.
    #[arg(long, default_value = "runs")]
    pub(crate) runs_dir: PathBuf,
    /// A hand-agent binary to serve the hands (default: this binary serves them itself).
    #[arg(long)]
    pub(crate) agent_bin: Option<PathBuf>,
    /// Sign the rerun's own record with this Ed25519 key.
    #[arg(long, value_name = "FILE")]
    pub(crate) record_key: Option<PathBuf>,
}

/// The files of a snapshot a rerun needs.
const NEEDED: [&str; 3] = ["protocol.toml", "embodiment.toml", "workstation.toml"];

fn events_of(run_dir: &Path) -> Result<String> {
    let f = run_dir.join("events.jsonl");
    std::fs::read_to_string(&f).with_context(|| format!("reading {}", f.display()))
}

/// `orchestrator rerun RUN_DIR --sim`.
pub(crate) fn rerun(r: RerunArgs) -> Result<()> {
    let at = r.run_dir.display().to_string();
    // Only a true record of this protocol version, whose run ended, is rerun.
    let verified = orchestrator::runs::verify_dir(&r.run_dir)
        .map_err(|e| anyhow::anyhow!("cannot rerun: {e}"))?;
    let text = events_of(&r.run_dir)?;
    let recorded = Trace::of(&text).with_context(|| format!("cannot rerun {at}"))?;
    let snap = r.run_dir.join("snapshot");
    // The snapshot must still load: say so before any process starts.
    if let Err(e) = snapshot_loads(&r.run_dir) {
        bail!(
            "cannot rerun {at}: its snapshot no longer loads with this orchestrator ({}): {e:#}",
            env!("CARGO_PKG_VERSION")
        );
    }
    let about = orchestrator::runs::snapshot_line(&text).unwrap_or_default();
    let summary: serde_json::Value = std::fs::read(r.run_dir.join("summary.json"))
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    let time_scale = r
        .time_scale
        .or_else(|| summary["time_scale"].as_f64())
        .unwrap_or(10.0);
    let (emb, ws, proto) = (
        snap.join("embodiment.toml"),
        snap.join("workstation.toml"),
        snap.join("protocol.toml"),
    );
    out!(
        "rerun of {} (recorded {} by orchestrator {}, chain head {}) from its snapshot, on simulated agents at {time_scale}x",
        summary["run"].as_str().unwrap_or(&at),
        orchestrator::runs::utc(run_start(&text)),
        about["data"]["orchestrator"]["version"].as_str().unwrap_or("?"),
        verified.head.get(..12).unwrap_or(&verified.head),
    );
    let s = super::run::demo(
        super::run::DemoArgs {
            protocol: Some(proto),
            embodiment: Some(emb),
            workstation: Some(ws),
            time_scale,
            config_dir: snap,
            agent_bin: r.agent_bin,
            runs_dir: r.runs_dir.clone(),
            router: false,
            serve: super::common::ServeArgs {
                serve: None,
                control: false,
            },
            record_key: r.record_key.clone(),
        },
        Some(serde_json::json!({
            "run": summary["run"],
            "dir": at,
            "chain_head": verified.head,
        })),
    )?;
    let again = r.runs_dir.join(&s.run);
    let rerun = Trace::of(&events_of(&again)?)
        .with_context(|| format!("reading the rerun's record {}", again.display()))?;
    let c = compare(&recorded, &rerun);
    out!("\ntiming (robot s; not compared, it follows this computer's load):");
    for (node, a, b) in &c.timing {
        let f = |x: &Option<f64>| x.map_or("-".into(), |x| format!("{x:.2}"));
        out!("  {node:<18} recorded {:>7}  rerun {:>7}", f(a), f(b));
    }
    if c.differences.is_empty() {
        out!(
            "\nrerun {}: NO DIFFERENCES from {at} ({} values compared: outcome, verdicts, node order, measurements, the world at the end)",
            s.run, c.compared
        );
        return Ok(());
    }
    out!(
        "\nrerun {}: {} {} from {at} ({} values compared):",
        s.run,
        c.differences.len(),
        if c.differences.len() == 1 {
            "DIFFERENCE"
        } else {
            "DIFFERENCES"
        },
        c.compared
    );
    for d in &c.differences {
        out!("  - {d}");
    }
    bail!(
        "the rerun differs from the record in {} of {} values",
        c.differences.len(),
        c.compared
    )
}

/// Whether the snapshot of `run_dir` loads as a config folder with this orchestrator (hands,
/// objects, procedures, embodiment, workstation, protocol, each checked as at a run's start).
/// The error names the file, line and field.
pub(crate) fn snapshot_loads(run_dir: &Path) -> Result<()> {
    let snap = run_dir.join("snapshot");
    for f in NEEDED {
        if !snap.join(f).is_file() {
            bail!("it has no {f} (a run needs the protocol, embodiment and workstation)");
        }
    }
    let l = super::load::load_all(
        &snap.join("embodiment.toml"),
        Some(&snap.join("workstation.toml")),
        &snap,
    )?;
    super::load::protocol(&snap.join("protocol.toml"), &l)?;
    Ok(())
}

/// The record's start (UNIX s), from its `run_started` line.
fn run_start(events: &str) -> f64 {
    events
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|l| l["what"] == "run_started")
        .and_then(|l| l["data"]["start_unix"].as_f64())
        .unwrap_or(0.0)
}
