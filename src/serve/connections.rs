//! The connections: HTTP/1 over hyper, accepted by a loop of our own rather than
//! `axum::serve`, which sets no timer (so no header-read timeout), caps nothing and, at a
//! graceful shutdown, waits for every connection however long it idles.
//!
//! - a request's head must arrive within [`Limits::client_timeout`] of the first byte the
//!   connection waits for (hyper's `header_read_timeout`, with `TokioTimer`), and so must
//!   the next request's on an idle keep-alive connection; a body, within that time again
//!   (`api::submit` reads it under that deadline);
//! - at most [`Limits::max_connections`] connections are served at once: each holds a
//!   permit of a semaphore, and the loop accepts no more until one is released, so that
//!   further clients wait in the kernel's backlog instead of taking file descriptors;
//! - at the shutdown signal the loop stops accepting, tells every connection to close
//!   after its current request, and returns after at most [`SHUTDOWN_GRACE`] whatever
//!   remains open.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use hyper::server::conn::http1;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;
use tokio::sync::{Semaphore, watch};
use tokio::task::JoinSet;

/// How long the connections still open at a shutdown may take to finish their request.
pub const SHUTDOWN_GRACE: Duration = Duration::from_secs(5);

/// Limits on the clients.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Time for a request's head to arrive (and an idle connection's next one), then for
    /// its body.
    pub client_timeout: Duration,
    /// Connections served at once.
    pub max_connections: usize,
}

/// Serve `app` on `listener` within `limits` until `shutdown` completes, then for at most
/// [`SHUTDOWN_GRACE`] more.
pub async fn serve(listener: TcpListener, app: Router, limits: Limits, shutdown: impl Future<Output = ()>) {
    let permits = Arc::new(Semaphore::new(limits.max_connections));
    let (closing, closing_rx) = watch::channel(false);
    let mut connections = JoinSet::new();
    tokio::pin!(shutdown);
    loop {
        let permit = tokio::select! {
            p = permits.clone().acquire_owned() => p.expect("the semaphore is never closed"),
            () = &mut shutdown => break,
        };
        let stream = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => stream,
                Err(e) => {
                    // out of file descriptors, mostly: a released one will do
                    super::say(&format!("detumble serve: cannot accept a connection: {e}"));
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            },
            () = &mut shutdown => break,
        };
        while connections.try_join_next().is_some() {}
        let service = TowerToHyperService::new(app.clone());
        let mut closing = closing_rx.clone();
        connections.spawn(async move {
            let _permit = permit;
            let mut builder = http1::Builder::new();
            builder.timer(TokioTimer::new()).header_read_timeout(limits.client_timeout);
            let conn = builder.serve_connection(TokioIo::new(stream), service);
            tokio::pin!(conn);
            tokio::select! {
                _ = conn.as_mut() => return,
                _ = closing.changed() => conn.as_mut().graceful_shutdown(),
            }
            let _ = conn.await;
        });
    }
    drop(listener);
    let _ = closing.send(true);
    let _ = tokio::time::timeout(SHUTDOWN_GRACE, async { while connections.join_next().await.is_some() {} }).await;
    // the connections left are aborted with `connections`
}
