//! The malformed-input suite: bad files, bad wire messages, bad serial bytes and bad command
//! lines. Each case asserts the exact refusal (file:line:field, an error reply, what a real
//! servo does, one clear line and a non-zero exit), and that the process is still serving
//! afterwards. The bad files live in `tests/bad-files/<kind>/`, their expected messages in
//! `tests/bad-files/expected.txt` (regenerate with `BLESS=1` after reviewing a change).

use std::io::{Read, Write};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use protocol::{self, AgentState};
use system_tests::{agent_with, ask, bin, emulator, free_port, repo, session, temp_path};

/// The hand and library the object files are checked against (loaded once).
fn context() -> &'static (tasks::HandConfig, tasks::object::Library) {
    static C: std::sync::OnceLock<(tasks::HandConfig, tasks::object::Library)> =
        std::sync::OnceLock::new();
    C.get_or_init(|| {
        let dir = repo().join("config");
        let hand = tasks::HandConfig::load(dir.join("hands/left.toml")).unwrap();
        let lib = tasks::object::Library::load(&dir, &hand.spec).unwrap();
        (hand, lib)
    })
}

/// Parses one bad file with the parser of its folder; the error's text.
fn refusal(kind: &str, file: &Path) -> String {
    let dir = repo().join("config");
    let (hand, lib) = context();
    let r = match kind {
        "hands" => tasks::HandConfig::load(file).map(|_| ()),
        "procedures" => tasks::procedure::Procedure::load(file).map(|_| ()),
        "objects" => tasks::object::ObjectSpec::load(file, &lib.procedures, &hand.spec).map(|_| ()),
        "deployments" => protocol::deploy::Deployment::load(file, &dir).map(|_| ()),
        other => panic!("no parser for `{other}`"),
    };
    match r {
        Ok(()) => "ACCEPTED".into(),
        Err(e) => {
            let field = e.field().unwrap_or("-").to_string();
            let text = e.to_string().replace(&repo().display().to_string(), "");
            format!("[{field}] {text}")
        }
    }
}

#[test]
fn every_bad_file_is_refused_with_its_file_line_and_field() {
    let root = repo().join("tests/bad-files");
    let mut got = String::new();
    let mut n = 0;
    let mut kinds: Vec<_> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .collect();
    kinds.sort();
    for k in kinds {
        let kind = k.file_name().unwrap().to_string_lossy().to_string();
        let mut files: Vec<_> = std::fs::read_dir(&k)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        files.sort();
        for f in files {
            let r = refusal(&kind, &f);
            assert_ne!(r, "ACCEPTED", "{} was accepted", f.display());
            // file:line:column: field ...
            let rel = f.strip_prefix(repo()).unwrap().display().to_string();
            assert!(r.contains(&format!("{rel}:")), "{r}");
            assert!(
                r.split(&format!("{rel}:"))
                    .nth(1)
                    .unwrap()
                    .split(':')
                    .next()
                    .unwrap()
                    .parse::<usize>()
                    .is_ok(),
                "no line number: {r}"
            );
            got.push_str(&format!(
                "{kind}/{}: {r}\n",
                f.file_name().unwrap().to_string_lossy()
            ));
            n += 1;
        }
    }
    assert!(n >= 30, "only {n} bad files");
    let expected = root.join("expected.txt");
    if std::env::var_os("BLESS").is_some() {
        std::fs::write(&expected, &got).unwrap();
    }
    let want = std::fs::read_to_string(&expected).expect("tests/bad-files/expected.txt");
    for (g, w) in got.lines().zip(want.lines()) {
        assert_eq!(g, w);
    }
    assert_eq!(got.lines().count(), want.lines().count());
}

fn state(rt: &tokio::runtime::Runtime, s: &zenoh::Session, hand: &str) -> AgentState {
    let r = ask(
        rt,
        s,
        hand,
        r#"{"version":1,"id":"st","command":{"kind":"status"}}"#.into(),
    );
    r.state.expect("a state")
}

