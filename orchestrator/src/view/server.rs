//! The live view's HTTP side (axum): `GET /` the page, `GET /events` Server-Sent Events (the
//! snapshot, then every message), `GET /api/config` what the page needs (travel limits, whether
//! control is on and why not), `POST /api/control/{pause|resume|abort|estop}`.
//!
//! Control is off unless the view was started with `--control`; then a request from this
//! computer (loopback) is accepted, and one from elsewhere only with `Authorization: Bearer
//! <token>` (the token printed at start). Every accepted or refused control is shown on the page.

use std::collections::BTreeMap;
use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Instant;

use axum::extract::{ConnectInfo, Path, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde_json::json;
use tasks::protocol::{self, EStop, RunAction, RunControl, VERSION};
use tokio_stream::wrappers::BroadcastStream;
use tokio_stream::StreamExt;
use zenoh::Session;

use super::hub::{Hub, ViewMsg};

const PAGE: &str = include_str!("page.html");

/// Who may press the buttons.
#[derive(Clone)]
pub enum Control {
    /// Buttons disabled; the reason is shown on the page and returned by the API.
    Off(String),
    /// Publish run control and e-stops on this session, as `by`.
    On {
        session: Session,
        by: String,
        /// Required from non-loopback clients.
        token: String,
    },
}

#[derive(Clone)]
pub struct ViewState {
    pub hub: Arc<Hub>,
    pub control: Control,
    /// Per hand, each joint's (min, max) mm.
    pub travel: BTreeMap<String, [(f64, f64); 7]>,
    pub title: String,
    pub started: Instant,
}

pub fn router(state: ViewState) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/events", get(events))
        .route("/api/config", get(config))
        .route("/api/control/{action}", post(control))
        .with_state(state)
}

/// Binds `addr` and serves until the task is dropped. Returns the bound address.
pub async fn serve(
    addr: &str,
    state: ViewState,
) -> std::io::Result<(SocketAddr, tokio::task::JoinHandle<()>)> {
    let listener = tokio::net::TcpListener::bind(addr).await?;
    let bound = listener.local_addr()?;
    let app = router(state).into_make_service_with_connect_info::<SocketAddr>();
    let h = tokio::spawn(async move {
        if let Err(e) = axum::serve(listener, app).await {
            tracing::error!("live view stopped: {e}");
        }
    });
    Ok((bound, h))
}

async fn page() -> Html<&'static str> {
    Html(PAGE)
}

async fn config(State(s): State<ViewState>) -> Json<serde_json::Value> {
    let (control, why) = match &s.control {
        Control::Off(why) => (false, Some(why.clone())),
        Control::On { .. } => (true, None),
    };
    let travel: BTreeMap<&String, Vec<[f64; 2]>> = s
        .travel
        .iter()
        .map(|(h, t)| (h, t.iter().map(|(a, b)| [*a, *b]).collect()))
        .collect();
    Json(json!({
        "title": s.title,
        "control": control,
        "control_off_reason": why,
        "travel": travel,
        "joints": crate::report::svg::JOINTS,
    }))
}

async fn events(
    State(s): State<ViewState>,
) -> Sse<impl tokio_stream::Stream<Item = Result<Event, Infallible>>> {
    let rx = s.hub.subscribe();
    let first: Vec<ViewMsg> = s.hub.snapshot();
    let to_event = |m: &ViewMsg| {
        Ok::<_, Infallible>(Event::default().data(serde_json::to_string(m).unwrap_or_default()))
    };
    let head = tokio_stream::iter(first.iter().map(to_event).collect::<Vec<_>>());
    let live = BroadcastStream::new(rx).map(move |m| match m {
        Ok(m) => to_event(&m),
        // Too slow a page: it missed some; snapshots are whole, so it catches up.
        Err(e) => Ok(Event::default().data(
            json!({"kind": "malformed", "key": "view", "error": format!("this page fell behind: {e}")})
                .to_string(),
        )),
    });
    Sse::new(head.chain(live)).keep_alive(KeepAlive::default())
}

fn refuse(s: &ViewState, code: StatusCode, action: &str, why: String) -> Response {
    s.hub.publish(
        ViewMsg::Control {
            action: action.into(),
            ok: false,
            detail: why.clone(),
        },
        s.started.elapsed(),
    );
    (code, Json(json!({"ok": false, "error": why}))).into_response()
}

