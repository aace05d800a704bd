//! The verdict of a comparison: for each pair of designs (controllers) a and b and each
//! headline metric ([`crate::sim::metrics::MetricFamily::headline`], overall columns), over
//! the paired scenarios (the same scenario_id, both runs `ok` with a value):
//! - the mean paired difference a − b and its 95 % CI (Student t, as `summarize`);
//! - the win rate of a: the share of pairs where a's value is lower (better), ties
//!   counting half;
//! - the median of the ratios a / b over the pairs with b ≠ 0.
//!
//! The failure rate is judged the same way on the 0/1 indicator "the run is not ok" over
//! the scenarios where both designs are feasible (no median ratio). Lower is better for
//! every headline metric: a design is the better one when the CI of the difference
//! excludes 0.
//!
//! [`verdict_query`] is the DuckDB query that gives the same numbers from the Parquet.

use std::collections::BTreeMap;

use crate::sim::metrics::column_info;
use crate::study::summary::{RunTable, percentile, stats, student_t_quantile};

/// What a verdict row judges.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Judged {
    /// A metric column (index into [`RunTable::metrics`]).
    Metric(usize),
    /// The failure rate over the feasible runs.
    FailureRate,
}

/// The name of the failure-rate row in the tables and queries.
pub const FAILURE_RATE: &str = "failure_rate";

/// One row of the verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict {
    /// First design (controller index).
    pub a: usize,
    /// Second design.
    pub b: usize,
    /// Design point (None: all).
    pub design_point: Option<u64>,
    /// What is judged.
    pub judged: Judged,
    /// Pairs.
    pub n: u64,
    /// Mean of a − b.
    pub mean: f64,
    /// 95 % CI of the mean.
    pub ci95: (f64, f64),
    /// Share of the pairs a wins (ties half).
    pub win_rate_a: f64,
    /// Median of a / b (NaN for the failure rate or without a pair with b ≠ 0).
    pub median_ratio: f64,
}

impl Verdict {
    /// The better design, when the CI of a − b excludes 0.
    pub fn better(&self) -> Option<usize> {
        if self.ci95.1 < 0.0 {
            Some(self.a)
        } else if self.ci95.0 > 0.0 {
            Some(self.b)
        } else {
            None
        }
    }
}

/// The headline metric columns of the table that have a value in some run.
pub fn headline_metrics(t: &RunTable) -> Vec<usize> {
    (0..t.metrics.len())
        .filter(|&m| {
            column_info(&t.metrics[m]).is_some_and(|i| i.family.headline && i.coordinate.is_none())
                && t.metric_values[m].iter().any(|v| v.is_finite())
        })
        .collect()
}

/// The pairs (a, b) in which a is lower, ties counting half (the win count of a).
pub fn wins(pairs: &[(f64, f64)]) -> f64 {
    pairs
        .iter()
        .map(|(x, y)| {
            if x < y {
                1.0
            } else if x == y {
                0.5
            } else {
                0.0
            }
        })
        .sum()
}

fn judge(a: usize, b: usize, design_point: Option<u64>, judged: Judged, pairs: &[(f64, f64)]) -> Verdict {
    let d: Vec<f64> = pairs.iter().map(|(x, y)| x - y).collect();
    let s = stats(&d);
    let wins = wins(pairs);
    let mut ratios: Vec<f64> = match judged {
        Judged::Metric(_) => pairs.iter().filter(|p| p.1 != 0.0).map(|(x, y)| x / y).collect(),
        Judged::FailureRate => Vec::new(),
    };
    ratios.sort_by(f64::total_cmp);
    Verdict {
        a,
        b,
        design_point,
        judged,
        n: s.n,
        mean: s.mean,
        ci95: (s.ci95_low, s.ci95_high),
        win_rate_a: if pairs.is_empty() { f64::NAN } else { wins / pairs.len() as f64 },
        median_ratio: percentile(&ratios, 0.5),
    }
}

/// The verdict of every pair of designs, overall (design_point None) and per design
/// point, for the headline metrics then the failure rate.
pub fn verdicts(t: &RunTable) -> Vec<Verdict> {
    let nc = t.controllers.len();
    let mut by_scenario: BTreeMap<u64, Vec<Option<usize>>> = BTreeMap::new();
    for i in 0..t.len() {
        by_scenario.entry(t.scenario_id[i]).or_insert_with(|| vec![None; nc])[t.controller[i]] = Some(i);
    }
    let mut judged: Vec<Judged> = headline_metrics(t).into_iter().map(Judged::Metric).collect();
    judged.push(Judged::FailureRate);
    let mut out = Vec::new();
    for a in 0..nc {
        for b in (a + 1)..nc {
            for &j in &judged {
                let mut per_point: BTreeMap<u64, Vec<(f64, f64)>> = BTreeMap::new();
                let mut all = Vec::new();
                for rows in by_scenario.values() {
                    let (Some(ia), Some(ib)) = (rows[a], rows[b]) else { continue };
                    let pair = match j {
                        Judged::Metric(m) => (t.metric_values[m][ia], t.metric_values[m][ib]),
                        Judged::FailureRate if t.infeasible[ia] || t.infeasible[ib] => continue,
                        Judged::FailureRate => (f64::from(u8::from(!t.ok[ia])), f64::from(u8::from(!t.ok[ib]))),
                    };
                    if !pair.0.is_nan() && !pair.1.is_nan() {
                        all.push(pair);
                        per_point.entry(t.design_point[ia]).or_default().push(pair);
                    }
                }
                out.push(judge(a, b, None, j, &all));
                out.extend(per_point.iter().map(|(p, v)| judge(a, b, Some(*p), j, v)));
            }
        }
    }
    out
}

