//! A tune file: a study file (plant, scenario, controllers; its `[study]` design is the
//! *training* scenario set) plus `[tune]` (docs/tune-file.md). Loaded and checked whole
//! before anything is written: the study, the `[tune]` table ([`TuneSpec`]), the tuned
//! controller (the one every parameter path names), the start point (the file's values)
//! and the validation study.
//!
//! The validation set is the same family drawn with another seed and, typically, more
//! draws: `[tune.validation]` sets `study.seed` and optionally `study.replicates` and
//! `study.samples`. Its study file (`best.toml`) holds the tuned controller, named
//! `<name>_tuned`, next to the starting one, `<name>`, and no other controller: the run
//! is a paired comparison (common random numbers); a robust tune (`[tune.robust]`,
//! [`super::robust`]) adds the plain tune's best, `<name>_plain`.

use serde::Deserialize;

use super::TuneError;
use super::analysis::{Analysis, METRIC as ANALYSIS_METRIC, with_norm};
use super::evaluator::EngineEvaluator;
use super::evaluator::overrides;
use super::objective::RunValues;
use super::space::Form;
use super::spec::Robust;
use super::spec::{Slot, TuneSpec};
use super::worst_case::{Goal, WorstCase};
use crate::config_error::ConfigError;
use crate::study::design::splitmix64;
use crate::study::spec::{Study, derived_name, set_path, toml_error, value_at};
use crate::study::{Executor, StudyError, load_study_text};

/// `[tune.validation]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Validation {
    /// `study.seed` of the validation set (≠ the training seed).
    pub seed: u64,
    /// `study.replicates` of the validation set (default: the training's).
    pub replicates: Option<u64>,
    /// `study.samples` of the validation set (default: the training's; sampled designs).
    pub samples: Option<u64>,
}

/// A loaded tune file.
pub struct TuneFile {
    /// The training study (the file without `[tune]`).
    pub training: Study,
    /// The validated `[tune]` table.
    pub spec: TuneSpec,
    /// Index of the tuned controller in `training.controllers`.
    pub controller: usize,
    /// The start point: the file's values (a multiple starts at 1).
    pub start: Vec<f64>,
    /// The validation set.
    pub validation: Validation,
    /// `[tune.robust]`: tune in rounds against a growing worst-case set (None: a plain tune).
    pub robust: Option<Robust>,
    /// `[tune.analysis]`: each candidate's closed-loop H∞ norm, a metric of its runs.
    pub analysis: Option<Analysis>,
}

/// The key of the tuned controller's copy in `best.toml`.
pub fn tuned_name(controller: &str) -> String {
    format!("{controller}_tuned")
}

/// The key of the plain tune's best in a robust tune's `best.toml`.
pub fn plain_name(controller: &str) -> String {
    format!("{controller}_plain")
}

fn cfg(key: impl Into<String>, reason: impl Into<String>) -> TuneError {
    TuneError::Config(ConfigError::new(key, reason))
}

impl TuneFile {
    /// Parse and check a tune file's text; the executor is chosen by `plant.kind`.
    pub fn load(text: &str) -> Result<(TuneFile, Box<dyn Executor>), TuneError> {
        let mut doc: toml::Table = toml::from_str(text).map_err(|e| toml_error(text, &e))?;
        let Some(toml::Value::Table(mut tune)) = doc.remove("tune") else {
            return Err(cfg("tune", "missing [tune] table (a tune file is a study file plus [tune])"));
        };
        let validation = validation(tune.remove("validation"))?;
        let robust = tune.remove("robust");
        let analysis = tune.remove("analysis");
        let study_text = toml::to_string(&doc).map_err(|e| StudyError::Toml(e.to_string()))?;
        let (training, exec) = load_study_text(&study_text)?;
        let resolve = |path: &str| slot(&training, path);
        let mut metrics = training.metric_names.clone();
        metrics.extend(analysis.is_some().then(|| ANALYSIS_METRIC.to_string()));
        let spec = TuneSpec::from_value(&toml::Value::Table(tune), &resolve, &metrics)?;
        let controller = tuned_controller(&training, &spec)?;
        let name = &training.controllers[controller];
        let analysis = analysis.map(|v| Analysis::from_value(v, &training, name)).transpose()?;
        let start = start_point(&training, &spec);
        spec.space.unit(&start)?;
        if validation.seed == training.seed {
            return Err(cfg("tune.validation.seed", format!("must differ from study.seed ({})", training.seed)));
        }
        let default_metric = spec.objective.terms()[0].metric.clone();
        let robust = robust.map(|v| Robust::from_value(v, &default_metric, &training.metric_names)).transpose()?;
        let file = TuneFile { training, spec, controller, start, validation, robust, analysis };
        if let Some(robust) = &file.robust {
            file.worst_case(robust, &file.start, 0)?;
        }
        let plain = file.robust.as_ref().map(|_| file.start.as_slice());
        Study::load(&file.best_study_text(&file.start, plain)?, exec.as_ref())?;
        Ok((file, exec))
    }