async fn control(
    State(s): State<ViewState>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    headers: HeaderMap,
    Path(action): Path<String>,
) -> Response {
    let (session, by, token) = match &s.control {
        Control::Off(why) => return refuse(&s, StatusCode::FORBIDDEN, &action, why.clone()),
        Control::On { session, by, token } => (session, by, token),
    };
    if !peer.ip().is_loopback() {
        let given = headers
            .get("authorization")
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        if given != Some(token.as_str()) {
            return refuse(
                &s,
                StatusCode::UNAUTHORIZED,
                &action,
                format!("control from {peer} needs the view's token (printed when it started)"),
            );
        }
    }
    let who = format!("{by} via the live view from {peer}");
    let (key, payload) = match action.as_str() {
        "estop" => (
            protocol::ESTOP.to_string(),
            protocol::encode(&EStop {
                version: VERSION,
                reason: "e-stop pressed on the live view".into(),
                by: Some(who.clone()),
            }),
        ),
        "pause" | "resume" | "abort" => {
            let Some(run) = s.hub.run() else {
                return refuse(
                    &s,
                    StatusCode::CONFLICT,
                    &action,
                    "no run to control yet".into(),
                );
            };
            let a = match action.as_str() {
                "pause" => RunAction::Pause,
                "resume" => RunAction::Resume,
                _ => RunAction::Abort,
            };
            (
                protocol::run_control(&run),
                protocol::encode(&RunControl {
                    version: VERSION,
                    run,
                    action: a,
                    reason: Some(format!("{action} pressed on the live view")),
                    by: Some(who.clone()),
                }),
            )
        }
        other => {
            return refuse(
                &s,
                StatusCode::NOT_FOUND,
                other,
                format!("no such control `{other}` (pause, resume, abort, estop)"),
            )
        }
    };
    // An e-stop is put a few times: one lost sample must not leave a hand moving.
    let times = if action == "estop" { 3 } else { 1 };
    for _ in 0..times {
        if let Err(e) = session.put(&key, payload.clone()).await {
            return refuse(&s, StatusCode::BAD_GATEWAY, &action, format!("zenoh: {e}"));
        }
    }
    s.hub.publish(
        ViewMsg::Control {
            action: action.clone(),
            ok: true,
            detail: format!("sent on {key} by {who}"),
        },
        s.started.elapsed(),
    );
    Json(json!({"ok": true, "key": key})).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Body;
    use axum::extract::connect_info::MockConnectInfo;
    use axum::http::Request;
    use tower::ServiceExt;

    async fn session() -> Session {
        let mut c = zenoh::Config::default();
        c.insert_json5("scouting/multicast/enabled", "false")
            .unwrap();
        c.insert_json5("listen/endpoints", "[]").unwrap();
        zenoh::open(c).await.unwrap()
    }

    fn state(control: Control) -> ViewState {
        ViewState {
            hub: Arc::new(Hub::default()),
            control,
            travel: BTreeMap::new(),
            title: "t".into(),
            started: Instant::now(),
        }
    }

    async fn press(
        s: &ViewState,
        from: [u8; 4],
        action: &str,
        token: Option<&str>,
    ) -> (u16, serde_json::Value) {
        let app = router(s.clone()).layer(MockConnectInfo(SocketAddr::from((from, 4000))));
        let mut req = Request::post(format!("/api/control/{action}"));
        if let Some(t) = token {
            req = req.header("authorization", format!("Bearer {t}"));
        }
        let r = app.oneshot(req.body(Body::empty()).unwrap()).await.unwrap();
        let code = r.status().as_u16();
        let body = axum::body::to_bytes(r.into_body(), 1 << 16).await.unwrap();
        (code, serde_json::from_slice(&body).unwrap())
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn buttons_work_only_with_control_and_only_for_local_or_authenticated_users() {
        let off = state(Control::Off(crate::view::READ_ONLY.into()));
        let (code, body) = press(&off, [127, 0, 0, 1], "estop", None).await;
        assert_eq!(code, 403);
        assert!(
            body["error"].as_str().unwrap().contains("--control"),
            "{body}"
        );

        let z = session().await;
        let sub = z.declare_subscriber(protocol::ESTOP).await.unwrap();
        let on = state(Control::On {
            session: z.clone(),
            by: "operator test".into(),
            token: "secret".into(),
        });
        // Remote without, or with a wrong, token: refused, nothing published.
        assert_eq!(press(&on, [10, 0, 0, 5], "estop", None).await.0, 401);
        assert_eq!(
            press(&on, [10, 0, 0, 5], "estop", Some("guess")).await.0,
            401
        );
        assert!(sub.try_recv().unwrap().is_none());
        // Remote with the token, and local without one: published, naming who.
        assert_eq!(
            press(&on, [10, 0, 0, 5], "estop", Some("secret")).await.0,
            200
        );
        let s = sub.recv_async().await.unwrap();
        let e: EStop = protocol::decode(&s.payload().to_bytes()).unwrap();
        assert!(e.by.unwrap().contains("10.0.0.5"));
        assert_eq!(press(&on, [127, 0, 0, 1], "estop", None).await.0, 200);
        // Run control needs a run; unknown controls are named.
        assert_eq!(press(&on, [127, 0, 0, 1], "pause", None).await.0, 409);
        let (code, body) = press(&on, [127, 0, 0, 1], "reboot", None).await;
        assert_eq!(code, 404);
        assert!(body["error"].as_str().unwrap().contains("reboot"));
        // Every refusal and every press is shown on the page.
        let notes = on
            .hub
            .snapshot()
            .into_iter()
            .filter(|m| matches!(m, ViewMsg::Control { .. }))
            .count();
        assert_eq!(notes, 6);
        z.close().await.unwrap();
    }
}
