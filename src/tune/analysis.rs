//! `[tune.analysis]`: the LMI analysis of each candidate as a tune metric. The table is a
//! generated problem of a synth file (the keys of `[synth]`, docs/synth-file.md: the 2-link
//! arm over an ε range, or the space robot over a mass scaling, with the weights Q1, Q2, R
//! of its performance output and a check grid). A candidate's value of
//! [`METRIC`] is the largest closed-loop H∞ norm, by the bounded-real lemma, over that grid
//! of the linearised error system closed by the candidate's outer-loop gain u = K [q̃̇; q̃]
//! ([`crate::control::hinf::HinfDesign::linear_gain`]) — the grid check of `detumble
//! synth`, for a closed-form gain. It is one number per candidate, the same for each of its
//! runs, so `[[tune.constraints]]` bound it (`statistic = "max"`) and `[[tune.objective]]`
//! may weigh it like any metric column.
//!
//! Only an H∞ controller with a linear outer loop (`computed-torque`, `paper-literal`,
//! `lmi`) has such a gain; a candidate unstable at some grid point has no norm: it is
//! `infeasible`, with the grid point in the reason.

use nalgebra::DMatrix;

use super::objective::RunValues;
use crate::config_error::ConfigError;
use crate::control::design::ControllerConfig;
use crate::control::lmi::file::{Generated, SynthFile};
use crate::study::spec::{Study, value_at};

/// The metric column of the analysis.
pub const METRIC: &str = "closed_loop_hinf_norm";

/// A validated `[tune.analysis]`.
#[derive(Debug, Clone)]
pub struct Analysis {
    synth: SynthFile,
}

fn cfg(key: &str, reason: impl Into<String>) -> ConfigError {
    ConfigError::new(key, reason)
}

impl Analysis {
    /// Parse `[tune.analysis]` (a generated synth problem) for controller `controller` of
    /// `study`, which must be an H∞ controller with a linear outer loop on the problem's
    /// plant.
    pub fn from_value(v: toml::Value, study: &Study, controller: &str) -> Result<Analysis, ConfigError> {
        let mut doc = toml::Table::new();
        doc.insert("synth".into(), v);
        let text = toml::to_string(&doc).map_err(|e| cfg("tune.analysis", e.to_string()))?;
        let synth = SynthFile::from_toml_str(&text).map_err(|e| {
            let key = e.key.strip_prefix("synth").map_or(e.key.clone(), |rest| format!("tune.analysis{rest}"));
            ConfigError::new(key, e.reason)
        })?;
        let Some((generated, ..)) = &synth.generated else {
            return Err(cfg("tune.analysis.problem", "must be a generated problem (\"two-link\" or \"space-robot\")"));
        };
        let kind = study.base.get("plant").and_then(|p| p.get("kind")).and_then(toml::Value::as_str).unwrap_or("");
        let wanted = match generated {
            Generated::TwoLink { .. } => "two-link",
            Generated::SpaceRobot { .. } => "space-robot",
        };
        if kind != wanted {
            return Err(cfg("tune.analysis.problem", format!("is a {wanted} problem, the study's plant is {kind:?}")));
        }
        let analysis = Analysis { synth };
        let form = |c: &ControllerConfig| match c {
            ControllerConfig::Hinf(h) => Ok(h.effective_form()),
            ControllerConfig::Backstepping(_) => Err("a backstepping controller has no linear gain".to_string()),
            ControllerConfig::User(u) => Err(format!("a {:?} controller has no linear gain", u.design())),
        };
        let key = format!("controllers.{controller}");
        match analysis.config(study, controller).and_then(|c| form(&c)) {
            Ok(crate::control::hinf::HinfForm::Johansson) => Err(cfg(
                "tune.analysis",
                format!(
                    "{key} has form \"johansson\", whose command depends on H(q): no linear gain to analyse (use computed-torque, paper-literal or lmi)"
                ),
            )),
            Ok(_) => Ok(analysis),
            Err(reason) => Err(cfg("tune.analysis", format!("{key}: {reason}"))),
        }
    }

    /// The controller table of `controller` in `study`.
    fn config(&self, study: &Study, controller: &str) -> Result<ControllerConfig, String> {
        let table = value_at(&study.base, &format!("controllers.{controller}")).ok_or("no such controller")?;
        table.clone().try_into().map_err(|e: toml::de::Error| e.message().to_string())
    }

    /// The largest closed-loop H∞ norm over the grid of `controller` of `study` (a
    /// candidate's study), or why it has none.
    pub fn norm(&self, study: &Study, controller: &str) -> Result<f64, String> {
        let ControllerConfig::Hinf(params) = self.config(study, controller)? else {
            return Err("not an H∞ controller".into());
        };
        let (generated, ..) = self.synth.generated.as_ref().expect("a generated problem: checked at load");
        let n = match generated {
            Generated::TwoLink { .. } => 2,
            Generated::SpaceRobot { .. } => 13,
        };
        let design = params.design(&format!("controllers.{controller}"), n).map_err(|e| e.to_string())?;
        let k = design.linear_gain().expect("a linear form: checked at load")?;
        let k = self.reduced(&k)?;
        let check = self.synth.check_grid(&k).expect("a generated problem");
        let coordinates = self.synth.grid_coordinates();
        check.worst_norm.ok_or_else(|| {
            let at: Vec<String> = coordinates.iter().zip(&check.worst_at).map(|(n, v)| format!("{n} = {v}")).collect();
            if check.max_real_eigenvalue < 0.0 {
                return format!(
                    "closed loop stable on the analysis grid, but its H∞ norm could not be certified at {} of {} points \
                     (the bounded-real LMI ended neither optimal nor certified); try a gain of smaller size",
                    check.uncertified_points, check.points
                );
            }
            format!(
                "closed loop unstable on the analysis grid at {} (largest real part of an eigenvalue {:.4} 1/s)",
                at.join(", "),
                check.max_real_eigenvalue
            )
        })
    }

    /// The gain the grid check takes: `k` itself, or for the space robot its one
    /// coordinate's [k_v, k_p] when `k` = [k_v I, k_p I].
    fn reduced(&self, k: &DMatrix<f64>) -> Result<DMatrix<f64>, String> {
        let Some((Generated::SpaceRobot { .. }, ..)) = &self.synth.generated else { return Ok(k.clone()) };
        let n = k.nrows();
        let one = DMatrix::from_row_slice(1, 2, &[k[(0, 0)], k[(0, n)]]);
        if (self.synth.gain(&one) - k).amax() > 1e-12 * k.amax() {
            return Err(
                "the gain is not [k_v I, k_p I]: the space-robot analysis needs Q1, Q2, R multiples of I".into()
            );
        }
        Ok(one)
    }
}

/// `runs` with the [`METRIC`] column: `norm` for each run.
pub fn with_norm(mut runs: RunValues, norm: f64) -> RunValues {
    runs.metrics.insert(METRIC.to_string(), vec![norm; runs.ok.len()]);
    runs
}
