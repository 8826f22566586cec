//! The one-command demo: free loopback ports, two `hand-agent run` processes on simulated
//! backends listening on them, and the orchestrator connecting to both as a zenoh peer (no
//! router, no multicast). The agents are killed when the demo ends, whatever happens.

use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};

/// A child process killed on drop.
pub struct Agent {
    pub hand: String,
    pub endpoint: String,
    pub child: Child,
}

impl Drop for Agent {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A loopback TCP port that was free a moment ago.
pub fn free_port() -> Result<u16> {
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

/// The `hand-agent` binary: next to this one, or built on the spot when run through cargo.
pub fn agent_binary(explicit: Option<&Path>) -> Result<PathBuf> {
    if let Some(p) = explicit {
        return Ok(p.to_path_buf());
    }
    let me = std::env::current_exe()?;
    let sibling = me.with_file_name("hand-agent");
    if let Ok(cargo) = std::env::var("CARGO") {
        // Under `cargo run`: make sure the sibling is current.
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut cmd = Command::new(cargo);
        cmd.current_dir(&root).args([
            "build",
            "--quiet",
            "-p",
            "hand-agent",
            "--bin",
            "hand-agent",
        ]);
        if me
            .parent()
            .and_then(|p| p.file_name())
            .is_some_and(|n| n == "release")
        {
            cmd.arg("--release");
        }
        let st = cmd.status().context("building hand-agent")?;
        if !st.success() {
            bail!("cargo build -p hand-agent failed");
        }
    }
    if !sibling.exists() {
        bail!(
            "{} not found: build it with `cargo build -p hand-agent`, or pass --agent-bin",
            sibling.display()
        );
    }
    Ok(sibling)
}

/// Starts one agent and waits for it to say it is ready (homed and serving).
pub fn spawn_agent(
    bin: &Path,
    hand: &str,
    hand_file: &Path,
    config_dir: &Path,
    time_scale: f64,
    timeout: Duration,
) -> Result<Agent> {
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut child = Command::new(bin)
        .args(["run", "--hand", hand, "--config"])
        .arg(hand_file)
        .arg("--config-dir")
        .arg(config_dir)
        .args([
            "--listen",
            &endpoint,
            "--time-scale",
            &time_scale.to_string(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting {}", bin.display()))?;
    let stdout = child.stdout.take().expect("piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let ready = line.contains("ready");
            let _ = tx.send(line);
            if ready {
                break;
            }
        }
    });
    let t0 = Instant::now();
    let agent = Agent {
        hand: hand.into(),
        endpoint,
        child,
    };
    loop {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(l) if l.contains("ready") => return Ok(agent),
            Ok(_) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) if t0.elapsed() < timeout => {}
            Err(_) => bail!(
                "agent `{hand}` did not become ready within {:.0} s",
                timeout.as_secs_f64()
            ),
        }
    }
}
