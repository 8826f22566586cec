//! The live view's HTTP side (axum): `GET /` the page (`/page.js`, `/page.css`, the 3D panel's
//! `/scene.js` and three.js under `/three/` beside it),
//! `GET /events` Server-Sent Events (the snapshot, then every message), `GET /api/config` what
//! the page needs (travel limits, whether control is on and why not), `POST
//! /api/control/{pause|resume|abort|estop}`.
//!
//! Every request must name this view in its `Host` (the address it listens on, or `localhost`,
//! `127.0.0.1`, `[::1]` with its port, or a name given with `--allow-host`): a DNS-rebinding
//! page gets 403. Every response carries a strict Content-Security-Policy (scripts and styles
//! only from this origin, nothing inline), `nosniff`, `no-referrer` and `frame-ancestors
//! 'none'`.
//!
//! Control is off unless the view was started with `--control`. Then a control request is
//! obeyed only if it comes from the view's own page: no `Origin` but the view's own, no
//! `Sec-Fetch-Site` but `same-origin`, a JSON body (`{"run": …}`, the run the page shows, which
//! must be the view's run), and `Authorization: Bearer <token>` for every client, loopback
//! included, compared in constant time. The page gets the token in its URL's `#fragment`
//! (printed at start; never sent to a server, never in a log) and takes it out of the address
//! bar. Every accepted or refused control is shown on the page, without the token.

use std::collections::BTreeMap;
use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Instant;

use axum::body::Bytes;
use axum::extract::{ConnectInfo, Path, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use protocol::secret::Secret;
use protocol::{self, EStop, RunAction, RunControl, VERSION};
use serde_json::json;
use tokio_stream::wrappers::BroadcastStream;
use tokio_stream::StreamExt;
use zenoh::Session;

use super::hub::{Hub, ViewMsg};

const PAGE: &str = include_str!("page.html");
const SCRIPT: &str = include_str!("page.js");
const STYLE: &str = include_str!("page.css");
const SCENE: &str = include_str!("scene.js");
/// three.js (its module build), from npm at build time (see `build.rs`).
const THREE_MODULE: &str = include_str!(concat!(env!("OUT_DIR"), "/three/three.module.js"));
const THREE_CORE: &str = include_str!(concat!(env!("OUT_DIR"), "/three/three.core.js"));

/// The Content-Security-Policy of every response: nothing but this origin's own script, style
/// and connections; no inline script, no plugins, no framing, no forms.
pub const CSP: &str = "default-src 'self'; script-src 'self'; style-src 'self'; \
    img-src 'self' data:; connect-src 'self'; object-src 'none'; base-uri 'none'; \
    form-action 'none'; frame-ancestors 'none'";

/// Who may press the buttons.
#[derive(Clone)]
pub enum Control {
    /// Buttons disabled; the reason is shown on the page and returned by the API.
    Off(String),
    /// Publish run control and e-stops on this session, as `by`.
    On {
        session: Session,
        by: String,
        /// Required from every client (the page has it from its URL's fragment).
        token: Secret,
        /// The deployment's token: run control is tagged with it (the orchestrator checks).
        control_key: Option<Secret>,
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
    /// `Host` values this view answers (filled in by [`serve`] from the bound address).
    pub hosts: Arc<Vec<String>>,
}

pub fn router(state: ViewState) -> Router {
    Router::new()
        .route("/", get(page))
        .route("/page.js", get(script))
        .route("/page.css", get(style))
        .route("/scene.js", get(|| async { js(SCENE) }))
        .route("/three/three.module.js", get(|| async { js(THREE_MODULE) }))
        .route("/three/three.core.js", get(|| async { js(THREE_CORE) }))
        .route("/events", get(events))
        .route("/api/config", get(config))
        .route("/api/control/{action}", post(control))
        .layer(middleware::from_fn_with_state(state.clone(), guard))
        .with_state(state)
}

/// The `Host` values a view bound to `bound` answers, besides `extra` (names with or without
/// a port).
pub fn allowed_hosts(bound: SocketAddr, extra: &[String]) -> Vec<String> {
    let port = bound.port();
    let mut v = vec![];
    let ip = bound.ip();
    if !ip.is_unspecified() {
        v.push(SocketAddr::new(ip, port).to_string());
    }
    if ip.is_loopback() || ip.is_unspecified() {
        v.extend([
            format!("localhost:{port}"),
            format!("127.0.0.1:{port}"),
            format!("[::1]:{port}"),
        ]);
    }
    for e in extra {
        if e.rsplit_once(':')
            .is_some_and(|(_, p)| p.parse::<u16>().is_ok())
            && !e.ends_with(']')
        {
            v.push(e.clone());
        } else {
            v.push(format!("{e}:{port}"));
        }
    }
    v
}

/// Binds `addr` and serves until the task is dropped. Returns the bound address. `extra_hosts`
/// are further `Host` names the view answers (a hostname, for a view bound to 0.0.0.0).
pub async fn serve(
    addr: &str,
    mut state: ViewState,
    extra_hosts: &[String],
) -> std::io::Result<(SocketAddr, tokio::task::JoinHandle<()>)> {
    let listener = tokio::net::TcpListener::bind(addr).await?;
    let bound = listener.local_addr()?;
    state.hosts = Arc::new(allowed_hosts(bound, extra_hosts));
    let app = router(state).into_make_service_with_connect_info::<SocketAddr>();
    let h = tokio::spawn(async move {
        if let Err(e) = axum::serve(listener, app).await {
            tracing::error!("live view stopped: {e}");
        }
    });
    Ok((bound, h))
}

/// Every request: its `Host` must be this view's; every response: the security headers.
async fn guard(State(s): State<ViewState>, req: Request, next: Next) -> Response {
    let host = req
        .headers()
        .get(header::HOST)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    let mut r = if s.hosts.iter().any(|h| h.eq_ignore_ascii_case(host)) {
        next.run(req).await
    } else {
        let shown: String = host.chars().take(80).collect();
        (
            StatusCode::FORBIDDEN,
            Json(json!({"ok": false, "error": format!(
                "refused: Host {shown:?} is not this view (it answers {}): a page of another site \
                 (DNS rebinding) gets nothing",
                s.hosts.join(", ")
            )})),
        )
            .into_response()
    };
    let h = r.headers_mut();
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    h.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    h.insert(header::X_FRAME_OPTIONS, HeaderValue::from_static("DENY"));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    r
}

async fn page() -> Html<&'static str> {
    Html(PAGE)
}

async fn script() -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        SCRIPT,
    )
}

