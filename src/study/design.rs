//! Sampling: expansion of the factors into design points.
//!
//! Design points are `grid × samples`: `design_point = grid_index · samples_per_grid + sample_index`,
//! the grid in row-major order over the grid factors (first factor slowest), and the
//! same sample matrix reused at every grid point. Sampled factors draw u ∈ [0, 1)
//! per dimension and map it through the factor's inverse CDF:
//! - `random`: independent uniforms from `ChaCha8Rng::seed_from_u64(splitmix64(seed ^ DESIGN_SALT))`;
//! - `lhs`: Latin hypercube, one random permutation of the N strata per factor, jittered;
//! - `sobol`: Owen-scrambled Sobol points (`sobol_burley`, seed = high 32 bits of
//!   `splitmix64(seed)`), N ≤ 2^16, ≤ 256 sampled factors;
//! - `saltelli`: a 2d-dimensional scrambled Sobol sample split into A (first d
//!   columns) and B (last d), followed by the D matrices A_B^i (A with column i from B)
//!   and, with `saltelli_second_order`, the D matrices B_A^i (B with column i from A).
//!   D = d, or d + 1 with `saltelli_noise = "factor"`: the scenario seed is then factor
//!   i = d, and A_B^d holds A's values (B_A^d B's) with the other matrix's seed
//!   ([`SaltelliScheme::seed_block`]). Sample rows are laid out in blocks of N:
//!   block 0 = A, 1 = B, 2 + i = A_B^i, 2 + D + i = B_A^i, so `sample_index = block · N + j`;
//!   the `saltelli_matrix` column holds `"A"`, `"B"`, `"AB<i>"` or `"BA<i>"` (i = 0-based
//!   index among the sampled factors, file order; i = d the seed) and `saltelli_row` holds j:
//!   N · (D + 2) sample rows, N · (2D + 2) with second order (SALib's `calc_second_order`).

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config_error::ConfigError;

/// Salt mixed into the master seed for the design's random stream.
pub const DESIGN_SALT: u64 = 0x6465_7369_676e_0001;

/// The design of the sampled factors.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DesignKind {
    /// Full grid of the grid factors only.
    #[default]
    Grid,
    /// Independent random draws.
    Random,
    /// Latin hypercube.
    #[serde(alias = "latin_hypercube")]
    Lhs,
    /// Scrambled Sobol sequence.
    Sobol,
    /// Saltelli's A, B, A_B^i scheme (for Sobol sensitivity indices).
    Saltelli,
}

impl DesignKind {
    /// Name as written in the study file.
    pub fn as_str(self) -> &'static str {
        match self {
            DesignKind::Grid => "grid",
            DesignKind::Random => "random",
            DesignKind::Lhs => "lhs",
            DesignKind::Sobol => "sobol",
            DesignKind::Saltelli => "saltelli",
        }
    }
}

/// How a Saltelli design treats the scenario randomness (`study.saltelli_noise`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SaltelliNoise {
    /// Every matrix row of a Saltelli row j runs on the scenario seed of A's row j: the
    /// indices are those of the factors at a random scenario (a factor without effect
    /// gets S1 = ST = 0; S1 includes a factor's interactions with the noise).
    #[default]
    Shared,
    /// The scenario seed is one more factor (A and B rows have their own seeds), with
    /// its own S1 and ST.
    Factor,
}

impl SaltelliNoise {
    /// Name as written in the study file.
    pub fn as_str(self) -> &'static str {
        match self {
            SaltelliNoise::Shared => "shared",
            SaltelliNoise::Factor => "factor",
        }
    }
}

/// The matrices of a Saltelli design beyond A, B and A_B^i.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SaltelliScheme {
    /// Treatment of the scenario seed.
    pub noise: SaltelliNoise,
    /// Whether the design also holds the B_A^i (for second-order indices).
    pub second_order: bool,
}

impl SaltelliScheme {
    /// Number D of Saltelli factors for d sampled factors (the seed counts with `factor`).
    pub fn dims(self, d: usize) -> usize {
        d + usize::from(self.noise == SaltelliNoise::Factor)
    }

