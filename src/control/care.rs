//! Continuous algebraic Riccati equation (CARE), indefinite quadratic term allowed.
//!
//! Solves  Aᵀ P + P A + Q − P S P = 0  for the stabilising symmetric P (A − S P
//! Hurwitz), where S = B R⁻¹ Bᵀ − γ⁻² B Bᵀ may be indefinite (the H∞ game Riccati
//! equation of paper eq. 18, 58–60; S = B R⁻¹ Bᵀ is the LQR case).
//!
//! Method:
//! 1. Matrix sign function of the Hamiltonian 𝓗 = [[A, −S], [−Q, −Aᵀ]] by the Newton
//!    iteration Z ← (Z/c + c Z⁻¹)/2 with determinant scaling c = |det Z|^{1/(2n)}
//!    (Byers 1987; Gardiner & Laub 1986). The stable invariant subspace of 𝓗 is the
//!    kernel of sign(𝓗) + I, so P solves [W12; W22 + I] P = −[W11 + I; W21] (least squares).
//! 2. Newton–Kleinman refinement: (A − S P)ᵀ X + X (A − S P) = −Q − P S P, the Lyapunov
//!    equation solved through its Kronecker form (n ≤ ~30), kept while the residual falls.
//! 3. Verification: the eigenvalues of A − S P must all have negative real part.
//!
//! All work is on `DMatrix` and allocates: this runs once, at controller construction.

// `!(x < bound)` on purpose throughout: a NaN must fail the check.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::DMatrix;

/// Why no stabilising solution was returned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CareError {
    /// Inputs of inconsistent or non-square shape.
    #[error("size mismatch: {input} is {got:?}, required {required:?}")]
    SizeMismatch {
        /// Which input.
        input: &'static str,
        /// Its shape.
        got: (usize, usize),
        /// The shape required.
        required: (usize, usize),
    },
    /// The Hamiltonian has eigenvalues on (or numerically at) the imaginary axis, or its
    /// stable subspace is not a graph over the first n coordinates, or the result is
    /// not stabilising.
    #[error("no stabilising solution: {reason}")]
    NoStabilisingSolution {
        /// What failed.
        reason: String,
    },
    /// The sign iteration did not converge.
    #[error("sign iteration not converged after {iterations} iterations (relative change {change:e})")]
    NotConverged {
        /// Iterations used.
        iterations: usize,
        /// Last relative change ‖Z_{k+1} − Z_k‖₁ / ‖Z_{k+1}‖₁.
        change: f64,
    },
}

/// The stabilising solution and how it was found.
#[derive(Debug, Clone)]
pub struct CareSolution {
    /// Symmetric stabilising P.
    pub p: DMatrix<f64>,
    /// Frobenius norm of Aᵀ P + P A + Q − P S P.
    pub residual: f64,
    /// Sign-function iterations used.
    pub sign_iterations: usize,
    /// Newton–Kleinman refinement steps kept.
    pub newton_steps: usize,
    /// Largest real part among the eigenvalues of A − S P (< 0).
    pub max_closed_loop_real: f64,
}

/// S = B R⁻¹ Bᵀ − γ⁻² B Bᵀ (the H∞ game weight); `gamma = ∞` gives the LQR weight.
/// `None` when R is singular.
pub fn hinf_quadratic_weight(b: &DMatrix<f64>, r: &DMatrix<f64>, gamma: f64) -> Option<DMatrix<f64>> {
    let r_inv = r.clone().try_inverse()?;
    let m = r.nrows();
    let r_tilde = r_inv - DMatrix::<f64>::identity(m, m) / (gamma * gamma);
    Some(b * r_tilde * b.transpose())
}

/// Frobenius norm of the CARE residual Aᵀ P + P A + Q − P S P.
pub fn care_residual(a: &DMatrix<f64>, s: &DMatrix<f64>, q: &DMatrix<f64>, p: &DMatrix<f64>) -> f64 {
    (a.transpose() * p + p * a + q - p * s * p).norm()
}

fn check_square(input: &'static str, m: &DMatrix<f64>, n: usize) -> Result<(), CareError> {
    if m.shape() != (n, n) {
        return Err(CareError::SizeMismatch { input, got: m.shape(), required: (n, n) });
    }
    Ok(())
}

