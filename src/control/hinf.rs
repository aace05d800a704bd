//! Nonlinear H∞ inverse-optimal sliding-mode tracking controller (paper §2.1, eq. 12–25,
//! 58–60; Johansson 1990; Chen, Lee & Feng 1994).
//!
//! Error x = [q̃̇; q̃] with q̃ = q_m ⊖ q_d ([`Plant::config_error`]) and q̃̇ = v_m − v_d.
//! Weights Q = diag(Q1, Q2), control weight R, attenuation γ; existence needs
//! R̃ = R⁻¹ − γ⁻² I ≻ 0, i.e. γ > √λ_max(R).
//!
//! Factors (`factor`): `sqrt`: T11 = R̃^{−1/2} Q1^{1/2}, T12 = R̃^{−1/2} Q2^{1/2},
//! K = Q1^{1/2} Q2^{1/2} (Q1, Q2 must commute); `cholesky`: T11 = L_R̃^{−T} L1ᵀ,
//! T12 = L_R̃^{−T} L2ᵀ, K = L1 L2ᵀ (L1 L2ᵀ must be symmetric, e.g. diagonal Q1, Q2).
//! Both satisfy T11ᵀ R̃ T11 = Q1, T12ᵀ R̃ T12 = Q2, T11ᵀ R̃ T12 = K. Sliding variable
//! s = T11 q̃̇ + T12 q̃, Λ = T11⁻¹ T12.
//!
//! Forms (`form`):
//! - `johansson`: τ = H0 (q̈_d − Λ q̃̇) + C0 q̇ + H0 T11⁻¹ H0⁻¹ (u − C0 s), u = −R⁻¹ s,
//!   which makes H0 ṡ + C0 s = u on the nominal model; then P = T0ᵀ diag(H, K) T0
//!   (T0 = [[T11, T12], [0, I]]) solves Ṗ + PA + AᵀP + Q − P B R̃ Bᵀ P = 0.
//! - `computed-torque`: τ = H0 (q̈_d + u) + C0 q̇, u = −R⁻¹ Bᵀ P x, P the stabilising
//!   CARE solution for A = [[0, 0], [I, 0]], B = [I; 0] ([`crate::control::care`]).
//! - `paper-literal` (eq. 12 with eq. 60): τ = H0 (q̈_d + u) + C0 q̇_d,
//!   u = −R⁻¹ (T11 q̃̇ + T12 q̃).
//! - `lmi`: the computed-torque law with a given state-feedback gain, u = K [q̃̇; q̃]
//!   (`k`, n × 2n, e.g. from `detumble synth`, [`crate::control::lmi`]): on the nominal
//!   plant the error system is the one it was synthesised for. The weights and γ are unused.
//!
//! The torque low-pass filter of the paper is the closed loop's, not this controller's.

// `!(x < bound)` on purpose throughout: a NaN must fail the check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::{Cholesky, DMatrix, SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::config_error::{ConfigError, check};
use crate::control::care::{hinf_quadratic_weight, solve_care};
use crate::control::{Controller, Measurement, RefPoint};
use crate::model::Plant;

/// Which torque law (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum HinfForm {
    /// Johansson's exact sliding-variable law (H∞ optimal for the nonlinear error system).
    #[default]
    Johansson,
    /// Computed torque with the CARE gain of the double integrator.
    ComputedTorque,
    /// What eq. 12 with eq. 60's gains computes (reproduces the paper).
    PaperLiteral,
    /// Computed torque with a given (LMI-synthesised) gain `k`.
    Lmi,
}

/// How T11, T12, K are factored from R̃, Q1, Q2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum HinfFactor {
    /// Symmetric square roots (Q1, Q2 must commute).
    #[default]
    Sqrt,
    /// Cholesky factors (L1 L2ᵀ must be symmetric).
    Cholesky,
}

/// Named parameter sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HinfPreset {
    /// Eq. 59–60 read consistently: paper-literal, Q1 = I, Q2 = 900 I (Q2^{1/2} = 30 I),
    /// R = I, γ = 1.9.
    Paper,
}

/// A weight matrix: a scalar (× I), one value per coordinate (diagonal), or a full
/// symmetric positive-definite matrix (rows).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Weight {
    /// w · I.
    Scalar(f64),
    /// diag(w_1 … w_n).
    PerCoordinate(Vec<f64>),
    /// A full n × n matrix, row by row.
    Matrix(Vec<Vec<f64>>),
}

impl Weight {
    /// The n × n matrix, or why not.
    pub fn to_matrix(&self, key: &str, n: usize) -> Result<DMatrix<f64>, ConfigError> {
        let m = match self {
            Weight::Scalar(w) => DMatrix::identity(n, n) * *w,
            Weight::PerCoordinate(w) => {
                check::length(key, w.len(), n)?;
                DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(w))
            }
            Weight::Matrix(rows) => {
                check::length(key, rows.len(), n)?;
                for (i, row) in rows.iter().enumerate() {
                    check::length(&format!("{key}[{i}]"), row.len(), n)?;
                }
                DMatrix::from_fn(n, n, |i, j| rows[i][j])
            }
        };
        if m.iter().any(|x| !x.is_finite()) {
            return Err(ConfigError::new(key, "must be finite"));
        }
        let asym = (&m - m.transpose()).norm();
        if asym > 1e-12 * m.norm() {
            return Err(ConfigError::new(key, format!("must be symmetric (‖W − Wᵀ‖ = {asym:e})")));
        }
        let min_eig = m.clone().symmetric_eigen().eigenvalues.min();
        if !(min_eig > 0.0) {
            return Err(ConfigError::new(key, format!("must be positive definite (smallest eigenvalue {min_eig:e})")));
        }
        Ok(m)
    }
}

