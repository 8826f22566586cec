//! The `orchestrator` binary's commands, one module per idea:
//! - [`args`]: the command line (clap);
//! - [`load`]: loading what a run is planned from;
//! - [`run`]: `demo`, `run`, `check` (a run from plan to record);
//! - [`cell`]: the live cell (`view`, `router`, `agents`, `pause|resume|abort`, `estop`, `reset`);
//! - [`records`]: `replay`, `report`, `verify`, `runs list|show|prune`;
//! - [`rerun`]: `rerun RUN_DIR --sim`;
//! - [`campaign`]: the fault campaigns r1 and r2;
//! - [`arm`]: `arm fk|ik|check`.
//!
//! Here: what they share (the tokio runtime, shutdown signals, who runs this process).

use anyhow::Result;

pub(crate) mod args;
pub(crate) mod arm;
pub(crate) mod campaign;
pub(crate) mod cell;
pub(crate) mod common;
#[allow(unsafe_code)]
pub(crate) mod demo;
pub(crate) mod exit;
pub(crate) mod load;
pub(crate) mod records;
pub(crate) mod rerun;
pub(crate) mod run;

/// The async runtime of the orchestrator's commands. The calling thread goes to nice −5 first,
/// where the system allows, so every thread created after it inherits that (tokio's workers and
/// blocking pool, and zenoh's own runtimes, which its first session starts from this thread):
/// the run's own work comes before a computer's background load. Where the system does not
/// allow it, everything stays at normal priority.
pub(crate) fn runtime() -> Result<tokio::runtime::Runtime> {
    let _ = agent_runtime::heartbeat::raise_priority(None, -5);
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

/// Waits for SIGINT or SIGTERM.
pub(crate) async fn shutdown_signal() {
    shutdown_signal_named().await;
}

/// Waits for SIGINT or SIGTERM; says which.
pub(crate) async fn shutdown_signal_named() -> &'static str {
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => "SIGINT",
        _ = term => "SIGTERM",
    }
}

/// How long a run has, after SIGINT or SIGTERM, to stop its hands, end its record and its
/// children, before the process exits anyway (its children then get SIGTERM from the kernel).
pub(crate) const SIGNAL_EXIT: std::time::Duration = std::time::Duration::from_millis(1800);

/// On SIGINT or SIGTERM: presses `interrupt` (the run aborts to a hold and ends as usual), and
/// exits with status 130 if the process is still there [`SIGNAL_EXIT`] later, or at once on a
/// second signal.
pub(crate) fn on_signals(interrupt: orchestrator::exec::Interrupt) {
    tokio::spawn(async move {
        let sig = shutdown_signal_named().await;
        eprintln!("orchestrator: {sig}: stopping the run (every hand holding) and exiting");
        interrupt.raise(sig);
        std::thread::spawn(|| {
            std::thread::sleep(SIGNAL_EXIT);
            eprintln!("orchestrator: still not done {SIGNAL_EXIT:?} after the signal: exiting");
            std::process::exit(130);
        });
        let again = shutdown_signal_named().await;
        eprintln!("orchestrator: {again} again: exiting now");
        std::process::exit(130);
    });
}

/// Who is asking (for the record): user@host.
pub(crate) fn who() -> String {
    format!("{}@{}", os_user(), orchestrator::runs::host_name())
}

/// This process's user: `USER` or `LOGNAME`, else its uid's name in /etc/passwd, else "uid N".
pub(crate) fn os_user() -> String {
    use std::os::unix::fs::MetadataExt;
    if let Some(u) = ["USER", "LOGNAME"]
        .iter()
        .find_map(|k| std::env::var(k).ok().filter(|u| !u.is_empty()))
    {
        return u;
    }
    let Ok(uid) = std::fs::metadata("/proc/self").map(|m| m.uid()) else {
        return "unknown".into();
    };
    std::fs::read_to_string("/etc/passwd")
        .unwrap_or_default()
        .lines()
        .find_map(|l| {
            let f: Vec<&str> = l.split(':').collect();
            (f.len() > 2 && f[2] == uid.to_string()).then(|| f[0].to_string())
        })
        .unwrap_or_else(|| format!("uid {uid}"))
}

/// Who this process is, as the record names the sender of its commands: the common name of its
/// certificate under mutual TLS (`cn=orchestrator`), else the OS user and host.
pub(crate) fn subject(z: &hand_agent::agent::ZenohOptions) -> String {
    match &z.tls {
        Some(files) => match protocol::deploy::tls::subject(files) {
            Ok(cn) => format!("cn={cn}"),
            Err(e) => format!("{} (certificate unreadable: {e})", who()),
        },
        None => who(),
    }
}

/// Who presses a view's buttons: the role, the OS user and the host.
pub(crate) fn operator_name(role: &str) -> String {
    format!("{role} {}", who())
}