#[test]
fn bad_wire_messages_get_an_error_reply_and_the_agent_keeps_ticking() {
    let p = free_port();
    let _a = agent_with("left", p, 10.0, &[]);
    let (rt, sess) = session(p);
    let cases: &[(&str, &str)] = &[
        ("{]", "malformed"),
        ("", "malformed"),
        (
            r#"{"id":"x","command":{"kind":"status"}}"#,
            "no `version` field",
        ),
        (
            r#"{"version":7,"id":"x","command":{"kind":"status"}}"#,
            "protocol version 7",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"dance"}}"#,
            "unknown variant `dance`",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"status"},"extra":1}"#,
            "unknown field `extra`",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"run_procedure","object":"unicorn"}}"#,
            "unknown object `unicorn`",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"run_procedure","object":"drill","procedure":"juggle"}}"#,
            "unknown procedure `juggle`",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"run_procedure","object":"drill","params":{"hold_s":1e20}}}"#,
            "duration",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"run_procedure","object":"drill","params":{"wobble":1}}}"#,
            "has no parameter `wobble`",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"run_procedure","object":"drill","reverse":true}}"#,
            "not reversible",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"run_procedure","object":"centrifuge_tube_50ml","success":[{"part":"nope","quantity":"turns","min":1,"means":"m"}]}}"#,
            "no part named `nope`",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"run_procedure","object":"centrifuge_tube_50ml","success":[{"part":"cap","quantity":"turns","means":"m"}]}}"#,
            "neither `min` nor `max`",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"move","joint":9,"target_mm":1,"speed_mm_s":1,"effort":300}}"#,
            "joint",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"move","joint":0,"target_mm":900,"speed_mm_s":1,"effort":300}}"#,
            "900",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"move","joint":0,"target_mm":10,"speed_mm_s":1e9,"effort":300}}"#,
            "speed",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"move","joint":0,"target_mm":10,"speed_mm_s":5,"effort":70000}}"#,
            "malformed",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"release","gripper":"left"}}"#,
            "unknown variant `left`",
        ),
        (
            r#"{"version":1,"id":"x","command":{"kind":"move","joint":0,"target_mm":"ten","speed_mm_s":5,"effort":300}}"#,
            "malformed",
        ),
        (r#"[1,2,3]"#, "malformed"),
    ];
    let t0 = state(&rt, &sess, "left").t_s;
    for (payload, want) in cases {
        let r = ask(&rt, &sess, "left", payload.to_string());
        assert!(!r.ok, "{payload} was accepted");
        let e = r.error.unwrap_or_default();
        assert!(e.contains(want), "{payload}: `{e}` does not say `{want}`");
    }
    std::thread::sleep(Duration::from_millis(300));
    let st = state(&rt, &sess, "left");
    assert!(st.t_s > t0, "t_s still advances: {t0} -> {}", st.t_s);
    assert_eq!(
        st.activity,
        protocol::Activity::Idle,
        "nothing changed: {st:?}"
    );
}

/// Writes bytes to the emulator and returns what came back within `wait`.
fn exchange(port: &mut Box<dyn serialport::SerialPort>, bytes: &[u8], wait: Duration) -> Vec<u8> {
    let _ = port.clear(serialport::ClearBuffer::Input);
    port.write_all(bytes).unwrap();
    let mut out = vec![];
    let t0 = Instant::now();
    let mut buf = [0u8; 512];
    while t0.elapsed() < wait {
        match port.read(&mut buf) {
            Ok(n) if n > 0 => out.extend_from_slice(&buf[..n]),
            _ => {}
        }
    }
    out
}

fn frame(id: u8, ins: u8, params: &[u8]) -> Vec<u8> {
    let len = params.len() as u8 + 2;
    let sum: u32 = u32::from(id)
        + u32::from(len)
        + u32::from(ins)
        + params.iter().map(|&b| u32::from(b)).sum::<u32>();
    let mut v = vec![0xFF, 0xFF, id, len, ins];
    v.extend_from_slice(params);
    v.push(!(sum as u8));
    v
}

#[test]
fn bad_serial_bytes_get_what_a_real_servo_gives_and_the_emulator_keeps_answering() {
    let link = temp_path("bad-serial.pty");
    let _emu = emulator(&link, &[]);
    let mut port = serialport::new(link.to_string_lossy(), 1_000_000)
        .timeout(Duration::from_millis(20))
        .open()
        .unwrap();
    let ping = frame(0, 0x01, &[]);
    let w = Duration::from_millis(150);
    assert!(
        !exchange(&mut port, &ping, w).is_empty(),
        "the emulator answers a ping"
    );
    let mut bad_sum = frame(0, 0x01, &[]);
    *bad_sum.last_mut().unwrap() ^= 0x55;
    let cases: Vec<(&str, Vec<u8>)> = vec![
        (
            "a read of 254 bytes (reply cannot fit a packet)",
            frame(0, 0x02, &[0, 254]),
        ),
        ("a bad checksum", bad_sum),
        ("garbage", vec![0x13, 0x37, 0xFF, 0x00, 0x42, 0x99]),
        ("a truncated frame", frame(0, 0x02, &[56, 6])[..5].to_vec()),
        ("an unknown instruction", frame(0, 0x77, &[1, 2, 3])),
        ("an id nobody has", frame(42, 0x01, &[])),
        (
            "a sync-read too long",
            frame(0xFE, 0x82, &[0, 254, 0, 1, 2]),
        ),
        ("a write with no data", frame(0, 0x03, &[])),
        (
            "a length byte of zero",
            vec![0xFF, 0xFF, 0x00, 0x00, 0x01, 0xFE],
        ),
    ];
    for (what, bytes) in &cases {
        let r = exchange(&mut port, bytes, w);
        // A real HLS servo answers nothing to what it cannot parse or serve.
        assert!(r.is_empty(), "{what}: got {r:02x?}");
        assert!(
            !exchange(&mut port, &ping, w).is_empty(),
            "after {what}: still answers a ping"
        );
    }
    let _ = std::fs::remove_file(&link);
}

