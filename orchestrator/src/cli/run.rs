//! A run from plan to record: `demo` (simulated agents it starts), `run` (agents already
//! running), `check` (plan only), and the snapshot and summary printing they share.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use arm_adapters::Embodiment;

use super::common::{ServeArgs, DEFAULT_CONFIG_DIR};
use super::load::{load_all, print_plan, protocol, Loaded};
use super::{operator_name, runtime, subject};

/// What `demo` runs: the protocol on one simulated agent per hand (separate processes) on
/// loopback; `rerun` runs a record's snapshot this way.
#[derive(clap::Args, Clone)]
pub(crate) struct DemoArgs {
    /// Protocol file (default: the bimanual transfer).
    #[arg(long)]
    pub(crate) protocol: Option<PathBuf>,
    /// Embodiment (default: humanoid); its workstation is workstations/<name>-bench.toml unless
    /// the embodiment names another (`workstation = "…"`).
    #[arg(long)]
    pub(crate) embodiment: Option<PathBuf>,
    /// Workstation file: where the bench and its holders stand (default: the one the embodiment
    /// names, else workstations/<embodiment>-bench.toml).
    #[arg(long)]
    pub(crate) workstation: Option<PathBuf>,
    /// Robot seconds per wall second for the simulated hands and arms.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) time_scale: f64,
    /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
    /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
    /// checkout the binary was built from (the first of these that has hands/).
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR), hide_default_value = true)]
    pub(crate) config_dir: PathBuf,
    /// A hand-agent binary to serve the hands (default: this binary serves them itself).
    #[arg(long)]
    pub(crate) agent_bin: Option<PathBuf>,
    /// Where run records go.
    #[arg(long, default_value = "runs")]
    pub(crate) runs_dir: PathBuf,
    /// Through a zenoh router (an `orchestrator router` process on loopback, every process
    /// its client) instead of peer to peer.
    #[arg(long)]
    pub(crate) router: bool,
    #[command(flatten)]
    pub(crate) serve: ServeArgs,
    /// Sign the record's chain head with this Ed25519 key (`orchestrator certs --record-key`),
    /// kept outside the runs folder.
    #[arg(long, value_name = "FILE")]
    pub(crate) record_key: Option<PathBuf>,
}

#[derive(clap::Args, Clone)]
pub(crate) struct RunArgs {
    /// Protocol file: the task DAG to run (e.g. config/protocols/bimanual-transfer.toml).
    pub(crate) protocol: PathBuf,
    /// Embodiment file: the arms' kinematics, limits and home (e.g. config/embodiments/humanoid.toml).
    #[arg(long)]
    pub(crate) embodiment: PathBuf,
    /// Workstation file: where the bench and its holders stand (default: the one the embodiment
    /// names, else workstations/<embodiment>-bench.toml).
    #[arg(long)]
    pub(crate) workstation: Option<PathBuf>,
    /// Deployment file: the cell's agents, zenoh endpoints and certificates, time scale, deadman
    /// and token.
    #[arg(long)]
    pub(crate) deployment: PathBuf,
    /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
    /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
    /// checkout the binary was built from (the first of these that has hands/).
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR), hide_default_value = true)]
    pub(crate) config_dir: PathBuf,
    /// Where run records go (one folder per run).
    #[arg(long, default_value = "runs")]
    pub(crate) runs_dir: PathBuf,
    #[command(flatten)]
    pub(crate) serve: ServeArgs,
    /// Sign the record's chain head with this Ed25519 key (default: the deployment's
    /// `record_key`, if it names one).
    #[arg(long, value_name = "FILE")]
    pub(crate) record_key: Option<PathBuf>,
}

