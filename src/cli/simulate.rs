//! `detumble simulate`: one run per controller with its full time history.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;

use super::Failure;
use crate::config_error::ConfigError;
use crate::report::figures::write_figures;
use crate::report::scenario::Scenario;
use crate::sim::config::RunConfig;
use crate::sim::engine::Ending;
use crate::sim::run::RunOutput;
use crate::sim::trace::Trace;
use crate::study::RunStatus;
use crate::study::builtin::study_text;
use crate::study::spec::scenario_seed;

/// Arguments of `detumble simulate`.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// Study: a TOML file, or the name of a shipped study (`detumble studies` lists them); its
    /// base point is run (a `[study]` table is ignored).
    pub study: String,
    /// Output folder: the figures (every controller overlaid, named after the paper figure
    /// they reproduce, indexed in `figures.md`); with several controllers, one sub-folder
    /// per controller for its time history and metrics.
    #[arg(long)]
    pub out: PathBuf,
    /// Run only this controller.
    #[arg(long)]
    pub controller: Option<String>,
    /// Scenario seed of the random disturbances (a `seed` column of a results folder).
    /// Default: the seed of the study's first scenario, from its `[study] seed` (0 if none).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Skip the PNG/SVG figures.
    #[arg(long)]
    pub no_figures: bool,
}

/// Run the command: bad input exits 2 before anything is written, a failed write 1.
pub fn run(args: &SimulateArgs) -> Result<ExitCode, Failure> {
    let text = study_text(Path::new(&args.study))?;
    let bad_study = |e| Failure::input(anyhow::anyhow!("{}: {e}", args.study));
    let cfg = RunConfig::from_toml_str(&text).map_err(bad_study)?;
    let seed = args.seed.unwrap_or_else(|| scenario_seed(master_seed(&text), 0));
    let names: Vec<String> = match &args.controller {
        Some(c) if cfg.controllers.contains_key(c) => vec![c.clone()],
        Some(c) => {
            return Err(Failure::input(anyhow::anyhow!(
                "--controller {c}: not in the study (it has {:?})",
                cfg.controllers.keys().collect::<Vec<_>>()
            )));
        }
        None => cfg.controllers.keys().cloned().collect(),
    };
    let outputs = simulate_runs(&cfg, &names, seed).map_err(bad_study)?;
    write_study(&args.out, &cfg, &text, &outputs, args.no_figures).map_err(Failure::io)?;
    Ok(ExitCode::SUCCESS)
}

/// One run with its time history per controller of `names`, its ending on stderr.
pub fn simulate_runs(cfg: &RunConfig, names: &[String], seed: u64) -> Result<Vec<(String, RunOutput)>, ConfigError> {
    let mut outputs = Vec::new();
    for name in names {
        let started = std::time::Instant::now();
        let out = crate::sim::run::run(cfg, name, seed, true)?;
        eprintln!("{name}: {} in {:.2} s", describe(&out.ending), started.elapsed().as_secs_f64());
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
