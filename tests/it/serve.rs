//! `detumble serve`, `submit` and `jobs` (issue 21): the queue survives a SIGKILL and its
//! jobs end with the rows `detumble run` writes; the live page in headless Chromium; the
//! token, the body limit and job ids that cannot leave the root.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use arrow_array::{Array, Float64Array, StringArray};
use detumble::study::store::{canonical_rows, col, read_batches};
use serde_json::Value;

use crate::common::{bin, detumble, tmp};

/// A mock study of `samples` random design points × 2 controllers; `dt_s` sets each run's
/// cost (2 s of simulated time).
pub(crate) fn mock_study(name: &str, samples: u32, dt_s: f64) -> String {
    format!(
        r#"[study]
name = "{name}"
seed = 11
replicates = 1
design = "random"
samples = {samples}

[[study.factors]]
path = "controllers.weak.kd"
uniform = {{ low = -6.0, high = 3.0 }}

[[study.factors]]
path = "scenario.noise.amplitude_n_m"
uniform = {{ low = 0.0, high = 0.3 }}

[plant]
kind = "mock"
omega_rad_s = 2.0
zeta = 0.05

[scenario]
duration_s = 2.0
dt_s = {dt_s}

[scenario.noise]
amplitude_n_m = 0.1

[controllers.stiff]
kp = 16.0
kd = 8.0

[controllers.weak]
kp = 4.0
kd = 1.0

[metrics]
band_rad = 0.05
"#
    )
}

/// A running `detumble serve`, killed (SIGKILL) when dropped.
pub(crate) struct Serve {
    child: Child,
    /// `http://127.0.0.1:<port>`.
    pub(crate) url: String,
    /// The lines of its log before it said where it listens.
    before: Vec<String>,
    /// The lines after.
    log: mpsc::Receiver<String>,
}

impl Serve {
    /// Start a server on `bind` (port 0: any) with `extra` options; wait for its address.
    pub(crate) fn start(root: &Path, bind: &str, extra: &[&str]) -> Serve {
        Serve::start_under("", root, bind, extra)
    }

    /// The same, run by `sh -c '<shell>; exec detumble serve …'` (e.g. `ulimit -n 1024`).
    fn start_under(shell: &str, root: &Path, bind: &str, extra: &[&str]) -> Serve {
        let mut child = Command::new("sh")
            .args(["-c", &format!("{shell}\nexec \"$0\" \"$@\""), bin(), "serve", "--root"])
            .arg(root)
            .args(["--bind", bind, "--workers", "1", "--threads", "2", "--flush-secs", "0.5"])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start detumble serve");
        let (tx, log) = mpsc::channel();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let mut before = Vec::new();
        loop {
            let line = log.recv_timeout(Duration::from_secs(60)).unwrap_or_else(|_| panic!("no address: {before:?}"));
            let Some(addr) = line.split("listening on http://").nth(1).and_then(|r| r.split('/').next()) else {
                before.push(line);
                continue;
            };
            let port = addr.rsplit(':').next().unwrap();
            return Serve { child, url: format!("http://127.0.0.1:{port}"), before, log };
        }
    }

    /// The next line of its log that contains `needle` (at most `secs` s from now).
    fn log_line(&self, needle: &str, secs: u64) -> String {
        let t0 = Instant::now();
        while let Some(left) = Duration::from_secs(secs).checked_sub(t0.elapsed()) {
            match self.log.recv_timeout(left) {
                Ok(line) if line.contains(needle) => return line,
                Ok(_) => {}
                Err(_) => break,
            }
        }
        panic!("no line with {needle:?} in the log within {secs} s")
    }

    pub(crate) fn kill(mut self) {
        self.child.kill().unwrap(); // SIGKILL
        self.child.wait().unwrap();
    }

    /// SIGTERM: it must exit 0 within `secs` s; how long it took.
    fn terminate(mut self, secs: u64) -> Duration {
        let t0 = Instant::now();
        assert_eq!(unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) }, 0);
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                assert!(status.success(), "{status}");
                return t0.elapsed();
            }
            assert!(t0.elapsed() < Duration::from_secs(secs), "still running {secs} s after SIGTERM");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(60)))
        .build()
        .into()
}

/// `GET url` (with `token`): (status, body as JSON or `null`).
fn get(url: &str, token: Option<&str>) -> (u16, Value) {
    let mut r = agent().get(url);
    if let Some(t) = token {
        r = r.header("Authorization", &format!("Bearer {t}"));
    }
    let mut resp = r.call().expect("the server answers");
    let text = resp.body_mut().read_to_string().unwrap();
    (resp.status().as_u16(), serde_json::from_str(&text).unwrap_or(Value::Null))
}

/// `POST url` with `body`, a TOML file (with `token`).
fn post(url: &str, body: &str, token: Option<&str>) -> (u16, Value) {
    let mut r = agent().post(url).header("Content-Type", "application/toml");
    if let Some(t) = token {
        r = r.header("Authorization", &format!("Bearer {t}"));
    }
    let mut resp = r.send(body).expect("the server answers");
    let text = resp.body_mut().read_to_string().unwrap();
    (resp.status().as_u16(), serde_json::from_str(&text).unwrap_or(Value::Null))
}

