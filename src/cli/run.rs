//! `detumble run <study> --out <dir> [--threads N] [--shard K/N] [--dry-run]`.
//!
//! Tells on stderr: chunks set aside when the folder was opened; progress (a bar on a
//! terminal, else a plain line every `--progress-secs`, the first ones sooner); always a
//! final line.
//!
//! Exit codes: 0 = every run of the shard ok; 1 = I/O or internal error;
//! 2 = invalid study file or arguments (nothing written); 3 = finished, but some
//! run of the shard (this call's or an earlier one's) has a status other than ok, an
//! `infeasible` one included (the final line counts those apart);
//! 4 = the output folder belongs to another study or is not a results folder, or another
//! `run` is writing runs of this shard (the message names its PID).

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};

use crate::number::{num, quantity};
use crate::study::runner::{DEFAULT_FLUSH_INTERVAL, RunOptions, run_in_folder};
use crate::study::store::{ResultsFolder, Shard};
use crate::study::{EXIT_OK, EXIT_RUNS_FAILED, Executor, StudyError, load_study, load_study_with};

/// Arguments of `run`.
#[derive(clap::Args, Debug, Clone)]
#[command(
    override_usage = "detumble run <STUDY> --out <OUT> [OPTIONS]\n       detumble run <STUDY> --dry-run [OPTIONS]"
)]
pub struct RunArgs {
    /// Study: a TOML file, `-` (standard input), or the name of a shipped study (`detumble
    /// studies` lists them).
    pub study: PathBuf,
    /// Results folder (required, except with --dry-run): created, or resumed when it already
    /// holds this study's results.
    #[arg(long, required_unless_present = "dry_run")]
    pub out: Option<PathBuf>,
    /// Worker threads (default: number of CPUs; at most 4 × the number of CPUs, more is
    /// capped with a warning).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Take only the runs with run_id ≡ K (mod N), 0 ≤ K < N.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<String>,
    /// Check the study and print its design table (TSV) without running anything.
    #[arg(long)]
    pub dry_run: bool,
    /// Rows per Parquet chunk at most (1 ..= 1048576).
    #[arg(long, default_value_t = 2048)]
    pub chunk_rows: usize,
    /// Longest time in seconds a finished run waits to be written: a chunk is written when
    /// it has --chunk-rows rows, when its first row came this long ago, or when it holds a
    /// run that took this long; a kill loses at most this much of finished work.
    #[arg(long, default_value_t = DEFAULT_FLUSH_INTERVAL.as_secs_f64())]
    pub flush_secs: f64,
    /// Seconds between progress lines when stderr is not a terminal (a log file); the first lines
    /// come sooner (after 1, 2, 4, … s).
    #[arg(long, default_value_t = 10.0)]
    pub progress_secs: f64,
    #[command(flatten)]
    pub json: super::JsonArg,
}

/// Run the command with the executor chosen by `plant.kind` ([`crate::study::executor_for`]);
/// errors are printed here and mapped to the exit codes above.
pub fn run(args: &RunArgs) -> anyhow::Result<ExitCode> {
    run_with(args, None)
}

/// [`run`] with a given executor (`None`: chosen by `plant.kind`).
pub fn run_with(args: &RunArgs, exec: Option<&dyn Executor>) -> anyhow::Result<ExitCode> {
    Ok(super::exit_code(inner(args, exec)))
}

/// Most rows of a chunk (the writer holds them until the chunk is written).
const MAX_CHUNK_ROWS: usize = 1 << 20;

