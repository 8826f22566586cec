//! Helpers for the secured-deployment tests: certificates from `orchestrator certs`, a copy of
//! `config/deployments/lab-router.toml` with its certificates beside it (addresses optionally
//! moved to loopback), processes started on a "host" (this machine, or a network namespace via
//! `ip netns exec`), and the namespaces themselves.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::{bin, repo, Proc};

/// Runs `orchestrator certs --out DIR --names ... --days D`.
pub fn certs(dir: &Path, names: &[&str], days: i64) {
    let out = Command::new(bin("orchestrator"))
        .args(["certs", "--out"])
        .arg(dir)
        .arg("--names")
        .arg(names.join(","))
        .arg(format!("--days={days}"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "orchestrator certs: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Every role of lab-router.toml, plus a CA-signed certificate naming no role.
pub const ROLES: [&str; 8] = [
    "router",
    "orchestrator",
    "operator",
    "agent-left",
    "agent-right",
    "arm-left",
    "arm-right",
    "intruder",
];

/// A folder with lab-router.toml (edited by `edit`), `certs/` for every role and the
/// deployment's token file (`lab.token`, 0600; see [`lab_token`]).
pub fn lab(tag: &str, edit: impl Fn(String) -> String) -> (PathBuf, PathBuf) {
    let dir = crate::temp_path(tag);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    certs(&dir.join("certs"), &ROLES, 30);
    token_file(
        &dir.join("lab.token"),
        &format!("lab-token-{tag}-{}", std::process::id()),
    );
    let text = std::fs::read_to_string(repo().join("config/deployments/lab-router.toml")).unwrap();
    let dep = dir.join("lab-router.toml");
    std::fs::write(&dep, edit(text)).unwrap();
    (dir, dep)
}

/// Writes a deployment token file, owner-only.
pub fn token_file(path: &Path, token: &str) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::write(path, token).unwrap();
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).unwrap();
}

/// The token of a [`lab`] folder.
pub fn lab_token(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("lab.token"))
        .unwrap()
        .trim()
        .to_string()
}

/// Where a process runs: this machine, or inside a network namespace.
#[derive(Clone, Debug)]
pub struct Host(pub Option<String>);

impl Host {
    pub fn command(&self, program: &Path) -> Command {
        match &self.0 {
            None => Command::new(program),
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(program);
                c
            }
        }
    }
}

/// A child whose stderr is collected (for log lines) and whose stdout is read line by line.
pub struct Logged {
    pub proc: Proc,
    pub stderr: Arc<Mutex<String>>,
    pub lines: Option<crate::Lines>,
}

impl Logged {
    pub fn stderr(&self) -> String {
        self.stderr.lock().unwrap().clone()
    }
}

/// Spawns `cmd` with stdout piped and stderr collected; waits for a stdout line containing
/// `ready` (if given) for up to `within`.
pub fn spawn(mut cmd: Command, ready: Option<&str>, within: Duration) -> Logged {
    let mut child = cmd
        .current_dir(repo())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = Arc::new(Mutex::new(String::new()));
    {
        let (err, sink) = (child.stderr.take().unwrap(), stderr.clone());
        std::thread::spawn(move || {
            for l in BufReader::new(err).lines().map_while(Result::ok) {
                eprintln!("  | {l}");
                let mut s = sink.lock().unwrap();
                s.push_str(&l);
                s.push('\n');
            }
        });
    }
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    if let Some(needle) = ready {
        let t0 = Instant::now();
        loop {
            let l = lines
                .next()
                .unwrap_or_else(|| panic!("exited before `{needle}`: {:?}", stderr.lock()))
                .unwrap();
            if l.contains(needle) {
                break;
            }
            assert!(t0.elapsed() < within, "no `{needle}` within {within:?}");
        }
    }
    Logged {
        proc: Proc(child),
        stderr,
        lines: Some(lines),
    }
}

/// `orchestrator router --deployment D` on `host`, once it listens.
pub fn router(host: &Host, dep: &Path) -> Logged {
    let mut c = host.command(&bin("orchestrator"));
    c.arg("router").arg("--deployment").arg(dep);
    config_dir(&mut c);
    spawn(c, Some("listening on"), Duration::from_secs(20))
}

/// `hand-agent run --hand H --deployment D` on `host`, once it is ready.
pub fn agent(host: &Host, dep: &Path, hand: &str) -> Logged {
    let mut c = host.command(&bin("hand-agent"));
    c.args(["run", "--hand", hand, "--deployment"]).arg(dep);
    config_dir(&mut c);
    let mut l = spawn(c, Some("ready"), Duration::from_secs(60));
    // Keep draining stdout so the agent never blocks on it.
    let lines = l.lines.take().unwrap();
    std::thread::spawn(move || for _ in lines {});
    l
}