/// Parameters of the H∞ controller. Unset fields take the preset's value, else the default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct HinfParams {
    /// Named parameter set (`"paper"`); explicit fields override it. Default: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<HinfPreset>,
    /// Torque law: `"johansson"` | `"computed-torque"` | `"paper-literal"`.
    /// Default `"johansson"` (`"paper-literal"` with the paper preset).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub form: Option<HinfForm>,
    /// Factorisation of T11, T12, K: `"sqrt"` | `"cholesky"`. Default `"sqrt"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub factor: Option<HinfFactor>,
    /// Velocity-error weight Q1 on q̃̇ (per (rad/s)² or (m/s)²): scalar, per-coordinate
    /// list or full SPD matrix. Default 1 (× I).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q1: Option<Weight>,
    /// Position-error weight Q2 on q̃ (per rad² or m²); Q2^{1/2} is the paper's R1 (eq. 59).
    /// Default 900 (× I).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q2: Option<Weight>,
    /// Control weight R on u (per (rad/s²)² for the computed-torque forms, per (N·m)² for
    /// `johansson`); needs γ > √λ_max(R). Default 1 (× I).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r: Option<Weight>,
    /// Attenuation level γ (dimensionless, > √λ_max(R)). Default 1.9.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gamma: Option<f64>,
    /// State-feedback gain K of `form = "lmi"`, u = K [q̃̇; q̃] (per s², per s), n rows of
    /// 2n values (the `k` of `detumble synth`'s gain.toml). Required by that form, refused by the others.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k: Option<Vec<Vec<f64>>>,
}

/// The resolved design matrices (n × n each).
#[derive(Debug, Clone)]
pub struct HinfDesign {
    /// Effective form.
    pub form: HinfForm,
    /// Effective factorisation.
    pub factor: HinfFactor,
    /// γ.
    pub gamma: f64,
    /// Q1, Q2, R.
    pub q1: DMatrix<f64>,
    /// Position weight.
    pub q2: DMatrix<f64>,
    /// Control weight.
    pub r: DMatrix<f64>,
    /// R̃ = R⁻¹ − γ⁻² I.
    pub r_tilde: DMatrix<f64>,
    /// T11, T12 (eq. 20–24).
    pub t11: DMatrix<f64>,
    /// T12.
    pub t12: DMatrix<f64>,
    /// K = T11ᵀ R̃ T12 (symmetric positive definite for `johansson`).
    pub k: DMatrix<f64>,
    /// The state-feedback gain of `lmi` (n × 2n), checked: A + B K Hurwitz on the nominal plant.
    pub lmi_gain: Option<DMatrix<f64>>,
}

fn sym_sqrt(m: &DMatrix<f64>) -> DMatrix<f64> {
    let e = m.clone().symmetric_eigen();
    let d = e.eigenvalues.map(|x| x.max(0.0).sqrt());
    &e.eigenvectors * DMatrix::from_diagonal(&d) * e.eigenvectors.transpose()
}

impl HinfParams {
    /// The paper preset.
    pub fn paper() -> Self {
        HinfParams { preset: Some(HinfPreset::Paper), ..Default::default() }
    }

    /// Effective torque law.
    pub fn effective_form(&self) -> HinfForm {
        self.form.unwrap_or(match self.preset {
            Some(HinfPreset::Paper) => HinfForm::PaperLiteral,
            None => HinfForm::Johansson,
        })
    }

    /// Check everything for an n-DOF plant; `prefix` is the dotted key of this table.
    pub fn validate(&self, prefix: &str, n: usize) -> Result<(), ConfigError> {
        self.design(prefix, n).map(|_| ())
    }

