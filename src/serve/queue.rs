//! The queue: a journal beside the results folders, one record per job.
//!
//! Layout under the server's root `DIR`:
//! - `DIR/queue/<id>.toml`: the submitted study or tune file, as sent;
//! - `DIR/queue/<id>.json`: the job's record ([`Job`]), rewritten atomically at every change
//!   of state; writing it is what commits a submission (a `.toml` without its `.json` is a
//!   submission cut short, removed at the next start);
//! - `DIR/queue/<id>.log`: what the job's commands said on stderr;
//! - `DIR/jobs/<id>/`: the job's folder, as `detumble run` or `detumble tune` writes it.
//!
//! Ids are a sequence (`000001`, `000002`, …); jobs run in id order, that is in
//! submission order. A job found `running` at start was cut short by a kill: it is queued
//! again at its place, and its command resumes its folder where it stopped. A record
//! whose `id` is not the id of its file name (the rule of ids in requests,
//! [`parse_job_id`]) is skipped, said in the log, and left as it is: its id would name
//! the job's paths.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use super::ServeError;
use crate::atomic_write::{self, Durability};

/// What a job runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// `detumble run` of a study file, then `summarize` and `report` of its folder.
    Run,
    /// `detumble tune` of a tune file, then `report` of its folder.
    Tune,
}

/// Where a job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum State {
    /// Waiting for a worker.
    Queued,
    /// Its commands run.
    Running,
    /// Its commands ended (exit 0, or 3: finished with runs not ok / no feasible candidate).
    Done,
    /// A command failed (its exit code and last words in `message`).
    Failed,
    /// Cancelled by a user before it ended.
    Cancelled,
}

impl Kind {
    /// Its name in the API: `run` or `tune`.
    pub fn word(self) -> &'static str {
        match self {
            Kind::Run => "run",
            Kind::Tune => "tune",
        }
    }
}

impl State {
    /// Its name in the API: `queued`, `running`, …
    pub fn word(self) -> &'static str {
        match self {
            State::Queued => "queued",
            State::Running => "running",
            State::Done => "done",
            State::Failed => "failed",
            State::Cancelled => "cancelled",
        }
    }

    /// Whether the job has ended.
    pub fn is_final(self) -> bool {
        matches!(self, State::Done | State::Failed | State::Cancelled)
    }
}

/// A job's record: `DIR/queue/<id>.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Job {
    /// Its id: the submission's rank, six digits or more.
    pub id: String,
    /// What it runs.
    pub kind: Kind,
    /// The study's `[study] name`.
    pub name: String,
    /// Where it is.
    pub state: State,
    /// When it was submitted (Unix time, s).
    pub submitted_unix_s: f64,
    /// When its commands last started (Unix time, s).
    pub started_unix_s: Option<f64>,
    /// When it ended (Unix time, s).
    pub finished_unix_s: Option<f64>,
    /// How many times it was started: more than 1 after a restart of the server resumed it.
    pub starts: u32,
    /// Exit code of its main command (`run` or `tune`), once ended.
    pub exit_code: Option<i32>,
    /// How it ended, in a line (the command's last line on stderr, or why it failed).
    pub message: Option<String>,
    /// A cancel was asked for while it ran.
    #[serde(default)]
    pub cancel_requested: bool,
}

impl Job {
    /// Its sequence number (the number its id writes).
    pub fn seq(&self) -> u64 {
        parse_job_id(&self.id).expect("a job's own id is an id")
    }
}

/// Seconds since the Unix epoch.
pub fn now_unix_s() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// The job id of a sequence number.
pub fn job_id(seq: u64) -> String {
    format!("{seq:06}")
}

/// The sequence number of a job id given by a user (`None`: not an id, e.g. `..`).
pub fn parse_job_id(id: &str) -> Option<u64> {
    (id.len() >= 6 && id.len() <= 12 && id.bytes().all(|b| b.is_ascii_digit())).then(|| id.parse().ok()).flatten()
}

/// Why a cancel was refused.
#[derive(Debug, PartialEq)]
pub enum CancelRefused {
    /// No such job.
    Unknown,
    /// The job had already ended, in this state.
    Ended(State),
}

/// The journal and the queue it holds.
#[derive(Debug)]
pub struct Queue {
    root: PathBuf,
    jobs: Mutex<BTreeMap<u64, Job>>,
    /// Signalled when a job is queued or the server stops.
    changed: Condvar,
}

