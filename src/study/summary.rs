//! Summaries of a results folder, computed from its Parquet files only.
//!
//! Per controller and design point (and per controller over all points,
//! `design_point` null), for each metric over the runs with status `ok` and a
//! non-null value: n, mean, 95 % confidence interval of the mean
//! (mean ± t₀.₉₇₅,ₙ₋₁ · s/√n, Student t), sample standard deviation s (n − 1),
//! percentiles p50/p95/p99 (linear interpolation between order statistics,
//! "type 7"), max; with n_runs, n_infeasible (status `infeasible`: the controller cannot
//! be built at the point), n_failed (the other runs not ok: failures of feasible designs)
//! and the failure rate over the feasible runs, n_failed / (n_runs − n_infeasible).
//!
//! Paired differences (with ≥ 2 controllers): for each pair (a, b) and metric, over
//! the scenario_ids where both runs are ok with a value, d = m_a − m_b; mean, 95 % CI
//! and std of d, per design point and overall. This is valid because all controllers
//! meet the same scenario draws (common random numbers).

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{Array, ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray, UInt32Array, UInt64Array};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::StudyError;
use super::design::{SaltelliNoise, SaltelliScheme};
use super::executor::RunStatus;
use super::store::{self, col};
use crate::atomic_write::{self, AtomicFile, Durability};
use crate::number::{num, percent};

/// The run records of a folder, columnar, sorted by run_id.
#[derive(Debug, Clone, Default)]
pub struct RunTable {
    /// Study name.
    pub study_name: String,
    /// Runs of the study (the manifest's `n_runs`); the table holds fewer when the folder
    /// is incomplete.
    pub n_runs: u64,
    /// Up to ten of the run ids without a row, ascending.
    pub missing_sample: Vec<u64>,
    /// Rows per status.
    pub status_counts: BTreeMap<String, u64>,
    /// Controller names.
    pub controllers: Vec<String>,
    /// Metric names.
    pub metrics: Vec<String>,
    /// Factor column names.
    pub factors: Vec<String>,
    /// Factor paths in the study file (dotted), as `factors`.
    pub factor_paths: Vec<String>,
    /// Whether each factor is sampled (not a grid factor), as `factors`.
    pub factor_sampled: Vec<bool>,
    /// The design kind (`grid`, `random`, `lhs`, `sobol`, `saltelli`).
    pub design: String,
    /// The study's master seed.
    pub master_seed: u64,
    /// Per row: run_id.
    pub run_id: Vec<u64>,
    /// Per row: scenario_id.
    pub scenario_id: Vec<u64>,
    /// Per row: design point.
    pub design_point: Vec<u64>,
    /// Per row: controller index.
    pub controller: Vec<usize>,
    /// Per row: status is ok.
    pub ok: Vec<bool>,
    /// Per row: status is infeasible.
    pub infeasible: Vec<bool>,
    /// `factor_values[f][row]`.
    pub factor_values: Vec<Vec<f64>>,
    /// `metric_values[m][row]`, NaN when null or the run is not ok.
    pub metric_values: Vec<Vec<f64>>,
    /// Per row of a Saltelli design (empty otherwise): the block of `saltelli_matrix`
    /// (0 = A, 1 = B, 2 + i = A_B^i, 2 + D + i = B_A^i) and `saltelli_row`.
    pub saltelli: Vec<(u32, u32)>,
    /// A Saltelli design's matrices (the manifest's `saltelli`), with its base size N;
    /// None for another design, or a folder written before `study.saltelli_noise` (its
    /// matrices ran on seeds of their own: the noise acted as a hidden factor).
    pub saltelli_scheme: Option<(SaltelliScheme, usize)>,
}

fn folder_err(root: &Path, reason: impl Into<String>) -> StudyError {
    StudyError::Folder { path: root.to_path_buf(), reason: reason.into() }
}

fn strings(v: &serde_json::Value) -> Vec<String> {
    v.as_array().map(|a| a.iter().filter_map(|x| x.as_str().map(String::from)).collect()).unwrap_or_default()
}

