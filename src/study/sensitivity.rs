//! Sobol sensitivity indices of a Saltelli results folder, computed from its Parquet files.
//!
//! The design's rows come in blocks A, B, A_B^i (A with column i from B) and, with
//! `saltelli_second_order`, B_A^i, of N rows each ([`super::design`]). The model value of a
//! design point, per controller and metric, is the mean of the metric over the point's `ok`
//! replicates; a row j takes part only when every one of its points has a value. The
//! values over the n rows taken are first centred by their mean over every block (as
//! SALib's `sobol.analyze`, which also divides by their standard deviation), so that the
//! indices do not change when a constant is added to the metric. With f_A, f_B, f_AB^i,
//! f_BA^i the centred values and V the variance (divisor 2n) of f_A and f_B pooled:
//! - first order (Saltelli et al. 2010, eq. (b) of table 2):
//!   S1_i = (1/n) Σ_j f_B(j) · (f_AB^i(j) − f_A(j)) / V;
//! - total (Jansen 1999): ST_i = (1/2n) Σ_j (f_A(j) − f_AB^i(j))² / V;
//! - second order (Saltelli 2002): S2_ik = (1/n) Σ_j (f_BA^i(j) f_AB^k(j) − f_A(j) f_B(j)) / V
//!   − S1_i − S1_k;
//! - the scenario seed: with `saltelli_noise = "factor"` it is factor i = d and has these
//!   indices; with `"shared"` (A and B rows on the same seed) its first-order share of the
//!   variance is (1/n) Σ_j f_A(j) f_B(j) / V (A and B share only the seed), and its total
//!   index is not estimable. Under `"shared"` a factor's S1 includes its interactions with
//!   the noise; a factor without effect gets S1 = ST = 0 exactly.
//!
//! The 95 % CIs are bootstrap percentile intervals (type 7 percentiles 2.5 % and 97.5 %)
//! over [`BOOTSTRAP_RESAMPLES`] resamples of the rows j with replacement (of the values
//! centred once, as SALib resamples), drawn from
//! `ChaCha8Rng::seed_from_u64(splitmix64(master_seed ^ BOOTSTRAP_SALT))`, the same stream
//! for every (controller, grid point, metric): the indices are deterministic.
//!
//! Warnings: a base size N that is not a power of 2 (the Sobol points are balanced at
//! powers of 2 only), a CI wider than 1 (the range of an index: the estimate says nothing),
//! a folder written before `study.saltelli_noise` (its matrices ran on seeds of their own).
//!
//! A Saltelli design crossed with grid factors gets indices per grid point (`grid_point`:
//! the grid points in design-point order, 0 without grid factors).

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, Float64Array, RecordBatch, StringArray, UInt64Array};
use arrow_schema::{DataType, Field, Schema};

use super::StudyError;
use super::design::{SaltelliNoise, SaltelliScheme, splitmix64};
use super::summary::{RunTable, bootstrap_ci95, write_parquet};

/// Bootstrap resamples of each CI.
pub const BOOTSTRAP_RESAMPLES: usize = 1000;
/// Salt mixed into the master seed for the bootstrap stream.
pub const BOOTSTRAP_SALT: u64 = 0x736f_626f_6c00_0001;
/// The `factor` name of the scenario seed (a fixed column of `runs.parquet`, so no
/// factor column can take it).
pub const SEED_FACTOR: &str = "seed";

/// An estimate with its bootstrap 95 % CI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interval {
    /// The estimate over every row.
    pub value: f64,
    /// 2.5 % bootstrap percentile.
    pub ci95_low: f64,
    /// 97.5 % bootstrap percentile.
    pub ci95_high: f64,
}

impl Interval {
    const NAN: Interval = Interval { value: f64::NAN, ci95_low: f64::NAN, ci95_high: f64::NAN };

    /// `"<what> CI [low, high] is wider than 1, …"` when the CI is wider than an index's range.
    fn width_warning(self, what: &str) -> Option<String> {
        (self.ci95_high - self.ci95_low > 1.0).then(|| {
            format!(
                "{what} CI [{:.3}, {:.3}] is wider than 1, the range of an index: more rows (samples) needed",
                self.ci95_low, self.ci95_high
            )
        })
    }
}