impl Queue {
    /// Open (or create) the journal under `root`: read every record, queue again the jobs
    /// a kill left `running`, remove submissions cut short, skip (and say) a record whose
    /// id is not its file's.
    pub fn open(root: &Path) -> Result<Queue, ServeError> {
        let dir = root.join("queue");
        fs::create_dir_all(&dir).map_err(|e| ServeError::io(&dir, e))?;
        fs::create_dir_all(root.join("jobs")).map_err(|e| ServeError::io(root.join("jobs"), e))?;
        let mut jobs = BTreeMap::new();
        let (mut inputs, mut skipped) = (Vec::new(), Vec::new());
        for entry in fs::read_dir(&dir).map_err(|e| ServeError::io(&dir, e))? {
            let path = entry.map_err(|e| ServeError::io(&dir, e))?.path();
            let (Some(stem), Some(ext)) = (path.file_stem().and_then(|s| s.to_str()), path.extension()) else {
                continue;
            };
            let Some(seq) = parse_job_id(stem) else { continue };
            if ext == "toml" {
                inputs.push((seq, path.clone()));
            } else if ext == "json" {
                let text = fs::read_to_string(&path).map_err(|e| ServeError::io(&path, e))?;
                let mut job: Job = serde_json::from_str(&text)
                    .map_err(|e| ServeError::Journal { path: path.clone(), reason: e.to_string() })?;
                // the file name passed `parse_job_id`: so does an id equal to it
                if job.id != stem {
                    super::say(&format!(
                        "detumble serve: {}: skipped: its id {:?} is not the id of its file name",
                        path.display(),
                        job.id
                    ));
                    skipped.push(seq);
                    continue;
                }
                if job.state == State::Running {
                    job.state = State::Queued;
                }
                jobs.insert(seq, job);
            }
        }
        for (seq, path) in inputs {
            if !jobs.contains_key(&seq) && !skipped.contains(&seq) {
                fs::remove_file(&path).map_err(|e| ServeError::io(&path, e))?;
            }
        }
        Ok(Queue { root: root.to_path_buf(), jobs: Mutex::new(jobs), changed: Condvar::new() })
    }

    /// The server's root folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The submitted file of job `id`.
    pub fn input_path(&self, id: &str) -> PathBuf {
        self.root.join("queue").join(format!("{id}.toml"))
    }

    /// The log of job `id`.
    pub fn log_path(&self, id: &str) -> PathBuf {
        self.root.join("queue").join(format!("{id}.log"))
    }

    /// The folder job `id` writes.
    pub fn job_dir(&self, id: &str) -> PathBuf {
        self.root.join("jobs").join(id)
    }

    fn lock(&self) -> MutexGuard<'_, BTreeMap<u64, Job>> {
        self.jobs.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn record(&self, job: &Job) -> Result<(), ServeError> {
        let path = self.root.join("queue").join(format!("{}.json", job.id));
        let text = serde_json::to_string_pretty(job).expect("a job serializes");
        atomic_write::write_with(&path, Durability::Durable, |f| std::io::Write::write_all(f, text.as_bytes()))
            .map_err(|e| ServeError::io(&path, e))
    }

    /// Queue a validated job: its file, then its record (the commit).
    pub fn submit(&self, kind: Kind, name: &str, text: &str) -> Result<Job, ServeError> {
        let mut jobs = self.lock();
        let seq = jobs.keys().next_back().map_or(1, |s| s + 1);
        let id = job_id(seq);
        let input = self.input_path(&id);
        atomic_write::write_file(&input, text.as_bytes()).map_err(|e| ServeError::io(&input, e))?;
        let job = Job {
            id,
            kind,
            name: name.to_string(),
            state: State::Queued,
            submitted_unix_s: now_unix_s(),
            started_unix_s: None,
            finished_unix_s: None,
            starts: 0,
            exit_code: None,
            message: None,
            cancel_requested: false,
        };
        self.record(&job)?;
        jobs.insert(seq, job.clone());
        self.changed.notify_all();
        Ok(job)
    }

    /// Every job, in id order.
    pub fn list(&self) -> Vec<Job> {
        self.lock().values().cloned().collect()
    }

    /// Job `seq`.
    pub fn get(&self, seq: u64) -> Option<Job> {
        self.lock().get(&seq).cloned()
    }

    /// Change job `seq` of `jobs` (the locked map) with `f` and record it.
    fn update(&self, jobs: &mut BTreeMap<u64, Job>, seq: u64, f: impl FnOnce(&mut Job)) -> Result<Job, ServeError> {
        let job = jobs.get_mut(&seq).expect("a job of the queue");
        f(job);
        let job = job.clone();
        self.record(&job)?;
        Ok(job)
    }

