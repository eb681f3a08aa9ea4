//! The HTTP/JSON API and the operator console, on axum.
//!
//! This is the only async code in the daemon: handlers read the shared [`Daemon`] and
//! hand anything that touches the disk to a blocking thread. Every error leaves as
//! `{"error": "..."}` (a middleware rewrites axum's own plain-text rejections too), every
//! body is JSON and capped at [`MAX_BODY`], every request passes the Host and Origin
//! rules of [`guard`], and when a token is configured every `/api` request must carry it
//! (`Authorization: Bearer ...`, the scheme in any case, or `?token=` for `<img>` and
//! `EventSource`, which cannot set headers).

use std::collections::VecDeque;
use std::convert::Infallible;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use axum::body::{Body, Bytes};
use axum::extract::{DefaultBodyLimit, FromRequest, Path, Query, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use futures_util::stream::Stream;
use serde::de::DeserializeOwned;
use serde::Deserialize;
use serde_json::{json, Value};

use super::guard::{self, Guard};
use super::names;
use super::refusal::Refusal;
use super::state::{CreateReplay, CreateSession, Daemon};
use crate::render;

/// Largest request body: requests are small JSON objects.
pub const MAX_BODY: usize = 64 * 1024;
/// Longest a `wait` request may hold the connection.
pub const MAX_WAIT_S: u64 = 600;

const CONSOLE_HTML: &str = include_str!("console/console.html");
const CONSOLE_JS: &str = include_str!("console/console.js");
const CONSOLE_CSS: &str = include_str!("console/console.css");

/// An error response: a status and one line for the operator.
#[derive(Debug)]
pub struct ApiError(pub StatusCode, pub String);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, Json(json!({"error": self.1}))).into_response()
    }
}

impl From<Refusal> for ApiError {
    fn from(r: Refusal) -> Self {
        let status = match &r {
            Refusal::BadRequest(_) => StatusCode::BAD_REQUEST,
            Refusal::NotFound(_) => StatusCode::NOT_FOUND,
            Refusal::Conflict(_) => StatusCode::CONFLICT,
            Refusal::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            Refusal::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        Self(status, r.message().to_string())
    }
}

type ApiResult<T = Json<Value>> = Result<T, ApiError>;

/// A JSON body: size-capped, and malformed input is a 400 with the parser's reason.
pub struct JsonBody<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for JsonBody<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        if !guard::is_json(req.headers()) {
            return Err(guard::not_json(req.headers()));
        }
        let bytes = Bytes::from_request(req, state).await.map_err(|r| match r.status() {
            StatusCode::PAYLOAD_TOO_LARGE => too_large(),
            status => ApiError(status, r.body_text()),
        })?;
        serde_json::from_slice(&bytes)
            .map(JsonBody)
            .map_err(|e| ApiError(StatusCode::BAD_REQUEST, format!("malformed request: {e}")))
    }
}

/// The 413 refusal, naming the limit.
fn too_large() -> ApiError {
    ApiError(
        StatusCode::PAYLOAD_TOO_LARGE,
        format!("request body too large: the limit is {MAX_BODY} bytes"),
    )
}

/// Run blocking work (disk) off the async threads.
async fn blocking<T: Send + 'static>(f: impl FnOnce() -> Result<T, Refusal> + Send + 'static) -> ApiResult<T> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ApiError(StatusCode::INTERNAL_SERVER_ERROR, format!("worker failed: {e}")))?
        .map_err(ApiError::from)
}

