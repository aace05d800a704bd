//! Simulation: disturbances, references, the closed loop and its metrics.

pub mod config;
pub mod disturbance;
pub mod engine;
pub mod mass_bound;
pub mod metrics;
pub mod run;
pub mod trace;
pub mod trajectory;
