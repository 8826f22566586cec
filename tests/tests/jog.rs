//! `hand-agent jog` in a real terminal: tmux runs it against the emulator (`--backend pty`, a
//! 30 mm object between the base jaws); keys go in with `send-keys`, the screen comes back with
//! `capture-pane`. Home, step q1 by 1 mm, close the base jaw onto the object (contact), stop a
//! move part-way, open the jaw, quit. And over a live agent process (`--deployment`): its state
//! on the screen, a step as a command, a stop the agent reports until reset. Skipped, with
//! the reason printed, where tmux is missing.

use std::process::Command;
use std::time::{Duration, Instant};

use system_tests::{agent, bin, deployment, free_port, repo};

/// A tmux server of this test's own (its socket name), killed when dropped.
struct Tmux(String);

impl Tmux {
    /// Runs `cmd` in a 120 × 32 session named `jog`.
    fn start(&self, cmd: &str) {
        self.run(&[
            "new-session",
            "-d",
            "-s",
            "jog",
            "-x",
            "120",
            "-y",
            "32",
            cmd,
        ]);
    }
    fn run(&self, args: &[&str]) -> String {
        let o = Command::new("tmux")
            .arg("-L")
            .arg(&self.0)
            .args(args)
            .output()
            .expect("tmux");
        String::from_utf8_lossy(&o.stdout).to_string()
    }
    fn keys(&self, keys: &[&str]) {
        let mut args = vec!["send-keys", "-t", "jog"];
        args.extend_from_slice(keys);
        self.run(&args);
    }
    fn screen(&self) -> String {
        self.run(&["capture-pane", "-p", "-t", "jog"])
    }
    /// Waits until `ok` holds and joint `j`'s position has not changed for 0.5 s.
    fn until_still(&self, what: &str, j: usize, ok: impl Fn(&str) -> bool) -> String {
        let t0 = Instant::now();
        let mut last: Option<f64> = None;
        loop {
            let s = self.screen();
            let q = position(&s, j);
            if ok(&s) && settled(&s) && q.is_some() && q == last {
                return s;
            }
            last = q;
            assert!(t0.elapsed() < Duration::from_secs(120), "no {what}:\n{s}");
            std::thread::sleep(Duration::from_millis(500));
        }
    }