fn js(text: &'static str) -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
        text,
    )
}

async fn style() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "text/css; charset=utf-8")], STYLE)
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
    let action: String = action.chars().take(40).collect();
    s.hub.publish(
        ViewMsg::Control {
            action: action.clone(),
            ok: false,
            detail: why.clone(),
        },
        s.started.elapsed(),
    );
    (code, Json(json!({"ok": false, "error": why}))).into_response()
}

/// What a control request's body says.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Press {
    /// The run the page shows (null: none yet).
    run: Option<String>,
}

/// Why a request is not from this view's own page (a cross-site request), if it is not.
fn cross_site(headers: &HeaderMap) -> Option<String> {
    let get = |h: &str| headers.get(h).and_then(|v| v.to_str().ok());
    if let Some(site) = get("sec-fetch-site") {
        if site != "same-origin" {
            return Some(format!(
                "refused: a {site} request (Sec-Fetch-Site): only this view's own page may \
                 press its buttons"
            ));
        }
    }
    if let Some(origin) = get("origin") {
        let own = get("host").map(|h| format!("http://{h}"));
        if Some(origin) != own.as_deref() {
            let shown: String = origin.chars().take(80).collect();
            return Some(format!(
                "refused: a request from origin {shown:?}: only this view's own page may press \
                 its buttons"
            ));
        }
    }
    None
}

