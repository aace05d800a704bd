//! `detumble tune <tune.toml> --out <dir> [--threads N] [--progress-secs S]`: tune a
//! controller's gains or weights on a tune file's training set, then compare the best
//! with the start on its validation set (docs/tune-file.md; the outputs are listed in
//! [`crate::tune::run`]). Rerun with the same command, a killed tune resumes from its
//! `history.parquet` and repeats no evaluation.
//!
//! Besides the outputs of [`crate::tune::run`], it draws `convergence.{png,svg}`: the
//! objective of every feasible evaluation and the best so far, against the evaluation index.
//!
//! Tells on stderr: progress (evaluations done/budget, best so far, ETA): a bar on a
//! terminal, else a plain line at most every `--progress-secs`; always a final line.
//!
//! Exit codes: 0 = done, a feasible best found and validated; 1 = I/O or internal error;
//! 2 = invalid tune file or arguments (the message names the key; nothing written);
//! 3 = done, but no candidate was feasible (no best.toml); 4 = the history in `--out`
//! belongs to another tune, its `validation/` is not a results folder, or another `tune`
//! is writing `--out` (nothing rewritten).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::number::{num, quantity};
use crate::report::summary_plots::plot_lines;
use crate::study::builtin::study_text;
use crate::study::{EXIT_OK, EXIT_RUNS_FAILED, StudyError};
use crate::tune::TuneError;
use crate::tune::file::TuneFile;
use crate::tune::robust::{Progress, Round};
use crate::tune::run::{TuneReport, run_tune};
use crate::tune::search::{HistoryRow, TuneOutcome, best_feasible};

/// Arguments of `tune`.
#[derive(clap::Args, Debug, Clone)]
pub struct TuneArgs {
    /// Tune file: a study file plus `[tune]`, `-` (standard input), or the name of a shipped one.
    pub tune: PathBuf,
    /// Output folder: created, or resumed when it holds this tune's history.
    #[arg(long)]
    pub out: PathBuf,
    /// Worker threads (default: number of CPUs; at most 4 × the number of CPUs, more is
    /// capped with a warning).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Least seconds between progress lines when stderr is not a terminal (a log file).
    #[arg(long, default_value_t = 10.0)]
    pub progress_secs: f64,
    #[command(flatten)]
    pub json: super::JsonArg,
}

/// Run the command; errors are printed here and mapped to the exit codes above.
pub fn run(args: &TuneArgs) -> anyhow::Result<ExitCode> {
    Ok(match inner(args) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    })
}

fn inner(args: &TuneArgs) -> Result<u8, TuneError> {
    let threads = super::threads_arg(args.threads)?;
    if !(args.progress_secs > 0.0 && args.progress_secs < 1e9) {
        let reason = format!("must be > 0 s and < 1e9 s, got {}", args.progress_secs);
        return Err(StudyError::Arg { arg: "--progress-secs".into(), reason }.into());
    }
    let (file, exec) = TuneFile::load(&study_text(&args.tune)?)?;
    let budget = file.spec.search.budget;
    let t0 = Instant::now();
    let bar = ProgressBar::with_draw_target(Some(budget), ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} evaluations · {msg} · ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let terminal = std::io::stderr().is_terminal();
    let every = Duration::from_secs_f64(args.progress_secs);
    let mut lines = ProgressLines { every, last: Instant::now(), first: None };
    let robust = file.robust.is_some();
    let mut progress = |p: Progress| match p {
        Progress::Evaluations { round, rows } => {
            write_progress(&file, round, rows, &args.out);
            let head = if robust { format!("round {round}: ") } else { String::new() };
            bar.set_position(rows.len() as u64);
            bar.set_message(format!("{head}{}", best_text(&file, rows)));
            if !terminal && let Some(eta) = lines.due(rows.len(), budget) {
                eprintln!("progress: {head}{}, ETA {eta}", status_line(&file, rows, budget));
            }
        }
        Progress::Round(r) => {
            bar.suspend(|| eprintln!("{}", round_line(r)));
            lines.first = None;
        }
    };
    let report = run_tune(&file, exec.as_ref(), &args.out, threads, &mut progress);
    bar.finish_and_clear();
    let report = report?;
    plot_convergence(&file, &report.outcome, &args.out)?;
    let elapsed = t0.elapsed();
    args.json.final_line(&final_line(&file, &report, elapsed, args), || final_json(&file, &report, elapsed, args));
    Ok(if report.validation.is_some() { EXIT_OK } else { EXIT_RUNS_FAILED })
}

