//! Service-mode load benchmark (harness = false): `cargo bench --bench serve`.
//!
//! Does a busy status API slow the studies it serves? A `detumble serve` (1 worker, every
//! CPU) runs the default study with 28 replicates instead of 8 (1120 runs of the 2-link
//! arm, about 40 s on 2 cores), alone and while a client polls `GET /api/jobs/<id>` at
//! 200 requests per second all along (at least 30 s; keep-alive, as a page or a script
//! would), in the order A B B A A B …, so that a drift of the machine's speed (10–30 %
//! within an hour on a shared VM) falls on both. The study's time is its `run` command's own (its final
//! line), so the summary and report after it do not count. Prints each trial, the
//! median of each condition, their ratio (target ≤ 1.05), the requests' rate and
//! latency, and the CPU the server (its own, not its jobs') and the polling client used
//! meanwhile: the part of the cores the load takes from the study, a figure that does
//! not drift with the machine as the times do.
//!
//! Options: `--trials N` (pairs, default 2), `--replicates R` (default 28), `--rate R`
//! (requests per second, default 200), `--secs S` (the least load duration, default 30).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use detumble::study::summary::percentile;
use serde_json::Value;

struct Options {
    trials: usize,
    replicates: u32,
    rate: f64,
    secs: f64,
}

fn options() -> Options {
    let args: Vec<String> = std::env::args().collect();
    let value = |name: &str, default: f64| -> f64 {
        args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).map_or(default, |v| v.parse().expect(name))
    };
    Options {
        trials: value("--trials", 2.0) as usize,
        replicates: value("--replicates", 28.0) as u32,
        rate: value("--rate", 200.0),
        secs: value("--secs", 30.0),
    }
}

/// CPU seconds (user + system) process `pid` has used itself, its children not counted
/// (`/proc/<pid>/stat` fields 14 and 15, in USER_HZ = 100 ticks per second on Linux).
fn cpu_secs(pid: &str) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let fields: Vec<&str> = stat.rsplit(')').next().unwrap().split_whitespace().collect();
    (fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap()) / 100.0
}

/// A `detumble serve` on a free loopback port, killed when dropped.
struct Server {
    child: Child,
    url: String,
}

