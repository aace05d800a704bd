//! Sobol sensitivity indices of a Saltelli results folder, computed from its Parquet files.
//!
//! The design's rows come in blocks A, B and A_B^i (A with column i from B) of N rows
//! each ([`super::design`]). The model value of a design point, per controller and metric,
//! is the mean of the metric over the point's `ok` replicates; a row j takes part only
//! when every one of its d + 2 points has a value. With f_A, f_B, f_AB^i those values over
//! the n rows taken and V the variance (divisor 2n) of f_A and f_B pooled:
//! - first order (Saltelli et al. 2010, eq. (b) of table 2):
//!   S1_i = (1/n) Σ_j f_B(j) · (f_AB^i(j) − f_A(j)) / V;
//! - total (Jansen 1999): ST_i = (1/2n) Σ_j (f_A(j) − f_AB^i(j))² / V.
//!
//! The 95 % CIs are bootstrap percentile intervals (type 7 percentiles 2.5 % and 97.5 %)
//! over [`BOOTSTRAP_RESAMPLES`] resamples of the rows j with replacement, drawn from
//! `ChaCha8Rng::seed_from_u64(splitmix64(master_seed ^ BOOTSTRAP_SALT))`, the same stream
//! for every (controller, grid point, metric): the indices are deterministic.
//!
//! A Saltelli design crossed with grid factors gets indices per grid point (`grid_point`:
//! the grid points in design-point order, 0 without grid factors).

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{ArrayRef, Float64Array, RecordBatch, StringArray, UInt64Array};
use arrow_schema::{DataType, Field, Schema};

use super::StudyError;
use super::design::splitmix64;
use super::summary::{RunTable, bootstrap_ci95, write_parquet};

/// Bootstrap resamples of each CI.
pub const BOOTSTRAP_RESAMPLES: usize = 1000;
/// Salt mixed into the master seed for the bootstrap stream.
pub const BOOTSTRAP_SALT: u64 = 0x736f_626f_6c00_0001;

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

/// The Sobol indices of one sampled factor for one controller, grid point and metric.
#[derive(Debug, Clone, PartialEq)]
pub struct SobolIndices {
    /// Controller index.
    pub controller: usize,
    /// Grid point (0 without grid factors).
    pub grid_point: u64,
    /// Metric index.
    pub metric: usize,
    /// Factor index (into [`RunTable::factors`]).
    pub factor: usize,
    /// Rows j taken (every point of the row has a value).
    pub n: u64,
    /// First-order index S1.
    pub first_order: Interval,
    /// Total index ST.
    pub total: Interval,
}

/// Per design row j: the metric means of its d + 2 points (blocks A, B, A_B^0, …), per metric.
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

/// S1 and ST of every factor from the model values at the rows `idx` (with repeats) of
/// f_A, f_B and f_AB^i (see the module docs); NaN when the pooled variance is zero.
pub fn sobol_estimates(idx: &[usize], ya: &[f64], yb: &[f64], yab: &[Vec<f64>]) -> Vec<(f64, f64)> {
    let n = idx.len() as f64;
    let mean = idx.iter().map(|&j| ya[j] + yb[j]).sum::<f64>() / (2.0 * n);
    let var = idx.iter().map(|&j| (ya[j] - mean).powi(2) + (yb[j] - mean).powi(2)).sum::<f64>() / (2.0 * n);
    yab.iter()
        .map(|y| {
            if var <= 0.0 {
                return (f64::NAN, f64::NAN);
            }
            let s1 = idx.iter().map(|&j| yb[j] * (y[j] - ya[j])).sum::<f64>() / n / var;
            let st = idx.iter().map(|&j| (ya[j] - y[j]).powi(2)).sum::<f64>() / (2.0 * n) / var;
            (s1, st)
        })
        .collect()
}