/// `CREATE MACRO t975(nu)`: the 0.975 quantile of Student's t as
/// [`student_t_quantile`] computes it (exact for ν ≤ 2, Cornish–Fisher to order ν⁻⁴ above).
pub fn t975_macro() -> String {
    let z = crate::study::design::inverse_normal_cdf(0.975);
    let (z3, z5, z7, z9) = (z.powi(3), z.powi(5), z.powi(7), z.powi(9));
    let c = [
        (z3 + z) / 4.0,
        (5.0 * z5 + 16.0 * z3 + 3.0 * z) / 96.0,
        (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / 384.0,
        (79.0 * z9 + 776.0 * z7 + 1482.0 * z5 - 1920.0 * z3 - 945.0 * z) / 92160.0,
    ];
    format!(
        "CREATE OR REPLACE MACRO t975(nu) AS CASE WHEN nu <= 1 THEN {:.15} WHEN nu <= 2 THEN {:.15}\n  \
         ELSE {z:.15} + {:.15} / nu + {:.15} / nu ^ 2 + {:.15} / nu ^ 3 + {:.15} / nu ^ 4 END;",
        student_t_quantile(0.975, 1.0),
        student_t_quantile(0.975, 2.0),
        c[0],
        c[1],
        c[2],
        c[3]
    )
}

fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', "''"))
}

/// The DuckDB query of the verdict of controllers `a` against `b` on the `metrics`
/// columns (and the failure rate) of the results folder `dir`, overall or per design point.
pub fn verdict_query(dir: &str, a: &str, b: &str, metrics: &[&str], per_point: bool) -> String {
    let cols: Vec<String> = metrics.iter().map(|m| format!("\"{m}\"")).collect();
    let (key, group) = if per_point { ("design_point, ", "design_point, metric") } else { ("", "metric") };
    let (a, b) = (quote(a), quote(b));
    let metric_pairs = if cols.is_empty() {
        String::new()
    } else {
        format!(
            "ok AS (UNPIVOT (SELECT scenario_id, design_point, controller, {cols} FROM runs WHERE status = 'ok')\n  \
             ON {cols} INTO NAME metric VALUE v),\n\
             pairs AS (SELECT x.design_point, x.metric, x.v AS va, y.v AS vb FROM ok x JOIN ok y\n  \
             ON x.scenario_id = y.scenario_id AND x.metric = y.metric WHERE x.controller = {a} AND y.controller = {b}\n  \
             UNION ALL ",
            cols = cols.join(", ")
        )
    };
    let failure_pairs = format!(
        "SELECT x.design_point, '{FAILURE_RATE}' AS metric, (x.status <> 'ok')::DOUBLE AS va,\n  \
         (y.status <> 'ok')::DOUBLE AS vb \
         FROM runs x JOIN runs y ON x.scenario_id = y.scenario_id WHERE x.controller = {a} AND y.controller = {b}\n  \
         AND x.status <> 'infeasible' AND y.status <> 'infeasible')"
    );
    let pairs =
        if cols.is_empty() { format!("pairs AS ({failure_pairs}") } else { format!("{metric_pairs}{failure_pairs}") };
    format!(
        "{macro_}\nWITH runs AS (SELECT * FROM read_parquet('{dir}/runs/**/*.parquet')),\n{pairs}\n\
         SELECT {key}metric, count(*) AS n, avg(va - vb) AS mean_diff,\n  \
         avg(va - vb) - t975(count(*) - 1) * stddev_samp(va - vb) / sqrt(count(*)) AS ci95_low,\n  \
         avg(va - vb) + t975(count(*) - 1) * stddev_samp(va - vb) / sqrt(count(*)) AS ci95_high,\n  \
         avg(CASE WHEN va < vb THEN 1.0 WHEN va = vb THEN 0.5 ELSE 0.0 END) AS win_rate_a,\n  \
         median(va / vb) FILTER (WHERE vb <> 0 AND metric <> '{FAILURE_RATE}') AS median_ratio\n\
         FROM pairs GROUP BY {group} ORDER BY {group};",
        macro_ = t975_macro()
    )
}
