//! `orchestrator campaign kill-agent|freeze-orchestrator|load`: fault and load campaigns with
//! real processes, printed as tables (`r1` and `r2`, the requirement IDs they were first named
//! for, are still accepted, with a note that they are deprecated).

mod faults;
mod load;

use std::path::PathBuf;

use super::common::DEFAULT_CONFIG_DIR;
use anyhow::{bail, Result};

#[derive(clap::Args, Clone)]
pub(crate) struct CampaignArgs {
    /// Which campaign: kill-agent (SIGKILL a hand agent at a random moment), freeze-orchestrator
    /// (SIGSTOP the orchestrator at a random moment), load (the demo on a busy computer).
    pub(crate) which: String,
    /// How many trials.
    #[arg(long, default_value_t = 100)]
    pub(crate) trials: usize,
    /// Seed of the random draws: the same seed gives the same trials.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
    /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
    /// checkout the binary was built from (the first of these that has hands/).
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR), hide_default_value = true)]
    pub(crate) config_dir: PathBuf,
    /// `load`: the demo's time scale.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) time_scale: f64,
    /// `load`: the conditions (none, cpu, disk, both), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "cpu,disk,both")]
    pub(crate) loads: Vec<String>,
}

/// `orchestrator campaign r1|r2`: runs the trials and prints the table; a failed campaign is an error.
pub(crate) fn campaign(a: CampaignArgs) -> Result<()> {
    let CampaignArgs {
        which,
        trials,
        seed,
        config_dir,
        time_scale,
        loads,
    } = a;
    use faults::{agent_bin, percentile, r1, r2};
    let bin = agent_bin()?;
    let which = match which.as_str() {
        "r1" => deprecated("r1", "kill-agent"),
        "r2" => deprecated("r2", "freeze-orchestrator"),
        w => w,
    };
    match which {
        "kill-agent" => {
            let f = r1(&bin, &config_dir, trials, seed)?;
            out!("R1: SIGKILL one hand agent at a random moment of bimanual-transfer (sim, 10x, seed {seed})");
            out!("| trials | runs not succeeded | survivor held an object at the kill | still holding (world grip >= weight) | released |");
            out!("|---|---|---|---|---|");
            out!("| {} | {} | {} | {} | {} |", f[0], f[1], f[2], f[3], f[4]);
            if f[1] != f[0] || f[4] != 0 {
                bail!("R1 failed");
            }
        }
        "freeze-orchestrator" => {
            let r = r2(&bin, &config_dir, trials, seed)?;
            out!("R2: SIGSTOP the orchestrator at a random moment of bimanual-transfer (sim, 1x, deadman 300 ms, seed {seed})");
            out!("| trials | agents moving at the freeze | stopped by the deadman | agent's heartbeat age at its stop p50 / p99 (ms) | SIGSTOP -> stopped seen p50 / p99 (wall ms) | resumed after SIGCONT |");
            out!("|---|---|---|---|---|---|");
            out!(
                "| {} | {} | {} | {:.0} / {:.0} | {:.0} / {:.0} | {} |",
                r.trials,
                r.moving,
                r.stopped,
                percentile(&r.age_ms, 50.0),
                percentile(&r.age_ms, 99.0),
                percentile(&r.seen_ms, 50.0),
                percentile(&r.seen_ms, 99.0),
                r.resumed
            );
            if r.stopped != r.moving || r.resumed != 0 {
                bail!("R2 failed");
            }
        }
        "load" => {
            use load::{load, Load};
            if !(time_scale.is_finite() && (0.01..=1000.0).contains(&time_scale)) {
                bail!("--time-scale {time_scale}: must be between 0.01 and 1000");
            }
            let conditions = loads
                .iter()
                .map(|l| {
                    Load::parse(l).ok_or_else(|| {
                        anyhow::anyhow!("--loads: `{l}` is not none, cpu, disk or both")
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
            let rows = load(&config_dir, trials, time_scale, &conditions)?;
            let deadman = protocol::deploy::DEFAULT_DEADMAN_MS as f64;
            out!("load: the demo at {time_scale}x under load, {trials} runs each ({cores} cores; deadman {deadman} ms)");
            out!("| load | runs | succeeded | heartbeat gap p99 / max, worst run (ms) | control-tick jitter, worst hand (ms) | achieved time scale, slowest hand | heartbeat thread |");
            out!("|---|---|---|---|---|---|---|");
            let mut ok = true;
            for r in &rows {
                out!(
                    "| {} | {} | {} | {:.1} / {:.1} | {:.1} | {:.1}x | {} |",
                    r.load.describe(cores),
                    r.runs,
                    r.succeeded,
                    r.gap_p99_ms,
                    r.gap_max_ms,
                    r.tick_jitter_ms,
                    r.achieved_min,
                    r.priority
                );
                for f in &r.failures {
                    out!("  {f}");
                }
                ok &= r.succeeded == r.runs && r.gap_p99_ms < deadman / 3.0;
            }
            if !ok {
                bail!("load campaign failed (targets: every run succeeds; heartbeat gap p99 below a third of the deadman)");
            }
        }
        other => {
            return Err(super::exit::ended(
                super::exit::Code::BadInput,
                format!(
                    "unknown campaign `{other}` (kill-agent, freeze-orchestrator, load; \
                     servo-faults and estop are `hand-agent campaign`)"
                ),
            ))
        }
    }
    Ok(())
}

/// An old campaign name: said to be deprecated, and the new one used.
fn deprecated(old: &str, new: &'static str) -> &'static str {
    eprintln!("note: `campaign {old}` is deprecated: it is `campaign {new}`");
    new
}
