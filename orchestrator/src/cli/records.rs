//! Run records after the fact: `replay`, `report`, `verify`, `runs list|show|prune`.

use std::path::{Path, PathBuf};

use super::common::DEFAULT_CONFIG_DIR;
use super::load::load_hands;
use super::{runtime, shutdown_signal};
use anyhow::{bail, Context, Result};
use clap::Subcommand;

#[derive(clap::Args, Clone)]
pub(crate) struct ReplayArgs {
    /// A run's record folder (runs/<id>).
    pub(crate) run_dir: PathBuf,
    /// Address the replay's page is served on (host:port).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub(crate) serve: String,
    /// Times the recorded pace.
    #[arg(long, default_value_t = 1.0)]
    pub(crate) speed: f64,
    /// Exit when the record has been played (default: serve until Ctrl-C).
    #[arg(long)]
    pub(crate) exit_at_end: bool,
    /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
    /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
    /// checkout the binary was built from (the first of these that has hands/).
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR), hide_default_value = true)]
    pub(crate) config_dir: PathBuf,
}

#[derive(Subcommand)]
pub(crate) enum RunsCmd {
    /// Every run: start time, protocol, outcome, and whether its record verifies.
    List {
        /// Where run records go (one folder per run).
        #[arg(long, default_value = "runs")]
        runs_dir: PathBuf,
    },
    /// One run: its summary, what it was planned from, and its verification.
    Show {
        /// A run's record folder (runs/<id>).
        run_dir: PathBuf,
    },
    /// Delete old runs: beyond the newest N (--keep), or started longer ago than D
    /// (--older-than 30d; both: runs that are both). A record that fails verification is kept
    /// unless --force.
    Prune {
        /// Where run records go (one folder per run).
        #[arg(long, default_value = "runs")]
        runs_dir: PathBuf,
        /// Keep the newest N runs (with --older-than: delete only runs that are both).
        #[arg(long)]
        keep: Option<usize>,
        /// Delete runs that started longer ago than this (e.g. 36h, 7d, 90m).
        #[arg(long, value_parser = orchestrator::runs::parse_age)]
        older_than: Option<f64>,
        /// Also delete records that do not verify (never one still being written).
        #[arg(long)]
        force: bool,
        /// Say what would be deleted; delete nothing.
        #[arg(long)]
        dry_run: bool,
    },
}

/// `orchestrator replay RUN_DIR`: the record played into the live page.
pub(crate) fn replay(a: ReplayArgs) -> Result<()> {
    let ReplayArgs {
        run_dir,
        serve,
        speed,
        exit_at_end,
        config_dir,
    } = a;
    if !(speed.is_finite() && (0.01..=10000.0).contains(&speed)) {
        return Err(super::exit::ended(
            super::exit::Code::BadInput,
            format!("--speed {speed}: must be between 0.01 and 10000"),
        ));
    }
    let file = run_dir.join("events.jsonl");
    let text =
        std::fs::read_to_string(&file).with_context(|| format!("reading {}", file.display()))?;
    let run = run_dir
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let hands = load_hands(&config_dir)?;
    runtime()?.block_on(async {
        let v = orchestrator::view::replay(
            text,
            &run,
            &serve,
            speed,
            orchestrator::view::travel(&hands),
        )
        .await
        .with_context(|| format!("--serve {serve}"))?;
        out!("replay of {run} at {speed}x: {}", v.url());
        let mut rx = v.hub.subscribe();
        if exit_at_end {
            while let Ok(m) = rx.recv().await {
                if matches!(m, orchestrator::view::hub::ViewMsg::ReplayEnded { .. }) {
                    out!("replay ended");
                    break;
                }
            }
        } else {
            shutdown_signal().await;
        }
        anyhow::Ok(())
    })?;
    Ok(())
}

/// `orchestrator report RUN_DIR`.
pub(crate) fn report(run_dir: &Path) -> Result<()> {
    let w = orchestrator::report::write(run_dir)?;
    out!("{}", w.file.display());
    if !w.problems.is_empty() {
        for p in &w.problems {
            eprintln!("{}: {p}", run_dir.display());
        }
        bail!(
            "the record is damaged or incomplete ({} problems); the report shows what could be read",
            w.problems.len()
        );
    }
    Ok(())
}