/// The whole HTTP surface, behind the request rules of `guard`.
pub fn router(d: Arc<Daemon>, guard: Guard) -> Router {
    let api = Router::new()
        .route("/health", get(health))
        .route("/devices", get(devices))
        .route("/styles", get(styles))
        .route("/sessions", get(list).post(create))
        .route("/sessions/{name}", get(session))
        .route("/sessions/{name}/cancel", post(cancel))
        .route("/sessions/{name}/resume", post(resume))
        .route("/sessions/{name}/wait", get(wait))
        .route("/sessions/{name}/frame.png", get(frame_png))
        .route("/sessions/{name}/preview.png", get(preview_png))
        .route("/sessions/{name}/files", get(files))
        .route("/sessions/{name}/files/{*path}", get(file))
        .route("/replays", post(replay))
        .route("/events", get(events))
        .layer(middleware::from_fn_with_state(d.clone(), auth));
    Router::new()
        .route("/", get(console))
        .route(
            "/console.js",
            get(|| async { asset("text/javascript; charset=utf-8", CONSOLE_JS) }),
        )
        .route(
            "/console.css",
            get(|| async { asset("text/css; charset=utf-8", CONSOLE_CSS) }),
        )
        .nest("/api", api)
        .fallback(|| async { ApiError(StatusCode::NOT_FOUND, "no such endpoint".into()) })
        .layer(middleware::from_fn_with_state(Arc::new(guard), guard::check))
        .layer(middleware::from_fn(json_errors))
        .layer(DefaultBodyLimit::max(MAX_BODY))
        .with_state(d)
}

fn asset(mime: &'static str, body: &'static str) -> Response {
    (
        [(header::CONTENT_TYPE, mime), (header::CACHE_CONTROL, "no-cache")],
        body,
    )
        .into_response()
}

async fn console() -> Response {
    let mut r = asset("text/html; charset=utf-8", CONSOLE_HTML);
    r.headers_mut().insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static("default-src 'self'; img-src 'self' data: blob:; object-src 'none'; base-uri 'none'"),
    );
    r
}

/// Constant-time comparison, so the token cannot be guessed byte by byte from timings.
fn same_token(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

async fn auth(State(d): State<Arc<Daemon>>, req: Request, next: Next) -> Response {
    if let Some(token) = &d.config.token {
        let bearer = req
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| {
                let (scheme, token) = v.trim().split_once(' ')?;
                scheme.eq_ignore_ascii_case("bearer").then(|| token.trim().to_string())
            });
        let query = req
            .uri()
            .query()
            .and_then(|q| q.split('&').find_map(|kv| kv.strip_prefix("token=")))
            .map(str::to_string);
        let ok = [bearer, query]
            .iter()
            .flatten()
            .any(|t| same_token(t.as_bytes(), token.as_bytes()));
        if !ok {
            let mut r = ApiError(StatusCode::UNAUTHORIZED, "missing or wrong API token".into()).into_response();
            r.headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            return r;
        }
    }
    next.run(req).await
}

/// Rewrite every non-JSON error (axum's rejections, 405, 413, ...) as `{"error": ...}`.
async fn json_errors(req: Request, next: Next) -> Response {
    let res = next.run(req).await;
    let status = res.status();
    let is_json = res
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return res;
    }
    let (mut parts, body) = res.into_parts();
    let bytes = axum::body::to_bytes(body, MAX_BODY).await.unwrap_or_default();
    let text = String::from_utf8_lossy(&bytes).trim().to_string();
    let msg = if status == StatusCode::PAYLOAD_TOO_LARGE {
        too_large().1
    } else if text.is_empty() {
        status.canonical_reason().unwrap_or("error").to_lowercase()
    } else {
        text
    };
    let body = serde_json::to_vec(&json!({"error": msg})).unwrap_or_default();
    parts.headers.remove(header::CONTENT_LENGTH);
    parts
        .headers
        .insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    Response::from_parts(parts, Body::from(body))
}

async fn health(State(d): State<Arc<Daemon>>) -> ApiResult {
    blocking(move || Ok(Json(d.health()))).await
}

async fn devices(State(d): State<Arc<Daemon>>) -> ApiResult {
    Ok(Json(serde_json::to_value(&d.devices).unwrap_or(Value::Null)))
}

async fn styles(State(d): State<Arc<Daemon>>) -> ApiResult {
    Ok(Json(json!({
        "styles": render::STYLES,
        "default": d.config.session_defaults.styles,
    })))
}

