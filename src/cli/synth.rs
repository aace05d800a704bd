//! `detumble synth <synth.toml> --out DIR`: polytopic state-feedback H∞ synthesis by LMIs
//! (docs/synth-file.md). Writes `synth.json` (status, γ, K, solve time, iterations, and
//! for a generated problem the grid check) and `gain.toml` (`k = [[…], …]`, the rows of K,
//! ready for a `form = "lmi"` controller), each atomically; `gain.toml` only when optimal.
//!
//! Exit codes: 0 = optimal (and, for a generated problem, the grid check passed);
//! 1 = I/O error; 2 = invalid synth file or arguments (the key named; nothing written);
//! 3 = solved but not ok: `infeasible`, `numerical_failure`, or a failed grid check.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use nalgebra::DMatrix;
use serde_json::{Value, json};

use super::Failure;
use crate::atomic_write::write_file;
use crate::control::lmi::Status;
use crate::control::lmi::file::SynthFile;
use crate::control::lmi::generated::GridCheck;
use crate::control::lmi::synthesis::{Synthesis, synthesise};
use crate::number::{num, quantity};
use crate::study::{EXIT_OK, EXIT_RUNS_FAILED};

/// Arguments of `synth`.
#[derive(clap::Args, Debug, Clone)]
pub struct SynthArgs {
    /// Synth file (`[synth]`, docs/synth-file.md).
    pub synth: PathBuf,
    /// Output folder (created if missing): synth.json, gain.toml.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub json: super::JsonArg,
}

/// Run the command.
pub fn run(args: &SynthArgs) -> Result<ExitCode, Failure> {
    let text = std::fs::read_to_string(&args.synth)
        .with_context(|| format!("reading {}", args.synth.display()))
        .map_err(Failure::input)?;
    let file = SynthFile::from_toml_str(&text)
        .map_err(|e| Failure::input(anyhow::anyhow!("{}: {e}", args.synth.display())))?;
    let syn = synthesise(&file.polytope, file.pole_radius_rad_s);
    let check = syn.k.as_ref().and_then(|k| file.check_grid(k));
    let gain = syn.k.as_ref().map(|k| file.gain(k));
    let ok = syn.status.has_solution() && check.as_ref().is_none_or(|c| syn.gamma.is_some_and(|g| c.passed(g)));
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))
        .map_err(Failure::io)?;
    let report = synth_json(&file, &syn, gain.as_ref(), check.as_ref());
    let json = serde_json::to_string_pretty(&report).expect("JSON values serialise") + "\n";
    write_file(&args.out.join("synth.json"), json.as_bytes()).context("writing synth.json").map_err(Failure::io)?;
    if let (Some(k), Some(gamma)) = (&gain, syn.gamma) {
        let toml = gain_toml(k, gamma, &args.synth);
        write_file(&args.out.join("gain.toml"), toml.as_bytes()).context("writing gain.toml").map_err(Failure::io)?;
    }
    args.json.final_line(&summary_line(&syn, check.as_ref(), &args.out), || {
        let mut value = report;
        value["out"] = args.out.to_string_lossy().into();
        value
    });
    Ok(ExitCode::from(if ok { EXIT_OK } else { EXIT_RUNS_FAILED }))
}

fn rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    m.row_iter().map(|r| r.iter().copied().collect()).collect()
}

fn synth_json(file: &SynthFile, syn: &Synthesis, gain: Option<&DMatrix<f64>>, check: Option<&GridCheck>) -> Value {
    let message = match &syn.status {
        Status::NumericalFailure(words) => Value::from(words.as_str()),
        _ => Value::Null,
    };
    let grid = check.map(|c| {
        let at: serde_json::Map<String, Value> =
            file.grid_coordinates().iter().zip(&c.worst_at).map(|(n, v)| (n.to_string(), json!(v))).collect();
        json!({
            "points": c.points,
            "max_real_eigenvalue": c.max_real_eigenvalue,
            "worst_norm": c.worst_norm,
            "uncertified_points": c.uncertified_points,
            "worst_at": at,
            "passed": syn.gamma.is_some_and(|g| c.passed(g)),
        })
    });
    let margins: serde_json::Map<String, Value> =
        syn.certificate.margins.iter().map(|(group, m)| (group.to_string(), json!(m))).collect();
    json!({
        "status": syn.status.name(),
        "solver_status": syn.solver_status,
        "solver_message": message,
        "certified": syn.certificate.holds(),
        "certificate": {
            "smallest_eigenvalue": margins,
            "gamma_relaxation": syn.certificate.relaxation,
        },
        "gamma": syn.gamma,
        "k": gain.map(rows),
        "vertices": file.polytope.vertices().len(),
        "solve_time_s": syn.solve_time_s,
        "iterations": syn.iterations,
        "grid_check": grid,
    })
}

/// `gain.toml`: a comment naming the source and γ, then `k` (rows of K).
fn gain_toml(k: &DMatrix<f64>, gamma: f64, source: &std::path::Path) -> String {
    let rows: Vec<String> = rows(k)
        .iter()
        .map(|r| format!("  [{}],", r.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(", ")))
        .collect();
    format!(
        "# LMI state-feedback gain u = K x, x = [ė; e], from `detumble synth {}`; γ = {gamma:?}\nk = [\n{}\n]\n",
        source.display(),
        rows.join("\n")
    )
}

fn summary_line(syn: &Synthesis, check: Option<&GridCheck>, out: &std::path::Path) -> String {
    let head = match (&syn.status, syn.gamma) {
        (Status::Optimal, Some(g)) => format!("optimal: γ_min = {}", num(g)),
        (Status::Certified, Some(g)) => {
            format!("certified (clarabel: {}; every LMI verified by eigenvalues): γ = {}", syn.solver_status, num(g))
        }
        (Status::NumericalFailure(words), _) => format!("numerical_failure ({words})"),
        (s, _) => s.name().to_string(),
    };
    let grid = check.map_or(String::new(), |c| match c.worst_norm {
        Some(w) => {
            format!("; grid check: {} points, worst norm {}, max Re λ {}", c.points, num(w), num(c.max_real_eigenvalue))
        }
        None => {
            format!("; grid check: {} points, UNSTABLE somewhere (max Re λ {})", c.points, num(c.max_real_eigenvalue))
        }
    });
    format!(
        "synth: {head}{grid}; {} iterations, {} → {}",
        syn.iterations,
        quantity(syn.solve_time_s, "s"),
        out.display()
    )
}