    /// Wait for the first queued job, mark it running and return it; `None` once `stop`
    /// says so.
    pub fn take_next(&self, stop: &dyn Fn() -> bool) -> Result<Option<(u64, Job)>, ServeError> {
        let mut jobs = self.lock();
        loop {
            if stop() {
                return Ok(None);
            }
            if let Some((&seq, _)) = jobs.iter().find(|(_, j)| j.state == State::Queued) {
                let job = self.update(&mut jobs, seq, |j| {
                    j.state = State::Running;
                    j.started_unix_s = Some(now_unix_s());
                    j.starts += 1;
                })?;
                return Ok(Some((seq, job)));
            }
            let wait = self.changed.wait_timeout(jobs, std::time::Duration::from_millis(500));
            jobs = wait.map_or_else(|p| p.into_inner().0, |(g, _)| g);
        }
    }

    /// Record how job `seq` ended.
    pub fn finish(&self, seq: u64, state: State, exit_code: Option<i32>, message: String) -> Result<Job, ServeError> {
        self.update(&mut self.lock(), seq, |j| {
            j.state = state;
            j.exit_code = exit_code;
            j.message = Some(message);
            j.finished_unix_s = Some(now_unix_s());
        })
    }

    /// Cancel job `seq`: a queued one at once; a running one is marked, and its worker
    /// stops its command.
    pub fn cancel(&self, seq: u64) -> Result<Result<Job, CancelRefused>, ServeError> {
        let mut jobs = self.lock();
        let Some(state) = jobs.get(&seq).map(|j| j.state) else { return Ok(Err(CancelRefused::Unknown)) };
        Ok(match state {
            State::Queued => Ok(self.update(&mut jobs, seq, |j| {
                j.state = State::Cancelled;
                j.message = Some("cancelled before it started".into());
                j.finished_unix_s = Some(now_unix_s());
            })?),
            State::Running => Ok(self.update(&mut jobs, seq, |j| j.cancel_requested = true)?),
            ended => Err(CancelRefused::Ended(ended)),
        })
    }

    /// Whether a cancel of job `seq` was asked for.
    pub fn cancel_requested(&self, seq: u64) -> bool {
        self.lock().get(&seq).is_some_and(|j| j.cancel_requested)
    }

    /// Wake the workers waiting for a job (the server stops).
    pub fn wake_all(&self) {
        self.changed.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn job_ids_are_digits_only() {
        assert_eq!(parse_job_id("000012"), Some(12));
        assert_eq!(parse_job_id(&job_id(1234567)), Some(1234567));
        for bad in ["..", "../000001", "00001", "0000a1", "000001/..", "", "%2e%2e", "0000000000001"] {
            assert_eq!(parse_job_id(bad), None, "{bad}");
        }
    }

    #[test]
    fn a_reopened_journal_keeps_the_queue_and_requeues_the_running_job() {
        let root = std::env::temp_dir().join(format!("detumble-queue-{}", std::process::id()));
        let _ = fs::remove_dir_all(&root);
        let q = Queue::open(&root).unwrap();
        let a = q.submit(Kind::Run, "a", "x = 1\n").unwrap();
        let b = q.submit(Kind::Tune, "b", "y = 2\n").unwrap();
        let c = q.submit(Kind::Run, "c", "z = 3\n").unwrap();
        assert_eq!((a.id.as_str(), b.id.as_str(), c.id.as_str()), ("000001", "000002", "000003"));
        let (seq, first) = q.take_next(&|| false).unwrap().unwrap();
        assert_eq!((seq, first.state, first.starts), (1, State::Running, 1));
        assert_eq!(q.cancel(3).unwrap().unwrap().state, State::Cancelled);
        assert_eq!(q.cancel(3).unwrap(), Err(CancelRefused::Ended(State::Cancelled)));
        // a submission cut short between its file and its record
        fs::write(root.join("queue/000004.toml"), "w = 4\n").unwrap();
        drop(q);
        let q = Queue::open(&root).unwrap();
        let states: Vec<(String, State)> = q.list().into_iter().map(|j| (j.id, j.state)).collect();
        let want = [("000001", State::Queued), ("000002", State::Queued), ("000003", State::Cancelled)];
        assert_eq!(states, want.map(|(i, s)| (i.to_string(), s)));
        assert!(!root.join("queue/000004.toml").exists());
        assert_eq!(fs::read_to_string(q.input_path("000002")).unwrap(), "y = 2\n");
        let (seq, again) = q.take_next(&|| false).unwrap().unwrap();
        assert_eq!((seq, again.starts), (1, 2), "the killed job runs first again, a second start");
        fs::remove_dir_all(&root).unwrap();
    }
}