/// The estimates and their bootstrap CIs of f_A, f_B, f_AB^i (n rows each), one pair per factor.
pub fn sobol_intervals(ya: &[f64], yb: &[f64], yab: &[Vec<f64>], seed: u64) -> Vec<(Interval, Interval)> {
    let n = ya.len();
    let all: Vec<usize> = (0..n).collect();
    let point = sobol_estimates(&all, ya, yb, yab);
    // per resample: S1 and ST of every factor, interleaved
    let stat =
        |idx: &[usize]| Some(sobol_estimates(idx, ya, yb, yab).into_iter().flat_map(|(s1, st)| [s1, st]).collect());
    let ci = bootstrap_ci95(n, BOOTSTRAP_RESAMPLES, splitmix64(seed ^ BOOTSTRAP_SALT), stat);
    let interval = |value: f64, (low, high): (f64, f64)| Interval { value, ci95_low: low, ci95_high: high };
    point.into_iter().zip(ci.chunks(2)).map(|((s1, st), c)| (interval(s1, c[0]), interval(st, c[1]))).collect()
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

/// The Sobol indices of every sampled factor, per controller, grid point and metric, of a
/// Saltelli results table (refused with [`StudyError::Arg`] for another design).
pub fn sensitivity(t: &RunTable) -> Result<Vec<SobolIndices>, StudyError> {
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
    let blocks = sampled.len() + 2;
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
    let mut out = Vec::new();
    for ((controller, grid_point), rows) in &groups {
        for metric in 0..t.metrics.len() {
            let complete: Vec<Vec<f64>> = rows
                .values()
                .filter_map(|cells| cells.iter().map(|c| c[metric].value()).collect::<Option<Vec<f64>>>())
                .collect();
            if complete.len() < 2 {
                continue;
            }
            let column = |b: usize| complete.iter().map(|r| r[b]).collect::<Vec<f64>>();
            let yab: Vec<Vec<f64>> = (2..blocks).map(column).collect();
            let intervals = sobol_intervals(&column(0), &column(1), &yab, t.master_seed);
            for (k, (first_order, total)) in intervals.into_iter().enumerate() {
                out.push(SobolIndices {
                    controller: *controller,
                    grid_point: *grid_point,
                    metric,
                    factor: sampled[k],
                    n: complete.len() as u64,
                    first_order,
                    total,
                });
            }
        }
    }
    Ok(out)
}

/// Write the indices as `path` (`sensitivity.parquet`, columns documented in docs/results.md).
pub fn write_sensitivity(path: &Path, t: &RunTable, s: &[SobolIndices]) -> Result<(), StudyError> {
    let f64s = |get: &dyn Fn(&SobolIndices) -> f64| -> ArrayRef {
        Arc::new(Float64Array::from_iter(s.iter().map(|x| Some(get(x)).filter(|v| !v.is_nan()))))
    };
    let fields: Vec<Field> = [("controller", DataType::Utf8), ("grid_point", DataType::UInt64)]
        .into_iter()
        .chain([("factor", DataType::Utf8), ("metric", DataType::Utf8), ("n", DataType::UInt64)])
        .map(|(n, d)| Field::new(n, d, false))
        .chain(
            ["s1", "s1_ci95_low", "s1_ci95_high", "st", "st_ci95_low", "st_ci95_high"]
                .map(|n| Field::new(n, DataType::Float64, true)),
        )
        .collect();
    let cols: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(s.iter().map(|x| t.controllers[x.controller].as_str()))),
        Arc::new(UInt64Array::from_iter_values(s.iter().map(|x| x.grid_point))),
        Arc::new(StringArray::from_iter_values(s.iter().map(|x| t.factors[x.factor].as_str()))),
        Arc::new(StringArray::from_iter_values(s.iter().map(|x| t.metrics[x.metric].as_str()))),
        Arc::new(UInt64Array::from_iter_values(s.iter().map(|x| x.n))),
        f64s(&|x| x.first_order.value),
        f64s(&|x| x.first_order.ci95_low),
        f64s(&|x| x.first_order.ci95_high),
        f64s(&|x| x.total.value),
        f64s(&|x| x.total.ci95_low),
        f64s(&|x| x.total.ci95_high),
    ];
    let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), cols)
        .map_err(|e| StudyError::Parquet { path: path.to_path_buf(), msg: e.to_string() })?;
    write_parquet(path, &batch)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_additive_model_has_equal_first_order_and_total_indices() {
        // y = 2·x0 + x1 on a regular lattice: S1 = ST = 4/5 and 1/5 in the limit
        let n = 4096;
        let u = |j: usize, k: u64| splitmix64(j as u64 * 7 + k) as f64 / u64::MAX as f64;
        let (a, b): (Vec<[f64; 2]>, Vec<[f64; 2]>) = (0..n).map(|j| ([u(j, 0), u(j, 1)], [u(j, 2), u(j, 3)])).unzip();
        let f = |x: [f64; 2]| 2.0 * x[0] + x[1];
        let ya: Vec<f64> = a.iter().map(|&x| f(x)).collect();
        let yb: Vec<f64> = b.iter().map(|&x| f(x)).collect();
        let yab: Vec<Vec<f64>> = (0..2)
            .map(|i| (0..n).map(|j| f(std::array::from_fn(|k| if k == i { b[j][k] } else { a[j][k] }))).collect())
            .collect();
        let s = sobol_intervals(&ya, &yb, &yab, 1);
        for (i, want) in [0.8, 0.2].into_iter().enumerate() {
            let (s1, st) = s[i];
            assert!(s1.ci95_low <= want && want <= s1.ci95_high, "S1_{i} = {s1:?}");
            assert!(st.ci95_low <= want && want <= st.ci95_high, "ST_{i} = {st:?}");
        }
        assert_eq!(s, sobol_intervals(&ya, &yb, &yab, 1), "deterministic");
    }
}
