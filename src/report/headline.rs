//! The headline of a comparison, what the report opens with: per pair of designs a and b
//! and per headline metric, over the paired scenarios (the same scenario_id, both runs
//! `ok` with a value, as [`super::verdict`]), which design is better on each chosen
//! statistic, by how much and how often:
//! - `mean`: the mean of a − b with its 95 % CI (Student t), the ratio of the means a / b
//!   and the win rate of a (the share of pairs where a is lower, ties half);
//! - `pNN` (a quantile, `p95` the tail): pNN(a) − pNN(b) (type 7) with its 95 %
//!   percentile-bootstrap CI over the pairs ([`BOOTSTRAP_RESAMPLES`] resamples of seed
//!   [`BOOTSTRAP_SEED`], [`summary::bootstrap_ci95`]), and pNN(a) / pNN(b);
//! - `max` (the worst case): max(a) − max(b) and max(a) / max(b), without a CI.
//!
//! A design is the better one on a statistic when the CI of its difference excludes 0 (for
//! the max: when its max is lower). Lower is better for every headline metric. The
//! statistics are chosen per metric by `detumble report --headline METRIC=STAT,…`;
//! by default every headline metric of the catalogue with [`DEFAULT_STATISTICS`].
//! [`headline_query`] is the DuckDB query of the point values.

use crate::sim::metrics::column_info;
use crate::study::StudyError;
use crate::study::summary::{self, RunTable, percentile, stats};

use super::verdict::{headline_metrics, t975_macro};

/// Resamples of the bootstrap CI of a quantile's difference.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;

/// Seed of the bootstrap (fixed: the same folder gives the same CI).
pub const BOOTSTRAP_SEED: u64 = 0x0005_eed0_f095;

/// The statistics of a metric when `--headline` does not name it.
pub const DEFAULT_STATISTICS: &str = "mean,p95,max";

/// A statistic a headline compares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Statistic {
    /// The mean.
    Mean,
    /// The quantile of this percentage (1 to 99).
    Quantile(u8),
    /// The maximum (the worst case).
    Max,
}

impl Statistic {
    /// `mean`, `p95`, `max`.
    pub fn name(self) -> String {
        match self {
            Statistic::Mean => "mean".into(),
            Statistic::Quantile(q) => format!("p{q}"),
            Statistic::Max => "max".into(),
        }
    }

    fn parse(s: &str) -> Option<Statistic> {
        match s {
            "mean" => Some(Statistic::Mean),
            "max" => Some(Statistic::Max),
            _ => s.strip_prefix('p')?.parse().ok().filter(|q| (1..=99).contains(q)).map(Statistic::Quantile),
        }
    }
}

/// The metrics a headline judges, each with its statistics; an empty list: the default.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Choice(pub Vec<(String, Vec<Statistic>)>);

fn bad(reason: String) -> StudyError {
    StudyError::Arg { arg: "--headline".into(), reason }
}

fn statistics(list: &str) -> Result<Vec<Statistic>, StudyError> {
    list.split(',')
        .map(|s| {
            Statistic::parse(s.trim()).ok_or_else(|| {
                bad(format!("unknown statistic `{s}`: one of mean, max, p1 … p99 (e.g. p95), comma-separated"))
            })
        })
        .collect()
}

impl Choice {
    /// Parse `--headline METRIC=STAT,…` arguments (the metric names are checked against each
    /// folder by [`Choice::resolve`]).
    pub fn parse(args: &[String]) -> Result<Choice, StudyError> {
        args.iter()
            .map(|a| {
                let (metric, list) = a
                    .split_once('=')
                    .ok_or_else(|| bad(format!("`{a}` is not METRIC=STAT,… (e.g. recovery_time_s=mean,p95,max)")))?;
                Ok((metric.trim().to_string(), statistics(list)?))
            })
            .collect::<Result<_, _>>()
            .map(Choice)
    }

    /// The (metric index, statistics) of `t` judged: the chosen ones, or every headline
    /// metric with [`DEFAULT_STATISTICS`]; a chosen metric not in the study is refused.
    pub fn resolve(&self, t: &RunTable) -> Result<Vec<(usize, Vec<Statistic>)>, StudyError> {
        if self.0.is_empty() {
            let default = statistics(DEFAULT_STATISTICS)?;
            return Ok(headline_metrics(t).into_iter().map(|m| (m, default.clone())).collect());
        }
        self.0
            .iter()
            .map(|(name, s)| match t.metrics.iter().position(|m| m == name) {
                Some(m) if column_info(name).is_some_and(|i| !i.is_flag()) => Ok((m, s.clone())),
                _ => Err(bad(format!(
                    "no metric `{name}` in study \"{}\"; its metrics: {}",
                    t.study_name,
                    t.metrics.join(", ")
                ))),
            })
            .collect()
    }
}

