//! The routes: the page, the gallery, check, runs and their event streams.

use super::frames::{Arrays, Encoding};
use super::request::RunRequest;
use super::runs::{App, Handle, Message, Refusal};
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, Path, State};
use axum::http::{header, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde_json::json;
use std::convert::Infallible;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

type Shared = State<Arc<App>>;

/// How long a run's events wait for a client before the run is cancelled.
const UNCLAIMED: Duration = Duration::from_secs(30);

impl IntoResponse for Refusal {
    fn into_response(self) -> Response {
        let status = StatusCode::from_u16(self.status).unwrap_or(StatusCode::BAD_REQUEST);
        (status, Json(json!({"error": self.error, "key": self.key}))).into_response()
    }
}

pub fn router(app: Arc<App>) -> Router {
    Router::new()
        .route("/", get(|| async { super::assets::page("index.html") }))
        .route(
            "/assets/{*file}",
            get(|Path(f): Path<String>| async move { super::assets::page(&f) }),
        )
        .route("/api/problems", get(problems))
        .route("/api/problems/{name}", get(problem))
        .route("/api/check", post(check))
        .route("/api/runs", post(create))
        .route("/api/runs/{id}", axum::routing::delete(cancel))
        .route("/api/runs/{id}/events", get(events))
        .route("/api/runs/{id}/pause", post(pause))
        .route("/api/runs/{id}/resume", post(resume))
        .fallback(|| async { Refusal::new(404, "no such page or API route") })
        .layer(DefaultBodyLimit::max(super::MAX_BODY))
        .with_state(app)
}

async fn problems(State(app): Shared) -> impl IntoResponse {
    Json(app.gallery.list())
}

async fn problem(State(app): Shared, Path(name): Path<String>) -> Response {
    match app.gallery.text(&name) {
        Some(Ok(text)) => ([(header::CONTENT_TYPE, "text/plain; charset=utf-8")], text).into_response(),
        Some(Err(e)) => Refusal::new(500, format!("{name}: {e}")).into_response(),
        None => Refusal::new(
            404,
            format!("{name}: no served problem file has this name (GET /api/problems lists them)"),
        )
        .into_response(),
    }
}

/// Run `f` on the blocking pool (loading compiles expressions; `--tol` solves pilots).
async fn blocking<T: Send + 'static>(f: impl FnOnce() -> Result<T, Refusal> + Send + 'static) -> Result<T, Refusal> {
    tokio::task::spawn_blocking(f)
        .await
        .unwrap_or_else(|e| Err(Refusal::new(500, format!("the request's worker failed: {e}"))))
}

async fn check(State(app): Shared, body: Bytes) -> Response {
    let r = match RunRequest::parse(&body) {
        Ok(r) => r,
        Err(e) => return Refusal::new(400, e).into_response(),
    };
    match blocking(move || app.check(&r)).await {
        Ok(v) => Json(v).into_response(),
        Err(e) => e.into_response(),
    }
}

async fn create(State(app): Shared, body: Bytes) -> Response {
    let r = match RunRequest::parse(&body) {
        Ok(r) => r,
        Err(e) => return Refusal::new(400, e).into_response(),
    };
    let a = app.clone();
    match blocking(move || a.start(r)).await {
        Ok((id, dim)) => {
            // Nobody reading the events within UNCLAIMED: the run is cancelled and forgotten.
            let a = app.clone();
            tokio::spawn(async move {
                tokio::time::sleep(UNCLAIMED).await;
                if let Some(h) = a.get(id) {
                    if h.events.lock().unwrap_or_else(|e| e.into_inner()).is_some() {
                        h.control.stop();
                        a.remove(id);
                    }
                }
            });
            (StatusCode::CREATED, Json(json!({"id": id, "dim": dim}))).into_response()
        }
        Err(e) => e.into_response(),
    }
}

fn run_id(id: &str) -> Result<u64, Refusal> {
    id.parse().map_err(|_| {
        Refusal::new(
            404,
            format!("run {id}: no such run (ids are the numbers POST /api/runs returns)"),
        )
    })
}

fn handle(app: &App, id: &str) -> Result<(u64, Arc<Handle>), Refusal> {
    let n = run_id(id)?;
    app.get(n).map(|h| (n, h)).ok_or_else(|| {
        Refusal::new(
            404,
            format!("run {id}: no such run, or it has ended and its events were read"),
        )
    })
}

async fn cancel(State(app): Shared, Path(id): Path<String>) -> Response {
    match handle(&app, &id) {
        Ok((n, h)) => {
            h.control.stop();
            (StatusCode::ACCEPTED, Json(json!({"id": n, "cancelling": true}))).into_response()
        }
        Err(e) => e.into_response(),
    }
}

async fn pause(State(app): Shared, Path(id): Path<String>) -> Response {
    set_paused(&app, &id, true)
}

async fn resume(State(app): Shared, Path(id): Path<String>) -> Response {
    set_paused(&app, &id, false)
}

fn set_paused(app: &App, id: &str, on: bool) -> Response {
    match handle(app, id) {
        Ok((n, h)) => {
            h.control.set_paused(on);
            Json(json!({"id": n, "paused": on})).into_response()
        }
        Err(e) => e.into_response(),
    }
}

/// Ends with the stream: a client gone before the final event cancels its run; the run is
/// forgotten either way.
struct Subscription {
    app: Arc<App>,
    id: u64,
    handle: Arc<Handle>,
}

impl Drop for Subscription {
    fn drop(&mut self) {
        if !self.handle.finished.load(Ordering::SeqCst) {
            self.handle.control.stop();
        }
        self.app.remove(self.id);
    }
}

async fn events(
    State(app): Shared,
    Path(id): Path<String>,
    axum::extract::Query(query): axum::extract::Query<std::collections::HashMap<String, String>>,
) -> Response {
    let encoding = match query.get("encoding").map(|e| Encoding::by_name(e).ok_or(e)) {
        None => Encoding::Json,
        Some(Ok(e)) => e,
        Some(Err(e)) => {
            return Refusal::new(400, format!("encoding={e}: expected json or base64")).into_response();
        }
    };
    let arrays = match query.get("arrays").map(|a| Arrays::parse(a)) {
        None => Arrays::default(),
        Some(Ok(a)) => a,
        Some(Err(e)) => return Refusal::new(400, e).into_response(),
    };
    let (n, h) = match handle(&app, &id) {
        Ok(x) => x,
        Err(e) => return e.into_response(),
    };
    let Some(rx) = h.events.lock().unwrap_or_else(|e| e.into_inner()).take() else {
        return Refusal::new(409, format!("run {id}: its events are being read by another client")).into_response();
    };
    let sub = Subscription { app, id: n, handle: h };
    let stream = futures_util::stream::unfold((rx, sub, false), move |(mut rx, sub, ended)| async move {
        if ended {
            return None;
        }
        let (name, data): Message = rx.recv().await?;
        let last = matches!(name, "done" | "failed" | "cancelled");
        let event = Event::default().event(name).data(data.to_json(encoding, arrays));
        Some((Ok::<Event, Infallible>(event), (rx, sub, last)))
    });
    Sse::new(stream)
        // Comments every second: a client that has gone away is noticed when a write fails,
        // even while the run is paused.
        .keep_alive(KeepAlive::new().interval(Duration::from_secs(1)))
        .into_response()
}
