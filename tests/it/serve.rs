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
fn mock_study(name: &str, samples: u32, dt_s: f64) -> String {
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
struct Serve {
    child: Child,
    /// `http://127.0.0.1:<port>`.
    url: String,
}

impl Serve {
    /// Start a server on `bind` (port 0: any) with `extra` options; wait for its address.
    fn start(root: &Path, bind: &str, extra: &[&str]) -> Serve {
        let mut child = Command::new(bin())
            .args(["serve", "--root"])
            .arg(root)
            .args(["--bind", bind, "--workers", "1", "--threads", "2", "--flush-secs", "0.5"])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start detumble serve");
        let (tx, rx) = mpsc::channel();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let line = rx.recv_timeout(Duration::from_secs(60)).expect("the server says where it listens");
        let addr = line.split("listening on http://").nth(1).and_then(|r| r.split('/').next());
        let addr = addr.unwrap_or_else(|| panic!("unexpected first line: {line}"));
        let port = addr.rsplit(':').next().unwrap();
        Serve { child, url: format!("http://127.0.0.1:{port}") }
    }

    fn kill(mut self) {
        self.child.kill().unwrap(); // SIGKILL
        self.child.wait().unwrap();
    }
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder().http_status_as_error(false).build().into()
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

/// `POST url` with `body` (with `token`).
fn post(url: &str, body: &str, token: Option<&str>) -> (u16, Value) {
    let mut r = agent().post(url);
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
/// extra header lines; `body` is sent by another thread while the answer is read, as
/// curl does (the server may answer before it has read it all).
fn raw_status(url: &str, request_line: &str, head: &str, body: &[u8]) -> u16 {
    let addr = url.trim_start_matches("http://");
    let mut s = TcpStream::connect(addr).unwrap();
    let length = if body.is_empty() { String::new() } else { format!("Content-Length: {}\r\n", body.len()) };
    write!(s, "{request_line} HTTP/1.1\r\nHost: {addr}\r\n{head}{length}Connection: close\r\n\r\n").unwrap();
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
    reply.split(' ').nth(1).and_then(|c| c.parse().ok()).unwrap_or(0)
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
    let auth = format!("Authorization: Bearer {token}\r\n");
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
