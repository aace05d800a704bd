//! `detumble studies`: the studies shipped with the binary, one line each: name, what it
//! is (`[study] description`), its runs and their simulated duration, and its run time
//! (the study file's `# Run time:` comment line), all read from the study files; then,
//! after a `# tune files` line, the shipped tune files (for `detumble tune`): name,
//! description, the tuned controller, the budget, the training and validation runs, the
//! run time. With `--json`, the same fields as one JSON object.

use std::process::ExitCode;

use crate::study::builtin::{BUILTIN, BUILTIN_TUNES};
use crate::study::spec::Study;
use crate::study::{EXIT_OK, StudyError, load_study_text};
use crate::tune::TuneError;
use crate::tune::file::TuneFile;

/// Arguments of `studies`.
#[derive(clap::Args, Debug, Clone)]
pub struct StudiesArgs {
    /// Print one JSON object on stdout instead of the lines: `studies` and `tunes`, arrays
    /// of objects with the fields of each line.
    #[arg(long)]
    pub json: bool,
}

/// Print one line per shipped study, then per shipped tune file, on stdout (or, with
/// `--json`, one JSON object).
pub fn run(args: &StudiesArgs) -> anyhow::Result<ExitCode> {
    let entries = || -> Result<(Vec<StudyEntry>, Vec<TuneEntry>), TuneError> {
        let studies = BUILTIN.iter().map(|(name, text)| study_entry(name, text)).collect::<Result<_, _>>()?;
        let tunes = BUILTIN_TUNES.iter().map(|(name, text)| tune_entry(name, text)).collect::<Result<_, _>>()?;
        Ok((studies, tunes))
    };
    Ok(match entries() {
        Ok((studies, tunes)) if args.json => {
            println!("{}", serde_json::json!({ "studies": studies, "tunes": tunes }));
            ExitCode::from(EXIT_OK)
        }
        Ok((studies, tunes)) => {
            for s in &studies {
                println!("{}", s.line());
            }
            println!("# tune files (detumble tune NAME --out DIR)");
            for t in &tunes {
                println!("{}", t.line());
            }
            ExitCode::from(EXIT_OK)
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    })
}

/// A shipped study, read from its file.
#[derive(serde::Serialize)]
struct StudyEntry {
    name: String,
    /// `[study] description`.
    description: Option<String>,
    runs: u64,
    /// `scenario.duration_s` when the file states it, s.
    duration_s: Option<f64>,
    /// The `# Run time:` comment.
    run_time: Option<String>,
}

impl StudyEntry {
    /// `name — description · R runs of D s · run time`.
    fn line(&self) -> String {
        let duration = self.duration_s.map_or(String::new(), |d| format!(" of {d} s"));
        format!(
            "{} — {} · {} run{}{duration} · {}",
            self.name,
            self.description.as_deref().unwrap_or("(no description)"),
            self.runs,
            if self.runs == 1 { "" } else { "s" },
            self.run_time.as_deref().unwrap_or("run time not stated")
        )
    }
}

fn study_entry(name: &str, text: &str) -> Result<StudyEntry, StudyError> {
    let (study, _) = load_study_text(text)?;
    let duration_s =
        toml::from_str::<toml::Table>(text).ok().and_then(|d| d.get("scenario")?.get("duration_s")?.as_float());
    Ok(StudyEntry {
        name: name.into(),
        description: study.section.description.clone(),
        runs: study.n_runs(),
        duration_s,
        run_time: run_time(text).map(str::to_string),
    })
}

/// A shipped tune file, read from its file.
#[derive(serde::Serialize)]
struct TuneEntry {
    name: String,
    /// `[study] description`.
    description: Option<String>,
    /// The tuned controller.
    controller: String,
    /// Evaluations of the search (per round of a robust tune).
    budget: u64,
    /// Runs of the tuned controller in the training set.
    training_runs: u64,
    /// Draws of the validation (each runs the start and the tuned controller).
    validation_draws: u64,
    /// A robust tune's rounds and the budget of each round's worst-case search.
    robust: Option<RobustEntry>,
    /// The `# Run time:` comment.
    run_time: Option<String>,
}

/// `[tune.robust]` of a tune file.
#[derive(serde::Serialize)]
struct RobustEntry {
    rounds: u32,
    budget: u64,
}

impl TuneEntry {
    /// `name — description · tune of C: B evaluations of R training runs, V validation
    /// draws · run time`.
    fn line(&self) -> String {
        let robust = self.robust.as_ref().map_or(String::new(), |r| {
            format!(
                " per round (robust: up to {} rounds, each + a {}-evaluation worst-case search)",
                r.rounds, r.budget
            )
        });
        format!(
            "{} — {} · tune of {}: {} evaluations of {} training runs{robust}, {} validation draws · {}",
            self.name,
            self.description.as_deref().unwrap_or("(no description)"),
            self.controller,
            self.budget,
            self.training_runs,
            self.validation_draws,
            self.run_time.as_deref().unwrap_or("run time not stated")
        )
    }
}

fn tune_entry(name: &str, text: &str) -> Result<TuneEntry, TuneError> {
    let (file, exec) = TuneFile::load(text)?;
    let t = &file.training;
    let training_runs = (0..t.n_runs()).filter(|&id| t.run_info(id).controller == file.controller).count() as u64;
    // the validation study pairs the start and the tuned controller on each draw
    let validation = Study::load(&file.best_study_text(&file.start, None)?, exec.as_ref())?;
    Ok(TuneEntry {
        name: name.into(),
        description: t.section.description.clone(),
        controller: file.controller_name().into(),
        budget: file.spec.search.budget,
        training_runs,
        validation_draws: validation.n_runs() / validation.controllers.len() as u64,
        robust: file.robust.as_ref().map(|r| RobustEntry { rounds: r.rounds, budget: r.budget }),
        run_time: run_time(text).map(str::to_string),
    })
}

/// The text after `# Run time:` in a study file, if it has that comment line.
pub fn run_time(text: &str) -> Option<&str> {
    text.lines().find_map(|l| l.strip_prefix("# Run time:")).map(str::trim)
}