#[derive(clap::Args, Clone)]
pub(crate) struct CheckArgs {
    /// Protocol file: the task DAG to run (e.g. config/protocols/bimanual-transfer.toml).
    pub(crate) protocol: PathBuf,
    /// Embodiment file: the arms' kinematics, limits and home (e.g. config/embodiments/humanoid.toml).
    #[arg(long)]
    pub(crate) embodiment: PathBuf,
    /// Workstation file: where the bench and its holders stand (default: the one the embodiment
    /// names, else workstations/<embodiment>-bench.toml).
    #[arg(long)]
    pub(crate) workstation: Option<PathBuf>,
    /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
    /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
    /// checkout the binary was built from (the first of these that has hands/).
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(DEFAULT_CONFIG_DIR), hide_default_value = true)]
    pub(crate) config_dir: PathBuf,
    /// If a motion is refused (a collision, a tip that misses a mouth), serve the 3D page at this
    /// address showing it (the refused motion in a loop, the bodies in red, the time and
    /// penetration or offset as labels) until Ctrl-C.
    #[arg(long, value_name = "ADDR")]
    pub(crate) show: Option<String>,
}

/// The run's table and figures. A closed stdout (a reader gone) loses the text, never the run's
/// exit status: these are written with `writeln!`, not `println!`, which would panic.
pub(crate) fn print_summary(s: &orchestrator::exec::Summary, dir: &Path) {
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
    if !s.time_scale_achieved.is_empty() {
        let hands: Vec<String> = s
            .time_scale_achieved
            .iter()
            .map(|(h, a)| {
                let j = s.tick_jitter_ms.get(h).copied().unwrap_or(0.0);
                format!("{h} {a:.1}x (tick jitter {j:.1} ms)")
            })
            .collect();
        let _ = writeln!(
            out,
            "time scale: asked {}x, achieved {}",
            s.time_scale,
            hands.join(", ")
        );
    }
    if let Some(h) = &s.heartbeat {
        let _ = writeln!(
            out,
            "heartbeat: {} beats, gap p50 {:.1} / p99 {:.1} / max {:.1} ms, {}",
            h.beats, h.gap_p50_ms, h.gap_p99_ms, h.gap_max_ms, h.priority
        );
    }
    for o in &s.objects {
        let [x, y, z] = o.xyz_m;
        let place = match &o.place {
            cell_world::bench::Place::Holder => "in its holder".to_string(),
            cell_world::bench::Place::Held { arm, .. } => format!("held by arm `{arm}`"),
            cell_world::bench::Place::Bench { fell_m } => {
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

pub(crate) fn run_id(protocol: &str) -> String {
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

/// The safety timing of a run.
pub(crate) struct Timing {
    time_scale: f64,
    discovery_s: f64,
    heartbeat_hz: f64,
    deadman_ms: u64,
    fill_patience_s: f64,
    /// The deployment's shared command token.
    token: Option<protocol::secret::Secret>,
    /// The key run-control requests are tagged with: the deployment's token, for a run of a
    /// deployment (a demo's token is its own and no other process has it).
    control_key: Option<protocol::secret::Secret>,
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
            control_key: d.token.clone(),
        }
    }
}

/// Per hand, the fingerprint of the configuration this orchestrator plans with.
pub(crate) fn fingerprints(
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
pub(crate) struct Sources {
    pub(crate) runs_dir: PathBuf,
    pub(crate) deployment: Option<PathBuf>,
    pub(crate) config_dir: PathBuf,
    /// The record this run reruns, if it is a rerun.
    pub(crate) rerun_of: Option<serde_json::Value>,
    /// The key that signs the record's chain head, if any.
    pub(crate) record_key: Option<PathBuf>,
    /// Serve a simulated arm agent for each arm of this embodiment file on the run's own
    /// session (a deployment that names no arm agents).
    pub(crate) local_arms: Option<PathBuf>,
}

/// The files a run is planned from, named as the snapshot keeps them.
pub(crate) fn snapshot_files(
    proto: &orchestrator::plan::Protocol,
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

/// A simulated arm agent for each arm of `emb`, served on `session` (this process's), until
/// the returned sender is dropped. Said loudly: the arms of this run are not real.
fn local_arm_agents(
    session: &zenoh::Session,
    emb: &Embodiment,
    file: &Path,
    timing: &Timing,
    sources: &Sources,
) -> Result<(
    tokio::sync::watch::Sender<bool>,
    Vec<tokio::task::JoinHandle<()>>,
)> {
    let (end, rx) = tokio::sync::watch::channel(false);
    let mut tasks = vec![];
    for arm in &emb.arms {
        out!(
            "arm `{}`: simulated, served in this process (the deployment names no [[arms]])",
            arm.name
        );
        let opts = arm_agent::peer::ArmAgentOptions {
            embodiment_file: file.to_path_buf(),
            config_dir: sources.config_dir.clone(),
            arm: arm.name.clone(),
            backend: arm_agent::peer::Backend::Sim,
            time_scale: timing.time_scale,
            zenoh: Default::default(),
            token: timing.token.clone(),
            deadman_ms: timing.deadman_ms,
            // It lives and dies with this process: its latch with it.
            state_dir: None,
        };
        // Loaded now, so that a bad embodiment is an error before anything starts.
        arm_agent::peer::load_arm(&opts)?;
        let (session, mut rx) = (session.clone(), rx.clone());
        tasks.push(tokio::spawn(async move {
            let name = opts.arm.clone();
            let end = async move {
                let _ = rx.changed().await;
            };
            if let Err(e) = arm_agent::peer::run_on(&session, opts, end).await {
                tracing::error!("simulated arm `{name}`: {e}");
                eprintln!("simulated arm `{name}`: FATAL: {e}");
            }
        }));
    }
    Ok((end, tasks))
}

pub(crate) async fn execute_on(
    zenoh: &hand_agent::agent::ZenohOptions,
    proto: orchestrator::plan::Protocol,
    emb: &Embodiment,
    timing: Timing,
    fingerprints: std::collections::BTreeMap<String, std::collections::BTreeMap<String, String>>,
    serve: (&ServeArgs, &Loaded),
    sources: &Sources,
) -> Result<orchestrator::exec::Summary> {
    let session = zenoh::open(zenoh.config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let (_arms_end, local_arms) = match &sources.local_arms {
        Some(file) => {
            let (end, tasks) = local_arm_agents(&session, emb, file, &timing, sources)?;
            (Some(end), tasks)
        }
        None => (None, vec![]),
    };
    let id = run_id(&proto.name);
    let _view = match &serve.0.serve {
        Some(addr) => {
            let v = orchestrator::view::live(
                session.clone(),
                orchestrator::view::LiveOptions {
                    listen: addr,
                    control: serve.0.control,
                    by: &operator_name("orchestrator"),
                    run: Some(&id),
                    control_key: timing.control_key.clone(),
                    allow_hosts: &[],
                    travel: orchestrator::view::travel(&serve.1.hands),
                    title: &format!("Cartesian Hand — {}", proto.name),
                },
            )
            .await
            .with_context(|| format!("--serve {addr}"))?;
            out!("live view: {}", v.url());
            Some(v)
        }
        None => None,
    };
    let signer = sources
        .record_key
        .as_deref()
        .map(orchestrator::record::sign::Signer::load)
        .transpose()?;
    if let Some(s) = &signer {
        out!("the record is signed with {}", s.key_id());
    }
    let record = std::sync::Arc::new(orchestrator::record::Record::create_signed(
        &sources.runs_dir,
        &id,
        signer,
    )?);
    // Before anything moves: what the run was planned from.
    let files = snapshot_files(&proto, emb, serve.1, sources)?;
    record
        .snapshot(
            &files,
            serde_json::json!({
                "orchestrator": {
                    "version": env!("CARGO_PKG_VERSION"),
                    "protocol_version": protocol::VERSION,
                },
                "command_line": std::env::args().collect::<Vec<_>>(),
                "by": subject(zenoh),
                // Whether its orchestrator still runs (`runs prune` never deletes a live run).
                "pid": std::process::id(),
                "host": orchestrator::runs::host_name(),
                "agent_fingerprints": &fingerprints,
                "rerun_of": sources.rerun_of,
            }),
        )
        .with_context(|| format!("writing the run's snapshot in {}", record.dir.display()))?;
    out!("run `{id}` (pause, resume, abort: `orchestrator pause|resume|abort {id}`)");
    let bench = cell_world::bench::Bench::new(&serve.1.ws, emb, &serve.1.lib.objects);
    let opts = orchestrator::exec::RunOptions {
        run_id: id.clone(),
        time_scale: timing.time_scale,
        discovery_timeout: std::time::Duration::from_secs_f64(timing.discovery_s),
        live: true,
        token: timing.token,
        control_key: timing.control_key,
        heartbeat_hz: timing.heartbeat_hz,
        deadman: std::time::Duration::from_millis(timing.deadman_ms),
        fingerprints,
        fill_patience: std::time::Duration::from_secs_f64(timing.fill_patience_s),
        client: zenoh.mode == "client",
        geometry: Some(cell_world::scene::geometry(
            &id,
            &serve.1.ws,
            emb,
            &bench,
            &serve
                .1
                .hands
                .iter()
                .map(|(h, c)| (h.clone(), c.spec.clone()))
                .collect(),
        )),
        bench,
        subject: subject(zenoh),
        interrupt: orchestrator::exec::Interrupt::default(),
    };
    super::on_signals(opts.interrupt.clone());
    let dir = record.dir.clone();
    let s = orchestrator::exec::execute(&session, proto, emb, record, &opts).await;
    drop(_arms_end);
    for t in local_arms {
        let _ = tokio::time::timeout(std::time::Duration::from_secs(2), t).await;
    }
    let _ = session.close().await;
    print_summary(&s, &dir);
    Ok(s)
}

/// Runs a demo to its end (`rerun_of`: the record it reruns, for the snapshot line); the
/// summary says how it went.
pub(crate) fn demo(
    a: DemoArgs,
    rerun_of: Option<serde_json::Value>,
) -> Result<orchestrator::exec::Summary> {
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
        record_key,
    } = a;
    let pfile = pfile.unwrap_or_else(|| config_dir.join("protocols/bimanual-transfer.toml"));
    let embodiment = embodiment.unwrap_or_else(|| config_dir.join("embodiments/humanoid.toml"));
    if !(time_scale.is_finite() && (0.01..=1000.0).contains(&time_scale)) {
        return Err(super::exit::ended(
            super::exit::Code::BadInput,
            format!("--time-scale {time_scale}: must be between 0.01 and 1000"),
        ));
    }
    let l = load_all(&embodiment, workstation.as_deref(), &config_dir)?;
    out!(
        "checking {} on `{}` (every hand node simulated once) ...",
        pfile.display(),
        l.emb.name
    );
    let proto = protocol(&pfile, &l)?;
    print_plan(&proto);
    let bin = crate::cli::demo::agent_binary(agent_bin.as_deref())?;
    // A fresh token for this demo: its agents accept commands from this run only.
    let token = protocol::secret::Secret::new(protocol::secret::random_hex(16)?);
    let mut agents = vec![];
    let router_ep = if router {
        let r = crate::cli::demo::spawn_router(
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
        agents.push(crate::cli::demo::spawn_agent(
            &bin,
            &arm.hand,
            &cfg.file,
            &config_dir,
            time_scale,
            std::time::Duration::from_secs(60),
            router_ep.as_deref(),
            Some(&token),
        )?);
    }
    for arm in &l.emb.arms {
        out!(
            "starting arm agent `{}` (simulated, {time_scale}x) ...",
            arm.name
        );
        agents.push(crate::cli::demo::spawn_arm_agent(
            &arm.name,
            &embodiment,
            &config_dir,
            time_scale,
            std::time::Duration::from_secs(60),
            router_ep.as_deref(),
            Some(&token),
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
        heartbeat_hz: protocol::deploy::DEFAULT_HEARTBEAT_HZ,
        deadman_ms: protocol::deploy::DEFAULT_DEADMAN_MS,
        fill_patience_s: protocol::deploy::DEFAULT_RECORD_PATIENCE_S,
        token: Some(token),
        control_key: None,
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
            record_key,
            local_arms: None,
        },
    ))?;
    crate::cli::demo::end_all(agents);
    Ok(s)
}

/// `orchestrator demo`: a demo that does not succeed is an error.
pub(crate) fn demo_cmd(a: DemoArgs) -> Result<()> {
    let s = demo(a, None)?;
    if !s.succeeded {
        return Err(super::exit::of_summary(&s));
    }
    Ok(())
}

/// `orchestrator run`: a protocol on agents already running; a run that does not succeed is an error.
pub(crate) fn run_on(a: RunArgs) -> Result<()> {
    let RunArgs {
        protocol: pfile,
        embodiment,
        workstation,
        deployment,
        config_dir,
        runs_dir,
        serve,
        record_key,
    } = a;
    let l = load_all(&embodiment, workstation.as_deref(), &config_dir)?;
    let dep = orchestrator::deploy::Deployment::load(&deployment, &config_dir)?;
    for w in &dep.warnings {
        tracing::warn!("{w}");
    }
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
            record_key: record_key.or(dep.record_key.clone()),
            // A deployment that names no arm agents: its arms are simulated, here.
            local_arms: dep.arms.is_empty().then(|| embodiment.clone()),
        },
    ))?;
    if !s.succeeded {
        return Err(super::exit::of_summary(&s));
    }
    Ok(())
}

/// Serves the refusal in 3D until Ctrl-C (then the check fails as it would have).
fn show_refusal(
    addr: &str,
    shown: &orchestrator::plan::Shown,
    message: &str,
    l: &Loaded,
) -> Result<()> {
    let specs = l
        .hands
        .iter()
        .map(|(h, c)| (h.clone(), c.spec.clone()))
        .collect();
    let bench = cell_world::bench::Bench::new(&l.ws, &l.emb, &l.lib.objects);
    let drawn = orchestrator::view::refusal::draw(shown, "refused", &l.ws, &l.emb, &bench, &specs);
    eprintln!("refused: {message}");
    super::runtime()?.block_on(async {
        let title: String = format!("refused: {message}").chars().take(300).collect();
        let v = orchestrator::view::show(drawn, addr, title, orchestrator::view::refusal::STEP)
            .await
            .with_context(|| format!("--show {addr}"))?;
        out!("refusal shown: {} (Ctrl-C to stop)", v.url());
        super::shutdown_signal().await;
        anyhow::Ok(())
    })
}

/// `orchestrator check`: validate and print the predicted timeline; nothing moves.
pub(crate) fn check(a: CheckArgs) -> Result<()> {
    let CheckArgs {
        protocol: pfile,
        embodiment,
        workstation,
        config_dir,
        show,
    } = a;
    let l = load_all(&embodiment, workstation.as_deref(), &config_dir)?;
    let proto = match protocol(&pfile, &l) {
        Ok(p) => p,
        Err(e) => {
            if let (
                Some(addr),
                Some(orchestrator::plan::ProtocolError::Refused { shown, message, .. }),
            ) = (&show, e.downcast_ref::<orchestrator::plan::ProtocolError>())
            {
                show_refusal(addr, shown, message, &l)?;
            } else if show.is_some() {
                eprintln!("--show: nothing to draw (the protocol was not refused for a motion)");
            }
            return Err(e);
        }
    };
    print_plan(&proto);
    out!("protocol `{}` is valid on `{}`", proto.name, l.emb.name);
    Ok(())
}
