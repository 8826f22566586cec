//! `hand-agent scan`, `set-id` and `assign-ids`: the first things to run on a new hand's bus
//! (the decisions are in [`feetech::scan`] and [`hand_agent::assign`]; this opens the port, asks
//! and prints).

use std::io::BufRead;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Args;

use feetech::model::HL3915;
use feetech::scan::{self, Found, LISTEN, MAX_ID};
use feetech::{FeetechBus, SerialLink, ServoBus};
use hand_agent::assign::{self, JointPlan};
use tasks::config::BackendKind;

#[derive(Args)]
pub struct ScanArgs {
    /// The serial device (a USB adapter, or an emulator's link).
    #[arg(long)]
    port: String,
    /// Bauds to try, in order.
    #[arg(long, value_delimiter = ',', default_values_t = [1_000_000u32, 500_000, 115_200])]
    baud: Vec<u32>,
    /// Also write what was found as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args)]
pub struct SetIdArgs {
    /// Serial device of the servo bus (e.g. /dev/ttyUSB0).
    #[arg(long)]
    port: String,
    /// The baud the servo speaks (new HLS servos: 1 000 000).
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
    /// The servo's ID now.
    #[arg(long)]
    from: u8,
    /// The ID to give it.
    #[arg(long)]
    to: u8,
}

#[derive(Args)]
pub struct AssignIdsArgs {
    /// Serial device of the servo bus (e.g. /dev/ttyUSB0).
    #[arg(long)]
    port: String,
    /// The baud the servos speak (new HLS servos: 1 000 000).
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
    /// The hand whose IDs to give (first_id + joint index); default `<config-dir>/hands/left.toml`.
    #[arg(long)]
    hand: Option<PathBuf>,
    /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
    /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
    /// checkout the binary was built from (the first of these that has hands/).
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(crate::cli::DEFAULT_CONFIG_DIR), hide_default_value = true)]
    config_dir: PathBuf,
}

#[derive(Args)]
pub struct CalibrateArgs {
    /// The real hand's serial adapter.
    #[arg(long)]
    port: String,
    /// The hand file (its calibration file is written beside it, as the file names it).
    #[arg(long)]
    hand: PathBuf,
    /// Write the calibration (without it, only home and compare).
    #[arg(long)]
    write: bool,
    /// Home even though a jaw is squeezing something (homing opens every jaw: take the object
    /// out first).
    #[arg(long)]
    i_have_emptied_the_hand: bool,
}

fn open(port: &str, baud: u32) -> Result<FeetechBus<SerialLink>> {
    if !(9_600..=4_000_000).contains(&baud) {
        bail!("{baud} baud is not one a Feetech servo speaks (9 600 to 1 000 000)");
    }
    let link = SerialLink::open_adapter(port, baud)
        .with_context(|| format!("{port} is not a serial port this computer can open"))?;
    Ok(FeetechBus::new(link, Duration::from_millis(20), 2))
}

fn line(f: &Found) -> String {
    let opt = |v: Option<String>| v.unwrap_or_else(|| "-".into());
    format!(
        "{:>4} {:>8} {:>9} {:>7} {:>6}  {}",
        f.id,
        opt(f.model.map(|m| format!("{m:#06x}"))),
        opt(f.position.map(|p| p.to_string())),
        opt(f.voltage_v.map(|v| format!("{v:.1} V"))),
        opt(f.temperature_c.map(|t| format!("{t} C"))),
        match (&f.problem, f.faults.is_empty()) {
            (Some(p), _) => format!("!! {p}"),
            (None, true) => "ok".into(),
            (None, false) => f.faults.join(", "),
        }
    )
}

/// A short-lived bench tool piped into `head` ends quietly, as Unix tools do, instead of
/// panicking on the closed pipe (the agent keeps Rust's ignored SIGPIPE: its sockets need it).
fn quiet_on_closed_pipe() {
    // SAFETY: restoring the default disposition of one signal, before any thread starts.
    unsafe {
        nix::libc::signal(nix::libc::SIGPIPE, nix::libc::SIG_DFL);
    }
}

