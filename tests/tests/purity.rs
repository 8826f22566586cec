//! The pure crates stay pure: `tasks`, `protocol`, `arm-adapters` and `cell-world` never depend, even transitively, on an
//! I/O runtime, a network stack, a serial port or raw system calls (ARCHITECTURE, invariant 1).
//! Read from `cargo metadata`, so a new dependency that breaks the rule fails here.

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

use system_tests::repo;

/// The pure crates.
const PURE: [&str; 4] = ["tasks", "protocol", "arm-adapters", "cell-world"];

const FORBIDDEN: [&str; 4] = ["tokio", "zenoh", "serialport", "nix"];

/// What a pure crate built alone (its default features) must not compile either: a TLS stack
/// and its C build. `protocol`'s certificate checking is behind its `tls` feature.
const NOT_ALONE: [&str; 6] = ["ring", "rustls", "x509-parser", "rcgen", "tokio", "zenoh"];

/// What `cargo <args>` prints, in the repository (it must succeed).
fn cargo(args: &[&str]) -> String {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(repo())
        .args(args)
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "cargo {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The packages `cargo build -p <package> <args>` would compile (normal dependencies).
fn built_alone(package: &str, args: &[&str]) -> BTreeSet<String> {
    let mut all = vec![
        "tree", "--locked", "-e", "normal", "--prefix", "none", "-p", package,
    ];
    all.extend_from_slice(args);
    cargo(&all)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_string)
        .collect()
}

#[test]
fn the_pure_crates_built_alone_compile_no_tls_stack() {
    for root in PURE {
        let built = built_alone(root, &[]);
        assert!(built.contains("serde"), "{root}: {built:?}");
        for bad in NOT_ALONE {
            assert!(!built.contains(bad), "`{root}` alone compiles `{bad}`");
        }
    }
    // The feature brings it (so this test can fail).
    let with = built_alone("protocol", &["--features", "tls"]);
    assert!(
        with.contains("x509-parser") && with.contains("ring"),
        "{with:?}"
    );
}

/// The servo driver is a crate of its own, publishable as it stands: built alone it compiles
/// the serial port and no async runtime, network or TLS stack, and no crate of this workspace.
#[test]
fn the_feetech_driver_stands_alone() {
    let built = built_alone("feetech", &[]);
    assert!(built.contains("serialport"), "{built:?}");
    for bad in NOT_ALONE {
        assert!(!built.contains(bad), "`feetech` compiles `{bad}`");
    }
    for ours in [
        "tasks",
        "protocol",
        "hand-agent",
        "agent-runtime",
        "arm-adapters",
        "orchestrator",
    ] {
        assert!(!built.contains(ours), "`feetech` depends on `{ours}`");
    }
    // And the hand is built on it (so this test can fail).
    assert!(built_alone("hand-agent", &[]).contains("feetech"));
}

/// The bugs the cell simulator asks the agents' supervisors to have (`agent-runtime`'s
/// `sim-bugs` feature) are not compiled into any program that moves a robot.
#[test]
fn no_agent_or_orchestrator_is_built_with_the_simulators_bugs() {
    let features = |package: &str| {
        cargo(&[
            "tree",
            "--locked",
            "-e",
            "normal,features",
            "--prefix",
            "none",
            "-p",
            package,
        ])
    };
    for p in ["hand-agent", "arm-agent", "orchestrator"] {
        assert!(
            !features(p).contains("\"sim-bugs\""),
            "`{p}` is built with agent-runtime's sim-bugs"
        );
    }
    // The simulator is (so this test can fail).
    assert!(features("cell-sim").contains("agent-runtime feature \"sim-bugs\""));
}

/// The workspace as `cargo metadata` resolves it (the lock file as it is).
fn metadata() -> serde_json::Value {
    let out = cargo(&["metadata", "--format-version", "1", "--locked"]);
    serde_json::from_str(&out).unwrap()
}

