//! `hand-agent jog`: a terminal UI (ratatui) to move one joint at a time by hand. The keys'
//! meaning is [`hand_agent::jog`]; this draws it and carries its actions to a hand:
//! - `--port P`: a real hand on its adapter, or `--backend pty`: the emulator on a pty in this
//!   process. A worker thread owns the hand, ticks it at 50 Hz while idle and runs one action
//!   at a time; a stop key interrupts a move through the hand's monitor.
//! - `--deployment D --hand NAME`: a live agent over zenoh (its state stream, its commands).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use ratatui::crossterm::event::{self, Event as TermEvent, KeyCode, KeyEventKind};
use ratatui::layout::{Constraint, Layout};
use ratatui::text::Line;
use ratatui::widgets::{Block, Paragraph, Row, Table};
use ratatui::Frame;

use hand_agent::backend::{self, AnyHand};
use hand_agent::control::{self, JointMove, Monitor, Snapshot, Verdict};
use hand_agent::emulator::EmulatorThread;
use hand_agent::jog::{travel_bar, Jog, Key, Reading};
use protocol::{self, AgentState, Command, ToAgent, VERSION};
use tasks::config::BackendKind;
use tasks::{HandConfig, HandSpec, JOINT_COUNT};

#[derive(Clone, Copy, ValueEnum)]
pub enum JogBackend {
    /// The servo emulator on a pty in this process (a simulated hand, wall clock).
    Pty,
}

#[derive(Args)]
pub struct JogArgs {
    /// A real hand's serial adapter.
    #[arg(long, conflicts_with_all = ["backend", "deployment"])]
    port: Option<String>,
    /// A simulated hand instead of a port.
    #[arg(long, value_enum, conflicts_with = "deployment")]
    backend: Option<JogBackend>,
    /// A live agent of this deployment (with --hand NAME).
    #[arg(long, requires = "hand_name")]
    deployment: Option<PathBuf>,
    /// The agent's hand name (with --deployment).
    #[arg(long = "hand-name", value_parser = tasks::name::arg)]
    hand_name: Option<String>,
    /// Hand config (with --port or --backend; default `<config-dir>/hands/left.toml`).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The configuration folder (hands/, objects/, procedures/, embodiments/, …). Default: the
    /// folder in $CARTESIAN_HAND_CONFIG, else ./config, else /etc/cartesian-hand, else the
    /// checkout the binary was built from (the first of these that has hands/).
    #[arg(long, default_value_os_t = tasks::config::default_config_dir(crate::cli::DEFAULT_CONFIG_DIR), hide_default_value = true)]
    config_dir: PathBuf,
    /// The effort moves start at (0..1000; raised to each joint's floor).
    #[arg(long, default_value_t = 300)]
    effort: u16,
    /// With --backend pty: an object between the jaws of servo ID, ID=WIDTH_MM (repeatable).
    #[arg(long = "object", value_parser = crate::cli::parse_object, requires = "backend")]
    objects: Vec<(u8, f64)>,
}

/// Where the actions go and the readings come from.
trait Target {
    fn reading(&self) -> Reading;
    /// Hands the command over; the outcome comes back as a message.
    fn act(&mut self, c: Command);
    /// The latest outcome of an action, if a new one came.
    fn outcome(&mut self) -> Option<String>;
    fn describe(&self) -> String;
}

