//! Affine expressions in the scalar decision variables x of a semidefinite program:
//! scalars c + Σ aᵢ xᵢ ([`Affine`]) and matrices of them ([`AffineMatrix`]), with the
//! few operations an LMI needs (sum, constant factors on either side, transpose, blocks).

use std::ops::{Add, Mul, Neg, Sub};

use nalgebra::DMatrix;

/// Index of a scalar decision variable in its [`crate::control::lmi::Problem`].
pub type VarId = usize;

/// An affine scalar c + Σ aᵢ xᵢ; terms sorted by variable, each variable once.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Affine {
    /// The constant c.
    pub constant: f64,
    terms: Vec<(VarId, f64)>,
}

impl Affine {
    /// The constant `c`.
    pub fn constant(c: f64) -> Self {
        Affine { constant: c, terms: Vec::new() }
    }

    /// The variable `x_id` (coefficient 1).
    pub fn variable(id: VarId) -> Self {
        Affine { constant: 0.0, terms: vec![(id, 1.0)] }
    }

    /// The (variable, coefficient) terms, sorted by variable.
    pub fn terms(&self) -> &[(VarId, f64)] {
        &self.terms
    }

    /// The value at the point `x`.
    pub fn value(&self, x: &[f64]) -> f64 {
        self.constant + self.terms.iter().map(|&(i, a)| a * x[i]).sum::<f64>()
    }

    /// a · self.
    pub fn scaled(&self, a: f64) -> Affine {
        Affine { constant: a * self.constant, terms: self.terms.iter().map(|&(i, c)| (i, a * c)).collect() }
    }

    /// Σ wₖ eₖ of `(w, e)` pairs, terms merged.
    fn weighted_sum<'a>(parts: impl Iterator<Item = (f64, &'a Affine)>) -> Affine {
        let mut constant = 0.0;
        let mut all: Vec<(VarId, f64)> = Vec::new();
        for (w, e) in parts {
            if w == 0.0 {
                continue;
            }
            constant += w * e.constant;
            all.extend(e.terms.iter().map(|&(i, a)| (i, w * a)));
        }
        all.sort_by_key(|&(i, _)| i);
        let mut terms: Vec<(VarId, f64)> = Vec::with_capacity(all.len());
        for (i, a) in all {
            match terms.last_mut() {
                Some((j, b)) if *j == i => *b += a,
                _ => terms.push((i, a)),
            }
        }
        terms.retain(|&(_, a)| a != 0.0);
        Affine { constant, terms }
    }
}

impl Add for &Affine {
    type Output = Affine;
    fn add(self, other: &Affine) -> Affine {
        Affine::weighted_sum([(1.0, self), (1.0, other)].into_iter())
    }
}

/// A matrix of affine scalars, F0 + Σ xᵢ Fᵢ (column-major entries).
#[derive(Debug, Clone, PartialEq)]
pub struct AffineMatrix {
    nrows: usize,
    ncols: usize,
    entries: Vec<Affine>,
}

impl AffineMatrix {
    /// The r × c matrix of entries `f(i, j)`.
    pub fn from_fn(nrows: usize, ncols: usize, mut f: impl FnMut(usize, usize) -> Affine) -> Self {
        let mut entries = Vec::with_capacity(nrows * ncols);
        for j in 0..ncols {
            for i in 0..nrows {
                entries.push(f(i, j));
            }
        }
        AffineMatrix { nrows, ncols, entries }
    }

    /// The constant matrix `m`.
    pub fn constant(m: &DMatrix<f64>) -> Self {
        Self::from_fn(m.nrows(), m.ncols(), |i, j| Affine::constant(m[(i, j)]))
    }

    /// The r × c zero matrix.
    pub fn zeros(nrows: usize, ncols: usize) -> Self {
        Self::from_fn(nrows, ncols, |_, _| Affine::default())
    }

    /// s · I (n × n) for an affine scalar s, e.g. −γ I.
    pub fn scaled_identity(n: usize, s: &Affine) -> Self {
        Self::from_fn(n, n, |i, j| if i == j { s.clone() } else { Affine::default() })
    }

    /// Number of rows.
    pub fn nrows(&self) -> usize {
        self.nrows
    }

    /// Number of columns.
    pub fn ncols(&self) -> usize {
        self.ncols
    }

    /// The entry (i, j).
    pub fn entry(&self, i: usize, j: usize) -> &Affine {
        &self.entries[i + j * self.nrows]
    }

    /// The transpose.
    pub fn transpose(&self) -> Self {
        Self::from_fn(self.ncols, self.nrows, |i, j| self.entry(j, i).clone())
    }

    /// self + selfᵀ (square).
    pub fn sym(&self) -> Self {
        self + &self.transpose()
    }

    /// The trace (square).
    pub fn trace(&self) -> Affine {
        Affine::weighted_sum((0..self.nrows.min(self.ncols)).map(|i| (1.0, self.entry(i, i))))
    }

    /// The value at the point `x`.
    pub fn value(&self, x: &[f64]) -> DMatrix<f64> {
        DMatrix::from_fn(self.nrows, self.ncols, |i, j| self.entry(i, j).value(x))
    }

