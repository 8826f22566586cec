//! Inputs the fuzzer found (kept in `tests/fuzz-regressions/`): every parser refuses or accepts
//! them without panicking.

use std::path::Path;

#[test]
fn fuzz_regressions_do_not_panic_any_parser() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz-regressions");
    let f = Path::new("fuzz.toml");
    for e in std::fs::read_dir(dir).unwrap() {
        let bytes = std::fs::read(e.unwrap().path()).unwrap();
        let Ok(text) = std::str::from_utf8(&bytes) else {
            continue;
        };
        let _ = tasks::procedure::Procedure::parse(text, f);
        let _ = tasks::HandConfig::parse(text, f);
        let _ = tasks::Calibration::parse(text, f);
    }
    // A byte-order mark before a procedure.
    let _ = tasks::procedure::Procedure::parse(
        "\u{feff}name = \"x\"\n[[step]]\nprimitive = \"static_hold\"\n",
        f,
    );
}

/// An input that hung the procedure loader (an empty key under a step: its key search never
/// advanced). It must be refused, and soon.
#[test]
fn an_empty_step_key_is_refused_without_hanging() {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fuzz-regressions/procedure-empty-step-key"),
    )
    .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let r = tasks::procedure::Procedure::parse(&text, Path::new("fuzz.toml"));
        let _ = tx.send(r.err().map(|e| e.to_string()));
    });
    let err = rx
        .recv_timeout(std::time::Duration::from_secs(10))
        .expect("the loader answered within 10 s")
        .expect("refused");
    assert!(err.contains("unknown key `\"\"` in a step"), "{err}");
}