/// Poll job `id` until `ok` holds of it (at most 3 min).
fn wait_for(url: &str, id: &str, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
    let t0 = Instant::now();
    loop {
        let (status, job) = get(&format!("{url}/api/jobs/{id}"), None);
        assert_eq!(status, 200, "{job}");
        if ok(&job) {
            return job;
        }
        assert!(t0.elapsed() < Duration::from_secs(180), "job {id} never {what}: {job}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Per controller, from the Parquet of a results folder: (runs, runs neither ok nor
/// infeasible, the median of `metric` over the ok runs, the mean of the middle two for an
/// even count).
fn medians(dir: &Path, metric: &str) -> std::collections::BTreeMap<String, (u64, u64, f64)> {
    let mut per: std::collections::BTreeMap<String, (u64, u64, Vec<f64>)> = Default::default();
    for b in read_batches(dir, None).unwrap() {
        let (c, st, m) =
            (col::<StringArray>(&b, "controller"), col::<StringArray>(&b, "status"), col::<Float64Array>(&b, metric));
        let (c, st, m) = (c.unwrap(), st.unwrap(), m.unwrap());
        for i in 0..b.num_rows() {
            let e = per.entry(c.value(i).to_string()).or_default();
            e.0 += 1;
            match st.value(i) {
                "ok" if !m.is_null(i) => e.2.push(m.value(i)),
                "ok" | "infeasible" => {}
                _ => e.1 += 1,
            }
        }
    }
    per.into_iter()
        .map(|(c, (n, failed, mut v))| {
            v.sort_by(f64::total_cmp);
            let k = v.len();
            let median = if k % 2 == 1 { v[k / 2] } else { 0.5 * (v[k / 2 - 1] + v[k / 2]) };
            (c, (n, failed, median))
        })
        .collect()
}

/// Running, with some but not all runs written and a partial summary over them.
fn midway(job: &Value) -> bool {
    let p = &job["progress"];
    let (done, total) = (p["done"].as_u64().unwrap_or(0), p["total"].as_u64().unwrap_or(0));
    job["state"] == "running" && done > 0 && done < total && p["partial"]["rows"].as_u64().unwrap_or(0) > 0
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn a_sigkilled_server_keeps_its_queue_and_every_job_ends_with_the_rows_of_detumble_run() {
    let dir = tmp("serve", "restart");
    let root = dir.join("root");
    let a = write(&dir, "a.toml", &mock_study("serve_a", 20, 1e-4));
    let b_text = mock_study("serve_b", 400, 2e-6);
    let b = write(&dir, "b.toml", &b_text);
    let bad = b_text.replace("dt_s = 0.000002", "dt_s = -0.001");
    assert_ne!(bad, b_text);

    let server = Serve::start(&root, "127.0.0.1:0", &[]);
    let url = server.url.clone();
    // from the terminal client
    let o = detumble(&["submit", a.to_str().unwrap(), "--server", &url]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), "000001");
    // a malformed study: 400, the key named, nothing queued
    let (status, refused) = post(&format!("{url}/api/jobs"), &bad, None);
    assert_eq!(status, 400, "{refused}");
    assert_eq!(refused["key"], "scenario.dt_s", "{refused}");
    assert!(refused["error"].as_str().unwrap().contains("scenario.dt_s"), "{refused}");
    let (_, jobs) = get(&format!("{url}/api/jobs"), None);
    assert_eq!(jobs.as_array().unwrap().len(), 1, "the malformed study is not queued: {jobs}");
    let (status, job_b) = post(&format!("{url}/api/jobs"), &b_text, None);
    assert_eq!((status, job_b["id"].as_str()), (201, Some("000002")), "{job_b}");

    // SIGKILL while the second study runs, with part of its rows written
    let seen = wait_for(&url, "000002", "got midway", midway);
    let done_at_kill = seen["progress"]["done"].as_u64().unwrap();
    assert!(seen["progress"]["eta_s"].as_f64().is_some(), "an ETA: {seen}");
    // its weak controller diverges on some draws: exit 3, recorded as done
    let first = wait_for(&url, "000001", "ended", |j| j["state"] == "done");
    assert_eq!(first["exit_code"], 3, "{first}");
    server.kill();
    let record: Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("queue/000002.json")).unwrap()).unwrap();
    assert_eq!(record["state"], "running", "the journal still says running: {record}");

    let server = Serve::start(&root, "127.0.0.1:0", &[]);
    let o = detumble(&["jobs", "000002", "--wait", "--server", &server.url]);
    assert!(o.status.success(), "{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    let job: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (job["state"].as_str(), job["exit_code"].as_i64(), job["starts"].as_u64()),
        (Some("done"), Some(3), Some(2))
    );
    // the second start resumed: it found the rows written before the kill (the killed
    // command left no final line)
    let log = std::fs::read_to_string(root.join("queue/000002.log")).unwrap();
    let already: Vec<u64> =
        log.lines().filter_map(|l| l.split(" runs, ").nth(1)?.split(" already done").next()?.parse().ok()).collect();
    assert_eq!(already.len(), 1, "{log}");
    assert!(already[0] >= done_at_kill && already[0] < 800, "{log}");
    let o = detumble(&["jobs", "--server", &server.url]);
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("000001\trun\tdone\tserve_a") && table.contains("000002\trun\tdone\tserve_b"), "{table}");

    // every valid job's rows are those of `detumble run` of the same study
    for (id, study) in [("000001", &a), ("000002", &b)] {
        let out = dir.join(format!("direct-{id}"));
        let o = detumble(&["run", study.to_str().unwrap(), "--out", out.to_str().unwrap(), "--threads", "1"]);
        assert_eq!(o.status.code(), Some(3), "{}", String::from_utf8_lossy(&o.stderr));
        let (served, direct) = (canonical_rows(&root.join("jobs").join(id)).unwrap(), canonical_rows(&out).unwrap());
        assert_eq!(served.len(), if id == "000001" { 40 } else { 800 });
        assert!(served == direct, "job {id}: rows differ from detumble run's");
        assert!(root.join("jobs").join(id).join("summary/summary.parquet").exists());
        // the API's summary against one computed here from the Parquet
        let (status, summary) = get(&format!("{}/api/jobs/{id}/summary", server.url), None);
        assert_eq!(status, 200);
        let m = summary["metrics"].as_array().unwrap().iter().position(|m| m == "iae_rad_s").unwrap();
        let want = medians(&out, "iae_rad_s");
        assert_eq!(summary["controllers"].as_array().unwrap().len(), want.len(), "{summary}");
        for c in summary["controllers"].as_array().unwrap() {
            let (runs, failed, median) = want[c["name"].as_str().unwrap()];
            assert_eq!((c["runs"].as_u64(), c["failed"].as_u64()), (Some(runs), Some(failed)), "{c}");
            let got = c["median"][m].as_f64().unwrap();
            assert!((got - median).abs() <= 1e-12 * median.abs(), "{}: median {got} vs {median}", c["name"]);
        }
        assert!(want.values().any(|w| w.1 > 0), "job {id}: its diverged runs are counted (exit 3)");
    }
    let html =
        agent().get(format!("{}/api/jobs/000002/report", server.url)).call().unwrap().body_mut().read_to_string();
    assert!(html.unwrap().contains("serve_b"), "the report names the study");
}

