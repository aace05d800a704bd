//! `detumble studies`: the studies shipped with the binary, one line each: name, what it
//! is (`[study] description`), its runs and their simulated duration, and its run time
//! (the study file's `# Run time:` comment line), all read from the study files; then,
//! after a `# tune files` line, the shipped tune files (for `detumble tune`): name,
//! description, the tuned controller, the budget, the training and validation runs, the
//! run time.

use std::process::ExitCode;

use crate::study::builtin::{BUILTIN, BUILTIN_TUNES};
use crate::study::spec::Study;
use crate::study::{EXIT_OK, StudyError, load_study_text};
use crate::tune::TuneError;
use crate::tune::file::TuneFile;

/// Arguments of `studies` (none).
#[derive(clap::Args, Debug, Clone)]
pub struct StudiesArgs {}

/// Print one line per shipped study, then per shipped tune file, on stdout.
pub fn run(_args: &StudiesArgs) -> anyhow::Result<ExitCode> {
    let lines = || -> Result<Vec<String>, TuneError> {
        let mut lines: Vec<String> = BUILTIN.iter().map(|(name, text)| line(name, text)).collect::<Result<_, _>>()?;
        lines.push("# tune files (detumble tune NAME --out DIR)".into());
        for (name, text) in BUILTIN_TUNES {
            lines.push(tune_line(name, text)?);
        }
        Ok(lines)
    };
    Ok(match lines() {
        Ok(lines) => {
            for l in lines {
                println!("{l}");
            }
            ExitCode::from(EXIT_OK)
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    })
}

/// `name — description · R runs of D s · run time`.
fn line(name: &str, text: &str) -> Result<String, StudyError> {
    let (study, _) = load_study_text(text)?;
    let description = study.section.description.as_deref().unwrap_or("(no description)");
    let duration = toml::from_str::<toml::Table>(text)
        .ok()
        .and_then(|d| d.get("scenario")?.get("duration_s")?.as_float())
        .map_or(String::new(), |d| format!(" of {d} s"));
    let time = run_time(text).unwrap_or("run time not stated");
    Ok(format!(
        "{name} — {description} · {} run{}{duration} · {time}",
        study.n_runs(),
        if study.n_runs() == 1 { "" } else { "s" }
    ))
}

/// `name — description · tune of C: B evaluations of R training runs, V validation draws ·
/// run time`.
fn tune_line(name: &str, text: &str) -> Result<String, TuneError> {
    let (file, exec) = TuneFile::load(text)?;
    let t = &file.training;
    let description = t.section.description.as_deref().unwrap_or("(no description)");
    let runs = (0..t.n_runs()).filter(|&id| t.run_info(id).controller == file.controller).count();
    // the validation study pairs the start and the tuned controller on each draw
    let validation = Study::load(&file.best_study_text(&file.start, None)?, exec.as_ref())?;
    let draws = validation.n_runs() / validation.controllers.len() as u64;
    let robust = file.robust.as_ref().map_or(String::new(), |r| {
        format!(" per round (robust: up to {} rounds, each + a {}-evaluation worst-case search)", r.rounds, r.budget)
    });
    Ok(format!(
        "{name} — {description} · tune of {}: {} evaluations of {runs} training runs{robust}, {draws} validation draws · {}",
        file.controller_name(),
        file.spec.search.budget,
        run_time(text).unwrap_or("run time not stated")
    ))
}

/// The text after `# Run time:` in a study file, if it has that comment line.
pub fn run_time(text: &str) -> Option<&str> {
    text.lines().find_map(|l| l.strip_prefix("# Run time:")).map(str::trim)
}
