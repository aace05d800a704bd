//! The parameter space of a tune: named controller parameters (dotted paths into the
//! study's configuration, e.g. `controllers.bs.k1`) in a box, and the map between the
//! solver's coordinates and physical values.
//!
//! Each coordinate has a unit value u ∈ [0, 1] and a physical value x in [lower, upper]:
//! - `linear`: x = lower + u·(upper − lower);
//! - `log`:    x = lower·(upper/lower)^u, lower > 0 (a positive gain).
//!
//! A number is one coordinate. A weight matrix is tuned either by its diagonal
//! (W = diag(w₁ … wₙ): n coordinates sharing the bounds and scale) or as a scalar multiple
//! of its value in the study file (W = s·W₀: one coordinate, the factor s); the caller
//! applies the resulting [`Setting`]s to the controller configuration.
//!
//! Particle swarm moves inside the unit cube. Nelder–Mead moves in all of ℝᵈ: its points
//! are folded into the cube by reflection at the faces ([`fold`]), so the cost it sees is
//! continuous and a bound is reached without a flat region beyond it.

use crate::config_error::{ConfigError, check};

/// How a parameter's unit coordinate maps to its physical value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scale {
    /// Uniform in the value.
    Linear,
    /// Uniform in the logarithm (lower > 0).
    Log,
}

/// How a parameter's coordinates are written into the controller configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Form {
    /// The number at the path (a gain, γ, an exponent): one coordinate.
    Value,
    /// A weight matrix at the path set to diag(w₁ … wₙ): n coordinates.
    Diagonal { n: usize },
    /// A weight matrix (or number) at the path set to s·W₀, W₀ its value in the study
    /// file: one coordinate, the factor s.
    Multiple,
}

/// One tuned parameter, checked by [`ParameterSpace::new`].
#[derive(Debug, Clone, PartialEq)]
pub struct Parameter {
    /// Dotted path into the study document (`controllers.hinf.r`).
    pub path: String,
    /// Number, diagonal or multiple.
    pub form: Form,
    /// Linear or log.
    pub scale: Scale,
    /// Lower bound of each coordinate (physical units of the path).
    pub lower: f64,
    /// Upper bound of each coordinate, > lower.
    pub upper: f64,
}

/// The value a parameter takes for one candidate.
#[derive(Debug, Clone, PartialEq)]
pub enum Setting {
    /// The number at the path.
    Value(f64),
    /// The diagonal of the matrix at the path.
    Diagonal(Vec<f64>),
    /// The factor on the matrix (or number) of the study file.
    Multiple(f64),
}

/// A parameter's path and its setting for one candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Assignment<'a> {
    /// Dotted path into the study document.
    pub path: &'a str,
    /// What to put there.
    pub setting: Setting,
}

/// The validated parameters, flattened into solver coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct ParameterSpace {
    parameters: Vec<Parameter>,
    /// Per coordinate: the index of its parameter.
    owner: Vec<usize>,
}

/// The key of parameter `i` in the tune file.
pub fn parameter_key(i: usize) -> String {
    format!("tune.parameters[{i}]")
}

impl Parameter {
    /// Number of solver coordinates.
    pub fn width(&self) -> usize {
        match self.form {
            Form::Diagonal { n } => n,
            Form::Value | Form::Multiple => 1,
        }
    }

    fn validate(&self, key: &str) -> Result<(), ConfigError> {
        for (name, x) in [("lower", self.lower), ("upper", self.upper)] {
            if !x.is_finite() {
                return Err(ConfigError::new(format!("{key}.{name}"), format!("must be finite (got {x})")));
            }
        }
        if !(self.lower < self.upper) {
            return Err(ConfigError::new(
                format!("{key}.lower"),
                format!("must be < upper (got lower = {}, upper = {})", self.lower, self.upper),
            ));
        }
        check::finite_width(&format!("{key}.upper"), self.lower, self.upper)?;
        if self.scale == Scale::Log && !(self.lower > 0.0) {
            return Err(ConfigError::new(
                format!("{key}.lower"),
                format!("must be > 0 for scale = \"log\" (got {})", self.lower),
            ));
        }
        if self.scale == Scale::Log && !(self.upper / self.lower).is_finite() {
            return Err(ConfigError::new(
                format!("{key}.upper"),
                format!("the ratio {} / {} of the range overflows to infinity", self.upper, self.lower),
            ));
        }
        if self.width() == 0 {
            return Err(ConfigError::new(format!("{key}.form"), "a diagonal needs at least one entry"));
        }
        Ok(())
    }