pub fn run(a: JogArgs) -> Result<ExitCode> {
    let (spec, mut target): (HandSpec, Box<dyn Target>) = match (&a.port, a.backend, &a.deployment)
    {
        (Some(port), None, None) => {
            let cfg = hand_config(&a)?;
            let hand = backend::connect_serial(&cfg, port.as_ref(), BackendKind::Hardware)
                .with_context(|| format!("connecting to the hand on {port}"))?;
            (cfg.spec.clone(), Box::new(Local::start(hand, None, port)?))
        }
        (None, Some(JogBackend::Pty), None) => {
            let cfg = hand_config(&a)?;
            let cal = backend::calibration(&cfg)?;
            let link =
                std::env::temp_dir().join(format!("hand-agent-jog-{}.pty", std::process::id()));
            let mut bank = backend::sim_bank(&cfg, cal.as_ref());
            for &(id, w) in &a.objects {
                if bank.servo(id).is_none() {
                    bail!("--object {id}={w}: no emulated servo has ID {id}");
                }
                bank.place_between_jaws(id, w, 80.0);
            }
            let emu = EmulatorThread::spawn(&link, bank)?;
            let hand = backend::connect_serial(&cfg, &link, BackendKind::Emulated)?;
            let name = format!("emulator on {}", link.display());
            (
                cfg.spec.clone(),
                Box::new(Local::start(hand, Some(emu), &name)?),
            )
        }
        (None, None, Some(dep)) => {
            let name = a
                .hand_name
                .clone()
                .context("--deployment needs --hand-name")?;
            let remote = Remote::start(dep, &a.config_dir, &name)?;
            (remote.spec.clone(), Box::new(remote))
        }
        _ => bail!(
            "say where the hand is: --port P, --backend pty, or --deployment D --hand-name NAME"
        ),
    };
    let mut jog = Jog::new(&spec, a.effort);
    // Not `ratatui::init()`: it panics where there is no terminal (stdin or stdout redirected).
    let mut terminal = ratatui::try_init()
        .context("jog needs a terminal (stdin and stdout a tty): cannot set it up")?;
    let r = ui(&mut terminal, &mut jog, &spec, target.as_mut());
    ratatui::restore();
    r?;
    out!("jog: {}", jog.message);
    Ok(ExitCode::SUCCESS)
}

fn hand_config(a: &JogArgs) -> Result<HandConfig> {
    let file = a
        .config
        .clone()
        .unwrap_or_else(|| a.config_dir.join("hands/left.toml"));
    Ok(HandConfig::load(&file)?)
}

fn ui(
    terminal: &mut ratatui::DefaultTerminal,
    jog: &mut Jog,
    spec: &HandSpec,
    target: &mut dyn Target,
) -> Result<()> {
    while !jog.quit {
        if let Some(m) = target.outcome() {
            jog.message = m;
        }
        let reading = target.reading();
        terminal.draw(|f| draw(f, jog, spec, &reading, &target.describe()))?;
        if !event::poll(Duration::from_millis(50))? {
            continue;
        }
        let TermEvent::Key(k) = event::read()? else {
            continue;
        };
        if k.kind != KeyEventKind::Press {
            continue;
        }
        let key = match k.code {
            KeyCode::Up => Key::Up,
            KeyCode::Down => Key::Down,
            KeyCode::Left => Key::Left,
            KeyCode::Right => Key::Right,
            KeyCode::Char(c) => Key::Char(c),
            KeyCode::Esc => Key::Char('q'),
            _ => continue,
        };
        if let Some(c) = jog.on_key(key, spec, &reading) {
            target.act(c);
        }
    }
    Ok(())
}