/// The Sobol indices of one factor (or the scenario seed) for one controller, grid point and metric.
#[derive(Debug, Clone, PartialEq)]
pub struct SobolIndices {
    /// Controller index.
    pub controller: usize,
    /// Grid point (0 without grid factors).
    pub grid_point: u64,
    /// Metric index.
    pub metric: usize,
    /// Factor index (into [`RunTable::factors`]); None for the scenario seed.
    pub factor: Option<usize>,
    /// Rows j taken (every point of the row has a value).
    pub n: u64,
    /// First-order index S1 (the seed under `shared`: its first-order share of the variance).
    pub first_order: Interval,
    /// Total index ST (NaN for the seed under `shared`).
    pub total: Interval,
    /// Warnings about these estimates (the study's and the CIs').
    pub warnings: Vec<String>,
}

/// A second-order index S2 of a pair of factors.
#[derive(Debug, Clone, PartialEq)]
pub struct SecondOrder {
    /// Controller index.
    pub controller: usize,
    /// Grid point (0 without grid factors).
    pub grid_point: u64,
    /// Metric index.
    pub metric: usize,
    /// The pair i < k (file order; None = the scenario seed, last).
    pub factors: [Option<usize>; 2],
    /// Rows j taken.
    pub n: u64,
    /// S2_ik.
    pub s2: Interval,
    /// Warnings about this estimate.
    pub warnings: Vec<String>,
}

/// Everything `sensitivity` computes of a folder.
#[derive(Debug, Clone, PartialEq)]
pub struct Sensitivity {
    /// S1 and ST per factor (and the scenario seed), controller, grid point and metric.
    pub indices: Vec<SobolIndices>,
    /// S2 per pair (with `saltelli_second_order` only).
    pub second_order: Vec<SecondOrder>,
    /// Warnings about the whole study (sample size, seeds).
    pub notes: Vec<String>,
}

/// The model values of the n rows taken: f_A, f_B, one f_AB^i per Saltelli factor and,
/// for second order, one f_BA^i per Saltelli factor (else empty).
#[derive(Debug, Clone, PartialEq)]
pub struct Outputs {
    /// f_A(j).
    pub a: Vec<f64>,
    /// f_B(j).
    pub b: Vec<f64>,
    /// f_AB^i(j), per factor i.
    pub ab: Vec<Vec<f64>>,
    /// f_BA^i(j), per factor i (empty without second order).
    pub ba: Vec<Vec<f64>>,
}

/// The indices of [`Outputs`] (each with its CI): S1 and ST per factor, S2 per pair
/// (i, k), i < k, in row-major order, and the A·B share (the seed's under `shared`).
#[derive(Debug, Clone, PartialEq)]
pub struct Estimates {
    /// S1_i.
    pub s1: Vec<Interval>,
    /// ST_i.
    pub st: Vec<Interval>,
    /// S2_ik, i < k.
    pub s2: Vec<Interval>,
    /// (1/n) Σ_j f_A(j) f_B(j) / V.
    pub ab_share: Interval,
}

impl Outputs {
    /// The values minus their mean over every block.
    fn centred(&self) -> Outputs {
        let all = || [&self.a, &self.b].into_iter().chain(&self.ab).chain(&self.ba);
        let count: usize = all().map(Vec::len).sum();
        let mean = all().flatten().sum::<f64>() / count as f64;
        let c = |v: &Vec<f64>| v.iter().map(|x| x - mean).collect::<Vec<f64>>();
        Outputs {
            a: c(&self.a),
            b: c(&self.b),
            ab: self.ab.iter().map(c).collect(),
            ba: self.ba.iter().map(c).collect(),
        }
    }

