//! End to end: the real `hand-agent emulate` process on a real pseudo-terminal, driven through
//! `serialport` by this project's bus and by a raw serial client, against the in-memory bus.

use std::io::{Read, Write};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use hand_agent::backend;
use hand_agent::control::ControlError;
use hand_agent::demo::{grasp_sequence, DemoWorld};
use system_tests::{bin, emulator, example, repo, temp_path};
use tasks::config::BackendKind;
use tasks::HandConfig;

fn cfg() -> HandConfig {
    HandConfig::load(repo().join("config/hands/left.toml")).unwrap()
}

/// The same sequence (home, close both jaws on a 29 mm body and a 34 mm cap, hold) on the
/// in-memory bus and over the emulator process through a real pty gives the same contact
/// positions within one count.
#[test]
fn in_memory_and_pty_buses_feel_the_same_contacts() {
    let c = cfg();
    let w = DemoWorld::default();
    let cal = backend::calibration(&c).unwrap();
    let mut bank = backend::sim_bank(&c, cal.as_ref());
    w.place(&mut bank, c.spec.first_id);
    let mut sim = backend::connect_sim(&c, Arc::new(Mutex::new(bank))).unwrap();
    let a = grasp_sequence(&mut sim, Duration::from_millis(500)).unwrap();

    let link = temp_path("equiv.pty");
    let _emu = emulator(
        &link,
        &[
            "--object",
            &format!("0={}", w.base_width_mm),
            "--object",
            &format!("4={}", w.aux_width_mm),
            "--stiffness",
            &w.stiffness_n_per_mm.to_string(),
        ],
    );
    let mut pty = backend::connect_serial(&c, &link, BackendKind::Emulated).unwrap();
    let b = grasp_sequence(&mut pty, Duration::from_millis(500)).unwrap();

    eprintln!(
        "sim: base {} aux {} counts; pty: base {} aux {} counts",
        a.base_contact_raw, a.aux_contact_raw, b.base_contact_raw, b.aux_contact_raw
    );
    assert!(
        (a.base_contact_raw - b.base_contact_raw).abs() <= 1,
        "base: {} vs {}",
        a.base_contact_raw,
        b.base_contact_raw
    );
    assert!(
        (a.aux_contact_raw - b.aux_contact_raw).abs() <= 1,
        "aux: {} vs {}",
        a.aux_contact_raw,
        b.aux_contact_raw
    );
    for j in 0..7 {
        assert!(
            (a.zero_raw[j] - b.zero_raw[j]).abs() <= 1,
            "joint {j} zero: {} vs {}",
            a.zero_raw[j],
            b.zero_raw[j]
        );
    }
    assert!(
        (a.base_width_mm() - w.base_width_mm).abs() < 1.0,
        "felt {}",
        a.base_width_mm()
    );
    assert!(
        (b.aux_width_mm() - w.aux_width_mm).abs() < 1.0,
        "felt {}",
        b.aux_width_mm()
    );
}

/// Any serial client can talk to the emulator: raw bytes from the facts file's vectors.
#[test]
fn a_raw_serial_client_gets_real_status_packets() {
    let link = temp_path("raw.pty");
    let _emu = emulator(&link, &["--first-id", "1"]);
    let mut port = serialport::new(link.to_string_lossy(), 1_000_000)
        .timeout(Duration::from_millis(200))
        .open()
        .unwrap();
    // PING ID 1 -> status FF FF 01 02 00 FC
    port.write_all(&[0xFF, 0xFF, 0x01, 0x02, 0x01, 0xFB])
        .unwrap();
    let mut buf = [0u8; 6];
    port.read_exact(&mut buf).unwrap();
    assert_eq!(buf, [0xFF, 0xFF, 0x01, 0x02, 0x00, 0xFC]);
    // READ(ID 1, addr 0x2B, 1 byte): goal position low byte
    port.write_all(&[0xFF, 0xFF, 0x01, 0x04, 0x02, 0x2B, 0x01, 0xCC])
        .unwrap();
    let mut buf = [0u8; 7];
    port.read_exact(&mut buf).unwrap();
    assert_eq!(&buf[..5], &[0xFF, 0xFF, 0x01, 0x03, 0x00]);
    assert_eq!(buf[6], !(0x01u8.wrapping_add(0x03).wrapping_add(buf[5])));
    // A write with a wrong checksum is dropped: no reply, and torque stays off.
    port.write_all(&[0xFF, 0xFF, 0x01, 0x04, 0x03, 0x28, 0x01, 0x00])
        .unwrap();
    let mut one = [0u8; 1];
    assert!(
        port.read_exact(&mut one).is_err(),
        "no reply to a corrupt packet"
    );
    port.write_all(&[
        0xFF,
        0xFF,
        0x01,
        0x04,
        0x02,
        0x28,
        0x01,
        !(1u8 + 4 + 2 + 0x28 + 1),
    ])
    .unwrap();
    let mut buf = [0u8; 7];
    port.read_exact(&mut buf).unwrap();
    assert_eq!(buf[5], 0, "torque enable still 0");
}

#[test]
fn line_noise_is_dropped_and_retried() {
    let c = cfg();
    let link = temp_path("noise.pty");
    let _emu = emulator(&link, &["--corrupt-every", "5", "--garbage-every", "3"]);
    let mut h = backend::connect_serial(&c, &link, BackendKind::Emulated).unwrap();
    h.hold(Duration::from_secs(1)).unwrap();
    let s = h.bus().stats();
    assert!(
        s.retries > 0 && s.bad_checksums > 0 && s.garbage_bytes > 0,
        "{s:?}"
    );
}

