//! Study files: parsing, validation and the resolved study.
//!
//! A study file is one TOML document. `[study]` belongs to the engine (schema
//! below, unknown keys refused); `[plant]`, `[scenario]`, `[controllers.<name>]`
//! and `[metrics]` belong to the simulator and are only checked by the
//! [`Executor`]. A factor overrides one numeric key of those tables, named by
//! its dotted path; the path must exist in the file and hold a number.
//!
//! ```toml
//! [study]
//! name = "paired_lhs"        # required
//! description = "…"          # optional
//! seed = 42                  # master seed, integer ≥ 0
//! replicates = 4             # scenarios per design point, ≥ 1 (default 1)
//! design = "lhs"             # grid (default) | random | lhs | sobol | saltelli
//! samples = 64               # sampled points (saltelli: base N); required iff a factor is sampled
//! saltelli_noise = "shared"  # saltelli only: shared (default) | factor, see below
//! saltelli_second_order = false # saltelli only: also the B_A^i matrices, for S2_ij
//!
//! [[study.factors]]          # grid factor: explicit values …
//! path = "plant.eps"
//! values = [0.0, 0.5]
//! [[study.factors]]          # … or evenly spaced (linspace / logspace)
//! path = "controllers.pd.kp"
//! linspace = { from = 1.0, to = 4.0, steps = 4 }
//! [[study.factors]]          # sampled factors: uniform | log_uniform | normal
//! path = "scenario.noise.amplitude_n_m"
//! uniform = { low = 0.0, high = 0.3 }
//! ```
//!
//! A Saltelli design's scenario seed (every random draw of a scenario: noise, pulse
//! timing, …) is a choice of the study: with `saltelli_noise = "shared"` every matrix row
//! of a Saltelli row j (A, B, A_B^i, B_A^i) runs on the seed of A's row j, so a factor
//! without effect gets ST = 0; with `"factor"` A and B rows have seeds of their own and the
//! seed is one more factor with its own indices ([`super::design`]).
//!
//! Grid factors form a full grid (first factor slowest); it is crossed with the
//! sampled points. Integer-valued keys stay integers: grid values must then be
//! integral, sampled values are rounded to the nearest integer.
//!
//! Sizes are bounded before anything is expanded or written (exit 2, naming the key):
//! at most [`MAX_RUNS`] runs (design points × replicates × controllers),
//! [`design::MAX_POINTS`] design points, [`MAX_FACTOR_VALUES`] values per grid factor,
//! and a study file of at most [`super::builtin::MAX_STUDY_BYTES`].

use std::collections::{BTreeMap, BTreeSet};

use serde::{Deserialize, Serialize};

use super::StudyError;
use super::design::{Design, DesignKind, Factor, FactorKind, SaltelliNoise, SaltelliScheme, splitmix64};
use super::executor::Executor;
use crate::config_error::{ConfigError, check};

/// The `[study]` table as written.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StudySection {
    /// Study name (free text, used in reports).
    pub name: String,
    /// Free-text description.
    pub description: Option<String>,
    /// Master seed of every random draw of the study.
    pub seed: i64,
    /// Scenarios per design point (default 1).
    #[serde(default = "default_replicates")]
    pub replicates: i64,
    /// Design of the sampled factors (default `grid`).
    #[serde(default)]
    pub design: DesignKind,
    /// Number of sampled points (Saltelli: base sample size N).
    pub samples: Option<i64>,
    /// Saltelli only: the treatment of the scenario seed (default `shared`).
    #[serde(default)]
    pub saltelli_noise: SaltelliNoise,
    /// Saltelli only: whether the design holds the B_A^i matrices (default false).
    #[serde(default)]
    pub saltelli_second_order: bool,
    /// Swept factors.
    #[serde(default)]
    pub factors: Vec<FactorSpec>,
}

fn default_replicates() -> i64 {
    1
}

impl StudySection {
    /// The `[study]` of a file that has none: one run per controller, seed 0.
    pub fn single_run() -> Self {
        StudySection {
            name: "single-run".into(),
            description: None,
            seed: 0,
            replicates: 1,
            design: DesignKind::default(),
            samples: None,
            saltelli_noise: SaltelliNoise::Shared,
            saltelli_second_order: false,
            factors: Vec::new(),
        }
    }
}

