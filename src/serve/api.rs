//! The HTTP JSON API and the live page (axum). Routes:
//!
//! | method and path | what |
//! |---|---|
//! | `GET /` | the live page |
//! | `GET /api/health` | 200 while every worker runs; 503 and why once one stopped |
//! | `GET /api/jobs` | every job: its record and `progress` |
//! | `POST /api/jobs` | submit a study or tune file (the body, TOML): 201 and the job; 400 naming the key; 503 once a worker stopped |
//! | `GET /api/jobs/{id}` | one job |
//! | `POST /api/jobs/{id}/cancel` | cancel it: 200 and the job; 409 if it had ended |
//! | `GET /api/jobs/{id}/summary` | a study's summary (per controller: runs, failures, medians), a tune's `tune.json` |
//! | `GET /api/jobs/{id}/report` | the job's HTML report, once done |
//! | `GET /api/jobs/{id}/log` | what its commands said (the last 64 KiB) |
//!
//! Every request passes [`origin::check_site`] (`Host`, `Origin`: else 403); with a
//! token, it must carry it (`Authorization: Bearer <token>`, or `?token=<token>` in a
//! browser's address): else 401; a POST must say a JSON or TOML content type
//! ([`origin::check_content_type`]): else 415. Bodies above [`MAX_BODY_BYTES`]: 413; not
//! UTF-8: 400; not sent within the client timeout: 408. Anything that is not a job id
//! (digits only) is not found: 404. Every error, those axum makes itself included (405, a
//! path that is not UTF-8), is `{"error": message}`.

use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::{DefaultBodyLimit, FromRequest, Path, Request, State};
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::{Next, from_fn, from_fn_with_state, map_response};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use serde_json::{Value, json};

use super::queue::{CancelRefused, Job, Kind, parse_job_id};
use super::{Server, live, origin, submission, worker};

/// The largest request body accepted (a study or tune file), bytes.
pub const MAX_BODY_BYTES: usize = 1 << 20;

/// The longest a submission's validation may take (a waiting one included), s: past it the
/// submission is refused (503) and the API goes on; the validation, off the runtime, ends
/// in its own time.
pub const VALIDATION_TIMEOUT: Duration = Duration::from_secs(30);

/// Submissions validated at once: validations that never end (a file that blocks) hold no
/// more threads than this.
pub const VALIDATIONS_AT_ONCE: usize = 4;

/// The live page (`GET /`).
const PAGE: &str = include_str!("page.html");

type Shared = Arc<Server>;

/// The routes, behind the token check and the body limit.
pub fn router(server: Shared) -> Router {
    Router::new()
        .route("/", get(|| async { Html(PAGE) }))
        .route("/api/health", get(health))
        .route("/api/jobs", get(list).post(submit))
        .route("/api/jobs/{id}", get(show))
        .route("/api/jobs/{id}/cancel", post(cancel))
        .route("/api/jobs/{id}/summary", get(summary))
        .route("/api/jobs/{id}/report", get(report))
        .route("/api/jobs/{id}/log", get(log))
        .fallback(|| async { error(StatusCode::NOT_FOUND, "no such route") })
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(from_fn(check_content_type))
        .layer(from_fn_with_state(server.clone(), check_token))
        .layer(from_fn_with_state(server.clone(), check_site))
        .layer(map_response(json_errors))
        .with_state(server)
}

/// A JSON error: `{"error": message}` with `status`.
fn error(status: StatusCode, message: impl Into<String>) -> Response {
    (status, axum::Json(json!({ "error": message.into() }))).into_response()
}

fn json_response(status: StatusCode, value: Value) -> Response {
    (status, axum::Json(value)).into_response()
}

/// Refuse a request from another site ([`origin::check_site`]).
async fn check_site(State(s): State<Shared>, req: Request, next: Next) -> Response {
    match origin::check_site(&s.hosts, &req) {
        Ok(()) => next.run(req).await,
        Err((status, message)) => error(status, message),
    }
}

/// Refuse a POST of a type a form can send ([`origin::check_content_type`]).
async fn check_content_type(req: Request, next: Next) -> Response {
    match origin::check_content_type(&req) {
        Ok(()) => next.run(req).await,
        Err((status, message)) => error(status, message),
    }
}

/// An error answer that is not the API's JSON (axum's own: text, or nothing) made one,
/// with the same status and headers.
async fn json_errors(response: Response) -> Response {
    let status = response.status();
    let json =
        response.headers().get(header::CONTENT_TYPE).is_some_and(|v| v.as_bytes().starts_with(b"application/json"));
    if json || !(status.is_client_error() || status.is_server_error()) {
        return response;
    }
    let (parts, body) = response.into_parts();
    let text = axum::body::to_bytes(body, 64 << 10).await.unwrap_or_default();
    let text = String::from_utf8_lossy(&text);
    let mut r =
        error(status, if text.trim().is_empty() { status.canonical_reason().unwrap_or("error") } else { text.trim() });
    for (name, value) in
        parts.headers.iter().filter(|(n, _)| *n != header::CONTENT_TYPE && *n != header::CONTENT_LENGTH)
    {
        r.headers_mut().insert(name, value.clone());
    }
    r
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

async fn health(State(s): State<Shared>) -> Response {
    match s.worker_error() {
        None => json_response(StatusCode::OK, json!({"ok": true})),
        Some(e) => stopped(&e),
    }
}

/// The answer while a worker has stopped: nothing submitted would run.
fn stopped(why: &str) -> Response {
    error(
        StatusCode::SERVICE_UNAVAILABLE,
        format!("a worker of this server stopped ({why}): jobs would not run; restart the server"),
    )
}

/// Validate the body exactly as `run` or `tune` would, off the runtime and within
/// [`VALIDATION_TIMEOUT`], then queue it.
async fn submit(State(s): State<Shared>, req: Request) -> Response {
    if let Some(why) = s.worker_error() {
        return stopped(&why);
    }
    let within = s.client_timeout;
    let body = match tokio::time::timeout(within, String::from_request(req, &())).await {
        Ok(Ok(body)) => body,
        Ok(Err(rejected)) => return error(rejected.status(), rejected.body_text()),
        Err(_) => {
            let secs = within.as_secs_f64();
            return error(StatusCode::REQUEST_TIMEOUT, format!("the body did not arrive within {secs} s"));
        }
    };
    let validations = s.validations.clone();
    let checked = tokio::time::timeout(VALIDATION_TIMEOUT, async move {
        let permit = validations.acquire_owned().await.expect("the semaphore is never closed");
        tokio::task::spawn_blocking(move || {
            let _permit = permit;
            submission::check(&body).map(|c| (c, body))
        })
        .await
    })
    .await;
    match checked {
        Ok(Ok(Ok((c, body)))) => match s.queue.submit(c.kind, &c.name, &body) {
            Ok(job) => json_response(StatusCode::CREATED, job_view(&s, &job)),
            Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
        },
        Ok(Ok(Err(refused))) => {
            json_response(StatusCode::BAD_REQUEST, json!({"error": refused.message, "key": refused.key}))
        }
        Ok(Err(e)) => error(StatusCode::INTERNAL_SERVER_ERROR, format!("validation failed: {e}")),
        Err(_) => error(
            StatusCode::SERVICE_UNAVAILABLE,
            format!(
                "the validation did not end within {} s (a file of the study that does not answer?): nothing queued",
                VALIDATION_TIMEOUT.as_secs()
            ),
        ),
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
