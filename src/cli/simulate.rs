//! `detumble simulate`: one run per controller with its full time history; or the replay
//! of one run of a study (`--run-id N`, of a study file or of a results folder): its design
//! point ([`Study::resolved_doc`]), scenario seed and controller ([`Study::run_info`]), the
//! identity the engine gives the row, so its `metrics.json` equals the row's metrics.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;

use super::Failure;
use crate::config_error::ConfigError;
use crate::number::quantity;
use crate::report::figures::write_figures;
use crate::report::scenario::Scenario;
use crate::sim::config::RunConfig;
use crate::sim::engine::Ending;
use crate::sim::run::RunOutput;
use crate::sim::trace::Trace;
use crate::study::builtin::study_text;
use crate::study::spec::scenario_seed;
use crate::study::store::read_manifest;
use crate::study::{RunStatus, StudyError, load_study_text};

/// Arguments of `detumble simulate`.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// Study: a TOML file, `-` (standard input), the name of a shipped study (`detumble studies` lists them), or
    /// a results folder (its `study.toml`); its base point is run (a `[study]` table is
    /// ignored), or with `--run-id` one run of its design.
    pub study: String,
    /// Output folder: the figures (every controller overlaid, named after the paper figure
    /// they reproduce, indexed in `figures.md`); with several controllers, one sub-folder
    /// per controller for its time history and metrics.
    #[arg(long)]
    pub out: PathBuf,
    /// Run only this controller (with `--run-id`: this one instead of the run's).
    #[arg(long)]
    pub controller: Option<String>,
    /// Scenario seed of the random disturbances, on the base point.
    /// Default: the seed of the study's first scenario, from its `[study] seed` (0 if none).
    #[arg(long, conflicts_with = "run_id")]
    pub seed: Option<u64>,
    /// Replay run N of the study (a `run_id` of its results folder): its design point,
    /// scenario seed and controller; `metrics.json` then equals the row's metrics.
    #[arg(long, value_name = "N")]
    pub run_id: Option<u64>,
    /// Skip the PNG/SVG figures.
    #[arg(long)]
    pub no_figures: bool,
}

/// Run the command: bad input exits 2 before anything is written, a results folder whose
/// `study.toml` is not its study's exits 4, a failed write 1.
pub fn run(args: &SimulateArgs) -> Result<ExitCode, Failure> {
    let text = source_text(Path::new(&args.study))?;
    let bad_study = |e| Failure::input(anyhow::anyhow!("{}: {e}", args.study));
    let (cfg, seed, names) = match args.run_id {
        Some(run_id) => replayed_run(&text, run_id, args.controller.as_deref())?,
        None => {
            let cfg = RunConfig::from_toml_str(&text).map_err(bad_study)?;
            let seed = args.seed.unwrap_or_else(|| scenario_seed(master_seed(&text), 0));
            let names = match &args.controller {
                Some(c) => vec![known_controller(c, cfg.controllers.keys())?],
                None => cfg.controllers.keys().cloned().collect(),
            };
            (cfg, seed, names)
        }
    };
    let outputs = simulate_runs(&cfg, &names, seed).map_err(bad_study)?;
    write_study(&args.out, &cfg, &text, &outputs, args.no_figures).map_err(Failure::io)?;
    Ok(ExitCode::SUCCESS)
}

/// The study text of `spec`: a study file or a shipped study's name ([`study_text`]), or a
/// results folder's `study.toml`, checked against the `study_hash` of its manifest.
fn source_text(spec: &Path) -> Result<String, Failure> {
    if !spec.is_dir() {
        return Ok(study_text(spec)?);
    }
    let refuse = |reason: String| Failure::from(StudyError::Folder { path: spec.to_path_buf(), reason });
    if !spec.join("manifest.json").is_file() {
        return Err(refuse("not a results folder (no manifest.json), nor a study file".into()));
    }
    let hash = read_manifest(spec)?.get("study_hash").and_then(|h| h.as_str()).map(str::to_string);
    let text = study_text(&spec.join("study.toml"))?;
    let (study, _) = load_study_text(&text)?;
    match hash {
        Some(h) if h == study.hash => Ok(text),
        h => Err(refuse(format!(
            "its study.toml (hash {}) is not the study of its manifest (study_hash {}): it was edited",
            study.hash,
            h.as_deref().unwrap_or("missing")
        ))),
    }
}

