//! The synth file (docs/synth-file.md): a `[synth]` table naming the problem, either an
//! explicit polytope (`[[synth.vertices]]` with `a`, `b1`, `b2`, `c1`, `d11`, `d12`, each
//! an array of rows) or a generated one (`problem = "two-link"` over an ε range, or
//! `"space-robot"` over a common mass and inertia scale, with the weights `q1`, `q2`, `r`).
//! Every error names its dotted key.

use nalgebra::DMatrix;
use serde::Deserialize;

use super::generated::{
    ErrorWeights, GridCheck, grid_check, linspace, scaling_polytope, two_link_grid, two_link_polytope,
};
use super::synthesis::{Polytope, Vertex};
use crate::config_error::{ConfigError, check};
use crate::control::hinf::Weight;
use crate::model::two_link::TwoLinkParams;

/// Which polytope.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ProblemKind {
    /// The vertices as given.
    Explicit,
    /// The 2-link arm's computed-torque error dynamics over its ε range.
    TwoLink,
    /// The 13-DOF space robot's over a common mass and inertia scale.
    SpaceRobot,
}

/// One `[[synth.vertices]]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVertex {
    a: Vec<Vec<f64>>,
    b1: Vec<Vec<f64>>,
    b2: Vec<Vec<f64>>,
    c1: Vec<Vec<f64>>,
    d11: Vec<Vec<f64>>,
    d12: Vec<Vec<f64>>,
}

/// The grid of the check of a generated problem.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    /// Points over the ε range (two-link) or the scale range (space-robot). Default 21.
    #[serde(default = "default_range_points")]
    pub range_points: usize,
    /// Points of q2 − q1 over [0, π] (two-link). Default 37.
    #[serde(default = "default_angle_points")]
    pub angle_points: usize,
}

fn default_range_points() -> usize {
    21
}
fn default_angle_points() -> usize {
    37
}

