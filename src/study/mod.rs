//! The Monte Carlo study engine: study files → expanded design → parallel runs →
//! Parquet results folder → summaries.
//!
//! - [`spec`]: the study file (`[study]` schema) and the validated [`spec::Study`];
//! - [`design`]: grid, random, Latin hypercube, Sobol and Saltelli sampling;
//! - [`executor`]: the boundary with the simulator ([`Executor`]);
//! - `mock`: a test double of the simulator (`plant.kind = "mock"`), in test builds only
//!   (unit tests, and the `mock` feature that the package's own dev-dependency turns on);
//! - [`evaluate`]: executes runs in memory (rayon, four runs per controller in SIMD lanes
//!   where the executor can, panics caught, each design point prepared once): the rows
//!   of a set of runs, or each row as it finishes;
//! - [`runner`]: runs a study into a results folder (the rows of [`evaluate`], streamed);
//! - [`store`]: results folder (Parquet chunks, manifest, resume);
//! - [`summary`]: statistics read back from the Parquet;
//! - [`sensitivity`]: Sobol indices of a Saltelli design, read back from the Parquet.
//!
//! Exit codes of the commands built on it (see [`StudyError::exit_code`]):
//! 0 = done, every run `ok`; 1 = I/O or internal error; 2 = invalid study file or
//! command line; 3 = done, but at least one run of the shard has a status other than `ok`;
//! 4 = results folder refused (another study's folder, or not a results folder).

pub mod builtin;
pub mod design;
pub mod evaluate;
pub mod executor;
#[cfg(any(test, feature = "mock"))]
pub mod mock;
pub mod runner;
pub mod sensitivity;
pub mod simulator;
pub mod spec;
pub mod store;
pub mod summary;

use std::path::PathBuf;

pub use executor::{Executor, RunOutcome, RunStatus};

use crate::config_error::ConfigError;

/// Exit code: every run ok.
pub const EXIT_OK: u8 = 0;
/// Exit code: I/O or internal error.
pub const EXIT_INTERNAL: u8 = 1;
/// Exit code: invalid study file or command line.
pub const EXIT_INVALID: u8 = 2;
/// Exit code: finished, but some run failed (status other than ok).
pub const EXIT_RUNS_FAILED: u8 = 3;
/// Exit code: results folder refused.
pub const EXIT_FOLDER_REFUSED: u8 = 4;

/// Errors of the study engine.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// A key of the study has a bad value.
    #[error("invalid study: {0}")]
    Config(ConfigError),
    /// The study file is not valid TOML or does not fit the schema.
    #[error("invalid study file: {0}")]
    Toml(String),
    /// As [`StudyError::Toml`], at a key read off the text ([`spec::toml_error`]).
    #[error("invalid study file: {key}: {msg}")]
    TomlAt {
        /// Dotted key of the line at fault.
        key: String,
        /// The TOML parser's message.
        msg: String,
    },
    /// A bad command-line argument.
    #[error("invalid argument {arg}: {reason}")]
    Arg { arg: String, reason: String },
    /// The output folder belongs to something else.
    #[error("results folder {path} refused: {reason}")]
    Folder { path: PathBuf, reason: String },
    /// File-system error.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Parquet/Arrow error.
    #[error("{path}: {msg}")]
    Parquet { path: PathBuf, msg: String },
}

impl StudyError {
    /// The process exit code for this error (see the module docs).
    pub fn exit_code(&self) -> u8 {
        match self {
            StudyError::Config(_) | StudyError::Toml(_) | StudyError::TomlAt { .. } | StudyError::Arg { .. } => {
                EXIT_INVALID
            }
            StudyError::Folder { .. } => EXIT_FOLDER_REFUSED,
            StudyError::Io { .. } | StudyError::Parquet { .. } => EXIT_INTERNAL,
        }
    }

    /// The dotted key at fault, when the error has one.
    pub fn key(&self) -> Option<&str> {
        match self {
            StudyError::Config(c) => Some(&c.key),
            StudyError::TomlAt { key, .. } => Some(key),
            _ => None,
        }
    }

    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        StudyError::Io { path: path.into(), source }
    }
}

/// A plant kind a study can name in `plant.kind`, and the executor that runs it.
#[derive(Debug, Clone, Copy)]
pub struct PlantKind {
    /// The value of `plant.kind`.
    pub name: &'static str,
    /// What it is (one line).
    pub description: &'static str,
    /// The executor of its runs.
    pub executor: fn() -> Box<dyn Executor>,
}