#[test]
fn two_hands_on_one_pty_are_refused_and_a_silent_servo_is_named() {
    let c = cfg();
    let link = temp_path("two.pty");
    let emu = emulator(&link, &["--first-id", "0", "--first-id", "7"]);
    let e = backend::connect_serial(&c, &link, BackendKind::Emulated)
        .err()
        .unwrap();
    assert!(
        matches!(&e, ControlError::ForeignServos { others, .. } if others.len() == 7),
        "{e}"
    );
    drop(emu);

    let link = temp_path("silent.pty");
    let _emu = emulator(&link, &["--silent", "3"]);
    let e = backend::connect_serial(&c, &link, BackendKind::Emulated)
        .err()
        .unwrap();
    assert!(
        matches!(&e, ControlError::NotFound { missing, .. } if missing == &vec![3]),
        "{e}"
    );
    assert!(e.to_string().contains("[3]"), "{e}");
}

#[test]
fn the_demo_runs_and_reports_what_it_felt() {
    let out = Command::new(bin("hand-agent"))
        .arg("demo")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("felt width 28."), "{text}");
    assert!(text.contains("felt width 33."), "{text}");
}

#[test]
fn a_bad_config_names_file_line_and_field_and_opens_no_port() {
    let bad = temp_path("bad.toml");
    let text = std::fs::read_to_string(repo().join("config/hands/left.toml"))
        .unwrap()
        .replace(
            "port = \"/dev/ttyUSB0\"",
            "port = \"/dev/ttyUSB0\"\nbaud_rate = 9600",
        );
    std::fs::write(&bad, &text).unwrap();
    let out = Command::new(bin("hand-agent"))
        .args(["demo", "--bus", "pty", "--config"])
        .arg(&bad)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    let line = text
        .lines()
        .position(|l| l.starts_with("baud_rate"))
        .unwrap()
        + 1;
    assert!(
        err.contains(&format!("{}:{line}:", bad.display())) && err.contains("field `baud_rate`"),
        "{err}"
    );
    std::fs::remove_file(bad).unwrap();
}

/// The official Feetech Python SDK (`ftservo-python-sdk` 2.0.1, `tests/python/feetech_sdk.py`)
/// against the emulator process: ping, model, sync-read, the HLS 7-byte write, and a
/// 300-count step of servo 0 as the SDK sees it (no acceleration limit, then acceleration 50):
/// at most 10 % overshoot and settled within 5 counts of the goal.
#[test]
fn the_feetech_sdk_steps_servo_0_onto_its_goal_without_overshoot() {
    let Some(py) = system_tests::python_with("scservo_sdk") else {
        println!(
            "SKIPPED the Feetech SDK check: no Python with `scservo_sdk` (.ci/run makes .ci/venv with ftservo-python-sdk; or set CARTESIAN_PYTHON)"
        );
        return;
    };
    let link = temp_path("sdk.pty");
    let _emu = emulator(&link, &[]);
    for acc in ["0", "50"] {
        let out = Command::new(&py)
            .arg(repo().join("tests/python/feetech_sdk.py"))
            .arg("check")
            .arg(&link)
            .arg("0")
            .arg(acc)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
        assert_eq!(v["model"], 0x0F33, "{v}");
        assert_eq!(v["positions"].as_array().map(Vec::len), Some(7), "{v}");
        let over = v["overshoot_counts"].as_i64().unwrap();
        let err = v["final_error_counts"].as_i64().unwrap();
        assert!(over <= 30, "acc {acc}: overshoot {over} counts of 300: {v}");
        assert!(err.abs() <= 5, "acc {acc}: settled {err} counts off: {v}");
    }
}

/// The `feetech` crate's own example scans the emulator's bus as it would a USB adapter's: the
/// hand's seven servos, each named as an HL-3915; asked for STS3215s it names every one as
/// the wrong model and exits 1; bad arguments exit 2 with the reason.
#[test]
fn the_feetech_scan_example_finds_the_emulated_hand() {
    let link = temp_path("scan-example.pty");
    let _emu = emulator(&link, &[]);
    let scan = example("feetech", "scan");
    let run = |args: &[&str]| {
        let out = Command::new(&scan).arg(&link).args(args).output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout).to_string()
            + &String::from_utf8_lossy(&out.stderr);
        eprintln!("{text}");
        (out.status.code(), text)
    };
    let (code, text) = run(&["--pty", "--ids", "0-12", "--model", "hl3915"]);
    assert_eq!(code, Some(0), "{text}");
    assert_eq!(
        text.matches(": an HL-3915 (model 3891)").count(),
        7,
        "{text}"
    );
    assert!(
        text.contains("7 servo(s) answered on IDs 0..=12, 0 need attention"),
        "{text}"
    );
    let (code, text) = run(&["--pty", "--ids", "0-6", "--model", "STS3215"]);
    assert_eq!(code, Some(1), "{text}");
    assert_eq!(
        text.matches("problem: an HL-3915 (model 3891) is not an STS3215 (model 777)")
            .count(),
        7,
        "{text}"
    );
    let (code, text) = run(&["--pty", "--ids", "9-3"]);
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains("--ids 9-3: the first ID is above the last"),
        "{text}"
    );
    let (code, text) = run(&["--pty", "--model", "xl430"]);
    assert_eq!(code, Some(2), "{text}");
    assert!(
        text.contains("not a known model (HL-3915, STS3215)"),
        "{text}"
    );
}