    /// Resolve and check the design matrices for an n-DOF plant.
    pub fn design(&self, prefix: &str, n: usize) -> Result<HinfDesign, ConfigError> {
        let key = |f: &str| {
            if prefix.is_empty() { f.to_string() } else { format!("{prefix}.{f}") }
        };
        let form = self.effective_form();
        let factor = self.factor.unwrap_or_default();
        let gamma = self.gamma.unwrap_or(1.9);
        check::positive(&key("gamma"), gamma)?;
        let q1 = self.q1.clone().unwrap_or(Weight::Scalar(1.0)).to_matrix(&key("q1"), n)?;
        let q2 = self.q2.clone().unwrap_or(Weight::Scalar(900.0)).to_matrix(&key("q2"), n)?;
        let r = self.r.clone().unwrap_or(Weight::Scalar(1.0)).to_matrix(&key("r"), n)?;

        // Feasibility: R⁻¹ − γ⁻² I ≻ 0 ⇔ γ² > λ_max(R).
        let lambda_max_r = r.clone().symmetric_eigen().eigenvalues.max();
        let gamma_min = lambda_max_r.sqrt();
        if !(gamma > gamma_min) {
            return Err(ConfigError::new(
                key("gamma"),
                format!(
                    "infeasible: γ = {gamma} is not above √λmax(R) = {gamma_min:.3}, the smallest feasible γ for this R (R⁻¹ − γ⁻²I must be positive definite)"
                ),
            ));
        }
        let r_inv = r.clone().try_inverse().ok_or_else(|| ConfigError::new(key("r"), "singular"))?;
        let r_tilde = &r_inv - DMatrix::<f64>::identity(n, n) / (gamma * gamma);
        let r_tilde = (&r_tilde + r_tilde.transpose()) * 0.5;

        let (t11, t12, k) = match factor {
            HinfFactor::Sqrt => {
                let rt_inv_sqrt = sym_sqrt(&r_tilde.clone().try_inverse().expect("R̃ ≻ 0"));
                let q1s = sym_sqrt(&q1);
                let q2s = sym_sqrt(&q2);
                (&rt_inv_sqrt * &q1s, &rt_inv_sqrt * &q2s, &q1s * &q2s)
            }
            HinfFactor::Cholesky => {
                let chol = |m: &DMatrix<f64>, f: &str| {
                    Cholesky::new(m.clone())
                        .map(|c| c.l())
                        .ok_or_else(|| ConfigError::new(key(f), "not positive definite"))
                };
                let lr = chol(&r_tilde, "r")?;
                let l1 = chol(&q1, "q1")?;
                let l2 = chol(&q2, "q2")?;
                let lr_inv_t = lr.try_inverse().expect("Cholesky factor invertible").transpose();
                (&lr_inv_t * l1.transpose(), &lr_inv_t * l2.transpose(), &l1 * l2.transpose())
            }
        };
        if form == HinfForm::Johansson {
            // P = T0ᵀ diag(H, K) T0 needs K symmetric positive definite.
            let asym = (&k - k.transpose()).norm() / k.norm();
            if asym > 1e-10 {
                let why = match factor {
                    HinfFactor::Sqrt => "factor \"sqrt\" needs Q1 and Q2 to commute",
                    HinfFactor::Cholesky => "factor \"cholesky\" needs L1 L2ᵀ symmetric (e.g. diagonal Q1, Q2)",
                };
                return Err(ConfigError::new(
                    key("factor"),
                    format!("{why}: K = T11ᵀ R̃ T12 is not symmetric (relative asymmetry {asym:.1e})"),
                ));
            }
        }
        let lmi_gain = lmi_gain(self.k.as_deref(), form, &key("k"), n)?;
        Ok(HinfDesign { form, factor, gamma, q1, q2, r, r_tilde, t11, t12, k, lmi_gain })
    }
}

/// The gain `k` of `form = "lmi"`: n rows of 2n finite values, and u = K x stabilising the
/// nominal error system, the double integrator A = [[0, 0], [I, 0]], B = [I; 0].
fn lmi_gain(k: Option<&[Vec<f64>]>, form: HinfForm, key: &str, n: usize) -> Result<Option<DMatrix<f64>>, ConfigError> {
    let rows = match (k, form) {
        (None, HinfForm::Lmi) => {
            return Err(ConfigError::new(key, "missing: form = \"lmi\" needs the gain (n rows of 2n values)"));
        }
        (None, _) => return Ok(None),
        (Some(_), f) if f != HinfForm::Lmi => return Err(ConfigError::new(key, "only for form = \"lmi\"")),
        (Some(rows), _) => rows,
    };
    check::length(key, rows.len(), n)?;
    for (i, row) in rows.iter().enumerate() {
        check::length(&format!("{key}[{i}]"), row.len(), 2 * n)?;
    }
    let gain = DMatrix::from_fn(n, 2 * n, |i, j| rows[i][j]);
    if gain.iter().any(|x| !x.is_finite()) {
        return Err(ConfigError::new(key, "must be finite"));
    }
    let mut closed = DMatrix::<f64>::zeros(2 * n, 2 * n);
    closed.view_mut((n, 0), (n, n)).fill_with_identity();
    closed.view_mut((0, 0), (n, 2 * n)).copy_from(&gain);
    let abscissa = crate::control::lmi::analysis::spectral_abscissa(&closed);
    if !(abscissa < 0.0) {
        return Err(ConfigError::new(
            key,
            format!(
                "does not stabilise the nominal error system (largest real part of an eigenvalue of A + B K: {abscissa:.4} 1/s)"
            ),
        ));
    }
    Ok(Some(gain))
}

impl HinfDesign {
    /// The gains (kv, kp) of u = −(kv q̃̇ + kp q̃): R⁻¹ T11, R⁻¹ T12 for `johansson` and
    /// `paper-literal`, R⁻¹ P11, R⁻¹ P12 of the CARE solution for `computed-torque`, −K's
    /// two halves for `lmi`.
    pub fn feedback(&self) -> Result<(DMatrix<f64>, DMatrix<f64>), String> {
        let n = self.q1.nrows();
        let r_inv = self.r.clone().try_inverse().ok_or("R singular")?;
        Ok(match self.form {
            HinfForm::Johansson | HinfForm::PaperLiteral => (&r_inv * &self.t11, &r_inv * &self.t12),
            HinfForm::ComputedTorque => {
                let p = self.computed_torque_riccati().map_err(|e| e.to_string())?;
                (&r_inv * p.view((0, 0), (n, n)), &r_inv * p.view((0, n), (n, n)))
            }
            HinfForm::Lmi => {
                let gain = self.lmi_gain.as_ref().expect("checked by design()");
                (-gain.columns(0, n), -gain.columns(n, n))
            }
        })
    }

    /// The state feedback u = K [q̃̇; q̃] (n × 2n) of the outer loop, for the forms where it
    /// is linear (`computed-torque`, `paper-literal`, `lmi`: the acceleration command of a
    /// computed-torque law); `None` for `johansson`, whose command depends on H(q).
    pub fn linear_gain(&self) -> Option<Result<DMatrix<f64>, String>> {
        if self.form == HinfForm::Johansson {
            return None;
        }
        Some(self.feedback().map(|(kv, kp)| {
            let n = kv.nrows();
            DMatrix::from_fn(n, 2 * n, |i, j| if j < n { -kv[(i, j)] } else { -kp[(i, j - n)] })
        }))
    }

