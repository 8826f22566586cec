//! `hand-agent setup`: setup trials of an object on a live agent (any backend), judged by the
//! operator at the terminal (or a script on stdin). The session speaks to the agent as the
//! deployment's orchestrator role: it declares its run's liveliness and publishes its heartbeat,
//! so an agent whose setup session dies stops (grasps kept) within its deadman. The decisions
//! are in [`hand_agent::setup`].

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use hand_agent::setup::{
    self, accept, parse_judgement, AgentOutcome, Judgement, Model, TrialRecord, MAX_TRIALS,
};
use hand_agent::tune::{self, TuneOptions};
use protocol::deploy::{Deployment, Role};
use protocol::{
    self, AgentEvent, Command, Event, FromAgent, Jaws, ProcedureRequest, ToAgent, VERSION,
};
use tokio::sync::mpsc;
use zenoh::Session;

/// The longest a trial's procedure may be waited for (a day): beyond any procedure here.
const MAX_TRIAL_S: f64 = 86_400.0;

/// `hand-agent setup`'s arguments.
#[derive(clap::Args)]
pub struct SetupArgs {
    /// The object to set up (its file under <config-dir>/objects/: copy the closest one first).
    #[arg(long)]
    object: String,
    /// The deployment the agent runs in (its session settings, token and deadman).
    #[arg(long)]
    deployment: PathBuf,
    /// The agent's hand.
    #[arg(long, value_parser = tasks::name::arg)]
    hand: String,
    /// Folder with hands/, procedures/, objects/ and templates/.
    ///
    /// Default: the folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else
    /// the checkout the binary was built from (the first of these that has hands/).
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(super::DEFAULT_CONFIG_DIR), hide_default_value = true)]
    config_dir: PathBuf,
    /// Trials before giving up (at most 5).
    #[arg(long, default_value_t = MAX_TRIALS)]
    max_trials: usize,
    /// Where setup.jsonl and the tuned copy go (default runs/setup/<object>).
    #[arg(long)]
    out_dir: Option<PathBuf>,
    /// Simulated trials the tuner may spend on each proposal.
    #[arg(long, default_value_t = 300)]
    budget: usize,
    /// Simulated trials per candidate in the tuner.
    #[arg(long, default_value_t = 5)]
    tune_trials: usize,
    /// Seed of the random draws: the same seed gives the same trials.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Longest wait for a trial's procedure (s, wall time; 1 to 86 400).
    #[arg(long, default_value_t = 600.0)]
    trial_timeout_s: f64,
}

/// The operator's lines, read on a thread (stdin blocks); `None` when stdin closed.
struct Operator {
    lines: mpsc::UnboundedReceiver<String>,
}