/// One statistic of one metric, compared between designs a and b.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// The statistic.
    pub statistic: Statistic,
    /// Of a, over the pairs.
    pub a: f64,
    /// Of b, over the pairs.
    pub b: f64,
    /// a − b (for the mean: the mean paired difference, the same number).
    pub diff: f64,
    /// Its 95 % CI (NaN for the max).
    pub ci95: (f64, f64),
}

impl Line {
    /// a / b (NaN when b is 0).
    pub fn ratio(&self) -> f64 {
        if self.b == 0.0 { f64::NAN } else { self.a / self.b }
    }

    /// Whether a (`Some(true)`) or b (`Some(false)`) is better, None when the CI holds 0
    /// (or the maxima are equal).
    pub fn a_better(&self) -> Option<bool> {
        let (lo, hi) = match self.statistic {
            Statistic::Max => (self.diff, self.diff),
            _ => self.ci95,
        };
        if hi < 0.0 {
            Some(true)
        } else if lo > 0.0 {
            Some(false)
        } else {
            None
        }
    }
}

/// The headline of one metric for designs a and b.
#[derive(Debug, Clone, PartialEq)]
pub struct Headline {
    /// Metric index.
    pub metric: usize,
    /// Paired scenarios.
    pub n: usize,
    /// Share of the pairs a wins (ties half).
    pub win_rate_a: f64,
    /// One line per chosen statistic.
    pub lines: Vec<Line>,
}

/// (a, b) values of metric m over the paired scenarios of controllers a and b.
fn pairs(t: &RunTable, a: usize, b: usize, m: usize) -> Vec<(f64, f64)> {
    let mut by_scenario: std::collections::BTreeMap<u64, [Option<f64>; 2]> = Default::default();
    for i in (0..t.len()).filter(|&i| t.controller[i] == a || t.controller[i] == b) {
        by_scenario.entry(t.scenario_id[i]).or_default()[usize::from(t.controller[i] == b)] =
            Some(t.metric_values[m][i]);
    }
    by_scenario.values().filter_map(|&[x, y]| Some((x?, y?))).filter(|(x, y)| !x.is_nan() && !y.is_nan()).collect()
}

fn sorted(v: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = v.collect();
    v.sort_by(f64::total_cmp);
    v
}

/// The headline of metric m for controllers a and b with the given statistics.
pub fn headline(t: &RunTable, a: usize, b: usize, m: usize, chosen: &[Statistic]) -> Headline {
    let p = pairs(t, a, b, m);
    let (va, vb) = (sorted(p.iter().map(|x| x.0)), sorted(p.iter().map(|x| x.1)));
    let wins = super::verdict::wins(&p);
    let lines = chosen
        .iter()
        .map(|&statistic| match statistic {
            Statistic::Mean => {
                let d = stats(&p.iter().map(|(x, y)| x - y).collect::<Vec<_>>());
                let mean = |v: &[f64]| stats(v).mean;
                Line { statistic, a: mean(&va), b: mean(&vb), diff: d.mean, ci95: (d.ci95_low, d.ci95_high) }
            }
            Statistic::Quantile(q) => {
                let q = f64::from(q) / 100.0;
                let (qa, qb) = (percentile(&va, q), percentile(&vb, q));
                let ci = summary::bootstrap_ci95(p.len(), BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, |idx| {
                    let qa = percentile(&sorted(idx.iter().map(|&i| p[i].0)), q);
                    Some(vec![qa - percentile(&sorted(idx.iter().map(|&i| p[i].1)), q)])
                });
                let ci95 = ci.first().copied().unwrap_or((f64::NAN, f64::NAN));
                Line { statistic, a: qa, b: qb, diff: qa - qb, ci95 }
            }
            Statistic::Max => {
                let (ma, mb) = (va.last().copied().unwrap_or(f64::NAN), vb.last().copied().unwrap_or(f64::NAN));
                Line { statistic, a: ma, b: mb, diff: ma - mb, ci95: (f64::NAN, f64::NAN) }
            }
        })
        .collect();
    Headline { metric: m, n: p.len(), win_rate_a: if p.is_empty() { f64::NAN } else { wins / p.len() as f64 }, lines }
}

