//! `detumble report`: the headline and verdict tables recomputed with DuckDB from the
//! Parquet (python3 `duckdb`), the pages of `default` and of a reduced
//! `eps_pulse_sweep_2link` (2 replicates instead of 16, otherwise the shipped study) loaded
//! in headless Chromium, a partial folder reported under its banner, the folders it
//! refuses, and no number a person reads with more than 5 significant digits. DuckDB and
//! Chromium are required (`.ci/install`): a missing one fails.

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

/// The Python helpers of [`RECOMPUTE`] and [`HEADLINE`]: a number as `detumble::number`
/// prints it (4 significant digits, thin-space thousands, `%`) checked against DuckDB's.
const SAME: &str = r#"
import re, sys, duckdb
md = open(sys.argv[1]).read()
def parse(s):
    assert re.fullmatch(r"-?[0-9][0-9\u202f]*(\.[0-9]+)?(e-?[0-9]+)?( %)?", s), f"not a number: {s!r}"
    v = float(s.removesuffix(" %").replace("\u202f", ""))
    return v / 100 if s.endswith(" %") else v
def same(shown, value, what):
    if shown == "–":
        assert value is None, f"{what}: shown –, DuckDB {value}"
        return
    assert value is not None and abs(parse(shown) - value) <= 5.001e-4 * abs(value) + 1e-12, f"{what}: shown {shown}, DuckDB {value}"
def run(query):
    con = duckdb.connect()
    stmts = [s for s in query.split(";\n") if s.strip()]
    for s in stmts[:-1]:
        con.execute(s)
    res = con.execute(stmts[-1]).fetchall()
    cols = [d[0] for d in con.description]
    return [dict(zip(cols, r)) for r in res], cols
def table(sec):
    lines = sec.split("\n")
    head = next(i for i, l in enumerate(lines) if l.startswith("| "))
    header = [c.strip() for c in lines[head].strip("|").split(" | ")]
    rows = []
    for l in lines[head + 2:]:
        if not l.startswith("| "):
            break
        rows.append(dict(zip(header, [c.strip() for c in l.strip()[2:-2].split(" | ")])))
    return rows, sec.split("```sql\n", 1)[1].split("\n```", 1)[0]
checked = 0
"#;

/// Reads `report.md`; for every table under a `### Verdict` heading runs the DuckDB query
/// printed after it and checks each number of the table against the query's, to the
/// printed precision, and the `better` column against the query's CI.
const RECOMPUTE: &str = r#"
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
    res, cols = run(query)
    res = [[d[c] for c in cols] for d in res]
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

/// Reads `report.md`; for every table under a `### Headline` heading runs the DuckDB query
/// printed after it and checks the point values of each row (a, b, a − b, a / b; the mean's
/// CI and win rate) and its `better` column (the mean's and the max's from DuckDB, a
/// quantile's from its bootstrap CI, which must hold the point value).
const HEADLINE: &str = r#"
for sec in md.split("\n### ")[1:]:
    title = sec.split("\n", 1)[0]
    if not title.startswith("Headline"):
        continue
    a, b = re.findall(r"`([^`]+)` \(a\)", title)[0], re.findall(r"`([^`]+)` \(b\)", title)[0]
    rows, query = table(sec)
    res, cols = run(query)
    got = {d["metric"]: d for d in res}
    for cell in rows:
        d = got[cell["column"].strip("`")]
        st = cell["statistic"]
        what = f"{title} {cell['column']} {st}"
        assert int(cell["pairs"]) == d["n"], what
        if st == "mean":
            va, vb, lo, hi = d["mean_a"], d["mean_b"], d["ci95_low"], d["ci95_high"]
            same(cell["a − b"], d["mean_diff"], what + " a − b")
            same(cell["win rate of a"], float(d["win_rate_a"]), what + " win rate")
            ci = cell["95 % CI"].strip("[]").split(", ")
            same(ci[0], lo, what + " ci low")
            same(ci[1], hi, what + " ci high")
        elif st == "max":
            va, vb = d["max_a"], d["max_b"]
            lo = hi = va - vb
            assert cell["95 % CI"] == "–", what
        else:
            va, vb = d[st + "_a"], d[st + "_b"]
            lo, hi = (parse(x) for x in cell["95 % CI"].strip("[]").split(", "))
            assert lo <= parse(cell["a − b"]) <= hi, f"{what}: the bootstrap CI {lo, hi} holds the point value"
        same(cell["a"], va, what + " a")
        same(cell["b"], vb, what + " b")
        same(cell["a − b"], va - vb, what + " a − b")
        same(cell["a / b"], va / vb if vb != 0 else None, what + " a / b")
        better = a if hi < 0 else b if lo > 0 else "no clear difference"
        assert cell["better"] == better, f"{what}: better {cell['better']} vs {better}"
        checked += 1
