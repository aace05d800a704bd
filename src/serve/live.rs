//! What a running job has done so far, read from the folder its command writes: never
//! from the command itself, so that the page shows the same thing after a restart.
//!
//! - a study: `manifest.json` (`runs_written` of `n_runs`, refreshed at every chunk) and,
//!   when it grew, the summary of the runs written so far ([`summary_of`]);
//! - a tune: `progress.json`, which `detumble tune` rewrites after every batch (round,
//!   evaluations of the budget, the best objective so far against evaluations).
//!
//! The rate and the ETA are measured from the first reading of this start of the job on,
//! so that runs a resumed job found done do not count as fast ones.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use serde::Serialize;
use serde_json::{Value, json};

use super::queue::Kind;
use crate::study::summary::{RunTable, compute};

/// The live state of a running job, as the API shows it under `progress`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Live {
    /// The command running now: `run`, `tune`, `summarize` or `report`.
    pub step: String,
    /// What is counted: `runs` (a study) or `evaluations` (a tune, of the current round).
    pub unit: &'static str,
    /// Done so far.
    pub done: u64,
    /// Of this many.
    pub total: u64,
    /// A robust tune's round (0 = the plain tune).
    pub round: Option<u64>,
    /// Done per second since this start of the job.
    pub rate_per_s: Option<f64>,
    /// Seconds left at that rate.
    pub eta_s: Option<f64>,
    /// A study: the summary of the runs written so far ([`summary_of`]).
    pub partial: Option<Value>,
    /// A tune: `[evaluation, best objective so far]` at each improvement.
    pub best_so_far: Option<Value>,
}

/// Reads a job's folder and keeps its live state.
#[derive(Debug)]
pub struct Watch {
    kind: Kind,
    /// First reading of this start: (when, done).
    first: Option<(Instant, u64)>,
    /// `runs_written` when the partial summary was last computed.
    summarized_at: Option<u64>,
    /// The state so far.
    pub live: Live,
}

impl Watch {
    /// A watch of a job of `kind` that starts now.
    pub fn new(kind: Kind) -> Watch {
        let unit = match kind {
            Kind::Run => "runs",
            Kind::Tune => "evaluations",
        };
        Watch {
            kind,
            first: None,
            summarized_at: None,
            live: Live { unit, step: kind.word().into(), ..Live::default() },
        }
    }

    /// Read `dir` again; `summarize`: also recompute a study's partial summary if rows were
    /// written since the last one.
    pub fn refresh(&mut self, dir: &Path, summarize: bool) {
        let read =
            |name: &str| -> Option<Value> { serde_json::from_str(&std::fs::read_to_string(dir.join(name)).ok()?).ok() };
        match self.kind {
            Kind::Run => {
                let Some(m) = read("manifest.json") else { return };
                self.count(m["runs_written"].as_u64().unwrap_or(0), m["n_runs"].as_u64().unwrap_or(0));
                if summarize && self.summarized_at != Some(self.live.done) && self.live.done > 0 {
                    self.summarized_at = Some(self.live.done);
                    self.live.partial = summary_of(dir);
                }
            }
            Kind::Tune => {
                let Some(p) = read("progress.json") else { return };
                let round = p["round"].as_u64();
                if round != self.live.round {
                    self.first = None; // a new round: a new count
                }
                self.live.round = round;
                self.count(p["evaluations"].as_u64().unwrap_or(0), p["budget"].as_u64().unwrap_or(0));
                self.live.best_so_far = Some(p["best_so_far"].clone());
            }
        }
    }

    fn count(&mut self, done: u64, total: u64) {
        let now = Instant::now();
        let &mut (t0, done0) = self.first.get_or_insert((now, done));
        let (secs, gained) = (now.duration_since(t0).as_secs_f64(), done.saturating_sub(done0));
        (self.live.done, self.live.total) = (done, total);
        self.live.rate_per_s = (secs > 0.5 && gained > 0).then(|| gained as f64 / secs);
        self.live.eta_s = self.live.rate_per_s.map(|r| total.saturating_sub(done) as f64 / r);
    }
}

/// The summary of the runs of a results folder written so far: per controller, its rows,
/// how many failed or were infeasible, and the median of every metric over its ok runs.
/// `None` while the folder has no readable row.
pub fn summary_of(dir: &Path) -> Option<Value> {
    let table = RunTable::read(dir).ok()?;
    let counts = table.status_counts.clone();
    let s = compute(table, counts);
    let t = &s.table;
    let mut per: BTreeMap<usize, Value> = BTreeMap::new();
    for g in s.groups.iter().filter(|g| g.design_point.is_none()) {
        let c = per.entry(g.controller).or_insert_with(|| {
            json!({"name": t.controllers[g.controller], "runs": g.n_runs, "failed": g.n_failed,
                   "infeasible": g.n_infeasible, "median": vec![Value::Null; t.metrics.len()]})
        });
        c["median"][g.metric] = json!(g.stats.p50.is_finite().then_some(g.stats.p50));
    }
    let controllers: Vec<Value> = per.into_values().collect();
    Some(json!({
        "rows": s.n_rows,
        "n_runs": t.n_runs,
        "metrics": t.metrics,
        "status_counts": s.status_counts,
        "controllers": controllers,
    }))
}
