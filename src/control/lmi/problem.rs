//! A semidefinite program in LMI form and its solution by clarabel.
//!
//! Decision variables are scalars x; matrix variables are matrices of them. Constraints
//! are LMIs F(x) = F0 + Σ xᵢ Fᵢ ⪰ 0 with symmetric Fᵢ, the objective is linear. Clarabel
//! solves min qᵀx s.t. A x + s = b, s ∈ K; an LMI of size n is one PSD-triangle cone with
//! b = svec(F0) and column i of A = −svec(Fᵢ), where [`svec`] stacks the upper triangle
//! column by column with the off-diagonal entries × √2 (so that svec(X)ᵀsvec(Y) = tr(XY)).

use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT::PSDTriangleConeT,
};
use nalgebra::DMatrix;

use super::expr::{Affine, AffineMatrix};

/// The outcome of a solve: a status, never a number when the problem has none.
#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    /// Solved to the solver's full accuracy, and the [`Certificate`] holds.
    Optimal,
    /// The solver stopped short of its full accuracy (clarabel's `AlmostSolved`, an
    /// iteration limit, …) at a point whose [`Certificate`] holds: every strict LMI verified
    /// by eigenvalues, so the objective value is a guaranteed bound, if not the least.
    Certified,
    /// The constraints have no solution (a certificate was found).
    Infeasible,
    /// Anything else, in words that say what failed and what to try.
    NumericalFailure(String),
}

impl Status {
    /// `"optimal"`, `"certified"`, `"infeasible"` or `"numerical_failure"`.
    pub fn name(&self) -> &'static str {
        match self {
            Status::Optimal => "optimal",
            Status::Certified => "certified",
            Status::Infeasible => "infeasible",
            Status::NumericalFailure(_) => "numerical_failure",
        }
    }

    /// Whether the variables' values can be used: optimal or certified.
    pub fn has_solution(&self) -> bool {
        matches!(self, Status::Optimal | Status::Certified)
    }

    /// The status from the solver's and the certificate's verdicts.
    fn of(solver: SolverStatus, certificate: &Certificate) -> Status {
        match solver {
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => Status::Infeasible,
            _ if !certificate.holds() => Status::NumericalFailure(format!(
                "clarabel: {solver:?}, and the returned point fails the eigenvalue check ({}); \
                 try better-scaled data (weights and pole radius of similar size) or looser margins",
                certificate.describe_failures()
            )),
            SolverStatus::Solved => Status::Optimal,
            _ => Status::Certified,
        }
    }
}

/// svec of the upper triangle of a symmetric n × n matrix: column by column, each column
/// from the top to the diagonal, off-diagonal entries × √2 (clarabel's PSD-triangle order).
pub fn svec(m: &DMatrix<f64>) -> Vec<f64> {
    let n = m.nrows();
    let mut v = Vec::with_capacity(n * (n + 1) / 2);
    for col in 0..n {
        for row in 0..=col {
            v.push(m[(row, col)] * svec_scale(row, col));
        }
    }
    v
}

fn svec_scale(row: usize, col: usize) -> f64 {
    if row == col { 1.0 } else { std::f64::consts::SQRT_2 }
}

/// One LMI of a problem: F(x) ⪰ margin · I in the solve, F(x) ≻ 0 in the certificate.
#[derive(Debug, Clone)]
struct Lmi {
    /// Which group of constraints it belongs to (`"x_positive"`, `"bounded_real"`, …).
    group: &'static str,
    f: AffineMatrix,
    margin: f64,
}

/// An SDP being built: variables, LMIs F(x) ⪰ 0, a linear objective to minimise.
#[derive(Debug, Clone, Default)]
pub struct Problem {
    n_vars: usize,
    lmis: Vec<Lmi>,
    objective: Affine,
}