async fn list(State(d): State<Arc<Daemon>>) -> ApiResult {
    Ok(Json(d.list()))
}

async fn create(State(d): State<Arc<Daemon>>, JsonBody(req): JsonBody<CreateSession>) -> ApiResult<Response> {
    let v = blocking(move || d.create(req)).await?;
    Ok((StatusCode::CREATED, Json(v)).into_response())
}

async fn replay(State(d): State<Arc<Daemon>>, JsonBody(req): JsonBody<CreateReplay>) -> ApiResult<Response> {
    let v = blocking(move || d.replay(req)).await?;
    Ok((StatusCode::CREATED, Json(v)).into_response())
}

async fn session(State(d): State<Arc<Daemon>>, Path(name): Path<String>) -> ApiResult {
    Ok(Json(d.get(&name)?))
}

async fn cancel(State(d): State<Arc<Daemon>>, Path(name): Path<String>) -> ApiResult {
    blocking(move || d.cancel(&name)).await.map(Json)
}

async fn resume(State(d): State<Arc<Daemon>>, Path(name): Path<String>) -> ApiResult<Response> {
    let v = blocking(move || d.resume(&name)).await?;
    Ok((StatusCode::ACCEPTED, Json(v)).into_response())
}

fn png(bytes: Arc<Vec<u8>>) -> Response {
    (
        [(header::CONTENT_TYPE, "image/png"), (header::CACHE_CONTROL, "no-store")],
        bytes.as_ref().clone(),
    )
        .into_response()
}

async fn frame_png(State(d): State<Arc<Daemon>>, Path(name): Path<String>) -> ApiResult<Response> {
    Ok(png(d.frame_png(&name)?))
}

async fn preview_png(State(d): State<Arc<Daemon>>, Path(name): Path<String>) -> ApiResult<Response> {
    Ok(png(d.preview_png(&name)?))
}

/// Every file of a session folder (hidden ones left out), at most three levels deep.
fn list_files(dir: &std::path::Path) -> Vec<Value> {
    fn walk(base: &std::path::Path, rel: PathBuf, depth: usize, out: &mut Vec<Value>) {
        let Ok(rd) = std::fs::read_dir(base.join(&rel)) else {
            return;
        };
        let mut entries: Vec<_> = rd.flatten().collect();
        entries.sort_by_key(|e| e.file_name());
        for e in entries {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') {
                continue;
            }
            let Ok(ft) = e.file_type() else { continue };
            let r = rel.join(&name);
            if ft.is_dir() && depth < 3 {
                walk(base, r, depth + 1, out);
            } else if ft.is_file() {
                let bytes = e.metadata().map(|m| m.len()).unwrap_or(0);
                out.push(json!({"path": r.to_string_lossy(), "bytes": bytes}));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, PathBuf::new(), 1, &mut out);
    out
}

async fn files(State(d): State<Arc<Daemon>>, Path(name): Path<String>) -> ApiResult {
    blocking(move || {
        d.get(&name)?;
        Ok(Json(Value::Array(list_files(&d.session_dir(&name)))))
    })
    .await
}

fn content_type(path: &std::path::Path) -> &'static str {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("png") => "image/png",
        Some("json") => "application/json",
        Some("jsonl") => "application/x-ndjson",
        Some("lp") | Some("txt") => "text/plain; charset=utf-8",
        _ => "application/octet-stream",
    }
}

