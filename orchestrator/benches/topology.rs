//! Command round trip in four deployments, each against a raw zenoh `get` on the same agent's
//! bare ping queryable over the same session (the baseline, measured interleaved in the same
//! run): peer-to-peer over TCP, peer-to-peer over mutual TLS (access control on the agent),
//! through a router over TCP, and through a router over mutual TLS with access control
//! (`lab-router.toml` on loopback). Real processes: `orchestrator router`, `hand-agent run`.
//!
//! `cargo bench -p orchestrator --bench topology`; `BENCH_N` sets the round trips per
//! topology (default 1000).

use std::path::Path;
mod common;

use std::time::Duration;

use common::pct;

use protocol::deploy::{Deployment, Role};
use protocol::{self, ToAgent, VERSION};
use system_tests::free_port;
use system_tests::net::{agent, lab, router, Host, Logged};

/// A deployment in `dir` for one topology; returns its file.
fn deployment(
    name: &str,
    router_port: u16,
    agent_port: u16,
) -> (std::path::PathBuf, std::path::PathBuf) {
    let (tls, routed) = match name {
        "peer/tcp" => (false, false),
        "peer/tls" => (true, false),
        "router/tcp" => (false, true),
        _ => (true, true),
    };
    let proto = if tls { "tls" } else { "tcp" };
    lab(&format!("bench-{}", name.replace('/', "-")), |text| {
        let mut t = text.replace(
            "tls/10.77.0.1:7447",
            &format!("{proto}/127.0.0.1:{router_port}"),
        );
        if !tls {
            let a = t.find("[tls]").unwrap();
            let b = t.find("[[agents]]").unwrap();
            t.replace_range(a..b, "");
        }
        if !routed {
            let a = t.find("[router]").unwrap();
            let b = t.find("[zenoh]").unwrap();
            t.replace_range(a..b, "");
            t = t.replace(
                "mode = \"client\"",
                &format!("mode = \"peer\"\nconnect = [\"{proto}/127.0.0.1:{agent_port}\"]"),
            );
            t = t.replace(
                "hand = \"left\"",
                &format!("hand = \"left\"\nlisten = [\"{proto}/127.0.0.1:{agent_port}\"]"),
            );
            t = t.replace(
                "hand = \"right\"",
                &format!(
                    "hand = \"right\"\nlisten = [\"{proto}/127.0.0.1:{}\"]",
                    free_port()
                ),
            );
        }
        t
    })
}

struct Figures {
    cmd50: f64,
    cmd99: f64,
    raw50: f64,
    raw99: f64,
}

fn measure(dep: &Path, n: usize) -> Figures {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    let d = Deployment::load(dep, &root).unwrap();
    let z = agent_runtime::net::options_for(&d, &Role::Orchestrator).unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let token = d.token.clone();
    let (mut cmd, mut raw) = rt.block_on(async {
        let s = zenoh::open(z.config().unwrap()).await.unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
        let msg = ToAgent {
            version: VERSION,
            id: "bench".into(),
            run: None,
            token: token.as_ref().map(|t| t.expose().to_string()),
            run_secret: None,
            force: false,
            command: protocol::Command::Status,
        };
        let (cmd, raw) = common::round_trips(&s, "left", &msg, n).await;
        let _ = s.close().await;
        (cmd, raw)
    });
    Figures {
        cmd50: pct(&mut cmd, 0.5),
        cmd99: pct(&mut cmd, 0.99),
        raw50: pct(&mut raw, 0.5),
        raw99: pct(&mut raw, 0.99),
    }
}

fn main() {
    let n: usize = std::env::var("BENCH_N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000);
    let local = Host(None);
    let mut rows = vec![];
    for name in ["peer/tcp", "peer/tls", "router/tcp", "router/tls"] {
        let (rp, ap) = (free_port(), free_port());
        let (dir, dep) = deployment(name, rp, ap);
        let _router: Option<Logged> = name.starts_with("router").then(|| router(&local, &dep));
        let _agent = agent(&local, &dep, "left");
        let f = measure(&dep, n);
        rows.push((name, f));
        let _ = std::fs::remove_dir_all(&dir);
    }
    let base = rows[0].1.raw50;
    println!("command round trip (status, JSON) vs raw zenoh get on the ping queryable, {n} each, interleaved, loopback:");
    println!("| topology | command p50 / p99 (us) | raw get p50 / p99 (us) | command / raw (p50) | command / peer-TCP raw (p50) |");
    println!("|---|---|---|---|---|");
    let mut worst: f64 = 0.0;
    for (name, f) in &rows {
        let r = f.cmd50 / f.raw50;
        worst = worst.max(r);
        println!(
            "| {name} | {:.0} / {:.0} | {:.0} / {:.0} | {r:.2}x | {:.2}x |",
            f.cmd50,
            f.cmd99,
            f.raw50,
            f.raw99,
            f.cmd50 / base
        );
    }
    println!("worst command / raw at p50: {worst:.2}x (target <= 1.5x)");
}
