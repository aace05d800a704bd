//! `detumble worst-case <study> --controller NAME (--metric M | --require EXPR) [--budget N]
//! [--seed S] --out DIR [--threads N]`: search the box of a study's scenario factors for the
//! scenario where one controller does worst (docs/worst-case.md; the search and the outputs
//! are [`crate::tune::worst_case`]'s). Rerun with the same command, a killed search resumes
//! from its `history.parquet`.
//!
//! Tells on stderr: plain progress lines as `run` has them (evaluations done/budget, rate,
//! ETA, worst so far: the first after 1 s, then at doubling intervals up to
//! `--progress-secs`), and a final line with the worst case, which found it (the search or
//! the equal-budget Sobol sample), and both one's worst.
//!
//! Exit codes: 0 = done (a violated requirement is a finding, in `worst_case.json`); 1 =
//! I/O or internal error; 2 = invalid study or arguments (the message names the key or the
//! argument; nothing written); 4 = the history in `--out` belongs to another search.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget};

use super::run::print_progress_lines;
use crate::number::{num, quantity};
use crate::study::StudyError;
use crate::study::builtin::study_text;
use crate::study::{EXIT_OK, load_study_text};
use crate::tune::TuneError;
use crate::tune::search::HistoryRow;
use crate::tune::worst_case::{Goal, WorstCase, WorstCaseReport, run_worst_case};

/// Arguments of `worst-case`.
#[derive(clap::Args, Debug, Clone)]
pub struct WorstCaseArgs {
    /// Study file (`-`: standard input; or the name of a shipped study) whose scenario factors span the box.
    pub study: PathBuf,
    /// The controller whose worst case is searched.
    #[arg(long)]
    pub controller: String,
    /// Metric to maximise (a metric column of the study).
    #[arg(long, required_unless_present = "require", conflicts_with = "require")]
    pub metric: Option<String>,
    /// Requirement `metric<=bound` (e.g. `recovery_time_s<=10`): minimise its margin, stop
    /// at the first violation.
    #[arg(long)]
    pub require: Option<String>,
    /// Evaluations (scenarios) of the search, ≥ 1; each runs the study's replicates.
    #[arg(long, default_value_t = 200)]
    pub budget: u64,
    /// Seed of the search (start points, the swarm) and of the Sobol comparison.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder: created, or resumed when it holds this search's history.
    #[arg(long)]
    pub out: PathBuf,
    /// Worker threads (default: number of CPUs; at most 4 × the number of CPUs, more is
    /// capped with a warning).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Most seconds between progress lines (the first lines come sooner: after 1, 2, 4, … s).
    #[arg(long, default_value_t = 10.0)]
    pub progress_secs: f64,
    #[command(flatten)]
    pub json: super::JsonArg,
}

/// Run the command; errors are printed here and mapped to the exit codes above.
pub fn run(args: &WorstCaseArgs) -> anyhow::Result<ExitCode> {
    Ok(match inner(args) {
        Ok(code) => ExitCode::from(code),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    })
}

fn inner(args: &WorstCaseArgs) -> Result<u8, TuneError> {
    let threads = super::threads_arg(args.threads)?;
    if !(args.progress_secs > 0.0 && args.progress_secs < 1e9) {
        let reason = format!("must be > 0 s and < 1e9 s, got {}", args.progress_secs);
        return Err(StudyError::Arg { arg: "--progress-secs".into(), reason }.into());
    }
    let goal = match (&args.metric, &args.require) {
        (Some(m), _) => Goal::Metric(m.clone()),
        (None, Some(r)) => Goal::requirement(r)?,
        (None, None) => unreachable!("clap requires --metric or --require"),
    };
    let (study, exec) = load_study_text(&study_text(&args.study)?)?;
    let problem = WorstCase::new(study, &args.controller, goal, args.budget, args.seed)?;
    let t0 = Instant::now();
    let bar = ProgressBar::with_draw_target(Some(args.budget), ProgressDrawTarget::hidden());
    let mut progress = |rows: &[HistoryRow]| {
        bar.set_position(rows.len() as u64);
        bar.set_message(worst_text(&problem, rows));
    };
    let report = std::thread::scope(|scope| {
        let (stop, stopped) = mpsc::channel::<()>();
        let (lines, every) = (bar.clone(), Duration::from_secs_f64(args.progress_secs));
        scope.spawn(move || print_progress_lines(&lines, 0, every, &stopped, "evaluations"));
        let report = run_worst_case(&problem, exec.as_ref(), &args.out, threads, &mut progress);
        drop(stop);
        report
    })?;
    let elapsed = t0.elapsed();
    args.json
        .final_line(&final_line(&problem, &report, elapsed, args), || final_json(&problem, &report, elapsed, args));
    Ok(EXIT_OK)
}

