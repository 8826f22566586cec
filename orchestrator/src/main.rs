//! `orchestrator`: the command line of the orchestrator.
//!
//! - `orchestrator demo`: two simulated hand agents and the bimanual protocol, on loopback;
//! - `orchestrator run PROTOCOL --embodiment FILE --deployment FILE`: agents already running;
//! - `orchestrator check PROTOCOL --embodiment FILE`: validate and predict, no motion;
//! - `orchestrator agents`: live agents and their state;
//! - `orchestrator arm fk|ik|check`: the arm adapters.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Context, Result};
use arm_adapters::pose::{parse_pose, PoseOut};
use arm_adapters::workstation::{plan_holder, plan_pair, Workstation};
use arm_adapters::{Embodiment, IkOptions};
use clap::{Parser, Subcommand};
use tasks::object::Library;
use tasks::HandConfig;

#[macro_use]
extern crate hand_agent;

mod cli {
    pub mod rerun;
}

const DEFAULT_CONFIG_DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../config");

#[derive(Parser)]
#[command(
    name = "orchestrator",
    version,
    about = "Orchestrates Cartesian Hands and the arms that carry them"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the bimanual transfer on two simulated hand agents (separate processes, zenoh peers on
    /// loopback): open the tube || prepare the pipette -> position the arms -> dispense -> close.
    Demo(DemoArgs),
    /// Run a protocol on agents that are already running (possibly on other computers).
    Run {
        protocol: PathBuf,
        #[arg(long)]
        embodiment: PathBuf,
        #[arg(long)]
        workstation: Option<PathBuf>,
        #[arg(long)]
        deployment: PathBuf,
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR))]
        config_dir: PathBuf,
        #[arg(long, default_value = "runs")]
        runs_dir: PathBuf,
        #[command(flatten)]
        serve: ServeArgs,
    },
    /// Validate a protocol and print its predicted timeline; nothing moves.
    Check {
        protocol: PathBuf,
        #[arg(long)]
        embodiment: PathBuf,
        #[arg(long)]
        workstation: Option<PathBuf>,
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR))]
        config_dir: PathBuf,
    },
    /// List live hand agents and their state.
    Agents {
        #[command(flatten)]
        net: NetArgs,
    },
    /// The deployment's zenoh router (every process its client), with the deployment's TLS
    /// and access control. `--print-config` writes the equivalent JSON5 for a stock `zenohd`.
    Router {
        #[arg(long)]
        deployment: PathBuf,
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR))]
        config_dir: PathBuf,
        #[arg(long)]
        print_config: bool,
    },
    /// Issue a CA (reused if DIR has one) and a certificate per name, for mutual TLS. Names are
    /// roles: router, orchestrator, operator, agent-<hand>.
    Certs {
        #[arg(long)]
        out: PathBuf,
        /// Comma-separated common names.
        #[arg(long, value_delimiter = ',', required = true)]
        names: Vec<String>,
        /// Validity in days from now (negative: already expired, for refusal tests).
        #[arg(long, default_value_t = 365, allow_hyphen_values = true)]
        days: i64,
    },
    /// Pause a run: each hand finishes its current primitive step and holds, arms stop at their
    /// next waypoint, nothing new is dispatched.
    Pause(RunControlArgs),
    /// Resume a paused run where it stood.
    Resume(RunControlArgs),
    /// Abort a run: everything stops, grasps are kept, the run ends `aborted`.
    Abort(RunControlArgs),
    /// Emergency stop: every agent stops within a control tick and latches until `reset`.
    Estop {
        #[arg(long, default_value = "operator e-stop")]
        reason: String,
        #[command(flatten)]
        net: NetArgs,
    },
    /// Clear a hand's latched e-stop, fault or stop (after checking the cell). Refused while
    /// the e-stop is still being published.
    Reset {
        #[arg(long)]
        hand: String,
        #[command(flatten)]
        net: NetArgs,
    },
    /// Fault campaigns on the bimanual transfer with real processes: r1 (SIGKILL a hand agent at
    /// random moments), r2 (SIGSTOP the orchestrator at random moments, time scale 1).
    Campaign {
        which: String,
        #[arg(long, default_value_t = 100)]
        trials: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR))]
        config_dir: PathBuf,
    },
    /// Serve the live web page of the cell's runs as a separate zenoh client (default role
    /// operator). Read-only unless --control.
    View {
        #[command(flatten)]
        net: NetArgs,
        #[arg(long, default_value = "127.0.0.1:8080")]
        listen: String,
        /// Enable the pause, resume, abort and e-stop buttons (for this computer; remote
        /// browsers need the token printed at start).
        #[arg(long)]
        control: bool,
    },
    /// Play a run record back into the live view (read-only).
    Replay {
        run_dir: PathBuf,
        #[arg(long, default_value = "127.0.0.1:8080")]
        serve: String,
        /// Times the recorded pace.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Exit when the record has been played (default: serve until Ctrl-C).
        #[arg(long)]
        exit_at_end: bool,
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR))]
        config_dir: PathBuf,
    },
    /// Rewrite a run's self-contained report (`<RUN_DIR>/report.html`) from its record. Names
    /// each file and line it could not read and renders the rest (exit status 1 then).
    Report { run_dir: PathBuf },
    /// Check a run record: its hash chain line by line, that summary.json closes it and is the
    /// record's own end, and that the snapshot's files are the ones recorded. Prints OK, or the
    /// first thing that breaks it (exit status 1).
    Verify { run_dir: PathBuf },
    /// Run a record's snapshot again (its protocol, embodiment, workstation, hands, objects
    /// and procedures, not today's files) on simulated agents, and compare the outcome with
    /// the record: verdicts, node order, measurements and the world at the end, within stated
    /// tolerances. Prints the differences (exit status 1 if any).
    Rerun {
        run_dir: PathBuf,
        /// On simulated agents: the only rerun there is (a rerun never moves real hardware).
        #[arg(long, required = true)]
        sim: bool,
        /// Robot seconds per wall second (default: the record's).
        #[arg(long)]
        time_scale: Option<f64>,
        /// Where the rerun's own record goes.
        #[arg(long, default_value = "runs")]
        runs_dir: PathBuf,
        /// The hand-agent binary (default: next to this one).
        #[arg(long)]
        agent_bin: Option<PathBuf>,
    },
    /// The runs folder: list the records, show one, prune old ones.
    Runs {
        #[command(subcommand)]
        cmd: RunsCmd,
    },
    /// Arm kinematics and approach planning for an embodiment.
    Arm {
        #[command(subcommand)]
        cmd: ArmCmd,
    },
}