fn f64_column(b: &RecordBatch, name: &str) -> Option<Vec<f64>> {
    let c = b.column_by_name(name)?;
    if let Some(a) = c.as_any().downcast_ref::<Float64Array>() {
        return Some((0..a.len()).map(|i| if a.is_null(i) { f64::NAN } else { a.value(i) }).collect());
    }
    if let Some(a) = c.as_any().downcast_ref::<Int64Array>() {
        return Some((0..a.len()).map(|i| if a.is_null(i) { f64::NAN } else { a.value(i) as f64 }).collect());
    }
    None
}

/// The Saltelli matrices of a manifest's `saltelli` entry, with the base size N.
fn saltelli_scheme(v: &serde_json::Value) -> Option<(SaltelliScheme, usize)> {
    let noise = match v["noise"].as_str()? {
        "shared" => SaltelliNoise::Shared,
        "factor" => SaltelliNoise::Factor,
        _ => return None,
    };
    let n = usize::try_from(v["base_n"].as_u64()?).ok()?;
    Some((SaltelliScheme { noise, second_order: v["second_order"].as_bool()? }, n))
}

impl RunTable {
    /// Read every chunk of a results folder (the columns summaries need), after checking
    /// its row set ([`store::check_row_set`]: refuses damaged, duplicate or foreign chunks).
    pub fn read(root: &Path) -> Result<RunTable, StudyError> {
        let set = store::check_row_set(root)?;
        let m = store::read_manifest(root)?;
        let controllers = strings(&m["controllers"]);
        let metrics = strings(&m["metrics"]);
        let factor_list = m["factors"].as_array().cloned().unwrap_or_default();
        let factor_key = |key: &str| -> Vec<String> {
            factor_list.iter().filter_map(|f| f[key].as_str().map(String::from)).collect()
        };
        let factors = factor_key("column");
        let design = m["design"].as_str().unwrap_or("grid").to_string();
        let is_saltelli = design == "saltelli";
        let mut t = RunTable {
            study_name: m["study_name"].as_str().unwrap_or("").to_string(),
            factor_paths: factor_key("path"),
            factor_sampled: factor_list.iter().map(|f| f["sampled"].as_bool().unwrap_or(false)).collect(),
            saltelli_scheme: if is_saltelli { saltelli_scheme(&m["saltelli"]) } else { None },
            design,
            master_seed: m["master_seed"].as_u64().unwrap_or(0),
            n_runs: set.n_runs,
            missing_sample: set.missing().take(10).collect(),
            factor_values: vec![Vec::new(); factors.len()],
            metric_values: vec![Vec::new(); metrics.len()],
            controllers,
            metrics,
            factors,
            ..Default::default()
        };
        let mut cols: Vec<&str> = vec!["run_id", "scenario_id", "design_point", "controller", "status"];
        cols.extend(t.factors.iter().map(String::as_str));
        cols.extend(t.metrics.iter().map(String::as_str));
        if is_saltelli {
            cols.extend(["saltelli_matrix", "saltelli_row"]);
        }
        let cols: Vec<String> = cols.into_iter().map(String::from).collect();
        let col_refs: Vec<&str> = cols.iter().map(String::as_str).collect();
        let mut parts: Vec<(u64, usize, RecordBatch)> = Vec::new();
        for b in store::read_chunks(&set.chunks, Some(&col_refs))? {
            let ids = col::<UInt64Array>(&b, "run_id").ok_or_else(|| folder_err(root, "chunk without run_id"))?;
            let first = if b.num_rows() > 0 { ids.value(0) } else { 0 };
            parts.push((first, parts.len(), b));
        }
        parts.sort_by_key(|p| (p.0, p.1));
        for (_, _, b) in parts {
            let bad = || folder_err(root, "chunk with missing or mistyped columns");
            let ids = col::<UInt64Array>(&b, "run_id").ok_or_else(bad)?;
            let sc = col::<UInt64Array>(&b, "scenario_id").ok_or_else(bad)?;
            let dp = col::<UInt64Array>(&b, "design_point").ok_or_else(bad)?;
            let ct = col::<StringArray>(&b, "controller").ok_or_else(bad)?;
            let st = col::<StringArray>(&b, "status").ok_or_else(bad)?;
            let start = t.run_id.len();
            for i in 0..b.num_rows() {
                t.run_id.push(ids.value(i));
                t.scenario_id.push(sc.value(i));
                t.design_point.push(dp.value(i));
                let c = t
                    .controllers
                    .iter()
                    .position(|n| n == ct.value(i))
                    .ok_or_else(|| folder_err(root, format!("unknown controller {}", ct.value(i))))?;
                t.controller.push(c);
                t.ok.push(st.value(i) == RunStatus::Ok.as_str());
                t.infeasible.push(st.value(i) == RunStatus::Infeasible.as_str());
                *t.status_counts.entry(st.value(i).to_string()).or_insert(0) += 1;
            }
            for (fi, f) in t.factors.iter().enumerate() {
                t.factor_values[fi].extend(f64_column(&b, f).ok_or_else(bad)?);
            }
            for (mi, m) in t.metrics.iter().enumerate() {
                let v = f64_column(&b, m).ok_or_else(bad)?;
                t.metric_values[mi]
                    .extend(v.into_iter().enumerate().map(|(i, x)| if t.ok[start + i] { x } else { f64::NAN }));
            }
            if is_saltelli {
                let matrix = col::<StringArray>(&b, "saltelli_matrix").ok_or_else(bad)?;
                let row = col::<UInt32Array>(&b, "saltelli_row").ok_or_else(bad)?;
                // a folder of before `saltelli_noise` reads as `shared` (its names are A, B, AB<i>)
                let scheme = t.saltelli_scheme.map_or_else(SaltelliScheme::default, |s| s.0);
                let d = t.factor_sampled.iter().filter(|s| **s).count();
                for i in 0..b.num_rows() {
                    let block = scheme.block_of(d, matrix.value(i)).ok_or_else(bad)? as u32;
                    t.saltelli.push((block, row.value(i)));
                }
            }
        }
        // rows within and across chunks are now ordered by run_id when chunks do not
        // interleave; sort fully to be safe (shards interleave).
        let mut order: Vec<usize> = (0..t.run_id.len()).collect();
        order.sort_by_key(|&i| t.run_id[i]);
        if order.windows(2).any(|w| w[0] > w[1]) {
            let perm = |v: &Vec<f64>| order.iter().map(|&i| v[i]).collect::<Vec<f64>>();
            t.factor_values = t.factor_values.iter().map(perm).collect();
            t.metric_values = t.metric_values.iter().map(perm).collect();
            t.run_id = order.iter().map(|&i| t.run_id[i]).collect();
            t.scenario_id = order.iter().map(|&i| t.scenario_id[i]).collect();
            t.design_point = order.iter().map(|&i| t.design_point[i]).collect();
            t.controller = order.iter().map(|&i| t.controller[i]).collect();
            t.ok = order.iter().map(|&i| t.ok[i]).collect();
            t.infeasible = order.iter().map(|&i| t.infeasible[i]).collect();
            if is_saltelli {
                t.saltelli = order.iter().map(|&i| t.saltelli[i]).collect();
            }
        }
        Ok(t)
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.run_id.len()
    }

