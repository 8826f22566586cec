//! Helpers for the end-to-end tests: locating and spawning the workspace's binaries, temporary
//! paths, and waiting for a child to become ready ([`net`]: certificates, secured deployments,
//! network namespaces). The tests themselves live in `tests/tests/`.

#![forbid(unsafe_code)]

pub mod browser;
pub mod net;
pub mod watch;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Path of a workspace binary in the same target directory as the running test. It is built
/// when it is missing or older than this test executable (so `cargo test -p system-tests` on its
/// own never runs a stale binary), unless `SYSTEM_TESTS_NO_BUILD` is set (CI builds every
/// target first).
pub fn bin(name: &str) -> PathBuf {
    built(name, "", &["--bin", name])
}

/// Path of the example `name` of the workspace package `package`, built as [`bin`] builds.
pub fn example(package: &str, name: &str) -> PathBuf {
    built(package, &format!("examples/{name}"), &["--example", name])
}

fn built(package: &str, path: &str, target: &[&str]) -> PathBuf {
    static BUILT: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());
    let exe = std::env::current_exe().expect("test exe");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>");
    let path = if path.is_empty() {
        dir.join(package)
    } else {
        dir.join(path)
    };
    let mtime = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let stale = match (mtime(&path), mtime(&exe)) {
        (Some(b), Some(t)) => b < t,
        _ => true,
    };
    let key = format!("{package} {}", target.join(" "));
    let mut built = BUILT.lock().unwrap_or_else(|e| e.into_inner());
    let skip = std::env::var_os("SYSTEM_TESTS_NO_BUILD").is_some() && path.exists();
    if stale && !skip && !built.contains(&key) {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.current_dir(repo())
            .args(["build", "--quiet", "-p", package])
            .args(target);
        if dir.file_name().is_some_and(|p| p == "release") {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("run cargo build");
        assert!(status.success(), "cargo build -p {key} failed");
        built.push(key);
    }
    path
}

/// The repository root (for config files).
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// A fresh path in the temp dir, unique to this process and `tag`.
pub fn temp_path(tag: &str) -> PathBuf {
    std::env::temp_dir().join(format!("cartesian-hand-{}-{tag}", std::process::id()))
}