    /// Number of blocks of N sample rows for d sampled factors: D + 2, or 2D + 2.
    pub fn blocks(self, d: usize) -> usize {
        let dims = self.dims(d);
        2 + dims * (1 + usize::from(self.second_order))
    }

    /// The block (0 = A, 1 = B) whose scenario seed block `block` runs on, for d sampled
    /// factors: A with `shared`; with `factor` A_B^i takes A's seed and B_A^i B's, except
    /// for i = d, the seed itself, where they swap.
    pub fn seed_block(self, d: usize, block: usize) -> usize {
        let dims = self.dims(d);
        match (self.noise, block) {
            (SaltelliNoise::Shared, _) | (_, 0) => 0,
            (_, 1) => 1,
            (_, b) if b < 2 + dims => usize::from(b - 2 == d),
            (_, b) => usize::from(b - 2 - dims != d),
        }
    }

    /// `"A"`, `"B"`, `"AB<i>"` or `"BA<i>"` of a block, for d sampled factors.
    pub fn block_name(self, d: usize, block: usize) -> String {
        let dims = self.dims(d);
        match block {
            0 => "A".to_string(),
            1 => "B".to_string(),
            b if b < 2 + dims => format!("AB{}", b - 2),
            b => format!("BA{}", b - 2 - dims),
        }
    }

    /// The block of a `saltelli_matrix` name (inverse of [`SaltelliScheme::block_name`]).
    pub fn block_of(self, d: usize, name: &str) -> Option<usize> {
        let dims = self.dims(d);
        let index = |prefix: &str| name.strip_prefix(prefix)?.parse::<usize>().ok().filter(|&i| i < dims);
        match name {
            "A" => Some(0),
            "B" => Some(1),
            _ if self.second_order && name.starts_with("BA") => index("BA").map(|i| 2 + dims + i),
            _ => index("AB").map(|i| 2 + i),
        }
    }
}

/// How a factor takes its values.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FactorKind {
    /// A grid factor with these values.
    Grid { values: Vec<f64> },
    /// Sampled uniformly on [low, high).
    Uniform { low: f64, high: f64 },
    /// Sampled log-uniformly on [low, high).
    LogUniform { low: f64, high: f64 },
    /// Sampled from a normal distribution.
    Normal { mean: f64, std: f64 },
}

impl FactorKind {
    /// Map u ∈ (0, 1) to a value (sampled kinds only).
    pub fn transform(&self, u: f64) -> f64 {
        match *self {
            FactorKind::Grid { .. } => unreachable!("grid factors are not sampled"),
            FactorKind::Uniform { low, high } => low + u * (high - low),
            FactorKind::LogUniform { low, high } => (low.ln() + u * (high.ln() - low.ln())).exp(),
            FactorKind::Normal { mean, std } => mean + std * inverse_normal_cdf(u),
        }
    }
}

/// A checked factor.
#[derive(Debug, Clone, Serialize)]
pub struct Factor {
    /// Dotted path into the run document.
    pub path: String,
    /// Parquet column name (dots → underscores).
    pub column: String,
    /// The base key is a TOML integer: values are written (and set) as integers.
    pub integer: bool,
    /// Grid or distribution.
    pub kind: FactorKind,
}

impl Factor {
    /// Whether the factor is sampled (not a grid factor).
    pub fn is_sampled(&self) -> bool {
        !matches!(self.kind, FactorKind::Grid { .. })
    }
}