impl Server {
    fn start(root: &Path) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_detumble"))
            .args(["serve", "--root"])
            .arg(root)
            .args(["--bind", "127.0.0.1:0", "--workers", "1"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start detumble serve");
        let mut stderr = std::io::BufReader::new(child.stderr.take().unwrap());
        let mut line = String::new();
        std::io::BufRead::read_line(&mut stderr, &mut line).unwrap();
        std::thread::spawn(move || std::io::copy(&mut stderr, &mut std::io::sink())); // its log
        let addr = line.split("listening on http://").nth(1).and_then(|r| r.split('/').next()).expect("its address");
        Server { child, url: format!("http://{addr}") }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder().http_status_as_error(false).build().into()
}

fn get(agent: &ureq::Agent, url: &str) -> Value {
    let text = agent.get(url).call().expect("the server answers").body_mut().read_to_string().unwrap();
    serde_json::from_str(&text).unwrap()
}

/// Submit `study`, wait for its end: the `run` command's own time (s).
fn timed_job(server: &Server, study: &str, load: Option<f64>) -> (f64, Option<Load>) {
    let agent = agent();
    let mut r =
        agent.post(format!("{}/api/jobs", server.url)).header("Content-Type", "application/toml").send(study).unwrap();
    let job: Value = serde_json::from_str(&r.body_mut().read_to_string().unwrap()).unwrap();
    let id = job["id"].as_str().expect("queued").to_string();
    let status_url = format!("{}/api/jobs/{id}", server.url);
    while get(&agent, &status_url)["state"] == "queued" {
        std::thread::sleep(Duration::from_millis(20));
    }
    let load = load.map(|rate| poll(&status_url, rate));
    let job = loop {
        let job = get(&agent, &status_url);
        if job["state"] != "running" {
            break job;
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(job["state"], "done", "{job}");
    // "<name>: shard 0/1: N runs, 0 already done, N run in T s (…"
    let message = job["message"].as_str().unwrap_or("");
    let secs = message.split(" run in ").nth(1).and_then(|r| r.split(' ').next()).and_then(|t| t.parse().ok());
    (secs.unwrap_or_else(|| panic!("no run time in {message:?}")), load)
}

/// What the polling client saw.
struct Load {
    requests: usize,
    secs: f64,
    latencies_ms: Vec<f64>,
}

/// `GET url` at `rate` per second while the job runs, on one keep-alive connection,
/// paced by the clock (a late request does not shift the next ones).
fn poll(url: &str, rate: f64) -> Load {
    let agent = agent();
    let t0 = Instant::now();
    let mut latencies_ms = Vec::new();
    for k in 0.. {
        let due = Duration::from_secs_f64(k as f64 / rate);
        if let Some(wait) = due.checked_sub(t0.elapsed()) {
            std::thread::sleep(wait);
        }
        let t = Instant::now();
        let job = get(&agent, url);
        latencies_ms.push(t.elapsed().as_secs_f64() * 1e3);
        if job["state"] != "running" {
            break;
        }
    }
    latencies_ms.sort_by(f64::total_cmp);
    Load { requests: latencies_ms.len(), secs: t0.elapsed().as_secs_f64(), latencies_ms }
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return; // `cargo bench -- --list`
    }
    let o = options();
    let root: PathBuf = std::env::temp_dir().join(format!("detumble-bench-serve-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let base = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/studies/default.toml")).unwrap();
    let study = base.replace("replicates = 8\n", &format!("replicates = {}\n", o.replicates));
    assert_ne!(study, base, "the default study's replicates line");
    let server = Server::start(&root);
    println!(
        "serve load bench: default study, {} replicates; {} req/s for {} s; {} pairs",
        o.replicates, o.rate, o.secs, o.trials
    );
    let (mut alone, mut loaded) = (Vec::new(), Vec::new());
    // A B B A …: a drift of the machine's speed over the bench falls on both conditions
    for trial in 0..o.trials {
        for loaded_now in if trial % 2 == 0 { [false, true] } else { [true, false] } {
            if !loaded_now {
                let (t, _) = timed_job(&server, &study, None);
                println!("  trial {trial}: alone       {t:8.2} s");
                alone.push(t);
                continue;
            }
            let (server_cpu, client_cpu) = (cpu_secs(&server.child.id().to_string()), cpu_secs("self"));
            let (t, load) = timed_job(&server, &study, Some(o.rate));
            let server_cpu = cpu_secs(&server.child.id().to_string()) - server_cpu;
            let client_cpu = cpu_secs("self") - client_cpu;
            let l = load.unwrap();
            assert!(
                l.secs >= o.secs,
                "the load lasted {:.1} s < {} s: give the study more --replicates",
                l.secs,
                o.secs
            );
            let p = |q: f64| percentile(&l.latencies_ms, q);
            println!(
                "  trial {trial}: under load  {t:8.2} s   ({} requests in {:.1} s = {:.0}/s; latency p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms; CPU: server {server_cpu:.2} s = {:.2} % of a core, client {client_cpu:.2} s)",
                l.requests,
                l.secs,
                l.requests as f64 / l.secs,
                p(0.5),
                p(0.99),
                p(1.0),
                100.0 * server_cpu / l.secs
            );
            loaded.push(t);
        }
    }
    alone.sort_by(f64::total_cmp);
    loaded.sort_by(f64::total_cmp);
    let (a, l) = (percentile(&alone, 0.5), percentile(&loaded, 0.5));
    println!("study time: alone {a:.2} s, under {} req/s {l:.2} s: ratio {:.3} (target ≤ 1.05)", o.rate, l / a);
    drop(server);
    let _ = std::fs::remove_dir_all(&root);
}