pub fn scan(a: ScanArgs) -> Result<ExitCode> {
    quiet_on_closed_pipe();
    let mut all = vec![];
    let mut problems = 0;
    for &baud in &a.baud {
        let mut bus = open(&a.port, baud)?;
        let found = scan::scan(&mut bus, 0..=MAX_ID, LISTEN, Some(&HL3915))
            .with_context(|| format!("scanning {} at {baud} baud", a.port))?;
        for t in &bus.link().tuning {
            out!("{}: {t}", a.port);
        }
        out!(
            "{} at {baud} baud: {} servo ID(s) answer",
            a.port,
            found.len()
        );
        // One ping round trip, timed: the latency the control loop will see.
        if let Some(f) = found.iter().find(|f| !f.clash()) {
            let t0 = std::time::Instant::now();
            if bus.ping(f.id).is_ok() {
                let ms = t0.elapsed().as_secs_f64() * 1000.0;
                out!("ping round trip to ID {}: {ms:.2} ms", f.id);
                let timer = feetech::lowlat::lower_latency_timer(
                    std::path::Path::new("/sys"),
                    std::path::Path::new(&a.port),
                );
                if let Some(w) = feetech::lowlat::slow_ping_advice(ms, &timer) {
                    eprintln!("hand-agent scan: warning: {w}");
                }
            }
        }
        if !found.is_empty() {
            out!(
                "{:>4} {:>8} {:>9} {:>7} {:>6}  status",
                "id",
                "model",
                "position",
                "supply",
                "temp"
            );
        }
        for f in &found {
            out!("{}", line(f));
            problems += usize::from(f.problem.is_some());
        }
        all.push(serde_json::json!({"baud": baud, "servos": found}));
    }
    if let Some(j) = &a.json {
        std::fs::write(j, serde_json::to_string_pretty(&all)?)
            .with_context(|| format!("writing {}", j.display()))?;
    }
    let total: usize = all
        .iter()
        .map(|b| b["servos"].as_array().map_or(0, |v| v.len()))
        .sum();
    if total == 0 {
        eprintln!(
            "hand-agent scan: no servo answered on {} at {:?} baud: check the servos' supply (the HLS needs its rated voltage, not USB power), the adapter's data wiring and that it is a half-duplex TTL adapter",
            a.port, a.baud
        );
        return Ok(ExitCode::FAILURE);
    }
    if problems > 0 {
        eprintln!("hand-agent scan: {problems} servo(s) need attention (marked !!)");
        return Ok(ExitCode::FAILURE);
    }
    Ok(ExitCode::SUCCESS)
}

pub fn set_id(a: SetIdArgs) -> Result<ExitCode> {
    quiet_on_closed_pipe();
    let mut bus = open(&a.port, a.baud)?;
    scan::set_id(&mut bus, a.from, a.to, LISTEN, &HL3915)
        .with_context(|| format!("set-id {} -> {} on {}", a.from, a.to, a.port))?;
    out!(
        "servo {} is now ID {} (EEPROM unlocked, ID written, locked; {} answers, {} does not)",
        a.from,
        a.to,
        a.to,
        a.from
    );
    Ok(ExitCode::SUCCESS)
}