#[test]
fn the_pure_crates_depend_on_no_io_runtime() {
    let m = metadata();
    let names: BTreeMap<String, String> = m["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["id"].as_str().unwrap().to_string(),
                p["name"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    // Normal (non-dev) dependency edges of every package.
    let mut edges: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for n in m["resolve"]["nodes"].as_array().unwrap() {
        let id = n["id"].as_str().unwrap().to_string();
        let deps = n["deps"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|d| {
                d["dep_kinds"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|k| k["kind"].is_null())
            })
            .map(|d| d["pkg"].as_str().unwrap().to_string())
            .collect();
        edges.insert(id, deps);
    }
    for root in PURE {
        let start = names
            .iter()
            .find(|(_, n)| n.as_str() == root)
            .map(|(id, _)| id.clone())
            .unwrap();
        let mut seen = BTreeSet::new();
        let mut stack = vec![start];
        while let Some(id) = stack.pop() {
            if !seen.insert(id.clone()) {
                continue;
            }
            let name = &names[&id];
            assert!(
                !FORBIDDEN.contains(&name.as_str()),
                "`{root}` depends on `{name}`: it must stay pure"
            );
            stack.extend(edges.get(&id).cloned().unwrap_or_default());
        }
        assert!(seen.len() > 3, "{root}: walked {} packages", seen.len());
    }
}

/// The orchestrator reaches the simulated hand only through `hand_agent::simulated::SimulatedHand`
/// (issue 13): never the servo bank, the backends or joint moves, so the release and approach
/// moves exist once, in `hand-agent`.
#[test]
fn the_orchestrator_uses_the_simulated_hand_facade_only() {
    fn walk(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let mut files = vec![];
    walk(&repo().join("orchestrator/src"), &mut files);
    assert!(files.len() > 10, "{files:?}");
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        for (n, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            for word in ["ServoBank", "hand_agent::backend", "JointMove", "backend::"] {
                assert!(
                    !code.contains(word),
                    "{}:{}: names `{word}`; use hand_agent::simulated::SimulatedHand",
                    f.display(),
                    n + 1
                );
            }
        }
    }
}

/// zenoh is pinned to the version `vendor/zenoh-link-tls` patches, and the build uses the
/// patched TLS link: a `cargo update` or a new zenoh would otherwise drop the patch with only a
/// warning, and the TLS race it fixes (upstream eclipse-zenoh/zenoh#2557) would come back.
#[test]
fn the_tls_link_built_is_the_patched_one_for_this_zenoh() {
    let m = metadata();
    let packages = m["packages"].as_array().unwrap();
    let resolved: BTreeSet<&str> = m["resolve"]["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|n| n["id"].as_str())
        .collect();
    let used = |name: &str| -> Vec<&serde_json::Value> {
        packages
            .iter()
            .filter(|p| p["name"] == name && resolved.contains(p["id"].as_str().unwrap_or("")))
            .collect()
    };
    let tls = used("zenoh-link-tls");
    assert_eq!(tls.len(), 1, "one zenoh-link-tls in the build: {tls:?}");
    let manifest = tls[0]["manifest_path"].as_str().unwrap();
    let vendored = repo().join("vendor/zenoh-link-tls/Cargo.toml");
    assert_eq!(
        std::path::Path::new(manifest),
        vendored.as_path(),
        "zenoh-link-tls must resolve to vendor/ (the patch no longer applies?)"
    );
    let zenoh = used("zenoh");
    assert_eq!(zenoh.len(), 1);
    assert_eq!(
        zenoh[0]["version"], tls[0]["version"],
        "zenoh and the patched TLS link are the same release"
    );
}

/// No circle of imports between modules: in every crate, the top-level modules (and the modules
/// inside each folder module) form a graph without cycles, read from the source's `crate::a`,
/// `crate::a::b` and `super::b` paths (comments and test modules aside), so each module sits
/// on a layer and a stranger can read the crate bottom up.
#[test]
fn no_module_imports_one_that_imports_it_back() {
    use std::collections::BTreeMap;
    use std::path::Path;
    fn files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                files(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    /// `crate::<a>` and `crate::<a>::<b>` (and `super::<b>`) in `code`.
    fn paths(code: &str, prefix: &str) -> Vec<(String, Option<String>)> {
        let word = |s: &str| -> String {
            s.chars()
                .take_while(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || *c == '_')
                .collect()
        };
        let mut out = vec![];
        for (i, _) in code.match_indices(prefix) {
            let rest = &code[i + prefix.len()..];
            let a = word(rest);
            if a.is_empty() {
                continue;
            }
            let b = rest[a.len()..].strip_prefix("::").map(word);
            out.push((a, b.filter(|b| !b.is_empty())));
        }
        out
    }
    fn cycle(g: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
        // Depth-first search for a back edge.
        fn visit(
            v: &str,
            g: &BTreeMap<String, BTreeSet<String>>,
            state: &mut BTreeMap<String, u8>,
            stack: &mut Vec<String>,
        ) -> Option<Vec<String>> {
            state.insert(v.to_string(), 1);
            stack.push(v.to_string());
            for w in g.get(v).into_iter().flatten() {
                match state.get(w.as_str()).copied().unwrap_or(0) {
                    1 => {
                        let from = stack.iter().position(|x| x == w).unwrap_or(0);
                        let mut c = stack[from..].to_vec();
                        c.push(w.clone());
                        return Some(c);
                    }
                    0 => {
                        if let Some(c) = visit(w, g, state, stack) {
                            return Some(c);
                        }
                    }
                    _ => {}
                }
            }
            stack.pop();
            state.insert(v.to_string(), 2);
            None
        }
        let mut state = BTreeMap::new();
        for v in g.keys() {
            if state.get(v.as_str()).copied().unwrap_or(0) == 0 {
                if let Some(c) = visit(v, g, &mut state, &mut vec![]) {
                    return Some(c);
                }
            }
        }
        None
    }
    let crates = [
        "feetech",
        "tasks",
        "protocol",
        "arm-adapters",
        "cell-world",
        "agent-runtime",
        "hand-agent",
        "arm-adapters/agent",
        "orchestrator",
        "cell-sim",
    ];
    let mut edges = 0;
    for krate in crates {
        let src = repo().join(krate).join("src");
        let mut all = vec![];
        files(&src, &mut all);
        // Top level: module -> modules; inside folder `f`: f/m -> f/n.
        let mut top: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        let mut inner: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for f in &all {
            let rel = f.strip_prefix(&src).unwrap().with_extension("");
            let mut parts: Vec<String> = rel
                .components()
                .map(|p| p.as_os_str().to_string_lossy().to_string())
                .collect();
            if parts.last().is_some_and(|p| p == "mod") {
                parts.pop();
            }
            if parts.is_empty() || parts[0] == "lib" || parts[0] == "main" {
                continue;
            }
            let text = std::fs::read_to_string(f).unwrap();
            let code: String = text
                .split("#[cfg(test)]")
                .next()
                .unwrap_or("")
                .lines()
                .filter(|l| !l.trim_start().starts_with("//"))
                .collect::<Vec<_>>()
                .join("\n");
            let me = parts[0].clone();
            let node = top.entry(me.clone()).or_default();
            for (a, b) in paths(&code, "crate::") {
                if a != me {
                    node.insert(a.clone());
                }
                if let (Some(b), true) = (b, parts.len() == 2 && a == me) {
                    if b != parts[1] {
                        inner
                            .entry(format!("{me}/{}", parts[1]))
                            .or_default()
                            .insert(format!("{me}/{b}"));
                    }
                }
            }
            if parts.len() == 2 {
                let key = format!("{me}/{}", parts[1]);
                let node = inner.entry(key.clone()).or_default();
                for (b, _) in paths(&code, "super::") {
                    if format!("{me}/{b}") != key {
                        node.insert(format!("{me}/{b}"));
                    }
                }
            }
        }
        for g in [&mut top, &mut inner] {
            let known: BTreeSet<String> = g.keys().cloned().collect();
            for v in g.values_mut() {
                v.retain(|w| known.contains(w));
            }
            edges += g.values().map(BTreeSet::len).sum::<usize>();
            if let Some(c) = cycle(g) {
                panic!("{krate}: modules import each other: {}", c.join(" -> "));
            }
        }
    }
    // The graphs were read (so this test can fail).
    assert!(edges > 100, "only {edges} imports read");
}