/// `{ from, to, steps }` of a linspace/logspace grid factor.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Spacing {
    /// First value.
    pub from: f64,
    /// Last value (inclusive).
    pub to: f64,
    /// Number of values, ≥ 1 (1 gives `from`).
    pub steps: i64,
}

/// `{ low, high }` of a uniform or log-uniform factor.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Bounds {
    /// Lower bound.
    pub low: f64,
    /// Upper bound, > low.
    pub high: f64,
}

/// `{ mean, std }` of a normal factor.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct NormalSpec {
    /// Mean.
    pub mean: f64,
    /// Standard deviation, > 0.
    pub std: f64,
}

/// One `[[study.factors]]` entry: `path` plus exactly one of the value keys.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FactorSpec {
    /// Dotted path of the overridden key, e.g. `scenario.pulse.amplitude_n_m`.
    pub path: String,
    /// Grid: explicit values.
    pub values: Option<Vec<f64>>,
    /// Grid: evenly spaced values.
    pub linspace: Option<Spacing>,
    /// Grid: logarithmically spaced values (from, to > 0).
    pub logspace: Option<Spacing>,
    /// Sampled: uniform on [low, high).
    pub uniform: Option<Bounds>,
    /// Sampled: log-uniform on [low, high), low > 0.
    pub log_uniform: Option<Bounds>,
    /// Sampled: normal.
    pub normal: Option<NormalSpec>,
}

/// The identity of one run in the expanded design.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunInfo {
    /// Index of the run in the expanded design.
    pub run_id: u64,
    /// `run_id / n_controllers`.
    pub scenario_id: u64,
    /// `scenario_id / replicates`.
    pub design_point: u64,
    /// `scenario_id % replicates`.
    pub replicate: u32,
    /// `run_id % n_controllers` (index into [`Study::controllers`]).
    pub controller: usize,
    /// Seed of all scenario randomness: [`scenario_seed`]`(master seed, seed scenario)`,
    /// the seed scenario being `scenario_id` itself except in a Saltelli design
    /// ([`Study::seed_scenario`]).
    pub seed: u64,
}

/// A validated, expanded study.
#[derive(Debug, Clone)]
pub struct Study {
    /// The study file's text as read.
    pub text: String,
    /// The `[study]` table.
    pub section: StudySection,
    /// Master seed.
    pub seed: u64,
    /// Scenarios per design point.
    pub replicates: u64,
    /// Checked factors, in file order.
    pub factors: Vec<Factor>,
    /// The run document without `[study]`.
    pub base: toml::Table,
    /// Controller names (sorted, see [`Executor::controllers`]).
    pub controllers: Vec<String>,
    /// Metric column names.
    pub metric_names: Vec<String>,
    /// The expanded design points.
    pub design: Design,
    /// The controllers that cannot be built at a design point from its swept values:
    /// (design point, controller index) → why; their runs have status `infeasible`.
    pub infeasible: BTreeMap<(u64, usize), String>,
    /// FNV-1a 64 hash (hex) of the canonical JSON of the whole parsed document:
    /// identifies the study of a results folder (comments and layout do not count).
    pub hash: String,
}

/// Seed of scenario `scenario_id`: `splitmix64(splitmix64(master_seed) ^ scenario_id)`.
/// Every controller of a scenario gets the same seed (common random numbers).
pub fn scenario_seed(master_seed: u64, scenario_id: u64) -> u64 {
    splitmix64(splitmix64(master_seed) ^ scenario_id)
}