/// Walks through the joints q0..q6: for each, the operator connects its servo and presses Enter;
/// the bus is scanned and the one new servo given the joint's ID (see [`assign::plan_joint`]).
/// `s` skips a joint, `q` (or the end of input) stops. Exit 0 only if every joint has its ID.
pub fn assign_ids(a: AssignIdsArgs) -> Result<ExitCode> {
    quiet_on_closed_pipe();
    let file = a
        .hand
        .clone()
        .unwrap_or_else(|| a.config_dir.join("hands/left.toml"));
    let cfg = tasks::HandConfig::load(&file)?;
    let ids = cfg.spec.servo_ids();
    out!(
        "assign-ids: hand `{}` ({}) takes IDs {}..={}. Connect one servo at a time, in joint order; servos already done may stay on the chain.",
        cfg.spec.name,
        file.display(),
        ids[0],
        ids[ids.len() - 1]
    );
    let stdin = std::io::stdin();
    let mut lines = stdin.lock().lines();
    let mut done: Vec<u8> = vec![];
    'joints: for (j, &target) in ids.iter().enumerate() {
        let joint = format!("q{j} ({})", cfg.spec.joints[j].name);
        loop {
            out!("{joint}: connect its servo, then press Enter (s: skip, q: quit)");
            let answer = match lines.next() {
                Some(l) => l.context("reading the answer")?,
                None => break 'joints,
            };
            match answer.trim() {
                "q" => break 'joints,
                "s" => continue 'joints,
                _ => {}
            }
            let mut bus = match open(&a.port, a.baud) {
                Ok(b) => b,
                Err(e) => {
                    out!("{joint}: {e:#}");
                    continue;
                }
            };
            let found = scan::scan(&mut bus, 0..=MAX_ID, LISTEN, Some(&HL3915))
                .with_context(|| format!("scanning {}", a.port))?;
            match assign::plan_joint(&found, target, &done) {
                JointPlan::Assign { from, to } => {
                    match scan::set_id(&mut bus, from, to, LISTEN, &HL3915) {
                        Ok(()) => {
                            out!("{joint}: servo {from} is now ID {to}; label it {joint}");
                            done.push(to);
                            continue 'joints;
                        }
                        Err(e) => out!("{joint}: {e}"),
                    }
                }
                JointPlan::AlreadySet(id) => {
                    out!("{joint}: already ID {id}");
                    done.push(id);
                    continue 'joints;
                }
                JointPlan::NoneConnected => out!(
                    "{joint}: no new servo answers at {} baud: check its supply and its data wire",
                    a.baud
                ),
                JointPlan::Several(found) => out!(
                    "{joint}: IDs {found:?} answer: connect only this joint's servo (besides the ones done: {done:?})"
                ),
                JointPlan::Refused(why) => out!("{joint}: {why}"),
            }
        }
    }
    let left: Vec<String> = (0..ids.len())
        .filter(|&j| !done.contains(&ids[j]))
        .map(|j| format!("q{j}"))
        .collect();
    out!("assign-ids: IDs set: {done:?}; not done: {left:?}");
    if left.is_empty() {
        out!("assign-ids: every joint has its ID; run `hand-agent scan --port {}` to check the whole chain", a.port);
        Ok(ExitCode::SUCCESS)
    } else {
        Ok(ExitCode::FAILURE)
    }
}

/// Homes the hand on `--port` and prints each joint's zero (raw counts) against the calibration
/// on file; `--write` saves them as the calibration. The port is opened as real hardware: only
/// a real hand's homing may write a calibration.
pub fn calibrate(a: CalibrateArgs) -> Result<ExitCode> {
    quiet_on_closed_pipe();
    let cfg = tasks::HandConfig::load(&a.hand)?;
    let old = hand_agent::backend::calibration(&cfg)?;
    let mut hand =
        hand_agent::backend::connect_serial(&cfg, a.port.as_ref(), BackendKind::Hardware)
            .with_context(|| format!("connecting to the hand on {}", a.port))?;
    let loaded: Vec<&str> = [(0usize, "base"), (4, "aux")]
        .into_iter()
        .filter(|&(j, _)| hand.inherited()[j].loaded)
        .map(|(_, g)| g)
        .collect();
    if !loaded.is_empty() && !a.i_have_emptied_the_hand {
        eprintln!(
            "calibrate: refused: the {} jaw(s) of hand `{}` are squeezing something, and homing \
             opens every jaw: it would drop what they hold. Take it out of the hand, then run \
             again with --i-have-emptied-the-hand",
            loaded.join(" and "),
            cfg.spec.name
        );
        return Ok(ExitCode::from(crate::cli::REFUSED));
    }
    out!("calibrate: homing hand `{}` on {} (each joint seeks its hard stop slowly, then parks at mid-travel)", cfg.spec.name, a.port);
    let homed = hand.home_at_start().context("homing")?;
    out!(
        "{:>6} {:>10} {:>12} {:>8}",
        "joint",
        "zero",
        "on file",
        "turns"
    );
    for (j, h) in homed.iter().enumerate() {
        out!(
            "{:>6} {:>10} {:>12} {:>8}",
            format!("q{j}"),
            h.zero_raw,
            old.as_ref()
                .map_or("-".to_string(), |c| c.zero_counts[j].to_string()),
            h.turns_vs_calibration
                .map_or("-".to_string(), |t| format!("{t:+}"))
        );
    }
    if !a.write {
        out!(
            "calibrate: nothing written (--write saves these zeros to {})",
            cfg.calibration_file.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    hand.save_calibration(&cfg.calibration_file)
        .with_context(|| format!("writing {}", cfg.calibration_file.display()))?;
    out!("calibrate: wrote {}", cfg.calibration_file.display());
    Ok(ExitCode::SUCCESS)
}
