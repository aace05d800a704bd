//! The workers: each takes the first queued job, runs its commands as child processes of
//! this binary (`detumble run` / `tune`, then `summarize` and `report` of its folder), and
//! records how it ended.
//!
//! A job's commands are the ones a user would type, so its folder is exactly what they
//! write, and a job killed at any point resumes as they do: rerun on the same folder.
//! Each child gets `SIGKILL` when its worker thread dies (Linux's parent-death signal),
//! so that a killed server leaves no command writing a folder the restarted server resumes.

use std::ffi::OsString;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::live::Watch;
use super::queue::{Job, Kind, State};
use super::{ServeError, Server};

/// How the workers run their jobs.
#[derive(Debug, Clone)]
pub struct WorkerOptions {
    /// This binary.
    pub exe: std::path::PathBuf,
    /// `--threads` of each job's command.
    pub threads: usize,
    /// `--flush-secs` of a study's `run` (how old a finished run may get before it is
    /// written, and the partial summary sees it).
    pub flush_secs: f64,
}

/// How often a worker looks at its child (exit, cancel) and at the job's folder.
const POLL: Duration = Duration::from_millis(100);
/// Least time between two readings of the folder, and between two partial summaries.
const READ_EVERY: Duration = Duration::from_millis(500);
const SUMMARIZE_EVERY: Duration = Duration::from_secs(2);

/// Run jobs until `stop`.
pub fn work(server: &Server, opts: &WorkerOptions, stop: &AtomicBool) -> Result<(), ServeError> {
    while let Some((seq, job)) = server.queue.take_next(&|| stop.load(Ordering::Relaxed))? {
        let again = if job.starts > 1 { format!(" (start {}: resumes its folder)", job.starts) } else { String::new() };
        super::say(&format!("job {}: {} of \"{}\" started{again}", job.id, job.kind.word(), job.name));
        let (state, code, message) = run_job(server, seq, &job, opts)?;
        let ended = server.queue.finish(seq, state, code, message)?;
        server.set_live(seq, None);
        super::say(&format!("job {}: {}: {}", ended.id, ended.state.word(), ended.message.as_deref().unwrap_or("")));
    }
    Ok(())
}

/// One step of a job: a command line of this binary.
struct Step {
    name: &'static str,
    args: Vec<OsString>,
}

/// The commands of `job`, in order; the first one is its main command.
fn steps(server: &Server, job: &Job, opts: &WorkerOptions) -> Vec<Step> {
    let input = server.queue.input_path(&job.id).into_os_string();
    let dir = server.queue.job_dir(&job.id).into_os_string();
    let report_dir = server.queue.job_dir(&job.id).join("report").into_os_string();
    let threads = opts.threads.to_string().into();
    let main = match job.kind {
        Kind::Run => Step {
            name: "run",
            args: vec![
                "run".into(),
                input,
                "--out".into(),
                dir.clone(),
                "--threads".into(),
                threads,
                "--flush-secs".into(),
                opts.flush_secs.to_string().into(),
            ],
        },
        Kind::Tune => Step {
            name: "tune",
            args: vec!["tune".into(), input, "--out".into(), dir.clone(), "--threads".into(), threads],
        },
    };
    let report = Step { name: "report", args: vec!["report".into(), dir.clone(), "--out".into(), report_dir] };
    match job.kind {
        Kind::Run => vec![main, Step { name: "summarize", args: vec!["summarize".into(), dir] }, report],
        Kind::Tune => vec![main, report],
    }
}