/// `worst <metric> = … at evaluation i`, or that none was scored.
fn worst_text(problem: &WorstCase, rows: &[HistoryRow]) -> String {
    match problem.worst(rows) {
        Some(i) => row_text(problem, &rows[i]),
        None => "no scenario scored".into(),
    }
}

/// `worst <metric> = … at evaluation i`, or how it breaks the controller.
fn row_text(problem: &WorstCase, r: &HistoryRow) -> String {
    let what = match problem.value(&r.evaluation) {
        Some(v) if !problem.breaks(&r.evaluation) => format!("worst {} = {}", problem.goal.metric(), num(v)),
        Some(v) => format!("BREAKS {}: {} = {}", problem.controller_name(), problem.goal.metric(), num(v)),
        None => {
            format!("BREAKS {}: {}", problem.controller_name(), r.evaluation.status.reason().unwrap_or("runs failed"))
        }
    };
    format!("{what} at evaluation {}", r.index)
}

/// A history row as JSON: its evaluation, the goal's value (null if unscored), whether it
/// breaks the controller and why.
fn row_json(problem: &WorstCase, r: &HistoryRow) -> serde_json::Value {
    serde_json::json!({
        "evaluation": r.index,
        "value": problem.value(&r.evaluation),
        "breaks": problem.breaks(&r.evaluation),
        "reason": r.evaluation.status.reason(),
    })
}

/// The worst row of `rows` as JSON ([`row_json`]), null if none was scored.
fn worst_json(problem: &WorstCase, rows: &[HistoryRow]) -> serde_json::Value {
    problem.worst(rows).map_or(serde_json::Value::Null, |i| row_json(problem, &rows[i]))
}

/// The final line's content as JSON: the worst case and which found it, the search's and
/// the Sobol sample's worst.
fn final_json(
    problem: &WorstCase,
    report: &WorstCaseReport,
    elapsed: Duration,
    args: &WorstCaseArgs,
) -> serde_json::Value {
    let o = &report.outcome;
    let worst = problem.overall_worst(report).map(|(by, r)| {
        let mut v = row_json(problem, r);
        v["found_by"] = by.as_str().into();
        v
    });
    serde_json::json!({
        "controller": problem.controller_name(),
        "metric": problem.goal.metric(),
        "worst": worst,
        "search": {
            "worst": worst_json(problem, &o.history),
            "evaluations": o.history.len(),
            "replayed": report.replayed,
            "elapsed_s": elapsed.as_secs_f64(),
            "stop": o.stop.to_string(),
        },
        "sobol": { "worst": worst_json(problem, &report.sobol) },
        "out": args.out.to_string_lossy(),
    })
}

fn final_line(problem: &WorstCase, report: &WorstCaseReport, elapsed: Duration, args: &WorstCaseArgs) -> String {
    let o = &report.outcome;
    let overall = match problem.overall_worst(report) {
        Some((by, r)) => format!("{}, found by the {} (worst.toml)", row_text(problem, r), by.as_str()),
        None => "no scenario scored".into(),
    };
    format!(
        "worst case of {}: {overall}; search: {} ({} evaluations, {} replayed, {}, {}); equal-budget Sobol sample: {} → {}",
        problem.controller_name(),
        worst_text(problem, &o.history),
        o.history.len(),
        report.replayed,
        quantity(elapsed.as_secs_f64(), "s"),
        o.stop,
        worst_text(problem, &report.sobol),
        args.out.display()
    )
}