/// The plant kinds offered to users, in the order error messages list them.
pub const PLANT_KINDS: &[PlantKind] = &[
    PlantKind {
        name: "two-link",
        description: "planar 2-link arm with uncertainty ε (paper §2.2, §3.2)",
        executor: || Box::new(simulator::SimExecutor),
    },
    PlantKind {
        name: "space-robot",
        description: "7-joint arm on a 6-DOF free-flying or free-floating base (paper §2.1, §3.1)",
        executor: || Box::new(simulator::SimExecutor),
    },
    PlantKind {
        name: "urdf",
        description: "any URDF arm: 6 or 7 joints on a fixed base, 7 on a free-flying or free-floating base",
        executor: || Box::new(simulator::SimExecutor),
    },
];

/// Plant kinds of test builds only, never listed to users.
#[cfg(any(test, feature = "mock"))]
const TEST_PLANT_KINDS: &[PlantKind] = &[PlantKind {
    name: "mock",
    description: "test double of the simulator (damped oscillator under PD feedback)",
    executor: || Box::new(mock::MockExecutor),
}];
#[cfg(not(any(test, feature = "mock")))]
const TEST_PLANT_KINDS: &[PlantKind] = &[];

/// The plant kind named `name`, if this build has it.
pub fn plant_kind(name: &str) -> Option<&'static PlantKind> {
    PLANT_KINDS.iter().chain(TEST_PLANT_KINDS).find(|k| k.name == name)
}

/// The executor for a run document, chosen by `plant.kind` in [`PLANT_KINDS`].
pub fn executor_for(doc: &toml::Table) -> Result<Box<dyn Executor>, ConfigError> {
    let kind = doc
        .get("plant")
        .and_then(|p| p.as_table())
        .ok_or_else(|| ConfigError::new("plant", "missing [plant] table"))?
        .get("kind")
        .ok_or_else(|| ConfigError::new("plant.kind", "missing"))?
        .as_str()
        .ok_or_else(|| ConfigError::new("plant.kind", "must be a string"))?;
    plant_kind(kind).map(|k| (k.executor)()).ok_or_else(|| {
        let known: Vec<String> = PLANT_KINDS.iter().map(|k| format!("\"{}\"", k.name)).collect();
        ConfigError::new("plant.kind", format!("unknown plant kind \"{kind}\" (known: {})", known.join(", ")))
    })
}

/// Read a study file (or a built-in study by name) and validate it fully against a given executor.
pub fn load_study_with(path: &std::path::Path, exec: &dyn Executor) -> Result<spec::Study, StudyError> {
    let text = builtin::study_text(path)?;
    spec::Study::load(&text, exec)
}

/// Read a study file (or a built-in study by name), pick its executor by `plant.kind` and validate it fully.
pub fn load_study(path: &std::path::Path) -> Result<(spec::Study, Box<dyn Executor>), StudyError> {
    load_study_text(&builtin::study_text(path)?)
}

/// [`load_study`] from the text of a study file.
pub fn load_study_text(text: &str) -> Result<(spec::Study, Box<dyn Executor>), StudyError> {
    let doc: toml::Table = toml::from_str(text).map_err(|e| spec::toml_error(text, &e))?;
    spec::refuse_other_files(&doc)?;
    let exec = executor_for(&doc).map_err(StudyError::Config)?;
    let study = spec::Study::load(text, exec.as_ref())?;
    Ok((study, exec))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc(kind: &str) -> toml::Table {
        toml::from_str(&format!("[plant]\nkind = \"{kind}\"\n")).unwrap()
    }

    #[test]
    fn an_unknown_plant_kind_lists_the_user_kinds_only() {
        let e = executor_for(&doc("pendulum")).err().expect("unknown kind refused");
        assert_eq!(e.key, "plant.kind");
        assert_eq!(
            e.to_string(),
            "plant.kind: unknown plant kind \"pendulum\" (known: \"two-link\", \"space-robot\", \"urdf\")"
        );
        assert!(PLANT_KINDS.iter().all(|k| k.name != "mock"), "the mock is not offered to users");
        assert!(executor_for(&doc("two-link")).is_ok() && executor_for(&doc("space-robot")).is_ok());
        // Test builds have the mock, outside the user list.
        assert!(executor_for(&doc("mock")).is_ok());
    }
}