/// What `demo` runs: the protocol on one simulated agent per hand (separate processes) on
/// loopback; `rerun` runs a record's snapshot this way.
#[derive(clap::Args, Clone)]
struct DemoArgs {
    /// Protocol file (default: the bimanual transfer).
    #[arg(long)]
    protocol: Option<PathBuf>,
    /// Embodiment (default: humanoid); its workstation is workstations/<name>-bench.toml.
    #[arg(long)]
    embodiment: Option<PathBuf>,
    #[arg(long)]
    workstation: Option<PathBuf>,
    /// Robot seconds per wall second for the simulated hands and arms.
    #[arg(long, default_value_t = 10.0)]
    time_scale: f64,
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR))]
    config_dir: PathBuf,
    /// The hand-agent binary (default: next to this one).
    #[arg(long)]
    agent_bin: Option<PathBuf>,
    /// Where run records go.
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Through a zenoh router (an `orchestrator router` process on loopback, every process
    /// its client) instead of peer to peer.
    #[arg(long)]
    router: bool,
    #[command(flatten)]
    serve: ServeArgs,
}

/// How to reach the cell: a deployment, or endpoints.
#[derive(clap::Args, Clone)]
struct NetArgs {
    #[arg(long)]
    deployment: Option<PathBuf>,
    /// Zenoh endpoints to connect to (repeatable; instead of a deployment).
    #[arg(long)]
    connect: Vec<String>,
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR))]
    config_dir: PathBuf,
    /// Which of the deployment's roles (certificates) this process is: orchestrator or operator
    /// (default: orchestrator; operator for `view`).
    #[arg(long)]
    role: Option<String>,
}

/// The live view of a run.
#[derive(clap::Args, Clone)]
struct ServeArgs {
    /// Serve the live web page of this run on ADDR (e.g. 127.0.0.1:8080).
    #[arg(long, value_name = "ADDR")]
    serve: Option<String>,
    /// With --serve: enable the pause, resume, abort and e-stop buttons.
    #[arg(long, requires = "serve")]
    control: bool,
}

#[derive(clap::Args, Clone)]
struct RunControlArgs {
    /// The run id (printed when the run starts; also its record folder's name).
    run: String,
    #[arg(long)]
    reason: Option<String>,
    #[command(flatten)]
    net: NetArgs,
}

impl NetArgs {
    /// The zenoh options and the token.
    fn resolve(&self) -> Result<(hand_agent::agent::ZenohOptions, Option<String>)> {
        self.resolve_as("orchestrator")
    }

    fn resolve_as(
        &self,
        default_role: &str,
    ) -> Result<(hand_agent::agent::ZenohOptions, Option<String>)> {
        match &self.deployment {
            Some(d) => {
                let role = match self.role.as_deref().unwrap_or(default_role) {
                    "orchestrator" => tasks::deploy::Role::Orchestrator,
                    "operator" => tasks::deploy::Role::Operator,
                    r => bail!("--role {r}: must be orchestrator or operator"),
                };
                let dep = orchestrator::deploy::Deployment::load(d, &self.config_dir)?;
                Ok((hand_agent::net::options_for(&dep, &role)?, dep.token))
            }
            None if self.connect.is_empty() => {
                bail!("give --deployment or --connect to reach the cell")
            }
            None => Ok((
                hand_agent::agent::ZenohOptions {
                    connect: self.connect.clone(),
                    ..Default::default()
                },
                None,
            )),
        }
    }
}