/// Where a test puts a screenshot of the page: `$DETUMBLE_SERVE_SCREENSHOTS/<name>` if set
/// (to look at it), else its scratch folder.
fn screenshot(dir: &Path, name: &str) -> PathBuf {
    std::env::var_os("DETUMBLE_SERVE_SCREENSHOTS").map_or_else(|| dir.join(name), |d| PathBuf::from(d).join(name))
}

/// Load `url` in headless Chromium: the DOM after its scripts ran; a screenshot to `png`.
fn chromium(url: &str, png: &Path) -> String {
    let run = |extra: &[String]| {
        Command::new("chromium")
            .args(["--headless", "--disable-gpu", "--no-sandbox", "--hide-scrollbars", "--window-size=1280,900"])
            .args(["--virtual-time-budget=4000"])
            .args(extra)
            .arg(url)
            .output()
            .expect("chromium (Debian package `chromium`, installed by .ci/install) runs")
    };
    let shot = run(&[format!("--screenshot={}", png.display())]);
    assert!(png.exists(), "no screenshot: {}", String::from_utf8_lossy(&shot.stderr));
    String::from_utf8_lossy(&run(&["--dump-dom".to_string()]).stdout).into_owned()
}

#[test]
fn the_live_page_shows_a_running_job_in_headless_chromium_and_a_cancel_stops_it() {
    let dir = tmp("serve", "page");
    let root = dir.join("root");
    let server = Serve::start(&root, "127.0.0.1:0", &[]);
    let url = server.url.clone();
    let (status, job) = post(&format!("{url}/api/jobs"), &mock_study("serve_page", 4000, 2e-6), None);
    assert_eq!(status, 201, "{job}");
    wait_for(&url, "000001", "got midway", midway);

    let png = screenshot(&dir, "page.png");
    let dom = chromium(&format!("{url}/"), &png);
    let row = dom.split("data-id=\"000001\"").nth(1).and_then(|r| r.split("</tr>").next());
    let row = row.unwrap_or_else(|| panic!("no row of job 000001 in the page:\n{dom}"));
    assert!(row.contains("data-state=\"running\""), "{row}");
    // `n/8000 runs (p %)` with 0 < n < 8000, and a bar of that fraction
    let text = row.split("class=\"ptext\">").nth(1).and_then(|r| r.split('<').next()).unwrap_or("");
    let done: u64 = text.split('/').next().unwrap_or("").parse().unwrap_or(0);
    assert!(done > 0 && done < 8000 && text.contains("/8000 runs ("), "progress text {text:?}");
    let fraction: f64 =
        row.split("data-fraction=\"").nth(1).and_then(|r| r.split('"').next()).unwrap().parse().unwrap();
    assert!((fraction - done as f64 / 8000.0).abs() < 1e-3, "{fraction} vs {text}");
    // the partial summary and its plot
    assert!(dom.contains("Partial summary") && dom.contains("<svg id=\"plot\""), "{dom}");
    assert!(dom.contains("<td>stiff</td>") && dom.contains("<td>weak</td>"), "{dom}");
    let head = std::fs::read(&png).unwrap();
    assert!(head.len() > 10_000 && head.starts_with(b"\x89PNG"), "a screenshot of the page");

    // cancel from the terminal: the job ends cancelled, its command stops writing
    let o = detumble(&["jobs", "000001", "--cancel", "--wait", "--server", &url]);
    assert_eq!(o.status.code(), Some(3), "{}", String::from_utf8_lossy(&o.stderr));
    let job: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(job["state"], "cancelled", "{job}");
    let manifest = || std::fs::read_to_string(root.join("jobs/000001/manifest.json")).unwrap();
    let before = manifest();
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(before, manifest(), "nothing written after the cancel");
    let (status, refused) = post(&format!("{url}/api/jobs/000001/cancel"), "", None);
    assert_eq!(status, 409, "{refused}");
}