    /// x(u); the faces u = 0 and u = 1 map exactly onto the bounds.
    fn physical(&self, u: f64) -> f64 {
        if u >= 1.0 {
            return self.upper;
        }
        let x = match self.scale {
            Scale::Linear => self.lower + u * (self.upper - self.lower),
            Scale::Log => self.lower * (self.upper / self.lower).powf(u),
        };
        x.clamp(self.lower, self.upper)
    }

    fn unit(&self, x: f64) -> f64 {
        match self.scale {
            Scale::Linear => (x - self.lower) / (self.upper - self.lower),
            Scale::Log => (x.ln() - self.lower.ln()) / (self.upper.ln() - self.lower.ln()),
        }
    }
}

impl ParameterSpace {
    /// Check every parameter (errors name `tune.parameters[i].<field>`) and that no path
    /// is tuned twice.
    pub fn new(parameters: Vec<Parameter>) -> Result<Self, ConfigError> {
        if parameters.is_empty() {
            return Err(ConfigError::new("tune.parameters", "at least one parameter is needed"));
        }
        for (i, p) in parameters.iter().enumerate() {
            p.validate(&parameter_key(i))?;
            if parameters[..i].iter().any(|q| q.path == p.path) {
                return Err(ConfigError::new(
                    format!("{}.path", parameter_key(i)),
                    format!("\"{}\" is tuned twice", p.path),
                ));
            }
        }
        let owner = parameters.iter().enumerate().flat_map(|(i, p)| std::iter::repeat_n(i, p.width())).collect();
        Ok(ParameterSpace { parameters, owner })
    }

    /// The parameters, in file order.
    pub fn parameters(&self) -> &[Parameter] {
        &self.parameters
    }

    /// Number of solver coordinates d.
    pub fn dim(&self) -> usize {
        self.owner.len()
    }

    /// One name per coordinate: the path, `path[i]` for a diagonal entry, `path:scale`
    /// for a multiple (the history's column names).
    pub fn coordinate_names(&self) -> Vec<String> {
        self.parameters
            .iter()
            .flat_map(|p| match p.form {
                Form::Value => vec![p.path.clone()],
                Form::Multiple => vec![format!("{}:scale", p.path)],
                Form::Diagonal { n } => (0..n).map(|i| format!("{}[{i}]", p.path)).collect(),
            })
            .collect()
    }

    /// Physical values of a point of the unit cube (each coordinate clamped to [0, 1]).
    pub fn physical(&self, unit: &[f64]) -> Vec<f64> {
        self.owner.iter().zip(unit).map(|(&i, &u)| self.parameters[i].physical(u.clamp(0.0, 1.0))).collect()
    }

    /// Unit coordinates of physical values (a start point); a value outside its box or
    /// a wrong count is an error naming the parameter.
    pub fn unit(&self, physical: &[f64]) -> Result<Vec<f64>, ConfigError> {
        if physical.len() != self.dim() {
            return Err(ConfigError::new(
                "tune.parameters",
                format!("a start point needs {} values (got {})", self.dim(), physical.len()),
            ));
        }
        self.owner
            .iter()
            .zip(physical)
            .map(|(&i, &x)| {
                let p = &self.parameters[i];
                if x >= p.lower && x <= p.upper {
                    Ok(p.unit(x).clamp(0.0, 1.0))
                } else {
                    Err(ConfigError::new(
                        parameter_key(i),
                        format!("the starting value {x} of {} is outside [{}, {}]", p.path, p.lower, p.upper),
                    ))
                }
            })
            .collect()
    }