/// A child process killed when dropped.
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `hand-agent emulate --link LINK ARGS...` and waits until the link exists.
pub fn emulator(link: &Path, args: &[&str]) -> Proc {
    let child = Command::new(bin("hand-agent"))
        .arg("emulate")
        .arg("--link")
        .arg(link)
        .arg("--config")
        .arg(repo().join("config/hands/left.toml"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn hand-agent emulate");
    let p = Proc(child);
    let t0 = Instant::now();
    while !link.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "emulator did not create {}",
            link.display()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    p
}

/// The one run record in `runs` (a test gives each run its own folder).
pub fn the_run(runs: &Path) -> PathBuf {
    std::fs::read_dir(runs)
        .unwrap()
        .next()
        .expect("a run record")
        .unwrap()
        .path()
}

/// The `summary.json` of a run record.
pub fn summary_of(run: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(run.join("summary.json")).unwrap()).unwrap()
}

/// `orchestrator ARGS` to its end: whether it succeeded, and its stdout then stderr.
pub fn orchestrator(args: &[&str]) -> (bool, String) {
    let o = Command::new(bin("orchestrator"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.success(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        ),
    )
}

/// Runs `orchestrator demo ARGS` with its record in `runs`; it must succeed. Its stdout.
pub fn demo_into(runs: &Path, args: &[&str]) -> String {
    let out = Command::new(bin("orchestrator"))
        .current_dir(repo())
        .arg("demo")
        .args(args)
        .arg("--runs-dir")
        .arg(runs)
        .output()
        .unwrap();
    let s = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{s}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    s
}

/// A loopback port that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Copies the repository's hands, procedures, objects and templates into `dir` (a config folder
/// a test may edit).
pub fn copy_config(dir: &Path) {
    for sub in ["hands", "procedures", "objects", "templates"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
        for e in std::fs::read_dir(repo().join("config").join(sub)).unwrap() {
            let p = e.unwrap().path();
            std::fs::copy(&p, dir.join(sub).join(p.file_name().unwrap())).unwrap();
        }
    }
}

/// Starts `hand-agent run` for `hand` and waits for "ready".
pub fn agent(hand: &str, port: u16, scale: f64) -> Proc {
    agent_with(hand, port, scale, &[])
}

/// [`agent`] with extra arguments.
pub fn agent_with(hand: &str, port: u16, scale: f64, extra: &[&str]) -> Proc {
    let child = Command::new(bin("hand-agent"))
        .current_dir(repo())
        .args([
            "run",
            "--hand",
            hand,
            "--config",
            &format!("config/hands/{hand}.toml"),
        ])
        .args([
            "--listen",
            &format!("tcp/127.0.0.1:{port}"),
            "--time-scale",
            &scale.to_string(),
        ])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    once_ready(child, "agent")
}

/// `child` (its stdout piped), once a line of its says it is ready (within 60 s); its stdout
/// drained after. Panics, naming `what`, if it exits first.
pub fn once_ready(mut child: Child, what: &str) -> Proc {
    let mut lines = BufReader::new(child.stdout.take().expect("stdout piped")).lines();
    let t0 = Instant::now();
    loop {
        let l = lines
            .next()
            .unwrap_or_else(|| panic!("{what} exited"))
            .unwrap();
        if l.contains("ready") {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "{what} not ready");
    }
    std::thread::spawn(move || for _ in lines {});
    Proc(child)
}

/// The shipped embodiment `config/embodiments/<name>.toml`, loaded with the shipped hands.
pub fn embodiment(name: &str) -> arm_adapters::Embodiment {
    let dir = repo().join("config");
    let hands: Vec<String> = tasks::HandConfig::load_all(&dir)
        .unwrap()
        .into_keys()
        .collect();
    arm_adapters::Embodiment::load(dir.join(format!("embodiments/{name}.toml")), &hands).unwrap()
}

/// `arm-agent run --arm A --embodiment config/embodiments/<E>.toml --config-dir config ARGS`,
/// from the repository (not started).
pub fn arm_agent_command(arm: &str, embodiment: &str, args: &[&str]) -> Command {
    let mut c = Command::new(bin("arm-agent"));
    c.current_dir(repo())
        .args(["run", "--arm", arm, "--embodiment"])
        .arg(format!("config/embodiments/{embodiment}.toml"))
        .args(["--config-dir", "config"])
        .args(args);
    c
}

/// [`arm_agent_command`], started, once it says it is ready (its stdout drained after).
pub fn arm_agent(arm: &str, embodiment: &str, args: &[&str]) -> Proc {
    let child = arm_agent_command(arm, embodiment, args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    once_ready(child, "arm agent")
}

/// Two simulated hand agents, `left` and `right`, at 10x on free loopback ports; killed on drop.
pub struct Cell {
    pub agents: [Proc; 2],
    pub ports: [u16; 2],
}

/// Starts [`Cell`]'s two agents and waits until both are ready.
pub fn two_agents() -> Cell {
    let ports = [free_port(), free_port()];
    Cell {
        agents: [
            agent("left", ports[0], 10.0),
            agent("right", ports[1], 10.0),
        ],
        ports,
    }
}

/// A deployment file for agents on these loopback ports (time scale 10).
pub fn deployment(ports: &[u16]) -> PathBuf {
    let f = temp_path(&format!("deploy-{}.toml", ports[0]));
    let connect: Vec<String> = ports
        .iter()
        .map(|p| format!("\"tcp/127.0.0.1:{p}\""))
        .collect();
    std::fs::write(
        &f,
        format!(
            "name = \"test\"\ntime_scale = 10.0\n[zenoh]\nconnect = [{}]\n[[agents]]\nhand = \"left\"\nconfig = \"hands/left.toml\"\n[[agents]]\nhand = \"right\"\nconfig = \"hands/right.toml\"\n",
            connect.join(", ")
        ),
    )
    .unwrap();
    f
}

/// A zenoh session connected to a loopback port.
pub fn session(port: u16) -> (tokio::runtime::Runtime, zenoh::Session) {
    session_to(&[port])
}

/// A zenoh session connected to these loopback ports.
pub fn session_to(ports: &[u16]) -> (tokio::runtime::Runtime, zenoh::Session) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let eps: Vec<String> = ports
        .iter()
        .map(|p| format!("\"tcp/127.0.0.1:{p}\""))
        .collect();
    let s = rt.block_on(async {
        let mut c = zenoh::Config::default();
        c.insert_json5("connect/endpoints", &format!("[{}]", eps.join(",")))
            .unwrap();
        c.insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        c.insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]")
            .unwrap();
        zenoh::open(c).await.unwrap()
    });
    (rt, s)
}

/// Starts `orchestrator run` of the bimanual transfer on the deployment; returns the child and
/// its stdout lines.
pub fn start_run(dep: &Path, runs: &Path) -> (std::process::Child, Lines) {
    start_protocol(
        &repo().join("config/protocols/bimanual-transfer.toml"),
        dep,
        runs,
    )
}

/// Starts `orchestrator run` of a protocol file on the humanoid and the deployment.
pub fn start_protocol(protocol: &Path, dep: &Path, runs: &Path) -> (std::process::Child, Lines) {
    let mut orch = Command::new(bin("orchestrator"))
        .current_dir(repo())
        .arg("run")
        .arg(protocol)
        .args([
            "--embodiment",
            "config/embodiments/humanoid.toml",
            "--deployment",
        ])
        .arg(dep)
        .arg("--runs-dir")
        .arg(runs)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let lines = BufReader::new(orch.stdout.take().unwrap()).lines();
    (orch, lines)
}

/// Runs an `orchestrator` command against a deployment (`orchestrator ARGS --deployment D`).
pub fn orchestrator_on(dep: &Path, args: &[&str]) -> std::process::Output {
    on_deployment("orchestrator", args, dep)
}

/// Runs `PROGRAM ARGS --deployment D --config-dir <repo>/config` to its end.
pub fn on_deployment(program: &str, args: &[&str], dep: &Path) -> std::process::Output {
    Command::new(bin(program))
        .args(args)
        .arg("--deployment")
        .arg(dep)
        .arg("--config-dir")
        .arg(repo().join("config"))
        .output()
        .unwrap()
}

pub type Lines = std::io::Lines<BufReader<std::process::ChildStdout>>;

/// Reads lines until one contains `needle`.
pub fn wait_for(lines: &mut Lines, needle: &str) {
    loop {
        let l = lines.next().expect("orchestrator ended early").unwrap();
        if l.contains(needle) {
            return;
        }
    }
}

/// Sends a raw command payload to a hand and decodes the reply.
pub fn ask(
    rt: &tokio::runtime::Runtime,
    sess: &zenoh::Session,
    hand: &str,
    payload: String,
) -> protocol::FromAgent {
    rt.block_on(async {
        let r = sess
            .get(protocol::hand_cmd(hand))
            .payload(payload)
            .timeout(Duration::from_secs(3))
            .await
            .unwrap();
        let r = r.recv_async().await.unwrap();
        protocol::decode(&r.result().unwrap().payload().to_bytes()).unwrap()
    })
}

/// The Python that can import `modules` (comma-separated, e.g. "mcap, jsonschema"):
/// $CARTESIAN_PYTHON, else the `.ci/venv` that `.ci/run` makes; None if it cannot.
pub fn python_with(modules: &str) -> Option<PathBuf> {
    let p = std::env::var_os("CARTESIAN_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo().join(".ci/venv/bin/python"));
    let ok = Command::new(&p)
        .args(["-c", &format!("import {modules}")])
        .output()
        .is_ok_and(|o| o.status.success());
    ok.then_some(p)
}