/// SplitMix64 finaliser (Steele, Lea & Flood 2014).
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The expanded design points (values of every factor, file order).
#[derive(Debug, Clone)]
pub struct Design {
    /// Design kind.
    pub kind: DesignKind,
    /// Number of factors.
    pub n_factors: usize,
    /// Grid values of each factor (empty for sampled factors).
    grid: Vec<Vec<f64>>,
    /// Number of grid points (1 without grid factors).
    pub n_grid: usize,
    /// Sample rows per grid point (1 without sampled factors).
    pub n_samples: usize,
    /// Saltelli base size N (0 unless Saltelli).
    pub saltelli_n: usize,
    /// The Saltelli matrices (default unless Saltelli).
    pub saltelli: SaltelliScheme,
    /// Number d of sampled factors.
    n_sampled: usize,
    /// Sample matrix, `n_samples × n_factors`, grid columns unused.
    samples: Vec<f64>,
    /// Values of all points, `n_points × n_factors` row-major.
    values: Vec<f64>,
}

/// Acklam's rational approximation of the standard normal quantile Φ⁻¹(p),
/// relative error < 1.2e-9; p is clamped to [1e-300, 1 − 2^-53].
#[allow(clippy::excessive_precision)] // the published coefficients, as printed
pub fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e+01,
        2.209460984245205e+02,
        -2.759285104469687e+02,
        1.383577518672690e+02,
        -3.066479806614716e+01,
        2.506628277459239e+00,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e+01,
        1.615858368580409e+02,
        -1.556989798598866e+02,
        6.680131188771972e+01,
        -1.328068155288572e+01,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e+00,
        -2.549732539343734e+00,
        4.374664141464968e+00,
        2.938163982698783e+00,
    ];
    const D: [f64; 4] = [7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00, 3.754408661907416e+00];
    let p = p.clamp(1e-300, 1.0 - f64::EPSILON / 2.0);
    let plow = 0.02425;
    if p < plow {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - plow {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -inverse_normal_cdf(1.0 - p)
    }
}

fn sobol(i: usize, dim: usize, seed32: u32) -> f64 {
    f64::from(sobol_burley::sample(i as u32, dim as u32, seed32))
}

/// Largest number of design points: every point is validated before anything runs
/// (measured 15 µs each for the 2-link plant, 100 µs for the space robot: 15 s to 2 min
/// at the limit).
pub const MAX_POINTS: usize = 1_000_000;
/// Largest design table, points × factors (f64 values: 128 MiB).
pub const MAX_DESIGN_VALUES: usize = 1 << 24;
/// Largest Sobol or Saltelli base sample size N (`sobol_burley`'s index range we use).
const MAX_SOBOL: usize = 1 << 16;

/// How many design points a design has, before any of them is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DesignSize {
    /// Grid points (1 without grid factors).
    pub n_grid: usize,
    /// Sample rows per grid point (1 without sampled factors).
    pub n_samples: usize,
}

impl DesignSize {
    /// Number of design points: grid points × sample rows.
    pub fn n_points(self) -> usize {
        self.n_grid * self.n_samples
    }
}

impl Design {
    /// The size of the design of `factors` (`samples` = N of sampled designs, 0 for grid),
    /// checked against [`MAX_POINTS`] and [`MAX_DESIGN_VALUES`] with overflow-free arithmetic.
    pub fn size(
        kind: DesignKind,
        factors: &[Factor],
        samples: u64,
        scheme: SaltelliScheme,
    ) -> Result<DesignSize, ConfigError> {
        let too_many = |key: &str, what: String| {
            ConfigError::new(key, format!("{what}: more than the limit of {MAX_POINTS} design points per study"))
        };
        let mut n_grid: usize = 1;
        for f in factors {
            if let FactorKind::Grid { values } = &f.kind {
                n_grid = n_grid
                    .checked_mul(values.len())
                    .filter(|n| *n <= MAX_POINTS)
                    .ok_or_else(|| too_many("study.factors", "the product of the grid factors' value counts".into()))?;
            }
        }
        let d = factors.iter().filter(|f| f.is_sampled()).count();
        let n = usize::try_from(samples).ok().filter(|n| *n <= MAX_POINTS);
        let n = n.ok_or_else(|| too_many("study.samples", format!("{samples} samples")))?;
        if matches!(kind, DesignKind::Sobol | DesignKind::Saltelli) {
            if n > MAX_SOBOL {
                return Err(ConfigError::new(
                    "study.samples",
                    format!("{} supports at most 2^16 = {MAX_SOBOL} samples, got {n}", kind.as_str()),
                ));
            }
            let dims = if kind == DesignKind::Saltelli { 2 * d } else { d };
            if dims > sobol_burley::NUM_DIMENSIONS as usize {
                return Err(ConfigError::new(
                    "study.factors",
                    format!(
                        "{} supports at most {} sampled dimensions, got {dims}",
                        kind.as_str(),
                        sobol_burley::NUM_DIMENSIONS
                    ),
                ));
            }
        }
        let n_samples = match kind {
            DesignKind::Grid => 1,
            DesignKind::Saltelli => n * scheme.blocks(d),
            _ => n,
        };
        let size = DesignSize { n_grid, n_samples };
        let points = n_grid.checked_mul(n_samples).filter(|t| *t <= MAX_POINTS);
        let points = points
            .ok_or_else(|| too_many("study.samples", format!("{n_grid} grid points × {n_samples} sample rows")))?;
        if points * factors.len() > MAX_DESIGN_VALUES {
            return Err(ConfigError::new(
                "study.factors",
                format!(
                    "{points} design points × {} factors = {} values: more than the limit of {MAX_DESIGN_VALUES} \
                     values in a design",
                    factors.len(),
                    points * factors.len()
                ),
            ));
        }
        Ok(size)
    }