/// Runs the deployment's router until SIGINT/SIGTERM. Exits non-zero if it cannot listen.
async fn router(z: &hand_agent::agent::ZenohOptions) -> Result<()> {
    let session = zenoh::open(z.config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh router: {e}"))?;
    out!(
        "router {} listening on {}{}{}",
        session.zid(),
        z.listen.join(", "),
        if z.tls.is_some() { " (mutual TLS)" } else { "" },
        if z.acl.is_some() {
            " (access control on)"
        } else {
            ""
        },
    );
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
    let _ = session.close().await;
    Ok(())
}

/// Who is asking (for the record): user@host.
fn who() -> String {
    let host = std::fs::read_to_string("/etc/hostname").unwrap_or_default();
    format!("{}@{}", os_user(), host.trim())
}

/// This process's user: `USER` or `LOGNAME`, else its uid's name in /etc/passwd, else "uid N".
fn os_user() -> String {
    use std::os::unix::fs::MetadataExt;
    if let Some(u) = ["USER", "LOGNAME"]
        .iter()
        .find_map(|k| std::env::var(k).ok().filter(|u| !u.is_empty()))
    {
        return u;
    }
    let Ok(uid) = std::fs::metadata("/proc/self").map(|m| m.uid()) else {
        return "unknown".into();
    };
    std::fs::read_to_string("/etc/passwd")
        .unwrap_or_default()
        .lines()
        .find_map(|l| {
            let f: Vec<&str> = l.split(':').collect();
            (f.len() > 2 && f[2] == uid.to_string()).then(|| f[0].to_string())
        })
        .unwrap_or_else(|| format!("uid {uid}"))
}

/// Who this process is, as the record names the sender of its commands: the common name of its
/// certificate under mutual TLS (`cn=orchestrator`), else the OS user and host.
fn subject(z: &hand_agent::agent::ZenohOptions) -> String {
    match &z.tls {
        Some(files) => match tasks::deploy::tls::subject(files) {
            Ok(cn) => format!("cn={cn}"),
            Err(e) => format!("{} (certificate unreadable: {e})", who()),
        },
        None => who(),
    }
}

/// Puts one message on a key expression and waits a moment so it is delivered.
async fn put_once(
    zenoh: &hand_agent::agent::ZenohOptions,
    key: &str,
    payload: Vec<u8>,
) -> Result<()> {
    let session = zenoh::open(zenoh.config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    // Let the session find its peers before publishing.
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    session
        .put(key, payload)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    let _ = session.close().await;
    Ok(())
}

fn run_control(a: RunControlArgs, action: tasks::protocol::RunAction) -> Result<()> {
    let (z, _) = a.net.resolve()?;
    let msg = tasks::protocol::RunControl {
        version: tasks::protocol::VERSION,
        run: a.run.clone(),
        action,
        reason: a.reason,
        by: Some(subject(&z)),
    };
    let key = tasks::protocol::run_control(&a.run);
    runtime()?.block_on(put_once(&z, &key, tasks::protocol::encode(&msg)))?;
    out!("{action:?} sent to run `{}` on {key}", a.run);
    Ok(())
}

#[derive(Subcommand)]
enum RunsCmd {
    /// Every run: start time, protocol, outcome, and whether its record verifies.
    List {
        #[arg(long, default_value = "runs")]
        runs_dir: PathBuf,
    },
    /// One run: its summary, what it was planned from, and its verification.
    Show { run_dir: PathBuf },
    /// Delete old runs: beyond the newest N (--keep), or started longer ago than D
    /// (--older-than 30d; both: runs that are both). A record that fails verification is kept
    /// unless --force.
    Prune {
        #[arg(long, default_value = "runs")]
        runs_dir: PathBuf,
        #[arg(long)]
        keep: Option<usize>,
        #[arg(long, value_parser = orchestrator::runs::parse_age)]
        older_than: Option<f64>,
        #[arg(long)]
        force: bool,
        /// Say what would be deleted; delete nothing.
        #[arg(long)]
        dry_run: bool,
    },
}

#[derive(Subcommand)]
enum ArmCmd {
    /// Forward kinematics: flange and hand poses (JSON, metres, quaternion w,x,y,z).
    Fk {
        #[arg(long)]
        embodiment: PathBuf,
        #[arg(long)]
        arm: String,
        /// Joint angles in radians: q1,...,q7.
        #[arg(long, allow_hyphen_values = true)]
        joints: String,
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR))]
        config_dir: PathBuf,
    },
    /// Inverse kinematics for a hand pose in the workstation frame (x,y,z,qw,qx,qy,qz).
    Ik {
        #[arg(long)]
        embodiment: PathBuf,
        #[arg(long)]
        arm: String,
        #[arg(long, allow_hyphen_values = true)]
        pose: String,
        /// The pose is the flange's in the arm's base frame instead of the hand's in the workstation.
        #[arg(long)]
        flange: bool,
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR))]
        config_dir: PathBuf,
    },
    /// Checks every object's pre-grasp, grasp and lift (and two-hand poses) on the embodiment.
    Check {
        #[arg(long)]
        embodiment: PathBuf,
        #[arg(long)]
        workstation: PathBuf,
        #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR))]
        config_dir: PathBuf,
        /// Also write the plans as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

/// Hand agent names: the `name` of every hand config.
/// Every hand config under `<config_dir>/hands`, by hand name.
fn load_hands(config_dir: &Path) -> Result<std::collections::BTreeMap<String, HandConfig>> {
    let dir = config_dir.join("hands");
    let mut hands = std::collections::BTreeMap::new();
    for e in std::fs::read_dir(&dir).with_context(|| format!("reading {}", dir.display()))? {
        let p = e?.path();
        let is_hand = p.extension().is_some_and(|x| x == "toml")
            && !p.to_string_lossy().ends_with(".calibration.toml");
        if is_hand {
            let c = HandConfig::load(&p)?;
            hands.insert(c.spec.name.clone(), c);
        }
    }
    Ok(hands)
}

/// Hand agent names: the `name` of every hand config.
fn hand_names(config_dir: &Path) -> Result<Vec<String>> {
    Ok(load_hands(config_dir)?.into_keys().collect())
}

fn embodiment(file: &Path, config_dir: &Path) -> Result<Embodiment> {
    Ok(Embodiment::load(file, &hand_names(config_dir)?)?)
}

fn arm_of<'a>(emb: &'a Embodiment, arm: &str) -> Result<&'a arm_adapters::Arm> {
    emb.arm(arm)
        .with_context(|| format!("embodiment `{}` has no arm `{arm}`", emb.name))
}

fn parse_joints(s: &str) -> Result<Vec<f64>> {
    s.split(',')
        .map(|x| {
            x.trim()
                .parse::<f64>()
                .with_context(|| format!("joint value `{x}`"))
        })
        .collect()
}

/// Loads everything a protocol is checked against.
struct Loaded {
    emb: Embodiment,
    ws: Workstation,
    lib: Library,
    hands: std::collections::BTreeMap<String, HandConfig>,
}

fn load_all(embodiment: &Path, workstation: Option<&Path>, config_dir: &Path) -> Result<Loaded> {
    let hands = load_hands(config_dir)?;
    let names: Vec<String> = hands.keys().cloned().collect();
    let emb = Embodiment::load(embodiment, &names)?;
    let first = hands.values().next().context("no hand configs")?;
    let lib = Library::load(config_dir, &first.spec)?;
    let ws_file = match workstation {
        Some(w) => w.to_path_buf(),
        None => config_dir.join(format!("workstations/{}-bench.toml", emb.name)),
    };
    let ws = Workstation::load(&ws_file, &emb, &lib.objects)?;
    Ok(Loaded {
        emb,
        ws,
        lib,
        hands,
    })
}

