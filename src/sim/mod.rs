//! Simulation: disturbances, references, the closed loop and its metrics.

pub mod config;
pub mod disturbance;
pub mod engine;
pub mod metrics;
pub mod path_samples;
pub mod run;
pub mod trace;
pub mod trajectory;