/// FNV-1a 64-bit hash as 16 hex digits.
pub fn fnv1a_hex(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// Top-level shape of a study file, only to get located errors (line, column, key) from toml.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
struct FileShape {
    study: Option<StudySection>,
    plant: toml::Table,
    scenario: Option<toml::Table>,
    controllers: toml::Table,
    metrics: Option<toml::Table>,
}

/// A TOML/schema error of a study file, prefixed with the dotted key at its location
/// (`study.seed: TOML parse error at line 4 …`) when one can be read off the text.
pub fn toml_error(text: &str, e: &toml::de::Error) -> StudyError {
    let msg = e.to_string();
    match e.span().and_then(|sp| key_at(text, sp.start)) {
        Some(key) => StudyError::TomlAt { key, msg },
        None => StudyError::Toml(msg),
    }
}

/// The dotted key of the line holding byte `pos`: enclosing `[table]` + `key =`.
fn key_at(text: &str, pos: usize) -> Option<String> {
    let before = text.get(..pos.min(text.len()))?;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let rest = text.get(line_start..)?;
    let line = rest.lines().next().unwrap_or("").trim();
    let header = |l: &str| l.trim_start_matches('[').trim_end_matches(']').trim().to_string();
    let mut table = text
        .get(..line_start)?
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(header)
        .unwrap_or_default();
    let mut lhs = "";
    if line.starts_with('[') {
        table = header(line.split('#').next().unwrap_or(line).trim());
    } else if let Some(eq) = line.find('=').filter(|_| !line.starts_with('#')) {
        lhs = line[..eq].trim().trim_matches('"');
    }
    match (table.is_empty(), lhs.is_empty()) {
        (_, false) if table.is_empty() => Some(lhs.to_string()),
        (false, false) => Some(format!("{table}.{lhs}")),
        (false, true) => Some(table),
        _ => None,
    }
}

/// The name of a study made from the study named `base` (its validation, a worst case):
/// `<base>_<suffix>`, `base` (then `suffix`) shortened to keep it a name of at most
/// [`check::MAX_NAME_CHARS`] characters.
pub fn derived_name(base: &str, suffix: &str) -> String {
    let keep = check::MAX_NAME_CHARS.saturating_sub(suffix.chars().count() + 1);
    base.chars().take(keep).chain(std::iter::once('_')).chain(suffix.chars()).take(check::MAX_NAME_CHARS).collect()
}

/// Largest number of runs of a study: ten million runs of the 2-link plant (about 0.2 s each)
/// are some 23 CPU-days; a results folder of that size still resumes and summarises in memory.
pub const MAX_RUNS: u64 = 10_000_000;
/// Largest number of values of one grid factor (`values` list or `steps` of a spacing);
/// denser coverage is what the sampled designs are for.
pub const MAX_FACTOR_VALUES: usize = 100_000;

const RUN_TABLES: [&str; 4] = ["plant", "scenario", "controllers", "metrics"];

fn cfg(key: impl Into<String>, reason: impl Into<String>) -> StudyError {
    StudyError::Config(ConfigError::new(key, reason))
}

/// Find the numeric value at a dotted path; `Err(reason)` if absent or not a number.
fn lookup<'a>(doc: &'a toml::Table, path: &str) -> Result<&'a toml::Value, String> {
    let mut parts = path.split('.');
    let first = parts.next().unwrap_or_default();
    let mut cur = doc.get(first).ok_or_else(|| format!("no table `{first}` in the study file"))?;
    let mut walked = first.to_string();
    for p in parts {
        let t = cur.as_table().ok_or_else(|| format!("`{walked}` is not a table"))?;
        walked.push('.');
        walked.push_str(p);
        cur = t.get(p).ok_or_else(|| {
            format!("no key `{walked}` in the study file (a factor must override an existing numeric key)")
        })?;
    }
    match cur {
        toml::Value::Integer(_) | toml::Value::Float(_) => Ok(cur),
        other => Err(format!("`{path}` holds a {} , not a number", other.type_str())),
    }
}

/// The value at a dotted path of a document, if any.
pub fn value_at<'a>(doc: &'a toml::Table, path: &str) -> Option<&'a toml::Value> {
    let (head, rest) = path.split_once('.').unwrap_or((path, ""));
    let v = doc.get(head)?;
    if rest.is_empty() { Some(v) } else { value_at(v.as_table()?, rest) }
}

/// Set the value at a dotted path whose tables exist (checked by the study's load, or by
/// [`Study::with_overrides`]).
pub fn set_path(doc: &mut toml::Table, path: &str, value: toml::Value) {
    let mut parts: Vec<&str> = path.split('.').collect();
    let last = parts.pop().expect("non-empty path");
    let mut t = doc;
    for p in parts {
        t = t.get_mut(p).and_then(|v| v.as_table_mut()).expect("path checked at load");
    }
    t.insert(last.to_string(), value);
}

