//! Gain and weighting-matrix tuning: a derivative-free search (argmin's Nelder–Mead and
//! particle swarm, multi-start) over a bounded, log- or linear-scaled box of controller
//! parameters, minimising a statistic of a cost metric over a fixed set of runs.
//!
//! The problem and its executor are apart: what a candidate costs is one small trait
//! ([`search::CandidateEvaluator`], implemented over the study engine), and the loop that
//! schedules candidates, records every evaluation and resumes from that record is another
//! ([`search::Tuner`]).
//!
//! - [`analysis`]: `[tune.analysis]`, a candidate's closed-loop H∞ norm (LMI) as a metric;
//! - [`space`]: the parameter space (paths, bounds, scales) and its map to the unit cube;
//! - [`objective`]: statistics over a candidate's runs, constraints, the penalty, CIs;
//! - [`spec`]: the `[tune]` table of a tune file, validated once into typed values;
//! - [`search`]: the solvers, multi-start, the evaluation budget, the history and resume;
//! - [`history`]: `history.parquet`, one row per evaluation (the checkpoint);
//! - [`evaluator`]: candidates evaluated on the study engine, in memory;
//! - [`file`]: a tune file (a study file plus `[tune]`), checked whole;
//! - [`checkpoint`]: a search resumed from its `history.parquet`;
//! - [`run`]: the tune job and what it leaves in its output folder;
//! - [`robust`]: robust (minimax) tuning in rounds against a growing worst-case set;
//! - [`worst_case`]: the same search over a study's scenario box, for the scenario where
//!   one controller does worst (`detumble worst-case`).

pub mod analysis;
pub mod checkpoint;
pub mod evaluator;
pub mod file;
pub mod history;
pub mod objective;
pub mod robust;
pub mod run;
pub mod search;
pub mod space;
pub mod spec;
pub mod worst_case;

use crate::config_error::ConfigError;
use crate::study::{EXIT_FOLDER_REFUSED, EXIT_INTERNAL, EXIT_INVALID, StudyError};

/// Errors of a tune. A candidate that cannot be built or scored is not an error: it is an
/// [`objective::Status`] of its evaluation.
#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    /// A key of the `[tune]` table has a bad value.
    #[error("invalid tune: {0}")]
    Config(#[from] ConfigError),
    /// The study engine (or a file) failed.
    #[error(transparent)]
    Study(#[from] StudyError),
    /// A recorded history does not belong to this tune.
    #[error("history refused at evaluation {index}: {reason}")]
    History { index: u64, reason: String },
    /// The solver failed (an internal error).
    #[error("solver: {0}")]
    Solver(String),
}

impl TuneError {
    /// The process exit code (the study engine's contract, see [`crate::study`]).
    pub fn exit_code(&self) -> u8 {
        match self {
            TuneError::Config(_) => EXIT_INVALID,
            TuneError::Study(e) => e.exit_code(),
            TuneError::History { .. } => EXIT_FOLDER_REFUSED,
            TuneError::Solver(_) => EXIT_INTERNAL,
        }
    }
}
