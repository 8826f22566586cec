//! System benchmark across real processes on loopback:
//! 1. command round trip orchestrator -> agent -> reply (a `status` command, JSON both ways),
//!    p50/p99, next to a raw zenoh get on the same agent's bare ping queryable (baseline);
//! 2. the bimanual protocol's makespan against its predicted critical path and against running
//!    the nodes one after another;
//! 3. time from killing one agent to the run aborted with the other hand told to hold;
//! 4. resident memory of an agent and of the orchestrator.
//!
//! `cargo bench -p orchestrator --bench system`; `BENCH_N` sets the round trips (default 2000).

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

mod common;

use common::pct;
use protocol::{self, ToAgent, VERSION};

/// The binaries, free ports and agents come from the shared dev-support crate.
use system_tests::{agent, bin as target_bin, free_port};

fn rss_kb(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse().ok()))
        })
        .unwrap_or(0)
}

fn summary(runs: &Path) -> serde_json::Value {
    let dir = std::fs::read_dir(runs)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap()
}

fn main() {
    let n: usize = std::env::var("BENCH_N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2000);
    let _ = target_bin("hand-agent");
    let orch = target_bin("orchestrator");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");

    // 1. Round trips.
    let p = free_port();
    let a = agent("left", p, 10.0);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let (mut cmd_us, mut raw_us) = rt.block_on(async {
        let mut c = zenoh::Config::default();
        c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{p}\"]"))
            .unwrap();
        c.insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        c.insert_json5("listen/endpoints", "[\"tcp/127.0.0.1:0\"]")
            .unwrap();
        let s = zenoh::open(c).await.unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
        let msg = ToAgent {
            version: VERSION,
            id: "bench".into(),
            run: None,
            token: None,
            run_secret: None,
            force: false,
            command: protocol::Command::Status,
        };
        let (cmd, raw) = common::round_trips(&s, "left", &msg, n).await;
        let _ = s.close().await;
        (cmd, raw)
    });
    let agent_rss = rss_kb(a.0.id());
    drop(a);
    let (c50, c99) = (pct(&mut cmd_us, 0.5), pct(&mut cmd_us, 0.99));
    let (r50, r99) = (pct(&mut raw_us, 0.5), pct(&mut raw_us, 0.99));
    println!("command round trip over loopback, {n} each, interleaved:");
    println!("  status command (JSON, versioned)    p50 {c50:>8.1} us   p99 {c99:>8.1} us");
    println!("  raw zenoh get on the ping queryable p50 {r50:>8.1} us   p99 {r99:>8.1} us");
    println!("  command / raw at p50: {:.2}x", c50 / r50);

    // 2. Makespan of the bimanual protocol (the demo), and the orchestrator's memory during it.
    let runs = std::env::temp_dir().join(format!("bench-runs-{}", std::process::id()));
    let mut demo = Command::new(&orch)
        .current_dir(&root)
        .args(["demo", "--runs-dir"])
        .arg(&runs)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut orch_rss = 0;
    while demo.try_wait().unwrap().is_none() {
        orch_rss = orch_rss.max(rss_kb(demo.id()));
        std::thread::sleep(Duration::from_millis(50));
    }
    let s = summary(&runs);
    let f = |k: &str| s[k].as_f64().unwrap();
    println!(
        "bimanual transfer on humanoid (robot seconds at {}x):",
        f("time_scale")
    );
    println!(
        "  makespan {:.2} s vs predicted critical path {:.2} s: {:.3}x; one node after another {:.2} s: makespan is {:.2}x of that",
        f("makespan_s"),
        f("predicted_makespan_s"),
        f("makespan_over_critical_path"),
        f("serial_s"),
        f("makespan_s") / f("serial_s")
    );
    let _ = std::fs::remove_dir_all(&runs);

    // 3. Kill-to-abort.
    let (pl, pr) = (free_port(), free_port());
    let mut left = agent("left", pl, 10.0);
    let _right = agent("right", pr, 10.0);
    let dep = std::env::temp_dir().join(format!("bench-deploy-{}.toml", std::process::id()));
    std::fs::write(
        &dep,
        format!(
            "name = \"bench\"\ntime_scale = 10.0\n[zenoh]\nconnect = [\"tcp/127.0.0.1:{pl}\", \"tcp/127.0.0.1:{pr}\"]\n[[agents]]\nhand = \"left\"\nconfig = \"hands/left.toml\"\n[[agents]]\nhand = \"right\"\nconfig = \"hands/right.toml\"\n"
        ),
    )
    .unwrap();
    let mut run = Command::new(&orch)
        .current_dir(&root)
        .args([
            "run",
            "config/protocols/bimanual-transfer.toml",
            "--embodiment",
            "config/embodiments/humanoid.toml",
            "--deployment",
        ])
        .arg(&dep)
        .arg("--runs-dir")
        .arg(&runs)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(run.stdout.take().unwrap()).lines();
    while let Some(Ok(l)) = lines.next() {
        if l.contains("knob_radius") {
            break;
        }
    }
    left.0.kill().unwrap();
    let t = Instant::now();
    let mut aborted = None;
    for l in lines.map_while(Result::ok) {
        if aborted.is_none() && l.contains("every remaining hand told to hold") {
            aborted = Some(t.elapsed());
        }
    }
    let _ = run.wait();
    let s = summary(&runs);
    println!(
        "kill one agent -> run aborted, other hand told to hold: {:.1} ms (stop round trip {:.1} ms); run failed: {}",
        aborted.map_or(f64::NAN, |d| d.as_secs_f64() * 1000.0),
        s["abort_ms"].as_f64().unwrap_or(f64::NAN),
        s["succeeded"] == false
    );
    let _ = std::fs::remove_dir_all(&runs);
    let _ = std::fs::remove_file(&dep);

    // 4. Memory.
    println!(
        "resident memory: hand agent {:.1} MiB, orchestrator (peak during the demo) {:.1} MiB",
        agent_rss as f64 / 1024.0,
        orch_rss as f64 / 1024.0
    );
}