/// The screen: one row per joint (position in its travel, speed, effort, contact, faults), the
/// jog's settings and its last message.
fn draw(f: &mut Frame, jog: &Jog, spec: &HandSpec, r: &Reading, target: &str) {
    let [head, table, foot] = Layout::vertical([
        Constraint::Length(4),
        Constraint::Length(JOINT_COUNT as u16 + 3),
        Constraint::Min(3),
    ])
    .areas(f.area());
    f.render_widget(
        Paragraph::new(vec![
            Line::from(format!("hand `{}` · {target} · {}", spec.name, r.activity)),
            Line::from(format!(
                "step {} mm · effort {} · speed {} mm/s",
                jog.step_mm(),
                jog.effort,
                jog.speed_mm_s
            )),
        ])
        .block(Block::bordered().title(" hand-agent jog ")),
        head,
    );
    let rows = (0..JOINT_COUNT).map(|j| {
        let js = &spec.joints[j];
        let (bar, mm) = match r.q_mm {
            Some(q) => (
                travel_bar(q[j], js.travel_mm, 21),
                format!("{:7.2} mm", q[j]),
            ),
            None => ("(not homed)".to_string(), "      -   ".to_string()),
        };
        Row::new(vec![
            format!("{} q{j}", if j == jog.selected { ">" } else { " " }),
            role_name(js.role),
            bar,
            mm,
            format!("{:6.1}", r.speed_mm_s[j]),
            r.effort[j].to_string(),
            if r.contact[j] { "contact" } else { "" }.to_string(),
            r.faults[j].join(", "),
        ])
    });
    f.render_widget(
        Table::new(
            rows,
            [
                Constraint::Length(4),
                Constraint::Length(16),
                Constraint::Length(22),
                Constraint::Length(10),
                Constraint::Length(7),
                Constraint::Length(6),
                Constraint::Length(8),
                Constraint::Min(10),
            ],
        )
        .header(Row::new(vec![
            "", "joint", "travel", "position", "mm/s", "effort", "", "faults",
        ]))
        .block(Block::bordered()),
        table,
    );
    f.render_widget(
        Paragraph::new(vec![
            Line::from(jog.message.as_str()),
            Line::from(""),
            Line::from(
                "arrows: joint, step · [ ]: step size · - +: effort · o/c: open/close gripper",
            ),
            Line::from("H: home · space: stop · R: reset · q: quit"),
        ])
        .wrap(ratatui::widgets::Wrap { trim: true })
        .block(Block::bordered().title(" last ")),
        foot,
    );
}

/// "BaseJaw" as "base jaw".
fn role_name(role: tasks::JointRole) -> String {
    let mut out = String::new();
    for c in format!("{role:?}").chars() {
        if c.is_uppercase() && !out.is_empty() {
            out.push(' ');
        }
        out.extend(c.to_lowercase());
    }
    out
}

/// What the worker shares with the screen.
#[derive(Default)]
struct Shared {
    reading: Reading,
    outcome: Option<String>,
}

/// A hand on a local bus, owned by a worker thread.
struct Local {
    tx: Option<mpsc::Sender<Command>>,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    name: String,
    join: Option<std::thread::JoinHandle<()>>,
    _emu: Option<EmulatorThread>,
}

/// The hand's monitor: copies every tick's snapshot to the screen, and stops a move when the
/// stop key was pressed.
struct Live {
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
}