    /// The stabilising CARE solution (2n × 2n) of the double integrator
    /// A = [[0, 0], [I, 0]], B = [I; 0] with Q = diag(Q1, Q2) and S = B R̃ Bᵀ.
    pub fn computed_torque_riccati(&self) -> Result<DMatrix<f64>, crate::control::care::CareError> {
        let n = self.q1.nrows();
        let mut a = DMatrix::<f64>::zeros(2 * n, 2 * n);
        a.view_mut((n, 0), (n, n)).fill_with_identity();
        let mut b = DMatrix::<f64>::zeros(2 * n, n);
        b.view_mut((0, 0), (n, n)).fill_with_identity();
        let s = hinf_quadratic_weight(&b, &self.r, self.gamma).expect("R invertible");
        Ok(solve_care(&a, &s, &self.block_q())?.p)
    }

    /// Q = diag(Q1, Q2).
    pub fn block_q(&self) -> DMatrix<f64> {
        let n = self.q1.nrows();
        let mut q = DMatrix::<f64>::zeros(2 * n, 2 * n);
        q.view_mut((0, 0), (n, n)).copy_from(&self.q1);
        q.view_mut((n, n), (n, n)).copy_from(&self.q2);
        q
    }

    /// T0 = [[T11, T12], [0, I]].
    pub fn t0(&self) -> DMatrix<f64> {
        let n = self.q1.nrows();
        let mut t0 = DMatrix::<f64>::identity(2 * n, 2 * n);
        t0.view_mut((0, 0), (n, n)).copy_from(&self.t11);
        t0.view_mut((0, n), (n, n)).copy_from(&self.t12);
        t0
    }

    /// Johansson's P = T0ᵀ diag(H, K) T0 for the inertia `h`.
    pub fn johansson_p(&self, h: &DMatrix<f64>) -> DMatrix<f64> {
        let n = self.q1.nrows();
        let mut d = DMatrix::<f64>::zeros(2 * n, 2 * n);
        d.view_mut((0, 0), (n, n)).copy_from(h);
        d.view_mut((n, n), (n, n)).copy_from(&self.k);
        let t0 = self.t0();
        t0.transpose() * d * t0
    }

    /// The linear error system of the `johansson` pre-compensation with constant inertia
    /// `h` and C = 0: ẋ = A x + B (u + w), A = [[−Λ, 0], [I, 0]], B = [T11⁻¹ H⁻¹; 0].
    pub fn johansson_error_system(&self, h: &DMatrix<f64>) -> (DMatrix<f64>, DMatrix<f64>) {
        let n = self.q1.nrows();
        let t11_inv = self.t11.clone().try_inverse().expect("T11 invertible");
        let lambda = &t11_inv * &self.t12;
        let mut a = DMatrix::<f64>::zeros(2 * n, 2 * n);
        a.view_mut((0, 0), (n, n)).copy_from(&(-lambda));
        a.view_mut((n, 0), (n, n)).fill_with_identity();
        let mut b = DMatrix::<f64>::zeros(2 * n, n);
        b.view_mut((0, 0), (n, n)).copy_from(&(t11_inv * h.clone().try_inverse().expect("H invertible")));
        (a, b)
    }
}

fn to_static<const N: usize>(m: &DMatrix<f64>) -> SMatrix<f64, N, N> {
    SMatrix::<f64, N, N>::from_fn(|i, j| m[(i, j)])
}

/// The H∞ controller on an N-DOF plant with nominal model `P` (stateless: `state_len` 0).
#[derive(Debug, Clone)]
pub struct Hinf<const N: usize, P: Plant<N>> {
    form: HinfForm,
    nominal: P,
    /// T11, T12, T11⁻¹, Λ = T11⁻¹ T12, R⁻¹.
    t11: SMatrix<f64, N, N>,
    t12: SMatrix<f64, N, N>,
    t11_inv: SMatrix<f64, N, N>,
    lambda: SMatrix<f64, N, N>,
    r_inv: SMatrix<f64, N, N>,
    /// u = −(kv q̃̇ + kp q̃) for `computed-torque` and `paper-literal`.
    kv: SMatrix<f64, N, N>,
    kp: SMatrix<f64, N, N>,
    design: HinfDesign,
}

impl<const N: usize, P: Plant<N>> Hinf<N, P> {
    /// Validate `params` for N coordinates and precompute every gain. Error keys are
    /// relative to the controller's table (`gamma`, `q1`, …).
    pub fn new(params: &HinfParams, nominal: P) -> Result<Self, ConfigError> {
        Self::with_prefix(params, nominal, "")
    }

    /// As [`Hinf::new`], errors keyed under `prefix`.
    pub fn with_prefix(params: &HinfParams, nominal: P, prefix: &str) -> Result<Self, ConfigError> {
        let design = params.design(prefix, N)?;
        let t11 = to_static::<N>(&design.t11);
        let t12 = to_static::<N>(&design.t12);
        let whole = if prefix.is_empty() { "form" } else { prefix };
        let t11_inv = t11.try_inverse().ok_or_else(|| ConfigError::new(whole, "T11 singular"))?;
        let lambda = t11_inv * t12;
        let r_inv = to_static::<N>(&design.r).try_inverse().ok_or_else(|| ConfigError::new(whole, "R singular"))?;
        let (kv, kp) = design.feedback().map_err(|reason| ConfigError::new(whole, reason))?;
        let (kv, kp) = (to_static::<N>(&kv), to_static::<N>(&kp));
        Ok(Hinf { form: design.form, nominal, t11, t12, t11_inv, lambda, r_inv, kv, kp, design })
    }