/// Send a raw request (no client normalises its path): the status code. `head` holds
/// extra header lines (`Host: {addr}` unless it has one); `body` is sent by another
/// thread while the answer is read, as curl does (the server may answer before it has
/// read it all).
fn raw_status(url: &str, request_line: &str, head: &str, body: &[u8]) -> u16 {
    raw(url, request_line, head, body).0
}

/// The same: the status code and the body of the answer.
fn raw(url: &str, request_line: &str, head: &str, body: &[u8]) -> (u16, String) {
    let addr = url.trim_start_matches("http://");
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let length = if body.is_empty() { String::new() } else { format!("Content-Length: {}\r\n", body.len()) };
    let host = if head.contains("Host: ") { String::new() } else { format!("Host: {addr}\r\n") };
    write!(s, "{request_line} HTTP/1.1\r\n{host}{head}{length}Connection: close\r\n\r\n").unwrap();
    let mut writer = s.try_clone().unwrap();
    let body = body.to_vec();
    let sending = std::thread::spawn(move || {
        let _ = writer.write_all(&body); // cut short once the server has answered
    });
    let mut reply = Vec::new();
    let _ = s.read_to_end(&mut reply);
    let _ = s.shutdown(std::net::Shutdown::Both);
    sending.join().unwrap();
    let reply = String::from_utf8_lossy(&reply);
    let status = reply.split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (status, reply.split_once("\r\n\r\n").map_or("", |(_, b)| b).to_string())
}

