//! `detumble serve --root DIR [--bind ADDR] [--workers N] [--threads T] [--token-file F]
//! [--allowed-host NAME]… [--client-timeout-secs S] [--max-connections N]`:
//! the service mode ([`crate::serve`]); `detumble submit <study> [--server URL]` and
//! `detumble jobs [ID] [--server URL] [--cancel] [--wait]`: its clients for the terminal.
//!
//! Exit codes: `serve`: 0 after SIGINT/SIGTERM, 1 I/O error, 2 bad option; `submit`: 0
//! queued, 2 refused (the message names the key) or a bad option, 1 the server cannot be
//! reached or failed; `jobs`: 0, or with `--wait` 0 if the job is done and 3 if it failed
//! or was cancelled, 1 the server cannot be reached, 2 refused (unknown job, wrong token).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use serde_json::Value;

use super::Failure;
use crate::serve::connections::Limits;
use crate::serve::worker::WorkerOptions;
use crate::serve::{ServeOptions, printable, serve};
use crate::study::builtin::study_text;
use crate::study::{EXIT_INVALID, EXIT_RUNS_FAILED};

/// The server the clients talk to by default.
const DEFAULT_SERVER: &str = "http://127.0.0.1:8765";

/// Arguments of `serve`.
#[derive(clap::Args, Debug, Clone)]
pub struct ServeArgs {
    /// Root folder: the queue's journal under `queue/`, each job's folder under `jobs/<id>/`.
    #[arg(long)]
    pub root: PathBuf,
    /// Address to listen on; a non-loopback one needs --token-file (port 0: any free port,
    /// said on stderr).
    #[arg(long, default_value = "127.0.0.1:8765")]
    pub bind: SocketAddr,
    /// Jobs run at once.
    #[arg(long, default_value_t = 1)]
    pub workers: usize,
    /// Worker threads of each job (default: the CPUs shared among the workers).
    #[arg(long)]
    pub threads: Option<usize>,
    /// A file whose first line is the token every request must carry (16 or more
    /// characters of A–Z a–z 0–9 . _ ~ -).
    #[arg(long)]
    pub token_file: Option<PathBuf>,
    /// `--flush-secs` of the studies' `run`: how soon finished runs are written and seen
    /// by the partial summary.
    #[arg(long, default_value_t = 2.0)]
    pub flush_secs: f64,
    /// A name `Host` may give besides the address bound (and `localhost` on a loopback
    /// one), e.g. the name of a proxy in front; repeatable. Any other name is refused
    /// (403), as a DNS-rebinding page would send its own.
    #[arg(long = "allowed-host", value_name = "NAME")]
    pub allowed_hosts: Vec<String>,
    /// How long a client may take to send a request's head (or, on an idle connection,
    /// the next one), then its body, s.
    #[arg(long, default_value_t = 10.0)]
    pub client_timeout_secs: f64,
    /// Connections served at once; more wait to be accepted. Each is a file descriptor:
    /// keep it well under `ulimit -n`.
    #[arg(long, default_value_t = 512)]
    pub max_connections: usize,
}

/// Where the clients find the server.
#[derive(clap::Args, Debug, Clone)]
pub struct ServerArgs {
    /// The server's address.
    #[arg(long, default_value = DEFAULT_SERVER)]
    pub server: String,
    /// A file holding the server's token (first line).
    #[arg(long)]
    pub token_file: Option<PathBuf>,
}

/// Arguments of `submit`.
#[derive(clap::Args, Debug, Clone)]
pub struct SubmitArgs {
    /// A study or tune file, `-` (standard input), or the name of a shipped one (`detumble studies`).
    pub study: PathBuf,
    #[command(flatten)]
    pub server: ServerArgs,
}

/// Arguments of `jobs`.
#[derive(clap::Args, Debug, Clone)]
pub struct JobsArgs {
    /// One job's id (`1` is job `000001`): its record and progress as JSON (default: a line
    /// per job).
    pub id: Option<String>,
    /// Cancel the job.
    #[arg(long, requires = "id")]
    pub cancel: bool,
    /// Wait until the job has ended (exit 0 if done, 3 if failed or cancelled).
    #[arg(long, requires = "id")]
    pub wait: bool,
    /// The list of jobs as JSON (the array `GET /api/jobs` gives) instead of lines.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub server: ServerArgs,
}