print(checked)
"#;

fn recompute(script: &str, md: &Path) -> usize {
    let o = Command::new("python3")
        .arg("-c")
        .arg(format!("{SAME}{script}"))
        .arg(md)
        .output()
        .expect("python3 (with duckdb) runs");
    assert!(o.status.success(), "DuckDB recomputation failed:\n{}", stderr(&o));
    String::from_utf8_lossy(&o.stdout).trim().parse().unwrap()
}

fn recompute_verdicts(md: &Path) -> usize {
    recompute(RECOMPUTE, md)
}

/// The headline's numbers, recomputed by DuckDB: the rows checked.
fn recompute_headlines(md: &Path) -> usize {
    recompute(HEADLINE, md)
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
        // the headline: mean, p95 and max of every headline metric (failure rate aside)
        assert_eq!(recompute_headlines(&out.join("report.md")), 3 * (judged - 1), "{}", folder.display());
    }
}

/// The headline opens the study's section, before the verdict, with one sentence per
/// metric and the failures; `--headline` chooses the statistics, and a bad one is refused
/// naming the flag (exit 2, nothing written).
#[test]
fn the_report_opens_with_the_headline_and_headline_chooses_its_statistics() {
    let s = studies();
    let dir = tmp("report", "headline");
    let out = dir.join("chosen");
    let o = detumble(&[
        "report",
        s.mock_paired.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--headline",
        "rms_error_rad=p50,p99,max",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let (head, verdict) = (md.find("## Headline").unwrap(), md.find("## Verdict").unwrap());
    assert!(head < verdict, "the headline first");
    let section = &md[head..verdict];
    assert!(section.contains("Failures (runs of a feasible design not ok): `stiff`"), "{section}");
    assert!(section.contains("at p50") && section.contains("in the worst case, max,"), "{section}");
    assert!(!section.contains("on the mean") && section.contains("| p99 |"), "{section}");
    assert_eq!(recompute_headlines(&out.join("report.md")), 3);
    for (bad, why) in [("rms_error_rad=median", "unknown statistic `median`"), ("no_such=mean", "no metric `no_such`")]
    {
        let out = dir.join("bad");
        let o =
            detumble(&["report", s.mock_paired.to_str().unwrap(), "--out", out.to_str().unwrap(), "--headline", bad]);
        assert_eq!(code(&o), 2, "{}", stderr(&o));
        assert!(stderr(&o).contains("--headline") && stderr(&o).contains(why), "{}", stderr(&o));
        assert!(!out.exists());
    }
}

/// A folder with a third of its runs is reported: a banner with the runs there, every
/// statistic over them, exit 0. Shard 1/3 holds no pair (run_id = 2 · scenario_id +
/// controller): the headline says so; a third of the chunks of a full run (a run killed
/// twice) keeps its pairs: the headline and verdicts recomputed by DuckDB.
#[test]
fn a_partial_folder_is_reported_under_a_banner_over_the_runs_it_holds() {
    let dir = tmp("report", "partial");
    let study = root().join("tests/data/mock_paired.toml");
    let shard = dir.join("shard");
    run_study(&study, &shard, &["--shard", "1/3"]);
    let out = dir.join("out-shard");
    let o = report(&[&shard], &out);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stderr(&o).contains("(1 partial)"), "{}", stderr(&o));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("> **Partial results: 800 of 2400 runs."), "{md}");
    assert!(md.contains("No scenario yet where both `stiff` and `weak` ran ok"), "{md}");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("<p class=\"banner\"><strong>Partial results: 800 of 2400 runs."));
    // a third of the chunks of a full run
    let chunks = dir.join("chunks");
    run_study(&study, &chunks, &["--threads", "1", "--chunk-rows", "200"]);
    let shard_dir = chunks.join("runs/shard-0-of-1");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&shard_dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    assert_eq!(files.iter().filter(|f| f.extension().is_some_and(|e| e == "parquet")).count(), 12, "{files:?}");
    for (i, f) in files.iter().filter(|f| f.extension().is_some_and(|e| e == "parquet")).enumerate() {
        if i % 3 != 0 {
            std::fs::remove_file(f).unwrap();
        }
    }
    let out = dir.join("out-chunks");
    let o = report(&[&chunks], &out);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("> **Partial results: 800 of 2400 runs."), "{md}");
    assert!(recompute_verdicts(&out.join("report.md")) > 3);
    assert_eq!(recompute_headlines(&out.join("report.md")), 3 * 2);
}