/// Matrix sign function of `z` by the determinant-scaled Newton iteration.
/// Returns sign(z) and the iteration count.
pub fn matrix_sign(mut z: DMatrix<f64>) -> Result<(DMatrix<f64>, usize), CareError> {
    const MAX_ITER: usize = 100;
    let dim = z.nrows() as f64;
    let mut change = f64::INFINITY;
    for k in 1..=MAX_ITER {
        let lu = z.clone().lu();
        let z_inv = lu.try_inverse().ok_or_else(|| CareError::NoStabilisingSolution {
            reason: "Hamiltonian iterate singular (eigenvalue at zero)".into(),
        })?;
        // log|det Z| from the LU diagonal, scaled; switch scaling off near convergence
        // so that the quadratic phase is not disturbed.
        let log_det: f64 = lu.u().diagonal().iter().map(|u| u.abs().ln()).sum();
        let c = if change > 1e-2 { (log_det / dim).exp() } else { 1.0 };
        let c = if c.is_finite() && c > 0.0 { c } else { 1.0 };
        let z_new = (&z / c + &z_inv * c) * 0.5;
        let norm1 = |m: &DMatrix<f64>| m.column_iter().map(|col| col.abs().sum()).fold(0.0, f64::max);
        change = norm1(&(&z_new - &z)) / norm1(&z_new);
        z = z_new;
        if !change.is_finite() {
            return Err(CareError::NoStabilisingSolution { reason: "sign iteration diverged".into() });
        }
        if change < 1e-13 {
            return Ok((z, k));
        }
    }
    if change < 1e-9 {
        // Stagnated at round-off level: good enough, Newton refines.
        return Ok((z, MAX_ITER));
    }
    Err(CareError::NotConverged { iterations: MAX_ITER, change })
}

/// Solve the continuous Lyapunov equation Fᵀ X + X F + G = 0 (Kronecker form; small n).
pub fn solve_lyapunov(f: &DMatrix<f64>, g: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let n = f.nrows();
    let eye = DMatrix::<f64>::identity(n, n);
    let ft = f.transpose();
    // vec(Fᵀ X) = (I ⊗ Fᵀ) vec X,  vec(X F) = (Fᵀ ⊗ I) vec X  (column-major vec).
    let k = eye.kronecker(&ft) + ft.kronecker(&eye);
    let rhs = DMatrix::from_column_slice(n * n, 1, (-g).as_slice());
    let x = k.lu().solve(&rhs)?;
    let x = DMatrix::from_column_slice(n, n, x.as_slice());
    Some((&x + x.transpose()) * 0.5)
}