/// Read a token file: its first line, checked.
fn read_token(path: &Path) -> Result<String, Failure> {
    let text = std::fs::read_to_string(path).with_context(|| format!("--token-file {}", path.display()));
    let token = text.map_err(Failure::input)?.lines().next().unwrap_or("").trim().to_string();
    let ok = token.len() >= 16 && token.bytes().all(|b| b.is_ascii_alphanumeric() || b"._~-".contains(&b));
    if !ok {
        return Err(Failure::input(anyhow::anyhow!(
            "--token-file {}: the first line must be 16 or more characters of A-Z a-z 0-9 . _ ~ -",
            path.display()
        )));
    }
    Ok(token)
}

/// Run `serve`.
pub fn run_serve(args: &ServeArgs) -> Result<ExitCode, Failure> {
    if args.workers == 0 || args.threads == Some(0) {
        return Err(Failure::input(anyhow::anyhow!("--workers and --threads must be ≥ 1")));
    }
    let (cap, cpus) = super::thread_cap();
    if args.workers > cap {
        let limit = format!("more than the limit of {cap} ({} × {cpus} CPUs)", super::THREADS_PER_CPU);
        return Err(Failure::input(anyhow::anyhow!("--workers {}: {limit}", args.workers)));
    }
    if !(args.flush_secs > 0.0 && args.flush_secs < 1e9) {
        return Err(Failure::input(anyhow::anyhow!("--flush-secs must be > 0 s and < 1e9 s")));
    }
    if !(args.client_timeout_secs > 0.0 && args.client_timeout_secs <= 3600.0) {
        return Err(Failure::input(anyhow::anyhow!("--client-timeout-secs must be > 0 s and ≤ 3600 s")));
    }
    if args.max_connections == 0 || args.max_connections > 1 << 20 {
        return Err(Failure::input(anyhow::anyhow!("--max-connections must be ≥ 1 and ≤ 1048576")));
    }
    let token = args.token_file.as_deref().map(read_token).transpose()?;
    let exe = std::env::current_exe().map_err(Failure::io)?;
    let opts = ServeOptions {
        root: args.root.clone(),
        bind: args.bind,
        workers: args.workers,
        worker: WorkerOptions {
            exe,
            threads: args.threads.unwrap_or((cpus / args.workers).max(1)),
            flush_secs: args.flush_secs,
        },
        token,
        allowed_hosts: args.allowed_hosts.clone(),
        limits: Limits {
            client_timeout: Duration::from_secs_f64(args.client_timeout_secs),
            max_connections: args.max_connections,
        },
    };
    serve(opts).map_err(|e| Failure { code: e.exit_code(), error: e.into() })?;
    Ok(ExitCode::SUCCESS)
}

/// A client of the server.
struct Client {
    agent: ureq::Agent,
    base: String,
    token: Option<String>,
}

impl Client {
    fn new(args: &ServerArgs) -> Result<Client, Failure> {
        let token = args.token_file.as_deref().map(read_token).transpose()?;
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_secs(60)))
            .build()
            .into();
        Ok(Client { agent, base: args.server.trim_end_matches('/').to_string(), token })
    }

    /// `method path` with `body` (a POST's: a TOML file, or none): (status, the body as
    /// JSON, or as text under `error`).
    fn call(&self, method: &str, path: &str, body: Option<&str>) -> Result<(u16, Value), Failure> {
        let url = format!("{}{path}", self.base);
        let auth = self.token.as_ref().map(|t| format!("Bearer {t}"));
        let response = match method {
            "POST" => {
                // the content types the server takes (a form's are refused)
                let kind = if body.is_some() { "application/toml" } else { "application/json" };
                let mut r = self.agent.post(&url).header("Content-Type", kind);
                if let Some(a) = &auth {
                    r = r.header("Authorization", a);
                }
                r.send(body.unwrap_or(""))
            }
            _ => {
                let mut r = self.agent.get(&url);
                if let Some(a) = &auth {
                    r = r.header("Authorization", a);
                }
                r.call()
            }
        };
        let response = response.map_err(|e| unreached(e, &self.base)).with_context(|| format!("{method} {url}"));
        let mut response = response.map_err(Failure::io)?;
        let status = response.status().as_u16();
        let text =
            response.body_mut().read_to_string().with_context(|| format!("{method} {url}")).map_err(Failure::io)?;
        let value = serde_json::from_str(&text).unwrap_or_else(|_| serde_json::json!({ "error": text }));
        Ok((status, value))
    }
}

