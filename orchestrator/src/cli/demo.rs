//! The one-command demo: free loopback ports, two `hand-agent run` processes on simulated
//! backends listening on them, and the orchestrator connecting to both as a zenoh peer (no
//! router, no multicast). With `--router`, an `orchestrator router` on a loopback port instead,
//! every process its client. The agents (and the router) end with the demo, whatever happens:
//! SIGTERM then SIGKILL when it drops them, and the kernel's SIGTERM (`PR_SET_PDEATHSIG`) if it
//! dies first, even by SIGKILL.

use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};

/// A child process ended on drop: SIGTERM (an agent stops, keeping its grasps, and leaves), then
/// SIGKILL if it is still there after [`TERM_GRACE`].
pub struct Agent {
    pub endpoint: String,
    pub child: Child,
}

/// How long a child has to leave after SIGTERM.
pub const TERM_GRACE: Duration = Duration::from_millis(1500);

impl Drop for Agent {
    fn drop(&mut self) {
        end_child(&mut self.child, TERM_GRACE);
    }
}

/// Ends every one of `agents` at once: SIGTERM to all, then each has what is left of
/// [`TERM_GRACE`] before SIGKILL.
pub fn end_all(agents: Vec<Agent>) {
    for a in &agents {
        if let Ok(pid) = i32::try_from(a.child.id()) {
            // SAFETY: kill(2) on our own child's pid; it is not reaped before its drop below.
            unsafe { libc::kill(pid, libc::SIGTERM) };
        }
    }
    drop(agents);
}

/// Ends `child`: SIGTERM, up to `grace` to leave, then SIGKILL; reaped either way.
pub fn end_child(child: &mut Child, grace: Duration) {
    if let Ok(Some(_)) = child.try_wait() {
        return;
    }
    if let Ok(pid) = i32::try_from(child.id()) {
        // SAFETY: kill(2) on our own child's pid, which is not reaped yet (try_wait above).
        unsafe { libc::kill(pid, libc::SIGTERM) };
    }
    let t0 = Instant::now();
    while t0.elapsed() < grace {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = child.kill();
    let _ = child.wait();
}

/// Makes the process `cmd` starts die with this one: the kernel sends it SIGTERM when the
/// thread that started it ends (`PR_SET_PDEATHSIG`; start children from a thread that lives as
/// long as the process, as the demo and the campaigns do from their main thread). A child
/// whose parent is already gone by the time it starts does not start. Elsewhere than Linux,
/// nothing (the parent's drop still ends it).
pub fn die_with_parent(cmd: &mut Command) -> &mut Command {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: getpid is async-signal-safe.
        let parent = unsafe { libc::getpid() };
        // SAFETY: prctl(PR_SET_PDEATHSIG) and getppid are async-signal-safe and touch nothing
        // of the parent's memory: allowed between fork and exec.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                if libc::getppid() != parent {
                    return Err(std::io::Error::other("the parent is gone"));
                }
                Ok(())
            })
        }
    }
    #[cfg(not(target_os = "linux"))]
    cmd
}