async fn file(State(d): State<Arc<Daemon>>, Path((name, path)): Path<(String, String)>) -> ApiResult<Response> {
    let (real, bytes) = blocking(move || {
        d.get(&name)?;
        let rel = names::relative_path(&path)?;
        let base = d.session_dir(&name);
        let real = names::resolve_existing(&base, &rel)
            .map_err(|_| Refusal::NotFound(format!("session {name} has no file {path:?}")))?;
        if !real.is_file() {
            return Err(Refusal::NotFound(format!("{path:?} is not a file")));
        }
        let bytes = std::fs::read(&real).map_err(|e| Refusal::Internal(format!("cannot read {path:?}: {e}")))?;
        Ok((real, bytes))
    })
    .await?;
    Ok((
        [
            (header::CONTENT_TYPE, content_type(&real)),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        bytes,
    )
        .into_response())
}

#[derive(Debug, Deserialize)]
struct WaitQuery {
    #[serde(default)]
    timeout_s: Option<u64>,
    /// When the session is done, answer with this file of it instead of its JSON.
    #[serde(default)]
    file: Option<String>,
    #[serde(default)]
    #[allow(dead_code)]
    token: Option<String>,
}

/// Hold the request until the session has stopped (done, failed or cancelled), or the
/// timeout passes; the session need not exist yet. Scripts use it instead of polling;
/// the console's autostart mode uses it with `file=` so the page finishes loading with
/// the results in it.
async fn wait(
    State(d): State<Arc<Daemon>>,
    Path(name): Path<String>,
    Query(q): Query<WaitQuery>,
) -> ApiResult<Response> {
    names::session_name(&name).map_err(Refusal::from)?;
    let timeout = Duration::from_secs(q.timeout_s.unwrap_or(120).min(MAX_WAIT_S));
    let deadline = tokio::time::Instant::now() + timeout;
    let mut rx = d.events.subscribe();
    loop {
        rx.borrow_and_update();
        match d.state_of(&name) {
            Some(s) if !s.is_active() => break,
            _ if d.is_shutting_down() => break,
            _ => {}
        }
        if tokio::time::timeout_at(deadline, rx.changed()).await.is_err() {
            break;
        }
    }
    let view = d.get(&name)?;
    match q.file {
        Some(f) if view["state"] == "done" => file(State(d), Path((name, f))).await,
        Some(_) => Err(ApiError(
            StatusCode::CONFLICT,
            format!("session {name} is {}, not done", view["state"].as_str().unwrap_or("?")),
        )),
        None => Ok(Json(view).into_response()),
    }
}

#[derive(Debug, Deserialize)]
struct EventsQuery {
    /// Only this session's events.
    #[serde(default)]
    session: Option<String>,
    /// Start after this sequence number (as `Last-Event-ID` does).
    #[serde(default)]
    since: Option<u64>,
    #[serde(default)]
    #[allow(dead_code)]
    token: Option<String>,
}

async fn events(
    State(d): State<Arc<Daemon>>,
    headers: HeaderMap,
    Query(q): Query<EventsQuery>,
) -> ApiResult<Sse<impl Stream<Item = Result<SseEvent, Infallible>>>> {
    if let Some(s) = &q.session {
        names::session_name(s).map_err(Refusal::from)?;
    }
    let start = headers
        .get("last-event-id")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse().ok())
        .or(q.since)
        .unwrap_or_else(|| d.events.latest());
    let rx = d.events.subscribe();
    let state = (d, rx, start, VecDeque::<SseEvent>::new(), q.session);
    let stream = futures_util::stream::unfold(state, |(d, mut rx, mut last, mut pending, filter)| async move {
        loop {
            if let Some(ev) = pending.pop_front() {
                return Some((Ok(ev), (d, rx, last, pending, filter)));
            }
            if d.is_shutting_down() {
                return None;
            }
            rx.borrow_and_update();
            let (evs, lagged) = d.events.since(last);
            if lagged {
                pending.push_back(SseEvent::default().event("lagged").data("{}"));
            }
            if let Some(e) = evs.last() {
                last = e.seq;
            }
            for e in evs {
                if filter.as_ref().is_some_and(|f| *f != e.session) {
                    continue;
                }
                let data = serde_json::to_string(&json!({"session": e.session, "data": e.data})).unwrap_or_default();
                pending.push_back(SseEvent::default().id(e.seq.to_string()).event(e.kind).data(data));
            }
            if pending.is_empty() && rx.changed().await.is_err() {
                return None;
            }
        }
    });
    Ok(Sse::new(stream).keep_alive(KeepAlive::default()))
}
