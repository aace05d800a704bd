//! The HTTP JSON API and the live page (axum). Routes:
//!
//! | method and path | what |
//! |---|---|
//! | `GET /` | the live page |
//! | `GET /api/jobs` | every job: its record and `progress` |
//! | `POST /api/jobs` | submit a study or tune file (the body, TOML): 201 and the job; 400 naming the key |
//! | `GET /api/jobs/{id}` | one job |
//! | `POST /api/jobs/{id}/cancel` | cancel it: 200 and the job; 409 if it had ended |
//! | `GET /api/jobs/{id}/summary` | a study's summary (per controller: runs, failures, medians), a tune's `tune.json` |
//! | `GET /api/jobs/{id}/report` | the job's HTML report, once done |
//! | `GET /api/jobs/{id}/log` | what its commands said (the last 64 KiB) |
//!
//! With a token, every request must carry it (`Authorization: Bearer <token>`, or
//! `?token=<token>` in a browser's address): else 401. Bodies above [`MAX_BODY_BYTES`]: 413.
//! Anything that is not a job id (digits only) is not found: 404.

use std::sync::Arc;

use axum::Router;
use axum::extract::{DefaultBodyLimit, Path, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::{Next, from_fn_with_state};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use serde_json::{Value, json};

use super::queue::{CancelRefused, Job, Kind, parse_job_id};
use super::{Server, live, submission, worker};

/// The largest request body accepted (a study or tune file), bytes.
pub const MAX_BODY_BYTES: usize = 1 << 20;

/// The live page (`GET /`).
const PAGE: &str = include_str!("page.html");

type Shared = Arc<Server>;

/// The routes, behind the token check and the body limit.
pub fn router(server: Shared) -> Router {
    Router::new()
        .route("/", get(|| async { Html(PAGE) }))
        .route("/api/jobs", get(list).post(submit))
        .route("/api/jobs/{id}", get(show))
        .route("/api/jobs/{id}/cancel", post(cancel))
        .route("/api/jobs/{id}/summary", get(summary))
        .route("/api/jobs/{id}/report", get(report))
        .route("/api/jobs/{id}/log", get(log))
        .fallback(|| async { error(StatusCode::NOT_FOUND, "no such route") })
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(from_fn_with_state(server.clone(), check_token))
        .with_state(server)
}

/// A JSON error: `{"error": message}` with `status`.
fn error(status: StatusCode, message: impl Into<String>) -> Response {
    (status, axum::Json(json!({ "error": message.into() }))).into_response()
}

fn json_response(status: StatusCode, value: Value) -> Response {
    (status, axum::Json(value)).into_response()
}

/// Refuse a request without the server's token (when it has one).
async fn check_token(State(s): State<Shared>, req: Request, next: Next) -> Response {
    if let Some(token) = &s.token {
        let bearer = req.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok());
        let bearer = bearer.and_then(|v| v.strip_prefix("Bearer "));
        let query = req.uri().query().and_then(|q| q.split('&').find_map(|kv| kv.strip_prefix("token=")));
        if !bearer.or(query).is_some_and(|given| same_secret(given.as_bytes(), token.as_bytes())) {
            return error(
                StatusCode::UNAUTHORIZED,
                "this server needs its token: `Authorization: Bearer <token>` (or `?token=<token>` in the page's address)",
            );
        }
    }
    next.run(req).await
}

/// Equality of two secrets in a time that does not depend on where they differ.
fn same_secret(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// A job with its live state, as the API shows it.
fn job_view(s: &Server, job: &Job) -> Value {
    let mut v = serde_json::to_value(job).expect("a job serializes");
    v["progress"] = s.live(job.seq()).map_or(Value::Null, |l| serde_json::to_value(l).expect("serializes"));
    v
}

/// The job a path names, or 404.
fn find(s: &Server, id: &str) -> Result<(u64, Job), Response> {
    let not_found = || error(StatusCode::NOT_FOUND, format!("no job {id:?}"));
    let seq = parse_job_id(id).ok_or_else(not_found)?;
    s.queue.get(seq).map(|j| (seq, j)).ok_or_else(not_found)
}

async fn list(State(s): State<Shared>) -> Response {
    let jobs: Vec<Value> = s.queue.list().iter().map(|j| job_view(&s, j)).collect();
    json_response(StatusCode::OK, Value::Array(jobs))
}

async fn show(State(s): State<Shared>, Path(id): Path<String>) -> Response {
    match find(&s, &id) {
        Ok((_, job)) => json_response(StatusCode::OK, job_view(&s, &job)),
        Err(r) => r,
    }
}

/// Validate the body exactly as `run` or `tune` would, then queue it.
async fn submit(State(s): State<Shared>, body: String) -> Response {
    let checked = tokio::task::spawn_blocking(move || submission::check(&body).map(|c| (c, body))).await;
    match checked {
        Ok(Ok((c, body))) => match s.queue.submit(c.kind, &c.name, &body) {
            Ok(job) => json_response(StatusCode::CREATED, job_view(&s, &job)),
            Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
        },
        Ok(Err(refused)) => {
            json_response(StatusCode::BAD_REQUEST, json!({"error": refused.message, "key": refused.key}))
        }
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, format!("validation failed: {e}")),
    }
}

async fn cancel(State(s): State<Shared>, Path(id): Path<String>) -> Response {
    let (seq, _) = match find(&s, &id) {
        Ok(f) => f,
        Err(r) => return r,
    };
    match s.queue.cancel(seq) {
        Ok(Ok(job)) => json_response(StatusCode::OK, job_view(&s, &job)),
        Ok(Err(CancelRefused::Ended(state))) => {
            error(StatusCode::CONFLICT, format!("job {id} has ended ({})", state.word()))
        }
        Ok(Err(CancelRefused::Unknown)) => error(StatusCode::NOT_FOUND, format!("no job {id:?}")),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    }
}

async fn summary(State(s): State<Shared>, Path(id): Path<String>) -> Response {
    let (_, job) = match find(&s, &id) {
        Ok(f) => f,
        Err(r) => return r,
    };
    let dir = s.queue.job_dir(&job.id);
    let found = tokio::task::spawn_blocking(move || match job.kind {
        Kind::Run => live::summary_of(&dir),
        Kind::Tune => std::fs::read_to_string(dir.join("tune.json")).ok().and_then(|t| serde_json::from_str(&t).ok()),
    })
    .await
    .ok()
    .flatten();
    found.map_or_else(
        || error(StatusCode::NOT_FOUND, format!("job {id} has no summary yet")),
        |v| json_response(StatusCode::OK, v),
    )
}

async fn report(State(s): State<Shared>, Path(id): Path<String>) -> Response {
    let (_, job) = match find(&s, &id) {
        Ok(f) => f,
        Err(r) => return r,
    };
    let path = s.queue.job_dir(&job.id).join("report").join("report.html");
    match tokio::task::spawn_blocking(move || std::fs::read_to_string(path)).await {
        Ok(Ok(html)) => Html(html).into_response(),
        _ => error(StatusCode::NOT_FOUND, format!("job {id} has no report yet (it is written when the job is done)")),
    }
}

async fn log(State(s): State<Shared>, Path(id): Path<String>) -> Response {
    let (_, job) = match find(&s, &id) {
        Ok(f) => f,
        Err(r) => return r,
    };
    let path = s.queue.log_path(&job.id);
    let text = tokio::task::spawn_blocking(move || worker::tail(&path)).await.unwrap_or_default();
    let mut r = text.into_response();
    r.headers_mut().insert(header::CONTENT_TYPE, HeaderValue::from_static("text/plain; charset=utf-8"));
    r
}