    /// Expand the factors (`samples` = N of sampled designs, 0 for grid; `scheme` for
    /// Saltelli only), within [`Design::size`].
    pub fn expand(
        kind: DesignKind,
        factors: &[Factor],
        samples: u64,
        seed: u64,
        scheme: SaltelliScheme,
    ) -> Result<Design, ConfigError> {
        let scheme = if kind == DesignKind::Saltelli { scheme } else { SaltelliScheme::default() };
        let DesignSize { n_grid, n_samples } = Design::size(kind, factors, samples, scheme)?;
        let total = n_grid * n_samples;
        let n_factors = factors.len();
        let grid: Vec<Vec<f64>> = factors
            .iter()
            .map(|f| match &f.kind {
                FactorKind::Grid { values } => values.clone(),
                _ => Vec::new(),
            })
            .collect();
        let sampled: Vec<usize> = (0..n_factors).filter(|&i| factors[i].is_sampled()).collect();
        let d = sampled.len();
        let n = samples as usize;
        let seed32 = (splitmix64(seed) >> 32) as u32;
        let saltelli_n = if kind == DesignKind::Saltelli { n } else { 0 };
        // u-matrix: n_samples × d
        let mut u = vec![0.0; n_samples * d];
        match kind {
            DesignKind::Grid => {}
            DesignKind::Random => {
                let mut rng = ChaCha8Rng::seed_from_u64(splitmix64(seed ^ DESIGN_SALT));
                for x in u.iter_mut() {
                    *x = rng.random::<f64>();
                }
            }
            DesignKind::Lhs => {
                let mut rng = ChaCha8Rng::seed_from_u64(splitmix64(seed ^ DESIGN_SALT));
                for k in 0..d {
                    let mut perm: Vec<usize> = (0..n).collect();
                    for i in (1..n).rev() {
                        let j = rng.random_range(0..=i);
                        perm.swap(i, j);
                    }
                    for s in 0..n {
                        u[s * d + k] = (perm[s] as f64 + rng.random::<f64>()) / n as f64;
                    }
                }
            }
            DesignKind::Sobol => {
                for s in 0..n {
                    for k in 0..d {
                        u[s * d + k] = sobol(s, k, seed32);
                    }
                }
            }
            DesignKind::Saltelli => {
                let dims = scheme.dims(d);
                for j in 0..n {
                    for k in 0..d {
                        let a = sobol(j, k, seed32);
                        let b = sobol(j, d + k, seed32);
                        u[j * d + k] = a;
                        u[(n + j) * d + k] = b;
                        for i in 0..dims {
                            u[((2 + i) * n + j) * d + k] = if i == k { b } else { a };
                            if scheme.second_order {
                                u[((2 + dims + i) * n + j) * d + k] = if i == k { a } else { b };
                            }
                        }
                    }
                }
            }
        }
        let mut samples_m = vec![0.0; n_samples * n_factors];
        for s in 0..n_samples {
            for (k, &fi) in sampled.iter().enumerate() {
                let mut v = factors[fi].kind.transform(u[s * d + k]);
                if factors[fi].integer {
                    v = v.round();
                }
                samples_m[s * n_factors + fi] = v;
            }
        }
        let mut values = vec![0.0; total * n_factors];
        for p in 0..total {
            let (g, s) = (p / n_samples, p % n_samples);
            let row = &mut values[p * n_factors..(p + 1) * n_factors];
            let mut rem = g;
            for fi in (0..n_factors).rev() {
                if factors[fi].is_sampled() {
                    row[fi] = samples_m[s * n_factors + fi];
                } else {
                    let len = grid[fi].len();
                    row[fi] = grid[fi][rem % len];
                    rem /= len;
                }
            }
        }
        Ok(Design {
            kind,
            n_factors,
            grid,
            n_grid,
            n_samples,
            saltelli_n,
            saltelli: scheme,
            n_sampled: d,
            samples: samples_m,
            values,
        })
    }