/// `progress.json` in the tune's folder, after each batch: `round` (a robust tune's round,
/// else null), `evaluations` of `budget`, and `best_so_far`, `[evaluation, J]` at each
/// improvement of the best feasible J (what `detumble serve`'s page draws). A hint for
/// onlookers, rewritten atomically; a failure to write it does not stop the tune.
fn write_progress(file: &TuneFile, round: u32, rows: &[HistoryRow], out: &Path) {
    let objective = &file.spec.objective;
    let mut best = f64::INFINITY;
    let mut steps = Vec::new();
    for r in rows.iter().filter(|r| objective.feasible(&r.evaluation)) {
        if r.cost < best {
            best = r.cost;
            steps.push(serde_json::json!([r.index, r.cost]));
        }
    }
    let p = serde_json::json!({
        "round": file.robust.as_ref().map(|_| round),
        "evaluations": rows.len(),
        "budget": file.spec.search.budget,
        "best_so_far": steps,
    });
    let _ =
        crate::atomic_write::write_with(&out.join("progress.json"), crate::atomic_write::Durability::KillSafe, |f| {
            std::io::Write::write_all(f, p.to_string().as_bytes())
        });
}

/// `n/budget evaluations, best J = … at evaluation i`.
fn status_line(file: &TuneFile, rows: &[HistoryRow], budget: u64) -> String {
    format!("{}/{budget} evaluations, {}", rows.len(), best_text(file, rows))
}

/// `best J = … at evaluation i`, or that there is none yet.
fn best_text(file: &TuneFile, rows: &[HistoryRow]) -> String {
    let best = best_feasible(rows, &file.spec.objective).map(|i| &rows[i]);
    best.map_or("no feasible candidate yet".into(), |r| format!("best J = {} at evaluation {}", num(r.cost), r.index))
}

/// When the plain progress lines are due (at most every `every`), and the ETA they give:
/// the rate is measured from the first batch on (replayed evaluations are not counted).
struct ProgressLines {
    every: Duration,
    last: Instant,
    /// When the first batch was reported, and the evaluations done then.
    first: Option<(Instant, usize)>,
}

impl ProgressLines {
    /// The ETA text if a line is due with `done` of `budget` evaluations done.
    fn due(&mut self, done: usize, budget: u64) -> Option<String> {
        let &mut (t_first, n_first) = self.first.get_or_insert((Instant::now(), done));
        if self.last.elapsed() < self.every {
            return None;
        }
        self.last = Instant::now();
        let rate = (done - n_first) as f64 / t_first.elapsed().as_secs_f64();
        let left = (budget as usize).saturating_sub(done) as f64;
        Some(if rate > 0.0 { quantity(left / rate, "s") } else { "?".into() })
    }
}

/// `round r: best J = …; worst case … (set's worst …, gap …): added | converged | last`.
fn round_line(r: &Round) -> String {
    let best = r.tune.best_row().map_or("no feasible candidate".into(), |b| format!("best J = {}", num(b.cost)));
    let found = match (r.found, r.breaks) {
        (_, true) => "a scenario that breaks the controller".to_string(),
        (Some(v), false) => format!("worst case {v}"),
        (None, false) => "no scored scenario".to_string(),
    };
    let what = if r.added { "added to the set" } else { "not added" };
    format!(
        "round {}: {best} over the training set + {} worst case(s); {found} (set's worst {}, gap {}): {what}",
        r.round, r.scenarios, r.set_worst, r.gap
    )
}

