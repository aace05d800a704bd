//! Linear matrix inequalities over clarabel: a small typed layer ([`expr`], [`problem`]),
//! analysis (H∞ norm by the bounded-real lemma, quadratic stability), polytopic
//! state-feedback H∞ synthesis, and the generated polytopes of the plants' uncertain
//! inertia with the grid check of a synthesised gain.
//!
//! The vectorisation clarabel needs (the scaled upper triangle, column by column) is
//! hidden in [`problem`]: callers write LMIs as block matrices of affine expressions.
//! A solver outcome is a [`Status`], never a number when the problem has none.

pub mod analysis;
pub mod expr;
pub mod file;
pub mod generated;
mod kernels;
pub mod problem;
pub mod synthesis;

pub use expr::{Affine, AffineMatrix};
pub use problem::{Problem, Solution, Status, svec};
