//! Command-line parsing and the subcommands of the `hand-agent` binary ([`tune`] and [`setup`]
//! in their own files).

mod bringup;
mod jog;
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
        Command::Run(a) => hand_agent::agent::run_cli::run(a),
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

fn demo(config: Option<&Path>, bus: BusKind, hold: f64, json: Option<&Path>) -> Result<()> {
    if !(hold.is_finite() && (0.0..=3600.0).contains(&hold)) {
        bail!("--hold {hold}: must be between 0 and 3600 seconds");
    }
    let (cfg, cal) = load(config)?;
    let world = DemoWorld::default();
    let mut bank = backend::sim_bank(&cfg, cal.as_ref());
    world.place(&mut bank, cfg.spec.first_id);
    let wall = Instant::now();
    let mut emu = None;
    let mut hand: AnyHand = match bus {
        BusKind::Sim => backend::connect_sim(&cfg, Arc::new(Mutex::new(bank)))?,
        BusKind::Pty => {
            let link =
                std::env::temp_dir().join(format!("hand-agent-demo-{}.pty", std::process::id()));
            let e = EmulatorThread::spawn(&link, bank)?;
            let h = backend::connect_serial(&cfg, &link, BackendKind::Emulated)?;
            emu = Some(e);
            h
        }
    };
    out!(
        "hand `{}`: servo IDs {}..={} found on the {} bus; torque limit {}",
        cfg.spec.name,
        cfg.spec.first_id,
        cfg.spec.first_id + 6,
        match bus {
            BusKind::Sim => "simulated in-memory",
            BusKind::Pty => "pty-emulated serial",
        },
        cfg.spec.torque_limit
    );
    out!(
        "world: {:.1} mm tube body between the base jaws, {:.1} mm cap between the aux jaws",
        world.base_width_mm,
        world.aux_width_mm
    );
    let r = grasp_sequence(&mut hand, Duration::from_secs_f64(hold)).context("demo sequence")?;
    print_report(&r, &world);
    out!(
        "bus: {} transactions, {} retries, {} timeouts, {} bytes out, {} bytes in; {} ticks over {:.2} s hand time, {:.2} s wall time",
        r.bus.transactions, r.bus.retries, r.bus.timeouts, r.bus.tx_bytes, r.bus.rx_bytes, r.ticks, r.hand_time_s,
        wall.elapsed().as_secs_f64()
    );
    if let Some(p) = json {
        std::fs::write(p, serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    drop(hand);
    if let Some(e) = emu {
        e.stop()?;
    }
    Ok(())
}

fn print_report(r: &GraspReport, w: &DemoWorld) {
    let turns: Vec<String> = r
        .calibration_turns
        .iter()
        .map(|t| t.map_or("-".into(), |t| format!("{t:+}")))
        .collect();
    out!(
        "homed: zero counts {:?} (turns vs calibration: {})",
        r.zero_raw,
        turns.join(" ")
    );
    out!(
        "base jaw (q0): contact at {:.2} mm -> felt width {:.2} mm (object {:.1} mm, squeezed at effort {})",
        r.base_contact_mm,
        r.base_width_mm(),
        w.base_width_mm,
        GRASP_EFFORT
    );
    out!(
        "aux jaw (q4):  contact at {:.2} mm -> felt width {:.2} mm (object {:.1} mm)",
        r.aux_contact_mm,
        r.aux_width_mm(),
        w.aux_width_mm
    );
    out!(
        "held {:.1} s on standing orders: q0 {:.2} mm, q4 {:.2} mm",
        r.hold_s,
        r.base_after_hold_mm,
        r.aux_after_hold_mm
    );
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: nix::libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// The emulated hands' first IDs, and whether they may overlap (a rehearsed ID clash).
struct Hands<'a> {
    first_ids: &'a [u8],
    allow_clash: bool,
    pace: emulator::Pace,
}

fn emulate(
    link: &Path,
    config: Option<&Path>,
    hands: Hands<'_>,
    objects: &[(u8, f64)],
    stiffness: f64,
    silent: &[u8],
    noise: Noise,
) -> Result<()> {
    let Hands {
        first_ids,
        allow_clash,
        pace,
    } = hands;
    let (cfg, cal) = load(config)?;
    let mut bank = ServoBank::new();
    let firsts = if first_ids.is_empty() {
        vec![cfg.spec.first_id]
    } else {
        first_ids.to_vec()
    };
    for &first in &firsts {
        let mut p = backend::sim_params(&cfg, cal.as_ref());
        p.first_id = first;
        bank.add_hand(&p);
    }
    let mut ids: Vec<u8> = bank.servos.iter().map(|s| s.id()).collect();
    ids.sort_unstable();
    if ids.windows(2).any(|w| w[0] == w[1]) {
        if !allow_clash {
            bail!("two emulated hands share servo IDs: {firsts:?} overlap (--allow-clash to rehearse an ID clash)");
        }
        eprintln!("hand-agent emulate: hands {firsts:?} overlap: those IDs answer twice");
    }
    for &(id, w) in objects {
        if bank.servo(id).is_none() {
            bail!("--object {id}={w}: no emulated servo has ID {id}");
        }
        bank.place_between_jaws(id, w, stiffness);
    }
    for &id in silent {
        bank.servo_mut(id)
            .with_context(|| format!("--silent {id}: no such servo"))?
            .silent = true;
    }
    bank.noise = noise;
    for sig in [
        nix::sys::signal::Signal::SIGINT,
        nix::sys::signal::Signal::SIGTERM,
    ] {
        // SAFETY: the handler only stores to an atomic.
        unsafe { nix::sys::signal::signal(sig, nix::sys::signal::SigHandler::Handler(on_signal)) }?;
    }
    let mut pty = Pty::open(link)?;
    out!(
        "emulating {} HLS servos (IDs {:?}) on {} -> {}{}",
        ids.len(),
        ids,
        pty.device.display(),
        link.display(),
        match pace {
            emulator::Pace::Instant => String::new(),
            emulator::Pace::Wire => format!(", paced to a {} baud wire", bank.line_baud()),
        }
    );
    use std::io::Write;
    std::io::stdout().flush()?;
    let bank = Mutex::new(bank);
    emulator::serve(&mut pty, &bank, &STOP, pace)?;
    let b = bank.lock().expect("bank");
    eprintln!(
        "emulator stopped: {} instructions handled, {} malformed dropped",
        b.handled, b.malformed
    );
    Ok(())
}

fn urdf(config: Option<&Path>, mount: Option<&str>, config_dir: &Path) -> Result<()> {
    let (cfg, _) = load(config)?;
    let m = match mount {
        None => None,
        Some(m) => Some(mount_of(m, &cfg.spec.name, config_dir)?),
    };
    out_part!("{}", tasks::urdf::urdf(&cfg.spec, m.as_ref()));
    Ok(())
}

/// The fixed mount of the hand on an embodiment's flange (`panda`: `embodiments/panda.toml`).
fn mount_of(which: &str, hand: &str, config_dir: &Path) -> Result<tasks::urdf::Mount> {
    let (file, parent) = match which {
        "panda" => (config_dir.join("embodiments/panda.toml"), "panda_link8"),
        f => (PathBuf::from(f), "flange"),
    };
    let emb = arm_adapters::Embodiment::load(&file, &[hand.to_string()])
        .with_context(|| format!("--mount {which}"))?;
    let arm = emb.arms.iter().find(|a| a.hand == hand).with_context(|| {
        format!(
            "--mount {which}: no arm of `{}` carries hand `{hand}`",
            emb.name
        )
    })?;
    let t = arm.mount.translation.vector;
    let (r, p, y) = arm.mount.rotation.euler_angles();
    Ok(tasks::urdf::Mount {
        parent: parent.into(),
        xyz: [t.x, t.y, t.z],
        rpy: [r, p, y],
    })
}

fn model(config: Option<&Path>) -> Result<()> {
    let (cfg, _) = load(config)?;
    let s = &cfg.spec;
    out!(
        "hand `{}` ({} servos, IDs {}..={})",
        s.name,
        s.servo_model,
        s.first_id,
        s.first_id + 6
    );
    out!("joint  role            axis  travel   limits         max speed  effort floor  home");
    for j in &s.joints {
        out!(
            "{:<6} {:<15} {:<5} {:>5.1} mm [{:>4.1}, {:>4.1}] mm  {:>5.1} mm/s  {:>12}  {:?}",
            j.name,
            j.role.key(),
            j.role.axis(),
            j.travel_mm,
            j.min_mm,
            j.max_mm,
            j.max_speed_mm_s,
            j.effort_floor,
            j.home
        );
    }
    let jac = tasks::hand::jacobian();
    out!(
        "fingertip Jacobian p = J q (12x7), rank {}:{}",
        jac.rank(1e-9),
        jac
    );
    let (b, a) = s.workspace_boxes();
    let (bs, as_) = (b.size(), a.size());
    out!(
        "fingertip workspace: base {:.0} x {:.0} x {:.0} mm, aux {:.0} x {:.0} x {:.0} mm",
        bs.x,
        bs.y,
        bs.z,
        as_.x,
        as_.y,
        as_.z
    );
    out!(
        "transmission: {:.2} counts/mm; rack force at stall {:.0} N; no-load speed {:.1} mm/s",
        s.counts_per_mm,
        s.rack_force_n(),
        s.no_load_speed_mm_s
    );
    Ok(())
}

/// A shell's completion script on stdout (a closed stdout is an error, never a panic).
fn completions(shell: clap_complete::Shell) -> Result<()> {
    use clap::CommandFactory;
    use std::io::Write;
    let mut script = vec![];
    clap_complete::generate(shell, &mut Cli::command(), "hand-agent", &mut script);
    std::io::stdout().write_all(&script)?;
    Ok(())
}

fn primitives() -> Result<()> {
    use tasks::primitive::{enumerate_patterns, Gripper, Primitive};
    out!(
        "{:<6} {:<26} {:<24} {:<24}",
        "Prim.",
        "Function",
        "DoFs (base role)",
        "DoFs (aux role)"
    );
    for p in Primitive::ALL {
        let q = |g| {
            let v: Vec<String> = p
                .representative_dofs(g)
                .iter()
                .map(|j| format!("q{j}"))
                .collect();
            if v.is_empty() {
                "-".to_string()
            } else {
                v.join(",")
            }
        };
        out!(
            "{:<6} {:<26} {:<24} {:<24}",
            p.label(),
            p.function(),
            q(Gripper::Base),
            q(Gripper::Aux)
        );
    }
    let c = enumerate_patterns();
    out!();
    out!(
        "binary actuation states (2^7):              {}",
        c.binary_states
    );
    out!(
        "paired-motion states (5 groups, 2^5):       {}",
        c.paired_states
    );
    out!(
        "with the 4 single-fingertip cases:          {}",
        c.candidate_states
    );
    out!(
        "unchanged by the base/aux exchange:         {}",
        c.exchange_invariant
    );
    out!(
        "symmetric pairs of the other paired states: {}",
        c.symmetric_pairs
    );
    out!(
        "classes ({} + {}):                          {}",
        c.exchange_invariant,
        c.symmetric_pairs,
        c.classes
    );
    out!("patterns (+1 single-fingertip class):       {}", c.patterns);
    Ok(())
}

struct EvalArgs {
    config_dir: PathBuf,
    hand: Option<PathBuf>,
    trials: usize,
    json: Option<PathBuf>,
    perturb: Perturb,
    seed: u64,
    bus: BusKind,
    pace: emulator::Pace,
    only: Vec<String>,
    sweep: bool,
    no_home: bool,
    jobs: usize,
}

/// The hand file (default `<config-dir>/hands/left.toml`) and the library under `config_dir`.
pub(crate) fn hand_and_library(
    config_dir: &Path,
    hand: Option<&Path>,
) -> Result<(HandConfig, tasks::object::Library)> {
    let hand_file = hand.map_or_else(|| config_dir.join("hands/left.toml"), Path::to_path_buf);
    let cfg = HandConfig::load(&hand_file)?;
    let lib = tasks::object::Library::load(config_dir, &cfg.spec)?;
    Ok((cfg, lib))
}

fn eval(a: EvalArgs) -> Result<()> {
    let (cfg, lib) = hand_and_library(&a.config_dir, a.hand.as_deref())?;
    for o in &a.only {
        if !lib.objects.iter().any(|x| &x.name == o) {
            bail!(
                "no object named `{o}` in {}",
                a.config_dir.join("objects").display()
            );
        }
    }
    let bus = match (a.bus, a.pace) {
        (BusKind::Sim, emulator::Pace::Instant) => EvalBus::Sim,
        (BusKind::Sim, emulator::Pace::Wire) => {
            bail!("--pace wire paces the pty emulator: use it with --bus pty")
        }
        (BusKind::Pty, pace) => EvalBus::Pty(pace),
    };
    let opt = |perturb| EvalOptions {
        trials: a.trials,
        perturb,
        seed: a.seed,
        bus,
        only: a.only.clone(),
        home: !a.no_home,
        jobs: a.jobs,
    };
    if a.sweep {
        out!("{:>8} {:>8} {:>10}", "pose mm", "size %", "success");
        let mut rows = vec![];
        for mm in 0..=5 {
            let p = Perturb {
                pose_mm: f64::from(mm),
                ..a.perturb
            };
            let r = evaluation::evaluate(&cfg, &lib, &opt(p))?;
            out!(
                "{:>8} {:>8} {:>5}/{:<4} ({:.1} %)",
                mm,
                p.size_pct,
                r.total_successes,
                r.total_trials,
                100.0 * r.total_successes as f64 / r.total_trials.max(1) as f64
            );
            rows.push(r);
        }
        if let Some(path) = &a.json {
            std::fs::write(path, serde_json::to_string_pretty(&rows)?)
                .with_context(|| format!("writing {}", path.display()))?;
        }
        return Ok(());
    }
    let r = evaluation::evaluate(&cfg, &lib, &opt(a.perturb))?;
    out_part!("{}", evaluation::table(&r));
    if let Some(path) = &a.json {
        std::fs::write(path, serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// R6's target for the travel of a free joint after an e-stop arrives (mm).
const R6_FREE_TRAVEL_MM: f64 = 0.5;

/// An old campaign name: said to be deprecated, and the new one used.
fn deprecated(old: &str, new: &'static str) -> &'static str {
    eprintln!("note: `campaign {old}` is deprecated: it is `campaign {new}`");
    new
}

fn campaign(which: &str, trials: usize, seed: u64, config_dir: &Path) -> Result<()> {
    use hand_agent::campaign::{percentile, r4, r6};
    let cfg = HandConfig::load(config_dir.join("hands/left.toml"))?;
    let lib = tasks::object::Library::load(config_dir, &cfg.spec)?;
    let which = match which {
        "r6" => deprecated("r6", "estop"),
        "r4" => deprecated("r4", "servo-faults"),
        w => w,
    };
    match which {
        "estop" => {
            use hand_agent::campaign::R6Case;
            out!("R6: e-stop at random moments of `centrifuge_tube_50ml` (sim, seed {seed}); free: no object pushed back on the joint at arrival");
            out!("| moments | trials | arrival -> hold written p50 / p99 / max (hand ms) | control tick | free joint travel after arrival p50 / p99 / max (mm) | goal changed after | motion accepted while latched | jaw opened | released |");
            out!("|---|---|---|---|---|---|---|---|---|");
            let mut ok = true;
            for case in [R6Case::Any, R6Case::Closing] {
                let r = r6(&cfg, &lib, trials, seed, case)?;
                let (l, f) = (&r.latency_ms, &r.free_travel_mm);
                out!(
                    "| {} | {} | {:.1} / {:.1} / {:.1} | {:.0} ms | {:.3} / {:.3} / {:.3}{} | {} | {} | {} | {} |",
                    match case {
                        R6Case::Any => "any",
                        R6Case::Closing => "a jaw closing through free space",
                    },
                    r.trials,
                    percentile(l, 50.0),
                    percentile(l, 99.0),
                    l.last().copied().unwrap_or(f64::NAN),
                    r.tick_ms,
                    percentile(f, 50.0),
                    percentile(f, 99.0),
                    f.last().copied().unwrap_or(f64::NAN),
                    r.free_travel_joint
                        .map(|j| format!(" (q{j})"))
                        .unwrap_or_default(),
                    r.goal_changed_after,
                    r.accepted_while_latched,
                    r.jaw_opened,
                    r.released
                );
                ok &= r.trials > 0
                    && r.goal_changed_after == 0
                    && r.accepted_while_latched == 0
                    && r.jaw_opened == 0
                    && r.released == 0
                    && l.last().is_some_and(|m| *m <= r.tick_ms + 1e-6)
                    && f.last().is_some_and(|m| *m <= R6_FREE_TRAVEL_MM);
            }
            if !ok {
                bail!("R6 failed (targets: hold within one tick, free travel <= {R6_FREE_TRAVEL_MM} mm, nothing changed, accepted, opened or released)");
            }
        }
        "servo-faults" => {
            let rows = r4(&cfg, &lib, trials, seed)?;
            out!("R4: servo faults injected mid-procedure on random joints (sim, seed {seed})");
            out!("| fault | trials | typed fault naming the joint | complete ticks before the typed fault (0: the next read) | goal writes to it after | other joints moved | other jaw opened |");
            out!("|---|---|---|---|---|---|---|");
            let mut ok = true;
            for r in &rows {
                out!(
                    "| {} | {} | {} | {} | {} | {} | {} |",
                    r.fault,
                    r.trials,
                    r.typed,
                    r.max_ticks,
                    r.goal_writes_after,
                    r.others_moved,
                    r.jaw_opened
                );
                ok &= r.typed == r.trials
                    && r.max_ticks <= 1
                    && r.goal_writes_after == 0
                    && r.others_moved == 0
                    && r.jaw_opened == 0;
            }
            if !ok {
                bail!("R4 failed");
            }
        }
        other => {
            return Err(Refused(format!(
                "unknown campaign `{other}` (estop, servo-faults; kill-agent and \
                 freeze-orchestrator are `orchestrator campaign`)"
            ))
            .into())
        }
    }
    Ok(())
}
