//! `cell-sim`: seeded simulations of the whole cell (see the library's documentation).
//!
//! - `cell-sim run --runs N [--seed S] [--mix all|none|kills|freezes|estops] [--jobs J]`: N
//!   seeded runs from S; prints the figures and every failure with its shrunk trace; exits 1 if
//!   any run broke a rule.
//! - `cell-sim replay --seed S [--mix M]`: one run again, with its trace.
//! - `cell-sim regressions [--file F]`: the seeds that once failed, which must pass.

#![forbid(unsafe_code)]

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use cell_sim::faults::Mix;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(about = "Deterministic simulation of the whole cell on one seeded clock")]
struct Cli {
    /// The configuration folder (default: found as the other binaries find it).
    #[arg(long, global = true)]
    config_dir: Option<PathBuf>,
    /// The embodiment file (default: embodiments/humanoid.toml in the config folder).
    #[arg(long, global = true)]
    embodiment: Option<PathBuf>,
    /// The protocol file (default: protocols/bimanual-transfer.toml in the config folder).
    #[arg(long, global = true)]
    protocol: Option<PathBuf>,
    /// The agents' deadman (ms).
    #[arg(long, global = true, default_value_t = 300)]
    deadman_ms: u64,
    /// How far a control loop may run ahead of a message created meanwhile (ms, below the
    /// hands' control period; see `cell_sim::baton`).
    #[arg(long, global = true, default_value_t = 5)]
    quantum_ms: u64,
    /// Let a known bug happen, to show the simulator catches it (ignore-estops, long-deadman,
    /// release-on-stop, dispatch-early, drop-events, ignore-losses, obey-replays,
    /// resume-on-heartbeat).
    #[arg(long, global = true)]
    bug: Option<cell_sim::Bug>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Many seeded runs.
    Run {
        /// How many runs (1 to 1 000 000: no runs judge nothing, and every result is kept).
        #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
        runs: u64,
        /// The first seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Which faults to draw.
        #[arg(long, default_value = "all")]
        mix: Mix,
        /// Worker threads (the results do not depend on it).
        #[arg(long)]
        jobs: Option<usize>,
        /// Write the figures as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// One run again, with its trace.
    Replay {
        /// Seed of the random draws: the same seed gives the same trials.
        #[arg(long)]
        seed: u64,
        /// Which faults to draw: all, none, kills, freezes or estops (the mix the run was drawn with).
        #[arg(long, default_value = "all")]
        mix: Mix,
    },
    /// The seeds that once failed (a file of `seed mix` lines): each must now pass.
    Regressions {
        /// The regression list (lines of `seed mix`; default: cell-sim/regressions.txt).
        #[arg(long)]
        file: Option<PathBuf>,
    },
}

fn main() {
    if let Err(e) = real_main() {
        eprintln!("cell-sim: {e:#}");
        // Refused before anything ran: a seed, mix, protocol or file that cannot be simulated.
        std::process::exit(3);
    }
}

fn real_main() -> Result<i32> {
    let cli = Cli::parse();
    let cwd = std::env::current_dir()?;
    let dir = match &cli.config_dir {
        Some(d) => d.clone(),
        None => {
            tasks::config::locate_config_dir(
                std::env::var_os("CARTESIAN_HAND_CONFIG").as_deref(),
                &cwd,
                &PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../config")),
            )?
            .path
        }
    };
    let emb = cli
        .embodiment
        .clone()
        .unwrap_or_else(|| dir.join("embodiments/humanoid.toml"));
    let proto = cli
        .protocol
        .clone()
        .unwrap_or_else(|| dir.join("protocols/bimanual-transfer.toml"));
    let setup = cell_sim::setup::Setup::load(
        &dir,
        &emb,
        &proto,
        Duration::from_millis(cli.deadman_ms),
        Duration::from_millis(cli.quantum_ms),
    )
    .context("setting up the simulation")?;
    let bug_arg = cli
        .bug
        .map(|b| {
            format!(
                " --bug {}",
                serde_json::to_string(&b)
                    .unwrap_or_default()
                    .trim_matches('"')
            )
        })
        .unwrap_or_default();
    let spec = |seed, mix| cell_sim::world::RunSpec {
        seed,
        mix,
        faults: None,
        bug: cli.bug,
    };
    let code = match cli.cmd {
        Cmd::Run {
            runs,
            seed,
            mix,
            jobs,
            json,
        } => {
            let jobs =
                jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let seeds: Vec<u64> = (0..runs).map(|k| seed.wrapping_add(k)).collect();
            let f = cell_sim::campaign::campaign(
                &setup,
                &seeds,
                mix,
                jobs,
                cli.bug,
                &format!("--mix {}{bug_arg}", mix_name(mix)),
            );
            print_figures(&f, jobs);
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_string_pretty(&f)?)
                    .with_context(|| format!("{}", p.display()))?;
            }
            i32::from(!f.failures.is_empty())
        }
        Cmd::Replay { seed, mix } => {
            let r = cell_sim::world::run(&setup, &spec(seed, mix));
            for n in &r.trace {
                println!("[{:>9.3} s] {}", n.t_ms as f64 / 1000.0, n.what);
            }
            println!("outcome: {}", r.outcome);
            println!(
                "checks: {}, virtual {:.1} s, digest {:016x}",
                r.checks, r.virtual_s, r.digest
            );
            for v in &r.violations {
                println!("VIOLATION {} at {} ms: {}", v.rule, v.t_ms, v.what);
            }
            i32::from(!r.violations.is_empty())
        }
        Cmd::Regressions { file } => {
            let file = file.unwrap_or_else(|| {
                PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/regressions.txt"))
            });
            let text =
                std::fs::read_to_string(&file).with_context(|| format!("{}", file.display()))?;
            let list = cell_sim::campaign::regressions(&file.display().to_string(), &text)
                .map_err(anyhow::Error::msg)?;
            let mut bad = 0;
            for (seed, mix) in list {
                let r = cell_sim::world::run(&setup, &spec(seed, mix));
                let ok = r.violations.is_empty();
                println!(
                    "seed {seed} ({}): {} — {}",
                    mix_name(mix),
                    if ok { "ok" } else { "FAILS" },
                    r.outcome
                );
                for v in &r.violations {
                    println!("  VIOLATION {} at {} ms: {}", v.rule, v.t_ms, v.what);
                }
                bad += usize::from(!ok);
            }
            i32::from(bad > 0)
        }
    };
    std::process::exit(code)
}