    /// Whether every run of the study has a row (no run has two: [`RunTable::read`] refuses that).
    pub fn is_complete(&self) -> bool {
        self.len() as u64 == self.n_runs
    }

    /// `"incomplete: n of N runs (missing run_id …)"`, when the table is not complete.
    pub fn incompleteness(&self) -> Option<String> {
        let more = if self.n_runs - self.len() as u64 > self.missing_sample.len() as u64 { ", …" } else { "" };
        let ids: Vec<String> = self.missing_sample.iter().map(u64::to_string).collect();
        (!self.is_complete()).then(|| {
            format!("incomplete: {} of {} runs (missing run_id {}{more})", self.len(), self.n_runs, ids.join(", "))
        })
    }

    /// Whether there is no row.
    pub fn is_empty(&self) -> bool {
        self.run_id.is_empty()
    }
}

/// Statistics of a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stats {
    /// Number of values.
    pub n: u64,
    /// Mean.
    pub mean: f64,
    /// Lower end of the 95 % CI of the mean.
    pub ci95_low: f64,
    /// Upper end of the 95 % CI of the mean.
    pub ci95_high: f64,
    /// Sample standard deviation (n − 1).
    pub std: f64,
    /// Median.
    pub p50: f64,
    /// 95th percentile.
    pub p95: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

