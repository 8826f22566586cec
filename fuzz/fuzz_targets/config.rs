//! Files: hand configs, calibrations, procedures, objects and deployments parsed from arbitrary
//! text. Every refusal is a `ConfigError` naming file:line:field; nothing may panic.
#![no_main]
use std::path::Path;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;

fn ctx() -> &'static (tasks::HandConfig, tasks::object::Library) {
    static C: OnceLock<(tasks::HandConfig, tasks::object::Library)> = OnceLock::new();
    C.get_or_init(|| {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        let cfg = tasks::HandConfig::load(dir.join("hands/left.toml")).expect("hand");
        let lib = tasks::object::Library::load(&dir, &cfg.spec).expect("library");
        (cfg, lib)
    })
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let f = Path::new("fuzz.toml");
    let (cfg, lib) = ctx();
    let _ = tasks::HandConfig::parse(text, f);
    let _ = tasks::Calibration::parse(text, f);
    if let Ok(p) = tasks::procedure::Procedure::parse(text, f) {
        let _ = p.params.len();
    }
    let _ = tasks::object::ObjectSpec::parse(text, f, &lib.procedures, &cfg.spec);
    let _ = protocol::deploy::Deployment::parse(text, f, Path::new("."));
});