    /// What each parameter is set to at physical coordinates `x` (in coordinate order).
    pub fn assignments<'a>(&'a self, x: &[f64]) -> Vec<Assignment<'a>> {
        let mut rest = x;
        self.parameters
            .iter()
            .map(|p| {
                let (mine, tail) = rest.split_at(p.width());
                rest = tail;
                let setting = match p.form {
                    Form::Value => Setting::Value(mine[0]),
                    Form::Multiple => Setting::Multiple(mine[0]),
                    Form::Diagonal { .. } => Setting::Diagonal(mine.to_vec()),
                };
                Assignment { path: &p.path, setting }
            })
            .collect()
    }
}

/// Fold a real coordinate into [0, 1] by reflection at the faces: the identity on [0, 1],
/// 1 + a ↦ 1 − a, −a ↦ a, period 2.
pub fn fold(z: f64) -> f64 {
    let t = z.rem_euclid(2.0);
    if t <= 1.0 { t } else { 2.0 - t }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn param(path: &str, form: Form, scale: Scale, lower: f64, upper: f64) -> Parameter {
        Parameter { path: path.into(), form, scale, lower, upper }
    }

    #[test]
    fn log_and_linear_maps_invert_each_other() {
        let space = ParameterSpace::new(vec![
            param("a", Form::Value, Scale::Log, 1e-2, 1e2),
            param("b", Form::Value, Scale::Linear, -1.0, 3.0),
        ])
        .unwrap();
        let x = space.physical(&[0.5, 0.25]);
        assert!((x[0] - 1.0).abs() < 1e-14, "{x:?}");
        assert_eq!(x[1], 0.0);
        let u = space.unit(&[10.0, 3.0]).unwrap();
        assert!((u[0] - 0.75).abs() < 1e-14 && u[1] == 1.0, "{u:?}");
        assert_eq!(space.physical(&[0.0, 1.0]), vec![1e-2, 3.0]);
    }

    #[test]
    fn a_diagonal_takes_one_coordinate_per_entry() {
        let space = ParameterSpace::new(vec![
            param("c.r", Form::Diagonal { n: 2 }, Scale::Linear, 0.0, 1.0),
            param("c.q", Form::Multiple, Scale::Linear, 0.0, 1.0),
        ])
        .unwrap();
        assert_eq!(space.dim(), 3);
        assert_eq!(space.coordinate_names(), vec!["c.r[0]", "c.r[1]", "c.q:scale"]);
        let a = space.assignments(&[0.1, 0.2, 0.3]);
        assert_eq!(a[0], Assignment { path: "c.r", setting: Setting::Diagonal(vec![0.1, 0.2]) });
        assert_eq!(a[1], Assignment { path: "c.q", setting: Setting::Multiple(0.3) });
    }

    #[test]
    fn a_start_outside_the_box_names_its_parameter() {
        let space = ParameterSpace::new(vec![param("k", Form::Value, Scale::Log, 1.0, 2.0)]).unwrap();
        let e = space.unit(&[3.0]).unwrap_err();
        assert_eq!(e.key, "tune.parameters[0]");
    }

    #[test]
    fn a_path_tuned_twice_is_refused() {
        let p = param("k", Form::Value, Scale::Log, 1.0, 2.0);
        let e = ParameterSpace::new(vec![p.clone(), p]).unwrap_err();
        assert_eq!(e.key, "tune.parameters[1].path");
    }

    #[test]
    fn fold_reflects_at_the_faces() {
        for (z, u) in [(0.25, 0.25), (1.25, 0.75), (-0.25, 0.25), (2.25, 0.25), (-1.5, 0.5), (1.0, 1.0)] {
            assert!((fold(z) - u).abs() < 1e-15, "fold({z}) = {}", fold(z));
        }
    }
}
