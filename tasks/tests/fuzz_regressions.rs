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
        let _ = tasks::deploy::Deployment::parse(text, f, Path::new("."));
    }
    // A byte-order mark before a procedure.
    let _ = tasks::procedure::Procedure::parse(
        "\u{feff}name = \"x\"\n[[step]]\nprimitive = \"static_hold\"\n",
        f,
    );
}
