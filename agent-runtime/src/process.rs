//! An agent process's runtime: the async runtime it serves on, raised to nice −5 first (every
//! thread made after inherits it), and the signals that end it (SIGINT, SIGTERM).

/// Builds the agent's async runtime (two workers) after raising this thread's priority.
pub fn runtime() -> std::io::Result<tokio::runtime::Runtime> {
    let _ = crate::heartbeat::raise_priority(None, -5);
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
}

/// Resolves on SIGINT or SIGTERM.
pub async fn signalled() {
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut t) => {
                t.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {},
        _ = term => {},
    }
}