fn inner(args: &RunArgs, given: Option<&dyn Executor>) -> Result<u8, StudyError> {
    let shard = match &args.shard {
        Some(s) => Shard::parse(s)?,
        None => Shard::ALL,
    };
    if !(1..=MAX_CHUNK_ROWS).contains(&args.chunk_rows) {
        let reason = format!("must be in 1..={MAX_CHUNK_ROWS} (got {})", args.chunk_rows);
        return Err(StudyError::Arg { arg: "--chunk-rows".into(), reason });
    }
    for (arg, secs) in [("--flush-secs", args.flush_secs), ("--progress-secs", args.progress_secs)] {
        if !(secs > 0.0 && secs < 1e9) {
            return Err(StudyError::Arg { arg: arg.into(), reason: format!("must be > 0 s and < 1e9 s, got {secs}") });
        }
    }
    let threads = super::threads_arg(args.threads)?;
    let (study, chosen) = match given {
        Some(e) => (load_study_with(&args.study, e)?, None),
        None => load_study(&args.study).map(|(s, e)| (s, Some(e)))?,
    };
    let exec: &dyn Executor = match (&chosen, given) {
        (Some(e), _) => e.as_ref(),
        (None, Some(e)) => e,
        (None, None) => unreachable!("one executor is set"),
    };
    if args.dry_run {
        super::validate::print_design(&study, shard, None)?;
        return Ok(EXIT_OK);
    }
    let out = args.out.as_ref().expect("clap requires --out without --dry-run");
    let bar = ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} runs · {rate} runs/s · ETA {eta}")
            .expect("valid template")
            .with_key("rate", |s: &ProgressState, w: &mut dyn std::fmt::Write| {
                let _ = write!(w, "{}", num(s.per_sec()));
            })
            .progress_chars("=> "),
    );
    let opts = RunOptions {
        threads,
        shard,
        chunk_rows: args.chunk_rows,
        flush_interval: Duration::from_secs_f64(args.flush_secs),
        progress: Some(bar.clone()),
    };
    let (folder, state) = ResultsFolder::open(out, &study, shard)?;
    for s in &state.set_aside {
        eprintln!(
            "set aside {} → {}: {}; its runs are run again",
            s.chunk.path.display(),
            s.moved_to.display(),
            s.chunk.fault
        );
    }
    let r = std::thread::scope(|scope| {
        let (stop, stopped) = mpsc::channel::<()>();
        if !std::io::stderr().is_terminal() {
            let every = Duration::from_secs_f64(args.progress_secs);
            let start = (0..state.done.len() as u64).filter(|&id| shard.contains(id) && state.done[id as usize]);
            let start = start.count() as u64;
            scope.spawn(move || print_progress_lines(&bar, start, every, &stopped, "runs"));
        }
        let r = run_in_folder(&study, exec, folder, state, &opts);
        drop(stop);
        r
    })?;
    let secs = r.elapsed.as_secs_f64();
    let infeasible = study.infeasible_runs(|id| shard.contains(id));
    let line = format!(
        "{}: shard {}/{}: {} runs, {} already done, {} run in {} ({} runs/s), {} not ok ({} infeasible){} → {}",
        study.section.name,
        shard.k,
        shard.n,
        r.runs_in_shard,
        r.already_done,
        r.executed,
        quantity(secs, "s"),
        num(r.executed as f64 / secs.max(1e-9)),
        r.failed,
        infeasible,
        if r.set_aside > 0 { format!(", {} chunk(s) set aside", r.set_aside) } else { String::new() },
        out.display()
    );
    args.json.final_line(&line, || {
        serde_json::json!({
            "study": study.section.name,
            "shard": format!("{}/{}", shard.k, shard.n),
            "runs_in_shard": r.runs_in_shard,
            "already_done": r.already_done,
            "executed": r.executed,
            "elapsed_s": secs,
            "not_ok": r.failed,
            "infeasible": infeasible,
            "chunks_set_aside": r.set_aside,
            "out": out.to_string_lossy(),
        })
    });
    Ok(if r.failed > 0 { EXIT_RUNS_FAILED } else { EXIT_OK })
}

/// A plain progress line (`unit` done/total, per second since `start` were done, ETA, and
/// the bar's message if any) until `stop` closes: the first after 1 s, then at doubling
/// intervals up to `every`, so that a short job's log shows its rate too.
pub fn print_progress_lines(bar: &ProgressBar, start: u64, every: Duration, stop: &mpsc::Receiver<()>, unit: &str) {
    let t0 = Instant::now();
    let mut wait = every.min(Duration::from_secs(1));
    while let Err(mpsc::RecvTimeoutError::Timeout) = stop.recv_timeout(wait) {
        wait = (wait * 2).min(every);
        let (done, total) = (bar.position(), bar.length().unwrap_or(0));
        let rate = (done - start.min(done)) as f64 / t0.elapsed().as_secs_f64();
        let eta = if rate > 0.0 { quantity(total.saturating_sub(done) as f64 / rate, "s") } else { "?".into() };
        let message = bar.message();
        let message = if message.is_empty() { message } else { format!(", {message}") };
        eprintln!("progress: {done}/{total} {unit}, {} {unit}/s, ETA {eta}{message}", num(rate));
    }
}