fn grid_values(fs: &FactorSpec, key: &str) -> Result<Option<Vec<f64>>, StudyError> {
    if let Some(v) = &fs.values {
        if v.is_empty() {
            return Err(cfg(format!("{key}.values"), "empty list: a grid factor needs at least one value"));
        }
        if v.len() > MAX_FACTOR_VALUES {
            return Err(cfg(
                format!("{key}.values"),
                format!("{} values: more than the limit of {MAX_FACTOR_VALUES} values of a grid factor", v.len()),
            ));
        }
        return Ok(Some(v.clone()));
    }
    for (name, sp, log) in [("linspace", &fs.linspace, false), ("logspace", &fs.logspace, true)] {
        let Some(s) = sp else { continue };
        let k = format!("{key}.{name}");
        if s.steps < 1 {
            return Err(cfg(format!("{k}.steps"), format!("empty range: steps must be ≥ 1, got {}", s.steps)));
        }
        if s.steps > MAX_FACTOR_VALUES as i64 {
            return Err(cfg(
                format!("{k}.steps"),
                format!("{} steps: more than the limit of {MAX_FACTOR_VALUES} values of a grid factor", s.steps),
            ));
        }
        if log && (s.from <= 0.0 || s.to <= 0.0) {
            return Err(cfg(&k, format!("logspace needs from, to > 0, got {} and {}", s.from, s.to)));
        }
        check::finite_width(&k, s.from, s.to).map_err(StudyError::Config)?;
        let n = s.steps as usize;
        let vals = (0..n)
            .map(|i| {
                let f = if n == 1 { 0.0 } else { i as f64 / (n - 1) as f64 };
                if log { (s.from.ln() + f * (s.to.ln() - s.from.ln())).exp() } else { s.from + f * (s.to - s.from) }
            })
            .collect();
        return Ok(Some(vals));
    }
    Ok(None)
}

fn factor_kind(fs: &FactorSpec, key: &str) -> Result<FactorKind, StudyError> {
    let given = [
        fs.values.is_some(),
        fs.linspace.is_some(),
        fs.logspace.is_some(),
        fs.uniform.is_some(),
        fs.log_uniform.is_some(),
        fs.normal.is_some(),
    ];
    let n = given.iter().filter(|g| **g).count();
    if n != 1 {
        return Err(cfg(
            key,
            format!(
                "factor `{}` needs exactly one of values, linspace, logspace, uniform, log_uniform, normal ({n} given)",
                fs.path
            ),
        ));
    }
    if let Some(values) = grid_values(fs, key)? {
        if let Some(bad) = values.iter().find(|v| !v.is_finite()) {
            return Err(cfg(format!("{key}.values"), format!("value {bad} is not finite")));
        }
        return Ok(FactorKind::Grid { values });
    }
    let fin = |x: f64, k: &str| if x.is_finite() { Ok(()) } else { Err(cfg(k, format!("{x} is not finite"))) };
    if let Some(b) = &fs.uniform {
        fin(b.low, &format!("{key}.uniform.low"))?;
        fin(b.high, &format!("{key}.uniform.high"))?;
        if b.low >= b.high {
            return Err(cfg(
                format!("{key}.uniform"),
                format!("empty range: low = {} must be < high = {}", b.low, b.high),
            ));
        }
        check::finite_width(&format!("{key}.uniform"), b.low, b.high).map_err(StudyError::Config)?;
        return Ok(FactorKind::Uniform { low: b.low, high: b.high });
    }
    if let Some(b) = &fs.log_uniform {
        fin(b.low, &format!("{key}.log_uniform.low"))?;
        fin(b.high, &format!("{key}.log_uniform.high"))?;
        if b.low <= 0.0 {
            return Err(cfg(format!("{key}.log_uniform.low"), format!("must be > 0, got {}", b.low)));
        }
        if b.low >= b.high {
            return Err(cfg(
                format!("{key}.log_uniform"),
                format!("empty range: low = {} must be < high = {}", b.low, b.high),
            ));
        }
        return Ok(FactorKind::LogUniform { low: b.low, high: b.high });
    }
    let nm = fs.normal.as_ref().expect("one kind given");
    fin(nm.mean, &format!("{key}.normal.mean"))?;
    if !(nm.std > 0.0 && nm.std.is_finite()) {
        return Err(cfg(format!("{key}.normal.std"), format!("must be > 0, got {}", nm.std)));
    }
    Ok(FactorKind::Normal { mean: nm.mean, std: nm.std })
}