/// The numbers of `text` with more than 5 significant digits (a decimal point or an
/// exponent: integers such as run ids and seeds are not measured values), outside the
/// DuckDB queries (```sql blocks).
fn long_numbers(text: &str) -> Vec<String> {
    let prose: String = text
        .split("```sql")
        .enumerate()
        .map(|(i, p)| if i == 0 { p } else { p.split_once("```").map_or("", |x| x.1) })
        .collect();
    prose
        .split(|c: char| !(c.is_ascii_digit() || c == '.' || c == 'e' || c == '-'))
        .map(|t| t.trim_start_matches(['-', 'e', '.']).trim_end_matches(['-', 'e', '.']))
        .filter(|t| t.starts_with(|c: char| c.is_ascii_digit()))
        .filter(|t| {
            let mantissa = t.split('e').next().unwrap();
            let float = mantissa.contains('.') || t.contains('e');
            let digits: String = mantissa.chars().filter(char::is_ascii_digit).collect();
            float && !mantissa.contains('-') && digits.trim_start_matches('0').len() > 5
        })
        .map(String::from)
        .collect()
}

/// Every text a person reads goes through `detumble::number`: the report, `summary.md` and
/// the final lines of `run`, `summarize`, `sensitivity` and `report` hold no number with more than 5
/// significant digits (the check itself finds one).
#[test]
fn no_number_a_person_reads_has_more_than_five_significant_digits() {
    assert_eq!(
        long_numbers("J = 0.559903673817141, 1.4953089574821816e-2 and 3.3409/s"),
        ["0.559903673817141", "1.4953089574821816e-2"]
    );
    assert!(
        long_numbers("0.5599 [12\u{202f}350, 1.235e-5] run 123456789 v0.1.0 ```sql\n0.123456789\n``` 15 %").is_empty()
    );
    let s = studies();
    let dir = tmp("report", "digits");
    let mut texts: Vec<(String, String)> = Vec::new();
    for folder in [&s.default, &s.mock_paired, &s.eps_pulse] {
        let out = dir.join(folder.file_name().unwrap());
        let o = report(&[folder], &out);
        texts.push((format!("report of {}", folder.display()), stderr(&o)));
        texts.push((format!("{}/report.md", out.display()), std::fs::read_to_string(out.join("report.md")).unwrap()));
        let o = detumble(&["summarize", folder.to_str().unwrap(), "--out", out.join("summary").to_str().unwrap()]);
        texts.push((format!("summarize {}", folder.display()), stderr(&o) + &String::from_utf8_lossy(&o.stdout)));
        texts.push((
            format!("{}/summary.md", out.display()),
            std::fs::read_to_string(out.join("summary/summary.md")).unwrap(),
        ));
    }
    let saltelli = dir.join("saltelli");
    let o = detumble(&[
        "run",
        root().join("tests/data/mock_saltelli.toml").to_str().unwrap(),
        "--out",
        saltelli.to_str().unwrap(),
    ]);
    texts.push(("run of mock_saltelli".into(), stderr(&o)));
    let o = detumble(&["sensitivity", saltelli.to_str().unwrap()]);
    texts.push(("sensitivity of mock_saltelli".into(), stderr(&o) + &String::from_utf8_lossy(&o.stdout)));
    for (what, text) in &texts {
        assert!(text.len() > 20, "{what}: {text}");
        let long = long_numbers(text);
        assert!(long.is_empty(), "{what}: {long:?}");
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
        // kept as a test artefact: the page's top (the headline) as a person sees it
        let shots = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("report-screenshots");
        std::fs::create_dir_all(&shots).unwrap();
        let png = shots.join(format!("{}.png", folder.file_name().unwrap().to_str().unwrap()));
        let _ = std::fs::remove_file(&png);
        let o = Command::new("chromium")
            .args(["--headless", "--no-sandbox", "--disable-gpu", "--window-size=1200,1600"])
            .arg(format!("--screenshot={}", png.display()))
            .arg(format!("file://{}", out.join("report.html").display()))
            .output()
            .expect("chromium runs");
        let size = std::fs::metadata(&png).map_or(0, |m| m.len());
        assert!(size > 10_000, "{}: screenshot of {size} bytes\n{}", png.display(), stderr(&o));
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
fn an_empty_or_foreign_folder_is_refused_and_nothing_is_written() {
    let dir = tmp("report", "refused");
    let half = dir.join("half");
    assert_eq!(run_study(&root().join("tests/data/mock_saltelli.toml"), &half, &["--shard", "0/2"]), 0);
    let empty = dir.join("empty");
    std::fs::create_dir_all(empty.join("runs")).unwrap();
    std::fs::copy(half.join("manifest.json"), empty.join("manifest.json")).unwrap();
    let foreign = dir.join("foreign");
    std::fs::create_dir_all(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), "not results").unwrap();
    for (folder, why) in [(&empty, "holds no run"), (&foreign, "not a results folder")] {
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
        assert_eq!(&detumble::number::num(m[metric].as_f64().unwrap()), value, "{row:?}");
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