async fn control(
    State(s): State<ViewState>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    headers: HeaderMap,
    Path(action): Path<String>,
    body: Bytes,
) -> Response {
    let (session, by, token, control_key) = match &s.control {
        Control::Off(why) => return refuse(&s, StatusCode::FORBIDDEN, &action, why.clone()),
        Control::On {
            session,
            by,
            token,
            control_key,
        } => (session, by, token, control_key),
    };
    if let Some(why) = cross_site(&headers) {
        return refuse(&s, StatusCode::FORBIDDEN, &action, why);
    }
    let json_body = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if !json_body {
        return refuse(
            &s,
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            &action,
            "refused: a control request has a JSON body (Content-Type: application/json)".into(),
        );
    }
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    if !given.is_some_and(|g| token.matches(g)) {
        return refuse(
            &s,
            StatusCode::UNAUTHORIZED,
            &action,
            format!(
                "refused: control from {peer} needs the view's token (open the address the view \
                 printed when it started)"
            ),
        );
    }
    let press: Press = match serde_json::from_slice(&body) {
        Ok(p) => p,
        Err(e) => {
            return refuse(
                &s,
                StatusCode::BAD_REQUEST,
                &action,
                format!("refused: the body is not {{\"run\": …}}: {e}"),
            )
        }
    };
    let run = s.hub.run();
    if press.run != run {
        let shown = |r: &Option<String>| {
            r.as_deref()
                .map(|r| format!("`{}`", r.chars().take(80).collect::<String>()))
                .unwrap_or_else(|| "none".into())
        };
        return refuse(
            &s,
            StatusCode::CONFLICT,
            &action,
            format!(
                "refused: the request is for run {}, this view shows run {}",
                shown(&press.run),
                shown(&run)
            ),
        );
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
            let Some(run) = run else {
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
            let c = RunControl::new(
                &run,
                a,
                Some(format!("{action} pressed on the live view")),
                Some(who.clone()),
                hand_agent::agent::clock_s(),
                control_key.as_ref().map(Secret::expose),
            );
            (protocol::run_control(&run, a), protocol::encode(&c))
        }
        other => {
            return refuse(
                &s,
                StatusCode::NOT_FOUND,
                other,
                format!(
                    "no such control {:?} (pause, resume, abort, estop)",
                    other.chars().take(40).collect::<String>()
                ),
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

    const BOUND: ([u8; 4], u16) = ([127, 0, 0, 1], 8088);

    fn state(control: Control) -> ViewState {
        ViewState {
            hub: Arc::new(Hub::default()),
            control,
            travel: BTreeMap::new(),
            title: "t".into(),
            started: Instant::now(),
            hosts: Arc::new(allowed_hosts(SocketAddr::from(BOUND), &[])),
        }
    }

    /// One request as a browser or a script would send it.
    struct Req<'a> {
        from: [u8; 4],
        method: &'a str,
        path: String,
        host: String,
        headers: Vec<(&'a str, String)>,
        body: &'a str,
    }

    impl<'a> Req<'a> {
        /// The view's own page pressing `action` for `run`, with `token`.
        fn press(action: &str, token: Option<&str>, run: Option<&str>) -> Req<'a> {
            let mut headers = vec![
                ("origin", "http://127.0.0.1:8088".to_string()),
                ("sec-fetch-site", "same-origin".to_string()),
                ("content-type", "application/json".to_string()),
            ];
            if let Some(t) = token {
                headers.push(("authorization", format!("Bearer {t}")));
            }
            let body = match run {
                Some(r) => Box::leak(format!("{{\"run\":\"{r}\"}}").into_boxed_str()),
                None => "{\"run\":null}",
            };
            Req {
                from: [127, 0, 0, 1],
                method: "POST",
                path: format!("/api/control/{action}"),
                host: "127.0.0.1:8088".into(),
                headers,
                body,
            }
        }
        fn get(path: &str, host: &'a str) -> Req<'a> {
            Req {
                from: [127, 0, 0, 1],
                method: "GET",
                path: path.into(),
                host: host.into(),
                headers: vec![],
                body: "",
            }
        }
        fn with(mut self, h: &'a str, v: &str) -> Self {
            if h == "host" {
                self.host = v.to_string();
                return self;
            }
            self.headers.retain(|(k, _)| *k != h);
            self.headers.push((h, v.to_string()));
            self
        }
        fn without(mut self, h: &str) -> Self {
            self.headers.retain(|(k, _)| *k != h);
            self
        }
        async fn send(self, s: &ViewState) -> (u16, HeaderMap, serde_json::Value) {
            let app = router(s.clone()).layer(MockConnectInfo(SocketAddr::from((self.from, 4000))));
            let mut req = Request::builder()
                .method(self.method)
                .uri(&self.path)
                .header("host", &self.host);
            for (k, v) in &self.headers {
                req = req.header(*k, v);
            }
            let r = app
                .oneshot(req.body(Body::from(self.body.to_string())).unwrap())
                .await
                .unwrap();
            let (code, headers) = (r.status().as_u16(), r.headers().clone());
            let body = axum::body::to_bytes(r.into_body(), 1 << 16).await.unwrap();
            (
                code,
                headers,
                serde_json::from_slice(&body).unwrap_or_default(),
            )
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn only_the_views_own_page_with_its_token_can_press_a_button() {
        let off = state(Control::Off(crate::view::READ_ONLY.into()));
        let (code, _, body) = Req::press("estop", Some("t"), None).send(&off).await;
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
            token: Secret::new("secret"),
            control_key: None,
        });
        // Cross-site: another origin, or a browser that says so; a form post; no token (from
        // loopback too), a wrong one; a run the view does not show. Nothing is published.
        let attacks = [
            (
                Req::press("estop", Some("secret"), None).with("origin", "http://evil.example"),
                403,
            ),
            (
                Req::press("estop", Some("secret"), None).with("sec-fetch-site", "cross-site"),
                403,
            ),
            (
                Req::press("estop", Some("secret"), None).with("sec-fetch-site", "same-site"),
                403,
            ),
            (
                Req::press("estop", Some("secret"), None)
                    .with("content-type", "application/x-www-form-urlencoded"),
                415,
            ),
            (Req::press("estop", None, None), 401),
            (Req::press("estop", Some("guess"), None), 401),
            (Req::press("estop", Some("secret"), Some("other-run")), 409),
            (
                Req::press("estop", Some("secret"), None).with("host", "evil.example"),
                403,
            ),
        ];
        for (req, want) in attacks {
            let what = format!("{:?}", req.headers);
            let (code, h, body) = req.send(&on).await;
            assert_eq!(code, want, "{what}: {body}");
            assert!(
                !body.to_string().contains("secret\""),
                "the token never comes back"
            );
            assert_eq!(h.get("content-security-policy").unwrap(), CSP);
        }
        assert!(
            sub.try_recv().unwrap().is_none(),
            "no attack published anything"
        );
        // The view's own page, and a script with the token and no Origin (curl): obeyed.
        let (code, _, _) = Req::press("estop", Some("secret"), None).send(&on).await;
        assert_eq!(code, 200);
        let smp = sub.recv_async().await.unwrap();
        let e: EStop = protocol::decode(&smp.payload().to_bytes()).unwrap();
        assert!(e.by.unwrap().contains("127.0.0.1"));
        let curl = Req::press("estop", Some("secret"), None)
            .without("origin")
            .without("sec-fetch-site")
            .with("host", "localhost:8088");
        assert_eq!(curl.send(&on).await.0, 200);
        // Run control needs a run; unknown controls are named.
        assert_eq!(
            Req::press("pause", Some("secret"), None).send(&on).await.0,
            409
        );
        let (code, _, body) = Req::press("reboot", Some("secret"), None).send(&on).await;
        assert_eq!(code, 404);
        assert!(body["error"].as_str().unwrap().contains("reboot"));
        // Every refusal and every press is shown on the page (the Host refusal never reached
        // the view), and no note holds the token.
        let notes: Vec<_> = on
            .hub
            .snapshot()
            .into_iter()
            .filter(|m| matches!(m, ViewMsg::Control { .. }))
            .collect();
        assert_eq!(notes.len(), 11, "{notes:?}");
        assert!(!format!("{notes:?}").contains("secret"));
        z.close().await.unwrap();
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_foreign_host_gets_nothing_and_every_page_is_locked_down() {
        let s = state(Control::Off(crate::view::READ_ONLY.into()));
        for path in ["/", "/events", "/api/config", "/page.js"] {
            for host in ["evil.example", "evil.example:8088", "127.0.0.1:9999", ""] {
                let (code, h, _) = Req::get(path, host).send(&s).await;
                assert_eq!(code, 403, "{path} with Host {host:?}");
                assert_eq!(h.get("x-content-type-options").unwrap(), "nosniff");
            }
        }
        for host in ["127.0.0.1:8088", "localhost:8088", "[::1]:8088"] {
            let (code, h, body) = Req::get("/api/config", host).send(&s).await;
            assert_eq!(code, 200, "{host}");
            assert_eq!(body["title"], "t");
            assert_eq!(h.get("referrer-policy").unwrap(), "no-referrer");
            assert_eq!(h.get("content-security-policy").unwrap(), CSP);
        }
        let app = router(s.clone()).layer(MockConnectInfo(SocketAddr::from(([127, 0, 0, 1], 1))));
        let r = app
            .oneshot(
                Request::get("/")
                    .header("host", "localhost:8088")
                    .body(Body::empty())
                    .unwrap(),
            )
            .await
            .unwrap();
        let html = axum::body::to_bytes(r.into_body(), 1 << 20).await.unwrap();
        let html = String::from_utf8_lossy(&html);
        assert!(
            !html.contains("<script>") && !html.contains("<style>"),
            "nothing inline"
        );
        assert!(!SCRIPT.contains("innerHTML") && !SCRIPT.contains("insertAdjacentHTML"));
        // A view on all interfaces answers its port on localhost and the names it was given.
        let any = allowed_hosts(SocketAddr::from(([0, 0, 0, 0], 80)), &["bench-3".into()]);
        assert!(
            any.contains(&"localhost:80".to_string()) && any.contains(&"bench-3:80".to_string())
        );
        assert!(!any.iter().any(|h| h.starts_with("0.0.0.0")));
    }
}
