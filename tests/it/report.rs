//! `detumble report`: the verdict tables recomputed with DuckDB from the Parquet (python3
//! `duckdb`), the pages of `default` and of a reduced `eps_pulse_sweep_2link` (2 replicates
//! instead of 16, otherwise the shipped study) loaded in headless Chromium, and the folders
//! it refuses. DuckDB and Chromium are required (`.ci/install`): a missing one fails.

use crate::common::{detumble, root, tmp};

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

fn code(o: &Output) -> i32 {
    o.status.code().expect("exit code")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn run_study(study: &Path, out: &Path, extra: &[&str]) -> i32 {
    let mut a = vec!["run", study.to_str().unwrap(), "--out", out.to_str().unwrap()];
    a.extend_from_slice(extra);
    let o = detumble(&a);
    assert!(matches!(code(&o), 0 | 3), "{}", stderr(&o));
    code(&o)
}

/// Results folders made once for the whole test binary (in the target's temp dir, remade each time).
struct Studies {
    default: PathBuf,
    eps_pulse: PathBuf,
    mock_paired: PathBuf,
}

fn studies() -> &'static Studies {
    static S: OnceLock<Studies> = OnceLock::new();
    S.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("report-studies");
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let shipped = std::fs::read_to_string(root().join("studies/eps_pulse_sweep_2link.toml")).unwrap();
        assert!(shipped.contains("\nreplicates = 16\n"));
        let reduced = dir.join("eps_pulse_sweep_2link_2_replicates.toml");
        std::fs::write(&reduced, shipped.replace("\nreplicates = 16\n", "\nreplicates = 2\n")).unwrap();
        let s = Studies {
            default: dir.join("default"),
            eps_pulse: dir.join("eps_pulse"),
            mock_paired: dir.join("mock_paired"),
        };
        run_study(Path::new("default"), &s.default, &[]);
        run_study(&reduced, &s.eps_pulse, &[]);
        assert_eq!(run_study(&root().join("tests/data/mock_paired.toml"), &s.mock_paired, &[]), 3, "some runs diverge");
        s
    })
}

fn report(folders: &[&Path], out: &Path) -> Output {
    let mut a = vec!["report"];
    a.extend(folders.iter().map(|f| f.to_str().unwrap()));
    a.extend(["--out", out.to_str().unwrap()]);
    detumble(&a)
}

/// Reads `report.md`; for every table under a `### Verdict` heading runs the DuckDB query
/// printed after it and checks each number of the table against the query's, to the
/// printed precision, and the `better` column against the query's CI.
const RECOMPUTE: &str = r#"
import re, sys, duckdb
md = open(sys.argv[1]).read()
def tol(s):
    m = re.fullmatch(r"-?\d+\.(\d+)(?:e(-?\d+))?", s)
    assert m, f"not a number: {s!r}"
    return 0.5 * 10 ** -len(m.group(1)) * 10 ** int(m.group(2) or 0) * 1.0001 + 1e-12
def same(shown, value, what):
    if shown == "–":
        assert value is None, f"{what}: shown –, DuckDB {value}"
        return
    assert value is not None and abs(float(shown) - value) <= tol(shown), f"{what}: shown {shown}, DuckDB {value}"
checked = 0
for sec in md.split("\n### ")[1:]:
    title = sec.split("\n", 1)[0]
    if not title.startswith("Verdict"):
        continue
    lines = sec.split("\n")
    head = next(i for i, l in enumerate(lines) if l.startswith("| "))
    header = [c.strip() for c in lines[head].strip("|").split(" | ")]
    rows = []
    for l in lines[head + 2:]:
        if not l.startswith("| "):
            break
        rows.append([c.strip() for c in l.strip()[2:-2].split(" | ")])
    query = sec.split("```sql\n", 1)[1].split("\n```", 1)[0]
    a, b = re.findall(r"`([^`]+)` \(([ab])\)", title)[0][0], re.findall(r"`([^`]+)` \(b\)", title)[0]
    con = duckdb.connect()
    stmts = [s for s in query.split(";\n") if s.strip()]
    for s in stmts[:-1]:
        con.execute(s)
    res = con.execute(stmts[-1]).fetchall()
    cols = [d[0] for d in con.description]
    per_point = "design_point" in cols
    got = {}
    for r in res:
        d = dict(zip(cols, r))
        got[(d["design_point"] if per_point else None, d["metric"])] = d
    assert len(got) == len(rows), f"{title}: {len(rows)} rows shown, {len(got)} from DuckDB"
    for row in rows:
        cell = dict(zip(header, row))
        key = (int(cell["design point"]) if per_point else None, cell["column"].strip("`"))
        d = got[key]
        what = f"{title} {key}"
        assert int(cell["pairs"]) == d["n"], f"{what}: pairs {cell['pairs']} vs {d['n']}"
        same(cell["mean a − b"], d["mean_diff"], what + " mean")
        lo, hi = cell["95 % CI"].strip("[]").split(", ")
        same(lo, d["ci95_low"], what + " ci low")
        same(hi, d["ci95_high"], what + " ci high")
        same(cell["win rate of a"], float(d["win_rate_a"]), what + " win rate")
        same(cell["median a / b"], d["median_ratio"], what + " median ratio")
        low, high = d["ci95_low"], d["ci95_high"]
        better = a if high is not None and high < 0 else b if low is not None and low > 0 else "no clear difference"
        assert cell["better"] == better, f"{what}: better {cell['better']} vs {better}"
        checked += 1
