//! Every process dies with its parent: `orchestrator demo` (the real binary, two hand agents
//! of its own) is sent SIGINT, SIGTERM and SIGKILL mid-run, and the processes it started are
//! counted afterwards. SIGINT and SIGTERM: the run is stopped (its summary says so) and the
//! demo exits within 2 s with no child left. SIGKILL: its children get the kernel's SIGTERM
//! (`PR_SET_PDEATHSIG`) and are gone soon after.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nix::sys::signal::Signal;
use system_tests::{bin, repo, summary_of, temp_path, the_run, wait_for};

/// The processes whose parent is `pid` and that have not ended (zombies do not count).
fn children_of(pid: u32) -> Vec<u32> {
    let mut v = vec![];
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(child) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if let Some((state, ppid)) = stat(child) {
            if ppid == pid && state != 'Z' {
                v.push(child);
            }
        }
    }
    v
}

/// A process's state letter and parent, from `/proc/<pid>/stat`.
fn stat(pid: u32) -> Option<(char, u32)> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // "pid (comm) S ppid ...": comm may hold spaces and parentheses.
    let rest = &text[text.rfind(')')? + 2..];
    let mut f = rest.split_whitespace();
    let state = f.next()?.chars().next()?;
    let ppid = f.next()?.parse().ok()?;
    Some((state, ppid))
}

fn alive(pid: u32) -> bool {
    stat(pid).is_some_and(|(s, _)| s != 'Z')
}

struct Ended {
    /// Signal to the demo's exit (None: it was SIGKILLed, so it is gone at once).
    exited: Option<Duration>,
    /// Signal to the last of its children gone.
    children_gone: Duration,
    children: usize,
    left: usize,
}

/// Starts the demo at time scale 5 (its run lasts about 11 s), sends `sig` 1.5 s into the run,
/// and waits up to 6 s.
fn demo_then(sig: Signal, runs: &std::path::Path) -> Ended {
    let mut demo = Command::new(bin("orchestrator"))
        .current_dir(repo())
        .args(["demo", "--time-scale", "5", "--runs-dir"])
        .arg(runs)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    // Kept until the demo has ended: its last lines still have a reader.
    let mut lines = BufReader::new(demo.stdout.take().unwrap()).lines();
    wait_for(&mut lines, "run `");
    std::thread::sleep(Duration::from_millis(1500));
    let kids = children_of(demo.id());
    assert!(kids.len() >= 2, "the demo's two hand agents: {kids:?}");
    let pid = nix::unistd::Pid::from_raw(demo.id() as i32);
    nix::sys::signal::kill(pid, sig).unwrap();
    let sent = Instant::now();
    let (mut exited, mut gone) = (None, None);
    while sent.elapsed() < Duration::from_secs(6) {
        if exited.is_none() {
            if let Ok(Some(_)) = demo.try_wait() {
                exited = Some(sent.elapsed());
            }
        }
        if gone.is_none() && kids.iter().all(|&k| !alive(k)) {
            gone = Some(sent.elapsed());
        }
        if exited.is_some() && gone.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let left = kids.iter().filter(|&&k| alive(k)).count();
    for &k in &kids {
        let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(k as i32), Signal::SIGKILL);
    }
    let _ = demo.kill();
    let _ = demo.wait();
    Ended {
        exited: if sig == Signal::SIGKILL { None } else { exited },
        children_gone: gone.unwrap_or(Duration::from_secs(6)),
        children: kids.len(),
        left,
    }
}

#[test]
fn the_demo_ends_its_hand_agents_on_sigint_sigterm_and_sigkill() {
    for sig in [Signal::SIGINT, Signal::SIGTERM, Signal::SIGKILL] {
        let runs = temp_path(&format!("lifecycle-{sig}"));
        let e = demo_then(sig, &runs);
        println!(
            "{sig}: demo exited after {:?}, its {} children gone after {:?}, {} left",
            e.exited, e.children, e.children_gone, e.left
        );
        assert_eq!(e.left, 0, "{sig}: processes left behind");
        if sig == Signal::SIGKILL {
            assert!(
                e.children_gone < Duration::from_secs(3),
                "{sig}: the children noticed late: {:?}",
                e.children_gone
            );
        } else {
            let took = e.exited.expect("the demo exited");
            assert!(
                took < Duration::from_secs(2),
                "{sig}: exited after {took:?}"
            );
            // The run was stopped, and its record says so.
            let s = summary_of(&the_run(&runs));
            assert_eq!(s["succeeded"], false, "{s}");
            let reason = s["reason"].as_str().unwrap_or("");
            assert!(reason.contains(&format!("interrupted: {sig}")), "{s}");
        }
        let _ = std::fs::remove_dir_all(&runs);
    }
}