impl Default for GridSpec {
    fn default() -> Self {
        GridSpec { range_points: default_range_points(), angle_points: default_angle_points() }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSynth {
    problem: ProblemKind,
    #[serde(default)]
    vertices: Vec<RawVertex>,
    eps: Option<[f64; 2]>,
    scale: Option<[f64; 2]>,
    plant: Option<TwoLinkParams>,
    q1: Option<Weight>,
    q2: Option<Weight>,
    r: Option<Weight>,
    pole_radius_rad_s: Option<f64>,
    grid: Option<GridSpec>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDoc {
    synth: RawSynth,
}

/// A generated problem: what the grid check needs besides the polytope.
#[derive(Debug, Clone)]
pub enum Generated {
    /// The 2-link arm over ε ∈ `eps`.
    TwoLink {
        /// The arm (its `eps` unused).
        plant: TwoLinkParams,
        /// The ε range.
        eps: [f64; 2],
    },
    /// The space robot over the scale range, with scalar weights: G = I/s and Q, R
    /// multiples of I make the error system 13 identical copies of one coordinate's, so the
    /// polytope, the synthesis (the same γ_min, by symmetry and convexity) and the grid
    /// check are those of one coordinate, and K = [k_v I, k_p I].
    SpaceRobot {
        /// The scale range [s_lo, s_hi].
        scale: [f64; 2],
    },
}

/// A parsed, checked synth file.
#[derive(Debug, Clone)]
pub struct SynthFile {
    /// The polytope to synthesise over.
    pub polytope: Polytope,
    /// Radius of the disc of the closed-loop poles (1/s), if bounded.
    pub pole_radius_rad_s: Option<f64>,
    /// For a generated problem: its family, weights and check grid.
    pub generated: Option<(Generated, ErrorWeights, GridSpec)>,
}

/// Largest ε range of the 2-link arm (the model's ε is in [0, 1]).
const EPS_RANGE: [f64; 2] = [0.0, 1.0];
/// Coordinates of the space robot.
const SPACE_ROBOT_DOF: usize = 13;
/// Largest number of grid points of a check.
const MAX_GRID_POINTS: usize = 1_000_000;

impl SynthFile {
    /// Parse and check the TOML text of a synth file.
    pub fn from_toml_str(text: &str) -> Result<SynthFile, ConfigError> {
        let value: toml::Value = toml::from_str(text)
            .map_err(|e: toml::de::Error| ConfigError::new("(file)", format!("not valid TOML: {}", e.message())))?;
        let raw: RawDoc = serde_path_to_error::deserialize(value).map_err(|e| {
            let path = e.path().to_string();
            ConfigError::new(if path == "." { "synth".to_string() } else { path }, e.into_inner().message().trim())
        })?;
        raw.synth.resolve()
    }
}

impl RawSynth {
    fn resolve(self) -> Result<SynthFile, ConfigError> {
        let pole_radius_rad_s = self.pole_radius_rad_s;
        if let Some(rho) = pole_radius_rad_s {
            check::positive("synth.pole_radius_rad_s", rho)?;
        }
        let unused = |present: bool, key: &str| {
            if present {
                Err(ConfigError::new(format!("synth.{key}"), format!("not a key of problem = {:?}", self.problem)))
            } else {
                Ok(())
            }
        };
        if self.problem == ProblemKind::Explicit {
            for (present, key) in [
                (self.eps.is_some(), "eps"),
                (self.scale.is_some(), "scale"),
                (self.plant.is_some(), "plant"),
                (self.q1.is_some(), "q1"),
                (self.q2.is_some(), "q2"),
                (self.r.is_some(), "r"),
                (self.grid.is_some(), "grid"),
            ] {
                unused(present, key)?;
            }
            return Ok(SynthFile { polytope: explicit_polytope(&self.vertices)?, pole_radius_rad_s, generated: None });
        }
        unused(!self.vertices.is_empty(), "vertices")?;
        let grid = self.grid.unwrap_or_default();
        check_points("synth.grid.range_points", grid.range_points)?;
        check_points("synth.grid.angle_points", grid.angle_points)?;
        // the space robot's problem is 13 identical copies of one coordinate's: solved on one
        let n = if self.problem == ProblemKind::TwoLink { 2 } else { 1 };
        if self.problem == ProblemKind::SpaceRobot {
            for (w, key) in [(&self.q1, "q1"), (&self.q2, "q2"), (&self.r, "r")] {
                if matches!(w, Some(w) if !matches!(w, Weight::Scalar(_))) {
                    let reason = "must be a number (× I) for problem = \"space-robot\", which decouples into 13 identical one-coordinate problems";
                    return Err(ConfigError::new(format!("synth.{key}"), reason));
                }
            }
        }
        let weights = weights(&self, n)?;
        let (generated, polytope) = match self.problem {
            ProblemKind::TwoLink => {
                unused(self.scale.is_some(), "scale")?;
                let plant = self.plant.clone().unwrap_or_default();
                plant.validate("synth.plant")?;
                let eps = self.eps.ok_or_else(|| ConfigError::new("synth.eps", "missing: the ε range [lo, hi]"))?;
                range("synth.eps", eps, EPS_RANGE[0], EPS_RANGE[1])?;
                if (grid.range_points * grid.angle_points) > MAX_GRID_POINTS {
                    return Err(ConfigError::new("synth.grid", format!("more than {MAX_GRID_POINTS} points")));
                }
                let polytope = two_link_polytope(&plant, eps, &weights)
                    .ok_or_else(|| ConfigError::new("synth.plant", "mass matrix singular somewhere in the ε range"))?;
                (Generated::TwoLink { plant, eps }, polytope)
            }
            _ => {
                for (present, key) in [(self.eps.is_some(), "eps"), (self.plant.is_some(), "plant")] {
                    unused(present, key)?;
                }
                let scale =
                    self.scale.ok_or_else(|| ConfigError::new("synth.scale", "missing: the scale range [lo, hi]"))?;
                range("synth.scale", scale, 0.0, f64::INFINITY)?;
                check::positive("synth.scale", scale[0])?;
                (Generated::SpaceRobot { scale }, scaling_polytope(n, scale, &weights))
            }
        };
        Ok(SynthFile { polytope, pole_radius_rad_s, generated: Some((generated, weights, grid)) })
    }
}

fn check_points(key: &str, k: usize) -> Result<(), ConfigError> {
    if (1..=MAX_GRID_POINTS).contains(&k) {
        Ok(())
    } else {
        Err(ConfigError::new(key, format!("must be in [1, {MAX_GRID_POINTS}] (got {k})")))
    }
}

/// lo ≤ range[0] ≤ range[1] ≤ hi.
fn range(key: &str, r: [f64; 2], lo: f64, hi: f64) -> Result<(), ConfigError> {
    check::in_closed(&format!("{key}[0]"), r[0], lo, hi)?;
    check::in_closed(&format!("{key}[1]"), r[1], r[0], hi)
}

/// Q = diag(Q1, Q2), R (the H∞ controller's defaults: 1, 900, 1).
fn weights(raw: &RawSynth, n: usize) -> Result<ErrorWeights, ConfigError> {
    let q1 = raw.q1.clone().unwrap_or(Weight::Scalar(1.0)).to_matrix("synth.q1", n)?;
    let q2 = raw.q2.clone().unwrap_or(Weight::Scalar(900.0)).to_matrix("synth.q2", n)?;
    let r = raw.r.clone().unwrap_or(Weight::Scalar(1.0)).to_matrix("synth.r", n)?;
    let mut q = DMatrix::zeros(2 * n, 2 * n);
    q.view_mut((0, 0), (n, n)).copy_from(&q1);
    q.view_mut((n, n), (n, n)).copy_from(&q2);
    Ok(ErrorWeights { q, r })
}

fn explicit_polytope(raw: &[RawVertex]) -> Result<Polytope, ConfigError> {
    if raw.is_empty() {
        return Err(ConfigError::new("synth.vertices", "missing: an explicit problem needs at least one vertex"));
    }
    let vertices = raw.iter().enumerate().map(|(i, v)| {
        let m = |name: &str, rows: &[Vec<f64>]| matrix(&format!("synth.vertices[{i}].{name}"), rows);
        Ok(Vertex {
            a: m("a", &v.a)?,
            b1: m("b1", &v.b1)?,
            b2: m("b2", &v.b2)?,
            c1: m("c1", &v.c1)?,
            d11: m("d11", &v.d11)?,
            d12: m("d12", &v.d12)?,
        })
    });
    let vertices = vertices.collect::<Result<Vec<_>, ConfigError>>()?;
    Polytope::new(vertices).map_err(|e| {
        ConfigError::new(
            format!("synth.vertices[{}].{}", e.vertex, e.matrix),
            format!(
                "is {}×{}, needs {}×{} (from vertex 0's a, b1, b2, c1)",
                e.got.0, e.got.1, e.required.0, e.required.1
            ),
        )
    })
}

/// Largest dimension (rows, columns) of a vertex matrix: the LMIs' memory grows fast
/// with the states (a 200-state vertex took 3.2 GB).
const MAX_MATRIX_DIM: usize = 64;

/// A matrix from its rows: at least one row, all of one length, at most
/// [`MAX_MATRIX_DIM`] of each, finite.
fn matrix(key: &str, rows: &[Vec<f64>]) -> Result<DMatrix<f64>, ConfigError> {
    let ncols = rows.first().map_or(0, Vec::len);
    if ncols == 0 {
        return Err(ConfigError::new(key, "must be a non-empty array of non-empty rows"));
    }
    if rows.len().max(ncols) > MAX_MATRIX_DIM {
        return Err(ConfigError::new(
            key,
            format!("is {}×{ncols}: more than the limit of {MAX_MATRIX_DIM} rows or columns", rows.len()),
        ));
    }
    if let Some(i) = rows.iter().position(|r| r.len() != ncols) {
        return Err(ConfigError::new(
            format!("{key}[{i}]"),
            format!("needs {ncols} values, like row 0 (got {})", rows[i].len()),
        ));
    }
    if rows.iter().flatten().any(|x| !x.is_finite()) {
        return Err(ConfigError::new(key, "must be finite"));
    }
    Ok(DMatrix::from_fn(rows.len(), ncols, |i, j| rows[i][j]))
}

impl SynthFile {
    /// The grid check of `k` over a generated problem's family (`None` for an explicit one):
    /// (ε, q2 − q1) for the 2-link arm, the scale for the space robot.
    pub fn check_grid(&self, k: &DMatrix<f64>) -> Option<GridCheck> {
        let (generated, weights, grid) = self.generated.as_ref()?;
        let points: Vec<(Vec<f64>, DMatrix<f64>)> = match generated {
            Generated::TwoLink { plant, eps } => two_link_grid(plant, *eps, (grid.range_points, grid.angle_points))
                .expect("M regular on the ε range: checked at load")
                .into_iter()
                .map(|(at, g)| (at.to_vec(), g))
                .collect(),
            Generated::SpaceRobot { scale } => linspace(scale[0], scale[1], grid.range_points)
                .map(|s| (vec![s], DMatrix::from_element(1, 1, 1.0 / s)))
                .collect(),
        };
        Some(grid_check(points.iter().map(|(at, g)| (at.as_slice(), g)), k, weights))
    }

    /// The plant's gain from the synthesised one: [k_v I, k_p I] (13 × 26) for the space
    /// robot (solved on one coordinate), `k` itself otherwise.
    pub fn gain(&self, k: &DMatrix<f64>) -> DMatrix<f64> {
        match &self.generated {
            Some((Generated::SpaceRobot { .. }, ..)) => {
                let n = SPACE_ROBOT_DOF;
                DMatrix::from_fn(n, 2 * n, |i, j| if j % n == i { k[(0, j / n)] } else { 0.0 })
            }
            _ => k.clone(),
        }
    }

    /// Names of the grid coordinates of [`SynthFile::check_grid`].
    pub fn grid_coordinates(&self) -> &'static [&'static str] {
        match &self.generated {
            Some((Generated::TwoLink { .. }, ..)) => &["eps", "angle_rad"],
            Some((Generated::SpaceRobot { .. }, ..)) => &["scale"],
            None => &[],
        }
    }
}