print(checked)
"#;

fn recompute_verdicts(md: &Path) -> usize {
    let o = Command::new("python3").arg("-c").arg(RECOMPUTE).arg(md).output().expect("python3 (with duckdb) runs");
    assert!(o.status.success(), "DuckDB recomputation failed:\n{}", stderr(&o));
    String::from_utf8_lossy(&o.stdout).trim().parse().unwrap()
}

#[test]
fn every_number_of_the_verdict_tables_is_recomputed_by_duckdb() {
    let s = studies();
    let dir = tmp("report", "duckdb");
    for (folder, judged) in [(&s.default, 6), (&s.mock_paired, 3)] {
        let out = dir.join(folder.file_name().unwrap());
        let o = report(&[folder], &out);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        let n = recompute_verdicts(&out.join("report.md"));
        let points = if folder == &s.default { 20 } else { 300 };
        assert!(n >= judged + points, "{}: {n} rows, overall and per design point", folder.display());
    }
}

/// Wrap `page` with a script that, once loaded, lists every `<svg>` without drawn extent
/// and every `<img>` not decoded, and every error event, into `<pre id="check">`.
fn checked_copy(page: &Path, to: &Path) {
    let html = std::fs::read_to_string(page).unwrap();
    let probe = r#"<script>
window.__errors = [];
window.addEventListener('error', e => window.__errors.push(String(e.message || e.target.outerHTML)), true);
window.addEventListener('load', () => {
  const bad = [];
  document.querySelectorAll('svg').forEach((s, i) => { const b = s.getBBox(); if (!(b.width > 0 && b.height > 0)) bad.push('svg ' + i); });
  document.querySelectorAll('img').forEach((m, i) => { if (!(m.complete && m.naturalWidth > 0)) bad.push('img ' + i); });
  const pre = document.createElement('pre');
  pre.id = 'check';
  pre.textContent = 'CHECK svgs=' + document.querySelectorAll('svg').length + ' bad=[' + bad.join(',') + '] errors=[' + window.__errors.join(',') + ']';
  document.body.appendChild(pre);
});
</script>"#;
    std::fs::write(to, html.replacen("<head>", &format!("<head>\n{probe}"), 1)).unwrap();
}

/// Load a page in headless Chromium: (the probe's line, Chromium's stderr).
fn load_in_chromium(page: &Path) -> (String, String) {
    let o = Command::new("chromium")
        .args(["--headless", "--disable-gpu", "--no-sandbox", "--enable-logging=stderr", "--v=0"])
        .args(["--virtual-time-budget=10000", "--dump-dom"])
        .arg(format!("file://{}", page.display()))
        .output()
        .expect("chromium (Debian package `chromium`, installed by .ci/install) runs");
    let dom = String::from_utf8_lossy(&o.stdout).into_owned();
    let check = dom.split("<pre id=\"check\">").nth(1).and_then(|r| r.split("</pre>").next()).unwrap_or("");
    let check = check.to_string();
    (check, stderr(&o))
}

fn assert_page_ok(page: &Path, min_svgs: usize) {
    let probe = page.with_file_name("checked.html");
    checked_copy(page, &probe);
    let (check, log) = load_in_chromium(&probe);
    let svgs: usize =
        check.split("svgs=").nth(1).and_then(|r| r.split(' ').next()).and_then(|n| n.parse().ok()).unwrap_or(0);
    assert!(check.contains("bad=[] errors=[]") && svgs >= min_svgs, "{}: {check}\n{log}", page.display());
    let console: Vec<&str> = log.lines().filter(|l| l.contains("CONSOLE")).collect();
    assert!(console.is_empty(), "{}: console messages {console:?}", page.display());
}

#[test]
fn the_reports_of_default_and_eps_pulse_sweep_open_in_headless_chromium() {
    let s = studies();
    let dir = tmp("report", "chromium");
    for (folder, factor) in [(&s.default, "pulses amplitude (N·m)"), (&s.eps_pulse, "pulse amplitude (N·m)")] {
        let out = dir.join(folder.file_name().unwrap());
        let o = report(&[folder], &out);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        let html = std::fs::read_to_string(out.join("report.html")).unwrap();
        assert!(!html.contains("src=\"http") && !html.contains("<link") && !html.contains("url(http"), "no network");
        assert!(html.contains(factor) && html.contains("plant ε"), "factors in words with units");
        assert!(!html.contains("ee_rms_error_m") && !html.contains("distribution of not recovered"), "2-link only");
        assert_page_ok(&out.join("report.html"), 20);
    }
    // the probe can fail: a broken image is reported
    let broken = dir.join("broken.html");
    std::fs::write(&broken, "<!DOCTYPE html><html><head></head><body><img src=\"missing.png\"></body></html>").unwrap();
    let probe = dir.join("checked.html");
    checked_copy(&broken, &probe);
    let (check, _) = load_in_chromium(&probe);
    assert!(check.contains("bad=[img 0]"), "{check}");
}

