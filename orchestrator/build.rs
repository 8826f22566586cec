//! Build script: what the web pages and `run.mcap` embed from npm, installed at build time and
//! never fetched at run time. `npm ci` runs on `web/package-lock.json` (exact versions and
//! integrity hashes) in `OUT_DIR`; three.js's module build is copied out for the 3D panel, and
//! Foxglove's JSON Schemas of `foxglove.FrameTransforms` and `foxglove.SceneUpdate` are written
//! as JSON for the MCAP channels.
//!
//! Offline: set `CARTESIAN_WEB_MODULES` to a `node_modules` folder made by `npm ci` on the same
//! lock, and nothing is installed.

use std::path::{Path, PathBuf};
use std::process::Command;

fn fail(msg: String) -> ! {
    eprintln!("error: {msg}");
    std::process::exit(1);
}

fn run(cmd: &mut Command, what: &str) {
    match cmd.status() {
        Ok(s) if s.success() => {}
        Ok(s) => fail(format!("{what} failed ({s})")),
        Err(e) => fail(format!(
            "{what}: cannot start it ({e}); the orchestrator's web pages need Node.js and npm at build time (apt-get install nodejs npm)"
        )),
    }
}

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default());
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap_or_default());
    let web = manifest.join("web");
    println!("cargo:rerun-if-changed=web/package.json");
    println!("cargo:rerun-if-changed=web/package-lock.json");
    println!("cargo:rerun-if-env-changed=CARTESIAN_WEB_MODULES");
    let modules = match std::env::var_os("CARTESIAN_WEB_MODULES") {
        Some(m) => PathBuf::from(m),
        None => {
            let dir = out.join("web");
            let _ = std::fs::create_dir_all(&dir);
            let lock = std::fs::read(web.join("package-lock.json"))
                .unwrap_or_else(|e| fail(format!("web/package-lock.json: {e}")));
            let installed = std::fs::read(dir.join("package-lock.json")).ok();
            if installed.as_deref() != Some(lock.as_slice())
                || !dir.join("node_modules/three/package.json").exists()
            {
                for f in ["package.json", "package-lock.json"] {
                    if let Err(e) = std::fs::copy(web.join(f), dir.join(f)) {
                        fail(format!("web/{f}: {e}"));
                    }
                }
                run(
                    Command::new("npm")
                        .args([
                            "ci",
                            "--no-audit",
                            "--no-fund",
                            "--ignore-scripts",
                            "--prefer-offline",
                        ])
                        .current_dir(&dir),
                    "npm ci (orchestrator/web/package-lock.json)",
                );
            }
            dir.join("node_modules")
        }
    };
    let three = out.join("three");
    let _ = std::fs::create_dir_all(&three);
    for f in ["three.module.js", "three.core.js"] {
        let from = modules.join("three/build").join(f);
        if let Err(e) = std::fs::copy(&from, three.join(f)) {
            fail(format!("{}: {e}", from.display()));
        }
    }
    let licence = modules.join("three/LICENSE");
    if let Err(e) = std::fs::copy(&licence, three.join("LICENSE")) {
        fail(format!("{}: {e}", licence.display()));
    }
    schemas(&modules, &out.join("foxglove"));
}

/// Foxglove's JSON Schemas, out of the package's JavaScript module, as JSON files.
fn schemas(modules: &Path, dir: &Path) {
    let _ = std::fs::create_dir_all(dir);
    let script = r#"
const fs = require("fs");
const path = require("path");
const s = require(path.join(process.argv[1], "@foxglove/schemas/jsonschema"));
for (const name of ["FrameTransforms", "SceneUpdate"]) {
  if (!s[name]) { console.error("no schema " + name); process.exit(1); }
  fs.writeFileSync(path.join(process.argv[2], name + ".json"), JSON.stringify(s[name], null, 1));
}
"#;
    run(
        Command::new("node")
            .arg("-e")
            .arg(script)
            .arg(modules)
            .arg(dir),
        "node (extracting Foxglove's JSON Schemas)",
    );
}
