//! The real [`Executor`]: runs a resolved study document through the closed-loop simulator.
//! A controller that cannot be built from a design point's values
//! ([`RunConfig::check_controller`]) gives `infeasible` runs; the other controllers run.

use std::any::Any;
use std::collections::BTreeMap;

use super::executor::{Executor, Prepared, RunOutcome, RunStatus};
use crate::config_error::ConfigError;
use crate::sim::config::RunConfig;
use crate::sim::run::{RunOutput, metric_names, run, run_lanes};

/// Runs `plant.kind = "two-link"`, `"space-robot"` and `"urdf"` documents.
#[derive(Debug, Clone, Copy, Default)]
pub struct SimExecutor;

impl Executor for SimExecutor {
    fn validate(&self, doc: &toml::Table) -> Result<(), ConfigError> {
        RunConfig::from_table(doc).map(|_| ())
    }

    fn infeasible_controllers(&self, doc: &toml::Table) -> Result<BTreeMap<String, ConfigError>, ConfigError> {
        Ok(unbuildable(&RunConfig::from_table_but_controllers(doc)?))
    }

    fn controllers(&self, doc: &toml::Table) -> Result<Vec<String>, ConfigError> {
        Ok(RunConfig::from_table(doc)?.controllers.keys().cloned().collect())
    }

    fn metric_names(&self, doc: &toml::Table) -> Result<Vec<String>, ConfigError> {
        Ok(metric_names(&RunConfig::from_table(doc)?))
    }

    /// Parses the document through [`Executor::prepare`] (better: prepare once, then
    /// [`Executor::run_prepared`] per run).
    fn run(&self, doc: &toml::Table, controller: &str, scenario_seed: u64) -> RunOutcome {
        match self.prepare(doc) {
            Ok(point) => self.run_prepared(&*point, controller, scenario_seed),
            Err(e) => RunOutcome::failed(RunStatus::Error, None, e.to_string(), 0),
        }
    }

    fn run_lanes(&self, runs: &[(&toml::Table, &str, u64); 4]) -> Option<[RunOutcome; 4]> {
        let points: Vec<Prepared> = runs.iter().map(|r| self.prepare(r.0).ok()).collect::<Option<_>>()?;
        self.run_lanes_prepared(&std::array::from_fn(|l| (&*points[l] as &dyn Any, runs[l].1, runs[l].2)))
    }

    /// The checked [`RunConfig`] and, once per design point, which of its controllers
    /// cannot be built from its values.
    fn prepare(&self, doc: &toml::Table) -> Result<Prepared, ConfigError> {
        let cfg = RunConfig::from_table_but_controllers(doc)?;
        Ok(Box::new(PreparedPoint { infeasible: unbuildable(&cfg), cfg }))
    }

    fn run_prepared(&self, prepared: &dyn Any, controller: &str, scenario_seed: u64) -> RunOutcome {
        let Some(point) = prepared.downcast_ref::<PreparedPoint>() else {
            return RunOutcome::foreign_prepared();
        };
        let cfg = &point.cfg;
        if let Some(e) = point.infeasible.get(controller) {
            return RunOutcome::failed(RunStatus::Infeasible, None, e.to_string(), metric_names(cfg).len());
        }
        match run(cfg, controller, scenario_seed, false) {
            Err(e) => RunOutcome::failed(RunStatus::Error, None, e.to_string(), metric_names(cfg).len()),
            Ok(out) => outcome(out),
        }
    }

    /// Four 2-link backstepping runs of the same structure in SIMD lanes
    /// ([`run_lanes`]); anything else (an infeasible one too) one by one.
    fn run_lanes_prepared(&self, runs: &[(&dyn Any, &str, u64); 4]) -> Option<[RunOutcome; 4]> {
        let points: Vec<&PreparedPoint> = runs.iter().map(|r| r.0.downcast_ref()).collect::<Option<_>>()?;
        if points.iter().zip(runs).any(|(p, r)| p.infeasible.contains_key(r.1)) {
            return None;
        }
        let specs = std::array::from_fn(|l| (&points[l].cfg, runs[l].1, runs[l].2));
        let outcomes: Vec<RunOutcome> = run_lanes(&specs)?.into_iter().map(outcome).collect();
        outcomes.try_into().ok()
    }
}

/// The controllers of `cfg` that cannot be built from its values, with why.
fn unbuildable(cfg: &RunConfig) -> BTreeMap<String, ConfigError> {
    let errors = cfg.controllers.keys().filter_map(|name| Some((name.clone(), cfg.check_controller(name).err()?)));
    errors.collect()
}

/// A design point as its runs take it: the checked configuration, and the controllers that
/// cannot be built from its values, with why (their runs are `infeasible`).
struct PreparedPoint {
    cfg: RunConfig,
    infeasible: BTreeMap<String, ConfigError>,
}

/// A run's row values from what the simulator produced.
fn outcome(out: RunOutput) -> RunOutcome {
    let (status, failure) = RunStatus::of_ending(&out.ending);
    RunOutcome {
        status,
        fail_time_s: failure.map(|(t_s, _)| t_s),
        fail_reason: failure.map(|(_, reason)| reason.to_string()),
        metrics: out.metrics.into_iter().map(|(_, v)| v).collect(),
    }
}
