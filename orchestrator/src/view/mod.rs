//! The live view: one web page of a run (the DAG with node states, each hand's joints within
//! their travel with contact, holding and fault, the arms' progress, pause/resume/abort/e-stop
//! buttons), served by `orchestrator demo|run --serve ADDR`, by `orchestrator view` (a separate
//! zenoh client, read-only unless `--control`) and by `orchestrator replay`.
//!
//! - [`hub`]: the messages, the latest-of-everything snapshot, the state throttle (pure);
//! - [`feed`]: zenoh subscriptions, or a record played back, into the hub;
//! - [`server`]: axum routes, Server-Sent Events, the control endpoint and who may use it.

pub mod feed;
pub mod hub;
pub mod server;

use std::collections::BTreeMap;
use std::io::Read;
use std::net::SocketAddr;
use std::sync::Arc;

use tasks::HandConfig;
use zenoh::Session;

pub use server::Control;

/// Why the buttons are off in a view started without `--control`.
pub const READ_ONLY: &str =
    "read-only view: start it with --control to enable pause, resume, abort and e-stop";

/// Each hand's joint travel (software limits, mm), for the bars.
pub fn travel(hands: &BTreeMap<String, HandConfig>) -> BTreeMap<String, [(f64, f64); 7]> {
    hands
        .iter()
        .map(|(h, c)| {
            (
                h.clone(),
                std::array::from_fn(|j| (c.spec.joints[j].min_mm, c.spec.joints[j].max_mm)),
            )
        })
        .collect()
}

/// A fresh token for remote control (hex of 16 random bytes).
pub fn new_token() -> String {
    let mut b = [0u8; 16];
    let ok = std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut b))
        .is_ok();
    if !ok {
        // Not Linux: still unguessable enough for a lab LAN, never constant.
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default()
            .as_nanos();
        b = (t ^ u128::from(std::process::id()) << 64).to_le_bytes();
    }
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// A running view.
pub struct Running {
    pub addr: SocketAddr,
    /// Needed by remote (non-loopback) clients to use the buttons, when control is on.
    pub token: Option<String>,
    pub hub: Arc<hub::Hub>,
    pub tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Running {
    /// The address to open (with the token for remote control, if any).
    pub fn url(&self) -> String {
        match &self.token {
            Some(t) if !self.addr.ip().is_loopback() => format!("http://{}/?token={t}", self.addr),
            _ => format!("http://{}/", self.addr),
        }
    }
}

/// Serves the live view of what `session` hears on `listen`. With `control`, the buttons
/// publish on `session` as `by`.
pub async fn live(
    session: Session,
    listen: &str,
    control: bool,
    by: &str,
    travel: BTreeMap<String, [(f64, f64); 7]>,
    title: &str,
) -> std::io::Result<Running> {
    let hub = Arc::new(hub::Hub::default());
    let token = control.then(new_token);
    let ctl = match &token {
        Some(t) => Control::On {
            session: session.clone(),
            by: by.to_string(),
            token: t.clone(),
        },
        None => Control::Off(READ_ONLY.into()),
    };
    let state = server::ViewState {
        hub: hub.clone(),
        control: ctl,
        travel,
        title: title.to_string(),
        started: std::time::Instant::now(),
    };
    let (addr, h) = server::serve(listen, state).await?;
    let h2 = {
        let hub = hub.clone();
        tokio::spawn(async move {
            if let Err(e) = feed::zenoh(session, hub).await {
                tracing::error!("live view feed: {e}");
            }
        })
    };
    Ok(Running {
        addr,
        token,
        hub,
        tasks: vec![h, h2],
    })
}

/// Serves a record played back at `speed` on `listen` (read-only).
pub async fn replay(
    events: String,
    run: &str,
    listen: &str,
    speed: f64,
    travel: BTreeMap<String, [(f64, f64); 7]>,
) -> std::io::Result<Running> {
    let hub = Arc::new(hub::Hub::default());
    let state = server::ViewState {
        hub: hub.clone(),
        control: Control::Off("a replay controls nothing: it is a record".into()),
        travel,
        title: format!("replay of {run}"),
        started: std::time::Instant::now(),
    };
    let (addr, h) = server::serve(listen, state).await?;
    let h2 = tokio::spawn(feed::replay(events, run.to_string(), hub.clone(), speed));
    Ok(Running {
        addr,
        token: None,
        hub,
        tasks: vec![h, h2],
    })
}
