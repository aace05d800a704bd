//! detumble: robustness studies of space-robot controllers.
//!
//! Modules by concern: [`model`] (plants), [`control`] (designs), [`sim`] (the closed
//! loop), [`study`] (Monte Carlo engine), [`report`] (tables and figures), [`cli`].

pub mod cli;
pub mod control;
pub mod model;
pub mod report;
pub mod sim;
pub mod study;
