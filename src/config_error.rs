//! The error of a study or scenario file: which key, and why.

/// A rejected input value: the dotted key (e.g. `plant.eps`) and the reason.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key}: {reason}")]
pub struct ConfigError {
    /// Dotted path of the offending key in the study document.
    pub key: String,
    /// What is wrong with it.
    pub reason: String,
}

impl ConfigError {
    /// An error at `key` for `reason`.
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        ConfigError { key: key.into(), reason: reason.into() }
    }
}

/// Check helpers used by every parameter struct's `validate`; `key` is the full dotted path.
pub mod check {
    use super::ConfigError;

    /// x > 0 and finite.
    pub fn positive(key: &str, x: f64) -> Result<(), ConfigError> {
        if x.is_finite() && x > 0.0 { Ok(()) } else { Err(ConfigError::new(key, format!("must be > 0 (got {x})"))) }
    }
    /// x ≥ 0 and finite.
    pub fn non_negative(key: &str, x: f64) -> Result<(), ConfigError> {
        if x.is_finite() && x >= 0.0 { Ok(()) } else { Err(ConfigError::new(key, format!("must be ≥ 0 (got {x})"))) }
    }
    /// lo ≤ x ≤ hi.
    pub fn in_closed(key: &str, x: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
        if x >= lo && x <= hi {
            Ok(())
        } else {
            Err(ConfigError::new(key, format!("must be in [{lo}, {hi}] (got {x})")))
        }
    }
    /// lo < x < hi.
    pub fn in_open(key: &str, x: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
        if x > lo && x < hi { Ok(()) } else { Err(ConfigError::new(key, format!("must be in ({lo}, {hi}) (got {x})"))) }
    }
    /// The width `hi − lo` of a range is finite (two finite bounds can be too far apart:
    /// a point of the range would then evaluate as NaN).
    pub fn finite_width(key: &str, lo: f64, hi: f64) -> Result<(), ConfigError> {
        if (hi - lo).is_finite() {
            Ok(())
        } else {
            Err(ConfigError::new(key, format!("the width {hi} − {lo} of the range overflows to infinity")))
        }
    }
    /// Longest name of a study or controller, in characters.
    pub const MAX_NAME_CHARS: usize = 64;

    /// `name` is an identifier (a study or controller name, used in paths and reports):
    /// 1 to [`MAX_NAME_CHARS`] characters of `A–Z a–z 0–9 _ -`, not starting with `-`.
    pub fn identifier(key: &str, name: &str) -> Result<(), ConfigError> {
        let allowed = |c: char| c.is_ascii_alphanumeric() || c == '_' || c == '-';
        if (1..=MAX_NAME_CHARS).contains(&name.len()) && name.chars().all(allowed) && !name.starts_with('-') {
            Ok(())
        } else {
            Err(ConfigError::new(
                key,
                format!(
                    "{name:?} is not a name: 1 to {MAX_NAME_CHARS} characters of A-Z, a-z, 0-9, _ and -, not starting with -"
                ),
            ))
        }
    }
    /// `len` equals `n`.
    pub fn length(key: &str, len: usize, n: usize) -> Result<(), ConfigError> {
        if len == n { Ok(()) } else { Err(ConfigError::new(key, format!("needs {n} values (got {len})"))) }
    }
}
