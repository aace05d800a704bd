//! The comparison report of one or several folders, as [`Block`]s: per results folder its
//! overview (with a banner when it is partial: `220 of 320 runs`, every statistic over the
//! runs there), headline ([`super::headline`]), verdict, robustness curves, heatmap of the
//! paired difference, distributions,
//! Pareto view, failure map, Sobol indices (Saltelli designs) and the mean of every
//! metric; per tune folder its convergence and start against best, then its validation
//! folder as a results folder. Only the metric columns that apply to the plant (a value in
//! some run) appear, the overall columns (not per coordinate), flags never as a
//! distribution; labels are the metric descriptors' words with units.
//!
//! A folder is refused (exit 4, nothing written) when it is not a results or tune folder,
//! holds no run or has damaged, duplicate or foreign chunks; a partial one (a study still
//! running, or run by shards) is reported.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow_array::{Array, Float64Array, StringArray, UInt64Array};

use super::charts::{self, Band};
use super::document::{Block, Figure, Table};
use super::headline::{Choice, Headline, Statistic, headline, headline_query};
use super::verdict::{FAILURE_RATE, Judged, Verdict, headline_metrics, t975_macro, verdict_query, verdicts};
use crate::number::{num, percent, quantity_as};
use crate::sim::metrics::{column_info, unit_symbol};
use crate::study::StudyError;
use crate::study::sensitivity::sensitivity;
use crate::study::store::{self, col};
use crate::study::summary::{RunTable, percentile, stats};

/// A folder given to the report, read and checked.
#[derive(Debug)]
pub enum Folder {
    /// A results folder of `detumble run`.
    Results {
        /// Its path.
        path: PathBuf,
        /// Its runs.
        table: Box<RunTable>,
        /// `fail_reason` per row (None when ok).
        reasons: Vec<Option<String>>,
    },
    /// An output folder of `detumble tune`, with its validation results folder.
    Tune {
        /// Its path.
        path: PathBuf,
        /// `tune.json`.
        summary: serde_json::Value,
        /// (index, objective, status) of every evaluation of `history.parquet`.
        history: Vec<(u64, f64, String)>,
        /// `validation/`.
        validation: Box<Folder>,
    },
}

fn refuse(path: &Path, reason: impl Into<String>) -> StudyError {
    StudyError::Folder { path: path.to_path_buf(), reason: reason.into() }
}

/// Read a results or tune folder, refusing one the report cannot be made of (a partial
/// one is read: [`RunTable::incompleteness`] tells).
pub fn read_folder(path: &Path) -> Result<Folder, StudyError> {
    if path.join("tune.json").is_file() {
        return read_tune(path);
    }
    if !path.join("manifest.json").is_file() {
        return Err(refuse(path, "not a results folder (no manifest.json) nor a tune folder (no tune.json)"));
    }
    let table = RunTable::read(path)?;
    if table.is_empty() {
        return Err(refuse(path, "the results folder holds no run; `detumble run` on its study fills it"));
    }
    let reasons = fail_reasons(path, &table)?;
    Ok(Folder::Results { path: path.to_path_buf(), table: Box::new(table), reasons })
}

/// `fail_reason` per row of `t` (rows in run_id order).
fn fail_reasons(path: &Path, t: &RunTable) -> Result<Vec<Option<String>>, StudyError> {
    let mut by_id: BTreeMap<u64, String> = BTreeMap::new();
    for b in store::read_chunks(&store::chunk_files(path)?, Some(&["run_id", "fail_reason"]))? {
        let bad = || refuse(path, "chunk without run_id or fail_reason");
        let (ids, reasons) = (col::<UInt64Array>(&b, "run_id").ok_or_else(bad)?, col::<StringArray>(&b, "fail_reason"));
        let reasons = reasons.ok_or_else(bad)?;
        for i in (0..b.num_rows()).filter(|&i| !reasons.is_null(i)) {
            by_id.insert(ids.value(i), reasons.value(i).to_string());
        }
    }
    Ok(t.run_id.iter().map(|id| by_id.remove(id)).collect())
}

fn read_tune(path: &Path) -> Result<Folder, StudyError> {
    let json_path = path.join("tune.json");
    let text =
        std::fs::read_to_string(&json_path).map_err(|e| StudyError::Io { path: json_path.clone(), source: e })?;
    let summary: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| refuse(path, format!("tune.json is not valid JSON: {e}")))?;
    let history_path = path.join("history.parquet");
    if !history_path.is_file() {
        return Err(refuse(path, "a tune folder without history.parquet"));
    }
    let mut history = Vec::new();
    for b in store::read_chunks(&[history_path], Some(&["index", "status", "objective"]))? {
        let bad = || refuse(path, "history.parquet without index, status or objective");
        let idx = col::<UInt64Array>(&b, "index").ok_or_else(bad)?;
        let status = col::<StringArray>(&b, "status").ok_or_else(bad)?;
        let objective = col::<Float64Array>(&b, "objective").ok_or_else(bad)?;
        for i in 0..b.num_rows() {
            let j = if objective.is_null(i) { f64::NAN } else { objective.value(i) };
            history.push((idx.value(i), j, status.value(i).to_string()));
        }
    }
    let validation = path.join("validation");
    if !validation.join("manifest.json").is_file() {
        return Err(refuse(path, "the tune found no feasible candidate: no validation/ folder to report"));
    }
    Ok(Folder::Tune { path: path.to_path_buf(), summary, history, validation: Box::new(read_folder(&validation)?) })
}

/// The report's blocks for `folders` (already read), their headlines judging `choice`
/// (refused when it names a metric a results folder does not have).
pub fn assemble(folders: &[Folder], choice: &Choice) -> Result<Vec<Block>, StudyError> {
    for f in folders {
        if let Some((_, t)) = results_of(f) {
            choice.resolve(t)?;
        }
    }
    let mut r = Report { blocks: Vec::new(), figures: 0, choice: choice.clone() };
    r.blocks.push(Block::Text(format!(
        "Report of {} folder(s), made by detumble {}. Each table is followed by the DuckDB query that gives its \
         numbers from the Parquet files (run it with `duckdb` from the folder the paths are relative to). Lower is \
         better for every metric judged.",
        folders.len(),
        env!("CARGO_PKG_VERSION")
    )));
    for f in folders {
        r.folder(f);
    }
    if folders.len() > 1 {
        r.across(folders);
    }
    Ok(r.blocks)
}