impl Operator {
    fn spawn() -> Operator {
        let (tx, rx) = mpsc::unbounded_channel();
        std::thread::spawn(move || {
            for line in std::io::stdin().lock().lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Operator { lines: rx }
    }

    async fn ask(&mut self, prompt: &str) -> Result<String> {
        out_part!("{prompt} ");
        std::io::stdout().flush().ok();
        let line = self
            .lines
            .recv()
            .await
            .context("the operator's input closed: stopping (grasps kept)")?;
        out!("{line}");
        Ok(line.trim().to_string())
    }

    async fn judge(&mut self) -> Result<Judgement> {
        loop {
            let line = self
                .ask(&format!(
                    "did it do the task? y [note] | n <what went wrong> [note] ({}):",
                    setup::Observed::MENU
                ))
                .await?;
            match parse_judgement(&line) {
                Ok(j) => return Ok(j),
                Err(e) => out!("  {e}"),
            }
        }
    }
}

struct Link {
    session: Session,
    hand: String,
    run: String,
    token: Option<protocol::secret::Secret>,
    /// The setup run's secret (its heartbeats' key), sent inside its commands.
    secret: protocol::secret::Secret,
    events: mpsc::UnboundedReceiver<AgentEvent>,
    n: u64,
}

impl Link {
    async fn send(&mut self, command: Command) -> Result<(String, FromAgent)> {
        self.n += 1;
        let id = format!("{}-{}", self.run, self.n);
        let msg = ToAgent {
            version: VERSION,
            id: id.clone(),
            run: Some(self.run.clone()),
            token: self.token.as_ref().map(|t| t.expose().to_string()),
            run_secret: Some(self.secret.expose().to_string()),
            // The only release setup sends is one the operator asked for, holding the object.
            force: matches!(command, Command::Release { .. }),
            command,
        };
        let r = hand_agent::commander::command(
            &self.session,
            &self.hand,
            &msg,
            Duration::from_secs(10),
        )
        .await?;
        Ok((id, r))
    }

    /// The agent's fault, if it has one.
    async fn fault(&mut self) -> Result<Option<String>> {
        let (_, r) = self.send(Command::Status).await?;
        Ok(r.state.and_then(|s| s.fault))
    }

    /// The agent's fault, asked until one shows or `within` has passed: a servo left stalled
    /// by a failed procedure cuts out (and the agent faults) only when its overload protection
    /// time runs out.
    async fn fault_within(&mut self, within: Duration) -> Result<Option<String>> {
        let t0 = tokio::time::Instant::now();
        loop {
            if let Some(f) = self.fault().await? {
                return Ok(Some(f));
            }
            if t0.elapsed() >= within {
                return Ok(None);
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Waits for the end of command `id`: its finished, failed, stopped or fault event.
    async fn end_of(&mut self, id: &str, timeout: Duration) -> Result<AgentOutcome> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let e = tokio::time::timeout_at(deadline, self.events.recv())
                .await
                .with_context(|| format!("no end of `{id}` in {} s", timeout.as_secs_f64()))?
                .context("the event subscription closed")?;
            let mine = e.id.as_deref() == Some(id);
            match e.event {
                Event::Finished {
                    success, reasons, ..
                } if mine => {
                    return Ok(AgentOutcome {
                        finished: true,
                        world_success: success,
                        reasons,
                        ..Default::default()
                    })
                }
                Event::Failed { reason } if mine => {
                    return Ok(AgentOutcome {
                        error: Some(reason),
                        ..Default::default()
                    })
                }
                Event::Stopped { reason, .. } => return Ok(halted(format!("stopped: {reason}"))),
                Event::Fault { reason } => return Ok(halted(format!("fault: {reason}"))),
                _ => {}
            }
        }
    }
}

/// A servo held stalled cuts out after about 3 s (`shared/reference/hardware-facts.md`; the
/// simulated servo's `overload_trip_s`), with a margin for the state to reach the agent.
const OVERLOAD_CUTOUT: Duration = Duration::from_millis(3500);

fn fault_message(f: &str) -> String {
    format!(
        "the procedure failed and the hand faulted ({f}): check the cell, reset the agent, then \
         run setup again (grasps kept)"
    )
}

fn halted(reason: String) -> AgentOutcome {
    AgentOutcome {
        error: Some(reason),
        halted: true,
        ..Default::default()
    }
}

fn append(path: &std::path::Path, rec: &TrialRecord) -> Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    f.write_all(rec.json_line().as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

pub fn run(a: SetupArgs) -> Result<ExitCode> {
    if !(1..=MAX_TRIALS).contains(&a.max_trials) {
        bail!("--max-trials {}: must be 1 to {MAX_TRIALS}", a.max_trials);
    }
    if a.tune_trials == 0 || a.budget < a.tune_trials {
        bail!("--tune-trials must be at least 1 and --budget at least --tune-trials");
    }
    if !(1.0..=MAX_TRIAL_S).contains(&a.trial_timeout_s) {
        bail!(
            "--trial-timeout-s {:e}: must be between 1 and {MAX_TRIAL_S} s",
            a.trial_timeout_s
        );
    }
    let dep = Deployment::load(&a.deployment, &a.config_dir)?;
    let entry = dep
        .agent(&a.hand)
        .with_context(|| format!("{}: no agent for hand `{}`", a.deployment.display(), a.hand))?;
    let cfg = tasks::HandConfig::load(&entry.config)?;
    let lib = tasks::object::Library::load(&a.config_dir, &cfg.spec)?;
    let Some(obj) = lib.objects.iter().find(|o| o.name == a.object).cloned() else {
        bail!(
            "no object named `{}` in {}",
            a.object,
            a.config_dir.join("objects").display()
        );
    };
    let zopts = agent_runtime::net::options_for(&dep, &Role::Orchestrator)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(session(a, dep, cfg, lib, obj, zopts))
}

async fn session(
    a: SetupArgs,
    dep: Deployment,
    cfg: tasks::HandConfig,
    lib: tasks::object::Library,
    obj: tasks::object::ObjectSpec,
    zopts: agent_runtime::net::ZenohOptions,
) -> Result<ExitCode> {
    let session = zenoh::open(zopts.config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let run = format!("setup-{}-{}", obj.name, std::process::id());
    let _alive = session
        .liveliness()
        .declare_token(protocol::orchestrator_alive(&run))
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let period = Duration::from_secs_f64(1.0 / dep.heartbeat_hz);
    let secret = protocol::secret::Secret::new(protocol::secret::random_hex(32)?);
    let heartbeat = agent_runtime::heartbeat::HeartbeatThread::spawn(
        &session,
        &run,
        secret.clone(),
        period,
        Duration::from_millis(dep.deadman_ms),
    )?;
    let (etx, events) = mpsc::unbounded_channel();
    let sub = agent_runtime::sub::Decoded::<AgentEvent>::declare(
        &session,
        &protocol::hand_event(&a.hand),
        agent_runtime::sub::Drops::new("an agent event"),
    )
    .await
    .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    tokio::spawn(async move {
        while let Some((_, e)) = sub.recv().await {
            if etx.send(e).is_err() {
                return;
            }
        }
    });
    let mut link = Link {
        session,
        hand: a.hand.clone(),
        run,
        token: dep.token.clone(),
        secret,
        events,
        n: 0,
    };
    let code = trials(&a, &mut link, &cfg, &lib, &obj).await;
    let _ = tokio::task::spawn_blocking(move || heartbeat.end(Duration::from_secs(1))).await;
    code
}

async fn trials(
    a: &SetupArgs,
    link: &mut Link,
    cfg: &tasks::HandConfig,
    lib: &tasks::object::Library,
    obj: &tasks::object::ObjectSpec,
) -> Result<ExitCode> {
    // The agent must be up, homed and holding nothing.
    let (_, r) = link.send(Command::Status).await?;
    let st = r
        .state
        .with_context(|| format!("hand `{}` sent no state", a.hand))?;
    if let Some(h) = &st.holding {
        eprintln!(
            "setup: refused: hand `{}` holds `{h}`; release it (and take it out) before setting \
             up `{}`",
            a.hand, obj.name
        );
        return Ok(ExitCode::from(crate::cli::REFUSED));
    }
    if !st.ready || !st.homed {
        eprintln!(
            "setup: refused: hand `{}` is not ready ({:?}, homed {})",
            a.hand, st.activity, st.homed
        );
        return Ok(ExitCode::from(crate::cli::REFUSED));
    }
    let out_dir = a
        .out_dir
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs/setup").join(&obj.name));
    std::fs::create_dir_all(&out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let log = out_dir.join("setup.jsonl");
    let mut operator = Operator::spawn();
    let opt = TuneOptions {
        trials: a.tune_trials,
        budget: a.budget,
        seed: a.seed,
        threads: 1,
        // The trials run the agent's object file: its grasp is the one the operator set up.
        place_grasp: false,
        ..TuneOptions::default()
    };
    let mut model = Model::default();
    let mut params: BTreeMap<String, f64> = obj.params.clone();
    out!(
        "setup of `{}` ({}) on hand `{}`: at most {} trials; log {}",
        obj.name,
        obj.label,
        a.hand,
        a.max_trials,
        log.display()
    );
    // When the last trial's procedure ended (the overload cut-out is counted from then).
    let mut trial_ended = std::time::Instant::now();
    for trial in 1..=a.max_trials {
        out!("\ntrial {trial}/{}: {}", a.max_trials, fmt(&params));
        let go = operator
            .ask(&format!(
                "present a fresh {} to the hand, then press enter (q to stop):",
                obj.label
            ))
            .await?;
        if go.eq_ignore_ascii_case("q") {
            out!("setup stopped by the operator after {} trials", trial - 1);
            return Ok(ExitCode::from(1));
        }
        let req = ProcedureRequest {
            object: obj.name.clone(),
            params: params.clone(),
            fresh: true,
            ..Default::default()
        };
        let (id, reply) = link.send(Command::RunProcedure(req)).await?;
        let outcome = if reply.ok {
            let mut o = link
                .end_of(&id, Duration::from_secs_f64(a.trial_timeout_s))
                .await?;
            trial_ended = std::time::Instant::now();
            if o.error.is_some() && !o.halted {
                if let Some(f) = link.fault().await? {
                    o = halted(fault_message(&f));
                }
            }
            o
        } else {
            halted(format!(
                "refused: {}",
                reply.error.unwrap_or_else(|| "no reason".into())
            ))
        };
        match (&outcome.error, outcome.world_success) {
            (Some(e), _) => out!("  the procedure did not finish: {e}"),
            (None, Some(true)) => out!("  the simulated world: the task is done"),
            (None, Some(false)) => {
                out!("  the simulated world: the task failed");
                for r in &outcome.reasons {
                    out!("    {r}");
                }
            }
            (None, None) => out!("  hardware: completed, not verified: your judgement decides"),
        }
        let verified_by = if outcome.world_success.is_some() {
            "world and operator"
        } else {
            "operator"
        };
        let mut rec = TrialRecord {
            trial,
            object: obj.name.clone(),
            hand: a.hand.clone(),
            clock_s: hand_agent::agent::clock_s(),
            params: params.clone(),
            agent: outcome.clone(),
            operator: "none".into(),
            observed: None,
            note: String::new(),
            verified_by: verified_by.into(),
            accepted: false,
            refused: None,
            model,
            next_params: None,
            next_sim_success: None,
            next_trials_spent: None,
        };
        if let Some(e) = outcome.error.as_ref().filter(|_| outcome.halted) {
            // A refusal, a stop or a fault is not a parameter problem: nothing is tuned around it.
            rec.refused = Some(e.clone());
            append(&log, &rec)?;
            eprintln!("setup: stopped: the agent did not finish trial {trial}: {e}");
            return Ok(ExitCode::from(1));
        }
        let judged = operator.judge().await?;
        match &judged {
            Judgement::Success { note } => {
                rec.operator = "success".into();
                rec.note = note.clone();
            }
            Judgement::Failed { observed, note } => {
                rec.operator = "failed".into();
                rec.observed = Some(*observed);
                rec.note = note.clone();
            }
        }
        match accept(&outcome, &judged) {
            Ok(()) => {
                rec.accepted = true;
                append(&log, &rec)?;
                release(&mut operator, link).await?;
                return finish(obj, &params, &out_dir, &log, trial);
            }
            Err(why) => {
                out!("  not accepted: {why}");
                rec.refused = Some(why);
            }
        }
        if let Judgement::Failed { observed, .. } = &judged {
            out!("  model: {}", model.update(*observed));
        }
        rec.model = model;
        if trial < a.max_trials {
            out!("  the tuner searches from these parameters under the corrected model ...");
            // Off the async workers, on one thread: the heartbeat must keep its rate (a late
            // one trips the agent's deadman).
            let job = (
                cfg.clone(),
                lib.clone(),
                a.config_dir.clone(),
                obj.clone(),
                params.clone(),
            );
            let r = tokio::task::spawn_blocking(move || {
                let (cfg, lib, dir, obj, from) = job;
                setup::propose(&cfg, &lib, &dir, &obj, &from, &model, &opt)
            })
            .await
            .context("the tuner's thread")??;
            let moved = setup::changes(&params, &r.params);
            out!(
                "  proposed ({} of {} simulated trials succeed, {} spent): {}",
                r.check_successes,
                r.check_trials,
                r.trials_spent,
                if moved.is_empty() {
                    "no change: these parameters have the largest margin the search found".into()
                } else {
                    moved.join(", ")
                }
            );
            rec.next_params = Some(r.params.clone());
            rec.next_sim_success = Some((r.check_successes, r.check_trials));
            rec.next_trials_spent = Some(r.trials_spent);
            params = r.params;
        }
        // A failed procedure may leave a fault behind (a stalled servo reports overload once
        // its protection time runs out): that takes the operator's reset, not a release. The
        // time left of that protection is waited out: on a fast computer the tuner's proposal
        // is ready before a servo that stalled at the end of the trial has cut out.
        if rec.agent.error.is_some() {
            let left = OVERLOAD_CUTOUT.saturating_sub(trial_ended.elapsed());
            if !left.is_zero() {
                eprintln!(
                    "  checking for a servo overload (a stalled servo cuts out {:.1} s after it stalls)",
                    OVERLOAD_CUTOUT.as_secs_f64()
                );
            }
            if let Some(f) = link.fault_within(left).await? {
                let msg = fault_message(&f);
                rec.agent.halted = true;
                rec.refused = Some(msg.clone());
                append(&log, &rec)?;
                eprintln!("setup: stopped after trial {trial}: {msg}");
                return Ok(ExitCode::from(1));
            }
        }
        append(&log, &rec)?;
        release(&mut operator, link).await?;
    }
    eprintln!(
        "setup: no trial of `{}` succeeded in {}; the object file is unchanged; log {}",
        obj.name,
        a.max_trials,
        log.display()
    );
    Ok(ExitCode::from(1))
}

/// Opens both jaws once the operator holds the object (or keeps it held).
async fn release(operator: &mut Operator, link: &mut Link) -> Result<()> {
    let line = operator
        .ask("hold the object: press enter to open both jaws (keep: leave it held):")
        .await?;
    if line.eq_ignore_ascii_case("keep") {
        out!("  kept in the hand");
        return Ok(());
    }
    let (id, r) = link
        .send(Command::Release {
            gripper: Jaws::Both,
        })
        .await?;
    if !r.ok {
        bail!(
            "release refused: {}",
            r.error.unwrap_or_else(|| "no reason".into())
        );
    }
    let end = link.end_of(&id, Duration::from_secs(30)).await?;
    if let Some(e) = end.error {
        bail!("release did not finish: {e}");
    }
    Ok(())
}

/// Writes the accepted parameters: a copy beside the log, then the object file itself.
fn finish(
    obj: &tasks::object::ObjectSpec,
    params: &BTreeMap<String, f64>,
    out_dir: &std::path::Path,
    log: &std::path::Path,
    trial: usize,
) -> Result<ExitCode> {
    let text = std::fs::read_to_string(&obj.file)
        .with_context(|| format!("reading {}", obj.file.display()))?;
    let tuned = tune::write::rewrite_params(&text, params)
        .map_err(|e| anyhow::anyhow!("{}: {e}", obj.file.display()))?;
    let copy = out_dir.join(format!("{}.toml", obj.name));
    std::fs::write(&copy, &tuned).with_context(|| format!("writing {}", copy.display()))?;
    std::fs::write(&obj.file, &tuned).with_context(|| format!("writing {}", obj.file.display()))?;
    out!(
        "\nset up in {trial} trial(s): wrote {} (copy {}); log {}",
        obj.file.display(),
        copy.display(),
        log.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn fmt(p: &BTreeMap<String, f64>) -> String {
    p.iter()
        .map(|(k, v)| format!("{k}={}", tune::write::number(*v)))
        .collect::<Vec<_>>()
        .join(" ")
}