/// The DuckDB query of the headline's point values of controllers `a` against `b` on the
/// `metrics` columns of the results folder `dir`, one row per metric: n, mean_a, mean_b,
/// mean_diff with its CI, win_rate_a, the `quantiles` (percent) of a and b as `p<q>_a`,
/// `p<q>_b`, and max_a, max_b.
pub fn headline_query(dir: &str, a: &str, b: &str, metrics: &[&str], quantiles: &[u8]) -> String {
    let cols: Vec<String> = metrics.iter().map(|m| format!("\"{m}\"")).collect();
    let quote = |s: &str| format!("'{}'", s.replace('\'', "''"));
    let q: String = quantiles
        .iter()
        .map(|q| {
            format!(
                "  quantile_cont(va, {f}) AS p{q}_a, quantile_cont(vb, {f}) AS p{q}_b,\n",
                f = f64::from(*q) / 100.0
            )
        })
        .collect();
    format!(
        "{macro_}\nWITH ok AS (UNPIVOT (SELECT scenario_id, controller, {cols} FROM read_parquet('{dir}/runs/**/*.parquet')\n  \
         WHERE status = 'ok') ON {cols} INTO NAME metric VALUE v),\n\
         pairs AS (SELECT x.metric, x.v AS va, y.v AS vb FROM ok x JOIN ok y\n  \
         ON x.scenario_id = y.scenario_id AND x.metric = y.metric WHERE x.controller = {a} AND y.controller = {b})\n\
         SELECT metric, count(*) AS n, avg(va) AS mean_a, avg(vb) AS mean_b, avg(va - vb) AS mean_diff,\n  \
         avg(va - vb) - t975(count(*) - 1) * stddev_samp(va - vb) / sqrt(count(*)) AS ci95_low,\n  \
         avg(va - vb) + t975(count(*) - 1) * stddev_samp(va - vb) / sqrt(count(*)) AS ci95_high,\n  \
         avg(CASE WHEN va < vb THEN 1.0 WHEN va = vb THEN 0.5 ELSE 0.0 END) AS win_rate_a,\n\
         {q}  max(va) AS max_a, max(vb) AS max_b\n\
         FROM pairs GROUP BY metric ORDER BY metric;",
        macro_ = t975_macro(),
        cols = cols.join(", "),
        a = quote(a),
        b = quote(b),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_parse_and_unknown_ones_are_refused_naming_the_flag() {
        let c = Choice::parse(&["recovery_time_s=mean,p95,max".into()]).unwrap();
        assert_eq!(
            c.0,
            vec![("recovery_time_s".into(), vec![Statistic::Mean, Statistic::Quantile(95), Statistic::Max])]
        );
        for bad in ["recovery_time_s=median", "recovery_time_s=p100", "recovery_time_s"] {
            let e = Choice::parse(&[bad.into()]).unwrap_err().to_string();
            assert!(e.contains("--headline"), "{e}");
        }
    }

    #[test]
    fn quantile_and_max_lines_compare_the_designs_tails() {
        // b is worse in the tail only: the same mean, a longer tail (40 for x ≥ 18)
        let mut t = RunTable {
            controllers: vec!["a".into(), "b".into()],
            metrics: vec!["settling_time_s".into()],
            ..Default::default()
        };
        t.metric_values = vec![Vec::new()];
        for s in 0..200u64 {
            for c in 0..2 {
                let x = (s % 20) as f64;
                let v = if c == 0 {
                    x
                } else if x >= 18.0 {
                    40.0
                } else {
                    x - 43.0 / 18.0
                };
                t.run_id.push(2 * s + c as u64);
                t.scenario_id.push(s);
                t.design_point.push(0);
                t.controller.push(c);
                t.ok.push(true);
                t.infeasible.push(false);
                t.metric_values[0].push(v);
            }
        }
        let h = headline(&t, 0, 1, 0, &[Statistic::Mean, Statistic::Quantile(95), Statistic::Max]);
        assert_eq!(h.n, 200);
        assert!(h.lines[0].a_better().is_none(), "{:?}", h.lines[0]);
        assert!(h.lines[0].diff.abs() < 1e-9);
        assert_eq!(h.lines[2].diff, 19.0 - 40.0);
        assert_eq!(h.lines[2].a_better(), Some(true));
        let p95 = &h.lines[1];
        assert!(p95.ci95.0 <= p95.diff && p95.diff <= p95.ci95.1, "{p95:?}");
        assert_eq!(p95.a_better(), Some(true), "{p95:?}");
        // deterministic: the same CI twice
        assert_eq!(headline(&t, 0, 1, 0, &[Statistic::Quantile(95)]).lines[0], *p95);
    }
}
