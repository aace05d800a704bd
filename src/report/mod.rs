//! Tables and figures: paper-style time histories, the comparison report.
//!
//! - `figures`: the time-history figures of `simulate`;
//! - [`assemble`]: what the report of results and tune folders holds, as [`document`] blocks;
//! - [`headline`]: what the report opens with, per pair of designs: mean, tail and worst case;
//! - [`verdict`]: the paired comparison of designs and its DuckDB query;
//! - [`charts`]: the report's SVG figures;
//! - [`document`]: the blocks and their HTML and Markdown renderings;
//! - `summary_plots`: the line plot of a tune's convergence.

pub mod assemble;
pub mod charts;
pub mod document;
pub mod figures;
pub mod headline;
pub mod scenario;
pub mod summary_plots;
pub mod verdict;