    /// Number of design points.
    pub fn n_points(&self) -> usize {
        self.n_grid * self.n_samples
    }

    /// Factor values of a design point (file order).
    pub fn point(&self, p: u64) -> &[f64] {
        let p = p as usize;
        &self.values[p * self.n_factors..(p + 1) * self.n_factors]
    }

    /// Saltelli matrix name ("A", "B", "AB`i`") and row j of a design point.
    pub fn saltelli_of(&self, p: u64) -> Option<(String, u32)> {
        if self.kind != DesignKind::Saltelli || self.saltelli_n == 0 {
            return None;
        }
        let s = p as usize % self.n_samples;
        let (block, j) = (s / self.saltelli_n, s % self.saltelli_n);
        Some((self.saltelli.block_name(self.n_sampled, block), j as u32))
    }

    /// The design point whose scenario seed design point `p` runs on: `p` itself, except in
    /// a Saltelli design, where it is the point of the same grid point and row j in
    /// block A or B ([`SaltelliScheme::seed_block`]).
    pub fn seed_point(&self, p: u64) -> u64 {
        if self.kind != DesignKind::Saltelli || self.saltelli_n == 0 {
            return p;
        }
        let (n, samples) = (self.saltelli_n as u64, self.n_samples as u64);
        let (g, s) = (p / samples, p % samples);
        let (block, j) = (s / n, s % n);
        g * samples + self.saltelli.seed_block(self.n_sampled, block as usize) as u64 * n + j
    }

    /// Description for metadata.
    pub fn summary_json(&self) -> serde_json::Value {
        serde_json::json!({
            "kind": self.kind.as_str(),
            "n_grid_points": self.n_grid,
            "samples_per_grid_point": self.n_samples,
            "saltelli_base_n": self.saltelli_n,
            "saltelli_noise": self.saltelli.noise.as_str(),
            "saltelli_second_order": self.saltelli.second_order,
            "grid_values": self.grid,
        })
    }