impl Monitor for Live {
    fn after_read(&mut self, s: &Snapshot) -> Verdict {
        let mut sh = lock(&self.shared);
        let r = &mut sh.reading;
        r.q_mm = s.q_mm;
        r.speed_mm_s = s.speed_mm_s;
        r.effort = std::array::from_fn(|j| s.orders[j].effort);
        r.contact = s.contact;
        if self.stop.load(Ordering::Relaxed) {
            Verdict::Stop("stopped by the stop key".into())
        } else {
            Verdict::Continue
        }
    }
    fn as_any(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

fn lock(m: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Local {
    fn start(mut hand: AnyHand, emu: Option<EmulatorThread>, name: &str) -> Result<Self> {
        let shared = Arc::new(Mutex::new(Shared::default()));
        let stop = Arc::new(AtomicBool::new(false));
        hand.set_monitor(Box::new(Live {
            shared: shared.clone(),
            stop: stop.clone(),
        }));
        let (tx, rx) = mpsc::channel();
        let (sh, st) = (shared.clone(), stop.clone());
        let join = std::thread::Builder::new()
            .name("jog-hand".into())
            .spawn(move || worker(hand, rx, sh, st))?;
        Ok(Local {
            tx: Some(tx),
            shared,
            stop,
            name: name.to_string(),
            join: Some(join),
            _emu: emu,
        })
    }
}

impl Drop for Local {
    fn drop(&mut self) {
        self.tx.take();
        if let Some(j) = self.join.take() {
            let _ = j.join();
        }
    }
}

impl Target for Local {
    fn reading(&self) -> Reading {
        lock(&self.shared).reading.clone()
    }
    fn act(&mut self, c: Command) {
        if c == Command::Stop {
            self.stop.store(true, Ordering::Relaxed);
        }
        if let Some(tx) = &self.tx {
            if tx.send(c).is_err() {
                lock(&self.shared).outcome = Some("the hand's worker has ended".into());
            }
        }
    }
    fn outcome(&mut self) -> Option<String> {
        lock(&self.shared).outcome.take()
    }
    fn describe(&self) -> String {
        self.name.clone()
    }
}

/// Owns the hand: one action at a time, 50 Hz ticks in between (the standing orders, and fresh
/// readings for the screen). A control error is shown and nothing is retried.
fn worker(
    mut hand: AnyHand,
    rx: mpsc::Receiver<Command>,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
) {
    let set = |activity: &str, outcome: Option<String>| {
        let mut sh = lock(&shared);
        sh.reading.activity = activity.to_string();
        if outcome.is_some() {
            sh.outcome = outcome;
        }
    };
    set("idle", None);
    loop {
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(command) => {
                set(&describe(&command), None);
                let spec = hand.spec().clone();
                let r: Result<String, control::ControlError> = match command {
                    Command::Move {
                        joint, target_mm, ..
                    } => {
                        let Some(m) = JointMove::of_command(&command) else {
                            continue;
                        };
                        // A move is done within the joint's tolerance; its standing order
                        // then takes it the rest of the way (the table shows it settle).
                        hand.execute(&[m]).map(|o| match o.first() {
                            Some((_, control::MoveOutcome::Contact { at_mm })) => {
                                format!("q{joint}: contact at {at_mm:.2} mm")
                            }
                            _ => format!("q{joint}: reached its goal {target_mm:.2} mm"),
                        })
                    }
                    Command::Release { gripper } => hand
                        .execute(&control::release_moves(&spec, gripper))
                        .map(|_| format!("{gripper:?} jaw open").to_lowercase()),
                    Command::Home => hand.home().map(|_| "homed".to_string()),
                    Command::Reset => hand.reset().map(|_| "reset".to_string()),
                    Command::Stop => {
                        Ok("stop key: nothing else is moving; standing orders kept".to_string())
                    }
                    other => Ok(format!("{other:?}: not a jog command")),
                };
                stop.store(false, Ordering::Relaxed);
                set("idle", Some(r.unwrap_or_else(|e| format!("error: {e}"))));
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if let Err(e) = hand.hold(Duration::from_millis(20)) {
                    set("idle", Some(format!("error: {e}")));
                    std::thread::sleep(Duration::from_millis(200));
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => return,
        }
        let dis = hand.disabled();
        let faults: [Vec<String>; JOINT_COUNT] = std::array::from_fn(|j| {
            let mut f: Vec<String> = hand.feedback()[j]
                .faults
                .list()
                .iter()
                .map(|x| x.to_string())
                .collect();
            if dis[j] {
                f.push("disabled".into());
            }
            f
        });
        lock(&shared).reading.faults = faults;
    }
}

fn describe(c: &Command) -> String {
    match c {
        Command::Move { joint, .. } => format!("moving q{joint}"),
        Command::Release { gripper } => format!("opening {gripper:?}").to_lowercase(),
        Command::Home => "homing".into(),
        Command::Stop => "stopping".into(),
        Command::Reset => "resetting".into(),
        other => format!("{other:?}").to_lowercase(),
    }
}

/// A live agent: its state stream feeds the screen, actions go as commands.
struct Remote {
    spec: HandSpec,
    hand: String,
    shared: Arc<Mutex<Shared>>,
    tx: tokio::sync::mpsc::UnboundedSender<Command>,
    _rt: tokio::runtime::Runtime,
}

impl Remote {
    fn start(dep_file: &std::path::Path, config_dir: &std::path::Path, hand: &str) -> Result<Self> {
        let dep = protocol::deploy::Deployment::load(dep_file, config_dir)?;
        let entry = dep
            .agent(hand)
            .with_context(|| format!("{}: no agent for hand `{hand}`", dep_file.display()))?;
        let cfg = HandConfig::load(&entry.config)?;
        let zopts = agent_runtime::net::options_for(&dep, &protocol::deploy::Role::Orchestrator)?;
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()?;
        let shared = Arc::new(Mutex::new(Shared::default()));
        lock(&shared).reading.activity = "waiting for the agent's state".into();
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<Command>();
        let config = zopts.config()?;
        let key = protocol::hand_state(hand);
        let (session, sub) = rt.block_on(async {
            let session = zenoh::open(config)
                .await
                .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
            let sub = agent_runtime::sub::Decoded::<AgentState>::declare(
                &session,
                &key,
                agent_runtime::sub::Drops::new("an agent state"),
            )
            .await
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
            anyhow::Ok((session, sub))
        })?;
        let sh = shared.clone();
        rt.spawn(async move {
            while let Some((_, st)) = sub.recv().await {
                lock(&sh).reading = reading_of(&st);
            }
        });
        let (sh, name, token) = (shared.clone(), hand.to_string(), dep.token.clone());
        rt.spawn(async move {
            let mut n = 0u64;
            while let Some(command) = rx.recv().await {
                n += 1;
                let msg = ToAgent {
                    version: VERSION,
                    id: format!("jog-{}-{n}", std::process::id()),
                    run: None,
                    token: token.as_ref().map(|t| t.expose().to_string()),
                    run_secret: None,
                    force: false,
                    command,
                };
                let r =
                    hand_agent::commander::command(&session, &name, &msg, Duration::from_secs(5))
                        .await;
                let outcome = match r {
                    Ok(reply) if reply.ok => format!("`{}` accepted", msg.id),
                    Ok(reply) => format!(
                        "refused: {}",
                        reply.error.unwrap_or_else(|| "no reason given".into())
                    ),
                    Err(e) => format!("error: {e}"),
                };
                lock(&sh).outcome = Some(outcome);
            }
        });
        Ok(Remote {
            spec: cfg.spec,
            hand: hand.to_string(),
            shared,
            tx,
            _rt: rt,
        })
    }
}

/// The screen's view of an agent's state.
fn reading_of(s: &AgentState) -> Reading {
    Reading {
        q_mm: s.homed.then_some(s.q_mm),
        speed_mm_s: s.speed_mm_s,
        effort: s.effort,
        contact: s.contact,
        faults: std::array::from_fn(|j| {
            if s.disabled[j] {
                vec!["disabled".to_string()]
            } else {
                vec![]
            }
        }),
        activity: match (&s.fault, &s.reason) {
            (Some(f), _) => format!("{} (fault: {f})", s.activity),
            (None, Some(r)) => format!("{} ({r})", s.activity),
            (None, None) => s.activity.to_string(),
        },
    }
}

impl Target for Remote {
    fn reading(&self) -> Reading {
        lock(&self.shared).reading.clone()
    }
    fn act(&mut self, c: Command) {
        if self.tx.send(c).is_err() {
            lock(&self.shared).outcome = Some("the zenoh session has ended".into());
        }
    }
    fn outcome(&mut self) -> Option<String> {
        lock(&self.shared).outcome.take()
    }
    fn describe(&self) -> String {
        format!("agent `{}`", self.hand)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;

    #[test]
    fn the_screen_shows_every_joint_in_its_travel_and_the_selection() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let spec = HandConfig::load(dir.join("hands/left.toml")).unwrap().spec;
        let jog = Jog::new(&spec, 300);
        let r = Reading {
            q_mm: Some([10.0; JOINT_COUNT]),
            contact: [true, false, false, false, false, false, false],
            activity: "idle".into(),
            ..Reading::default()
        };
        let mut t = ratatui::Terminal::new(TestBackend::new(110, 20)).unwrap();
        t.draw(|f| draw(f, &jog, &spec, &r, "test")).unwrap();
        let text: String = t
            .backend()
            .buffer()
            .content()
            .iter()
            .map(|c| c.symbol())
            .collect();
        assert!(text.contains("> q0"), "{text}");
        assert!(text.contains("10.00 mm"), "{text}");
        assert!(text.contains("contact"), "{text}");
        assert!(text.contains("step 1 mm"), "{text}");
    }
}