#[test]
fn a_non_local_bind_needs_the_token_bodies_are_limited_and_ids_stay_inside_the_root() {
    let dir = tmp("serve", "security");
    let root = dir.join("root");
    // a non-loopback address without a token is refused
    let o = detumble(&["serve", "--root", root.to_str().unwrap(), "--bind", "0.0.0.0:0"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--token-file"), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!root.join("queue").exists(), "nothing written");
    let token = "s3cret-token-0123456789";
    let token_file = write(&dir, "token", &format!("{token}\n"));
    let server = Serve::start(&root, "0.0.0.0:0", &["--token-file", token_file.to_str().unwrap()]);
    let url = server.url.clone();
    // one server per root
    let o = detumble(&["serve", "--root", root.to_str().unwrap(), "--bind", "127.0.0.1:0"]);
    assert_eq!(o.status.code(), Some(4));
    assert!(String::from_utf8_lossy(&o.stderr).contains("another `detumble serve` holds this root"));

    assert_eq!(get(&format!("{url}/api/jobs"), None).0, 401);
    assert_eq!(get(&format!("{url}/api/jobs"), Some("s3cret-token-0123456780")).0, 401);
    assert_eq!(get(&format!("{url}/"), None).0, 401);
    assert_eq!(get(&format!("{url}/api/jobs"), Some(token)).0, 200);
    assert_eq!(agent().get(format!("{url}/?token={token}")).call().unwrap().status().as_u16(), 200);
    let o = detumble(&["jobs", "--server", &url]);
    assert_eq!(o.status.code(), Some(2), "the client without the token");
    let o = detumble(&["jobs", "--server", &url, "--token-file", token_file.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // an oversized body: 413, nothing queued
    let auth = format!("Authorization: Bearer {token}\r\nContent-Type: application/toml\r\n");
    let big = format!("# {}\n{}", "x".repeat(2 << 20), mock_study("huge", 2, 1e-3));
    assert_eq!(raw_status(&url, "POST /api/jobs", &auth, big.as_bytes()), 413);
    assert_eq!(raw_status(&url, "POST /api/jobs", "", big.as_bytes()), 401, "the token is checked first");
    let (_, jobs) = get(&format!("{url}/api/jobs"), Some(token));
    assert_eq!(jobs.as_array().map(Vec::len), Some(0), "{jobs}");
    let (status, job) = post(&format!("{url}/api/jobs"), &mock_study("small", 2, 1e-3), Some(token));
    assert_eq!(status, 201, "{job}");

    // ids with `..` (plain or percent-encoded) do not leave the root: 404
    for path in [
        "/api/jobs/..",
        "/api/jobs/../queue",
        "/api/jobs/%2e%2e",
        "/api/jobs/%2E%2E%2Fqueue",
        "/api/jobs/..%2f..%2fetc/summary",
        "/api/jobs/000001/../../../etc/passwd",
        "/api/jobs/..%2F000001/report",
    ] {
        assert_eq!(raw_status(&url, &format!("GET {path}"), &auth, b""), 404, "{path}");
    }
    assert_eq!(raw_status(&url, "GET /api/jobs/000001", &auth, b""), 200);
}

/// The mock tune of `tune_cli` (PD gains, Nelder–Mead, 6 runs per candidate), its runs
/// made 1000 times longer so that a poll sees it midway.
fn mock_tune(budget: u64) -> String {
    let text = crate::tune_cli::tune_text(budget, "");
    let slow = text.replace("dt_s = 0.002\n", "dt_s = 0.000002\n");
    assert_ne!(slow, text);
    slow
}

#[test]
fn a_served_tune_shows_its_best_so_far_and_ends_as_detumble_tune_does() {
    let dir = tmp("serve", "tune");
    let root = dir.join("root");
    let server = Serve::start(&root, "127.0.0.1:0", &[]);
    let url = server.url.clone();
    let text = mock_tune(150);
    let (status, job) = post(&format!("{url}/api/jobs"), &text, None);
    assert_eq!((status, job["kind"].as_str()), (201, Some("tune")), "{job}");
    let bad = text.replace("budget = 150", "budget = 0");
    let (status, refused) = post(&format!("{url}/api/jobs"), &bad, None);
    assert_eq!((status, refused["key"].as_str()), (400, Some("tune.search.budget")), "{refused}");

    let seen = wait_for(&url, "000001", "showed a best so far", |j| {
        let p = &j["progress"];
        let steps = p["best_so_far"].as_array().map_or(0, Vec::len);
        j["state"] == "running" && p["unit"] == "evaluations" && steps > 0 && p["done"].as_u64() < p["total"].as_u64()
    });
    let steps = seen["progress"]["best_so_far"].as_array().unwrap().clone();
    assert_eq!(seen["progress"]["total"], 150);
    // improvements only: evaluations rise, the best objective falls
    assert!(
        steps.windows(2).all(|w| w[0][0].as_u64() < w[1][0].as_u64() && w[0][1].as_f64() > w[1][1].as_f64()),
        "{steps:?}"
    );
    // the page draws it: a step line with a point per improvement
    let dom = chromium(&format!("{url}/"), &screenshot(&dir, "tune.png"));
    let plot =
        dom.split("Best objective so far").nth(1).unwrap_or_else(|| panic!("no best so far in the page:\n{dom}"));
    assert!(plot.contains("<svg id=\"plot\"") && plot.matches("<circle").count() >= steps.len(), "{plot}");

    let done = wait_for(&url, "000001", "ended", |j| j["state"].as_str().is_some_and(|s| s != "running"));
    assert_eq!((done["state"].as_str(), done["exit_code"].as_i64()), (Some("done"), Some(0)), "{done}");
    let (status, tune_json) = get(&format!("{url}/api/jobs/000001/summary"), None);
    assert_eq!(status, 200);
    assert!(tune_json["validation"].is_object(), "the summary of a tune is its tune.json: {tune_json}");
    let file = write(&dir, "tune.toml", &text);
    let direct = dir.join("direct");
    let o = detumble(&["tune", file.to_str().unwrap(), "--out", direct.to_str().unwrap(), "--threads", "1"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let read = |d: &Path| std::fs::read_to_string(d.join("best.toml")).unwrap();
    assert_eq!(read(&root.join("jobs/000001")), read(&direct), "the served tune's best is detumble tune's");
    assert!(root.join("jobs/000001/report/report.html").exists());
}

/// The status and JSON body of a raw request.
fn raw_json(url: &str, request_line: &str, head: &str, body: &[u8]) -> (u16, Value) {
    let (status, text) = raw(url, request_line, head, body);
    (status, serde_json::from_str(&text).unwrap_or_else(|_| panic!("{request_line}: {status}, not JSON: {text:?}")))
}

#[test]
fn a_page_of_another_site_can_neither_submit_nor_cancel_nor_read_the_jobs() {
    let dir = tmp("serve", "origin");
    let server = Serve::start(&dir.join("root"), "127.0.0.1:0", &["--allowed-host", "Detumble.Lab"]);
    let url = server.url.clone();
    let addr = url.trim_start_matches("http://").to_string();
    let study = mock_study("origin", 2, 1e-3);
    let jobs = || get(&format!("{url}/api/jobs"), None).1.as_array().unwrap().len();
    // what a page of another site can send without a preflight, or with a foreign Origin
    let evil = "Origin: http://evil.example\r\n";
    for (head, want) in [
        (format!("{evil}Content-Type: text/plain\r\n"), 403),
        (format!("{evil}Content-Type: application/toml\r\n"), 403),
        ("Origin: null\r\nContent-Type: application/toml\r\n".into(), 403),
        (format!("Origin: http://{addr}.evil.example\r\nContent-Type: application/toml\r\n"), 403),
        ("Content-Type: text/plain\r\n".into(), 415),
        ("Content-Type: application/x-www-form-urlencoded\r\n".into(), 415),
        ("Content-Type: multipart/form-data; boundary=x\r\n".into(), 415),
        (String::new(), 415),
    ] {
        let (status, v) = raw_json(&url, "POST /api/jobs", &head, study.as_bytes());
        assert_eq!(status, want, "{head}: {v}");
        assert!(v["error"].is_string(), "{v}");
    }
    assert_eq!(jobs(), 0, "nothing queued");
    // the server's own page (its Origin) and the terminal's client (none) submit
    let own = format!("Origin: http://{addr}\r\nContent-Type: application/toml; charset=utf-8\r\n");
    let (status, job) = raw_json(&url, "POST /api/jobs", &own, study.as_bytes());
    assert_eq!(status, 201, "{job}");
    let file = write(&dir, "s.toml", &study);
    let o = detumble(&["submit", file.to_str().unwrap(), "--server", &url]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(jobs(), 2);
    // a cross-origin cancel, or one of a form's type, is refused and cancels nothing
    let (status, v) =
        raw_json(&url, "POST /api/jobs/000002/cancel", &format!("{evil}Content-Type: application/json\r\n"), b"");
    assert_eq!(status, 403, "{v}");
    let (status, v) = raw_json(&url, "POST /api/jobs/000002/cancel", "Content-Type: text/plain\r\n", b"");
    assert_eq!(status, 415, "{v}");
    let (_, job) = get(&format!("{url}/api/jobs/000002"), None);
    assert!(job["state"] != "cancelled" && job["cancel_requested"] == false, "{job}");
    // DNS rebinding: a page of evil.example resolved to this address sends its own Host
    let port = addr.rsplit(':').next().unwrap();
    for host in ["evil.example", format!("evil.example:{port}").as_str(), "127.0.0.2"] {
        let (status, v) = raw_json(&url, "GET /api/jobs", &format!("Host: {host}\r\n"), b"");
        assert_eq!(status, 403, "Host {host:?}: {v}");
    }
    for host in [addr.as_str(), "localhost", "detumble.lab:8080", "127.0.0.1"] {
        assert_eq!(raw_status(&url, "GET /api/jobs", &format!("Host: {host}\r\n"), b""), 200, "Host {host}");
    }
    // the page's own requests (its Origin, sent or not) are answered
    assert_eq!(raw_status(&url, "GET /api/jobs", &format!("Origin: http://{addr}\r\n"), b""), 200);
    assert_eq!(raw_status(&url, "GET /", "", b""), 200);
    // the terminal's cancel
    let o = detumble(&["jobs", "000002", "--cancel", "--server", &url]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (_, job) = get(&format!("{url}/api/jobs/000002"), None);
    assert!(job["state"] == "cancelled" || job["cancel_requested"] == true, "{job}");
}

/// Raise this process's soft limit of open files to `n` (the test holds many sockets).
fn at_least_open_files(n: u64) {
    let mut lim = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    assert_eq!(unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) }, 0);
    if lim.rlim_cur < n {
        assert!(lim.rlim_max >= n, "this test needs `ulimit -Hn` ≥ {n}");
        lim.rlim_cur = n;
        assert_eq!(unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &lim) }, 0);
    }
}

/// `n` connections to `url`, each with half a request's head sent.
fn half_sent(url: &str, n: usize) -> Vec<TcpStream> {
    let addr: std::net::SocketAddr = url.trim_start_matches("http://").parse().unwrap();
    (0..n)
        .filter_map(|_| {
            let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(5)).ok()?;
            s.write_all(b"GET /api/jobs HTTP/1.1\r\nHost: 127.0.0.1\r\n").ok()?;
            Some(s)
        })
        .collect()
}

#[test]
fn idle_half_sent_connections_neither_starve_the_api_nor_hold_off_sigterm() {
    let dir = tmp("serve", "slow");
    let root = dir.join("root");
    at_least_open_files(4096);
    let server = Serve::start_under("ulimit -n 1024", &root, "127.0.0.1:0", &["--client-timeout-secs", "1"]);
    let url = server.url.clone();
    let idle = half_sent(&url, 1100);
    assert!(idle.len() >= 1050, "{} connections opened", idle.len());
    let t0 = Instant::now();
    let (status, _) = get(&format!("{url}/api/jobs"), None);
    let answered = t0.elapsed();
    assert_eq!(status, 200);
    assert!(answered < Duration::from_secs(15), "answered after {answered:?}");
    eprintln!("1100 idle connections: answered after {:.2} s", answered.as_secs_f64());
    drop(idle);
    // a body that stops midway: 408 once the client timeout is over
    let t0 = Instant::now();
    let mut s = TcpStream::connect(url.trim_start_matches("http://")).unwrap();
    let head =
        "POST /api/jobs HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/toml\r\nContent-Length: 100\r\n\r\n";
    s.write_all(format!("{head}[study]\n").as_bytes()).unwrap();
    let mut reply = String::new();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let _ = s.read_to_string(&mut reply);
    assert!(reply.starts_with("HTTP/1.1 408") && reply.contains("\"error\""), "{reply}");
    assert!(t0.elapsed() < Duration::from_secs(10), "{:?}", t0.elapsed());
    // SIGTERM with half-sent requests open: it ends within its bound, the root's lock let go
    let idle = half_sent(&url, 300);
    let took = server.terminate(15);
    eprintln!("SIGTERM with {} idle connections: exited after {:.2} s", idle.len(), took.as_secs_f64());
    let again = Serve::start(&root, "127.0.0.1:0", &[]);
    assert_eq!(get(&format!("{}/api/jobs", again.url), None).0, 200, "a new server holds the root");
}

/// Run `detumble args`: its output, or a failure if it takes more than `secs` s.
fn detumble_within(args: &[&str], secs: u64) -> std::process::Output {
    let mut child = Command::new(bin());
    child.args(args).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    let mut child = child.spawn().unwrap();
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > Duration::from_secs(secs) {
            let _ = child.kill();
            panic!("detumble {args:?} still running after {secs} s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

#[test]
fn a_fifo_as_the_urdf_is_refused_at_once_by_validate_run_and_the_server() {
    let dir = tmp("serve", "fifo");
    let root = dir.join("root");
    let fifo = dir.join("arm.urdf");
    let made = Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(made.success());
    let text = std::fs::read_to_string(crate::common::root().join("studies/urdf_panda_fixed.toml")).unwrap();
    let text = text.replace("urdf = \"../models/panda_arm.urdf\"", &format!("urdf = {:?}", fifo.to_str().unwrap()));
    assert!(text.contains("arm.urdf"));
    let file = write(&dir, "fifo.toml", &text);
    let (file, out) = (file.to_str().unwrap(), dir.join("out"));
    for args in [&["validate", file][..], &["run", file, "--out", out.to_str().unwrap()]] {
        let o = detumble_within(args, 20);
        let (cmd, err) = (args[0], String::from_utf8_lossy(&o.stderr));
        assert_eq!(o.status.code(), Some(2), "{cmd}: {err}");
        assert!(err.contains("plant.urdf") && err.contains("not a regular file"), "{cmd}: {err}");
    }
    let server = Serve::start(&root, "127.0.0.1:0", &[]);
    let url = server.url.clone();
    let t0 = Instant::now();
    for _ in 0..40 {
        let (status, v) = post(&format!("{url}/api/jobs"), &text, None);
        assert_eq!((status, v["key"].as_str()), (400, Some("plant.urdf")), "{v}");
    }
    assert!(t0.elapsed() < Duration::from_secs(20), "40 refusals took {:?}", t0.elapsed());
    let (status, v) = post(&format!("{url}/api/jobs"), &mock_study("after_fifo", 2, 1e-3), None);
    assert_eq!(status, 201, "{v}");
    server.terminate(15);
    let again = Serve::start(&root, "127.0.0.1:0", &[]);
    assert_eq!(get(&format!("{}/api/jobs", again.url), None).0, 200, "a new server holds the root");
}

#[test]
fn every_error_is_json_a_stopped_worker_is_said_and_journal_ids_are_checked() {
    let dir = tmp("serve", "errors");
    let root = dir.join("root");
    std::fs::create_dir_all(root.join("queue")).unwrap();
    // a record whose id would lead out of the root, and its file: skipped, left as they are
    let mut record = serde_json::json!({
        "id": "../../escaped", "kind": "run", "name": "escaped", "state": "queued",
        "submitted_unix_s": 1.0, "started_unix_s": null, "finished_unix_s": null, "starts": 0,
        "exit_code": null, "message": null, "cancel_requested": false
    });
    std::fs::write(root.join("queue/000001.json"), record.to_string()).unwrap();
    std::fs::write(root.join("queue/000001.toml"), mock_study("escaped", 2, 1e-3)).unwrap();
    // a record with control characters in its name (a file written by hand, or by an
    // older server): printed escaped by the log and by `jobs`
    record["id"] = "000002".into();
    record["name"] = "evil\u{1b}]0;owned\u{7}\nforged line\u{9b}".into();
    std::fs::write(root.join("queue/000002.json"), record.to_string()).unwrap();
    std::fs::write(root.join("queue/000002.toml"), mock_study("evil", 2, 1e-3)).unwrap();
    // the next job's log is a folder: its worker stops on an error
    std::fs::create_dir_all(root.join("queue/000003.log")).unwrap();
    let server = Serve::start(&root, "127.0.0.1:0", &[]);
    let url = server.url.clone();
    assert!(server.before.iter().any(|l| l.contains("000001.json: skipped")), "{:?}", server.before);
    let started = server.log_line("job 000002", 60);
    assert!(started.contains("evil\\u001b]0;owned\\u0007\\u000aforged line\\u009b"), "{started}");
    assert!(!started.chars().any(char::is_control), "{started:?}");
    wait_for(&url, "000002", "ended", |j| j["state"] == "done");
    let (_, jobs) = get(&format!("{url}/api/jobs"), None);
    let ids: Vec<&str> = jobs.as_array().unwrap().iter().map(|j| j["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["000002"], "{jobs}");
    assert!(root.join("queue/000001.toml").exists() && !dir.join("escaped").exists());
    for args in [&["jobs", "--server", &url][..], &["jobs", "000002", "--server", &url]] {
        let o = detumble(args);
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success() && out.contains("evil\\u001b]0;owned"), "{args:?}: {out}");
        assert!(!out.chars().any(|c| c.is_control() && c != '\n' && c != '\t'), "{args:?}: {out:?}");
        assert!(!out.contains("\nforged"), "{out}");
    }

    // 413, a body that is not UTF-8, 405, a path that is not UTF-8: the API's JSON error
    let toml = "Content-Type: application/toml\r\n";
    let big = format!("# {}\n", "x".repeat(2 << 20));
    for (line, body, want) in [
        ("POST /api/jobs", big.as_bytes(), 413),
        ("POST /api/jobs", &b"[study]\nname = \"\xff\xfe\"\n"[..], 400),
        ("GET /api/jobs/000002/cancel", &b""[..], 405),
        ("GET /api/jobs/%FF", &b""[..], 404),
    ] {
        let (status, v) = raw_json(&url, line, toml, body);
        assert!(status == want || (want == 404 && status == 400), "{line}: {status} {v}");
        assert!(v["error"].as_str().is_some_and(|e| !e.is_empty()), "{line}: {v}");
    }

    // a worker stopped on an error: said by the health route, and submissions refused
    assert_eq!(get(&format!("{url}/api/health"), None), (200, serde_json::json!({"ok": true})));
    let (status, v) = post(&format!("{url}/api/jobs"), &mock_study("stops", 2, 1e-3), None);
    assert_eq!(status, 201, "{v}");
    server.log_line("a worker stopped", 60);
    let (status, v) = get(&format!("{url}/api/health"), None);
    assert!(status == 503 && v["error"].as_str().unwrap().contains("000003.log"), "{status} {v}");
    let (status, v) = post(&format!("{url}/api/jobs"), &mock_study("never_runs", 2, 1e-3), None);
    assert!(status == 503 && v["error"].as_str().unwrap().contains("restart"), "{status} {v}");
    let file = write(&dir, "s.toml", &mock_study("refused", 2, 1e-3));
    let o = detumble(&["submit", file.to_str().unwrap(), "--server", &url]);
    assert_eq!(o.status.code(), Some(1), "{}", String::from_utf8_lossy(&o.stderr));

    // what `submit` prints of an answer is escaped too (a server that answers one request)
    let fake = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let fake_url = format!("http://{}", fake.local_addr().unwrap());
    let answering = std::thread::spawn(move || {
        let (mut s, _) = fake.accept().unwrap();
        let mut got = Vec::new();
        let mut buf = [0u8; 4096];
        while !String::from_utf8_lossy(&got).ends_with("band_rad = 0.05\n") {
            let n = s.read(&mut buf).unwrap();
            assert!(n > 0);
            got.extend_from_slice(&buf[..n]);
        }
        let body = serde_json::json!({"id": "000009\u{1b}[2J", "kind": "run", "name": "x\u{1b}]0;t\u{7}"}).to_string();
        let head =
            format!("HTTP/1.1 201 Created\r\nContent-Type: application/json\r\nContent-Length: {}\r\n", body.len());
        write!(s, "{head}Connection: close\r\n\r\n{body}").unwrap();
    });
    let o = detumble(&["submit", file.to_str().unwrap(), "--server", &fake_url]);
    answering.join().unwrap();
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{err}");
    assert_eq!(out.trim(), "000009\\u001b[2J");
    assert!(err.contains("\"x\\u001b]0;t\\u0007\"") && !err.trim().chars().any(char::is_control), "{err:?}");
}