#[test]
fn two_folders_are_reported_together_with_a_table_across_them() {
    let s = studies();
    let dir = tmp("report", "two");
    let out = dir.join("out");
    let o = report(&[&s.default, &s.eps_pulse], &out);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("# Study \"default\"") && md.contains("# Study \"eps_pulse_sweep_2link\""));
    assert!(md.contains("# Across the folders"));
    let figures = std::fs::read_dir(out.join("figures")).unwrap().count();
    assert_eq!(figures, md.matches("](figures/").count(), "every figure of the Markdown is a file");
}

#[test]
fn an_incomplete_empty_or_foreign_folder_is_refused_and_nothing_is_written() {
    let dir = tmp("report", "refused");
    let half = dir.join("half");
    assert_eq!(run_study(&root().join("tests/data/mock_saltelli.toml"), &half, &["--shard", "0/2"]), 0);
    let empty = dir.join("empty");
    std::fs::create_dir_all(empty.join("runs")).unwrap();
    std::fs::copy(half.join("manifest.json"), empty.join("manifest.json")).unwrap();
    let foreign = dir.join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), "not results").unwrap();
    for (folder, why) in
        [(&half, "incomplete: 160 of 320 runs"), (&empty, "holds no run"), (&foreign, "not a results folder")]
    {
        let out = dir.join("out");
        let o = report(&[folder], &out);
        assert_eq!(code(&o), 4, "{}", stderr(&o));
        assert!(stderr(&o).contains(why) && stderr(&o).contains(folder.to_str().unwrap()), "{}", stderr(&o));
        assert!(!out.exists(), "nothing written for {}", folder.display());
    }
}

/// The rows of the Markdown table that follows the heading `## {title}` of `md`, as cells.
fn table_after(md: &str, title: &str) -> Vec<Vec<String>> {
    let sec = md.split(&format!("\n## {title}\n")).nth(1).unwrap_or_else(|| panic!("no section {title}"));
    let sec = sec.split("\n## ").next().unwrap();
    let rows = sec.lines().skip_while(|l| !l.starts_with("| ")).skip(2).take_while(|l| l.starts_with("| "));
    rows.map(|l| l.trim()[2..l.trim().len() - 2].split(" | ").map(str::to_string).collect()).collect()
}

/// The command of a report's "replay it" cell, run with its `--out` under `dir` and no
/// figures: the replay's `metrics.json`.
fn replay(cell: &str, dir: &Path) -> serde_json::Value {
    let cmd = cell.trim_matches('`');
    let args: Vec<&str> = cmd.split(' ').collect();
    assert_eq!(&args[..2], ["detumble", "simulate"], "{cell}");
    let out = dir.join(args[args.len() - 1]);
    let mut a: Vec<&str> = args[1..args.len() - 1].to_vec();
    a.extend([out.to_str().unwrap(), "--no-figures"]);
    let o = detumble(&a);
    assert_eq!(code(&o), 0, "{cmd}: {}", stderr(&o));
    serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap()
}

/// The failure map and the worst runs print the command that replays each (issue 27
/// point 4); run, it gives the row's value and status.
#[test]
fn the_failure_map_and_the_worst_runs_print_the_command_that_replays_them() {
    let dir = tmp("report", "replay");
    let study = root().join("tests/data/sim_paired_short.toml");
    let ok = dir.join("ok");
    assert_eq!(run_study(&study, &ok, &[]), 0);
    let page = dir.join("page-ok");
    let o = report(&[&ok], &page);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let md = std::fs::read_to_string(page.join("report.md")).unwrap();
    let worst = table_after(&md, "Worst runs");
    assert!(worst.len() >= 2, "{md}");
    for row in &worst[..2] {
        let (metric, value) = (row[0].trim_matches('`'), &row[2]);
        let m = replay(row.last().unwrap(), &dir);
        assert_eq!((m["controller"].as_str(), m["status"].as_str()), (Some(row[1].as_str()), Some("ok")), "{row:?}");
        assert_eq!(&detumble::study::summary::fmt(m[metric].as_f64().unwrap()), value, "{row:?}");
    }
    // every run diverges at once: the failure map replays the first run of each point
    let text = std::fs::read_to_string(&study).unwrap().replace("[scenario]\n", "[scenario]\nmax_error = 1e-3\n");
    let diverging = dir.join("diverging.toml");
    std::fs::write(&diverging, text).unwrap();
    let failed = dir.join("failed");
    assert_eq!(run_study(&diverging, &failed, &[]), 3);
    let page = dir.join("page-failed");
    let o = report(&[&failed], &page);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let md = std::fs::read_to_string(page.join("report.md")).unwrap();
    let map = table_after(&md, "Failure map");
    assert!(!map.is_empty(), "{md}");
    let m = replay(map[0].last().unwrap(), &dir);
    assert_eq!(m["status"].as_str(), Some("diverged"), "{m}");
}
