//! Service mode (`detumble serve`): a queue of studies and tunes that survives restarts,
//! an HTTP JSON API to submit, follow and cancel them, and a live page.
//!
//! - [`queue`]: the journal under `DIR/queue/` (one record per job, written atomically),
//!   which is the queue: a killed server restarted on the same `DIR` finds it whole;
//! - [`submission`]: a submitted file checked as `run` or `tune` checks it;
//! - [`worker`]: `--workers` threads, each running a job's commands as child processes
//!   into `DIR/jobs/<id>/`, the folder `detumble run` or `tune` writes (and resumes);
//! - [`live`]: a running job's progress, ETA, partial summary or best so far, read from
//!   that folder;
//! - [`api`]: the routes (axum on tokio), the token check and the body limit;
//! - [`origin`]: the checks of `Host`, `Origin` and a POST's content type, against other
//!   sites' pages;
//! - [`connections`]: the accept loop: the client timeout, the connection cap, the
//!   shutdown's deadline.

pub mod api;
pub mod connections;
pub mod live;
pub mod origin;
pub mod queue;
pub mod submission;
pub mod worker;

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use connections::Limits;
use live::Live;
use origin::Hosts;
use queue::Queue;
use worker::WorkerOptions;

/// Errors of the server (not of its jobs: those are recorded in the journal).
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A bad option (exit 2).
    #[error("invalid argument {arg}: {reason}")]
    Arg { arg: String, reason: String },
    /// File-system error.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A journal record that cannot be read.
    #[error("{path}: not a job record of detumble serve: {reason}")]
    Journal { path: PathBuf, reason: String },
    /// Another server holds the root.
    #[error("{path}: another `detumble serve` holds this root (PID {pid}); stop it first")]
    Busy { path: PathBuf, pid: String },
    /// The address could not be bound.
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
}

impl ServeError {
    pub(crate) fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        ServeError::Io { path: path.as_ref().to_path_buf(), source }
    }

    /// The process exit code: 2 for a bad option, 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            ServeError::Arg { .. } => crate::study::EXIT_INVALID,
            ServeError::Busy { .. } => crate::study::EXIT_FOLDER_REFUSED,
            _ => crate::study::EXIT_INTERNAL,
        }
    }
}

/// What the server shares between its routes and its workers.
#[derive(Debug)]
pub struct Server {
    /// The journal.
    pub queue: Queue,
    /// The running jobs' live state, by sequence number.
    live: Mutex<BTreeMap<u64, Live>>,
    /// The token every request must carry, if any.
    pub token: Option<String>,
    /// The names `Host` may give.
    pub hosts: Hosts,
    /// How long a body may take to arrive.
    pub client_timeout: Duration,
    /// Permits of the submissions' validations ([`api::VALIDATIONS_AT_ONCE`]).
    validations: Arc<tokio::sync::Semaphore>,
    /// Why a worker stopped, once one has: submissions are refused from then on.
    worker_error: Mutex<Option<String>>,
}

impl Server {
    /// The live state of job `seq`, while it runs.
    pub fn live(&self, seq: u64) -> Option<Live> {
        self.live.lock().unwrap_or_else(|p| p.into_inner()).get(&seq).cloned()
    }

    /// Set (or clear) the live state of job `seq`.
    pub fn set_live(&self, seq: u64, live: Option<Live>) {
        let mut map = self.live.lock().unwrap_or_else(|p| p.into_inner());
        match live {
            Some(l) => map.insert(seq, l),
            None => map.remove(&seq),
        };
    }

    /// Why a worker stopped, if one has.
    pub fn worker_error(&self) -> Option<String> {
        self.worker_error.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}

/// How to serve.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// The root folder: `queue/` and `jobs/` under it.
    pub root: PathBuf,
    /// Where to listen.
    pub bind: SocketAddr,
    /// Jobs run at once.
    pub workers: usize,
    /// How the workers run them.
    pub worker: WorkerOptions,
    /// The token (required on a non-loopback address).
    pub token: Option<String>,
    /// Names `Host` may give besides the address bound (and `localhost`).
    pub allowed_hosts: Vec<String>,
    /// The limits on the clients.
    pub limits: Limits,
}