/// Design points × replicates × controllers within [`MAX_RUNS`].
fn check_run_count(points: u64, replicates: u64, controllers: u64) -> Result<(), StudyError> {
    let runs = u128::from(points) * u128::from(replicates) * u128::from(controllers);
    if runs > u128::from(MAX_RUNS) {
        return Err(cfg(
            "study",
            format!(
                "{points} design points × {replicates} replicates × {controllers} controllers = {runs} runs: \
                 more than the limit of {MAX_RUNS} runs per study"
            ),
        ));
    }
    Ok(())
}

/// Columns that factor and metric columns must not shadow.
pub const FIXED_COLUMNS: [&str; 12] = [
    "run_id",
    "scenario_id",
    "design_point",
    "replicate",
    "seed",
    "controller",
    "saltelli_matrix",
    "saltelli_row",
    "status",
    "fail_time_s",
    "fail_reason",
    "wall_time_s",
];

/// The files of other commands a study command may be given by mistake: their table, and
/// the command that runs them.
const OTHER_FILES: &[(&str, &str, &str)] = &[("tune", "a tune file", "tune"), ("synth", "a synth file", "synth")];

/// Refuse a document with the table of another command's file ([`OTHER_FILES`]), naming
/// the command that runs it.
pub fn refuse_other_files(doc: &toml::Table) -> Result<(), StudyError> {
    match OTHER_FILES.iter().find(|(table, _, _)| doc.contains_key(*table)) {
        Some((table, what, command)) => {
            Err(cfg(*table, format!("this is {what} (it has a [{table}] table): run it with `detumble {command}`")))
        }
        None => Ok(()),
    }
}