    /// The estimates over the rows `idx` (with repeats) of centred values, flattened as
    /// S1…, ST…, S2…, A·B share; NaN when the pooled variance is zero.
    fn estimates(&self, idx: &[usize]) -> Vec<f64> {
        let (dims, pairs) =
            (self.ab.len(), if self.ba.is_empty() { 0 } else { self.ab.len() * (self.ab.len() - 1) / 2 });
        let n = idx.len() as f64;
        let mean_of = |f: &dyn Fn(usize) -> f64| idx.iter().map(|&j| f(j)).sum::<f64>() / n;
        let m = mean_of(&|j| self.a[j] + self.b[j]) / 2.0;
        let var = mean_of(&|j| (self.a[j] - m).powi(2) + (self.b[j] - m).powi(2)) / 2.0;
        if var <= 0.0 || var.is_nan() {
            return vec![f64::NAN; 2 * dims + pairs + 1];
        }
        let (a, b) = (&self.a, &self.b);
        let s1: Vec<f64> = self.ab.iter().map(|y| mean_of(&|j| b[j] * (y[j] - a[j])) / var).collect();
        let st = self.ab.iter().map(|y| mean_of(&|j| (a[j] - y[j]).powi(2)) / 2.0 / var);
        let mut out: Vec<f64> = s1.iter().copied().chain(st).collect();
        if !self.ba.is_empty() {
            for i in 0..dims {
                for k in i + 1..dims {
                    let (ba, ab) = (&self.ba[i], &self.ab[k]);
                    out.push(mean_of(&|j| ba[j] * ab[j] - a[j] * b[j]) / var - s1[i] - s1[k]);
                }
            }
        }
        out.push(mean_of(&|j| a[j] * b[j]) / var);
        out
    }

    /// The estimates over every row and their bootstrap CIs (stream seeded from `seed`).
    pub fn intervals(&self, seed: u64) -> Estimates {
        let c = self.centred();
        let n = c.a.len();
        let all: Vec<usize> = (0..n).collect();
        let point = c.estimates(&all);
        let ci =
            bootstrap_ci95(n, BOOTSTRAP_RESAMPLES, splitmix64(seed ^ BOOTSTRAP_SALT), |idx| Some(c.estimates(idx)));
        let mut it =
            point.into_iter().zip(ci).map(|(value, (low, high))| Interval { value, ci95_low: low, ci95_high: high });
        let dims = c.ab.len();
        let pairs = if c.ba.is_empty() { 0 } else { dims * (dims - 1) / 2 };
        let s1 = it.by_ref().take(dims).collect();
        let st = it.by_ref().take(dims).collect();
        let s2 = it.by_ref().take(pairs).collect();
        Estimates { s1, st, s2, ab_share: it.next().expect("the A·B share") }
    }
}

/// Per design row j: the metric means of its points (blocks A, B, A_B^0, …), per metric.
type Rows = BTreeMap<u32, Vec<Vec<Mean>>>;

#[derive(Debug, Clone, Copy, Default)]
struct Mean {
    sum: f64,
    n: u32,
}

impl Mean {
    fn value(self) -> Option<f64> {
        (self.n > 0).then(|| self.sum / f64::from(self.n))
    }
}

/// The grid point of every row: the ordinal of its grid factors' values, in design-point order.
fn grid_points(t: &RunTable) -> Vec<u64> {
    let grid: Vec<usize> = (0..t.factors.len()).filter(|&f| !t.factor_sampled[f]).collect();
    let mut seen: BTreeMap<Vec<u64>, u64> = BTreeMap::new();
    let mut order: Vec<usize> = (0..t.len()).collect();
    order.sort_by_key(|&i| t.design_point[i]);
    let mut of_row = vec![0; t.len()];
    for i in order {
        let key: Vec<u64> = grid.iter().map(|&f| t.factor_values[f][i].to_bits()).collect();
        let next = seen.len() as u64;
        of_row[i] = *seen.entry(key).or_insert(next);
    }
    of_row
}

/// The warnings about a whole Saltelli table: its base size and its seeds.
fn study_notes(t: &RunTable) -> Vec<String> {
    let mut notes = Vec::new();
    match t.saltelli_scheme {
        Some((_, n)) if !n.is_power_of_two() => notes.push(format!(
            "study.samples = {n} is not a power of 2: the Sobol points are balanced at powers of 2 only \
             (use {} or {})",
            n.next_power_of_two() / 2,
            n.next_power_of_two()
        )),
        Some(_) => {}
        None => notes.push(
            "the folder was written before study.saltelli_noise: its matrices ran on seeds of their own, so the \
             noise acts as a hidden factor in every index (rerun it to get the seed shared)"
                .to_string(),
        ),
    }
    notes
}

