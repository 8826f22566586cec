//! The load campaign: the demo on a busy computer. Each condition runs the demo (`orchestrator
//! demo`, real processes) `runs` times while this process keeps the computer busy: as many
//! busy loops as it has cores (normal priority), a writer that fsyncs 64 MiB at a time, or both.
//! From each run's `summary.json`: whether it succeeded, the heartbeat thread's gaps, the time
//! scale the simulated hands achieved and their control ticks' jitter.

use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{Context, Result};

/// What keeps the computer busy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Load {
    None,
    /// One busy loop per core.
    Cpu,
    /// A writer that fsyncs 64 MiB at a time.
    Disk,
    Both,
}

impl Load {
    pub fn parse(s: &str) -> Option<Load> {
        match s {
            "none" => Some(Load::None),
            "cpu" => Some(Load::Cpu),
            "disk" => Some(Load::Disk),
            "both" => Some(Load::Both),
            _ => None,
        }
    }
    pub fn describe(self, cores: usize) -> String {
        match self {
            Load::None => "no load".into(),
            Load::Cpu => format!("{cores} busy loops"),
            Load::Disk => "an fsync writer (64 MiB)".into(),
            Load::Both => format!("{cores} busy loops and an fsync writer"),
        }
    }
}

/// The load, running until dropped.
struct Busy {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Busy {
    fn start(load: Load, cores: usize, dir: &Path) -> Busy {
        let stop = Arc::new(AtomicBool::new(false));
        let mut threads = vec![];
        if matches!(load, Load::Cpu | Load::Both) {
            for _ in 0..cores {
                let stop = stop.clone();
                threads.push(std::thread::spawn(move || {
                    let mut x = 0u64;
                    while !stop.load(Ordering::Relaxed) {
                        for _ in 0..100_000 {
                            x = std::hint::black_box(
                                x.wrapping_mul(6364136223846793005).wrapping_add(1),
                            );
                        }
                    }
                }));
            }
        }
        if matches!(load, Load::Disk | Load::Both) {
            let (stop, file) = (stop.clone(), dir.join("fsync-load.bin"));
            threads.push(std::thread::spawn(move || {
                use std::io::Write;
                let chunk = vec![0x5au8; 1 << 20];
                while !stop.load(Ordering::Relaxed) {
                    let Ok(mut f) = std::fs::File::create(&file) else {
                        return;
                    };
                    for _ in 0..64 {
                        if stop.load(Ordering::Relaxed) || f.write_all(&chunk).is_err() {
                            break;
                        }
                    }
                    let _ = f.sync_all();
                }
                let _ = std::fs::remove_file(&file);
            }));
        }
        Busy { stop, threads }
    }
}

impl Drop for Busy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// One condition's figures.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LoadRow {
    pub load: Load,
    pub runs: usize,
    pub succeeded: usize,
    /// Why each run that did not succeed did not.
    pub failures: Vec<String>,
    /// The worst run's heartbeat gap p99 and max (ms).
    pub gap_p99_ms: f64,
    pub gap_max_ms: f64,
    /// The worst control-tick jitter any hand reported (ms).
    pub tick_jitter_ms: f64,
    /// The slowest time scale any hand achieved.
    pub achieved_min: f64,
    pub priority: String,
}

/// Runs the demo `runs` times at `time_scale` under each of `loads`.
pub fn load(
    config_dir: &Path,
    runs: usize,
    time_scale: f64,
    loads: &[Load],
) -> Result<Vec<LoadRow>> {
    let me = std::env::current_exe()?;
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let dir = std::env::temp_dir().join(format!("cartesian-load-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let keep = std::env::temp_dir().join(format!("cartesian-load-failed-{}", std::process::id()));
    std::fs::create_dir_all(&keep)?;
    let mut rows = vec![];
    for &load in loads {
        let mut row = LoadRow {
            load,
            runs,
            succeeded: 0,
            failures: vec![],
            gap_p99_ms: 0.0,
            gap_max_ms: 0.0,
            tick_jitter_ms: 0.0,
            achieved_min: f64::INFINITY,
            priority: String::new(),
        };
        let busy = Busy::start(load, cores, &dir);
        for k in 0..runs {
            let runs_dir = dir.join(format!("{load:?}-{k}"));
            let mut demo = Command::new(&me);
            let out = crate::cli::demo::die_with_parent(&mut demo)
                .args([
                    "demo",
                    "--time-scale",
                    &time_scale.to_string(),
                    "--runs-dir",
                ])
                .arg(&runs_dir)
                .arg("--config-dir")
                .arg(config_dir)
                .stdin(Stdio::null())
                .output()
                .context("running the demo")?;
            let summary = std::fs::read_dir(&runs_dir)
                .ok()
                .and_then(|mut r| r.next())
                .and_then(|e| e.ok())
                .and_then(|e| std::fs::read(e.path().join("summary.json")).ok())
                .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok());
            let Some(s) = summary else {
                row.failures.push(format!(
                    "run {k}: no summary ({})",
                    String::from_utf8_lossy(&out.stderr)
                        .lines()
                        .last()
                        .unwrap_or("")
                ));
                continue;
            };
            let ok = s["succeeded"] == true && out.status.success();
            if ok {
                row.succeeded += 1;
            } else {
                // A failed run's record stays, for `orchestrator report` or `replay`.
                let kept = keep.join(format!("{load:?}-{k}").to_lowercase());
                let _ = std::fs::rename(&runs_dir, &kept);
                let mut log = out.stdout.clone();
                log.extend_from_slice(&out.stderr);
                let _ = std::fs::write(kept.join("demo.log"), log);
                row.failures.push(format!(
                    "run {k}: {} {} (record in {})",
                    s["outcome"].as_str().unwrap_or("?"),
                    s["reason"].as_str().unwrap_or(""),
                    kept.display()
                ));
            }
            let f = |v: &serde_json::Value| v.as_f64().unwrap_or(0.0);
            row.gap_p99_ms = row.gap_p99_ms.max(f(&s["heartbeat"]["gap_p99_ms"]));
            row.gap_max_ms = row.gap_max_ms.max(f(&s["heartbeat"]["gap_max_ms"]));
            if let Some(p) = s["heartbeat"]["priority"].as_str() {
                row.priority = p.to_string();
            }
            for v in s["tick_jitter_ms"].as_object().into_iter().flatten() {
                row.tick_jitter_ms = row.tick_jitter_ms.max(f(v.1));
            }
            for v in s["time_scale_achieved"].as_object().into_iter().flatten() {
                row.achieved_min = row.achieved_min.min(f(v.1));
            }
            if ok {
                let _ = std::fs::remove_dir_all(&runs_dir);
            }
        }
        drop(busy);
        rows.push(row);
    }
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir(&keep); // only if empty: no run failed
    Ok(rows)
}