/// Of a design point and controller: runs, not-ok runs by `failed` / `infeasible`, the first reason.
/// Of a (design point, controller): its runs, its runs not ok by status, the first one's
/// reason and run_id.
type FailureCounts<'a> = (u64, BTreeMap<&'static str, u64>, Option<&'a str>, Option<u64>);

struct Report {
    blocks: Vec<Block>,
    figures: usize,
    /// The metrics and statistics of the headlines.
    choice: Choice,
}

/// A metric column in words with its unit.
pub fn metric_label(column: &str) -> String {
    column_info(column).map_or_else(|| column.to_string(), |i| i.label())
}

/// A factor path in words with its unit: `scenario.disturbances.pulse.amplitude_n_m` →
/// `pulse amplitude (N·m)`, `plant.eps` → `plant ε`.
pub fn factor_label(path: &str) -> String {
    let mut parts = path.rsplit('.');
    let leaf = parts.next().unwrap_or(path);
    let parent = parts.next().unwrap_or("");
    let (stem, unit) = leaf
        .match_indices('_')
        .map(|(i, _)| (&leaf[..i], unit_symbol(&leaf[i + 1..])))
        .find(|(_, u)| !u.is_empty())
        .unwrap_or((leaf, ""));
    let words = match stem {
        "eps" => "ε".to_string(),
        "gamma" => "γ".to_string(),
        s => s.replace('_', " "),
    };
    let name = if parent.is_empty() { words } else { format!("{parent} {words}") };
    if unit.is_empty() { name } else { format!("{name} ({unit})") }
}

fn ci(lo: f64, hi: f64) -> String {
    format!("[{}, {}]", num(lo), num(hi))
}

/// The applicable overall metric columns of `t` (a value in some run, not per coordinate).
fn overall_metrics(t: &RunTable) -> Vec<usize> {
    (0..t.metrics.len())
        .filter(|&m| {
            column_info(&t.metrics[m]).is_some_and(|i| i.coordinate.is_none())
                && t.metric_values[m].iter().any(|v| v.is_finite())
        })
        .collect()
}

