//! detumble: robustness studies of space-robot controllers.
//!
//! Modules by concern: [`model`] (plants), [`control`] (designs), [`sim`] (the closed
//! loop), [`math`] (inner-loop elementary functions), [`lane`] (its number type: one run
//! or four in SIMD lanes), [`number`] (how numbers are printed for people), [`integrator`] (fixed-step Runge–Kutta), [`study`] (Monte Carlo engine),
//! [`tune`] (gain tuning), [`report`] (tables and figures), [`serve`] (the job queue and its
//! HTTP API), [`cli`]; [`config_error`] (a rejected
//! input key and why) and [`atomic_write`] (how every file is written) are shared by all of them.

// `!(x <= band)` and the like are deliberate: NaN must count as outside a band.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod atomic_write;
pub mod cli;
pub mod config_error;
pub mod control;
pub mod integrator;
pub mod lane;
pub mod math;
pub mod model;
pub mod number;
pub mod report;
pub mod serve;
pub mod sim;
pub mod study;
pub mod tune;

pub use control::registry::Registry;