impl Study {
    /// Parse and fully validate a study file's text; `executor_for` picks the
    /// executor from the run document (see [`super::executor_for`]).
    pub fn load(text: &str, exec: &dyn Executor) -> Result<Study, StudyError> {
        let mut doc: toml::Table = toml::from_str(text).map_err(|e| toml_error(text, &e))?;
        refuse_other_files(&doc)?;
        let shape: FileShape = toml::from_str(text).map_err(|e| toml_error(text, &e))?;
        let hash = fnv1a_hex(serde_json::to_string(&doc).expect("toml is JSON-serialisable").as_bytes());
        doc.remove("study");
        let base = doc;
        let section = shape.study.unwrap_or_else(StudySection::single_run);
        check::identifier("study.name", &section.name).map_err(StudyError::Config)?;
        if section.seed < 0 {
            return Err(cfg("study.seed", format!("must be ≥ 0, got {}", section.seed)));
        }
        if section.replicates < 1 {
            return Err(cfg("study.replicates", format!("must be ≥ 1, got {}", section.replicates)));
        }
        if section.replicates as u64 > MAX_RUNS {
            return Err(cfg(
                "study.replicates",
                format!("{}: more than the limit of {MAX_RUNS} runs per study", section.replicates),
            ));
        }
        let mut factors = Vec::new();
        let mut seen_paths = BTreeSet::new();
        let mut seen_cols = BTreeSet::new();
        for (i, fs) in section.factors.iter().enumerate() {
            let key = format!("study.factors[{i}]");
            let path = fs.path.trim();
            if path.is_empty() {
                return Err(cfg(format!("{key}.path"), "empty path"));
            }
            let head = path.split('.').next().unwrap_or_default();
            if !RUN_TABLES.contains(&head) || !path.contains('.') {
                return Err(cfg(
                    path,
                    format!(
                        "`{path}` is not a run parameter: factor paths start with plant., scenario., controllers. or metrics. ({key}.path)"
                    ),
                ));
            }
            if !seen_paths.insert(path.to_string()) {
                return Err(cfg(path, format!("duplicate factor `{path}` ({key})")));
            }
            let base_value =
                lookup(&base, path).map_err(|r| cfg(path, format!("unknown factor path: {r} ({key}.path)")))?;
            let integer = matches!(base_value, toml::Value::Integer(_));
            let column = path.replace('.', "_");
            if FIXED_COLUMNS.contains(&column.as_str()) || !seen_cols.insert(column.clone()) {
                return Err(cfg(
                    path,
                    format!("column name `{column}` of factor `{path}` collides with another column"),
                ));
            }
            let kind = factor_kind(fs, path)?;
            if integer
                && let FactorKind::Grid { values } = &kind
                && let Some(v) = values.iter().find(|v| v.fract() != 0.0 || v.abs() > 9.0e15)
            {
                return Err(cfg(path, format!("`{path}` is an integer key; grid value {v} is not an integer")));
            }
            factors.push(Factor { path: path.to_string(), column, integer, kind });
        }
        let any_sampled = factors.iter().any(Factor::is_sampled);
        let samples = match (section.design, any_sampled, section.samples) {
            (DesignKind::Grid, true, _) => {
                return Err(cfg(
                    "study.design",
                    "design = \"grid\" takes grid factors only; choose random, lhs, sobol or saltelli for sampled factors",
                ));
            }
            (DesignKind::Grid, false, Some(_)) => {
                return Err(cfg("study.samples", "only sampled designs take samples"));
            }
            (DesignKind::Grid, false, None) => 0,
            (_, false, _) => {
                return Err(cfg(
                    "study.design",
                    format!(
                        "design = \"{}\" needs at least one sampled factor (uniform, log_uniform or normal)",
                        section.design.as_str()
                    ),
                ));
            }
            (_, true, None) => {
                return Err(cfg("study.samples", format!("design = \"{}\" needs samples", section.design.as_str())));
            }
            (_, true, Some(n)) if n < 1 => return Err(cfg("study.samples", format!("must be ≥ 1, got {n}"))),
            (_, true, Some(n)) => n as u64,
        };
        let scheme = SaltelliScheme { noise: section.saltelli_noise, second_order: section.saltelli_second_order };
        if section.design != DesignKind::Saltelli {
            for (key, set) in [
                ("study.saltelli_noise", scheme.noise != SaltelliNoise::Shared),
                ("study.saltelli_second_order", scheme.second_order),
            ] {
                if set {
                    return Err(cfg(
                        key,
                        format!("only design = \"saltelli\" takes it (design = \"{}\")", section.design.as_str()),
                    ));
                }
            }
        }
        let controllers = exec.controllers(&base).map_err(StudyError::Config)?;
        if controllers.is_empty() {
            return Err(cfg("controllers", "no controller given"));
        }
        for c in &controllers {
            check::identifier(&format!("controllers.{c}"), c).map_err(StudyError::Config)?;
        }
        let replicates = section.replicates as u64;
        let size = Design::size(section.design, &factors, samples, scheme).map_err(StudyError::Config)?;
        check_run_count(size.n_points() as u64, replicates, controllers.len() as u64)?;
        let design = Design::expand(section.design, &factors, samples, section.seed as u64, scheme)
            .map_err(StudyError::Config)?;
        let metric_names = exec.metric_names(&base).map_err(StudyError::Config)?;
        for m in &metric_names {
            if FIXED_COLUMNS.contains(&m.as_str()) || seen_cols.contains(m) {
                return Err(cfg(format!("metrics.{m}"), format!("metric column `{m}` collides with another column")));
            }
        }
        let study = Study {
            text: text.to_string(),
            section,
            seed: 0,
            replicates,
            factors,
            base,
            controllers,
            metric_names,
            design,
            infeasible: BTreeMap::new(),
            hash,
        };
        let mut study = Study { seed: study.section.seed as u64, ..study };
        exec.validate(&study.base).map_err(StudyError::Config)?;
        study.infeasible = study.infeasible_runs_of_points(exec)?;
        Ok(study)
    }

    /// Check every design point's document: an error outside the controllers refuses the
    /// study (naming the key and the point); a controller that cannot be built there is
    /// kept, with why. The base document passed, so such an error is the swept values'.
    fn infeasible_runs_of_points(&self, exec: &dyn Executor) -> Result<BTreeMap<(u64, usize), String>, StudyError> {
        let mut infeasible = BTreeMap::new();
        for p in 0..self.design.n_points() as u64 {
            let at_point =
                |e: ConfigError| ConfigError::new(e.key, format!("{} (at {})", e.reason, self.point_text(p)));
            let errors =
                exec.infeasible_controllers(&self.resolved_doc(p)).map_err(|e| StudyError::Config(at_point(e)))?;
            for (name, e) in errors {
                let c = self.controllers.iter().position(|n| *n == name).expect("the base document's controllers");
                infeasible.insert((p, c), e.to_string());
            }
        }
        Ok(infeasible)
    }

