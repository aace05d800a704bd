//! The integration tests, as one test binary: one link of the whole program instead of one
//! per file (each link is a whole-program LTO under `cargo test --release`). Each module
//! is one concern; `tests/no_alloc.rs` stays its own binary (its counting allocator must
//! not see other tests).

mod cli;
mod common;
mod docs_reference;
mod docs_results;
mod dynamics_reference;
mod evaluate;
mod infeasible;
mod integrity;
mod lanes;
mod layering;
mod limits;
mod lmi;
mod multibody;
mod paper;
mod report;
mod sensitivity;
mod serve;
mod space_robot_studies;
mod space_robot_tracking;
mod study_engine;
mod study_sim;
mod study_slurm;
mod synth_cli;
mod tune_analysis;
mod tune_cli;
mod tune_core;
mod tune_parameters;
mod tune_robust;
mod two_link_paper;
mod urdf_plant;
mod worst_case;