/// Quantile t₍p, ν₎ of Student's t: exact for ν = 1, 2, else the Cornish–Fisher
/// expansion to order ν⁻⁴ (error < 1e-4 for ν ≥ 3 at p = 0.975).
pub fn student_t_quantile(p: f64, nu: f64) -> f64 {
    if nu <= 1.0 {
        return (std::f64::consts::PI * (p - 0.5)).tan();
    }
    if nu <= 2.0 {
        return (2.0 * p - 1.0) / (2.0 * p * (1.0 - p)).sqrt();
    }
    let z = super::design::inverse_normal_cdf(p);
    let (z2, z3) = (z * z, z * z * z);
    let z5 = z3 * z2;
    let z7 = z5 * z2;
    let z9 = z7 * z2;
    z + (z3 + z) / (4.0 * nu)
        + (5.0 * z5 + 16.0 * z3 + 3.0 * z) / (96.0 * nu * nu)
        + (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / (384.0 * nu.powi(3))
        + (79.0 * z9 + 776.0 * z7 + 1482.0 * z5 - 1920.0 * z3 - 945.0 * z) / (92160.0 * nu.powi(4))
}

/// Percentile of sorted values, linear interpolation ("type 7").
pub fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let h = (sorted.len() - 1) as f64 * q;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// 95 % percentile-bootstrap intervals (type 7 percentiles 2.5 % and 97.5 %) of the
/// components of `stat` over n items: `resamples` resamples of the item indices with
/// replacement, drawn from `ChaCha8Rng::seed_from_u64(seed)`; `stat` gets one resample's
/// indices and returns its components, or declines it (None). One (low, high) per
/// component; none if every resample was declined.
pub fn bootstrap_ci95(
    n: usize,
    resamples: usize,
    seed: u64,
    stat: impl Fn(&[usize]) -> Option<Vec<f64>>,
) -> Vec<(f64, f64)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut idx = vec![0; n];
    let mut draws: Vec<Vec<f64>> = Vec::new();
    for _ in 0..resamples {
        idx.iter_mut().for_each(|i| *i = rng.random_range(0..n));
        if let Some(values) = stat(&idx) {
            draws.resize_with(values.len(), || Vec::with_capacity(resamples));
            draws.iter_mut().zip(values).for_each(|(d, v)| d.push(v));
        }
    }
    draws
        .into_iter()
        .map(|mut d| {
            d.sort_by(f64::total_cmp);
            (percentile(&d, 0.025), percentile(&d, 0.975))
        })
        .collect()
}

/// Statistics of the finite values of `v` (summed in the given order: deterministic).
pub fn stats(v: &[f64]) -> Stats {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| !x.is_nan()).collect();
    let n = s.len();
    if n == 0 {
        let nan = f64::NAN;
        return Stats {
            n: 0,
            mean: nan,
            ci95_low: nan,
            ci95_high: nan,
            std: nan,
            p50: nan,
            p95: nan,
            p99: nan,
            max: nan,
        };
    }
    let mean = s.iter().sum::<f64>() / n as f64;
    let std =
        if n > 1 { (s.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt() } else { f64::NAN };
    let half = if n > 1 { student_t_quantile(0.975, (n - 1) as f64) * std / (n as f64).sqrt() } else { f64::NAN };
    s.sort_by(f64::total_cmp);
    Stats {
        n: n as u64,
        mean,
        ci95_low: mean - half,
        ci95_high: mean + half,
        std,
        p50: percentile(&s, 0.5),
        p95: percentile(&s, 0.95),
        p99: percentile(&s, 0.99),
        max: s[n - 1],
    }
}