    /// The block matrix of `rows` of blocks (each row's blocks of one height, each
    /// column's of one width).
    ///
    /// # Panics
    /// On blocks of inconsistent sizes (an error of the code that assembles the LMI).
    pub fn block(rows: &[Vec<AffineMatrix>]) -> Self {
        let heights: Vec<usize> = rows.iter().map(|r| r[0].nrows).collect();
        let widths: Vec<usize> = rows[0].iter().map(|b| b.ncols).collect();
        for (bi, row) in rows.iter().enumerate() {
            assert_eq!(row.len(), widths.len(), "block row {bi}: number of blocks");
            for (bj, b) in row.iter().enumerate() {
                assert_eq!((b.nrows, b.ncols), (heights[bi], widths[bj]), "block ({bi}, {bj}): size");
            }
        }
        let (n, m) = (heights.iter().sum(), widths.iter().sum());
        let mut out = Self::zeros(n, m);
        let mut row0 = 0;
        for (row, height) in rows.iter().zip(&heights) {
            let mut col0 = 0;
            for b in row {
                for j in 0..b.ncols {
                    for i in 0..b.nrows {
                        out.entries[row0 + i + (col0 + j) * n] = b.entry(i, j).clone();
                    }
                }
                col0 += b.ncols;
            }
            row0 += height;
        }
        out
    }

    /// The symmetric block matrix whose blocks on and above the diagonal are `upper`
    /// (row i holds the blocks (i, i), (i, i+1), …); the blocks below are their transposes.
    pub fn symmetric_block(upper: &[Vec<AffineMatrix>]) -> Self {
        let k = upper.len();
        let rows: Vec<Vec<AffineMatrix>> = (0..k)
            .map(|i| {
                (0..k).map(|j| if j >= i { upper[i][j - i].clone() } else { upper[j][i - j].transpose() }).collect()
            })
            .collect();
        Self::block(&rows)
    }

    fn zip(&self, other: &AffineMatrix, w: f64) -> AffineMatrix {
        assert_eq!((self.nrows, self.ncols), (other.nrows, other.ncols), "sum of matrices of different sizes");
        let entries =
            self.entries.iter().zip(&other.entries).map(|(a, b)| Affine::weighted_sum([(1.0, a), (w, b)].into_iter()));
        AffineMatrix { nrows: self.nrows, ncols: self.ncols, entries: entries.collect() }
    }

    /// self · m for a constant matrix m.
    pub fn times(&self, m: &DMatrix<f64>) -> AffineMatrix {
        assert_eq!(self.ncols, m.nrows(), "product of matrices of incompatible sizes");
        Self::from_fn(self.nrows, m.ncols(), |i, j| {
            Affine::weighted_sum((0..self.ncols).map(|k| (m[(k, j)], self.entry(i, k))))
        })
    }
}

impl Add for &AffineMatrix {
    type Output = AffineMatrix;
    fn add(self, other: &AffineMatrix) -> AffineMatrix {
        self.zip(other, 1.0)
    }
}

impl Sub for &AffineMatrix {
    type Output = AffineMatrix;
    fn sub(self, other: &AffineMatrix) -> AffineMatrix {
        self.zip(other, -1.0)
    }
}

impl Neg for &AffineMatrix {
    type Output = AffineMatrix;
    fn neg(self) -> AffineMatrix {
        AffineMatrix {
            nrows: self.nrows,
            ncols: self.ncols,
            entries: self.entries.iter().map(|e| e.scaled(-1.0)).collect(),
        }
    }
}

/// m · e for a constant matrix m.
impl Mul<&AffineMatrix> for &DMatrix<f64> {
    type Output = AffineMatrix;
    fn mul(self, e: &AffineMatrix) -> AffineMatrix {
        assert_eq!(self.ncols(), e.nrows, "product of matrices of incompatible sizes");
        AffineMatrix::from_fn(self.nrows(), e.ncols, |i, j| {
            Affine::weighted_sum((0..e.nrows).map(|k| (self[(i, k)], e.entry(k, j))))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn products_and_blocks_evaluate_like_matrices() {
        let x = [0.5, -2.0, 3.0];
        let e = AffineMatrix::from_fn(2, 2, |i, j| {
            let mut a = Affine::variable(i + j);
            a.constant = (i * 2 + j) as f64;
            a
        });
        let m = DMatrix::from_row_slice(3, 2, &[1.0, 2.0, -1.0, 0.5, 0.0, 4.0]);
        let ev = e.value(&x);
        assert_eq!((&m * &e).value(&x), &m * &ev);
        assert_eq!(e.times(&m.transpose()).value(&x), &ev * m.transpose());
        assert_eq!(e.sym().value(&x), &ev + ev.transpose());
        assert_eq!((&e - &e).value(&x), DMatrix::zeros(2, 2));
        let z = AffineMatrix::zeros(2, 1);
        let b = AffineMatrix::symmetric_block(&[
            vec![e.sym(), z.clone()],
            vec![AffineMatrix::constant(&DMatrix::from_element(1, 1, 7.0))],
        ]);
        let bv = b.value(&x);
        assert_eq!(bv.shape(), (3, 3));
        assert_eq!(bv.view((0, 0), (2, 2)), ev.clone() + ev.transpose());
        assert_eq!(bv[(2, 2)], 7.0);
        assert_eq!(bv[(2, 0)], 0.0);
        assert_eq!(e.trace().value(&x), ev.trace());
    }
}