    /// The resolved design (weights and factors).
    pub fn design(&self) -> &HinfDesign {
        &self.design
    }

    /// Torque law in use.
    pub fn form(&self) -> HinfForm {
        self.form
    }

    /// Feedback gains (K_v, K_p) of u = −(K_v q̃̇ + K_p q̃); for `johansson`, u = −R⁻¹ s
    /// = −(R⁻¹T11 q̃̇ + R⁻¹T12 q̃).
    pub fn gains(&self) -> (&SMatrix<f64, N, N>, &SMatrix<f64, N, N>) {
        (&self.kv, &self.kp)
    }

    /// Sliding slope Λ = T11⁻¹ T12.
    pub fn lambda(&self) -> &SMatrix<f64, N, N> {
        &self.lambda
    }

    /// The nominal model.
    pub fn nominal(&mut self) -> &mut P {
        &mut self.nominal
    }

    /// Sliding variable s = T11 q̃̇ + T12 q̃.
    pub fn sliding_variable(&self, e: &SVector<f64, N>, e_dot: &SVector<f64, N>) -> SVector<f64, N> {
        self.t11 * e_dot + self.t12 * e
    }
}

/// H⁻¹ y by Cholesky, LU if H lost definiteness (NaN if singular: the loop flags divergence).
fn solve_inertia<const N: usize>(h: &SMatrix<f64, N, N>, y: &SVector<f64, N>) -> SVector<f64, N> {
    match Cholesky::new(*h) {
        Some(c) => c.solve(y),
        None => h.try_inverse().map(|hi| hi * y).unwrap_or_else(|| SVector::repeat(f64::NAN)),
    }
}

impl<const N: usize, P: Plant<N>> Controller<N> for Hinf<N, P> {
    fn state_len(&self) -> usize {
        0
    }

    fn init_state(&mut self, _meas: &Measurement<N>, _r: &RefPoint<N>, _x: &mut [f64]) {}

