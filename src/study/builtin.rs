//! Studies and tune files shipped in `studies/` and compiled into the binary, so that a name
//! works wherever a file does (`detumble simulate paper_2link_s2`, `detumble run default`,
//! `detumble tune tune_backstepping_2link --out t`,
//! `detumble worst-case worst_case_backstepping_2link --controller backstepping …`).

use std::io::Read;
use std::path::Path;

use super::StudyError;

/// Built-in studies by name.
pub const BUILTIN: &[(&str, &str)] = &[
    ("default", include_str!("../../studies/default.toml")),
    ("paper_2link_s1", include_str!("../../studies/paper_2link_s1.toml")),
    ("paper_2link_s2", include_str!("../../studies/paper_2link_s2.toml")),
    ("eps_pulse_sweep_2link", include_str!("../../studies/eps_pulse_sweep_2link.toml")),
    ("gain_sweep_2link", include_str!("../../studies/gain_sweep_2link.toml")),
    ("sobol_2link", include_str!("../../studies/sobol_2link.toml")),
    ("hinf_2link", include_str!("../../studies/hinf_2link.toml")),
    ("lmi_vs_closed_form_2link", include_str!("../../studies/lmi_vs_closed_form_2link.toml")),
    ("paper_space_robot_hinf", include_str!("../../studies/paper_space_robot_hinf.toml")),
    ("paper_space_robot_forms", include_str!("../../studies/paper_space_robot_forms.toml")),
    ("backstepping_space_robot", include_str!("../../studies/backstepping_space_robot.toml")),
    ("space_robot_free_floating", include_str!("../../studies/space_robot_free_floating.toml")),
    ("worst_case_backstepping_2link", include_str!("../../studies/worst_case_backstepping_2link.toml")),
    ("worst_case_hinf_space_robot", include_str!("../../studies/worst_case_hinf_space_robot.toml")),
    ("urdf_panda_fixed", include_str!("../../studies/urdf_panda_fixed.toml")),
    ("urdf_panda_free_floating", include_str!("../../studies/urdf_panda_free_floating.toml")),
];

/// Built-in tune files (a study plus `[tune]`, for `detumble tune`) by name.
pub const BUILTIN_TUNES: &[(&str, &str)] = &[
    ("tune_backstepping_2link", include_str!("../../studies/tune_backstepping_2link.toml")),
    ("tune_hinf_2link", include_str!("../../studies/tune_hinf_2link.toml")),
    ("tune_hinf_space_robot", include_str!("../../studies/tune_hinf_space_robot.toml")),
    ("tune_robust_backstepping_2link", include_str!("../../studies/tune_robust_backstepping_2link.toml")),
];

/// Largest study file: the shipped studies have a few KiB; a larger file is data, not a study.
pub const MAX_STUDY_BYTES: u64 = 1 << 20;

/// The text of a study or tune file: standard input if `spec` is `-`, else the file at
/// `spec` (UTF-8, at most [`MAX_STUDY_BYTES`], either way), else the built-in study or tune
/// file of that name. A relative `plant.urdf` is taken from the file's folder (standard
/// input's: the current one).
pub fn study_text(spec: &Path) -> Result<String, StudyError> {
    if spec == Path::new(STDIN) {
        return resolve_urdf_path(read_study(std::io::stdin().lock(), Path::new("<stdin>"))?, Path::new(""));
    }
    if spec.exists() {
        return resolve_urdf_path(read_study_file(spec)?, spec.parent().unwrap_or(Path::new("")));
    }
    let name = spec.to_string_lossy();
    let shipped = || BUILTIN.iter().chain(BUILTIN_TUNES);
    shipped().find(|(n, _)| *n == name).map(|(_, text)| text.to_string()).ok_or_else(|| {
        let names: Vec<_> = shipped().map(|(n, _)| *n).collect();
        StudyError::Arg {
            arg: name.to_string(),
            reason: format!("no such file, nor a built-in study or tune file (built-in: {})", names.join(", ")),
        }
    })
}

/// A study text whose relative `plant.urdf` (of `plant.kind = "urdf"`) is made relative to
/// the study file's folder `dir` (the text re-serialised, its comments dropped, only then).
fn resolve_urdf_path(text: String, dir: &Path) -> Result<String, StudyError> {
    let Ok(mut doc) = text.parse::<toml::Table>() else {
        return Ok(text); // the loader reports it with its position
    };
    let Some(plant) = doc.get_mut("plant").and_then(toml::Value::as_table_mut) else {
        return Ok(text);
    };
    let relative = match plant.get("urdf").and_then(toml::Value::as_str) {
        Some(p) if plant.get("kind").and_then(toml::Value::as_str) == Some("urdf") && Path::new(p).is_relative() => {
            dir.join(p)
        }
        _ => return Ok(text),
    };
    let absolute = std::path::absolute(&relative).map_err(|e| StudyError::io(&relative, e))?;
    plant.insert("urdf".into(), toml::Value::String(absolute.to_string_lossy().into_owned()));
    toml::to_string(&doc).map_err(|e| StudyError::Toml(e.to_string()))
}

/// The study path that means standard input.
pub const STDIN: &str = "-";

/// Read a study file.
fn read_study_file(path: &Path) -> Result<String, StudyError> {
    read_study(std::fs::File::open(path).map_err(|e| StudyError::io(path, e))?, path)
}

/// Read a study from `file` (named `path` in messages), refusing one above
/// [`MAX_STUDY_BYTES`] before reading it whole and one that is not UTF-8 text.
fn read_study(file: impl Read, path: &Path) -> Result<String, StudyError> {
    let mut bytes = Vec::new();
    file.take(MAX_STUDY_BYTES + 1).read_to_end(&mut bytes).map_err(|e| StudyError::io(path, e))?;
    if bytes.len() as u64 > MAX_STUDY_BYTES {
        return Err(StudyError::Toml(format!(
            "{}: more than the limit of {MAX_STUDY_BYTES} bytes (1 MiB) of a study file",
            path.display()
        )));
    }
    String::from_utf8(bytes).map_err(|e| {
        StudyError::Toml(format!(
            "{}: not UTF-8 text (invalid byte at offset {})",
            path.display(),
            e.utf8_error().valid_up_to()
        ))
    })
}