    /// Waits until the screen satisfies `ok`; the screen then.
    fn until(&self, what: &str, secs: u64, ok: impl Fn(&str) -> bool) -> String {
        let t0 = Instant::now();
        loop {
            let s = self.screen();
            if ok(&s) {
                return s;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(secs),
                "no {what} within {secs} s:\n{s}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        self.run(&["kill-server"]);
    }
}

/// Whether every joint's speed on the screen reads 0.0 (the standing orders have settled).
fn settled(screen: &str) -> bool {
    (0..7).all(|j| {
        screen
            .lines()
            .find(|l| l.contains(&format!(" q{j} ")))
            .and_then(|row| {
                let i = row.find(" mm")?;
                row[i + 3..].split_whitespace().next().map(|v| v == "0.0")
            })
            .unwrap_or(false)
    })
}

/// Joint `j`'s position (mm) on the screen, if shown.
fn position(screen: &str, j: usize) -> Option<f64> {
    let row = screen.lines().find(|l| l.contains(&format!(" q{j} ")))?;
    let i = row.find(" mm")?;
    row[..i].split_whitespace().last()?.parse().ok()
}

fn no_tmux() -> bool {
    let missing = Command::new("tmux").arg("-V").output().is_err();
    if missing {
        println!(
            "SKIPPED the jog terminal test: tmux is not installed (.ci/run installs it as root)"
        );
    }
    missing
}

#[test]
fn jog_homes_steps_closes_on_an_object_stops_and_opens_under_tmux() {
    if no_tmux() {
        return;
    }
    let t = Tmux(format!("jog-test-{}", std::process::id()));
    let cmd = format!(
        "{} jog --backend pty --object 0=30; echo jog exited $?; sleep 30",
        bin("hand-agent").display()
    );
    t.start(&cmd);
    let s = t.until("first screen", 20, |s| s.contains("hand `left`"));
    assert!(s.contains("(not homed)"), "{s}");
    assert!(s.contains("> q0 base jaw"), "{s}");
    // A step before homing moves nothing and says why.
    t.keys(&["Right"]);
    t.until("the not-homed message", 5, |s| {
        s.contains("not homed: press H")
    });
    t.keys(&["H"]);
    let s = t.until_still("homing", 1, |s| {
        s.lines().any(|l| l.trim_matches(['│', ' ']) == "homed")
    });
    let q1 = position(&s, 1).expect("q1 shown after homing");
    // q1 one step (1 mm) up: done within its tolerance, then settled on the goal.
    t.keys(&["Down", "Right"]);
    let s = t.until_still("q1 stepped", 1, |s| s.contains("q1: reached"));
    let now = position(&s, 1).unwrap();
    assert!((now - q1 - 1.0).abs() < 0.1, "q1 {q1} -> {now}:\n{s}");
    assert!(s.contains("> q1 base tip left"), "{s}");
    // Close the base jaw (from q1, the base gripper's): it stops on the 30 mm object.
    t.keys(&["c"]);
    // The message comes first; the joint's row shows the contact from the next tick's reading.
    let s = t.until("contact", 30, |s| {
        s.contains("q0: contact")
            && s.lines()
                .any(|l| l.contains(" q0 ") && l.contains("contact"))
    });
    let q0 = position(&s, 0).unwrap();
    assert!((10.0..20.0).contains(&q0), "a 30 mm object: q0 {q0}:\n{s}");
    // Open it, and stop the opening part-way: the jaw stays where the stop found it.
    t.keys(&["o"]);
    std::thread::sleep(Duration::from_millis(800));
    t.keys(&["Space"]);
    let s = t.until("the stop", 20, |s| s.contains("stop key"));
    let stopped = position(&s, 0).unwrap();
    assert!(
        stopped > q0 + 1.0 && stopped < 50.0,
        "stopped at {stopped}:\n{s}"
    );
    std::thread::sleep(Duration::from_millis(500));
    let later = position(&t.screen(), 0).unwrap();
    assert!((later - stopped).abs() < 0.5, "{stopped} -> {later}");
    // Reset clears the stop; open all the way; quit.
    t.keys(&["R"]);
    t.until("the reset", 20, |s| s.contains("reset"));
    t.keys(&["o"]);
    let s = t.until("the open jaw", 30, |s| s.contains("base jaw open"));
    assert!(position(&s, 0).unwrap() > 45.0, "{s}");
    t.keys(&["q"]);
    t.until("the exit", 20, |s| s.contains("jog exited 0"));
}

#[test]
fn jog_drives_a_live_agent_steps_and_stops_it() {
    if no_tmux() {
        return;
    }
    let port = free_port();
    let _agent = agent("left", port, 10.0);
    let dep = deployment(&[port]);
    let t = Tmux(format!("jog-agent-test-{}", std::process::id()));
    let cmd = format!(
        "{} jog --deployment {} --hand-name left --config-dir {}; echo jog exited $?; sleep 30",
        bin("hand-agent").display(),
        dep.display(),
        repo().join("config").display()
    );
    t.start(&cmd);
    let s = t.until_still("the agent's state", 1, |s| {
        s.contains("agent `left` · idle")
    });
    let q1 = position(&s, 1).expect("the homed agent's q1");
    t.keys(&["Down", "Right"]);
    let s = t.until_still("the step", 1, |s| s.contains("accepted"));
    let now = position(&s, 1).unwrap();
    assert!((now - q1 - 1.0).abs() < 0.1, "q1 {q1} -> {now}:\n{s}");
    // Stop: the agent reports it stopped (standing orders kept) until reset clears it.
    t.keys(&["Space"]);
    t.until("the agent stopped", 20, |s| {
        s.contains("agent `left` · stopped")
    });
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        t.screen().contains("agent `left` · stopped"),
        "the stop stays"
    );
    t.keys(&["R"]);
    t.until("the reset", 20, |s| s.contains("agent `left` · idle"));
    t.keys(&["q"]);
    t.until("the exit", 20, |s| s.contains("jog exited 0"));
}
