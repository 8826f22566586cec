//! Command-line parsing and `main` of the `hand-agent` binary; each subcommand's work is in a
//! file of its own under `cli/` (bring-up, demo and emulator, evaluation and campaigns, jog,
//! the model, setup, tune).

mod bringup;
mod campaign;
mod emulate;
mod evaluate;
mod jog;
mod model;
mod setup;
mod tune;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand, ValueEnum};

use hand_agent::backend::{self, AnyHand};
use hand_agent::demo::{grasp_sequence, DemoWorld, GraspReport, GRASP_EFFORT};
use hand_agent::emulator::{self, EmulatorThread, Pty};
use hand_agent::eval::{self as evaluation, EvalBus, EvalOptions, Perturb};
use hand_agent::sim::{Noise, ServoBank};
use tasks::config::BackendKind;
use tasks::{Calibration, HandConfig};

use emulate::*;
use evaluate::*;
use model::*;

const EMBEDDED_HAND: &str = include_str!("../../config/hands/left.toml");
const EMBEDDED_CALIBRATION: &str = include_str!("../../config/hands/left.calibration.toml");

#[derive(Parser)]
#[command(name = "hand-agent", version, about = "Runs one Cartesian Hand")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum BusKind {
    /// In-memory simulated bus on virtual time.
    Sim,
    /// The servo-bus emulator on a real pseudo-terminal, through `serialport`, on wall-clock time.
    Pty,
}