/// `orchestrator verify RUN_DIR [--key FILE]`.
pub(crate) fn verify(run_dir: &Path, key: Option<&Path>) -> Result<()> {
    if !run_dir.is_dir() {
        return Err(super::exit::ended(
            super::exit::Code::BadInput,
            format!("{}: no such run directory", run_dir.display()),
        ));
    }
    let trusted = key
        .map(orchestrator::record::sign::trusted_key)
        .transpose()?;
    match orchestrator::runs::verify_dir_with(run_dir, trusted.as_deref()) {
        Ok(v) => {
            if let Err(e) = super::rerun::snapshot_loads(run_dir) {
                bail!(
                    "{}: the record is intact ({} lines, its {} snapshot files match), but its snapshot no longer loads with this orchestrator ({}): {e:#}",
                    run_dir.display(),
                    v.lines,
                    v.snapshot_files,
                    env!("CARGO_PKG_VERSION")
                );
            }
            out!(
                "{}: OK: {} lines, chain head {}, summary.json matches the record's end, {} snapshot files match; {}",
                run_dir.display(),
                v.lines,
                v.head,
                v.snapshot_files,
                v.signed
            );
            Ok(())
        }
        Err(e) => Err(super::exit::ended(
            super::exit::Code::RecordDamaged,
            e.to_string(),
        )),
    }
}

/// `orchestrator runs list|show|prune`.
pub(crate) fn runs(cmd: RunsCmd) -> Result<()> {
    use orchestrator::runs;
    match cmd {
        RunsCmd::List { runs_dir } => {
            let all = runs::list(&runs_dir).map_err(|e| anyhow::anyhow!(e))?;
            out!(
                "{:<44} {:<17} {:<20} {:<9} outcome",
                "run",
                "started",
                "protocol",
                "record"
            );
            for r in &all {
                out!(
                    "{:<44} {:<17} {:<20} {:<9} {}",
                    r.id,
                    runs::utc(r.start_unix),
                    r.protocol,
                    r.verified.as_ref().err().map_or("ok", |e| e.word()),
                    r.outcome
                );
            }
            let count = |w: &str| {
                all.iter()
                    .filter(|r| r.verified.as_ref().err().is_some_and(|e| e.word() == w))
                    .count()
            };
            out!(
                "{} runs: {} BROKEN (do not verify), {} unended (intact, the run did not end), {} foreign (another protocol version)",
                all.len(),
                count("BROKEN"),
                count("unended"),
                count("foreign")
            );
        }
        RunsCmd::Show { run_dir } => {
            let s: serde_json::Value = serde_json::from_slice(
                &std::fs::read(run_dir.join("summary.json"))
                    .with_context(|| format!("{}: no summary.json", run_dir.display()))?,
            )
            .with_context(|| format!("{}: summary.json is not JSON", run_dir.display()))?;
            for k in [
                "run",
                "protocol",
                "embodiment",
                "outcome",
                "reason",
                "makespan_s",
            ] {
                if let Some(v) = s.get(k).filter(|v| !v.is_null()) {
                    out!("{k:<12} {v}");
                }
            }
            let events = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap_or_default();
            for (k, v) in runs::provenance(&events) {
                out!("{k:<12} {v}");
            }
            if let Some(nodes) = s["nodes"].as_array() {
                for n in nodes {
                    out!(
                        "  {:<18} {:<12} {}",
                        n["id"].as_str().unwrap_or("?"),
                        n["status"].as_str().unwrap_or("?"),
                        n["reason"].as_str().unwrap_or("")
                    );
                }
            }
            match runs::verify_dir(&run_dir) {
                Ok(v) => out!(
                    "record       OK ({} lines, {} snapshot files, head {}; {})",
                    v.lines,
                    v.snapshot_files,
                    v.head,
                    v.signed
                ),
                Err(e) => {
                    out!("record       {e}");
                    return Err(super::exit::ended(
                        super::exit::Code::RecordDamaged,
                        "the record does not verify",
                    ));
                }
            }
        }
        RunsCmd::Prune {
            runs_dir,
            keep,
            older_than,
            force,
            dry_run,
        } => {
            if keep.is_none() && older_than.is_none() {
                bail!("say what to prune: --keep N, --older-than D, or both");
            }
            let all = runs::list(&runs_dir).map_err(|e| anyhow::anyhow!(e))?;
            let rule = runs::PruneRule {
                keep,
                older_than_s: older_than,
                force,
            };
            let now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64());
            let (delete, spared) = runs::plan_prune(&all, rule, now);
            for (i, why) in &spared {
                out!("{}: {why}", all[*i].id);
            }
            for &i in &delete {
                if dry_run {
                    out!("{}: would delete", all[i].id);
                } else {
                    std::fs::remove_dir_all(&all[i].dir)
                        .with_context(|| format!("deleting {}", all[i].dir.display()))?;
                    out!("{}: deleted", all[i].id);
                }
            }
            out!(
                "{} {}, {} kept",
                delete.len(),
                if dry_run { "to delete" } else { "deleted" },
                all.len() - delete.len()
            );
        }
    }
    Ok(())
}
