//! Helpers for the end-to-end tests: locating and spawning the workspace's binaries, temporary
//! paths, and waiting for a child to become ready. The tests themselves live in `tests/tests/`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Path of a workspace binary in the same target directory as the running test. It is built
/// when it is missing or older than this test executable (so `cargo test -p system-tests` on its
/// own never runs a stale binary), unless `SYSTEM_TESTS_NO_BUILD` is set (CI builds every
/// target first).
pub fn bin(name: &str) -> PathBuf {
    static BUILT: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());
    let exe = std::env::current_exe().expect("test exe");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>");
    let path = dir.join(name);
    let mtime = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let stale = match (mtime(&path), mtime(&exe)) {
        (Some(b), Some(t)) => b < t,
        _ => true,
    };
    let mut built = BUILT.lock().unwrap_or_else(|e| e.into_inner());
    let skip = std::env::var_os("SYSTEM_TESTS_NO_BUILD").is_some() && path.exists();
    if stale && !skip && !built.iter().any(|b| b == name) {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.current_dir(repo())
            .args(["build", "--quiet", "-p", name, "--bin", name]);
        if dir.file_name().is_some_and(|p| p == "release") {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("run cargo build");
        assert!(status.success(), "cargo build --bin {name} failed");
        built.push(name.to_string());
    }
    path
}

/// The repository root (for config files).
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// A fresh path in the temp dir, unique to this process and `tag`.
pub fn temp_path(tag: &str) -> PathBuf {
    std::env::temp_dir().join(format!("cartesian-hand-{}-{tag}", std::process::id()))
}

/// A child process killed when dropped.
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `hand-agent emulate --link LINK ARGS...` and waits until the link exists.
pub fn emulator(link: &Path, args: &[&str]) -> Proc {
    let child = Command::new(bin("hand-agent"))
        .arg("emulate")
        .arg("--link")
        .arg(link)
        .arg("--config")
        .arg(repo().join("config/hands/left.toml"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn hand-agent emulate");
    let p = Proc(child);
    let t0 = Instant::now();
    while !link.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "emulator did not create {}",
            link.display()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    p
}
