//! Tables and plots.
pub mod summary_plots;