/// A loopback TCP port that was free a moment ago.
pub fn free_port() -> Result<u16> {
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

/// A program that serves hands: `program PREFIX… run --hand …`.
#[derive(Debug, Clone)]
pub struct AgentBin {
    pub program: PathBuf,
    pub prefix: Vec<String>,
}

/// What serves a demo's hands: the given `hand-agent` binary, else this binary itself (it links
/// the same agent library): `cargo run -p orchestrator -- demo` builds one binary, once, and
/// never starts a second build with another feature set.
pub fn agent_binary(explicit: Option<&Path>) -> Result<AgentBin> {
    match explicit {
        Some(p) => Ok(AgentBin {
            program: p.to_path_buf(),
            prefix: vec![],
        }),
        // This binary serves hands too (`orchestrator hand-agent run`, the same code as
        // `hand-agent run`): a demo needs no second build.
        None => Ok(AgentBin {
            program: std::env::current_exe()?,
            prefix: vec!["hand-agent".into()],
        }),
    }
}

/// Starts `orchestrator router` (this binary) on a free loopback port with a plain-TCP
/// deployment written to `dir`; returns it once it listens, and its endpoint.
pub fn spawn_router(dir: &Path, config_dir: &Path, timeout: Duration) -> Result<Agent> {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
    std::fs::create_dir_all(dir)?;
    let dep = dir.join("demo-router.toml");
    std::fs::write(
        &dep,
        format!(
            "name = \"demo-router\"\n[router]\nlisten = [\"{endpoint}\"]\n[zenoh]\nmode = \"client\"\n\
             [[agents]]\nhand = \"left\"\nconfig = \"hands/left.toml\"\n\
             [[agents]]\nhand = \"right\"\nconfig = \"hands/right.toml\"\n"
        ),
    )?;
    let mut cmd = Command::new(std::env::current_exe()?);
    cmd.arg("router")
        .arg("--deployment")
        .arg(&dep)
        .arg("--config-dir")
        .arg(config_dir);
    wait_ready(cmd, "router", endpoint, "listening on", timeout)
}

/// Starts one agent and waits for it to say it is ready (homed and serving). With `router`,
/// the agent is a client of it; else it listens on a free loopback port.
/// Spawns `hand-agent run` for `hand`; with `token`, its commands must carry it (given in the
/// child's environment, never on its command line).
#[allow(clippy::too_many_arguments)]
pub fn spawn_agent(
    bin: &AgentBin,
    hand: &str,
    hand_file: &Path,
    config_dir: &Path,
    time_scale: f64,
    timeout: Duration,
    router: Option<&str>,
    token: Option<&protocol::secret::Secret>,
) -> Result<Agent> {
    let mut cmd = Command::new(&bin.program);
    cmd.args(&bin.prefix)
        .args(["run", "--hand", hand, "--config"])
        .arg(hand_file);
    let endpoint = link(&mut cmd, config_dir, time_scale, router, token)?;
    wait_ready(cmd, hand, endpoint, "ready", timeout)
}

/// An agent's common flags: its config folder, time scale, where it is on the network (a
/// client of `router`, else listening on a free loopback port: returned), and its token (in
/// its environment, never on its command line).
fn link(
    cmd: &mut Command,
    config_dir: &Path,
    time_scale: f64,
    router: Option<&str>,
    token: Option<&protocol::secret::Secret>,
) -> Result<String> {
    cmd.arg("--config-dir")
        .arg(config_dir)
        .args(["--time-scale", &time_scale.to_string()]);
    let endpoint = match router {
        Some(r) => {
            cmd.args(["--mode", "client", "--connect", r]);
            r.to_string()
        }
        None => {
            let e = format!("tcp/127.0.0.1:{}", free_port()?);
            cmd.args(["--listen", &e]);
            e
        }
    };
    match token {
        Some(t) => cmd.env(protocol::deploy::TOKEN_ENV, t.expose()),
        None => cmd.env_remove(protocol::deploy::TOKEN_ENV),
    };
    Ok(endpoint)
}

/// Spawns `orchestrator arm-agent run` for `arm` of `embodiment` (the simulated arm), as
/// [`spawn_agent`] does for a hand.
#[allow(clippy::too_many_arguments)]
pub fn spawn_arm_agent(
    arm: &str,
    embodiment: &Path,
    config_dir: &Path,
    time_scale: f64,
    timeout: Duration,
    router: Option<&str>,
    token: Option<&protocol::secret::Secret>,
) -> Result<Agent> {
    let mut cmd = Command::new(std::env::current_exe()?);
    cmd.args(["arm-agent", "run", "--arm", arm, "--embodiment"])
        .arg(embodiment);
    let endpoint = link(&mut cmd, config_dir, time_scale, router, token)?;
    wait_ready(cmd, &format!("arm {arm}"), endpoint, "ready", timeout)
}

/// Spawns `cmd` and waits for a stdout line containing `needle`.
fn wait_ready(
    mut cmd: Command,
    hand: &str,
    endpoint: String,
    needle: &'static str,
    timeout: Duration,
) -> Result<Agent> {
    let mut child = die_with_parent(&mut cmd)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting `{hand}`"))?;
    let stdout = child.stdout.take().expect("piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let ready = line.contains(needle);
            let _ = tx.send(line);
            if ready {
                break;
            }
        }
    });
    let t0 = Instant::now();
    let agent = Agent { endpoint, child };
    loop {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(l) if l.contains(needle) => return Ok(agent),
            Ok(_) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) if t0.elapsed() < timeout => {}
            Err(_) => bail!(
                "agent `{hand}` did not become ready within {:.0} s",
                timeout.as_secs_f64()
            ),
        }
    }
}