#[derive(Subcommand)]
enum Command {
    /// Home the hand, close both grippers on a tube and its cap, hold, and print what it felt.
    Demo {
        /// Hand config (default: the embedded config/hands/left.toml and its calibration).
        #[arg(long)]
        config: Option<PathBuf>,
        /// The bus: sim (in memory, virtual time) or pty (the servo emulator on a real pseudo-terminal).
        #[arg(long, value_enum, default_value = "sim")]
        bus: BusKind,
        /// Seconds to hold the grasp after contact.
        #[arg(long, default_value_t = 1.0)]
        hold: f64,
        /// Also write the report as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Play HLS servos on a pseudo-terminal linked at PATH until killed.
    Emulate {
        /// Where to symlink the pty device (open it like a USB-serial adapter).
        #[arg(long)]
        link: PathBuf,
        /// Hand config whose geometry and calibration the simulated hand copies.
        #[arg(long)]
        config: Option<PathBuf>,
        /// First servo ID of a hand on this bus; repeat for several hands (default: the config's).
        #[arg(long = "first-id")]
        first_ids: Vec<u8>,
        /// An object between the jaws of servo ID: ID=WIDTH_MM (repeatable).
        #[arg(long = "object", value_parser = parse_object)]
        objects: Vec<(u8, f64)>,
        /// Object stiffness in N/mm.
        #[arg(long, default_value_t = 80.0)]
        stiffness: f64,
        /// A servo ID that never answers (repeatable).
        #[arg(long)]
        silent: Vec<u8>,
        /// Corrupt the checksum of every Nth reply.
        #[arg(long, default_value_t = 0)]
        corrupt_every: u32,
        /// Put garbage bytes before every Nth reply burst.
        #[arg(long, default_value_t = 0)]
        garbage_every: u32,
        /// Bit-error rate on the line, both ways (e.g. 1e-3).
        #[arg(long, default_value_t = 0.0)]
        ber: f64,
        /// Let hands' IDs overlap: two servos then answer one ID (to rehearse a clash for scan).
        #[arg(long)]
        allow_clash: bool,
        /// When replies go out: at once, or no sooner than the bytes would take on a real bus
        /// at the servos' baud (10 bits per byte), plus return delay and processing time.
        #[arg(long, value_enum, default_value = "instant")]
        pace: emulator::Pace,
    },
    /// Print the hand model: joints, limits, Jacobian, workspace boxes, rack force.
    Model {
        /// Hand file (default: the embedded config/hands/left.toml).
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Print a URDF of the hand: 7 prismatic joints within the config's limits, fingertips and
    /// pads as boxes (frames: see tasks/src/urdf.rs).
    Urdf {
        /// Hand file (default: the embedded config/hands/left.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Attach the hand to an embodiment's flange with its mount: `panda` (the Panda's
        /// `panda_link8`), or an embodiment file.
        #[arg(long)]
        mount: Option<String>,
        /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
        /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
        /// checkout the binary was built from (the first of these that has hands/).
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR), hide_default_value = true)]
        config_dir: PathBuf,
    },
    /// Print the primitive vocabulary (Table II) and the actuation-state enumeration.
    Primitives,
    /// Print the completion script of this command for a shell (e.g. `hand-agent completions
    /// zsh > ~/.zfunc/_hand-agent`).
    Completions {
        /// The shell.
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
    /// Serve one hand as a zenoh peer until killed (commands, state, events, liveliness).
    Run(hand_agent::agent::run_cli::RunArgs),
    /// Fault campaigns on the simulated hand: r6 (e-stops at random moments), r4 (servo faults).
    Campaign {
        /// Which campaign: estop (an e-stop at a random moment of a procedure) or servo-faults
        /// (a servo fault at a random moment and joint). `r6` and `r4` are deprecated names.
        which: String,
        /// How many trials.
        #[arg(long, default_value_t = 1000)]
        trials: usize,
        /// Seed of the random draws: the same seed gives the same trials.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
        /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
        /// checkout the binary was built from (the first of these that has hands/).
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR), hide_default_value = true)]
        config_dir: PathBuf,
    },
    /// Run the object evaluation (Table I): every object, N trials, judged from the simulated world.
    Eval {
        /// Folder with hands/, procedures/ and objects/.
        ///
        /// Default: the folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else
        /// the checkout the binary was built from (the first of these that has hands/).
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR), hide_default_value = true)]
        config_dir: PathBuf,
        /// Hand file (default: <config-dir>/hands/left.toml).
        #[arg(long)]
        hand: Option<PathBuf>,
        /// How many trials.
        #[arg(long, default_value_t = 10)]
        trials: usize,
        /// Write the results as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Seeded variation per trial, overriding the holder's defaults (pose=0.5 mm, tilt=1 deg,
        /// size=1 %, noise=1 count): e.g. pose=3,size=5.
        #[arg(long, value_parser = parse_perturb, conflicts_with = "exact")]
        perturb: Option<Perturb>,
        /// No variation: every trial replays the nominal one exactly.
        #[arg(long)]
        exact: bool,
        /// Seed of the random draws: the same seed gives the same trials.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The bus: sim (in memory, virtual time) or pty (the servo emulator on a real pseudo-terminal).
        #[arg(long, value_enum, default_value = "sim")]
        bus: BusKind,
        /// With `--bus pty`: when the emulator's replies go out (`wire`: as a real bus's would).
        #[arg(long, value_enum, default_value = "instant")]
        pace: emulator::Pace,
        /// Only this object (repeatable).
        #[arg(long = "object")]
        only: Vec<String>,
        /// Run the pose-error sweep 0..=5 mm (step 1) and print success per level.
        #[arg(long)]
        sweep: bool,
        /// Skip homing and trust the calibration's zeros (a hand that kept power).
        #[arg(long)]
        no_home: bool,
        /// Trials run at once (0: one per core with `--bus sim`, one with `--bus pty`). Each
        /// trial is seeded on its own, so the results do not depend on it.
        #[arg(long, default_value_t = 0)]
        jobs: usize,
    },
    /// Find an object's procedure parameters in simulation, from its category's template.
    Tune(tune::TuneArgs),
    /// Setup trials of an object on a live agent, judged by the operator (at most 5); writes
    /// the object file once a trial is accepted, and setup.jsonl.
    Setup(setup::SetupArgs),
    /// Find the servos on a bus: ping IDs 0..=253 at each baud, read each one's model,
    /// position, supply voltage, temperature and status; name ID clashes.
    Scan(bringup::ScanArgs),
    /// Give one servo a new ID (identified first; EEPROM unlocked, written, locked, checked).
    SetId(bringup::SetIdArgs),
    /// Guided: give each joint's servo its ID, q0..q6, one servo connected at a time.
    AssignIds(bringup::AssignIdsArgs),
    /// Home a real hand and compare its zeros with the calibration; `--write` saves them.
    Calibrate(bringup::CalibrateArgs),
    /// Move one joint at a time by hand in a terminal UI (a port, the emulator, or a live agent).
    Jog(jog::JogArgs),
}

pub(crate) const DEFAULT_CONFIG_DIR: &str = hand_agent::DEFAULT_CONFIG_DIR;

fn parse_perturb(s: &str) -> Result<Perturb, String> {
    parse_perturb_over(s, Perturb::HOLDER)
}

/// `KEY=VALUE,...` over `base`: the keys given replace base's figures, the others stay.
pub(crate) fn parse_perturb_over(s: &str, base: Perturb) -> Result<Perturb, String> {
    let mut p = base;
    for kv in s.split(',').filter(|kv| !kv.trim().is_empty()) {
        let (k, v) = kv
            .split_once('=')
            .ok_or(format!("`{kv}`: expected KEY=VALUE"))?;
        let v: f64 = v.trim().parse().map_err(|e| format!("`{kv}`: {e}"))?;
        if !(v.is_finite() && v >= 0.0) {
            return Err(format!("`{kv}`: must be >= 0"));
        }
        match k.trim() {
            "pose" => p.pose_mm = v,
            "size" => p.size_pct = v,
            "tilt" => p.tilt_deg = v,
            "noise" if v.fract() == 0.0 && v <= 100.0 => p.noise_counts = v as u8,
            "noise" => return Err(format!("`{kv}`: a whole number of counts, at most 100")),
            other => {
                return Err(format!(
                    "unknown perturbation `{other}` (pose, size, tilt, noise)"
                ))
            }
        }
    }
    Ok(p)
}