/// The check of a returned point apart from the solver: each LMI by the smallest
/// eigenvalue of F(x), computed in nalgebra (not by the solver's kernels).
///
/// An LMI posed with a margin (F ⪰ margin · I, margin > 0) is strict: it holds when the
/// smallest eigenvalue is above the rounding error of its computation, [`EIGEN_TOL`] · n ·
/// ‖F(x)‖_F (a symmetric eigensolver's backward error is O(n ε ‖F‖)). One posed with margin
/// 0 is F ⪰ 0, met by an interior-point solution only to the solver's feasibility
/// tolerance: it holds when the smallest eigenvalue is at least −[`FEASIBILITY_TOL`] ·
/// max(1, ‖F(x)‖_F). When the
/// objective is one variable (γ), a point that fails only by rounding is certified at
/// the least γ' ≥ γ, within [`RELAX_MAX`] relative, at which every LMI holds: `objective`
/// is then that γ', a guaranteed bound.
#[derive(Debug, Clone, PartialEq)]
pub struct Certificate {
    /// Per group of LMIs, in the order they were added: the smallest eigenvalue of F(x)
    /// over the group's LMIs (same units as F; > 0 means the strict LMIs hold).
    pub margins: Vec<(&'static str, f64)>,
    /// The groups whose LMIs do not all hold.
    pub failed: Vec<&'static str>,
    /// The certified value of the objective (γ' ≥ the solver's), `None` if no relaxation
    /// within [`RELAX_MAX`] makes every LMI hold.
    pub objective: Option<f64>,
    /// γ' − γ: how far the one-variable objective was raised to certify (0 if not).
    pub relaxation: f64,
}

/// Multiple of n ε ‖F‖_F under which an eigenvalue is not distinguished from zero.
pub const EIGEN_TOL: f64 = 16.0 * f64::EPSILON;

/// Relative violation accepted of a non-strict LMI (F ⪰ 0): clarabel's default primal
/// feasibility tolerance.
pub const FEASIBILITY_TOL: f64 = 1e-8;

/// Largest relative increase of a one-variable objective tried to certify a point.
pub const RELAX_MAX: f64 = 1e-6;

impl Certificate {
    /// Whether every LMI holds (at the certified objective).
    pub fn holds(&self) -> bool {
        self.objective.is_some()
    }

    /// The smallest margin of `group` (NaN if the problem has none of it).
    pub fn margin(&self, group: &str) -> f64 {
        self.margins.iter().find(|(g, _)| *g == group).map_or(f64::NAN, |m| m.1)
    }

    fn describe_failures(&self) -> String {
        let failed: Vec<String> =
            self.failed.iter().map(|g| format!("{g}: smallest eigenvalue {:.3e}", self.margin(g))).collect();
        if failed.is_empty() { "no point within the relaxation".into() } else { failed.join(", ") }
    }
}

/// A solve's result: the status, the certificate, and the variables' values, usable only
/// when optimal or certified.
#[derive(Debug, Clone)]
pub struct Solution {
    /// What the solver and the certificate concluded.
    pub status: Status,
    /// The solver's own status, in its words (`Solved`, `AlmostSolved`, …).
    pub solver_status: String,
    /// The eigenvalue check of the returned point.
    pub certificate: Certificate,
    x: Vec<f64>,
    /// Interior-point iterations.
    pub iterations: u32,
    /// Wall time of setup and solve (s).
    pub solve_time_s: f64,
}

impl Solution {
    /// The value of `e`, if optimal or certified.
    pub fn value(&self, e: &Affine) -> Option<f64> {
        self.status.has_solution().then(|| e.value(&self.x))
    }

    /// The value of `e`, if optimal or certified.
    pub fn matrix(&self, e: &AffineMatrix) -> Option<DMatrix<f64>> {
        self.status.has_solution().then(|| e.value(&self.x))
    }

    /// The certified objective value (γ' ≥ the solver's for a one-variable objective), if
    /// optimal or certified.
    pub fn certified_objective(&self) -> Option<f64> {
        self.certificate.objective.filter(|_| self.status.has_solution())
    }
}

/// Largest relative asymmetry of an LMI's entries accepted as round-off.
const SYMMETRY_TOL: f64 = 1e-12;

impl Problem {
    /// An empty problem.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of scalar variables.
    pub fn n_vars(&self) -> usize {
        self.n_vars
    }

    fn new_var(&mut self) -> Affine {
        self.n_vars += 1;
        Affine::variable(self.n_vars - 1)
    }

    /// A new scalar variable.
    pub fn scalar(&mut self) -> Affine {
        self.new_var()
    }

    /// A new symmetric n × n matrix variable (n(n+1)/2 scalars; entries (i, j) and (j, i)
    /// are the same variable).
    pub fn symmetric(&mut self, n: usize) -> AffineMatrix {
        let mut upper = vec![Affine::default(); n * n];
        for col in 0..n {
            for row in 0..=col {
                upper[row + col * n] = self.new_var();
            }
        }
        AffineMatrix::from_fn(n, n, |i, j| upper[i.min(j) + i.max(j) * n].clone())
    }

