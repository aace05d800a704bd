//! Tables and figures.
pub mod figures;