/// The Sobol indices of every sampled factor and the scenario seed, per controller, grid
/// point and metric (only `metric` when given), of a Saltelli results table (refused with
/// [`StudyError::Arg`] for another design).
pub fn sensitivity(t: &RunTable, metric: Option<usize>) -> Result<Sensitivity, StudyError> {
    if t.design != "saltelli" {
        return Err(StudyError::Arg {
            arg: "<results>".into(),
            reason: format!(
                "study \"{}\" has design = \"{}\"; Sobol indices need design = \"saltelli\"",
                t.study_name, t.design
            ),
        });
    }
    let sampled: Vec<usize> = (0..t.factors.len()).filter(|&f| t.factor_sampled[f]).collect();
    let scheme = t.saltelli_scheme.map_or_else(SaltelliScheme::default, |s| s.0);
    let legacy = t.saltelli_scheme.is_none();
    let dims = scheme.dims(sampled.len());
    let blocks = scheme.blocks(sampled.len());
    // the Saltelli factors: the sampled ones, then the seed under `factor`
    let factors: Vec<Option<usize>> = (0..dims).map(|i| sampled.get(i).copied()).collect();
    let notes = study_notes(t);
    let grid = grid_points(t);
    let mut groups: BTreeMap<(usize, u64), Rows> = BTreeMap::new();
    for (i, &(block, j)) in t.saltelli.iter().enumerate() {
        let rows = groups.entry((t.controller[i], grid[i])).or_default();
        let cells = rows.entry(j).or_insert_with(|| vec![vec![Mean::default(); t.metrics.len()]; blocks]);
        let Some(cell) = cells.get_mut(block as usize) else { continue };
        for (m, c) in cell.iter_mut().enumerate() {
            let v = t.metric_values[m][i];
            if !v.is_nan() {
                c.sum += v;
                c.n += 1;
            }
        }
    }
    let mut out = Sensitivity { indices: Vec::new(), second_order: Vec::new(), notes: notes.clone() };
    for ((controller, grid_point), rows) in &groups {
        for m in (0..t.metrics.len()).filter(|m| metric.is_none_or(|x| x == *m)) {
            let complete: Vec<Vec<f64>> = rows
                .values()
                .filter_map(|cells| cells.iter().map(|c| c[m].value()).collect::<Option<Vec<f64>>>())
                .collect();
            if complete.len() < 2 {
                continue;
            }
            let column = |b: usize| complete.iter().map(|r| r[b]).collect::<Vec<f64>>();
            let outputs = Outputs {
                a: column(0),
                b: column(1),
                ab: (2..2 + dims).map(column).collect(),
                ba: (2 + dims..blocks).map(column).collect(),
            };
            let e = outputs.intervals(t.master_seed);
            let n = complete.len() as u64;
            let warned = |parts: &[(Interval, &str)]| -> Vec<String> {
                notes.iter().cloned().chain(parts.iter().filter_map(|(i, what)| i.width_warning(what))).collect()
            };
            let mut push = |factor: Option<usize>, first_order: Interval, total: Interval| {
                let warnings = warned(&[(first_order, "S1"), (total, "ST")]);
                let (controller, grid_point) = (*controller, *grid_point);
                out.indices.push(SobolIndices {
                    controller,
                    grid_point,
                    metric: m,
                    factor,
                    n,
                    first_order,
                    total,
                    warnings,
                });
            };
            for (k, &factor) in factors.iter().enumerate() {
                push(factor, e.s1[k], e.st[k]);
            }
            if scheme.noise == SaltelliNoise::Shared && !legacy {
                push(None, e.ab_share, Interval::NAN);
            }
            let pairs = (0..dims).flat_map(|i| (i + 1..dims).map(move |k| (i, k)));
            for ((i, k), s2) in pairs.zip(e.s2) {
                out.second_order.push(SecondOrder {
                    controller: *controller,
                    grid_point: *grid_point,
                    metric: m,
                    factors: [factors[i], factors[k]],
                    n,
                    s2,
                    warnings: warned(&[(s2, "S2")]),
                });
            }
        }
    }
    Ok(out)
}

