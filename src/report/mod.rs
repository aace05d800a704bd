//! Tables and figures: paper-style time histories, summary plots.

pub mod figures;
pub mod summary_plots;
