//! A log written to a file is plain text: no ANSI colour codes (they are for terminals).

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn an_agents_log_file_has_no_colour_codes() {
    let dir = std::env::temp_dir().join(format!("cartesian-logs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("agent.log");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_hand-agent"))
        .args(["run", "--hand", "left", "--time-scale", "20", "--config"])
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../config/hands/left.toml"
        ))
        .arg("--listen")
        .arg(format!("tcp/127.0.0.1:{port}"))
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let out = BufReader::new(child.stdout.take().unwrap());
    let t0 = Instant::now();
    for line in out.lines().map_while(Result::ok) {
        if line.contains("ready") || t0.elapsed() > Duration::from_secs(60) {
            break;
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.contains("INFO"), "the agent logged at info:\n{text}");
    assert!(
        !text.contains('\u{1b}'),
        "ANSI escapes in a log file:\n{}",
        &text[..text.len().min(400)]
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The evaluation draws a progress bar for a person at a terminal (a pty from `script`), and
/// nothing of it when its output goes to a pipe.
#[test]
fn progress_bars_show_on_a_terminal_and_stay_out_of_pipes() {
    let bin = env!("CARGO_BIN_EXE_hand-agent");
    let piped = Command::new(bin)
        .args(["eval", "--trials", "1"])
        .output()
        .unwrap();
    assert!(piped.status.success());
    let all = [piped.stdout, piped.stderr].concat();
    let all = String::from_utf8_lossy(&all);
    assert!(!all.contains("evaluation ["), "a bar in a pipe:\n{all}");
    assert!(!all.contains('\u{1b}'), "escapes in a pipe");
    if Command::new("script").arg("--version").output().is_err() {
        println!("SKIPPED the terminal half: no `script` (util-linux) to make a pty");
        return;
    }
    let tty = Command::new("script")
        .args(["-qec", &format!("{bin} eval --trials 1"), "/dev/null"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&tty.stdout);
    assert!(out.contains("evaluation ["), "no bar on a terminal:\n{out}");
}