/// The stabilising solution of Aᵀ P + P A + Q − P S P = 0 (S symmetric, indefinite allowed).
pub fn solve_care(a: &DMatrix<f64>, s: &DMatrix<f64>, q: &DMatrix<f64>) -> Result<CareSolution, CareError> {
    let n = a.nrows();
    check_square("A", a, n)?;
    check_square("S", s, n)?;
    check_square("Q", q, n)?;

    // Hamiltonian [[A, −S], [−Q, −Aᵀ]].
    let mut ham = DMatrix::<f64>::zeros(2 * n, 2 * n);
    ham.view_mut((0, 0), (n, n)).copy_from(a);
    ham.view_mut((0, n), (n, n)).copy_from(&(-s));
    ham.view_mut((n, 0), (n, n)).copy_from(&(-q));
    ham.view_mut((n, n), (n, n)).copy_from(&(-a.transpose()));

    let (w, sign_iterations) = matrix_sign(ham)?;
    let trace = w.trace();
    if trace.abs() > 0.5 {
        return Err(CareError::NoStabilisingSolution {
            reason: format!("Hamiltonian has unequal stable/unstable dimensions (trace of sign = {trace:.3})"),
        });
    }
    // [W12; W22 + I] P = −[W11 + I; W21]
    let eye = DMatrix::<f64>::identity(n, n);
    let mut lhs = DMatrix::<f64>::zeros(2 * n, n);
    lhs.view_mut((0, 0), (n, n)).copy_from(&w.view((0, n), (n, n)));
    lhs.view_mut((n, 0), (n, n)).copy_from(&(w.view((n, n), (n, n)) + &eye));
    let mut rhs = DMatrix::<f64>::zeros(2 * n, n);
    rhs.view_mut((0, 0), (n, n)).copy_from(&(-(w.view((0, 0), (n, n)) + &eye)));
    rhs.view_mut((n, 0), (n, n)).copy_from(&(-w.view((n, 0), (n, n))));
    let svd = lhs.svd(true, true);
    let sv_max = svd.singular_values.max();
    let sv_min = svd.singular_values.min();
    if !(sv_min > 1e-12 * sv_max) {
        return Err(CareError::NoStabilisingSolution {
            reason: format!("stable subspace is not a graph (condition {:.1e})", sv_max / sv_min),
        });
    }
    let p = svd.solve(&rhs, 0.0).map_err(|e| CareError::NoStabilisingSolution { reason: e.to_string() })?;
    let mut p = (&p + p.transpose()) * 0.5;
    let mut residual = care_residual(a, s, q, &p);

    // Newton–Kleinman refinement.
    let mut newton_steps = 0;
    for _ in 0..4 {
        let f = a - s * &p;
        let g = q + &p * s * &p;
        let Some(p_new) = solve_lyapunov(&f, &g) else {
            break;
        };
        let r_new = care_residual(a, s, q, &p_new);
        if r_new.is_finite() && r_new < residual {
            p = p_new;
            newton_steps += 1;
            let done = r_new > 0.5 * residual;
            residual = r_new;
            if done {
                break;
            }
        } else {
            break;
        }
    }

    let closed = a - s * &p;
    let max_closed_loop_real = closed.complex_eigenvalues().iter().map(|l| l.re).fold(f64::NEG_INFINITY, f64::max);
    if !(max_closed_loop_real < 0.0) {
        return Err(CareError::NoStabilisingSolution {
            reason: format!("A − S P has an eigenvalue with real part {max_closed_loop_real:e}"),
        });
    }
    Ok(CareSolution { p, residual, sign_iterations, newton_steps, max_closed_loop_real })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn relative_residual(a: &DMatrix<f64>, s: &DMatrix<f64>, q: &DMatrix<f64>, p: &DMatrix<f64>) -> f64 {
        let scale = q.norm() + 2.0 * (a.transpose() * p).norm() + (p * s * p).norm();
        care_residual(a, s, q, p) / scale
    }

    #[test]
    fn scalar_case_matches_closed_form() {
        // 2 a p + q − s p² = 0 → p = (a + √(a² + q s)) / s.
        for &(a, q, s) in &[(1.0, 2.0, 0.5), (-3.0, 0.1, 4.0), (0.0, 9.0, 0.25)] {
            let sol = solve_care(
                &DMatrix::from_element(1, 1, a),
                &DMatrix::from_element(1, 1, s),
                &DMatrix::from_element(1, 1, q),
            )
            .unwrap();
            let exact = (a + (a * a + q * s).sqrt()) / s;
            assert!((sol.p[(0, 0)] - exact).abs() < 1e-12 * exact.abs().max(1.0), "{} vs {exact}", sol.p[(0, 0)]);
        }
    }

    #[test]
    fn unstabilisable_scalar_is_rejected() {
        // a > 0, s = 0: nothing can stabilise.
        let r = solve_care(
            &DMatrix::from_element(1, 1, 1.0),
            &DMatrix::from_element(1, 1, 0.0),
            &DMatrix::from_element(1, 1, 1.0),
        );
        assert!(
            matches!(r, Err(CareError::NoStabilisingSolution { .. }) | Err(CareError::NotConverged { .. })),
            "{r:?}"
        );
    }

    #[test]
    fn indefinite_weight_with_too_small_gamma_is_rejected() {
        // Double integrator, R = 1, γ = 0.9 < 1: S = (1 − 1/γ²) B Bᵀ ≺ 0 → no stabilising P.
        let n = 1;
        let (a, b) = double_integrator(n);
        let s = hinf_quadratic_weight(&b, &DMatrix::identity(n, n), 0.9).unwrap();
        let q = DMatrix::<f64>::identity(2, 2);
        assert!(solve_care(&a, &s, &q).is_err());
    }

    /// A = [[0, 0], [I, 0]], B = [I; 0] on x = [q̃̇; q̃].
    fn double_integrator(n: usize) -> (DMatrix<f64>, DMatrix<f64>) {
        let mut a = DMatrix::<f64>::zeros(2 * n, 2 * n);
        a.view_mut((n, 0), (n, n)).fill_with_identity();
        let mut b = DMatrix::<f64>::zeros(2 * n, n);
        b.view_mut((0, 0), (n, n)).fill_with_identity();
        (a, b)
    }

    #[test]
    fn double_integrator_paper_weights_closed_form() {
        // Q1 = I, Q2 = 900 I, R = I, γ = 1.9: R̃ = 1 − 1/3.61.
        let n = 13;
        let (a, b) = double_integrator(n);
        let s = hinf_quadratic_weight(&b, &DMatrix::identity(n, n), 1.9).unwrap();
        let mut q = DMatrix::<f64>::zeros(2 * n, 2 * n);
        for i in 0..n {
            q[(i, i)] = 1.0;
            q[(n + i, n + i)] = 900.0;
        }
        let sol = solve_care(&a, &s, &q).unwrap();
        let rt = 1.0 - 1.0 / 1.9f64.powi(2);
        let p12 = (900.0 / rt).sqrt();
        let p11 = ((1.0 + 2.0 * p12) / rt).sqrt();
        for i in 0..n {
            for j in 0..n {
                let d = if i == j { 1.0 } else { 0.0 };
                assert!((sol.p[(i, j)] - d * p11).abs() < 1e-9, "P11 {} vs {}", sol.p[(i, j)], d * p11);
                assert!((sol.p[(i, n + j)] - d * p12).abs() < 1e-9);
            }
        }
        assert!((p11 - 9.949).abs() < 5e-4 && (p12 - 35.282).abs() < 5e-4, "{p11} {p12}");
        assert!(relative_residual(&a, &s, &q, &sol.p) < 1e-12, "{}", sol.residual);
        assert!(sol.residual < 1e-9, "{}", sol.residual);
    }

    /// An SPD matrix with eigenvalues `eig` in the orthonormal basis `u`.
    fn spd(u: &DMatrix<f64>, eig: &[f64]) -> DMatrix<f64> {
        u * DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(eig)) * u.transpose()
    }

    fn orthonormal(n: usize, seed: u64) -> DMatrix<f64> {
        let mut x = seed;
        let m = DMatrix::from_fn(n, n, |_, _| {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((x >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        });
        m.qr().q()
    }

    #[test]
    fn double_integrator_commuting_weights_closed_form() {
        // Q1, Q2, R share eigenvectors: P12 = (Q2/R̃)^{1/2}, P11 = ((Q1 + 2 P12)/R̃)^{1/2}
        // as functions of the common eigenvalues.
        let n = 4;
        let u = orthonormal(n, 7);
        let q1e = [1.0, 2.0, 0.5, 3.0];
        let q2e = [900.0, 100.0, 400.0, 25.0];
        let re = [1.0, 0.5, 2.0, 0.25];
        let gamma = 2.5;
        let (a, b) = double_integrator(n);
        let r = spd(&u, &re);
        let s = hinf_quadratic_weight(&b, &r, gamma).unwrap();
        let mut q = DMatrix::<f64>::zeros(2 * n, 2 * n);
        q.view_mut((0, 0), (n, n)).copy_from(&spd(&u, &q1e));
        q.view_mut((n, n), (n, n)).copy_from(&spd(&u, &q2e));
        let sol = solve_care(&a, &s, &q).unwrap();
        let rt: Vec<f64> = re.iter().map(|r| 1.0 / r - 1.0 / (gamma * gamma)).collect();
        let p12e: Vec<f64> = (0..n).map(|i| (q2e[i] / rt[i]).sqrt()).collect();
        let p11e: Vec<f64> = (0..n).map(|i| ((q1e[i] + 2.0 * p12e[i]) / rt[i]).sqrt()).collect();
        let p11 = spd(&u, &p11e);
        let p12 = spd(&u, &p12e);
        let err11 = (sol.p.view((0, 0), (n, n)) - p11).abs().max();
        let err12 = (sol.p.view((0, n), (n, n)) - p12).abs().max();
        assert!(err11 < 1e-9 && err12 < 1e-9, "{err11:e} {err12:e}");
        assert!(sol.residual < 1e-9, "{}", sol.residual);
    }

    #[test]
    fn random_26_state_residual() {
        // A general (non-symmetric, unstable) 26-state system, B 26×13, LQR and H∞ weights.
        let n = 26;
        let m = 13;
        let mut x = 12345u64;
        let mut rnd = || {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((x >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let a = DMatrix::from_fn(n, n, |_, _| rnd());
        let b = DMatrix::from_fn(n, m, |_, _| rnd());
        let q = DMatrix::<f64>::identity(n, n);
        let r = DMatrix::<f64>::identity(m, m);
        for gamma in [f64::INFINITY, 20.0, 5.0] {
            let s = hinf_quadratic_weight(&b, &r, gamma).unwrap();
            let sol = solve_care(&a, &s, &q).unwrap();
            let rel = relative_residual(&a, &s, &q, &sol.p);
            eprintln!(
                "n = 26, γ = {gamma}: residual {:.2e}, relative {rel:.2e}, {} sign its, {} Newton",
                sol.residual, sol.sign_iterations, sol.newton_steps
            );
            assert!(sol.residual < 1e-9 && rel < 1e-13, "γ {gamma}: {} {rel:e}", sol.residual);
            assert!(sol.max_closed_loop_real < 0.0);
            assert!((&sol.p - sol.p.transpose()).norm() == 0.0);
        }
    }

    #[test]
    fn lyapunov_solution_satisfies_equation() {
        let f = DMatrix::from_row_slice(3, 3, &[-1.0, 2.0, 0.0, 0.0, -3.0, 1.0, 0.5, 0.0, -2.0]);
        let g = DMatrix::<f64>::identity(3, 3);
        let x = solve_lyapunov(&f, &g).unwrap();
        assert!((f.transpose() * &x + &x * &f + g).norm() < 1e-13);
    }
}