fn final_line(file: &TuneFile, report: &TuneReport, elapsed: Duration, args: &TuneArgs) -> String {
    let o = &report.outcome;
    let head = format!(
        "tune of {}: {} ({} replayed) in {}, {}",
        file.controller_name(),
        status_line(file, &o.history, file.spec.search.budget),
        report.replayed,
        quantity(elapsed.as_secs_f64(), "s"),
        o.stop
    );
    let head = match &report.robust {
        Some(r) => format!("{head}; robust: {} round(s), {}", r.rounds.len(), r.stop),
        None => head,
    };
    let head = if report.revalidated {
        format!("{head}; re-validated: the best changed since validation/ was written, its validation replaced")
    } else {
        head
    };
    match &report.validation {
        Some(v) => format!(
            "{head}; validation: start J = {}, best J = {}, start − best = {} (95 % CI [{}, {}]), {} → {}",
            num(v.start.value),
            num(v.best.value),
            num(v.difference.value),
            num(v.difference.ci95.low),
            num(v.difference.ci95.high),
            if file.spec.objective.feasible(&v.best_check) {
                "the best keeps every constraint there"
            } else {
                "the best VIOLATES a constraint there (tune.json: validation.constraints)"
            },
            args.out.display()
        ),
        None => format!("{head}; no feasible candidate: nothing validated → {}", args.out.display()),
    }
}

/// The final line's content as JSON, named as in `tune.json`: the evaluations, the best's
/// index and training J (null if none was feasible), the stop, a robust tune's rounds, and
/// the validation (null if none).
fn final_json(file: &TuneFile, report: &TuneReport, elapsed: Duration, args: &TuneArgs) -> serde_json::Value {
    let o = &report.outcome;
    let best = best_feasible(&o.history, &file.spec.objective).map(|i| &o.history[i]);
    let validation = report.validation.as_ref().map(|v| {
        serde_json::json!({
            "start": v.start.value,
            "best": v.best.value,
            "start_minus_best": { "value": v.difference.value, "ci95": [v.difference.ci95.low, v.difference.ci95.high] },
            "best_feasible": file.spec.objective.feasible(&v.best_check),
        })
    });
    serde_json::json!({
        "controller": file.controller_name(),
        "evaluations": o.history.len(),
        "budget": file.spec.search.budget,
        "replayed": report.replayed,
        "elapsed_s": elapsed.as_secs_f64(),
        "stop": o.stop.to_string(),
        "best_index": best.map(|r| r.index),
        "best_j": best.map(|r| r.cost),
        "robust": report.robust.as_ref().map(|r| serde_json::json!({ "rounds": r.rounds.len(), "stop": r.stop.to_string() })),
        "revalidated": report.revalidated,
        "validation": validation,
        "out": args.out.to_string_lossy(),
    })
}

/// `convergence.{png,svg}`: cost of each feasible evaluation and the best so far, against
/// the evaluation index.
fn plot_convergence(file: &TuneFile, outcome: &TuneOutcome, out: &Path) -> Result<(), TuneError> {
    let objective = &file.spec.objective;
    let feasible: Vec<(f64, f64)> = outcome
        .history
        .iter()
        .filter(|r| objective.feasible(&r.evaluation))
        .map(|r| (r.index as f64, r.cost))
        .collect();
    let mut best = f64::INFINITY;
    let best_so_far: Vec<(f64, f64)> = feasible
        .iter()
        .map(|&(i, c)| {
            best = best.min(c);
            (i, best)
        })
        .collect();
    let series = vec![("objective".to_string(), feasible), ("best so far".to_string(), best_so_far)];
    let title = format!("tune of {}: feasible evaluations", file.controller_name());
    plot_lines(out, "convergence", &title, "evaluation", "objective J", &series)?;
    Ok(())
}
