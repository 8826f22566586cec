//! Multi-process fault campaigns on the bimanual transfer (simulated hands, real processes,
//! zenoh on loopback):
//!
//! - **R1**: SIGKILL one hand agent at a random moment. Every run must end not-succeeded, and
//!   the other hand must still hold whatever it held, judged from its simulated world's grip
//!   (friction capacity against the object's weight), reported on its own state stream.
//! - **R2**: SIGSTOP the orchestrator at a random moment (time scale 1). Every agent that was
//!   moving must report `stopped` within its deadman; after SIGCONT nothing resumes.
//! - **Load** ([`load`]): the demo on a busy computer (busy loops, an fsync writer, both).

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use protocol::{self, Activity, AgentState};

use crate::cli::demo::{spawn_agent, Agent};

/// The latest states of both hands, with when each arrived.
type Seen = Arc<Mutex<Vec<(Instant, AgentState)>>>;

struct Trial {
    agents: Vec<Agent>,
    orch: Child,
    seen: Seen,
    _sub: zenoh::pubsub::Subscriber<()>,
    session: zenoh::Session,
}

fn start(
    rt: &tokio::runtime::Runtime,
    agent_bin: &crate::cli::demo::AgentBin,
    config_dir: &Path,
    scale: f64,
    dir: &Path,
) -> Result<Trial> {
    let mut agents = vec![];
    for h in ["left", "right"] {
        agents.push(spawn_agent(
            agent_bin,
            h,
            &config_dir.join(format!("hands/{h}.toml")),
            config_dir,
            scale,
            Duration::from_secs(120),
            None,
            None,
        )?);
    }
    let connect: Vec<String> = agents
        .iter()
        .map(|a| format!("\"{}\"", a.endpoint))
        .collect();
    let dep = dir.join("deployment.toml");
    std::fs::write(
        &dep,
        format!(
            "name = \"campaign\"\ntime_scale = {scale}\n[zenoh]\nconnect = [{}]\n[[agents]]\nhand = \"left\"\nconfig = \"hands/left.toml\"\n[[agents]]\nhand = \"right\"\nconfig = \"hands/right.toml\"\n",
            connect.join(", ")
        ),
    )?;
    let seen: Seen = Arc::new(Mutex::new(vec![]));
    let z = hand_agent::agent::ZenohOptions {
        connect: agents.iter().map(|a| a.endpoint.clone()).collect(),
        ..Default::default()
    };
    let (session, sub) = rt.block_on(async {
        let s = zenoh::open(z.config()?)
            .await
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        let seen = seen.clone();
        let drops = agent_runtime::sub::Drops::new("an agent state");
        let sub = s
            .declare_subscriber(protocol::ALL_HAND_STATES)
            .callback(move |smp| {
                if let Some(st) = agent_runtime::sub::decode::<AgentState>(&smp, &drops) {
                    let mut v = seen.lock().unwrap_or_else(|e| e.into_inner());
                    v.push((Instant::now(), st));
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        anyhow::Ok((s, sub))
    })?;
    let me = std::env::current_exe()?;
    let mut orch = Command::new(me);
    let orch = crate::cli::demo::die_with_parent(&mut orch)
        .args([
            "run",
            &config_dir
                .join("protocols/bimanual-transfer.toml")
                .to_string_lossy(),
            "--embodiment",
            &config_dir
                .join("embodiments/humanoid.toml")
                .to_string_lossy(),
            "--deployment",
        ])
        .arg(&dep)
        .arg("--config-dir")
        .arg(config_dir)
        .arg("--runs-dir")
        .arg(dir.join("runs"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .context("starting the orchestrator")?;
    Ok(Trial {
        agents,
        orch,
        seen,
        _sub: sub,
        session,
    })
}

fn last_of(seen: &Seen, hand: &str, before: Option<Instant>) -> Option<(Instant, AgentState)> {
    let v = seen.lock().unwrap_or_else(|e| e.into_inner());
    v.iter()
        .rev()
        .find(|(t, s)| s.hand == hand && before.is_none_or(|b| *t <= b))
        .cloned()
}

/// Waits until a hand reports its first command running (the run has started).
fn wait_started(seen: &Seen, within: Duration) -> Result<Instant> {
    let t0 = Instant::now();
    while t0.elapsed() < within {
        let v = seen.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((t, _)) = v.iter().find(|(_, s)| s.run.is_some()) {
            return Ok(*t);
        }
        drop(v);
        std::thread::sleep(Duration::from_millis(5));
    }
    anyhow::bail!("the run did not start within {:.0} s", within.as_secs_f64())
}

fn held(s: &AgentState) -> bool {
    s.grip
        .as_ref()
        .is_some_and(|g| g.lifted && !g.dropped && g.capacity_n >= g.weight_n)
}

fn wait_exit(c: &mut Child, within: Duration) -> Option<std::process::ExitStatus> {
    let t0 = Instant::now();
    while t0.elapsed() < within {
        if let Ok(Some(s)) = c.try_wait() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = c.kill();
    c.wait().ok()
}

/// A uniform pseudo-random number in [0, 1) from a seed and a counter (splitmix64).
fn uniform(seed: u64, i: u64) -> f64 {
    let mut z = seed.wrapping_add(i.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
}

fn rt() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

/// R1. Returns the printed table's figures: (trials, not succeeded, survivor was holding,
/// survivor still holding, released).
pub fn r1(
    agent_bin: &crate::cli::demo::AgentBin,
    config_dir: &Path,
    trials: usize,
    seed: u64,
) -> Result<[usize; 5]> {
    let rt = rt()?;
    let mut f = [0usize; 5];
    let bar = hand_agent::progress::bar(trials as u64, "R1 SIGKILL");
    for i in 0..trials {
        bar.inc(1);
        let dir = std::env::temp_dir().join(format!("r1-{}-{i}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let mut t = start(&rt, agent_bin, config_dir, 10.0, &dir)?;
        let victim = (uniform(seed, 2 * i as u64) * 2.0) as usize;
        let (vname, sname) = if victim == 0 {
            ("left", "right")
        } else {
            ("right", "left")
        };
        // The run lasts about 3.5 s wall at 10x from its first command: kill within it.
        let started = wait_started(&t.seen, Duration::from_secs(60))?;
        let at = Duration::from_secs_f64(3.0 * uniform(seed, 2 * i as u64 + 1));
        while started.elapsed() < at {
            std::thread::sleep(Duration::from_millis(5));
        }
        let killed = Instant::now();
        let _ = t.agents[victim].child.kill();
        let before = last_of(&t.seen, sname, Some(killed)).map(|(_, s)| s);
        let status = wait_exit(&mut t.orch, Duration::from_secs(20));
        std::thread::sleep(Duration::from_millis(500));
        let after = last_of(&t.seen, sname, None).map(|(_, s)| s);
        f[0] += 1;
        if status.is_some_and(|s| !s.success()) {
            f[1] += 1;
        }
        let was = before.as_ref().is_some_and(held);
        let still = after.as_ref().is_some_and(held);
        if was {
            f[2] += 1;
            if still {
                f[3] += 1;
            } else {
                f[4] += 1;
            }
        }
        eprintln!(
            "R1 trial {i}: killed {vname} {:.2} s into the run; run {}; survivor {sname} {}",
            at.as_secs_f64(),
            match status {
                Some(s) if s.success() => "SUCCEEDED",
                Some(_) => "ended not succeeded",
                None => "did not end",
            },
            match (was, still) {
                (true, true) => "held its object and still holds it",
                (true, false) => "LET GO",
                (false, _) => "held nothing yet",
            }
        );
        rt.block_on(async { t.session.close().await }).ok();
        drop(t);
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(f)
}

/// R2 figures.
pub struct R2 {
    pub trials: usize,
    /// Agents that were running at the freeze.
    pub moving: usize,
    /// Of those, stopped by the deadman.
    pub stopped: usize,
    /// Wall ms from SIGSTOP to the stopped state seen, per stopped agent.
    pub seen_ms: Vec<f64>,
    /// The agent's own heartbeat age at its stop (ms), per stopped agent.
    pub age_ms: Vec<f64>,
    /// Agents that ran again after SIGCONT.
    pub resumed: usize,
}

/// R2 at time scale 1.
pub fn r2(
    agent_bin: &crate::cli::demo::AgentBin,
    config_dir: &Path,
    trials: usize,
    seed: u64,
) -> Result<R2> {
    let rt = rt()?;
    let mut r = R2 {
        trials: 0,
        moving: 0,
        stopped: 0,
        seen_ms: vec![],
        age_ms: vec![],
        resumed: 0,
    };
    let bar = hand_agent::progress::bar(trials as u64, "R2 SIGSTOP");
    for i in 0..trials {
        bar.inc(1);
        let dir = std::env::temp_dir().join(format!("r2-{}-{i}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        let mut t = start(&rt, agent_bin, config_dir, 1.0, &dir)?;
        let at = Duration::from_secs_f64(1.0 + 33.0 * uniform(seed, i as u64));
        let t0 = Instant::now();
        while t0.elapsed() < at {
            std::thread::sleep(Duration::from_millis(5));
        }
        let pid = nix::unistd::Pid::from_raw(t.orch.id() as i32);
        let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGSTOP);
        let frozen = Instant::now();
        r.trials += 1;
        std::thread::sleep(Duration::from_millis(1500));
        for h in ["left", "right"] {
            let Some((_, before)) = last_of(&t.seen, h, Some(frozen)) else {
                continue;
            };
            if before.activity != Activity::Running && before.activity != Activity::Paused {
                continue;
            }
            r.moving += 1;
            let v = t.seen.lock().unwrap_or_else(|e| e.into_inner()).clone();
            let mut prev_age = None;
            for (ts, s) in v.iter().filter(|(ts, s)| s.hand == h && *ts > frozen) {
                if s.activity == Activity::Stopped {
                    r.stopped += 1;
                    r.seen_ms.push((*ts - frozen).as_secs_f64() * 1000.0);
                    if let Some(a) = prev_age {
                        r.age_ms.push(a);
                    }
                    break;
                }
                prev_age = s.heartbeat_age_ms.or(prev_age);
            }
        }
        let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGCONT);
        let resumed_at = Instant::now();
        let _ = wait_exit(&mut t.orch, Duration::from_secs(10));
        std::thread::sleep(Duration::from_millis(1000));
        let v = t.seen.lock().unwrap_or_else(|e| e.into_inner()).clone();
        for h in ["left", "right"] {
            if v.iter()
                .any(|(ts, s)| s.hand == h && *ts > resumed_at && s.activity == Activity::Running)
            {
                r.resumed += 1;
            }
        }
        eprintln!("R2 trial {i}: froze at {:.1} s", at.as_secs_f64());
        rt.block_on(async { t.session.close().await }).ok();
        drop(t);
        let _ = std::fs::remove_dir_all(&dir);
    }
    r.seen_ms.sort_by(f64::total_cmp);
    r.age_ms.sort_by(f64::total_cmp);
    Ok(r)
}

pub use tasks::stats::percentile;

/// Where the binaries are.
pub fn agent_bin() -> Result<crate::cli::demo::AgentBin> {
    crate::cli::demo::agent_binary(None)
}