    /// `design point p: path = value, …`.
    pub fn point_text(&self, p: u64) -> String {
        let vals: Vec<String> =
            self.factors.iter().zip(self.design.point(p)).map(|(f, v)| format!("{} = {v}", f.path)).collect();
        format!("design point {p}: {}", vals.join(", "))
    }

    /// Runs whose id `taken` takes (a shard's) and whose controller cannot be built at
    /// their design point (status `infeasible`, see [`Study::infeasible`]).
    pub fn infeasible_runs(&self, taken: impl Fn(u64) -> bool) -> u64 {
        let nc = self.n_controllers();
        let per_point = |&(p, c): &(u64, usize)| {
            let first = p * self.replicates * nc + c as u64;
            (0..self.replicates).filter(|r| taken(first + r * nc)).count() as u64
        };
        self.infeasible.keys().map(per_point).sum()
    }

    /// Number of controllers.
    pub fn n_controllers(&self) -> u64 {
        self.controllers.len() as u64
    }

    /// Number of scenarios: design points × replicates.
    pub fn n_scenarios(&self) -> u64 {
        self.design.n_points() as u64 * self.replicates
    }

    /// Number of runs: scenarios × controllers.
    pub fn n_runs(&self) -> u64 {
        self.n_scenarios() * self.n_controllers()
    }

    /// The identity of run `run_id`: `run_id = scenario_id · n_controllers + controller`,
    /// `scenario_id = design_point · replicates + replicate`.
    pub fn run_info(&self, run_id: u64) -> RunInfo {
        let nc = self.n_controllers();
        let scenario_id = run_id / nc;
        RunInfo {
            run_id,
            scenario_id,
            design_point: scenario_id / self.replicates,
            replicate: (scenario_id % self.replicates) as u32,
            controller: (run_id % nc) as usize,
            seed: scenario_seed(self.seed, self.seed_scenario(scenario_id)),
        }
    }

    /// The scenario whose seed scenario `scenario_id` runs on: itself, except in a Saltelli
    /// design, where it is the same replicate of the seed's design point
    /// ([`Design::seed_point`]: A's row j with `saltelli_noise = "shared"`). A pure function
    /// of the id: the same for every controller, thread count and shard.
    pub fn seed_scenario(&self, scenario_id: u64) -> u64 {
        let (point, replicate) = (scenario_id / self.replicates, scenario_id % self.replicates);
        self.design.seed_point(point) * self.replicates + replicate
    }

    /// The run document of a design point: the base document with every factor set.
    pub fn resolved_doc(&self, design_point: u64) -> toml::Table {
        let mut doc = self.base.clone();
        for (f, &v) in self.factors.iter().zip(self.design.point(design_point)) {
            let value = if f.integer { toml::Value::Integer(v as i64) } else { toml::Value::Float(v) };
            set_path(&mut doc, &f.path, value);
        }
        doc
    }

    /// This study with controller parameters set (a tuning candidate): each dotted path
    /// `controllers.<name>.…` set to its value, as a factor sets its path. The design,
    /// controllers and metric columns stay the study's; the text (reformatted, so that it
    /// loads back as this candidate) and the hash are the candidate's. The table holding
    /// each key must exist (the key itself may be new); a swept path cannot be set. The
    /// values are the executor's to check, when the candidate's design points are prepared.
    pub fn with_overrides(&self, overrides: &[(&str, toml::Value)]) -> Result<Study, StudyError> {
        let mut doc: toml::Table = toml::from_str(&self.text).map_err(|e| toml_error(&self.text, &e))?;
        for (path, value) in overrides {
            self.check_override(&doc, path)?;
            set_path(&mut doc, path, value.clone());
        }
        let text = toml::to_string(&doc).map_err(|e| StudyError::Toml(e.to_string()))?;
        let hash = fnv1a_hex(serde_json::to_string(&doc).expect("toml is JSON-serialisable").as_bytes());
        doc.remove("study");
        Ok(Study { text, base: doc, hash, ..self.clone() })
    }