/// The values of the factor at the rows, grouped: its distinct values when there are at
/// most 12, else 10 bins of equal counts; (x of the group, group of each row).
fn factor_groups(values: &[f64]) -> (Vec<f64>, Vec<usize>) {
    let mut distinct: Vec<f64> = values.to_vec();
    distinct.sort_by(f64::total_cmp);
    distinct.dedup();
    if distinct.len() <= 12 {
        let group = values.iter().map(|v| distinct.partition_point(|d| d < v)).collect();
        return (distinct, group);
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let edges: Vec<f64> = (1..10).map(|k| percentile(&sorted, k as f64 / 10.0)).collect();
    let group: Vec<usize> = values.iter().map(|v| edges.partition_point(|e| e < v)).collect();
    let mut sums = [(0.0, 0usize); 10];
    for (v, &g) in values.iter().zip(&group) {
        sums[g].0 += v;
        sums[g].1 += 1;
    }
    (sums.iter().map(|(s, n)| if *n > 0 { s / *n as f64 } else { f64::NAN }).collect(), group)
}

impl Report {
    fn push(&mut self, b: Block) {
        self.blocks.push(b);
    }

    fn text(&mut self, s: impl Into<String>) {
        self.push(Block::Text(s.into()));
    }

    fn heading(&mut self, level: u8, s: impl Into<String>) {
        self.push(Block::Heading(level, s.into()));
    }

    fn figure(&mut self, caption: String, svg: Result<String, String>) {
        match svg {
            Ok(svg) => {
                self.figures += 1;
                let name = format!("fig{:03}", self.figures);
                self.push(Block::Figure(Figure { name, caption, svg }));
            }
            Err(why) => self.text(format!("(no figure: {why})")),
        }
    }

    fn folder(&mut self, f: &Folder) {
        match f {
            Folder::Results { path, table, reasons } => self.results(path, table, reasons),
            Folder::Tune { path, summary, history, validation } => {
                self.tune(path, summary, history);
                self.folder(validation);
            }
        }
    }

    fn results(&mut self, path: &Path, t: &RunTable, reasons: &[Option<String>]) {
        let dir = path.display().to_string();
        self.heading(1, format!("Study \"{}\" (`{dir}`)", t.study_name));
        let statuses: Vec<String> = t.status_counts.iter().map(|(k, v)| format!("{v} {k}")).collect();
        let factors: Vec<String> = t.factor_paths.iter().map(|p| factor_label(p)).collect();
        self.text(format!(
            "{} runs ({}), design `{}`, controllers {}; factors: {}.",
            t.len(),
            statuses.join(", "),
            t.design,
            t.controllers.iter().map(|c| format!("`{c}`")).collect::<Vec<_>>().join(", "),
            if factors.is_empty() { "none".to_string() } else { factors.join(", ") }
        ));
        if !t.is_complete() {
            self.push(Block::Banner(format!(
                "Partial results: {} of {} runs. Every statistic below is over these runs only; `detumble run` on \
                 the folder runs the missing ones.",
                t.len(),
                t.n_runs
            )));
        }
        if t.controllers.len() >= 2 {
            self.headlines(&dir, t);
            self.verdict(&dir, t);
        }
        self.robustness(t);
        self.distributions(t);
        self.worst_runs(&dir, t);
        self.failures(&dir, t, reasons);
        if t.design == "saltelli" {
            self.sobol(&dir, t);
        }
        self.means(&dir, t);
    }

    /// Per pair of designs: the headline table (each chosen statistic of each metric), one
    /// sentence per metric, then the failures and infeasible runs.
    fn headlines(&mut self, dir: &str, t: &RunTable) {
        let chosen = self.choice.resolve(t).unwrap_or_default();
        let failures = verdicts(t);
        self.heading(2, "Headline");
        self.text(format!(
            "Per pair of designs and metric, over the paired scenarios (both runs ok): the mean paired difference with \
             its 95 % CI (Student t) and the win rate (share of the pairs a is lower, ties half); the tail, p95(a) − \
             p95(b) with a 95 % bootstrap CI ({} resamples of the pairs, seed {}); the worst case, max(a) − max(b). A \
             design is better when the CI excludes 0 (for the max: when its max is lower). `detumble report \
             --headline METRIC=STAT,…` chooses the statistics (default {}).",
            super::headline::BOOTSTRAP_RESAMPLES,
            super::headline::BOOTSTRAP_SEED,
            super::headline::DEFAULT_STATISTICS
        ));
        for (a, b) in pairs(t.controllers.len()) {
            let (na, nb) = (&t.controllers[a], &t.controllers[b]);
            self.heading(3, format!("Headline: `{na}` (a) against `{nb}` (b)"));
            let found: Vec<Headline> =
                chosen.iter().map(|(m, st)| headline(t, a, b, *m, st)).filter(|h| h.n > 0).collect();
            let metrics: Vec<&str> = found.iter().map(|h| t.metrics[h.metric].as_str()).collect();
            let mut quantiles: Vec<u8> = chosen
                .iter()
                .flat_map(|(_, st)| {
                    st.iter().filter_map(|s| if let Statistic::Quantile(q) = s { Some(*q) } else { None })
                })
                .collect();
            quantiles.sort_unstable();
            quantiles.dedup();
            let mut table = Table {
                header: [
                    "metric",
                    "column",
                    "statistic",
                    "better",
                    "pairs",
                    "a",
                    "b",
                    "a − b",
                    "95 % CI",
                    "a / b",
                    "win rate of a",
                ]
                .map(String::from)
                .to_vec(),
                query: (!metrics.is_empty()).then(|| headline_query(dir, na, nb, &metrics, &quantiles)),
                ..Default::default()
            };
            for h in &found {
                let column = &t.metrics[h.metric];
                for l in &h.lines {
                    let better = match l.a_better() {
                        Some(true) => na.clone(),
                        Some(false) => nb.clone(),
                        None => "no clear difference".into(),
                    };
                    table.rows.push(vec![
                        metric_label(column),
                        format!("`{column}`"),
                        l.statistic.name(),
                        better,
                        h.n.to_string(),
                        num(l.a),
                        num(l.b),
                        num(l.diff),
                        if l.statistic == Statistic::Max { "–".into() } else { ci(l.ci95.0, l.ci95.1) },
                        num(l.ratio()),
                        if l.statistic == Statistic::Mean { percent(h.win_rate_a) } else { String::new() },
                    ]);
                }
            }
            if found.is_empty() {
                self.text(format!(
                    "No scenario yet where both `{na}` and `{nb}` ran ok with a value of a headline metric: nothing to compare."
                ));
            } else {
                self.push(Block::Table(table));
            }
            for h in &found {
                self.text(headline_sentence(t, na, nb, h));
            }
            let rate = failures
                .iter()
                .find(|x| x.a == a && x.b == b && x.design_point.is_none() && x.judged == Judged::FailureRate);
            self.text(failure_sentence(t, a, b, rate));
        }
    }

    fn verdict(&mut self, dir: &str, t: &RunTable) {
        let v = verdicts(t);
        let name = |j: Judged| match j {
            Judged::Metric(m) => t.metrics[m].clone(),
            Judged::FailureRate => FAILURE_RATE.to_string(),
        };
        let label = |j: Judged| match j {
            Judged::Metric(m) => metric_label(&t.metrics[m]),
            Judged::FailureRate => "failure rate (share of feasible runs not ok)".to_string(),
        };
        let better =
            |x: &Verdict| x.better().map_or_else(|| "no clear difference".to_string(), |c| t.controllers[c].clone());
        let cells = |x: &Verdict| {
            vec![
                better(x),
                x.n.to_string(),
                num(x.mean),
                ci(x.ci95.0, x.ci95.1),
                percent(x.win_rate_a),
                num(x.median_ratio),
            ]
        };
        let metrics: Vec<String> = headline_metrics(t).iter().map(|&m| t.metrics[m].clone()).collect();
        let metric_refs: Vec<&str> = metrics.iter().map(String::as_str).collect();
        self.heading(2, "Verdict");
        for (a, b) in pairs(t.controllers.len()) {
            let (na, nb) = (&t.controllers[a], &t.controllers[b]);
            self.heading(3, format!("Verdict: `{na}` (a) against `{nb}` (b), all design points"));
            let ours: Vec<&Verdict> = v.iter().filter(|x| x.a == a && x.b == b).collect();
            let overall: Vec<&&Verdict> = ours.iter().filter(|x| x.design_point.is_none()).collect();
            let header = ["better", "pairs", "mean a − b", "95 % CI", "win rate of a", "median a / b"];
            let mut table = Table {
                header: ["metric", "column"].into_iter().chain(header).map(String::from).collect(),
                query: Some(verdict_query(dir, na, nb, &metric_refs, false)),
                ..Default::default()
            };
            for x in &overall {
                let mut row = vec![label(x.judged), format!("`{}`", name(x.judged))];
                row.extend(cells(x));
                table.rows.push(row);
            }
            self.push(Block::Table(table));
            for x in &overall {
                let points: Vec<&&Verdict> =
                    ours.iter().filter(|y| y.design_point.is_some() && y.judged == x.judged).collect();
                let won = |c: usize| points.iter().filter(|y| y.better() == Some(c)).count();
                self.text(format!(
                    "{}: {}; `{na}` wins {} of the {} paired scenarios; `{na}` is better at {} design point(s), `{nb}` at {}, \
                     no clear difference at {}.",
                    label(x.judged),
                    match x.better() {
                        Some(c) => format!("`{}` is better (mean a − b {} {})", t.controllers[c], num(x.mean), ci(x.ci95.0, x.ci95.1)),
                        None => format!("no clear difference (mean a − b {} {})", num(x.mean), ci(x.ci95.0, x.ci95.1)),
                    },
                    percent(x.win_rate_a),
                    x.n,
                    won(a),
                    won(b),
                    points.len() - won(a) - won(b)
                ));
            }
            let mut per_point = Table {
                header: ["design point"]
                    .into_iter()
                    .map(String::from)
                    .chain(t.factor_paths.iter().map(|p| factor_label(p)))
                    .chain(["column"].into_iter().chain(header).map(String::from))
                    .collect(),
                query: Some(verdict_query(dir, na, nb, &metric_refs, true)),
                folded: true,
                ..Default::default()
            };
            let mut rows: Vec<&&Verdict> = ours.iter().filter(|x| x.design_point.is_some()).collect();
            rows.sort_by_key(|x| (x.design_point, name(x.judged)));
            for x in rows {
                let p = x.design_point.unwrap_or(0);
                let i = t.design_point.iter().position(|&d| d == p).unwrap_or(0);
                let mut row = vec![p.to_string()];
                row.extend(t.factor_values.iter().map(|f| num(f[i])));
                row.push(format!("`{}`", name(x.judged)));
                row.extend(cells(x));
                per_point.rows.push(row);
            }
            self.heading(3, format!("Verdict per design point: `{na}` (a) against `{nb}` (b)"));
            self.push(Block::Table(per_point));
            self.heatmaps(t, a, b);
        }
    }

    /// The mean paired difference a − b over the first two factors, per headline metric.
    fn heatmaps(&mut self, t: &RunTable, a: usize, b: usize) {
        if t.factors.len() < 2 {
            return;
        }
        let (xs, gx) = factor_groups(&t.factor_values[0]);
        let (ys, gy) = factor_groups(&t.factor_values[1]);
        let mut by_scenario: BTreeMap<u64, [Option<usize>; 2]> = BTreeMap::new();
        for i in (0..t.len()).filter(|&i| t.controller[i] == a || t.controller[i] == b) {
            by_scenario.entry(t.scenario_id[i]).or_default()[usize::from(t.controller[i] == b)] = Some(i);
        }
        for m in headline_metrics(t) {
            let mut cells = vec![vec![Vec::new(); xs.len()]; ys.len()];
            for &[ia, ib] in by_scenario.values() {
                let (Some(ia), Some(ib)) = (ia, ib) else { continue };
                let d = t.metric_values[m][ia] - t.metric_values[m][ib];
                if !d.is_nan() {
                    cells[gy[ia]][gx[ia]].push(d);
                }
            }
            let z: Vec<Vec<f64>> = cells.iter().map(|r| r.iter().map(|c| stats(c).mean).collect()).collect();
            let names = |v: &[f64]| v.iter().map(|x| num(*x)).collect::<Vec<_>>();
            let (na, nb) = (&t.controllers[a], &t.controllers[b]);
            let title = format!("{}: {na} − {nb}", metric_label(&t.metrics[m]));
            let svg = charts::heatmap(
                &title,
                (&factor_label(&t.factor_paths[0]), &names(&xs)),
                (&factor_label(&t.factor_paths[1]), &names(&ys)),
                &z,
            );
            self.figure(
                format!(
                    "Mean paired difference `{na}` − `{nb}` of {} over {} and {} (blue: `{na}` lower, red: `{nb}` lower; \
                     grey: no pair).",
                    metric_label(&t.metrics[m]),
                    factor_label(&t.factor_paths[0]),
                    factor_label(&t.factor_paths[1])
                ),
                svg,
            );
        }
    }

    fn robustness(&mut self, t: &RunTable) {
        if t.factors.is_empty() {
            return;
        }
        self.heading(2, "Robustness curves");
        self.text("Mean of each metric over the ok runs at each value of a factor (pooled over the other factors), with the 95 % CI of the mean as a band, per design. A factor with more than 12 values is cut into 10 bins of equal counts.");
        for m in headline_metrics(t) {
            for f in 0..t.factors.len() {
                let (xs, group) = factor_groups(&t.factor_values[f]);
                let series: Vec<Band> = t
                    .controllers
                    .iter()
                    .enumerate()
                    .map(|(c, name)| {
                        let mut at: Vec<Vec<f64>> = vec![Vec::new(); xs.len()];
                        for i in (0..t.len()).filter(|&i| t.controller[i] == c) {
                            at[group[i]].push(t.metric_values[m][i]);
                        }
                        let points = xs
                            .iter()
                            .zip(&at)
                            .map(|(&x, v)| {
                                let s = stats(v);
                                let (lo, hi) = if s.n > 1 { (s.ci95_low, s.ci95_high) } else { (s.mean, s.mean) };
                                (x, s.mean, lo, hi)
                            })
                            .collect();
                        Band { name: name.clone(), points }
                    })
                    .collect();
                let (ml, fl) = (metric_label(&t.metrics[m]), factor_label(&t.factor_paths[f]));
                let svg = charts::bands(&format!("{ml} against {fl}"), &fl, &ml, &series);
                self.figure(format!("{ml} against {fl}: mean and 95 % CI per design."), svg);
            }
        }
    }

    fn distributions(&mut self, t: &RunTable) {
        let metrics = headline_metrics(t);
        if metrics.is_empty() {
            return;
        }
        self.heading(2, "Distributions");
        for &m in &metrics {
            let ml = metric_label(&t.metrics[m]);
            let mut ecdf = Vec::new();
            let mut boxes = Vec::new();
            for (c, name) in t.controllers.iter().enumerate() {
                let mut v: Vec<f64> = (0..t.len())
                    .filter(|&i| t.controller[i] == c && t.metric_values[m][i].is_finite())
                    .map(|i| t.metric_values[m][i])
                    .collect();
                v.sort_by(f64::total_cmp);
                let k = v.len() as f64;
                let step = v.len().div_ceil(2000).max(1);
                let pts: Vec<(f64, f64)> =
                    v.iter().enumerate().step_by(step).map(|(i, &x)| (x, (i + 1) as f64 / k)).collect();
                ecdf.push((name.clone(), pts));
                boxes.push((name.clone(), [0.05, 0.25, 0.5, 0.75, 0.95].map(|q| percentile(&v, q))));
            }
            self.figure(
                format!("Empirical distribution of {ml} over the ok runs, per design."),
                charts::lines(&format!("distribution of {ml}"), &ml, "share of ok runs ≤ x", &ecdf),
            );
            self.figure(
                format!(
                    "{ml}: box from the 25th to the 75th percentile, line at the median, whiskers at the 5th and 95th."
                ),
                charts::boxes(&ml, &ml, &boxes),
            );
        }
        let find = |stem: &str| {
            metrics.iter().copied().find(|&m| column_info(&t.metrics[m]).is_some_and(|i| i.family.stem == stem))
        };
        if let (Some(e), Some(u)) = (find("rms_error"), find("control_effort")) {
            let series: Vec<(String, Vec<(f64, f64)>)> = t
                .controllers
                .iter()
                .enumerate()
                .map(|(c, name)| {
                    let mut at: BTreeMap<u64, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
                    for i in (0..t.len()).filter(|&i| t.controller[i] == c) {
                        let p = at.entry(t.design_point[i]).or_default();
                        p.0.push(t.metric_values[e][i]);
                        p.1.push(t.metric_values[u][i]);
                    }
                    (name.clone(), at.values().map(|(x, y)| (stats(x).mean, stats(y).mean)).collect())
                })
                .collect();
            let (el, ul) = (metric_label(&t.metrics[e]), metric_label(&t.metrics[u]));
            self.figure(
                format!("Pareto view: mean {ul} against mean {el}, one point per design and design point; the line joins the points no other beats on both."),
                charts::pareto("effort against error", &el, &ul, &series),
            );
        }
    }

    /// Per headline metric and controller, the ok run of largest value (the first among
    /// equals) and the command that replays it.
    fn worst_runs(&mut self, dir: &str, t: &RunTable) {
        let metrics = headline_metrics(t);
        if metrics.is_empty() {
            return;
        }
        self.heading(2, "Worst runs");
        let columns: Vec<String> =
            metrics.iter().map(|&m| format!("arg_max(run_id, \"{0}\") AS \"worst_{0}\"", t.metrics[m])).collect();
        let mut table = Table {
            header: ["metric", "controller", "value", "run_id", "design point"]
                .into_iter()
                .map(String::from)
                .chain(t.factor_paths.iter().map(|p| factor_label(p)))
                .chain(["replay it".to_string()])
                .collect(),
            query: Some(format!(
                "SELECT controller, {}\nFROM read_parquet('{dir}/runs/**/*.parquet') WHERE status = 'ok'\nGROUP BY controller ORDER BY controller;",
                columns.join(", ")
            )),
            ..Default::default()
        };
        for &m in &metrics {
            for (c, name) in t.controllers.iter().enumerate() {
                let worst = (0..t.len())
                    .filter(|&i| t.controller[i] == c && t.metric_values[m][i].is_finite())
                    .reduce(|w, i| if t.metric_values[m][i] > t.metric_values[m][w] { i } else { w });
                let Some(i) = worst else { continue };
                let mut row = vec![
                    format!("`{}`", t.metrics[m]),
                    name.clone(),
                    num(t.metric_values[m][i]),
                    t.run_id[i].to_string(),
                    t.design_point[i].to_string(),
                ];
                row.extend(t.factor_values.iter().map(|f| num(f[i])));
                row.push(replay_command(dir, t.run_id[i]));
                table.rows.push(row);
            }
        }
        self.text("The ok run of largest value of each metric, per controller (the first among equals), and the command that replays it with its time history and figures.");
        self.push(Block::Table(table));
    }

    fn failures(&mut self, dir: &str, t: &RunTable, reasons: &[Option<String>]) {
        self.heading(2, "Failure map");
        let mut groups: BTreeMap<(u64, usize), FailureCounts> = BTreeMap::new();
        for (i, reason) in reasons.iter().enumerate() {
            let g = groups.entry((t.design_point[i], t.controller[i])).or_default();
            g.0 += 1;
            if !t.ok[i] {
                let status = if t.infeasible[i] { "infeasible" } else { "failed" };
                *g.1.entry(status).or_default() += 1;
                g.2 = g.2.or(reason.as_deref());
                g.3 = g.3.or(Some(t.run_id[i]));
            }
        }
        let failing: Vec<_> = groups.iter().filter(|g| !g.1.1.is_empty()).collect();
        if failing.is_empty() {
            self.text("Every run is ok: no design point diverged or was infeasible.");
            return;
        }
        let mut table = Table {
            header: ["design point"]
                .into_iter()
                .map(String::from)
                .chain(t.factor_paths.iter().map(|p| factor_label(p)))
                .chain(["controller", "runs", "failed", "infeasible", "first reason", "replay it"].map(String::from))
                .collect(),
            query: Some(format!(
                "SELECT design_point, {}controller, count(*) AS runs,\n  count(*) FILTER (WHERE status NOT IN ('ok', 'infeasible')) AS failed,\n  \
                 count(*) FILTER (WHERE status = 'infeasible') AS infeasible,\n  first(fail_reason ORDER BY run_id) FILTER (WHERE status <> 'ok') AS first_reason\n\
                 FROM read_parquet('{dir}/runs/**/*.parquet')\nGROUP BY ALL HAVING count(*) FILTER (WHERE status <> 'ok') > 0 ORDER BY design_point, controller;",
                t.factors.iter().map(|f| format!("\"{f}\", ")).collect::<String>()
            )),
            folded: failing.len() > 40,
            ..Default::default()
        };
        for ((p, c), (runs, by, reason, first)) in failing {
            let i = t.design_point.iter().position(|d| d == p).unwrap_or(0);
            let mut row = vec![p.to_string()];
            row.extend(t.factor_values.iter().map(|f| num(f[i])));
            row.extend([
                t.controllers[*c].clone(),
                runs.to_string(),
                by.get("failed").copied().unwrap_or(0).to_string(),
                by.get("infeasible").copied().unwrap_or(0).to_string(),
                reason.unwrap_or("").to_string(),
                first.map_or_else(String::new, |id| replay_command(dir, id)),
            ]);
            table.rows.push(row);
        }
        self.text("The design points where some run is not ok: failed (diverged, non-finite, error) or infeasible (the controller cannot be built there), the first run's reason, and the command that replays that run with its time history.");
        self.push(Block::Table(table));
    }

    fn sobol(&mut self, dir: &str, t: &RunTable) {
        use crate::study::sensitivity::{Interval, SobolIndices};
        self.heading(2, "Sobol sensitivity indices");
        let s = match sensitivity(t, None) {
            Ok(s) => s,
            Err(e) => return self.text(format!("(no indices: {e})")),
        };
        let noise = match t.saltelli_scheme {
            Some((scheme, _)) if scheme.noise == crate::study::design::SaltelliNoise::Factor => {
                "The scenario seed (every random draw of a scenario) is a factor of its own (`saltelli_noise = \"factor\"`), with its S1 and ST."
            }
            Some(_) => {
                "Every matrix row of a Saltelli row runs on the same scenario seed (`saltelli_noise = \"shared\"`): a factor without effect gets 0, a factor's S1 includes its interactions with the noise, and the row \"scenario seed\" gives the noise's first-order share of the variance (its total index is not estimable)."
            }
            None => "",
        };
        self.text(format!(
            "First-order (S1, Saltelli 2010) and total (ST, Jansen) indices of each sampled factor, with bootstrap 95 % CIs, of the outputs centred by their mean; `detumble sensitivity {dir}` writes them to `{dir}/summary/sensitivity.parquet`. {noise}"
        ));
        for note in &s.notes {
            self.text(format!("Warning: {note}."));
        }
        let label =
            |f: Option<usize>| f.map_or_else(|| "scenario seed".to_string(), |f| factor_label(&t.factor_paths[f]));
        let shown = overall_metrics(t);
        let wide: Vec<String> = s
            .indices
            .iter()
            .filter(|x| shown.contains(&x.metric) && x.warnings.len() > s.notes.len())
            .map(|x| {
                format!(
                    "{} of {} ({})",
                    label(x.factor),
                    metric_label(&t.metrics[x.metric]),
                    t.controllers[x.controller]
                )
            })
            .collect();
        if !wide.is_empty() {
            self.text(format!(
                "Warning: {} indices have a CI wider than 1, the range of an index (they say nothing; more samples are needed): {}.",
                wide.len(),
                wide.join(", ")
            ));
        }
        let mut table = Table {
            header: ["controller", "grid point", "metric", "factor", "rows", "S1", "S1 95 % CI", "ST", "ST 95 % CI"]
                .map(String::from)
                .to_vec(),
            query: Some(format!("SELECT * FROM read_parquet('{dir}/summary/sensitivity.parquet');")),
            folded: s.indices.len() > 40,
            ..Default::default()
        };
        for x in s.indices.iter().filter(|x| shown.contains(&x.metric)) {
            let (f, tot) = (x.first_order, x.total);
            table.rows.push(vec![
                t.controllers[x.controller].clone(),
                x.grid_point.to_string(),
                metric_label(&t.metrics[x.metric]),
                label(x.factor),
                x.n.to_string(),
                num(f.value),
                ci(f.ci95_low, f.ci95_high),
                num(tot.value),
                ci(tot.ci95_low, tot.ci95_high),
            ]);
        }
        self.push(Block::Table(table));
        if !s.second_order.is_empty() {
            self.text(format!(
                "Second-order indices S2 (Saltelli 2002) of each pair of factors, from the B_A^i matrices (`saltelli_second_order = true`); `{dir}/summary/sensitivity_s2.parquet`."
            ));
            let mut table = Table {
                header: ["controller", "grid point", "metric", "factors", "rows", "S2", "S2 95 % CI"]
                    .map(String::from)
                    .to_vec(),
                query: Some(format!("SELECT * FROM read_parquet('{dir}/summary/sensitivity_s2.parquet');")),
                folded: s.second_order.len() > 40,
                ..Default::default()
            };
            for x in s.second_order.iter().filter(|x| shown.contains(&x.metric)) {
                table.rows.push(vec![
                    t.controllers[x.controller].clone(),
                    x.grid_point.to_string(),
                    metric_label(&t.metrics[x.metric]),
                    format!("{} × {}", label(x.factors[0]), label(x.factors[1])),
                    x.n.to_string(),
                    num(x.s2.value),
                    ci(x.s2.ci95_low, x.s2.ci95_high),
                ]);
            }
            self.push(Block::Table(table));
        }
        let mut factors: Vec<Option<usize>> = s.indices.iter().map(|x| x.factor).collect();
        factors.sort_by_key(|f| f.map_or(usize::MAX, |f| f));
        factors.dedup();
        let names: Vec<String> = factors.iter().map(|&f| label(f)).collect();
        for m in headline_metrics(t) {
            for c in 0..t.controllers.len() {
                let of = |f: Option<usize>| {
                    s.indices.iter().find(|x| x.metric == m && x.controller == c && x.factor == f && x.grid_point == 0)
                };
                let get = |pick: fn(&SobolIndices) -> Interval| {
                    factors
                        .iter()
                        .map(|&f| {
                            of(f).map_or((f64::NAN, f64::NAN, f64::NAN), |x| {
                                let i = pick(x);
                                (i.value, i.ci95_low, i.ci95_high)
                            })
                        })
                        .collect::<Vec<_>>()
                };
                let series = vec![("S1".to_string(), get(|x| x.first_order)), ("ST".to_string(), get(|x| x.total))];
                let ml = metric_label(&t.metrics[m]);
                self.figure(
                    format!("Sobol indices of {ml} for `{}`, with 95 % CIs.", t.controllers[c]),
                    charts::intervals(&format!("{ml}, {}", t.controllers[c]), "Sobol index", &names, &series),
                );
            }
        }
    }

    fn means(&mut self, dir: &str, t: &RunTable) {
        let metrics = overall_metrics(t);
        self.heading(2, "Every metric, per design");
        self.text("Mean over the ok runs with a value, its 95 % CI (Student t) and the number of runs, of every overall metric that applies to the plant; `detumble summarize` gives percentiles and the per-coordinate columns.");
        let mut table = Table {
            header: ["metric", "column"]
                .into_iter()
                .map(String::from)
                .chain(t.controllers.iter().map(|c| format!("{c}: mean [95 % CI] (n)")))
                .collect(),
            ..Default::default()
        };
        for &m in &metrics {
            let mut row = vec![metric_label(&t.metrics[m]), format!("`{}`", t.metrics[m])];
            for c in 0..t.controllers.len() {
                let v: Vec<f64> =
                    (0..t.len()).filter(|&i| t.controller[i] == c).map(|i| t.metric_values[m][i]).collect();
                let s = stats(&v);
                row.push(format!("{} {} ({})", num(s.mean), ci(s.ci95_low, s.ci95_high), s.n));
            }
            table.rows.push(row);
        }
        let cols: Vec<String> = metrics.iter().map(|&m| format!("\"{}\"", t.metrics[m])).collect();
        table.query = (!cols.is_empty()).then(|| {
            format!(
                "{}\nWITH ok AS (UNPIVOT (SELECT controller, {c} FROM read_parquet('{dir}/runs/**/*.parquet') WHERE status = 'ok')\n  \
                 ON {c} INTO NAME metric VALUE v)\nSELECT metric, controller, count(*) AS n, avg(v) AS mean,\n  \
                 avg(v) - t975(count(*) - 1) * stddev_samp(v) / sqrt(count(*)) AS ci95_low,\n  \
                 avg(v) + t975(count(*) - 1) * stddev_samp(v) / sqrt(count(*)) AS ci95_high\nFROM ok GROUP BY metric, controller ORDER BY metric, controller;",
                t975_macro(),
                c = cols.join(", ")
            )
        });
        self.push(Block::Table(table));
    }

    fn tune(&mut self, path: &Path, summary: &serde_json::Value, history: &[(u64, f64, String)]) {
        let dir = path.display().to_string();
        let controller = summary["controller"].as_str().unwrap_or("?");
        self.heading(1, format!("Tune of `{controller}` (`{dir}`)"));
        self.text(format!(
            "{} evaluations of a budget of {}; stopped: {}.",
            summary["evaluations"],
            summary["budget"],
            summary["stop"].as_str().unwrap_or("?")
        ));
        let mut best = f64::INFINITY;
        let mut all = Vec::new();
        let mut so_far = Vec::new();
        for (i, j, status) in history {
            if status == "ok" && j.is_finite() {
                best = best.min(*j);
                all.push((*i as f64, *j));
            }
            if best.is_finite() {
                so_far.push((*i as f64, best));
            }
        }
        self.heading(2, "Convergence");
        self.figure(
            "The objective J of every feasible evaluation and the best so far.".into(),
            charts::lines(
                &format!("tune of {controller}"),
                "evaluation",
                "objective J",
                &[("evaluation".into(), all), ("best so far".into(), so_far)],
            ),
        );
        self.heading(2, "Start against best");
        let mut table = Table {
            header: ["parameter", "lower", "upper", "start", "best"].map(String::from).to_vec(),
            query: Some(format!("SELECT * FROM read_parquet('{dir}/history.parquet') ORDER BY index;")),
            ..Default::default()
        };
        for p in summary["parameters"].as_array().into_iter().flatten() {
            let name = p["path"].as_str().unwrap_or("?");
            let key = name.rsplit('.').next().unwrap_or(name);
            let value = |which: &str| {
                summary[which]
                    .as_object()
                    .and_then(|o| o.iter().find(|(k, _)| k.ends_with(key)).map(|(_, v)| v.clone()))
            };
            let show = |v: Option<serde_json::Value>| v.and_then(|v| v.as_f64()).map_or("–".into(), num);
            table.rows.push(vec![
                factor_label(name),
                show(Some(p["lower"].clone())),
                show(Some(p["upper"].clone())),
                show(value("start")),
                show(value("best")),
            ]);
        }
        self.push(Block::Table(table));
        let est = |v: &serde_json::Value| {
            format!(
                "{} {}",
                num(v["value"].as_f64().unwrap_or(f64::NAN)),
                ci(v["ci95"][0].as_f64().unwrap_or(f64::NAN), v["ci95"][1].as_f64().unwrap_or(f64::NAN))
            )
        };
        let mut j = Table {
            header: ["set", "J of the start", "J of the best", "start − best"].map(String::from).to_vec(),
            ..Default::default()
        };
        for set in ["training", "validation"] {
            let s = &summary[set];
            if s.is_object() {
                let diff = if s["start_minus_best"].is_object() { est(&s["start_minus_best"]) } else { "–".into() };
                j.rows.push(vec![set.to_string(), est(&s["start"]), est(&s["best"]), diff]);
            }
        }
        self.text("The objective with its 95 % CI (from `tune.json`); the validation folder follows as a study.");
        self.push(Block::Table(j));
    }

    fn across(&mut self, folders: &[Folder]) {
        self.heading(1, "Across the folders");
        self.text("The mean [95 % CI] of each headline metric and the failure rate per folder and design.");
        let tables: Vec<(String, &RunTable)> = folders.iter().filter_map(results_of).collect();
        let mut table = Table { header: ["folder", "controller"].map(String::from).to_vec(), ..Default::default() };
        let mut columns: Vec<String> = Vec::new();
        for (_, t) in &tables {
            for m in headline_metrics(t) {
                if !columns.contains(&t.metrics[m]) {
                    columns.push(t.metrics[m].clone());
                }
            }
        }
        table.header.extend(columns.iter().map(|c| metric_label(c)));
        table.header.push("failure rate".into());
        for (dir, t) in &tables {
            for (c, name) in t.controllers.iter().enumerate() {
                let rows: Vec<usize> = (0..t.len()).filter(|&i| t.controller[i] == c).collect();
                let mut row = vec![format!("`{dir}`"), name.clone()];
                for col in &columns {
                    row.push(t.metrics.iter().position(|m| m == col).map_or("–".into(), |m| {
                        let s = stats(&rows.iter().map(|&i| t.metric_values[m][i]).collect::<Vec<_>>());
                        format!("{} {}", num(s.mean), ci(s.ci95_low, s.ci95_high))
                    }));
                }
                let feasible = rows.iter().filter(|&&i| !t.infeasible[i]).count();
                let failed = rows.iter().filter(|&&i| !t.ok[i] && !t.infeasible[i]).count();
                row.push(if feasible == 0 { "–".into() } else { percent(failed as f64 / feasible as f64) });
                table.rows.push(row);
            }
        }
        self.push(Block::Table(table));
    }
}

/// `recovery time (s): `bs` is better on the mean by 1.2 s (…) and wins 83 % of the 320
/// paired scenarios; in the tail (p95) …; in the worst case (max) ….`
fn headline_sentence(t: &RunTable, na: &str, nb: &str, h: &Headline) -> String {
    let unit = column_info(&t.metrics[h.metric]).map_or("", |i| i.unit);
    let parts: Vec<String> = h
        .lines
        .iter()
        .map(|l| {
            // one SI prefix for the numbers of a statistic
            let reference = [l.a, l.b, l.diff, l.ci95.0, l.ci95.1]
                .into_iter()
                .filter(|v| v.is_finite())
                .fold(0.0, |m: f64, v| m.max(v.abs()));
            let q = |v: f64| quantity_as(v, unit, reference);
            let on = match l.statistic {
                Statistic::Mean => "on the mean,".to_string(),
                Statistic::Quantile(95) => "in the tail, p95,".to_string(),
                Statistic::Quantile(p) => format!("at p{p},"),
                Statistic::Max => "in the worst case, max,".to_string(),
            };
            let ci95 = match l.statistic {
                Statistic::Max => format!("{} against {}", q(l.a), q(l.b)),
                Statistic::Mean => format!("a − b 95 % CI [{}, {}]", q(l.ci95.0), q(l.ci95.1)),
                Statistic::Quantile(_) => format!("a − b bootstrap 95 % CI [{}, {}]", q(l.ci95.0), q(l.ci95.1)),
            };
            let ratio = format!("a / b = {}", num(l.ratio()));
            let what = match l.a_better() {
                Some(true) => format!("`{na}` is better {on} lower by {} ({ci95}; {ratio})", q(-l.diff)),
                Some(false) => format!("`{nb}` is better {on} lower by {} ({ci95}; {ratio})", q(l.diff)),
                None => format!("no clear difference {on} a − b = {} ({ci95}; {ratio})", q(l.diff)),
            };
            if l.statistic == Statistic::Mean {
                format!("{what}, and `{na}` wins {} of the {} paired scenarios", percent(h.win_rate_a), h.n)
            } else {
                what
            }
        })
        .collect();
    format!("{}: {}.", metric_label(&t.metrics[h.metric]), parts.join("; "))
}

/// `Failures: `a` 3 of 160 feasible runs (1.875 %), `b` 0 of 160 (0 %); paired a − b …;
/// infeasible runs: …`.
fn failure_sentence(t: &RunTable, a: usize, b: usize, rate: Option<&Verdict>) -> String {
    let of = |c: usize| {
        let rows: Vec<usize> = (0..t.len()).filter(|&i| t.controller[i] == c).collect();
        let infeasible = rows.iter().filter(|&&i| t.infeasible[i]).count();
        let failed = rows.iter().filter(|&&i| !t.ok[i] && !t.infeasible[i]).count();
        let feasible = rows.len() - infeasible;
        let share = if feasible == 0 { f64::NAN } else { failed as f64 / feasible as f64 };
        (format!("`{}` {failed} of {feasible} feasible runs ({})", t.controllers[c], percent(share)), infeasible)
    };
    let ((fa, ia), (fb, ib)) = (of(a), of(b));
    let paired = rate.filter(|v| v.n > 0).map_or(String::new(), |v| {
        let verdict = match v.better() {
            Some(c) => format!("`{}` fails less", t.controllers[c]),
            None => "no clear difference".into(),
        };
        format!(
            "; over the {} scenarios where both are feasible, a − b = {} (95 % CI [{}, {}]): {verdict}",
            v.n,
            percent(v.mean),
            percent(v.ci95.0),
            percent(v.ci95.1)
        )
    });
    format!(
        "Failures (runs of a feasible design not ok): {fa}, {fb}{paired}. Infeasible runs (the design cannot be built \
         at the point): `{}` {ia}, `{}` {ib}.",
        t.controllers[a], t.controllers[b]
    )
}

/// The command that replays run `run_id` of the results folder `dir` (`detumble simulate`).
fn replay_command(dir: &str, run_id: u64) -> String {
    format!("`detumble simulate {dir} --run-id {run_id} --out replay-{run_id}`")
}

fn results_of(f: &Folder) -> Option<(String, &RunTable)> {
    match f {
        Folder::Results { path, table, .. } => Some((path.display().to_string(), table)),
        Folder::Tune { validation, .. } => results_of(validation),
    }
}

fn pairs(n: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..n).flat_map(move |a| ((a + 1)..n).map(move |b| (a, b)))
}