/// Run `run_id` of the study `text` as the engine runs it: the resolved document of its
/// design point, its scenario seed, and its controller (or `controller`).
fn replayed_run(text: &str, run_id: u64, controller: Option<&str>) -> Result<(RunConfig, u64, Vec<String>), Failure> {
    let (study, _) = load_study_text(text)?;
    let n_runs = study.n_runs();
    if run_id >= n_runs {
        let reason = format!("run {run_id} is not a run of the study (its run ids are 0 to {})", n_runs - 1);
        return Err(StudyError::Arg { arg: "--run-id".into(), reason }.into());
    }
    let info = study.run_info(run_id);
    let name = match controller {
        Some(c) => known_controller(c, study.controllers.iter())?,
        None => study.controllers[info.controller].clone(),
    };
    let c = study.controllers.iter().position(|n| *n == name).expect("a controller of the study");
    if let Some(reason) = study.infeasible.get(&(info.design_point, c)) {
        return Err(Failure::input(anyhow::anyhow!(
            "--run-id {run_id}: {name} cannot be built at {} (the run is infeasible, it has no time history): {reason}",
            study.point_text(info.design_point)
        )));
    }
    let cfg = RunConfig::from_table(&study.resolved_doc(info.design_point))
        .map_err(|e| Failure::input(anyhow::anyhow!("--run-id {run_id}: {e}")))?;
    eprintln!(
        "run {run_id}: {name} at {}, replicate {}, seed {}",
        study.point_text(info.design_point),
        info.replicate,
        info.seed
    );
    Ok((cfg, info.seed, vec![name]))
}

/// `--controller c` if `c` is one of `known`.
fn known_controller<'a>(c: &str, known: impl Iterator<Item = &'a String>) -> Result<String, Failure> {
    let known: Vec<&String> = known.collect();
    if known.iter().any(|k| *k == c) {
        return Ok(c.to_string());
    }
    Err(Failure::input(anyhow::anyhow!("--controller {c}: not in the study (it has {known:?})")))
}

/// One run with its time history per controller of `names`, its ending on stderr.
pub fn simulate_runs(cfg: &RunConfig, names: &[String], seed: u64) -> Result<Vec<(String, RunOutput)>, ConfigError> {
    let mut outputs = Vec::new();
    for name in names {
        let started = std::time::Instant::now();
        let out = crate::sim::run::run(cfg, name, seed, true)?;
        eprintln!("{name}: {} in {}", describe(&out.ending), quantity(started.elapsed().as_secs_f64(), "s"));
        outputs.push((name.clone(), out));
    }
    Ok(outputs)
}

/// Write the runs of a study into `out`: each run's `trajectory.parquet` and
/// `metrics.json` (in `out/<controller>/` when there are several), and the figures of all
/// controllers overlaid, with their index `figures.md`, in `out`.
pub fn write_study(
    out: &Path,
    cfg: &RunConfig,
    study: &str,
    outputs: &[(String, RunOutput)],
    no_figures: bool,
) -> anyhow::Result<()> {
    let single = outputs.len() == 1;
    for (name, run) in outputs {
        let dir = if single { out.to_path_buf() } else { out.join(name) };
        write_outputs(&dir, name, run, study)?;
    }
    let traces: Vec<(&str, &Trace)> =
        outputs.iter().filter_map(|(name, run)| Some((name.as_str(), run.trace.as_ref()?))).collect();
    if !no_figures && !traces.is_empty() {
        write_figures(&traces, &Scenario::of(cfg), out).context("writing figures")?;
    }
    eprintln!("wrote {}", out.display());
    Ok(())
}

/// `[study] seed` of a study text, 0 when absent (the text has been parsed already).
fn master_seed(text: &str) -> u64 {
    let doc: toml::Table = text.parse().unwrap_or_default();
    doc.get("study").and_then(|s| s.get("seed")).and_then(toml::Value::as_integer).map_or(0, |s| s as u64)
}

/// How a run ended, in one line: `completed`, or its status, time and reason.
fn describe(ending: &Ending) -> String {
    match RunStatus::of_ending(ending) {
        (_, None) => "completed".into(),
        (status, Some((t_s, reason))) => format!("{} at t = {t_s} s: {reason}", status.as_str().to_uppercase()),
    }
}

fn write_outputs(dir: &Path, name: &str, out: &RunOutput, study: &str) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let (status, failure) = RunStatus::of_ending(&out.ending);
    let mut m = serde_json::Map::new();
    m.insert("controller".into(), name.into());
    m.insert("status".into(), status.as_str().into());
    m.insert("fail_time_s".into(), failure.map(|(t_s, _)| t_s).into());
    m.insert("fail_reason".into(), failure.map(|(_, reason)| reason).into());
    for (k, v) in &out.metrics {
        m.insert(k.clone(), if v.is_finite() { (*v).into() } else { serde_json::Value::Null });
    }
    write_atomic(&dir.join("metrics.json"), serde_json::to_string_pretty(&m)?.as_bytes())?;
    if let Some(trace) = &out.trace {
        let meta = vec![
            ("detumble.study".to_string(), study.to_string()),
            ("detumble.controller".to_string(), name.to_string()),
            ("detumble.version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
        ];
        trace.write_parquet(&dir.join("trajectory.parquet"), &meta).context("writing trajectory.parquet")?;
    }
    Ok(())
}

/// Write `bytes` to `path` atomically ([`crate::atomic_write`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    crate::atomic_write::write_file(path, bytes).with_context(|| format!("writing {}", path.display()))
}
