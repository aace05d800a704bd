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
    /// Solved to the solver's full accuracy.
    Optimal,
    /// The constraints have no solution (a certificate was found).
    Infeasible,
    /// Anything else, in the solver's words (iteration limit, numerical error, reduced accuracy, …).
    NumericalFailure(String),
}

impl Status {
    /// `"optimal"`, `"infeasible"` or `"numerical_failure"`.
    pub fn name(&self) -> &'static str {
        match self {
            Status::Optimal => "optimal",
            Status::Infeasible => "infeasible",
            Status::NumericalFailure(_) => "numerical_failure",
        }
    }

    fn of(s: SolverStatus) -> Status {
        match s {
            SolverStatus::Solved => Status::Optimal,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => Status::Infeasible,
            other => Status::NumericalFailure(format!("clarabel: {other:?}")),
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

/// An SDP being built: variables, LMIs F(x) ⪰ 0, a linear objective to minimise.
#[derive(Debug, Clone, Default)]
pub struct Problem {
    n_vars: usize,
    lmis: Vec<AffineMatrix>,
    objective: Affine,
}

/// A solve's result: the status, and the variables' values only when optimal.
#[derive(Debug, Clone)]
pub struct Solution {
    /// What the solver concluded.
    pub status: Status,
    x: Vec<f64>,
    /// Interior-point iterations.
    pub iterations: u32,
    /// Wall time of setup and solve (s).
    pub solve_time_s: f64,
}

impl Solution {
    /// The value of `e`, if optimal.
    pub fn value(&self, e: &Affine) -> Option<f64> {
        (self.status == Status::Optimal).then(|| e.value(&self.x))
    }

    /// The value of `e`, if optimal.
    pub fn matrix(&self, e: &AffineMatrix) -> Option<DMatrix<f64>> {
        (self.status == Status::Optimal).then(|| e.value(&self.x))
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

    /// The LMI F ⪰ margin · I (F ≻ 0 with the margin).
    ///
    /// # Panics
    /// When F is not square and symmetric (an error of the code that builds the LMI).
    pub fn positive(&mut self, f: AffineMatrix, margin: f64) {
        let n = f.nrows();
        assert_eq!(n, f.ncols(), "an LMI must be square");
        assert_symmetric(&f);
        let shifted = &f - &AffineMatrix::scaled_identity(n, &Affine::constant(margin));
        self.lmis.push(shifted);
    }

    /// The LMI F ⪯ −margin · I (F ≺ 0 with the margin).
    pub fn negative(&mut self, f: AffineMatrix, margin: f64) {
        self.positive(-&f, margin);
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
        let settings =
            DefaultSettingsBuilder::default().verbose(false).max_threads(1).build().expect("fixed settings are valid");
        let mut solver = match DefaultSolver::new(&p, &q, &a, &b, &cones, settings) {
            Ok(s) => s,
            Err(e) => {
                let status = Status::NumericalFailure(format!("clarabel setup: {e}"));
                return Solution { status, x: Vec::new(), iterations: 0, solve_time_s: start.elapsed().as_secs_f64() };
            }
        };
        solver.solve();
        let s = &solver.solution;
        Solution {
            status: Status::of(s.status),
            x: s.x.clone(),
            iterations: s.iterations,
            solve_time_s: start.elapsed().as_secs_f64(),
        }
    }

    /// A, b and the cones: one PSD-triangle cone per LMI, rows in [`svec`] order.
    fn conic_form(&self) -> (CscMatrix<f64>, Vec<f64>, Vec<clarabel::solver::SupportedConeT<f64>>) {
        let (mut rows, mut cols, mut vals, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut cones = Vec::with_capacity(self.lmis.len());
        for f in &self.lmis {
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