/// One row of `summary.parquet`.
#[derive(Debug, Clone)]
pub struct GroupStats {
    /// Controller index.
    pub controller: usize,
    /// Design point (None: all points).
    pub design_point: Option<u64>,
    /// Factor values at the point (None: all points).
    pub factor_values: Option<Vec<f64>>,
    /// Metric index.
    pub metric: usize,
    /// Runs of the group.
    pub n_runs: u64,
    /// Runs with status `infeasible`.
    pub n_infeasible: u64,
    /// Runs of feasible designs with status ≠ ok.
    pub n_failed: u64,
    /// Statistics over the ok runs.
    pub stats: Stats,
}

impl GroupStats {
    /// Failures of the feasible runs: n_failed / (n_runs − n_infeasible), NaN without a feasible run.
    pub fn failure_rate(&self) -> f64 {
        let feasible = self.n_runs - self.n_infeasible;
        if feasible == 0 { f64::NAN } else { self.n_failed as f64 / feasible as f64 }
    }
}

/// One row of `paired_differences.parquet`.
#[derive(Debug, Clone)]
pub struct PairedStats {
    /// First controller (index).
    pub a: usize,
    /// Second controller (index).
    pub b: usize,
    /// Design point (None: all).
    pub design_point: Option<u64>,
    /// Metric index.
    pub metric: usize,
    /// Statistics of m_a − m_b over common ok scenarios.
    pub stats: Stats,
}

/// All summaries of a folder.
#[derive(Debug, Clone)]
pub struct Summary {
    /// Rows read.
    pub n_rows: usize,
    /// The table read.
    pub table: RunTable,
    /// Per controller × design point × metric (and overall).
    pub groups: Vec<GroupStats>,
    /// Paired differences.
    pub paired: Vec<PairedStats>,
    /// Rows per status.
    pub status_counts: BTreeMap<String, u64>,
}