    /// The tuned controller's name.
    pub fn controller_name(&self) -> &str {
        &self.training.controllers[self.controller]
    }

    /// The training study with the tuned controller at `x`.
    pub fn candidate_study(&self, x: &[f64]) -> Result<Study, TuneError> {
        let name = self.controller_name();
        let set = overrides(&self.spec.space, &self.training.base, x, name, name);
        let set: Vec<(&str, toml::Value)> = set.iter().map(|(p, v)| (p.as_str(), v.clone())).collect();
        Ok(self.training.with_overrides(&set)?)
    }

    /// The evaluator of candidates on the training study, with the analysis metric.
    pub fn evaluator<'a>(&'a self, exec: &'a dyn Executor, pool: &'a rayon::ThreadPool) -> EngineEvaluator<'a> {
        EngineEvaluator::new(&self.training, exec, &self.spec, self.controller, pool)
            .with_analysis(self.analysis.as_ref())
    }

    /// The worst-case problem of a robust tune's round `round` for the candidate `x`: the
    /// training study's box, `robust.metric` maximised, the search seeded by the tune's
    /// seed and the round.
    pub fn worst_case(&self, robust: &Robust, x: &[f64], round: u32) -> Result<WorstCase, TuneError> {
        let seed = splitmix64(self.spec.search.seed ^ (u64::from(round) << 32 | 0x0b_057));
        let goal = Goal::Metric(robust.metric.clone());
        Ok(WorstCase::new(self.candidate_study(x)?, self.controller_name(), goal, robust.budget, seed)?)
    }

    /// `runs` of the candidate `x` with its analysis metric, when the tune has one.
    pub fn with_analysis(&self, runs: RunValues, x: &[f64]) -> Result<RunValues, TuneError> {
        let Some(analysis) = &self.analysis else { return Ok(runs) };
        let norm = analysis.norm(&self.candidate_study(x)?, self.controller_name()).unwrap_or(f64::NAN);
        Ok(with_norm(runs, norm))
    }

    /// `best.toml`: the validation study with the controller at `x` as `<name>_tuned`
    /// next to the starting `<name>` and, for a robust tune, the plain tune's best `plain`
    /// as `<name>_plain`.
    pub fn best_study_text(&self, x: &[f64], plain: Option<&[f64]>) -> Result<String, TuneError> {
        let name = self.controller_name();
        let designs: Vec<(String, &[f64])> =
            plain.map(|p| (plain_name(name), p)).into_iter().chain([(tuned_name(name), x)]).collect();
        let mut doc = self.training.base.clone();
        let controllers =
            doc.get_mut("controllers").and_then(toml::Value::as_table_mut).expect("a study has controllers");
        let original = controllers[name].clone();
        controllers.retain(|k, _| k == name);
        for (copy, _) in &designs {
            controllers.insert(copy.clone(), original.clone());
        }
        for (copy, x) in &designs {
            for (path, value) in overrides(&self.spec.space, &self.training.base, x, name, copy) {
                set_path(&mut doc, &path, value);
            }
        }
        let mut study: toml::Table =
            toml::from_str(&self.training.text).map_err(|e| toml_error(&self.training.text, &e))?;
        let mut section = study.remove("study").and_then(|s| s.as_table().cloned()).unwrap_or_default();
        let training_name = section.get("name").and_then(toml::Value::as_str).unwrap_or("study").to_string();
        section.insert("name".into(), toml::Value::String(derived_name(&training_name, "validation")));
        section.insert("seed".into(), toml::Value::Integer(self.validation.seed as i64));
        if let Some(r) = self.validation.replicates {
            section.insert("replicates".into(), toml::Value::Integer(r as i64));
        }
        if let Some(s) = self.validation.samples {
            section.insert("samples".into(), toml::Value::Integer(s as i64));
        }
        doc.insert("study".into(), toml::Value::Table(section));
        toml::to_string(&doc).map_err(|e| TuneError::Study(StudyError::Toml(e.to_string())))
    }
}