/// A request's error, said plainly when nothing listens at `base` (the connection refused).
fn unreached(e: ureq::Error, base: &str) -> anyhow::Error {
    match e {
        ureq::Error::Io(io) if io.kind() == std::io::ErrorKind::ConnectionRefused => anyhow::anyhow!(
            "no server is running at {} (connection refused): start one with `detumble serve --root DIR`, or give \
             its address with --server",
            printable(base)
        ),
        ureq::Error::ConnectionFailed => anyhow::anyhow!("could not connect to a server at {}", printable(base)),
        e => e.into(),
    }
}

/// A job id as given (`1`, `0001`) as the server spells it (`000001`); anything else as it is.
fn job_id(given: &str) -> String {
    match given.parse::<u64>() {
        Ok(seq) if given.bytes().all(|b| b.is_ascii_digit()) => crate::serve::queue::job_id(seq),
        _ => given.to_string(),
    }
}

/// Print a server's JSON pretty, escaping what JSON leaves raw (DEL and C1) as JSON would.
fn print_json(v: &Value) {
    let text = serde_json::to_string_pretty(v).expect("JSON");
    println!("{}", text.lines().map(printable).collect::<Vec<_>>().join("\n"));
}

/// A refusal of the server as a failure: 400/401/404/409/413 are the user's to fix (exit 2).
fn refused(status: u16, v: &Value) -> Failure {
    let msg = printable(v["error"].as_str().unwrap_or("?")).into_owned();
    let code = if (400..500).contains(&status) { EXIT_INVALID } else { 1 };
    Failure { code, error: anyhow::anyhow!("the server said {status}: {msg}") }
}

/// Run `submit`.
pub fn run_submit(args: &SubmitArgs) -> Result<ExitCode, Failure> {
    let text = study_text(&args.study).map_err(Failure::from)?;
    let client = Client::new(&args.server)?;
    let (status, v) = client.call("POST", "/api/jobs", Some(&text))?;
    if status != 201 {
        return Err(refused(status, &v));
    }
    let s = |k: &str| printable(v[k].as_str().unwrap_or("?")).into_owned();
    println!("{}", s("id"));
    eprintln!("queued job {} ({} of \"{}\") on {}", s("id"), s("kind"), s("name"), printable(&client.base));
    Ok(ExitCode::SUCCESS)
}

/// `done/total unit (p %)` of a job's progress, or its state's word.
fn progress_text(job: &Value) -> String {
    let p = &job["progress"];
    match (p["done"].as_u64(), p["total"].as_u64()) {
        (Some(d), Some(t)) if t > 0 => {
            let eta = p["eta_s"].as_f64().map_or(String::new(), |s| format!(", ETA {s:.0} s"));
            let round = p["round"].as_u64().map_or(String::new(), |r| format!("round {r}: "));
            format!(
                "{} {round}{d}/{t} {} ({:.0} %){eta}",
                p["step"].as_str().unwrap_or(""),
                p["unit"].as_str().unwrap_or(""),
                100.0 * d as f64 / t as f64
            )
        }
        _ => job["message"].as_str().unwrap_or("").to_string(),
    }
}

/// Run `jobs`.
pub fn run_jobs(args: &JobsArgs) -> Result<ExitCode, Failure> {
    let client = Client::new(&args.server)?;
    let Some(id) = args.id.as_deref().map(job_id) else {
        let (status, v) = client.call("GET", "/api/jobs", None)?;
        if status != 200 {
            return Err(refused(status, &v));
        }
        if args.json {
            print_json(&v);
            return Ok(ExitCode::SUCCESS);
        }
        println!("id\tkind\tstate\tname\tprogress");
        for j in v.as_array().into_iter().flatten() {
            let s = |k: &str| printable(j[k].as_str().unwrap_or("")).into_owned();
            println!("{}\t{}\t{}\t{}\t{}", s("id"), s("kind"), s("state"), s("name"), printable(&progress_text(j)));
        }
        return Ok(ExitCode::SUCCESS);
    };
    if args.cancel {
        let (status, v) = client.call("POST", &format!("/api/jobs/{id}/cancel"), None)?;
        if status != 200 {
            return Err(refused(status, &v));
        }
    }
    loop {
        let (status, v) = client.call("GET", &format!("/api/jobs/{id}"), None)?;
        if status != 200 {
            return Err(refused(status, &v));
        }
        let state = v["state"].as_str().unwrap_or("");
        let ended = matches!(state, "done" | "failed" | "cancelled");
        if !args.wait || ended {
            print_json(&v);
            return Ok(match (args.wait, state) {
                (true, "failed" | "cancelled") => ExitCode::from(EXIT_RUNS_FAILED),
                _ => ExitCode::SUCCESS,
            });
        }
        std::thread::sleep(Duration::from_millis(500));
    }
}