/// Compute the summaries of `table`.
pub fn compute(table: RunTable, status_counts: BTreeMap<String, u64>) -> Summary {
    let nc = table.controllers.len();
    let nm = table.metrics.len();
    // group rows: (controller, design_point) → row indices (sorted by run_id)
    let mut by_point: BTreeMap<(usize, u64), Vec<usize>> = BTreeMap::new();
    for i in 0..table.len() {
        by_point.entry((table.controller[i], table.design_point[i])).or_default().push(i);
    }
    let count = |rows: &[usize], pick: &dyn Fn(usize) -> bool| rows.iter().filter(|&&i| pick(i)).count() as u64;
    let infeasible_and_failed = |rows: &[usize]| {
        (count(rows, &|i| table.infeasible[i]), count(rows, &|i| !table.ok[i] && !table.infeasible[i]))
    };
    let mut groups = Vec::new();
    for c in 0..nc {
        let rows: Vec<usize> = (0..table.len()).filter(|&i| table.controller[i] == c).collect();
        let (infeasible, failed) = infeasible_and_failed(&rows);
        for m in 0..nm {
            let v: Vec<f64> = rows.iter().map(|&i| table.metric_values[m][i]).collect();
            groups.push(GroupStats {
                controller: c,
                design_point: None,
                factor_values: None,
                metric: m,
                n_runs: rows.len() as u64,
                n_infeasible: infeasible,
                n_failed: failed,
                stats: stats(&v),
            });
        }
    }
    for ((c, p), rows) in &by_point {
        let (infeasible, failed) = infeasible_and_failed(rows);
        let fv: Vec<f64> = table.factor_values.iter().map(|f| f[rows[0]]).collect();
        for m in 0..nm {
            let v: Vec<f64> = rows.iter().map(|&i| table.metric_values[m][i]).collect();
            groups.push(GroupStats {
                controller: *c,
                design_point: Some(*p),
                factor_values: Some(fv.clone()),
                metric: m,
                n_runs: rows.len() as u64,
                n_infeasible: infeasible,
                n_failed: failed,
                stats: stats(&v),
            });
        }
    }
    // paired: scenario → per controller row
    let mut paired = Vec::new();
    if nc >= 2 {
        let mut scen: BTreeMap<u64, (u64, Vec<Option<usize>>)> = BTreeMap::new();
        for i in 0..table.len() {
            let e = scen.entry(table.scenario_id[i]).or_insert_with(|| (table.design_point[i], vec![None; nc]));
            e.1[table.controller[i]] = Some(i);
        }
        for a in 0..nc {
            for b in (a + 1)..nc {
                for m in 0..nm {
                    let mut all = Vec::new();
                    let mut per_point: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
                    for (p, rows) in scen.values() {
                        if let (Some(ia), Some(ib)) = (rows[a], rows[b]) {
                            let d = table.metric_values[m][ia] - table.metric_values[m][ib];
                            if !d.is_nan() {
                                all.push(d);
                                per_point.entry(*p).or_default().push(d);
                            }
                        }
                    }
                    paired.push(PairedStats { a, b, design_point: None, metric: m, stats: stats(&all) });
                    for (p, d) in per_point {
                        paired.push(PairedStats { a, b, design_point: Some(p), metric: m, stats: stats(&d) });
                    }
                }
            }
        }
    }
    Summary { n_rows: table.len(), table, groups, paired, status_counts }
}

fn opt(v: f64) -> Option<f64> {
    if v.is_nan() { None } else { Some(v) }
}

pub(crate) fn write_parquet(path: &Path, batch: &RecordBatch) -> Result<(), StudyError> {
    let perr = |e: &dyn std::fmt::Display| StudyError::Parquet { path: path.to_path_buf(), msg: e.to_string() };
    let io = |e| StudyError::io(path, e);
    let mut file = AtomicFile::create_for(path).map_err(io)?;
    let mut w = ArrowWriter::try_new(&mut file, batch.schema(), None).map_err(|e| perr(&e))?;
    w.write(batch).map_err(|e| perr(&e))?;
    w.close().map_err(|e| perr(&e))?;
    file.commit(path, Durability::Durable).map_err(io)
}

fn stats_fields() -> Vec<Field> {
    ["mean", "ci95_low", "ci95_high", "std", "p50", "p95", "p99", "max"]
        .into_iter()
        .map(|n| Field::new(n, DataType::Float64, true))
        .collect()
}

fn stats_columns(s: &[Stats]) -> Vec<ArrayRef> {
    let get: [fn(&Stats) -> f64; 8] =
        [|s| s.mean, |s| s.ci95_low, |s| s.ci95_high, |s| s.std, |s| s.p50, |s| s.p95, |s| s.p99, |s| s.max];
    get.iter().map(|g| Arc::new(Float64Array::from_iter(s.iter().map(|x| opt(g(x))))) as ArrayRef).collect()
}