/// The `factor` name of an index: the factor's column, or [`SEED_FACTOR`].
pub fn factor_name(t: &RunTable, factor: Option<usize>) -> &str {
    factor.map_or(SEED_FACTOR, |f| t.factors[f].as_str())
}

/// Write `batch` of `fields`, `cols` as `path`.
fn write_batch(path: &Path, fields: Vec<Field>, cols: Vec<ArrayRef>) -> Result<(), StudyError> {
    let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), cols)
        .map_err(|e| StudyError::Parquet { path: path.to_path_buf(), msg: e.to_string() })?;
    write_parquet(path, &batch)
}

/// A nullable Float64 column (NaN → null).
fn f64s<T>(rows: &[T], get: impl Fn(&T) -> f64) -> ArrayRef {
    Arc::new(Float64Array::from_iter(rows.iter().map(|x| Some(get(x)).filter(|v| !v.is_nan()))))
}

/// A nullable Utf8 column of the warnings joined by "; " (none → null).
fn warnings<T>(rows: &[T], get: impl Fn(&T) -> &[String]) -> ArrayRef {
    Arc::new(StringArray::from_iter(rows.iter().map(|x| Some(get(x).join("; ")).filter(|w| !w.is_empty()))))
}

/// A factor column: its name and the factor index of a row (`None`: not a factor's row).
type FactorColumn<'a, T> = (&'a str, &'a dyn Fn(&T) -> Option<usize>);

/// The key columns (controller, grid_point, …, metric, n) and their fields, `factor_cols`
/// naming the factor columns.
fn key_columns<T>(
    t: &RunTable,
    rows: &[T],
    key: impl Fn(&T) -> (usize, u64, usize, u64),
    factor_cols: &[FactorColumn<'_, T>],
) -> (Vec<Field>, Vec<ArrayRef>) {
    let mut fields =
        vec![Field::new("controller", DataType::Utf8, false), Field::new("grid_point", DataType::UInt64, false)];
    let mut cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(rows.iter().map(|x| t.controllers[key(x).0].as_str()))),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|x| key(x).1))),
    ];
    for (name, get) in factor_cols {
        fields.push(Field::new(*name, DataType::Utf8, false));
        cols.push(Arc::new(StringArray::from_iter_values(rows.iter().map(|x| factor_name(t, get(x))))));
    }
    fields.extend([Field::new("metric", DataType::Utf8, false), Field::new("n", DataType::UInt64, false)]);
    cols.push(Arc::new(StringArray::from_iter_values(rows.iter().map(|x| t.metrics[key(x).2].as_str()))));
    cols.push(Arc::new(UInt64Array::from_iter_values(rows.iter().map(|x| key(x).3))));
    (fields, cols)
}