    /// The sample matrix row `s` (factor order; grid columns are 0).
    pub fn sample_row(&self, s: usize) -> &[f64] {
        &self.samples[s * self.n_factors..(s + 1) * self.n_factors]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(path: &str, kind: FactorKind) -> Factor {
        Factor { path: path.into(), column: path.replace('.', "_"), integer: false, kind }
    }

    #[test]
    fn normal_quantile() {
        assert!((inverse_normal_cdf(0.975) - 1.959963984540054).abs() < 1e-8);
        assert!((inverse_normal_cdf(0.01) + 2.3263478740408408).abs() < 1e-8);
        assert_eq!(inverse_normal_cdf(0.5), 0.0);
    }

    #[test]
    fn grid_crosses_samples_and_lhs_stratifies() {
        let fs = vec![
            f("plant.a", FactorKind::Grid { values: vec![1.0, 2.0] }),
            f("plant.b", FactorKind::Uniform { low: 0.0, high: 1.0 }),
        ];
        let d = Design::expand(DesignKind::Lhs, &fs, 10, 3, SaltelliScheme::default()).unwrap();
        assert_eq!(d.n_points(), 20);
        assert_eq!(d.point(0)[0], 1.0);
        assert_eq!(d.point(10)[0], 2.0);
        assert_eq!(d.point(3)[1], d.point(13)[1]);
        let mut strata: Vec<usize> = (0..10).map(|p| (d.point(p)[1] * 10.0) as usize).collect();
        strata.sort();
        assert_eq!(strata, (0..10).collect::<Vec<_>>());
    }

    #[test]
    fn sizes_are_checked_before_anything_is_allocated() {
        let many: Vec<Factor> =
            (0..20).map(|i| f(&format!("plant.f{i}"), FactorKind::Uniform { low: 0.0, high: 1.0 })).collect();
        assert_eq!(
            Design::size(DesignKind::Random, &many, 800_000, SaltelliScheme::default()).unwrap().n_points(),
            800_000
        );
        let table = Design::size(DesignKind::Random, &many, 900_000, SaltelliScheme::default()).unwrap_err();
        assert!(table.key == "study.factors" && table.reason.contains("18000000 values"), "{table}");
        assert_eq!(
            Design::size(DesignKind::Lhs, &many[..1], u64::MAX, SaltelliScheme::default()).unwrap_err().key,
            "study.samples"
        );
    }

    #[test]
    fn saltelli_layout() {
        let fs = vec![
            f("plant.a", FactorKind::Uniform { low: 0.0, high: 1.0 }),
            f("plant.b", FactorKind::Uniform { low: 0.0, high: 1.0 }),
        ];
        let d = Design::expand(DesignKind::Saltelli, &fs, 8, 1, SaltelliScheme::default()).unwrap();
        assert_eq!(d.n_points(), 8 * 4);
        for j in 0..8u64 {
            let (a, b, ab0, ab1) = (d.point(j), d.point(8 + j), d.point(16 + j), d.point(24 + j));
            assert_eq!(ab0, &[b[0], a[1]]);
            assert_eq!(ab1, &[a[0], b[1]]);
            for p in [j, 8 + j, 16 + j, 24 + j] {
                assert_eq!(d.seed_point(p), j, "shared: every matrix on A's seed");
            }
        }
        assert_eq!(d.saltelli_of(17), Some(("AB0".to_string(), 1)));
        // the seed as a factor, with the B_A^i: blocks A, B, AB0, AB1, AB2 (seed), BA0, BA1, BA2
        let scheme = SaltelliScheme { noise: SaltelliNoise::Factor, second_order: true };
        let d = Design::expand(DesignKind::Saltelli, &fs, 8, 1, scheme).unwrap();
        assert_eq!(d.n_points(), 8 * (2 * 3 + 2));
        let block = |b: u64, j: u64| d.point(b * 8 + j);
        for j in 0..8u64 {
            let (a, b) = (block(0, j), block(1, j));
            assert_eq!((block(2, j), block(3, j), block(4, j)), (&[b[0], a[1]][..], &[a[0], b[1]][..], a));
            assert_eq!((block(5, j), block(6, j), block(7, j)), (&[a[0], b[1]][..], &[b[0], a[1]][..], b));
            let seeds: Vec<u64> = (0..8).map(|k| d.seed_point(k * 8 + j)).collect();
            assert_eq!(seeds, [j, 8 + j, j, j, 8 + j, 8 + j, 8 + j, j]);
        }
        for b in 0..8 {
            assert_eq!(scheme.block_of(2, &scheme.block_name(2, b)), Some(b));
        }
        assert_eq!(d.saltelli_of(7 * 8 + 3), Some(("BA2".to_string(), 3)));
    }
}