/// Read a results folder and write `summary.parquet`, `paired_differences.parquet`
/// and `summary.md` into `out`.
pub fn summarize(root: &Path, out: &Path) -> Result<Summary, StudyError> {
    let table = RunTable::read(root)?;
    let status_counts = table.status_counts.clone();
    let s = compute(table, status_counts);
    fs::create_dir_all(out).map_err(|e| StudyError::io(out, e))?;
    let t = &s.table;
    // summary.parquet
    let mut fields =
        vec![Field::new("controller", DataType::Utf8, false), Field::new("design_point", DataType::UInt64, true)];
    fields.extend(t.factors.iter().map(|f| Field::new(f, DataType::Float64, true)));
    fields.extend([
        Field::new("metric", DataType::Utf8, false),
        Field::new("n_runs", DataType::UInt64, false),
        Field::new("n_infeasible", DataType::UInt64, false),
        Field::new("n_failed", DataType::UInt64, false),
        Field::new("failure_rate", DataType::Float64, true),
        Field::new("n", DataType::UInt64, false),
    ]);
    fields.extend(stats_fields());
    let g = &s.groups;
    let mut cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(g.iter().map(|x| t.controllers[x.controller].as_str()))),
        Arc::new(UInt64Array::from_iter(g.iter().map(|x| x.design_point))),
    ];
    for fi in 0..t.factors.len() {
        cols.push(Arc::new(Float64Array::from_iter(g.iter().map(|x| x.factor_values.as_ref().map(|v| v[fi])))));
    }
    cols.push(Arc::new(StringArray::from_iter_values(g.iter().map(|x| t.metrics[x.metric].as_str()))));
    cols.push(Arc::new(UInt64Array::from_iter_values(g.iter().map(|x| x.n_runs))));
    cols.push(Arc::new(UInt64Array::from_iter_values(g.iter().map(|x| x.n_infeasible))));
    cols.push(Arc::new(UInt64Array::from_iter_values(g.iter().map(|x| x.n_failed))));
    cols.push(Arc::new(Float64Array::from_iter(g.iter().map(|x| opt(x.failure_rate())))));
    cols.push(Arc::new(UInt64Array::from_iter_values(g.iter().map(|x| x.stats.n))));
    cols.extend(stats_columns(&g.iter().map(|x| x.stats).collect::<Vec<_>>()));
    let batch =
        RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).map_err(|e| folder_err(out, e.to_string()))?;
    write_parquet(&out.join("summary.parquet"), &batch)?;
    // paired_differences.parquet
    let p = &s.paired;
    let mut fields = vec![
        Field::new("controller_a", DataType::Utf8, false),
        Field::new("controller_b", DataType::Utf8, false),
        Field::new("design_point", DataType::UInt64, true),
        Field::new("metric", DataType::Utf8, false),
        Field::new("n_pairs", DataType::UInt64, false),
    ];
    fields.extend(stats_fields());
    let mut cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(p.iter().map(|x| t.controllers[x.a].as_str()))),
        Arc::new(StringArray::from_iter_values(p.iter().map(|x| t.controllers[x.b].as_str()))),
        Arc::new(UInt64Array::from_iter(p.iter().map(|x| x.design_point))),
        Arc::new(StringArray::from_iter_values(p.iter().map(|x| t.metrics[x.metric].as_str()))),
        Arc::new(UInt64Array::from_iter_values(p.iter().map(|x| x.stats.n))),
    ];
    cols.extend(stats_columns(&p.iter().map(|x| x.stats).collect::<Vec<_>>()));
    let batch =
        RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).map_err(|e| folder_err(out, e.to_string()))?;
    write_parquet(&out.join("paired_differences.parquet"), &batch)?;
    // summary.md
    let mut md = format!("# Summary of study \"{}\"\n\n", t.study_name);
    if let Some(what) = t.incompleteness() {
        md.push_str(&format!(
            "**The results folder is {what}**: the statistics below are over these runs only; `detumble run` on the folder runs the missing ones.\n\n"
        ));
    }
    md.push_str(&format!(
        "{} of {} runs read from `{}`.\n\n| status | runs |\n|---|---|\n",
        s.n_rows,
        t.n_runs,
        root.display()
    ));
    for (k, v) in &s.status_counts {
        md.push_str(&format!("| {k} | {v} |\n"));
    }
    md.push_str("\n## Per controller, all design points\n\nStatistics over the runs with status `ok`; 95 % CI of the mean (Student t). Infeasible runs (the controller cannot be built at the point) are counted apart; the failure rate is over the feasible runs.\n\n");
    md.push_str("| metric | controller | runs | infeasible | failure rate | n | mean | 95 % CI | std | p50 | p95 | p99 | max |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    let mut overall: Vec<&GroupStats> = g.iter().filter(|x| x.design_point.is_none()).collect();
    overall.sort_by_key(|x| (x.metric, x.controller));
    for x in overall {
        let st = &x.stats;
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | [{}, {}] | {} | {} | {} | {} | {} |\n",
            t.metrics[x.metric],
            t.controllers[x.controller],
            x.n_runs,
            x.n_infeasible,
            percent(x.failure_rate()),
            st.n,
            num(st.mean),
            num(st.ci95_low),
            num(st.ci95_high),
            num(st.std),
            num(st.p50),
            num(st.p95),
            num(st.p99),
            num(st.max)
        ));
    }
    if !p.is_empty() {
        md.push_str("\n## Paired differences (a − b over common scenarios), all design points\n\n| metric | a | b | pairs | mean a − b | 95 % CI | std |\n|---|---|---|---|---|---|---|\n");
        for x in p.iter().filter(|x| x.design_point.is_none()) {
            let st = &x.stats;
            md.push_str(&format!(
                "| {} | {} | {} | {} | {} | [{}, {}] | {} |\n",
                t.metrics[x.metric],
                t.controllers[x.a],
                t.controllers[x.b],
                st.n,
                num(st.mean),
                num(st.ci95_low),
                num(st.ci95_high),
                num(st.std)
            ));
        }
    }
    let per_point: Vec<&GroupStats> = g.iter().filter(|x| x.design_point.is_some()).collect();
    md.push_str("\n## Per design point\n\n");
    if per_point.len() > 400 {
        md.push_str(&format!("{} rows: see `summary.parquet`.\n", per_point.len()));
    } else {
        let mut head = "| metric | controller | design point |".to_string();
        let mut sep = "|---|---|---|".to_string();
        for f in &t.factors {
            head.push_str(&format!(" {f} |"));
            sep.push_str("---|");
        }
        md.push_str(&format!(
            "{head} runs | infeasible | failure rate | mean | 95 % CI | p95 | max |\n{sep}---|---|---|---|---|---|---|\n"
        ));
        let mut rows = per_point;
        rows.sort_by_key(|x| (x.metric, x.design_point, x.controller));
        for x in rows {
            let st = &x.stats;
            let fv: String = x
                .factor_values
                .as_ref()
                .map(|v| v.iter().map(|f| format!(" {} |", num(*f))).collect())
                .unwrap_or_default();
            md.push_str(&format!(
                "| {} | {} | {} |{fv} {} | {} | {} | {} | [{}, {}] | {} | {} |\n",
                t.metrics[x.metric],
                t.controllers[x.controller],
                x.design_point.unwrap_or(0),
                x.n_runs,
                x.n_infeasible,
                percent(x.failure_rate()),
                num(st.mean),
                num(st.ci95_low),
                num(st.ci95_high),
                num(st.p95),
                num(st.max)
            ));
        }
    }
    let md_path = out.join("summary.md");
    atomic_write::write_file(&md_path, md.as_bytes()).map_err(|e| StudyError::io(&md_path, e))?;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn t_quantiles_and_stats() {
        assert!((student_t_quantile(0.975, 1.0) - 12.706204736).abs() < 1e-6);
        assert!((student_t_quantile(0.975, 2.0) - 4.302652730).abs() < 1e-6);
        assert!((student_t_quantile(0.975, 5.0) - 2.570581836).abs() < 2e-3);
        assert!((student_t_quantile(0.975, 30.0) - 2.042272456).abs() < 1e-5);
        let s = stats(&[1.0, 2.0, 3.0, 4.0, f64::NAN]);
        assert_eq!(s.n, 4);
        assert_eq!(s.mean, 2.5);
        assert_eq!(s.p50, 2.5);
        assert!((s.p95 - 3.85).abs() < 1e-12);
        assert_eq!(s.max, 4.0);
    }
}
