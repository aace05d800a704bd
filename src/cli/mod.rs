//! Command-line commands (temporary glue of the study branch).
pub mod run;
pub mod summarize;
pub mod validate;