/// `arm-agent run --arm A --deployment D` on `host`, once it is ready.
pub fn arm(host: &Host, dep: &Path, arm: &str) -> Logged {
    let mut c = host.command(&bin("arm-agent"));
    c.args(["run", "--arm", arm, "--deployment"]).arg(dep);
    config_dir(&mut c);
    let mut l = spawn(c, Some("ready"), Duration::from_secs(60));
    let lines = l.lines.take().unwrap();
    std::thread::spawn(move || for _ in lines {});
    l
}

fn config_dir(c: &mut Command) {
    c.arg("--config-dir").arg(repo().join("config"));
}

/// `orchestrator run` of the bimanual transfer on `host` (not waited for).
pub fn run(host: &Host, dep: &Path, runs: &Path) -> Logged {
    let mut c = host.command(&bin("orchestrator"));
    c.arg("run")
        .arg(repo().join("config/protocols/bimanual-transfer.toml"))
        .arg("--embodiment")
        .arg(repo().join("config/embodiments/humanoid.toml"))
        .arg("--deployment")
        .arg(dep)
        .arg("--runs-dir")
        .arg(runs);
    config_dir(&mut c);
    spawn(c, None, Duration::ZERO)
}

/// The one `summary.json` under `runs`.
pub fn summary(runs: &Path) -> serde_json::Value {
    let dir = std::fs::read_dir(runs)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .find(|p| p.join("summary.json").exists())
        .expect("a run record");
    serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap()
}

/// Why the network-namespace tests cannot run here, if they cannot.
pub fn netns_unavailable() -> Option<String> {
    if !nix_is_root() {
        return Some("not root (ip netns needs CAP_SYS_ADMIN)".into());
    }
    match Command::new("ip").arg("-V").output() {
        Ok(o) if o.status.success() => {}
        _ => return Some("no `ip` command (iproute2)".into()),
    }
    let probe = format!("ch-probe-{}", std::process::id());
    let ok = Command::new("ip")
        .args(["netns", "add", &probe])
        .status()
        .is_ok_and(|s| s.success());
    let _ = Command::new("ip").args(["netns", "del", &probe]).status();
    if !ok {
        return Some("`ip netns add` failed (no permission to make namespaces here)".into());
    }
    None
}

fn nix_is_root() -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Uid:"))
                .map(|l| l.split_whitespace().nth(1) == Some("0"))
        })
        .unwrap_or(false)
}

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().unwrap();
    assert!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Hosts on one switched LAN: a namespace per host, each with `eth0` at its address, joined by
/// a bridge in a switch namespace. Deleted on drop.
pub struct Lan {
    pub tag: String,
    names: Vec<String>,
}

impl Lan {
    /// `hosts`: (name, address/prefix).
    pub fn new(hosts: &[(&str, &str)]) -> Lan {
        let tag = format!("{:x}", std::process::id() % 0xffff);
        let sw = format!("ch{tag}-sw");
        let mut lan = Lan {
            tag: tag.clone(),
            names: vec![sw.clone()],
        };
        ip(&["netns", "add", &sw]);
        ip(&["-n", &sw, "link", "add", "br0", "type", "bridge"]);
        ip(&["-n", &sw, "link", "set", "br0", "up"]);
        for (i, (name, addr)) in hosts.iter().enumerate() {
            let ns = lan.ns(name);
            ip(&["netns", "add", &ns]);
            lan.names.push(ns.clone());
            let (a, b) = (format!("ch{tag}h{i}"), format!("ch{tag}s{i}"));
            ip(&["link", "add", &a, "type", "veth", "peer", "name", &b]);
            ip(&["link", "set", &a, "netns", &ns]);
            ip(&["link", "set", &b, "netns", &sw]);
            ip(&["-n", &ns, "link", "set", &a, "name", "eth0"]);
            ip(&["-n", &ns, "addr", "add", addr, "dev", "eth0"]);
            ip(&["-n", &ns, "link", "set", "eth0", "up"]);
            ip(&["-n", &ns, "link", "set", "lo", "up"]);
            ip(&["-n", &sw, "link", "set", &b, "master", "br0"]);
            ip(&["-n", &sw, "link", "set", &b, "up"]);
        }
        lan
    }

    pub fn ns(&self, host: &str) -> String {
        format!("ch{}-{host}", self.tag)
    }

    pub fn host(&self, host: &str) -> Host {
        Host(Some(self.ns(host)))
    }

    /// Cuts (or heals) host number `i`'s cable at the switch: its packets are dropped.
    pub fn cable(&self, i: usize, up: bool) {
        let sw = format!("ch{}-sw", self.tag);
        let port = format!("ch{}s{i}", self.tag);
        ip(&[
            "-n",
            &sw,
            "link",
            "set",
            &port,
            if up { "up" } else { "down" },
        ]);
    }
}

impl Drop for Lan {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = Command::new("ip").args(["netns", "del", n]).status();
        }
    }
}