/// One clear line on stderr and a non-zero exit.
fn refused(bin_name: &str, args: &[&str], want: &str) {
    let out = Command::new(bin(bin_name))
        .current_dir(repo())
        .args(args)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{bin_name} {args:?} succeeded");
    assert!(
        err.contains(want),
        "{bin_name} {args:?}: `{err}` does not say `{want}`"
    );
    assert!(
        !err.contains("panicked"),
        "{bin_name} {args:?} panicked: {err}"
    );
}

#[test]
fn bad_command_lines_get_one_clear_line_and_a_non_zero_exit() {
    // Names on a command line become key expressions: a wildcard is no name.
    refused(
        "orchestrator",
        &["pause", "*", "--connect", "tcp/127.0.0.1:9"],
        "is not a name",
    );
    refused(
        "orchestrator",
        &["reset", "--hand", "left/**", "--connect", "tcp/127.0.0.1:9"],
        "is not a name",
    );
    refused("hand-agent", &["run", "--hand", "*"], "is not a name");
    refused("hand-agent", &["demo", "--hold=-1"], "--hold -1");
    refused("hand-agent", &["demo", "--hold=nan"], "--hold NaN");
    refused(
        "hand-agent",
        &[
            "run",
            "--hand",
            "left",
            "--config",
            "config/hands/left.toml",
            "--time-scale",
            "0",
        ],
        "--time-scale 0",
    );
    refused(
        "hand-agent",
        &[
            "run",
            "--hand",
            "right",
            "--config",
            "config/hands/left.toml",
            "--time-scale",
            "1",
        ],
        "not `right`",
    );
    refused(
        "hand-agent",
        &[
            "run",
            "--hand",
            "left",
            "--inject-fault",
            "gremlins",
            "--config",
            "config/hands/left.toml",
        ],
        "unknown fault",
    );
    refused("hand-agent", &["campaign", "r9"], "unknown campaign");
    refused("hand-agent", &["campaign", "r9"], "estop, servo-faults");
    refused(
        "orchestrator",
        &["demo", "--time-scale", "0"],
        "--time-scale 0",
    );
    refused(
        "orchestrator",
        &["demo", "--time-scale", "inf"],
        "--time-scale inf",
    );
    refused(
        "orchestrator",
        &["pause", "some-run"],
        "give --deployment or --connect",
    );
    refused("orchestrator", &["campaign", "r9"], "unknown campaign");
    refused(
        "orchestrator",
        &["campaign", "r9"],
        "kill-agent, freeze-orchestrator, load",
    );
    let certs_dir = temp_path("bad-certs");
    let out = certs_dir.to_string_lossy().to_string();
    for days in ["99999999999999", "-99999999999999", "0"] {
        refused(
            "orchestrator",
            &[
                "certs",
                "--out",
                &out,
                "--names",
                "a",
                &format!("--days={days}"),
            ],
            &format!("--days {days}: must be between"),
        );
    }
    refused(
        "orchestrator",
        &["certs", "--out", &out, "--names", "a b"],
        "not a usable name",
    );
    let dep = temp_path("bad-dep.toml");
    std::fs::write(
        &dep,
        std::fs::read_to_string(repo().join("config/deployments/local.toml"))
            .unwrap()
            .replace("discovery_timeout_s = 10.0", "discovery_timeout_s = -1"),
    )
    .unwrap();
    refused(
        "orchestrator",
        &[
            "run",
            "config/protocols/bimanual-transfer.toml",
            "--embodiment",
            "config/embodiments/humanoid.toml",
            "--deployment",
            dep.to_str().unwrap(),
        ],
        "discovery_timeout_s",
    );
    let _ = std::fs::remove_file(&dep);
}

/// A reader that goes away (`| head`, a closed terminal) loses the rest of the output, never
/// a panic: each command's stdout is a pipe closed before it writes.
#[test]
fn a_closed_stdout_is_not_a_panic() {
    let runs = temp_path("closed-stdout-runs");
    std::fs::create_dir_all(&runs).unwrap();
    let cases: [(&str, Vec<&str>); 4] = [
        ("hand-agent", vec!["model"]),
        ("hand-agent", vec!["primitives"]),
        (
            "orchestrator",
            vec![
                "check",
                "config/protocols/bimanual-transfer.toml",
                "--embodiment",
                "config/embodiments/humanoid.toml",
            ],
        ),
        (
            "orchestrator",
            vec!["runs", "list", "--runs-dir", runs.to_str().unwrap()],
        ),
    ];
    for (b, args) in cases {
        let (r, w) = std::io::pipe().unwrap();
        drop(r);
        let out = Command::new(bin(b))
            .current_dir(repo())
            .args(&args)
            .stdout(w)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !err.contains("panicked") && out.status.code() != Some(101),
            "{b} {args:?}: {:?}\n{err}",
            out.status
        );
    }
}