fn mix_name(m: Mix) -> &'static str {
    match m {
        Mix::None => "none",
        Mix::All => "all",
        Mix::Kills => "kills",
        Mix::Freezes => "freezes",
        Mix::EStops => "estops",
    }
}

fn print_figures(f: &cell_sim::campaign::Figures, jobs: usize) {
    println!(
        "{} runs in {:.1} s on {jobs} workers: {:.1} runs/s, {:.0} s of virtual time ({:.0}x real time)",
        f.runs,
        f.wall_s,
        f.runs_per_s,
        f.virtual_s,
        f.virtual_s / f.wall_s.max(1e-9)
    );
    println!("invariant checks: {}", f.checks);
    println!(
        "faults injected: {}",
        f.faults
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "network: {} packets, {} lost, {} duplicated, {} cut by partitions",
        f.packets, f.lost, f.duplicated, f.cut
    );
    println!(
        "outcomes: {}",
        f.outcomes
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!("failures: {}", f.failures.len());
    for x in &f.failures {
        println!("\nFAILED seed {}: {} — {}", x.seed, x.rule, x.what);
        println!("  shrunk to {} fault(s):", x.faults.len());
        for fl in &x.faults {
            println!("    at {} ms: {:?}", fl.at_ms, fl.kind);
        }
        println!("  trace:");
        for n in &x.trace {
            println!("    [{:>9.3} s] {}", n.t_ms as f64 / 1000.0, n.what);
        }
        println!("  replay: {}", x.replay);
    }
}
