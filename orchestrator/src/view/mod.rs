//! The live view: one web page of a run (the DAG with node states, each hand's joints within
//! their travel with contact, holding and fault, the arms' progress, pause/resume/abort/e-stop
//! buttons), served by `orchestrator demo|run --serve ADDR`, by `orchestrator view` (a separate
//! zenoh client, read-only unless `--control`) and by `orchestrator replay`.
//!
//! - [`hub`]: the messages, the latest-of-everything snapshot, the state throttle (pure);
//! - [`feed`]: zenoh subscriptions, or a record played back, into the hub;
//! - [`server`]: axum routes, Server-Sent Events, the control endpoint and who may use it;
//! - [`refusal`]: a refused motion drawn in 3D (`orchestrator check --show`).

pub mod feed;
pub mod hub;
pub mod refusal;
pub mod server;

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::Arc;

use protocol::secret::Secret;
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

/// A fresh token for the buttons (hex of 16 random bytes).
pub fn new_token() -> std::io::Result<Secret> {
    protocol::secret::random_hex(16).map(Secret::new)
}

/// A running view.
pub struct Running {
    pub addr: SocketAddr,
    /// Needed by every client to use the buttons, when control is on.
    pub token: Option<Secret>,
    pub hub: Arc<hub::Hub>,
    pub tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Running {
    /// The address to open: with control on, the token in the fragment (which a browser never
    /// sends to a server; the page takes it out of the address bar).
    pub fn url(&self) -> String {
        let host = if self.addr.ip().is_unspecified() {
            format!("localhost:{}", self.addr.port())
        } else {
            self.addr.to_string()
        };
        match &self.token {
            Some(t) => format!("http://{host}/#token={}", t.expose()),
            None => format!("http://{host}/"),
        }
    }
}

/// What a live view shows and who may press its buttons.
pub struct LiveOptions<'a> {
    pub listen: &'a str,
    /// Buttons on: they publish on the view's session as `by`.
    pub control: bool,
    pub by: &'a str,
    /// The run to show (otherwise: the first one the view hears of).
    pub run: Option<&'a str>,
    /// The deployment's token: run control from the buttons is tagged with it.
    pub control_key: Option<Secret>,
    /// More `Host` names the view answers besides its address and localhost.
    pub allow_hosts: &'a [String],
    pub travel: BTreeMap<String, [(f64, f64); 7]>,
    pub title: &'a str,
}

/// Serves the live view of what `session` hears.
pub async fn live(session: Session, o: LiveOptions<'_>) -> std::io::Result<Running> {
    let hub = Arc::new(match o.run {
        Some(r) => hub::Hub::for_run(r),
        None => hub::Hub::default(),
    });
    let token = if o.control { Some(new_token()?) } else { None };
    let ctl = match &token {
        Some(t) => Control::On {
            session: session.clone(),
            by: o.by.to_string(),
            token: t.clone(),
            control_key: o.control_key,
        },
        None => Control::Off(READ_ONLY.into()),
    };
    let state = server::ViewState {
        hub: hub.clone(),
        control: ctl,
        travel: o.travel,
        title: o.title.to_string(),
        started: std::time::Instant::now(),
        hosts: Arc::default(),
    };
    let (addr, h) = server::serve(o.listen, state, o.allow_hosts).await?;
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
        hosts: Arc::default(),
    };
    let (addr, h) = server::serve(listen, state, &[]).await?;
    let h2 = tokio::spawn(feed::replay(events, run.to_string(), hub.clone(), speed));
    Ok(Running {
        addr,
        token: None,
        hub,
        tasks: vec![h, h2],
    })
}

/// Serves a refusal drawn in 3D on `listen` (read-only): the cell, its marked bodies and
/// labels, and `drawn.poses` played in a loop at `period` each.
pub async fn show(
    drawn: refusal::Drawn,
    listen: &str,
    title: String,
    period: std::time::Duration,
) -> std::io::Result<Running> {
    let hub = Arc::new(hub::Hub::for_run(&drawn.geometry.run));
    let state = server::ViewState {
        hub: hub.clone(),
        control: Control::Off("a refusal shown: nothing moves".into()),
        travel: BTreeMap::new(),
        title,
        started: std::time::Instant::now(),
        hosts: Arc::default(),
    };
    let (addr, h) = server::serve(listen, state, &[]).await?;
    let t0 = std::time::Instant::now();
    hub.publish(
        hub::ViewMsg::Geometry(Box::new(drawn.geometry)),
        t0.elapsed(),
    );
    hub.publish(
        hub::ViewMsg::Mark {
            marked: drawn.marked,
            notes: drawn.notes,
        },
        t0.elapsed(),
    );
    let h2 = {
        let hub = hub.clone();
        tokio::spawn(async move {
            if drawn.poses.is_empty() {
                return;
            }
            // Numbered on across loops: a view ignores a pose older than the last.
            let mut seq = 0;
            loop {
                for p in &drawn.poses {
                    seq += 1;
                    let mut p = p.clone();
                    p.seq = seq;
                    hub.publish(hub::ViewMsg::Cell(Box::new(p)), t0.elapsed());
                    tokio::time::sleep(period).await;
                }
            }
        })
    };
    Ok(Running {
        addr,
        token: None,
        hub,
        tasks: vec![h, h2],
    })
}
