//! Tables and figures: paper-style time histories, summary plots.

pub mod figures;
mod path3d;
pub mod scenario;
pub mod summary_plots;