    /// A new full r × c matrix variable.
    pub fn full(&mut self, nrows: usize, ncols: usize) -> AffineMatrix {
        let first = self.n_vars;
        self.n_vars += nrows * ncols;
        AffineMatrix::from_fn(nrows, ncols, |i, j| Affine::variable(first + i + j * nrows))
    }

    /// The LMI F ⪰ margin · I in the solve (F ≻ 0 in the certificate), one of `group`.
    ///
    /// # Panics
    /// When F is not square and symmetric (an error of the code that builds the LMI).
    pub fn positive(&mut self, group: &'static str, f: AffineMatrix, margin: f64) {
        let n = f.nrows();
        assert_eq!(n, f.ncols(), "an LMI must be square");
        assert_symmetric(&f);
        self.lmis.push(Lmi { group, f, margin });
    }

    /// The LMI F ⪯ −margin · I in the solve (F ≺ 0 in the certificate), one of `group`.
    pub fn negative(&mut self, group: &'static str, f: AffineMatrix, margin: f64) {
        self.positive(group, -&f, margin);
    }

    /// Minimise `objective` (its constant is ignored).
    pub fn minimise(&mut self, objective: Affine) {
        self.objective = objective;
    }

    /// Solve with clarabel (single-threaded, quiet).
    pub fn solve(&self) -> Solution {
        let start = Instant::now();
        let (a, b, cones) = self.conic_form();
        let mut q = vec![0.0; self.n_vars];
        for &(i, c) in self.objective.terms() {
            q[i] = c;
        }
        let p = CscMatrix::zeros((self.n_vars, self.n_vars));
        let mut solver = match DefaultSolver::new(&p, &q, &a, &b, &cones, settings()) {
            Ok(s) => s,
            Err(e) => {
                return Solution {
                    status: Status::NumericalFailure(format!("clarabel setup: {e}")),
                    solver_status: "SetupError".into(),
                    certificate: Certificate {
                        margins: Vec::new(),
                        failed: Vec::new(),
                        objective: None,
                        relaxation: 0.0,
                    },
                    x: Vec::new(),
                    iterations: 0,
                    solve_time_s: start.elapsed().as_secs_f64(),
                };
            }
        };
        solver.solve();
        let s = &solver.solution;
        let mut x = s.x.clone();
        let certificate = self.certify(&mut x);
        Solution {
            status: Status::of(s.status, &certificate),
            solver_status: format!("{:?}", s.status),
            certificate,
            x,
            iterations: s.iterations,
            solve_time_s: start.elapsed().as_secs_f64(),
        }
    }

    /// The [`Certificate`] of the point `x`; where it holds only at a relaxed one-variable
    /// objective, that variable of `x` is set to the certified value.
    fn certify(&self, x: &mut [f64]) -> Certificate {
        let first = self.check(x);
        let mut objective = first.1.is_empty().then(|| self.objective.value(x));
        let ((mut margins, mut failed), mut relaxation) = (first, 0.0);
        let objective_var = match self.objective.terms() {
            [(v, c)] if *c > 0.0 => Some(*v),
            _ => None,
        };
        if objective.is_none()
            && let Some(v) = objective_var
            && x.iter().all(|xi| xi.is_finite())
        {
            // γ' = γ + δ, δ from the rounding of γ up to RELAX_MAX relative, a decade at a time
            let (gamma, scale) = (x[v], x[v].abs().max(1.0));
            let mut delta = 16.0 * f64::EPSILON * scale;
            while delta <= RELAX_MAX * scale {
                let mut trial = x.to_vec();
                trial[v] = gamma + delta;
                let result = self.check(&trial);
                if result.1.is_empty() {
                    x[v] = trial[v];
                    objective = Some(self.objective.value(x));
                    ((margins, failed), relaxation) = (result, delta);
                    break;
                }
                delta *= 10.0;
            }
        }
        Certificate { margins, failed, objective, relaxation }
    }