/// Write the indices into `dir`: `sensitivity.parquet` and, with second-order indices,
/// `sensitivity_s2.parquet` (removed when there are none; columns in docs/results.md).
pub fn write_sensitivity(dir: &Path, t: &RunTable, s: &Sensitivity) -> Result<(), StudyError> {
    let nullable = |n: &str, d: DataType| Field::new(n, d, true);
    let rows = &s.indices;
    let (mut fields, mut cols) = key_columns(
        t,
        rows,
        |x| (x.controller, x.grid_point, x.metric, x.n),
        &[("factor", &|x: &SobolIndices| x.factor)],
    );
    fields.extend(
        ["s1", "s1_ci95_low", "s1_ci95_high", "st", "st_ci95_low", "st_ci95_high"]
            .map(|n| nullable(n, DataType::Float64)),
    );
    fields.push(nullable("warning", DataType::Utf8));
    cols.extend([
        f64s(rows, |x| x.first_order.value),
        f64s(rows, |x| x.first_order.ci95_low),
        f64s(rows, |x| x.first_order.ci95_high),
        f64s(rows, |x| x.total.value),
        f64s(rows, |x| x.total.ci95_low),
        f64s(rows, |x| x.total.ci95_high),
        warnings(rows, |x| &x.warnings),
    ]);
    write_batch(&dir.join("sensitivity.parquet"), fields, cols)?;
    let path = dir.join("sensitivity_s2.parquet");
    let rows = &s.second_order;
    if rows.is_empty() {
        return match std::fs::remove_file(&path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(StudyError::Io { path, source: e }),
            _ => Ok(()),
        };
    }
    let (mut fields, mut cols) = key_columns(
        t,
        rows,
        |x| (x.controller, x.grid_point, x.metric, x.n),
        &[("factor_i", &|x: &SecondOrder| x.factors[0]), ("factor_k", &|x: &SecondOrder| x.factors[1])],
    );
    fields.extend(["s2", "s2_ci95_low", "s2_ci95_high"].map(|n| nullable(n, DataType::Float64)));
    fields.push(nullable("warning", DataType::Utf8));
    cols.extend([
        f64s(rows, |x| x.s2.value),
        f64s(rows, |x| x.s2.ci95_low),
        f64s(rows, |x| x.s2.ci95_high),
        warnings(rows, |x| &x.warnings),
    ]);
    write_batch(&path, fields, cols)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// f_A, f_B, f_AB^i, f_BA^i of `f` on n rows of two uniform factors.
    fn outputs(n: usize, f: impl Fn([f64; 2]) -> f64) -> Outputs {
        let u = |j: usize, k: u64| splitmix64(j as u64 * 7 + k) as f64 / u64::MAX as f64;
        let (a, b): (Vec<[f64; 2]>, Vec<[f64; 2]>) = (0..n).map(|j| ([u(j, 0), u(j, 1)], [u(j, 2), u(j, 3)])).unzip();
        let cross = |x: &[[f64; 2]], y: &[[f64; 2]], i: usize| -> Vec<f64> {
            (0..n).map(|j| f(std::array::from_fn(|k| if k == i { y[j][k] } else { x[j][k] }))).collect()
        };
        Outputs {
            a: a.iter().map(|&x| f(x)).collect(),
            b: b.iter().map(|&x| f(x)).collect(),
            ab: (0..2).map(|i| cross(&a, &b, i)).collect(),
            ba: (0..2).map(|i| cross(&b, &a, i)).collect(),
        }
    }

    #[test]
    fn an_additive_model_has_equal_first_order_and_total_indices() {
        // y = 2·x0 + x1: S1 = ST = 4/5 and 1/5, S2 = 0
        let o = outputs(4096, |x| 2.0 * x[0] + x[1]);
        let e = o.intervals(1);
        for (i, want) in [0.8, 0.2].into_iter().enumerate() {
            let (s1, st) = (e.s1[i], e.st[i]);
            assert!(s1.ci95_low <= want && want <= s1.ci95_high, "S1_{i} = {s1:?}");
            assert!(st.ci95_low <= want && want <= st.ci95_high, "ST_{i} = {st:?}");
        }
        assert!(e.s2[0].ci95_low <= 0.0 && 0.0 <= e.s2[0].ci95_high, "S2 = {:?}", e.s2[0]);
        assert_eq!(e, o.intervals(1), "deterministic");
    }

    #[test]
    fn a_constant_added_to_the_metric_leaves_every_index_unchanged() {
        // a model with an interaction, so that S1 < ST and S2 ≠ 0; N = 64 as in issue 27
        let f = |x: [f64; 2]| x[0] + x[1] * x[1] + 2.0 * x[0] * x[1];
        let (o, shifted) = (outputs(64, f), outputs(64, |x| f(x) + 100.0));
        let (e, es) = (o.intervals(3), shifted.intervals(3));
        let flat = |e: &Estimates| -> Vec<f64> {
            e.s1.iter().chain(&e.st).chain(&e.s2).flat_map(|i| [i.value, i.ci95_low, i.ci95_high]).collect()
        };
        for (x, y) in flat(&e).into_iter().zip(flat(&es)) {
            assert!((x - y).abs() < 1e-12, "{x} vs {y} after +100: {e:?} {es:?}");
        }
    }

    #[test]
    fn a_factor_without_effect_gets_zero_indices() {
        let e = outputs(256, |x| (3.0 * x[0]).sin()).intervals(5);
        assert_eq!((e.s1[1].value, e.st[1].value), (0.0, 0.0), "{e:?}");
    }
}
