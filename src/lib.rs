//! detumble: robustness studies of space-robot controllers.
pub mod cli;
pub mod report;
pub mod study;