    /// Per group, the smallest eigenvalue of its LMIs at `x`; and the groups that fail.
    fn check(&self, x: &[f64]) -> (Vec<(&'static str, f64)>, Vec<&'static str>) {
        let mut margins: Vec<(&'static str, f64)> = Vec::new();
        let mut failed: Vec<&'static str> = Vec::new();
        for lmi in &self.lmis {
            let f = lmi.f.value(x);
            let (lambda, tol) = smallest_eigenvalue(&f);
            let holds = if lmi.margin > 0.0 { lambda > tol } else { lambda >= -FEASIBILITY_TOL * f.norm().max(1.0) };
            match margins.iter_mut().find(|(g, _)| *g == lmi.group) {
                Some(m) => m.1 = m.1.min(lambda),
                None => margins.push((lmi.group, lambda)),
            }
            if !holds && !failed.contains(&lmi.group) {
                failed.push(lmi.group);
            }
        }
        (margins, failed)
    }

    /// A, b and the cones: one PSD-triangle cone per LMI, rows in [`svec`] order.
    fn conic_form(&self) -> (CscMatrix<f64>, Vec<f64>, Vec<clarabel::solver::SupportedConeT<f64>>) {
        let (mut rows, mut cols, mut vals, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut cones = Vec::with_capacity(self.lmis.len());
        for lmi in &self.lmis {
            let shifted = &lmi.f - &AffineMatrix::scaled_identity(lmi.f.nrows(), &Affine::constant(lmi.margin));
            let f = &shifted;
            let n = f.nrows();
            for col in 0..n {
                for row in 0..=col {
                    let scale = svec_scale(row, col);
                    let e = f.entry(row, col);
                    for &(var, coeff) in e.terms() {
                        rows.push(b.len());
                        cols.push(var);
                        vals.push(-scale * coeff);
                    }
                    b.push(scale * e.constant);
                }
            }
            cones.push(PSDTriangleConeT(n));
        }
        (CscMatrix::new_from_triplets(b.len(), self.n_vars, rows, cols, vals), b, cones)
    }
}

/// clarabel's settings, chosen rather than left at their defaults: one thread (rayon runs
/// the grid's solves in parallel); the default full-accuracy gap and feasibility
/// tolerances (1e−8) that `Solved` means; equilibration on, with more Ruiz iterations
/// than the default (the H∞ weights put entries of 1 and 30 beside a pole radius of 100
/// in one LMI), and up to 200 iterations; the reduced-accuracy statuses are then checked
/// by the [`Certificate`], not trusted.
fn settings() -> clarabel::solver::DefaultSettings<f64> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .max_threads(1)
        .max_iter(200)
        .equilibrate_enable(true)
        .equilibrate_max_iter(30)
        .build()
        .expect("fixed settings are valid")
}

/// The smallest eigenvalue of the symmetric `m` (nalgebra) and the tolerance under which
/// it is not told from zero ([`EIGEN_TOL`] · n · ‖m‖_F); NaN where m is not finite.
fn smallest_eigenvalue(m: &DMatrix<f64>) -> (f64, f64) {
    let n = m.nrows();
    let tol = EIGEN_TOL * n as f64 * m.norm();
    if n == 0 {
        return (f64::INFINITY, 0.0);
    }
    if m.iter().any(|v| !v.is_finite()) {
        return (f64::NAN, tol);
    }
    let lambda = nalgebra::SymmetricEigen::try_new(m.clone(), f64::EPSILON, 100 * n)
        .map_or(f64::NAN, |e| e.eigenvalues.iter().copied().fold(f64::INFINITY, f64::min));
    (lambda, tol)
}

fn assert_symmetric(f: &AffineMatrix) {
    let n = f.nrows();
    for j in 0..n {
        for i in 0..j {
            let (u, l) = (f.entry(i, j), f.entry(j, i));
            let diff = (u.constant - l.constant).abs()
                + u.terms()
                    .iter()
                    .chain(l.terms())
                    .map(|&(v, _)| (coefficient(u, v) - coefficient(l, v)).abs())
                    .sum::<f64>();
            let size =
                u.constant.abs() + l.constant.abs() + u.terms().iter().chain(l.terms()).map(|t| t.1.abs()).sum::<f64>();
            assert!(diff <= SYMMETRY_TOL * size.max(1.0), "LMI not symmetric at ({i}, {j})");
        }
    }
}

fn coefficient(e: &Affine, var: usize) -> f64 {
    e.terms().binary_search_by_key(&var, |t| t.0).map_or(0.0, |k| e.terms()[k].1)
}