pub(crate) fn parse_object(s: &str) -> Result<(u8, f64), String> {
    let (id, w) = s.split_once('=').ok_or("expected ID=WIDTH_MM")?;
    let id = id
        .trim()
        .parse()
        .map_err(|e| format!("servo ID `{id}`: {e}"))?;
    let w: f64 = w.trim().parse().map_err(|e| format!("width `{w}`: {e}"))?;
    if w.is_nan() || w <= 0.0 {
        return Err(format!("width {w} must be > 0"));
    }
    Ok((id, w))
}

/// Loads a hand config and its calibration, or the embedded default.
fn load(config: Option<&Path>) -> Result<(HandConfig, Option<Calibration>)> {
    match config {
        Some(p) => {
            let cfg = HandConfig::load(p)?;
            let cal = backend::calibration(&cfg)?;
            Ok((cfg, cal))
        }
        None => {
            let cfg = HandConfig::parse(EMBEDDED_HAND, Path::new("config/hands/left.toml"))?;
            let cal = Calibration::parse(EMBEDDED_CALIBRATION, &cfg.calibration_file)?;
            Ok((cfg, Some(cal)))
        }
    }
}

/// A tool that chose its own exit status, or failed with an error (printed after `who:`).
fn exit_code(who: &str, r: Result<ExitCode>) -> ExitCode {
    r.unwrap_or_else(|e| {
        eprintln!("{who}: {e:#}");
        ExitCode::from(code_of(&e))
    })
}

/// Exit code 3: refused before anything moved (a file, a name or a state that makes it unsafe).
pub(crate) const REFUSED: u8 = 3;

/// A command line refused before anything ran (exit code [`REFUSED`]).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub(crate) struct Refused(pub(crate) String);

/// The exit code of an error (docs/exit-codes.md): a refused file or name is 3, anything else 1.
fn code_of(e: &anyhow::Error) -> u8 {
    let refused = e.chain().any(|c| {
        c.is::<tasks::ConfigError>() || c.is::<tasks::name::NameError>() || c.is::<Refused>()
    });
    if refused {
        REFUSED
    } else {
        1
    }
}

pub fn main() -> ExitCode {
    agent_runtime::net::init_logging();
    let cli = Cli::parse();
    let r = match cli.command {
        Command::Tune(a) => return exit_code("hand-agent", tune::run(a)),
        Command::Setup(a) => return exit_code("hand-agent setup", setup::run(a)),
        Command::Scan(a) => return exit_code("hand-agent scan", bringup::scan(a)),
        Command::SetId(a) => return exit_code("hand-agent set-id", bringup::set_id(a)),
        Command::Jog(a) => return exit_code("hand-agent jog", jog::run(a)),
        Command::Calibrate(a) => return exit_code("hand-agent calibrate", bringup::calibrate(a)),
        Command::AssignIds(a) => return exit_code("hand-agent assign-ids", bringup::assign_ids(a)),
        Command::Demo {
            config,
            bus,
            hold,
            json,
        } => demo(config.as_deref(), bus, hold, json.as_deref()),
        Command::Emulate {
            link,
            config,
            first_ids,
            objects,
            stiffness,
            silent,
            corrupt_every,
            garbage_every,
            ber,
            allow_clash,
            pace,
        } => {
            if !(ber.is_finite() && (0.0..=0.1).contains(&ber)) {
                eprintln!("hand-agent: --ber {ber}: must be between 0 and 0.1");
                return ExitCode::FAILURE;
            }
            emulate(
                &link,
                config.as_deref(),
                Hands {
                    first_ids: &first_ids,
                    allow_clash,
                    pace,
                },
                &objects,
                stiffness,
                &silent,
                Noise {
                    corrupt_every,
                    garbage_every,
                    ber,
                    seed: 1,
                },
            )
        }
        Command::Model { config } => model(config.as_deref()),
        Command::Urdf {
            config,
            mount,
            config_dir,
        } => urdf(config.as_deref(), mount.as_deref(), &config_dir),
        Command::Campaign {
            which,
            trials,
            seed,
            config_dir,
        } => campaign(&which, trials, seed, &config_dir),
        Command::Primitives => primitives(),
        Command::Completions { shell } => completions(shell),
        Command::Run(a) => hand_agent::agent::run_cli::run(a).map_err(anyhow::Error::from),
        Command::Eval {
            config_dir,
            hand,
            trials,
            json,
            perturb,
            seed,
            bus,
            pace,
            only,
            sweep,
            no_home,
            exact,
            jobs,
        } => eval(EvalArgs {
            pace,
            no_home,
            jobs,
            config_dir,
            hand,
            trials,
            json,
            perturb: if exact {
                Perturb::EXACT
            } else {
                perturb.unwrap_or(Perturb::HOLDER)
            },
            seed,
            bus,
            only,
            sweep,
        }),
    };
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("hand-agent: {e:#}");
            ExitCode::from(code_of(&e))
        }
    }
}