/// Serve until SIGINT or SIGTERM, then for at most [`connections::SHUTDOWN_GRACE`] more.
/// The jobs running then are left `running` in the journal (their commands die with the
/// server) and resume at the next start.
pub fn serve(opts: ServeOptions) -> Result<(), ServeError> {
    if !opts.bind.ip().is_loopback() && opts.token.is_none() {
        return Err(ServeError::Arg {
            arg: "--bind".into(),
            reason: format!(
                "{} is not a loopback address: give --token-file, which every request must then carry",
                opts.bind
            ),
        });
    }
    let _lock = lock_root(&opts.root)?;
    let server = Arc::new(Server {
        queue: Queue::open(&opts.root)?,
        live: Mutex::default(),
        token: opts.token,
        hosts: Hosts::new(opts.bind, &opts.allowed_hosts),
        client_timeout: opts.limits.client_timeout,
        validations: Arc::new(tokio::sync::Semaphore::new(api::VALIDATIONS_AT_ONCE)),
        worker_error: Mutex::default(),
    });
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| ServeError::io(&opts.root, e))?;
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind(opts.bind))
        .map_err(|source| ServeError::Bind { addr: opts.bind, source })?;
    let addr = listener.local_addr().map_err(|source| ServeError::Bind { addr: opts.bind, source })?;
    let stop = Arc::new(AtomicBool::new(false));
    let workers: Vec<_> = (0..opts.workers)
        .map(|_| {
            let (server, worker, stop) = (server.clone(), opts.worker.clone(), stop.clone());
            std::thread::spawn(move || {
                if let Err(e) = worker::work(&server, &worker, &stop) {
                    *server.worker_error.lock().unwrap_or_else(|p| p.into_inner()) = Some(e.to_string());
                    say(&format!("error: a worker stopped: {e}; submissions are refused until a restart"));
                }
            })
        })
        .collect();
    let queued = server.queue.list().iter().filter(|j| !j.state.is_final()).count();
    say(&format!(
        "detumble serve: listening on http://{addr}/ (root {}, {} worker(s) × {} thread(s), {queued} job(s) to run)",
        opts.root.display(),
        opts.workers,
        opts.worker.threads
    ));
    runtime.block_on(connections::serve(listener, api::router(server.clone()), opts.limits, shutdown_signal()));
    // a validation still blocked in a file is not waited for
    runtime.shutdown_timeout(Duration::from_millis(100));
    stop.store(true, Ordering::Relaxed);
    server.queue.wake_all();
    let running = server.queue.list().iter().filter(|j| j.state == queue::State::Running).count();
    say(&format!("detumble serve: stopped; {running} running job(s) resume at the next start"));
    drop(workers); // the running commands die with this process
    Ok(())
}

/// A line on stderr, the server's log, its control characters escaped ([`printable`]):
/// names and messages in it come from submitted files. A closed stderr (the terminal
/// gone) must not stop the server, so a failed write is ignored.
pub(crate) fn say(line: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "{}", printable(line));
}

/// `text` with every control character (C0, DEL, C1: line breaks and terminal escapes
/// included) written `\uXXXX`, as JSON writes it: text from a submitted file, printed,
/// cannot forge a line or drive the terminal.
pub fn printable(text: &str) -> std::borrow::Cow<'_, str> {
    if !text.chars().any(char::is_control) {
        return text.into();
    }
    text.chars()
        .map(|c| if c.is_control() { format!("\\u{:04x}", c as u32) } else { c.to_string() })
        .collect::<String>()
        .into()
}

/// Hold `root/serve.lock` (with this PID in it) for as long as the file lives.
fn lock_root(root: &Path) -> Result<std::fs::File, ServeError> {
    use std::io::{Read, Seek, Write};
    std::fs::create_dir_all(root).map_err(|e| ServeError::io(root, e))?;
    let path = root.join("serve.lock");
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| ServeError::io(&path, e))?;
    match f.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let mut pid = String::new();
            let _ = f.read_to_string(&mut pid);
            return Err(ServeError::Busy { path, pid: pid.trim().to_string() });
        }
        Err(std::fs::TryLockError::Error(e)) => return Err(ServeError::io(&path, e)),
    }
    let written = f.set_len(0).and_then(|()| f.rewind()).and_then(|()| writeln!(f, "{}", std::process::id()));
    written.map_err(|e| ServeError::io(&path, e))?;
    Ok(f)
}

/// SIGINT or SIGTERM.
async fn shutdown_signal() {
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
    let term = async {
        match term.as_mut() {
            Some(t) => {
                t.recv().await;
            }
            None => std::future::pending().await,
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        () = term => {}
    }
}
