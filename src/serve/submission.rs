//! A submitted file, checked exactly as the command that will run it checks it: a file
//! with a `[tune]` table by `detumble tune` ([`TuneFile::load`]), any other by `detumble run`
//! ([`load_study_text`]). What is refused names the key, and nothing is queued.

use super::queue::Kind;
use crate::study::{StudyError, load_study_text, spec::toml_error};
use crate::tune::TuneError;
use crate::tune::file::TuneFile;

/// A file that passed: what it runs and its study's name.
#[derive(Debug, Clone, PartialEq)]
pub struct Checked {
    /// `tune` if it has a `[tune]` table, else `run`.
    pub kind: Kind,
    /// `[study] name`.
    pub name: String,
}

/// Why a file was refused.
#[derive(Debug, Clone, PartialEq)]
pub struct Refused {
    /// The command's own message (it names the key).
    pub message: String,
    /// The dotted key at fault, when the error has one.
    pub key: Option<String>,
}

/// Check a submitted study or tune file.
pub fn check(text: &str) -> Result<Checked, Refused> {
    let doc: toml::Table = toml::from_str(text).map_err(|e| refused_study(toml_error(text, &e)))?;
    let name = doc.get("study").and_then(|s| s.get("name")).and_then(|n| n.as_str()).unwrap_or("").to_string();
    if doc.contains_key("tune") {
        TuneFile::load(text).map_err(|e| {
            let key = match &e {
                TuneError::Config(c) => Some(c.key.clone()),
                TuneError::Study(s) => s.key().map(str::to_string),
                _ => None,
            };
            Refused { message: e.to_string(), key }
        })?;
        Ok(Checked { kind: Kind::Tune, name })
    } else {
        load_study_text(text).map_err(refused_study)?;
        Ok(Checked { kind: Kind::Run, name })
    }
}

fn refused_study(e: StudyError) -> Refused {
    Refused { message: e.to_string(), key: e.key().map(str::to_string) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_toml_error_names_its_key() {
        let refused = check("[study]\nname = \"x\"\nseed = \n[plant]\nkind = \"mock\"\n").unwrap_err();
        assert!(refused.message.contains("study.seed: "), "{}", refused.message);
        assert_eq!(refused.key.as_deref(), Some("study.seed"));
    }
}
