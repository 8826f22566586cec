//! An arm agent's command round trip against a raw zenoh `get` on its bare ping queryable
//! (the baseline, interleaved in the same run, same session), for `status` and for an accepted
//! `follow` of a planned move (its check against the arm's limits included), and the arm
//! agent's resident memory. A real `arm-agent run` process on loopback.
//!
//! `cargo bench -p orchestrator --bench arm`; `BENCH_N` sets the round trips (default 1000).

mod common;

use std::time::Duration;

use agent_runtime::wire::ArmWire;
use arm_adapters::trajectory::of_plan;
use arm_adapters::JointTrajectory;
use common::pct;
use protocol::arm::{ArmCommand, ToArm};
use system_tests::free_port;

fn rss_kib(pid: u32) -> Option<u64> {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

fn main() {
    let n: usize = std::env::var("BENCH_N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000);
    let port = free_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    // Fast simulated time: the homing between follows takes milliseconds.
    let agent = system_tests::arm_agent(
        "left",
        "dual-panda",
        &["--listen", &ep, "--time-scale", "200"],
    );
    let pid = agent.0.id();
    let (rt, s) = system_tests::session(port);
    let status = ToArm::new("bench", ArmCommand::Status);
    let (mut cmd, mut raw) = rt.block_on(common::round_trips_of::<ArmWire>(&s, "left", &status, n));
    // A follow that is accepted and checked, then stopped at once (nothing is left moving).
    let emb = system_tests::embodiment("dual-panda");
    let a = emb.arm("left").unwrap();
    let target: Vec<f64> = a.home.iter().map(|q| q + 0.3).collect();
    let traj = of_plan(&JointTrajectory::plan(
        &a.chain,
        &a.home,
        &target,
        a.speed_scale,
    ));
    let waypoints = traj.waypoints.len();
    let follows = n.clamp(1, 100);
    let mut fol = vec![];
    for i in 0..follows {
        let m = ToArm::new(
            format!("f{i}"),
            ArmCommand::Follow {
                trajectory: traj.clone(),
            },
        );
        let t = std::time::Instant::now();
        let r = rt
            .block_on(agent_runtime::client::command::<ArmWire>(
                &s,
                "left",
                &m,
                Duration::from_secs(2),
            ))
            .unwrap();
        fol.push(t.elapsed().as_secs_f64() * 1e6);
        assert!(r.ok, "{r:?}");
        let stop = ToArm::new(format!("s{i}"), ArmCommand::Stop);
        let _ = rt.block_on(agent_runtime::client::command::<ArmWire>(
            &s,
            "left",
            &stop,
            Duration::from_secs(2),
        ));
        let reset = ToArm::new(format!("r{i}"), ArmCommand::Reset);
        let _ = rt.block_on(agent_runtime::client::command::<ArmWire>(
            &s,
            "left",
            &reset,
            Duration::from_secs(2),
        ));
        // The arm stood still between the stop and here: the next follow starts where it is.
        std::thread::sleep(Duration::from_millis(20));
        if i + 1 < follows {
            // Back home for the next one (the follow's first waypoint must be where it stands).
            let home = ToArm::new(format!("h{i}"), ArmCommand::Home);
            let _ = rt.block_on(agent_runtime::client::command::<ArmWire>(
                &s,
                "left",
                &home,
                Duration::from_secs(2),
            ));
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    let rss = rss_kib(pid);
    println!("arm agent, {n} round trips each, interleaved, loopback, same session:");
    println!("| what | p50 (us) | p99 (us) | / raw get p50 |");
    println!("|---|---|---|---|");
    let raw50 = pct(&mut raw, 0.5);
    println!(
        "| raw zenoh get (ping queryable) | {raw50:.0} | {:.0} | 1.00x |",
        pct(&mut raw, 0.99)
    );
    let c50 = pct(&mut cmd, 0.5);
    println!(
        "| `status` command | {c50:.0} | {:.0} | {:.2}x |",
        pct(&mut cmd, 0.99),
        c50 / raw50
    );
    let f50 = pct(&mut fol, 0.5);
    println!(
        "| `follow` accepted ({waypoints} waypoints, checked), {} of them | {f50:.0} | {:.0} | {:.2}x |",
        fol.len(),
        pct(&mut fol, 0.99),
        f50 / raw50
    );
    match rss {
        Some(k) => println!("arm agent RSS after the run: {:.1} MiB", k as f64 / 1024.0),
        None => println!("arm agent RSS: not readable"),
    }
}