fn protocol(file: &Path, l: &Loaded) -> Result<orchestrator::dag::Protocol> {
    let ctx = orchestrator::dag::Context {
        embodiment: &l.emb,
        workstation: &l.ws,
        library: &l.lib,
        hands: &l.hands,
    };
    Ok(orchestrator::dag::Protocol::load(file, &ctx)?)
}

fn print_plan(p: &orchestrator::dag::Protocol) {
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
            n.holds.iter().cloned().collect::<Vec<_>>().join(" ")
        );
    }
    out!(
        "predicted makespan {:.1} s (critical path *: {}); one after another {:.1} s",
        p.predicted_makespan_s,
        p.critical_path.join(" -> "),
        p.serial_s
    );
}

/// The run's table and figures. A closed stdout (a reader gone) loses the text, never the run's
/// exit status: these are written with `writeln!`, not `println!`, which would panic.
fn print_summary(s: &orchestrator::exec::Summary, dir: &Path) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out);
    let _ = writeln!(
        out,
        "{:<18} {:>9} {:>9} {:>9}  result",
        "node", "start s", "end s", "pred s"
    );
    for n in &s.nodes {
        let f = |v: Option<f64>| v.map(|x| format!("{x:.1}")).unwrap_or_else(|| "-".into());
        let _ = writeln!(
            out,
            "{:<18} {:>9} {:>9} {:>9.1}  {}{}",
            n.id,
            f(n.start_s),
            f(n.end_s),
            n.predicted_s,
            n.status,
            n.reason
                .as_ref()
                .map(|r| format!(": {r}"))
                .unwrap_or_default()
        );
    }
    let _ = writeln!(
            out,
        "makespan {:.1} s, predicted critical path {:.1} s, ratio {:.3}; one after another {:.1} s; wall {:.1} s at {}x",
        s.makespan_s, s.predicted_makespan_s, s.makespan_over_critical_path, s.serial_s, s.wall_s, s.time_scale
    );
    for o in &s.objects {
        let [x, y, z] = o.xyz_m;
        let place = match &o.place {
            arm_adapters::bench::Place::Holder => "in its holder".to_string(),
            arm_adapters::bench::Place::Held { arm, .. } => format!("held by arm `{arm}`"),
            arm_adapters::bench::Place::Bench { fell_m } => {
                format!("on the bench (fell {:.0} mm)", fell_m * 1000.0)
            }
        };
        let _ = writeln!(
            out,
            "object {:<24} at ({x:.3}, {y:.3}, {z:.3}) m, {place}",
            o.object
        );
    }
    for t in &s.tips {
        let _ = writeln!(
            out,
            "tip of {} in {} after `{}`: {:.2} mm off its axis, {:.1} mm below the rim, {:.2} deg",
            t.pipette, t.vessel, t.node, t.lateral_mm, t.depth_mm, t.angle_deg
        );
    }
    if !s.liquid.vessels.is_empty() {
        let v: Vec<String> =
            s.liquid
                .vessels
                .iter()
                .map(|(k, v)| format!("{k} {v:.1} µL"))
                .chain(
                    s.liquid.pipettes.iter().map(|(k, p)| {
                        format!("{k} holds {:.1} µL (set {:.1})", p.holds_ul, p.set_ul)
                    }),
                )
                .collect();
        let _ = writeln!(
            out,
            "liquid: {}; spilled {:.1} µL",
            v.join(", "),
            s.liquid.spilled_ul
        );
    }
    let _ = writeln!(out, "record: {}", dir.display());
    let _ = match &s.outcome {
        orchestrator::scheduler::Outcome::Succeeded => writeln!(out, "run `{}` succeeded", s.run),
        orchestrator::scheduler::Outcome::Unverified => writeln!(
            out,
            "run `{}` completed, UNVERIFIED: no world judged its hand nodes (hardware)",
            s.run
        ),
        orchestrator::scheduler::Outcome::Failed(r) => writeln!(out, "run `{}` FAILED: {r}", s.run),
        orchestrator::scheduler::Outcome::Aborted(r) => {
            writeln!(out, "run `{}` ABORTED: {r}", s.run)
        }
    };
}

/// Why a run's exit status is not success.
fn not_success(s: &orchestrator::exec::Summary) -> &'static str {
    match s.outcome {
        orchestrator::scheduler::Outcome::Unverified => "the run completed but is unverified",
        orchestrator::scheduler::Outcome::Aborted(_) => "the run was aborted",
        _ => "the run failed",
    }
}

fn run_id(protocol: &str) -> String {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    // A run id is a key-expression chunk and a folder name: keep it to [A-Za-z0-9_-].
    let name: String = protocol
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '-'
            }
        })
        .collect();
    format!("{name}-{}-{}", t.as_secs(), std::process::id())
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

/// The safety timing of a run.
struct Timing {
    time_scale: f64,
    discovery_s: f64,
    heartbeat_hz: f64,
    deadman_ms: u64,
    fill_patience_s: f64,
    /// The deployment's shared command token.
    token: Option<String>,
}

impl Timing {
    fn of(d: &orchestrator::deploy::Deployment) -> Timing {
        Timing {
            time_scale: d.time_scale,
            discovery_s: d.discovery_timeout_s,
            heartbeat_hz: d.heartbeat_hz,
            deadman_ms: d.deadman_ms,
            fill_patience_s: d.record_patience_s,
            token: d.token.clone(),
        }
    }
}