/// Run the steps of job `seq`: (its final state, the main command's exit code, a line on
/// how it ended).
fn run_job(
    server: &Server,
    seq: u64,
    job: &Job,
    opts: &WorkerOptions,
) -> Result<(State, Option<i32>, String), ServeError> {
    let log_path = server.queue.log_path(&job.id);
    let mut log =
        OpenOptions::new().create(true).append(true).open(&log_path).map_err(|e| ServeError::io(&log_path, e))?;
    let dir = server.queue.job_dir(&job.id);
    let mut watch = Watch::new(job.kind);
    let (mut main_code, mut main_last) = (None, String::new());
    for (i, step) in steps(server, job, opts).into_iter().enumerate() {
        let _ =
            writeln!(log, "$ detumble {}", step.args.iter().map(|a| a.to_string_lossy()).collect::<Vec<_>>().join(" "));
        watch.live.step = step.name.into();
        let child = match spawn(&opts.exe, &step.args, &log) {
            Ok(c) => c,
            Err(e) => return Ok((State::Failed, main_code, format!("`{}` could not start: {e}", step.name))),
        };
        let Some(status) = wait(server, seq, child, &dir, &mut watch)? else {
            let _ = writeln!(log, "cancelled");
            return Ok((State::Cancelled, main_code, format!("cancelled during `{}`", step.name)));
        };
        let code = status.code();
        let last = last_line(&log_path);
        if i == 0 {
            (main_code, main_last) = (code, last.clone());
            // 0: done; 3: done, with runs not ok (a study) or no feasible candidate (a tune)
            if !matches!(code, Some(0) | Some(3)) {
                let how = code.map_or_else(|| format!("killed by {status}"), |c| format!("exit {c}"));
                return Ok((State::Failed, code, format!("`{}` failed ({how}): {last}", step.name)));
            }
            watch.refresh(&dir, true);
            server.set_live(seq, Some(watch.live.clone()));
        } else if !matches!(code, Some(0) | Some(3)) {
            return Ok((State::Done, main_code, format!("done, but `{}` failed: {last}", step.name)));
        }
    }
    Ok((State::Done, main_code, main_last))
}

/// Start `exe args` with stdout and stderr to `log`; it gets SIGKILL if this thread dies.
fn spawn(exe: &Path, args: &[OsString], log: &File) -> std::io::Result<Child> {
    let parent = std::process::id();
    let mut cmd = Command::new(exe);
    cmd.args(args).stdin(Stdio::null()).stdout(log.try_clone()?).stderr(log.try_clone()?);
    // SAFETY: between fork and exec the closure calls only async-signal-safe functions
    // (prctl, getppid) and allocates nothing.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL, 0, 0, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // the server died before the signal was set: do not start
            if libc::getppid() as u32 != parent {
                return Err(std::io::Error::other("the server exited"));
            }
            Ok(())
        });
    }
    cmd.spawn()
}

/// Wait for `child`, keeping the job's live state; `None`: the job was cancelled (the
/// child killed).
fn wait(
    server: &Server,
    seq: u64,
    mut child: Child,
    dir: &Path,
    watch: &mut Watch,
) -> Result<Option<ExitStatus>, ServeError> {
    let (mut read_at, mut summarized_at): (Option<Instant>, _) = (None, Instant::now());
    loop {
        if let Some(status) = child.try_wait().map_err(|e| ServeError::io(dir, e))? {
            return Ok(Some(status));
        }
        if server.queue.cancel_requested(seq) {
            let _ = child.kill();
            let _ = child.wait();
            return Ok(None);
        }
        if read_at.is_none_or(|t| t.elapsed() >= READ_EVERY) {
            let summarize = summarized_at.elapsed() >= SUMMARIZE_EVERY;
            watch.refresh(dir, summarize);
            if summarize {
                summarized_at = Instant::now();
            }
            server.set_live(seq, Some(watch.live.clone()));
            read_at = Some(Instant::now());
        }
        std::thread::sleep(POLL);
    }
}

/// The last non-empty line of the end of a log.
fn last_line(path: &Path) -> String {
    tail(path).lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("").to_string()
}

/// The last 64 KiB of a file, as text.
pub fn tail(path: &Path) -> String {
    let Ok(mut f) = File::open(path) else { return String::new() };
    let len = f.metadata().map_or(0, |m| m.len());
    let _ = f.seek(SeekFrom::Start(len.saturating_sub(64 * 1024)));
    let mut bytes = Vec::new();
    let _ = f.read_to_end(&mut bytes);
    String::from_utf8_lossy(&bytes).into_owned()
}