    fn command(&mut self, meas: &Measurement<N>, r: &RefPoint<N>, _x: &[f64]) -> SVector<f64, N> {
        let e = self.nominal.config_error(meas.q, &r.q);
        let e_dot = meas.v - r.v;
        let (q, v) = (meas.q, &meas.v);
        // H0 x + C0 w through the nominal model's inverse dynamics (one recursive pass on
        // a multibody plant: no C matrix is formed)
        match self.form {
            HinfForm::Johansson => {
                let s = self.t11 * e_dot + self.t12 * e;
                let u = -(self.r_inv * s);
                let h = self.nominal.mass_matrix(q);
                let c_s = self.nominal.inertial_force(q, v, &SVector::zeros(), &s);
                let y = solve_inertia(&h, &(u - c_s));
                self.nominal.inertial_force(q, v, &(r.a - self.lambda * e_dot + self.t11_inv * y), v)
            }
            HinfForm::ComputedTorque | HinfForm::Lmi => {
                let u = -(self.kv * e_dot + self.kp * e);
                self.nominal.inertial_force(q, v, &(r.a + u), v)
            }
            HinfForm::PaperLiteral => {
                let u = -(self.kv * e_dot + self.kp * e);
                self.nominal.inertial_force(q, v, &(r.a + u), &r.v)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::care::hinf_quadratic_weight;
    use crate::lane::LaneMask;
    use crate::model::acceleration_or_fault;

    /// H(q) = H_c + Σ-coupled cos terms (SPD), C(q, v) an arbitrary q-, v-dependent matrix.
    #[derive(Debug, Clone)]
    struct TestPlant<const N: usize> {
        hc: SMatrix<f64, N, N>,
        coupling: f64,
    }

    impl<const N: usize> TestPlant<N> {
        fn new(hc: SMatrix<f64, N, N>, coupling: f64) -> Self {
            TestPlant { hc, coupling }
        }
    }

    impl<const N: usize> Plant<N> for TestPlant<N> {
        fn nq(&self) -> usize {
            N
        }
        fn coordinate_names(&self) -> Vec<String> {
            (0..N).map(|i| format!("q_{}", i + 1)).collect()
        }
        fn neutral_config(&self, q: &mut [f64]) {
            q.fill(0.0)
        }
        fn mass_matrix(&mut self, q: &[f64]) -> SMatrix<f64, N, N> {
            // cos(q_i − q_j) = c cᵀ + s sᵀ is PSD.
            self.hc + SMatrix::<f64, N, N>::from_fn(|i, j| self.coupling * (q[i] - q[j]).cos())
        }
        fn coriolis_matrix(&mut self, q: &[f64], v: &SVector<f64, N>) -> SMatrix<f64, N, N> {
            SMatrix::<f64, N, N>::from_fn(|i, j| {
                self.coupling * (q[i] - q[j]).sin() * v[j] + 0.1 * (i as f64 - j as f64)
            })
        }
        fn acceleration(
            &mut self,
            q: &[f64],
            v: &SVector<f64, N>,
            tau: &SVector<f64, N>,
        ) -> (SVector<f64, N>, LaneMask) {
            let h = self.mass_matrix(q);
            let c = self.coriolis_matrix(q, v);
            acceleration_or_fault(Cholesky::new(h).map(|ch| ch.solve(&(tau - c * v))))
        }
        fn config_rate(&self, _q: &[f64], v: &SVector<f64, N>, dq: &mut [f64]) {
            dq.copy_from_slice(v.as_slice())
        }
        fn config_error(&self, q: &[f64], q_ref: &[f64]) -> SVector<f64, N> {
            SVector::<f64, N>::from_fn(|i, _| q[i] - q_ref[i])
        }
        fn retract(&self, q: &[f64], delta: &SVector<f64, N>, out: &mut [f64]) {
            for i in 0..N {
                out[i] = q[i] + delta[i];
            }
        }
    }

    fn lcg(seed: u64) -> impl FnMut() -> f64 {
        let mut x = seed;
        move || {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((x >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        }
    }

    fn random_spd<const N: usize>(seed: u64, scale: f64) -> SMatrix<f64, N, N> {
        let mut r = lcg(seed);
        let m = SMatrix::<f64, N, N>::from_fn(|_, _| r());
        (m * m.transpose() + SMatrix::<f64, N, N>::identity() * 0.5) * scale
    }

    fn as_rows(m: &DMatrix<f64>) -> Weight {
        Weight::Matrix((0..m.nrows()).map(|i| m.row(i).iter().copied().collect()).collect())
    }

    /// Commuting non-diagonal Q1, Q2: same eigenvectors.
    fn commuting_pair(n: usize, seed: u64) -> (DMatrix<f64>, DMatrix<f64>) {
        let mut r = lcg(seed);
        let u = DMatrix::from_fn(n, n, |_, _| r()).qr().q();
        let d1 = nalgebra::DVector::from_fn(n, |i, _| 1.0 + 0.3 * i as f64);
        let d2 = nalgebra::DVector::from_fn(n, |i, _| 900.0 / (1.0 + i as f64));
        (&u * DMatrix::from_diagonal(&d1) * u.transpose(), &u * DMatrix::from_diagonal(&d2) * u.transpose())
    }

    #[test]
    fn paper_literal_gains() {
        let c = Hinf::<13, _>::new(&HinfParams::paper(), TestPlant::<13>::new(SMatrix::identity(), 0.0)).unwrap();
        assert_eq!(c.form(), HinfForm::PaperLiteral);
        let (kv, kp) = c.gains();
        assert!(
            (kv[(0, 0)] - 1.176).abs() < 5e-4 && (kp[(3, 3)] - 35.28).abs() < 5e-3,
            "{} {}",
            kv[(0, 0)],
            kp[(3, 3)]
        );
        assert!(kv[(0, 1)].abs() < 1e-14);
    }

    #[test]
    fn computed_torque_gains_with_paper_weights() {
        let p = HinfParams { form: Some(HinfForm::ComputedTorque), ..HinfParams::paper() };
        let c = Hinf::<13, _>::new(&p, TestPlant::<13>::new(SMatrix::identity(), 0.0)).unwrap();
        let (kv, kp) = c.gains();
        let rt = 1.0 - 1.0 / 1.9f64.powi(2);
        let p12 = (900.0 / rt).sqrt();
        let p11 = ((1.0 + 2.0 * p12) / rt).sqrt();
        for i in 0..13 {
            assert!((kv[(i, i)] - p11).abs() < 1e-9 && (kp[(i, i)] - p12).abs() < 1e-9);
        }
        assert!((kv[(0, 0)] - 9.949).abs() < 5e-4 && (kp[(0, 0)] - 35.282).abs() < 5e-4);
        assert!(kv.norm() - kv.diagonal().norm() < 1e-9);
    }

    #[test]
    fn infeasible_gamma_names_the_smallest_feasible() {
        let p = HinfParams { r: Some(Weight::Scalar(30.0)), ..HinfParams::paper() };
        let err = p.validate("controllers.hinf", 13).unwrap_err();
        assert_eq!(err.key, "controllers.hinf.gamma");
        assert!(err.reason.contains("infeasible: γ = 1.9 is not above √λmax(R) = 5.477"), "{}", err.reason);
        assert!(err.reason.contains("the smallest feasible γ for this R"), "{}", err.reason);
        let ok = HinfParams { gamma: Some(5.5), ..p };
        assert!(ok.validate("controllers.hinf", 13).is_ok());
    }

    #[test]
    fn weights_parse_from_toml_and_reject_unknown_fields() {
        let p: HinfParams = toml::from_str("form = \"computed-torque\"\nfactor = \"cholesky\"\nq1 = 2\nq2 = [1.0, 4.0]\nr = [[1.0, 0.2], [0.2, 1.0]]\ngamma = 3.0").unwrap();
        assert_eq!(p.q1, Some(Weight::Scalar(2.0)));
        assert_eq!(p.q2, Some(Weight::PerCoordinate(vec![1.0, 4.0])));
        assert!(matches!(p.r, Some(Weight::Matrix(_))));
        p.validate("c", 2).unwrap();
        assert_eq!(p.validate("c", 3).unwrap_err().key, "c.q2");
        assert!(toml::from_str::<HinfParams>("gama = 2.0").is_err());
        let paper: HinfParams = toml::from_str("preset = \"paper\"").unwrap();
        assert_eq!(paper.effective_form(), HinfForm::PaperLiteral);
        let not_spd = HinfParams { q1: Some(Weight::PerCoordinate(vec![1.0, -1.0])), ..Default::default() };
        assert_eq!(not_spd.validate("c", 2).unwrap_err().key, "c.q1");
    }

    /// Inside an internally tagged enum (as the run config holds it), deny_unknown_fields
    /// still lets the tag through and rejects typos.
    #[test]
    fn parses_inside_a_tagged_enum() {
        #[derive(Debug, Deserialize)]
        #[serde(tag = "design", rename_all = "kebab-case")]
        enum Cfg {
            Hinf(HinfParams),
        }
        let Cfg::Hinf(p) =
            toml::from_str::<Cfg>("design = \"hinf\"\npreset = \"paper\"\nform = \"johansson\"").unwrap();
        assert_eq!(p.effective_form(), HinfForm::Johansson);
        assert!(toml::from_str::<Cfg>("design = \"hinf\"\ngamm = 2.0").is_err());
    }

    #[test]
    fn non_commuting_weights_rejected_for_sqrt_johansson() {
        let p = HinfParams {
            q1: Some(Weight::Matrix(vec![vec![2.0, 0.5], vec![0.5, 1.0]])),
            q2: Some(Weight::PerCoordinate(vec![1.0, 4.0])),
            ..Default::default()
        };
        let err = p.validate("c", 2).unwrap_err();
        assert_eq!(err.key, "c.factor");
        let cholesky_diag = HinfParams {
            factor: Some(HinfFactor::Cholesky),
            q1: Some(Weight::PerCoordinate(vec![2.0, 1.0])),
            r: Some(Weight::Matrix(vec![vec![1.0, 0.3], vec![0.3, 0.5]])),
            ..p
        };
        cholesky_diag.validate("c", 2).unwrap();
    }

    /// Johansson's P = T0ᵀ diag(H, K) T0 against the numerical CARE of the linear
    /// constant-H error system, non-diagonal weights.
    fn johansson_p_matches_care<const N: usize>(factor: HinfFactor, seed: u64) -> f64 {
        let mut rnd = lcg(seed + 99);
        let r = DMatrix::from_fn(N, N, |_, _| rnd());
        let r = (&r * r.transpose()) * 0.3 + DMatrix::identity(N, N) * 0.4;
        let (q1, q2) = match factor {
            HinfFactor::Sqrt => commuting_pair(N, seed),
            HinfFactor::Cholesky => (
                DMatrix::from_diagonal(&nalgebra::DVector::from_fn(N, |i, _| 1.0 + 0.5 * i as f64)),
                DMatrix::from_diagonal(&nalgebra::DVector::from_fn(N, |i, _| 100.0 + 40.0 * i as f64)),
            ),
        };
        let lam_max = r.clone().symmetric_eigen().eigenvalues.max();
        let gamma = 1.3 * lam_max.sqrt();
        let params = HinfParams {
            form: Some(HinfForm::Johansson),
            factor: Some(factor),
            q1: Some(as_rows(&q1)),
            q2: Some(as_rows(&q2)),
            r: Some(as_rows(&r)),
            gamma: Some(gamma),
            ..Default::default()
        };
        let design = params.design("c", N).unwrap();
        // T11 is not a multiple of the identity.
        let t = &design.t11;
        assert!((t - DMatrix::identity(N, N) * t[(0, 0)]).norm() > 1e-3 * t.norm());
        let h = DMatrix::from_fn(N, N, |i, j| random_spd::<N>(seed + 5, 2.0)[(i, j)]);
        let (a, b) = design.johansson_error_system(&h);
        let s = hinf_quadratic_weight(&b, &design.r, gamma).unwrap();
        let care = solve_care(&a, &s, &design.block_q()).unwrap();
        let pj = design.johansson_p(&h);
        let rel = (&care.p - &pj).norm() / pj.norm();
        let res = crate::control::care::care_residual(&a, &s, &design.block_q(), &pj);
        let scale = design.block_q().norm();
        eprintln!("n = {N}, {factor:?}: ‖P_care − P_J‖/‖P_J‖ = {rel:.2e}, residual(P_J)/‖Q‖ = {:.2e}", res / scale);
        assert!(rel < 1e-9, "relative ‖P_care − P_J‖ = {rel:e}");
        assert!(res < 1e-9 * scale, "Riccati residual of P_J {res:e}");
        rel
    }

    #[test]
    fn johansson_p_solves_hinf_riccati_n2_sqrt() {
        johansson_p_matches_care::<2>(HinfFactor::Sqrt, 1);
    }
    #[test]
    fn johansson_p_solves_hinf_riccati_n2_cholesky() {
        johansson_p_matches_care::<2>(HinfFactor::Cholesky, 2);
    }
    #[test]
    fn johansson_p_solves_hinf_riccati_n13_sqrt() {
        johansson_p_matches_care::<13>(HinfFactor::Sqrt, 3);
    }
    #[test]
    fn johansson_p_solves_hinf_riccati_n13_cholesky() {
        johansson_p_matches_care::<13>(HinfFactor::Cholesky, 4);
    }

    /// On the nominal model the Johansson law gives H ṡ + C s = u exactly, for any
    /// configuration-dependent H and C and non-scalar T11.
    #[test]
    fn johansson_law_gives_exact_sliding_dynamics() {
        const N: usize = 4;
        let mut plant = TestPlant::<N>::new(random_spd::<N>(11, 1.0), 0.7);
        let params = HinfParams {
            factor: Some(HinfFactor::Cholesky),
            q1: Some(Weight::PerCoordinate(vec![1.0, 2.0, 3.0, 0.5])),
            q2: Some(Weight::PerCoordinate(vec![100.0, 50.0, 900.0, 10.0])),
            r: Some(Weight::Matrix(vec![
                vec![1.0, 0.2, 0.0, 0.1],
                vec![0.2, 0.8, 0.1, 0.0],
                vec![0.0, 0.1, 1.2, 0.3],
                vec![0.1, 0.0, 0.3, 0.9],
            ])),
            gamma: Some(3.0),
            ..Default::default()
        };
        let mut ctrl = Hinf::<N, _>::new(&params, plant.clone()).unwrap();
        let mut rnd = lcg(5);
        for _ in 0..5 {
            let q: Vec<f64> = (0..N).map(|_| 2.0 * rnd()).collect();
            let v = SVector::<f64, N>::from_fn(|_, _| rnd());
            let rq: Vec<f64> = (0..N).map(|_| 2.0 * rnd()).collect();
            let r = RefPoint { q: rq.clone(), v: SVector::from_fn(|_, _| rnd()), a: SVector::from_fn(|_, _| rnd()) };
            let meas = Measurement { t: 0.0, q: &q, v };
            let tau = ctrl.command(&meas, &r, &[]);
            let qdd = plant.acceleration(&q, &v, &tau).0;
            let e = plant.config_error(&q, &rq);
            let ed = v - r.v;
            let edd = qdd - r.a;
            let s = ctrl.sliding_variable(&e, &ed);
            let s_dot = ctrl.t11 * edd + ctrl.t12 * ed;
            let u = -(ctrl.r_inv * s);
            let lhs = plant.mass_matrix(&q) * s_dot + plant.coriolis_matrix(&q, &v) * s;
            assert!((lhs - u).norm() < 1e-10 * u.norm().max(1.0), "{:e}", (lhs - u).norm());
        }
    }

    /// On the space robot, the law through the recursive H0 x + C0 w
    /// ([`Plant::inertial_force`]) is the law written with the 13 × 13 matrices H0, C0.
    #[test]
    fn forms_on_the_space_robot_match_the_matrix_law() {
        use crate::model::space_robot::{SpaceRobot, SpaceRobotMode};
        let mut rnd = lcg(17);
        for form in [HinfForm::Johansson, HinfForm::ComputedTorque, HinfForm::PaperLiteral] {
            let mut plant = SpaceRobot::paper(SpaceRobotMode::FreeFlying);
            let params = HinfParams { form: Some(form), ..HinfParams::paper() };
            let mut ctrl = Hinf::<13, _>::new(&params, plant.clone()).unwrap();
            let mut q0 = [0.0; 14];
            plant.neutral_config(&mut q0);
            for _ in 0..3 {
                let (mut q, mut rq) = ([0.0; 14], [0.0; 14]);
                plant.retract(&q0, &SVector::<f64, 13>::from_fn(|_, _| 0.4 * rnd()), &mut q);
                plant.retract(&q, &SVector::<f64, 13>::from_fn(|_, _| 0.05 * rnd()), &mut rq);
                let v = SVector::<f64, 13>::from_fn(|_, _| rnd());
                let r =
                    RefPoint { q: rq.to_vec(), v: SVector::from_fn(|_, _| rnd()), a: SVector::from_fn(|_, _| rnd()) };
                let tau = ctrl.command(&Measurement { t: 0.0, q: &q, v }, &r, &[]);
                let (h, c) = (plant.mass_matrix(&q), plant.coriolis_matrix(&q, &v));
                let (e, ed) = (plant.config_error(&q, &rq), v - r.v);
                let (kv, kp) = ctrl.gains();
                let u = -(kv * ed + kp * e);
                let expected = match form {
                    HinfForm::Johansson => {
                        let s = ctrl.sliding_variable(&e, &ed);
                        let y = h.cholesky().unwrap().solve(&(-(ctrl.r_inv * s) - c * s));
                        h * (r.a - ctrl.lambda * ed + ctrl.t11_inv * y) + c * v
                    }
                    HinfForm::PaperLiteral => h * (r.a + u) + c * r.v,
                    _ => h * (r.a + u) + c * v,
                };
                let rel = (tau - expected).norm() / expected.norm();
                assert!(rel < 1e-12, "{form:?}: relative difference {rel:e}");
            }
        }
    }

    /// On the nominal model the computed-torque and paper-literal laws give q̃̈ = u.
    #[test]
    fn computed_torque_and_paper_literal_error_dynamics() {
        const N: usize = 3;
        let mut plant = TestPlant::<N>::new(random_spd::<N>(3, 1.0), 0.5);
        for form in [HinfForm::ComputedTorque, HinfForm::PaperLiteral] {
            let p = HinfParams { form: Some(form), ..Default::default() };
            let mut ctrl = Hinf::<N, _>::new(&p, plant.clone()).unwrap();
            let q = [0.3, -0.2, 0.9];
            let v = SVector::<f64, N>::new(0.1, -0.4, 0.2);
            let rq = [0.25, -0.1, 1.0];
            let r = RefPoint {
                q: rq.to_vec(),
                v: SVector::<f64, N>::new(0.05, -0.3, 0.1),
                a: SVector::<f64, N>::new(0.2, 0.0, -0.1),
            };
            let tau = ctrl.command(&Measurement { t: 0.0, q: &q, v }, &r, &[]);
            let qdd = plant.acceleration(&q, &v, &tau).0;
            let e = plant.config_error(&q, &rq);
            let ed = v - r.v;
            let (kv, kp) = ctrl.gains();
            let u = -(kv * ed + kp * e);
            let mut expected = u;
            if form == HinfForm::PaperLiteral {
                // C0 q̇_d instead of C0 q̇ leaves −H⁻¹ C (q̇ − q̇_d).
                let h = plant.mass_matrix(&q);
                let c = plant.coriolis_matrix(&q, &v);
                expected -= h.try_inverse().unwrap() * c * ed;
            }
            assert!(((qdd - r.a) - expected).norm() < 1e-10, "{form:?}");
        }
    }
}