/// Per hand, the fingerprint of the configuration this orchestrator plans with.
fn fingerprints(
    l: &Loaded,
    config_dir: &Path,
) -> Result<std::collections::BTreeMap<String, std::collections::BTreeMap<String, String>>> {
    l.hands
        .iter()
        .map(|(h, c)| {
            Ok((
                h.clone(),
                tasks::fingerprint::fingerprint(config_dir, &c.file)?,
            ))
        })
        .collect()
}

/// Where a run's record goes, and where its files came from beyond what the loaded config
/// remembers.
struct Sources {
    runs_dir: PathBuf,
    deployment: Option<PathBuf>,
    config_dir: PathBuf,
    /// The record this run reruns, if it is a rerun.
    rerun_of: Option<serde_json::Value>,
}

/// The files a run is planned from, named as the snapshot keeps them.
fn snapshot_files(
    proto: &orchestrator::dag::Protocol,
    emb: &Embodiment,
    l: &Loaded,
    sources: &Sources,
) -> Result<Vec<orchestrator::record::SnapshotFile>> {
    use orchestrator::record::SnapshotFile;
    let file = |name: String, source: &Path| SnapshotFile {
        name,
        source: source.to_path_buf(),
        redact: false,
    };
    let mut v = vec![
        file("protocol.toml".into(), &proto.file),
        file("embodiment.toml".into(), &emb.file),
        file("workstation.toml".into(), &l.ws.file),
    ];
    if let Some(d) = &sources.deployment {
        v.push(SnapshotFile {
            redact: true,
            ..file("deployment.toml".into(), d)
        });
    }
    for c in l.hands.values() {
        for f in [&c.file, &c.calibration_file] {
            if f.exists() {
                let name = f.file_name().map(|n| n.to_string_lossy().to_string());
                v.push(file(format!("hands/{}", name.unwrap_or_default()), f));
            }
        }
    }
    for sub in ["objects", "procedures"] {
        let dir = sources.config_dir.join(sub);
        let mut names: Vec<PathBuf> = std::fs::read_dir(&dir)
            .with_context(|| format!("reading {}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        names.sort();
        for f in names {
            let name = f.file_name().map(|n| n.to_string_lossy().to_string());
            v.push(file(format!("{sub}/{}", name.unwrap_or_default()), &f));
        }
    }
    Ok(v)
}

async fn execute_on(
    zenoh: &hand_agent::agent::ZenohOptions,
    proto: orchestrator::dag::Protocol,
    emb: &Embodiment,
    timing: Timing,
    fingerprints: std::collections::BTreeMap<String, std::collections::BTreeMap<String, String>>,
    serve: (&ServeArgs, &Loaded),
    sources: &Sources,
) -> Result<orchestrator::exec::Summary> {
    let session = zenoh::open(zenoh.config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let _view = match &serve.0.serve {
        Some(addr) => {
            let v = orchestrator::view::live(
                session.clone(),
                addr,
                serve.0.control,
                &operator_name("orchestrator"),
                orchestrator::view::travel(&serve.1.hands),
                &format!("Cartesian Hand — {}", proto.name),
            )
            .await
            .with_context(|| format!("--serve {addr}"))?;
            out!("live view: {}", v.url());
            Some(v)
        }
        None => None,
    };
    let id = run_id(&proto.name);
    let record = std::sync::Arc::new(orchestrator::record::Record::create(
        &sources.runs_dir,
        &id,
    )?);
    // Before anything moves: what the run was planned from.
    let files = snapshot_files(&proto, emb, serve.1, sources)?;
    record
        .snapshot(
            &files,
            serde_json::json!({
                "orchestrator": {
                    "version": env!("CARGO_PKG_VERSION"),
                    "protocol_version": tasks::protocol::VERSION,
                },
                "command_line": std::env::args().collect::<Vec<_>>(),
                "by": subject(zenoh),
                "agent_fingerprints": &fingerprints,
                "rerun_of": sources.rerun_of,
            }),
        )
        .with_context(|| format!("writing the run's snapshot in {}", record.dir.display()))?;
    out!("run `{id}` (pause, resume, abort: `orchestrator pause|resume|abort {id}`)");
    let opts = orchestrator::exec::RunOptions {
        run_id: id,
        time_scale: timing.time_scale,
        discovery_timeout: std::time::Duration::from_secs_f64(timing.discovery_s),
        live: true,
        token: timing.token,
        heartbeat_hz: timing.heartbeat_hz,
        deadman: std::time::Duration::from_millis(timing.deadman_ms),
        fingerprints,
        fill_patience: std::time::Duration::from_secs_f64(timing.fill_patience_s),
        client: zenoh.mode == "client",
        bench: arm_adapters::bench::Bench::new(&serve.1.ws, emb, &serve.1.lib.objects),
        subject: subject(zenoh),
    };
    let dir = record.dir.clone();
    let s = orchestrator::exec::execute(&session, proto, emb, record, &opts).await;
    let _ = session.close().await;
    print_summary(&s, &dir);
    Ok(s)
}

/// Runs a demo to its end (`rerun_of`: the record it reruns, for the snapshot line); the
/// summary says how it went.
fn demo(a: DemoArgs, rerun_of: Option<serde_json::Value>) -> Result<orchestrator::exec::Summary> {
    let DemoArgs {
        protocol: pfile,
        embodiment,
        workstation,
        time_scale,
        config_dir,
        agent_bin,
        runs_dir,
        router,
        serve,
    } = a;
    let pfile = pfile.unwrap_or_else(|| config_dir.join("protocols/bimanual-transfer.toml"));
    let embodiment = embodiment.unwrap_or_else(|| config_dir.join("embodiments/humanoid.toml"));
    if !(time_scale.is_finite() && (0.01..=1000.0).contains(&time_scale)) {
        bail!("--time-scale {time_scale}: must be between 0.01 and 1000");
    }
    let l = load_all(&embodiment, workstation.as_deref(), &config_dir)?;
    out!(
        "checking {} on `{}` (every hand node simulated once) ...",
        pfile.display(),
        l.emb.name
    );
    let proto = protocol(&pfile, &l)?;
    print_plan(&proto);
    let bin = orchestrator::demo::agent_binary(agent_bin.as_deref())?;
    // A fresh token for this demo: the agents accept commands from this run only.
    let token = format!(
        "demo-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default()
            .as_nanos()
    );
    let mut agents = vec![];
    let router_ep = if router {
        let r = orchestrator::demo::spawn_router(
            &std::env::temp_dir().join(format!("cartesian-demo-router-{}", std::process::id())),
            &config_dir,
            std::time::Duration::from_secs(20),
        )?;
        out!("router on {}", r.endpoint);
        let ep = r.endpoint.clone();
        agents.push(r);
        Some(ep)
    } else {
        None
    };
    for arm in &l.emb.arms {
        let cfg = &l.hands[&arm.hand];
        out!(
            "starting hand agent `{}` (simulated, {time_scale}x) ...",
            arm.hand
        );
        agents.push(orchestrator::demo::spawn_agent(
            &bin,
            &arm.hand,
            &cfg.file,
            &config_dir,
            time_scale,
            std::time::Duration::from_secs(60),
            router_ep.as_deref(),
        )?);
    }
    let zenoh = match &router_ep {
        Some(r) => hand_agent::agent::ZenohOptions {
            mode: "client".into(),
            connect: vec![r.clone()],
            ..Default::default()
        },
        None => hand_agent::agent::ZenohOptions {
            connect: agents.iter().map(|a| a.endpoint.clone()).collect(),
            ..Default::default()
        },
    };
    out!("agents on {}", zenoh.connect.join(", "));
    let timing = Timing {
        time_scale,
        discovery_s: 10.0,
        heartbeat_hz: tasks::deploy::DEFAULT_HEARTBEAT_HZ,
        deadman_ms: tasks::deploy::DEFAULT_DEADMAN_MS,
        fill_patience_s: tasks::deploy::DEFAULT_RECORD_PATIENCE_S,
        token: Some(token),
    };
    let s = runtime()?.block_on(execute_on(
        &zenoh,
        proto,
        &l.emb,
        timing,
        fingerprints(&l, &config_dir)?,
        (&serve, &l),
        &Sources {
            runs_dir: runs_dir.clone(),
            deployment: None,
            config_dir: config_dir.clone(),
            rerun_of,
        },
    ))?;
    drop(agents);
    Ok(s)
}

/// Who presses a view's buttons: the role, the OS user and the host.
fn operator_name(role: &str) -> String {
    format!("{role} {}", who())
}

/// Waits for SIGINT or SIGTERM.
async fn shutdown_signal() {
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term => {}
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::View {
            net,
            listen,
            control,
        } => {
            let (z, _) = net.resolve_as("operator")?;
            let hands = load_hands(&net.config_dir)?;
            let role = net.role.clone().unwrap_or_else(|| "operator".into());
            runtime()?.block_on(async {
                let session = zenoh::open(z.config()?)
                    .await
                    .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
                let v = orchestrator::view::live(
                    session.clone(),
                    &listen,
                    control,
                    &operator_name(&role),
                    orchestrator::view::travel(&hands),
                    "Cartesian Hand — live view",
                )
                .await
                .with_context(|| format!("--listen {listen}"))?;
                out!(
                    "live view: {} ({})",
                    v.url(),
                    if control { "control ON" } else { "read-only" }
                );
                shutdown_signal().await;
                let _ = session.close().await;
                anyhow::Ok(())
            })?;
        }
        Command::Replay {
            run_dir,
            serve,
            speed,
            exit_at_end,
            config_dir,
        } => {
            if !(speed.is_finite() && (0.01..=10000.0).contains(&speed)) {
                bail!("--speed {speed}: must be between 0.01 and 10000");
            }
            let file = run_dir.join("events.jsonl");
            let text = std::fs::read_to_string(&file)
                .with_context(|| format!("reading {}", file.display()))?;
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
        }
        Command::Verify { run_dir } => verify(&run_dir)?,
        Command::Rerun {
            run_dir,
            sim: _,
            time_scale,
            runs_dir,
            agent_bin,
        } => cli::rerun::rerun(cli::rerun::Rerun {
            run_dir,
            time_scale,
            runs_dir,
            agent_bin,
        })?,
        Command::Runs { cmd } => runs(cmd)?,
        Command::Report { run_dir } => {
            let w = orchestrator::report::write(&run_dir)?;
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
        }
        Command::Demo(a) => {
            let s = demo(a, None)?;
            if !s.succeeded {
                bail!("{}", not_success(&s));
            }
        }
        Command::Run {
            protocol: pfile,
            embodiment,
            workstation,
            deployment,
            config_dir,
            runs_dir,
            serve,
        } => {
            let l = load_all(&embodiment, workstation.as_deref(), &config_dir)?;
            let dep = orchestrator::deploy::Deployment::load(&deployment, &config_dir)?;
            let proto = protocol(&pfile, &l)?;
            print_plan(&proto);
            let z = orchestrator::deploy::zenoh_options(&dep)?;
            let s = runtime()?.block_on(execute_on(
                &z,
                proto,
                &l.emb,
                Timing::of(&dep),
                fingerprints(&l, &config_dir)?,
                (&serve, &l),
                &Sources {
                    runs_dir: runs_dir.clone(),
                    deployment: Some(deployment.clone()),
                    config_dir: config_dir.clone(),
                    rerun_of: None,
                },
            ))?;
            if !s.succeeded {
                bail!("{}", not_success(&s));
            }
        }
        Command::Check {
            protocol: pfile,
            embodiment,
            workstation,
            config_dir,
        } => {
            let l = load_all(&embodiment, workstation.as_deref(), &config_dir)?;
            let proto = protocol(&pfile, &l)?;
            print_plan(&proto);
            out!("protocol `{}` is valid on `{}`", proto.name, l.emb.name);
        }
        Command::Router {
            deployment,
            config_dir,
            print_config,
        } => {
            let dep = orchestrator::deploy::Deployment::load(&deployment, &config_dir)?;
            let z = hand_agent::net::options_for(&dep, &tasks::deploy::Role::Router)?;
            if print_config {
                use std::io::Write;
                writeln!(
                    std::io::stdout(),
                    "{}",
                    serde_json::to_string_pretty(&z.json())?
                )
                .context("writing the config")?;
                return Ok(());
            }
            runtime()?.block_on(router(&z))?;
        }
        Command::Certs { out, names, days } => {
            let files =
                orchestrator::certs::issue(&orchestrator::certs::Request { out, names, days })?;
            for f in files {
                out!("wrote {}", f.display());
            }
        }
        Command::Agents { net } => {
            let (zenoh, token) = net.resolve()?;
            runtime()?.block_on(async {
                let session = zenoh::open(zenoh.config()?)
                    .await
                    .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
                tokio::time::sleep(std::time::Duration::from_millis(300)).await;
                let replies = session
                    .liveliness()
                    .get(tasks::protocol::ALL_HANDS_ALIVE)
                    .await
                    .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
                let mut hands = vec![];
                while let Ok(r) = replies.recv_async().await {
                    if let Ok(s) = r.result() {
                        let k = s.key_expr().as_str();
                        hands.push(
                            k.trim_start_matches("cartesian/v1/hand/")
                                .trim_end_matches("/alive")
                                .to_string(),
                        );
                    }
                }
                if hands.is_empty() {
                    out!("no live hand agents");
                }
                for h in hands {
                    let msg = tasks::protocol::ToAgent {
                        version: tasks::protocol::VERSION,
                        id: "agents".into(),
                        run: None,
                        token: token.clone(),
                        command: tasks::protocol::Command::Status,
                    };
                    match orchestrator::exec::command(
                        &session,
                        &h,
                        &msg,
                        std::time::Duration::from_secs(2),
                    )
                    .await
                    {
                        Ok(r) => {
                            let st = r
                                .state
                                .map(|s| serde_json::to_string(&s).unwrap_or_default())
                                .unwrap_or_default();
                            out!("{h}: {st}");
                        }
                        Err(e) => out!("{h}: {e}"),
                    }
                }
                let _ = session.close().await;
                anyhow::Ok(())
            })?;
        }
        Command::Campaign {
            which,
            trials,
            seed,
            config_dir,
        } => {
            use orchestrator::campaign::{agent_bin, percentile, r1, r2};
            let bin = agent_bin()?;
            match which.as_str() {
                "r1" => {
                    let f = r1(&bin, &config_dir, trials, seed)?;
                    out!("R1: SIGKILL one hand agent at a random moment of bimanual-transfer (sim, 10x, seed {seed})");
                    out!("| trials | runs not succeeded | survivor held an object at the kill | still holding (world grip >= weight) | released |");
                    out!("|---|---|---|---|---|");
                    out!("| {} | {} | {} | {} | {} |", f[0], f[1], f[2], f[3], f[4]);
                    if f[1] != f[0] || f[4] != 0 {
                        bail!("R1 failed");
                    }
                }
                "r2" => {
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
                other => bail!(
                    "unknown campaign `{other}` (r1, r2; r4 and r6 are `hand-agent campaign`)"
                ),
            }
        }
        Command::Pause(a) => run_control(a, tasks::protocol::RunAction::Pause)?,
        Command::Resume(a) => run_control(a, tasks::protocol::RunAction::Resume)?,
        Command::Abort(a) => run_control(a, tasks::protocol::RunAction::Abort)?,
        Command::Estop { reason, net } => {
            let (z, _) = net.resolve()?;
            let msg = tasks::protocol::EStop {
                version: tasks::protocol::VERSION,
                reason,
                by: Some(subject(&z)),
            };
            runtime()?.block_on(put_once(
                &z,
                tasks::protocol::ESTOP,
                tasks::protocol::encode(&msg),
            ))?;
            out!("E-STOP sent on {}", tasks::protocol::ESTOP);
        }
        Command::Reset { hand, net } => {
            let (z, token) = net.resolve()?;
            runtime()?.block_on(async {
                let session = zenoh::open(z.config()?)
                    .await
                    .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
                tokio::time::sleep(std::time::Duration::from_millis(300)).await;
                let msg = tasks::protocol::ToAgent {
                    version: tasks::protocol::VERSION,
                    id: format!("reset-by-{}", subject(&z)),
                    run: None,
                    token,
                    command: tasks::protocol::Command::Reset,
                };
                let r = orchestrator::exec::command(
                    &session,
                    &hand,
                    &msg,
                    std::time::Duration::from_secs(3),
                )
                .await
                .map_err(anyhow::Error::msg);
                let _ = session.close().await;
                match r? {
                    r if r.ok => {
                        out!("hand `{hand}` reset");
                        anyhow::Ok(())
                    }
                    r => bail!(
                        "hand `{hand}` refused the reset: {}",
                        r.error.unwrap_or_default()
                    ),
                }
            })?;
        }
        Command::Arm { cmd } => match cmd {
            ArmCmd::Fk {
                embodiment: e,
                arm,
                joints,
                config_dir,
            } => {
                let emb = embodiment(&e, &config_dir)?;
                let a = arm_of(&emb, &arm)?;
                let q = parse_joints(&joints)?;
                if q.len() != a.chain.dof() {
                    bail!(
                        "arm `{arm}` has {} joints, got {} values",
                        a.chain.dof(),
                        q.len()
                    );
                }
                if let Some((j, v)) = a
                    .chain
                    .joints
                    .iter()
                    .zip(&q)
                    .find(|(j, &v)| v < j.min || v > j.max)
                {
                    bail!(
                        "joint `{}`: {v} rad is outside [{}, {}]",
                        j.name,
                        j.min,
                        j.max
                    );
                }
                let flange = a.chain.fk(&q);
                let out = serde_json::json!({
                    "embodiment": emb.name,
                    "arm": arm,
                    "joints": q,
                    "flange_in_base": PoseOut::from(&flange),
                    "flange_in_workstation": PoseOut::from(&(a.base * flange)),
                    "hand_in_workstation": PoseOut::from(&a.hand_pose(&q)),
                });
                out!("{}", serde_json::to_string_pretty(&out)?);
            }
            ArmCmd::Ik {
                embodiment: e,
                arm,
                pose,
                flange,
                config_dir,
            } => {
                let emb = embodiment(&e, &config_dir)?;
                let a = arm_of(&emb, &arm)?;
                let p = parse_pose(&pose)
                    .map_err(anyhow::Error::msg)
                    .context("--pose")?;
                let target = if flange { p } else { a.flange_target(&p) };
                match a.chain.ik(&target, &a.home, &a.home, &IkOptions::default()) {
                    Ok(s) => {
                        let out = serde_json::json!({
                            "embodiment": emb.name,
                            "arm": arm,
                            "reachable": true,
                            "joints": s.q,
                            "position_error_mm": s.pos_err_m * 1000.0,
                            "orientation_error_deg": s.rot_err_rad.to_degrees(),
                            "hand_in_workstation": PoseOut::from(&a.hand_pose(&s.q)),
                        });
                        out!("{}", serde_json::to_string_pretty(&out)?);
                    }
                    Err(err) => bail!("arm `{arm}` of `{}`: {err}", emb.name),
                }
            }
            ArmCmd::Check {
                embodiment: e,
                workstation,
                config_dir,
                json,
            } => {
                let emb = embodiment(&e, &config_dir)?;
                let hand = HandConfig::load(config_dir.join("hands/left.toml"))?;
                let lib = Library::load(&config_dir, &hand.spec)?;
                let ws = Workstation::load(&workstation, &emb, &lib.objects)?;
                out!(
                    "{:<28} {:<8} {:>10} {:>10} {:>10} {:>9}  status",
                    "object",
                    "arm",
                    "pre s",
                    "grasp s",
                    "lift s",
                    "total s"
                );
                let mut failures = vec![];
                let mut plans = vec![];
                for h in &ws.holders {
                    let obj = lib
                        .objects
                        .iter()
                        .find(|o| o.name == h.object)
                        .expect("checked at load");
                    match plan_holder(&ws, &emb, h, obj) {
                        Ok(p) => {
                            let d: Vec<f64> = p.waypoints.iter().map(|w| w.duration_s).collect();
                            out!(
                                "{:<28} {:<8} {:>10.2} {:>10.2} {:>10.2} {:>9.2}  ok",
                                p.object,
                                p.arm,
                                d[0],
                                d[1],
                                d[2],
                                p.total_s
                            );
                            plans.push(serde_json::to_value(&p)?);
                        }
                        Err(errs) => {
                            out!(
                                "{:<28} {:<8} {:>10} {:>10} {:>10} {:>9}  UNREACHABLE",
                                h.object,
                                h.arm.as_deref().unwrap_or("any"),
                                "-",
                                "-",
                                "-",
                                "-"
                            );
                            failures.extend(errs.into_iter().map(|e| e.to_string()));
                        }
                    }
                }
                for p in &ws.pairs {
                    match plan_pair(&ws, &emb, p) {
                        Ok(pp) => {
                            out!(
                                "pair {:<23} {}+{}  {:.2} s / {:.2} s  ok",
                                pp.name,
                                p.first_arm,
                                p.second_arm,
                                pp.first.duration_s,
                                pp.second.duration_s
                            );
                            plans.push(serde_json::to_value(&pp)?);
                        }
                        Err(e) => {
                            out!("pair {:<23} UNREACHABLE", p.name);
                            failures.push(e.to_string());
                        }
                    }
                }
                if let Some(path) = json {
                    std::fs::write(&path, serde_json::to_string_pretty(&plans)?)
                        .with_context(|| format!("writing {}", path.display()))?;
                }
                if !failures.is_empty() {
                    bail!(
                        "{} approach(es) cannot be planned:\n  {}",
                        failures.len(),
                        failures.join("\n  ")
                    );
                }
                out!(
                    "all {} objects and {} two-hand poses reachable on `{}`",
                    ws.holders.len(),
                    ws.pairs.len(),
                    emb.name
                );
            }
        },
    }
    Ok(())
}

fn main() -> ExitCode {
    hand_agent::net::init_logging();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("orchestrator: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `orchestrator verify RUN_DIR`.
fn verify(run_dir: &Path) -> Result<()> {
    match orchestrator::runs::verify_dir(run_dir) {
        Ok(v) => {
            if let Err(e) = cli::rerun::snapshot_loads(run_dir) {
                bail!(
                    "{}: the record is intact ({} lines, its {} snapshot files match), but its snapshot no longer loads with this orchestrator ({}): {e:#}",
                    run_dir.display(),
                    v.lines,
                    v.snapshot_files,
                    env!("CARGO_PKG_VERSION")
                );
            }
            out!(
                "{}: OK: {} lines, chain head {}, summary.json matches the record's end, {} snapshot files match",
                run_dir.display(),
                v.lines,
                v.head,
                v.snapshot_files
            );
            Ok(())
        }
        Err(e) => bail!("{e}"),
    }
}

/// `orchestrator runs list|show|prune`.
fn runs(cmd: RunsCmd) -> Result<()> {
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
                    "record       OK ({} lines, {} snapshot files, head {})",
                    v.lines,
                    v.snapshot_files,
                    v.head
                ),
                Err(e) => {
                    out!("record       {e}");
                    bail!("the record does not verify");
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
