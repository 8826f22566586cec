//! Inputs the config fuzzer found (kept in `tasks/tests/fuzz-regressions/`, with the other file
//! formats'): the deployment parser refuses or accepts them without panicking.

use std::path::Path;

#[test]
fn fuzz_regressions_do_not_panic_the_deployment_parser() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tasks/tests/fuzz-regressions");
    let f = Path::new("fuzz.toml");
    let mut n = 0;
    for e in std::fs::read_dir(dir).unwrap() {
        let bytes = std::fs::read(e.unwrap().path()).unwrap();
        let Ok(text) = std::str::from_utf8(&bytes) else {
            continue;
        };
        let _ = protocol::deploy::Deployment::parse(text, f, Path::new("."));
        n += 1;
    }
    assert!(n > 0, "no regression inputs read");
}