fn validation(v: Option<toml::Value>) -> Result<Validation, TuneError> {
    let v = v.ok_or_else(|| cfg("tune.validation", "missing (seed, and optionally replicates and samples)"))?;
    let parsed: Validation = serde_path_to_error::deserialize(v).map_err(|e| {
        let path = e.path().to_string();
        let key = if path == "." { "tune.validation".to_string() } else { format!("tune.validation.{path}") };
        cfg(key, e.into_inner().message().trim().to_string())
    })?;
    for (field, value) in [("replicates", parsed.replicates), ("samples", parsed.samples)] {
        if value == Some(0) {
            return Err(cfg(format!("tune.validation.{field}"), "must be ≥ 1 (got 0)"));
        }
    }
    if parsed.seed > i64::MAX as u64 {
        return Err(cfg("tune.validation.seed", format!("must be ≤ {} (got {})", i64::MAX, parsed.seed)));
    }
    Ok(parsed)
}

/// What a parameter path holds in the study: a number, or a matrix (a list of n values,
/// its diagonal, or n rows). It must be a key of a controller, written in the file.
fn slot(study: &Study, path: &str) -> Result<Slot, String> {
    let mut parts = path.splitn(3, '.');
    let (head, name) = (parts.next(), parts.next());
    if head != Some("controllers")
        || parts.next().is_none()
        || !study.controllers.iter().any(|c| Some(c.as_str()) == name)
    {
        return Err(format!(
            "unknown parameter path \"{path}\": controllers.<name>.<key> with <name> one of {}",
            study.controllers.join(", ")
        ));
    }
    match value_at(&study.base, path) {
        Some(toml::Value::Float(_) | toml::Value::Integer(_)) => Ok(Slot::Number),
        Some(toml::Value::Array(rows)) if !rows.is_empty() => Ok(Slot::Matrix { n: rows.len() }),
        Some(other) => Err(format!("\"{path}\" holds a {}, not a number or a matrix", other.type_str())),
        None => Err(format!("unknown parameter path \"{path}\": the key must be written in the tune file")),
    }
}

/// The one controller every parameter path names.
fn tuned_controller(study: &Study, spec: &TuneSpec) -> Result<usize, TuneError> {
    let name_of = |path: &str| path.split('.').nth(1).unwrap_or_default().to_string();
    let first = name_of(&spec.space.parameters()[0].path);
    if let Some(i) = spec.space.parameters().iter().position(|p| name_of(&p.path) != first) {
        return Err(cfg(
            format!("tune.parameters[{i}].path"),
            format!("all parameters are of one controller (parameter 0 is of \"{first}\")"),
        ));
    }
    Ok(study.controllers.iter().position(|c| *c == first).expect("resolved paths name a controller"))
}

/// The file's values of the parameters, in coordinate order.
fn start_point(study: &Study, spec: &TuneSpec) -> Vec<f64> {
    let number = |v: &toml::Value| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)).unwrap_or(f64::NAN);
    spec.space
        .parameters()
        .iter()
        .flat_map(|p| {
            let v = value_at(&study.base, &p.path).expect("resolved");
            match p.form {
                Form::Value => vec![number(v)],
                Form::Multiple => vec![1.0],
                Form::Diagonal { n } => (0..n)
                    .map(|i| match v.as_array().map(|a| &a[i]) {
                        Some(toml::Value::Array(row)) => row.get(i).map_or(f64::NAN, number),
                        Some(x) => number(x),
                        None => f64::NAN,
                    })
                    .collect(),
            }
        })
        .collect()
}
