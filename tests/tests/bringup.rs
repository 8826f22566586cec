//! Day one with a new hand, on the emulator's pty through `serialport`: `scan` finds the
//! servos, reads each one and names an ID clash and a silent ID; `set-id` identifies before it
//! writes, refuses a clash or a taken ID, and checks its work by ping; bad ports and bauds get
//! one clear line and touch nothing; `assign-ids` walks the joints one new servo at a time.

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use system_tests::{bin, emulator, repo, temp_path, Proc};

fn run(args: &[&str]) -> (Option<i32>, String, String) {
    let o = Command::new(bin("hand-agent")).args(args).output().unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).to_string(),
        String::from_utf8_lossy(&o.stderr).to_string(),
    )
}

#[test]
fn scan_names_the_servos_a_clash_and_a_silent_id_and_set_id_changes_one_safely() {
    let link = temp_path("bringup-pty");
    let _ = std::fs::remove_file(&link);
    // Two hands at 0..6 and 6..12 (ID 6 twice), and servo 3 silent.
    let _emu = emulator(
        &link,
        &[
            "--first-id",
            "0",
            "--first-id",
            "6",
            "--allow-clash",
            "--silent",
            "3",
        ],
    );
    let port = link.to_str().unwrap();
    let json = temp_path("bringup-scan.json");
    let (code, out, err) = run(&[
        "scan",
        "--port",
        port,
        "--baud",
        "1000000",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(1), "a clash needs attention: {out}{err}");
    assert!(out.contains("12 servo ID(s) answer"), "{out}");
    assert!(err.contains("1 servo(s) need attention"), "{err}");
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let servos = v[0]["servos"].as_array().unwrap();
    let ids: Vec<u64> = servos.iter().map(|s| s["id"].as_u64().unwrap()).collect();
    assert_eq!(ids, [0, 1, 2, 4, 5, 6, 7, 8, 9, 10, 11, 12], "3 is silent");
    for s in servos {
        if s["id"] == 6 {
            assert_eq!(s["replies"], 2, "{s}");
            assert!(s["problem"].as_str().unwrap().contains("ID clash"), "{s}");
        } else {
            assert_eq!(s["model"], 0x0F33, "{s}");
            assert!((s["voltage_v"].as_f64().unwrap() - 12.0).abs() < 1.0, "{s}");
            assert!(s["position"].is_i64() && s["temperature_c"].is_u64(), "{s}");
            assert!(s["problem"].is_null(), "{s}");
        }
    }
    // set-id refuses what it cannot identify or would duplicate, and writes nothing then.
    let (code, _, err) = run(&["set-id", "--port", port, "--from", "6", "--to", "30"]);
    assert_eq!(code, Some(1));
    assert!(
        err.contains("an ID clash") && err.contains("nothing written"),
        "{err}"
    );
    let (code, _, err) = run(&["set-id", "--port", port, "--from", "3", "--to", "30"]);
    assert_eq!(code, Some(1));
    assert!(
        err.contains("no servo answers at ID 3: nothing written"),
        "{err}"
    );
    let (code, _, err) = run(&["set-id", "--port", port, "--from", "12", "--to", "11"]);
    assert_eq!(code, Some(1));
    assert!(err.contains("ID 11 is taken"), "{err}");
    // A good change, checked by ping; the scan then sees it.
    let (code, out, err) = run(&["set-id", "--port", port, "--from", "12", "--to", "40"]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert!(out.contains("servo 12 is now ID 40"), "{out}");
    let (_, out, _) = run(&["scan", "--port", port, "--baud", "1000000"]);
    assert!(out.contains("\n  40 ") && !out.contains("\n  12 "), "{out}");
}

#[test]
fn a_port_that_is_no_serial_device_or_a_baud_no_servo_speaks_is_one_clear_line() {
    let (code, _, err) = run(&["scan", "--port", "/dev/null"]);
    assert_eq!(code, Some(1));
    assert!(err.contains("/dev/null is not a serial port"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    let (code, _, err) = run(&["scan", "--port", "/nonexistent/ttyUSB9"]);
    assert_eq!(code, Some(1));
    assert!(err.contains("not a serial port"), "{err}");
    let (code, _, err) = run(&["scan", "--port", "/dev/null", "--baud", "5"]);
    assert_eq!(code, Some(1));
    assert!(
        err.contains("5 baud is not one a Feetech servo speaks"),
        "{err}"
    );
    let (code, _, err) = run(&[
        "set-id",
        "--port",
        "/dev/null",
        "--from",
        "1",
        "--to",
        "300",
    ]);
    assert_eq!(code, Some(2), "clap refuses an ID above 255: {err}");
}

/// A bus with only these emulated servos answering: a hand at IDs 1..=7 with the rest silent
/// (new HLS servos all come at ID 1, so ID 1 is "a servo fresh from the box").
fn bus_with(link: &std::path::Path, answering: &[u8]) -> Proc {
    let _ = std::fs::remove_file(link);
    let mut args: Vec<String> = vec!["--first-id".into(), "1".into()];
    for id in 1..=7u8 {
        if !answering.contains(&id) {
            args.extend(["--silent".into(), id.to_string()]);
        }
    }
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    emulator(link, &refs)
}

#[test]
fn assign_ids_gives_each_new_servo_its_joints_id_and_refuses_two_at_once() {
    let link = temp_path("assign-pty");
    let mut emu = bus_with(&link, &[1]);
    let mut tool = Command::new(bin("hand-agent"))
        .args(["assign-ids", "--port", link.to_str().unwrap(), "--hand"])
        .arg(repo().join("config/hands/right.toml"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = tool.stdin.take().unwrap();
    let mut out = BufReader::new(tool.stdout.take().unwrap()).lines();
    let mut seen = String::new();
    let mut until = |needle: &str| {
        let t0 = Instant::now();
        for l in out.by_ref() {
            let l = l.unwrap();
            seen.push_str(&l);
            seen.push('\n');
            if l.contains(needle) {
                return l;
            }
            assert!(t0.elapsed() < Duration::from_secs(30), "{seen}");
        }
        panic!("ended before `{needle}`: {seen}");
    };
    until("takes IDs 7..=13");
    until("q0 (");
    // q0: one new servo at ID 1, given ID 7 (the right hand's first).
    writeln!(stdin).unwrap();
    let l = until("q0");
    assert!(l.contains("servo 1 is now ID 7"), "{l}");
    // q1: two new servos connected at once: refused, nothing written.
    drop(emu);
    emu = bus_with(&link, &[1, 2]);
    until("q1 (");
    writeln!(stdin).unwrap();
    let l = until("answer");
    assert!(l.contains("IDs [1, 2] answer"), "{l}");
    // Down to the one: given ID 8.
    drop(emu);
    emu = bus_with(&link, &[1]);
    until("q1 (");
    writeln!(stdin).unwrap();
    let l = until("now ID");
    assert!(l.contains("servo 1 is now ID 8"), "{l}");
    // Stop there: it says what is left and exits 1.
    until("q2 (");
    writeln!(stdin, "q").unwrap();
    let l = until("not done");
    assert!(
        l.contains("not done: [\"q2\", \"q3\", \"q4\", \"q5\", \"q6\"]"),
        "{l}"
    );
    drop(stdin);
    assert_eq!(tool.wait().unwrap().code(), Some(1));
    drop(emu);
}

/// A new hand's first homing writes its calibration: on the emulator (whose true zeros are the
/// shipped calibration's), `calibrate --write` on a copy of the config with no calibration file
/// writes one whose zeros are the true ones within the homing's repeatability.
#[test]
fn calibrate_homes_a_new_hand_and_writes_its_zeros() {
    let link = temp_path("calibrate-pty");
    let _ = std::fs::remove_file(&link);
    let _emu = emulator(&link, &[]);
    let dir = temp_path("calibrate-config");
    system_tests::copy_config(&dir);
    let file = dir.join("hands/left.calibration.toml");
    std::fs::remove_file(&file).unwrap();
    let hand = dir.join("hands/left.toml");
    let calibrate = |extra: &[&str]| {
        let mut args = vec![
            "calibrate",
            "--port",
            link.to_str().unwrap(),
            "--hand",
            hand.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        run(&args)
    };
    let (code, out, err) = calibrate(&[]);
    assert_eq!(code, Some(0), "{out}{err}");
    assert!(out.contains("nothing written"), "{out}");
    assert!(!file.exists());
    let (code, out, err) = calibrate(&["--write"]);
    assert_eq!(code, Some(0), "{out}{err}");
    let written = tasks::Calibration::load(&file).unwrap();
    let truth =
        tasks::Calibration::load(repo().join("config/hands/left.calibration.toml")).unwrap();
    for j in 0..7 {
        let d = (written.zero_counts[j] - truth.zero_counts[j]).abs();
        assert!(
            d <= 8,
            "q{j}: {} vs {} ({d} counts)",
            written.zero_counts[j],
            truth.zero_counts[j]
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