    /// Whether a candidate may set `path` in the study document `doc` (see [`Study::with_overrides`]).
    fn check_override(&self, doc: &toml::Table, path: &str) -> Result<(), StudyError> {
        let parts: Vec<&str> = path.split('.').collect();
        if parts.len() < 3 || parts[0] != "controllers" || !self.controllers.iter().any(|c| c == parts[1]) {
            return Err(cfg(
                path,
                format!(
                    "a candidate sets controller parameters: controllers.<name>.<key> with <name> one of {}",
                    self.controllers.join(", ")
                ),
            ));
        }
        if let Some(i) = self.factors.iter().position(|f| f.path == path) {
            return Err(cfg(path, format!("swept by study.factors[{i}]: a candidate cannot set it")));
        }
        let mut table = doc;
        for (depth, part) in parts[..parts.len() - 1].iter().enumerate() {
            table = table
                .get(*part)
                .and_then(toml::Value::as_table)
                .ok_or_else(|| cfg(path, format!("no table `{}` in the study file", parts[..=depth].join("."))))?;
        }
        Ok(())
    }

    /// JSON of everything resolved about the study (written into the Parquet metadata
    /// and the manifest): base document, factors, design, controllers, metrics.
    pub fn resolved_json(&self) -> serde_json::Value {
        serde_json::json!({
            "name": self.section.name,
            "master_seed": self.seed,
            "replicates": self.replicates,
            "design": self.design.summary_json(),
            "factors": self.factors,
            "controllers": self.controllers,
            "metrics": self.metric_names,
            "base_document": self.base,
            "n_design_points": self.design.n_points(),
            "n_scenarios": self.n_scenarios(),
            "n_runs": self.n_runs(),
            "layout": "run_id = scenario_id * n_controllers + controller_index; scenario_id = design_point * replicates + replicate; design_point = grid_index * samples_per_grid_point + sample_index; seed = splitmix64(splitmix64(master_seed) ^ seed_scenario); seed_scenario = scenario_id, except in a saltelli design: the scenario of the same replicate at the design point of the same grid point and row j in block A (saltelli_noise = shared), or A or B (factor)",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::mock::MockExecutor;

    const TEXT: &str = r#"
[study]
name = "t"
seed = 9
replicates = 3
design = "random"
samples = 2
[[study.factors]]
path = "plant.panic_at"
values = [0]
[[study.factors]]
path = "controllers.b.kd"
uniform = { low = 1.0, high = 2.0 }
[plant]
kind = "mock"
omega_rad_s = 2.0
panic_at = 0
[scenario]
duration_s = 0.1
dt_s = 0.01
[controllers.a]
kp = 1.0
kd = 1.0
[controllers.b]
kp = 1.0
kd = 1.0
[metrics]
band_rad = 0.1
"#;

    #[test]
    fn layout_seeds_and_resolution() {
        let s = Study::load(TEXT, &MockExecutor).unwrap();
        assert_eq!((s.design.n_points(), s.n_scenarios(), s.n_runs()), (2, 6, 12));
        assert_eq!(s.controllers, ["a", "b"]);
        let (r6, r7) = (s.run_info(6), s.run_info(7));
        assert_eq!((r6.scenario_id, r6.design_point, r6.replicate, r6.controller), (3, 1, 0, 0));
        assert_eq!((r7.scenario_id, r7.controller), (3, 1));
        assert_eq!(r6.seed, r7.seed, "common random numbers");
        assert_eq!(r6.seed, scenario_seed(9, 3));
        assert_ne!(s.run_info(8).seed, r6.seed);
        let doc = s.resolved_doc(1);
        assert_eq!(doc["plant"]["panic_at"], toml::Value::Integer(0), "integer keys stay integers");
        let kd = doc["controllers"]["b"]["kd"].as_float().unwrap();
        assert!((1.0..2.0).contains(&kd) && kd != 1.0);
        assert_eq!(doc["controllers"]["a"]["kd"].as_float(), Some(1.0), "other controllers untouched");
        // the hash ignores layout and comments but not values
        let reformatted = TEXT.replace("seed = 9", "seed   =   9 # same");
        assert_eq!(Study::load(&reformatted, &MockExecutor).unwrap().hash, s.hash);
        assert_ne!(Study::load(&TEXT.replace("seed = 9", "seed = 10"), &MockExecutor).unwrap().hash, s.hash);
    }

    #[test]
    fn key_of_a_toml_error() {
        let text = "[study]\nname = \"x\"\nseed = 1.5\n";
        let e = toml::from_str::<FileShape>(text).err().unwrap();
        let e = toml_error(text, &e);
        assert!(e.to_string().contains("study.seed: "));
        assert_eq!(e.key(), Some("study.seed"));
    }
}
