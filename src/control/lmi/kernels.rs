//! The dense BLAS and LAPACK routines that clarabel's semidefinite cone calls, written in
//! Rust, so that an LMI's solution does not depend on which BLAS library the machine has
//! or which of its CPU kernels it picks: the same bits on every x86-64 machine.
//!
//! With OpenBLAS, the shipped 2-link synthesis ended `AlmostSolved` under the Haswell,
//! Zen and Prescott kernels and solved under SkylakeX and Sandybridge: the kernels round
//! differently, and an interior-point method near its stopping tolerance amplifies it.
//!
//! clarabel's `sdp` feature declares these routines through the `blas` and `lapack`
//! crates with the Fortran calling convention (every argument by pointer, column-major
//! arrays with a leading dimension) and leaves their provider to the final link; the
//! `#[no_mangle]` definitions here are that provider. Each follows the reference
//! routine's contract (netlib BLAS/LAPACK documentation) for the arguments clarabel
//! passes and for the rest of its documented arguments; a workspace query (`lwork = -1`)
//! answers 1, since the work is allocated here. The matrices are small (an LMI of a few
//! tens of rows), so plain loops and nalgebra's decompositions are fast enough: this is
//! design-time code, not the simulation's inner loop.
//!
//! A routine never panics (a panic cannot unwind through `extern "C"`): a non-finite
//! input or a decomposition that does not converge is reported through `info`, as
//! LAPACK does, and clarabel turns it into a numerical-failure status.

use std::cmp::Ordering;
use std::os::raw::{c_char, c_int};

use nalgebra::{DMatrix, RealField, SVD, SymmetricEigen};

/// A column-major matrix view: element (i, j) at `i + j · ld`.
struct Strided<P> {
    ptr: P,
    ld: usize,
}

impl<T: Copy> Strided<*const T> {
    /// Element (i, j).
    ///
    /// Safety: (i, j) lies inside the array the caller passed.
    unsafe fn at(&self, i: usize, j: usize) -> T {
        unsafe { *self.ptr.add(i + j * self.ld) }
    }
}

impl<T: Copy> Strided<*mut T> {
    unsafe fn at(&self, i: usize, j: usize) -> T {
        unsafe { *self.ptr.add(i + j * self.ld) }
    }

    unsafe fn set(&self, i: usize, j: usize, v: T) {
        unsafe { *self.ptr.add(i + j * self.ld) = v }
    }
}

/// `true` for 'N'/'n' (no transpose), `false` for 'T', 'C' and their lower case.
fn no_transpose(c: c_char) -> bool {
    matches!(c as u8, b'N' | b'n')
}

fn upper(c: c_char) -> bool {
    matches!(c as u8, b'U' | b'u')
}

fn dim(p: *const c_int) -> usize {
    // Safety of every deref of an argument pointer: the Fortran convention passes each
    // scalar argument by a valid pointer; clarabel's callers always do.
    unsafe { (*p).max(0) as usize }
}

/// The index of the k-th element of a BLAS vector of `len` elements with increment
/// `inc` (a negative increment walks the array backwards, as the reference BLAS does).
fn vec_index(k: usize, len: usize, inc: isize) -> isize {
    if inc >= 0 { k as isize * inc } else { (len as isize - 1 - k as isize) * -inc }
}

/// C = α op(A) op(B) + β C (xGEMM).
#[allow(clippy::too_many_arguments)]
unsafe fn gemm<T: RealField + Copy>(
    ta: bool,
    tb: bool,
    (m, n, k): (usize, usize, usize),
    alpha: T,
    a: Strided<*const T>,
    b: Strided<*const T>,
    beta: T,
    c: Strided<*mut T>,
) {
    for j in 0..n {
        for i in 0..m {
            let mut sum = T::zero();
            for l in 0..k {
                let ail = unsafe { if ta { a.at(l, i) } else { a.at(i, l) } };
                let blj = unsafe { if tb { b.at(j, l) } else { b.at(l, j) } };
                sum += ail * blj;
            }
            unsafe { c.set(i, j, scaled_sum(alpha, sum, beta, c.at(i, j))) };
        }
    }
}

/// α s + β c, with c not read when β = 0 (the BLAS rule: C may then hold NaN).
fn scaled_sum<T: RealField + Copy>(alpha: T, s: T, beta: T, c: T) -> T {
    if beta == T::zero() { alpha * s } else { alpha * s + beta * c }
}

/// y = α op(A) x + β y (xGEMV), or with A symmetric, stored in one triangle (xSYMV).
#[allow(clippy::too_many_arguments)]
unsafe fn matvec<T: RealField + Copy>(
    a_at: impl Fn(usize, usize) -> T,
    (rows, cols): (usize, usize),
    alpha: T,
    x: *const T,
    incx: isize,
    beta: T,
    y: *mut T,
    incy: isize,
) {
    for i in 0..rows {
        let mut sum = T::zero();
        for j in 0..cols {
            sum += a_at(i, j) * unsafe { *x.offset(vec_index(j, cols, incx)) };
        }
        let yi = unsafe { y.offset(vec_index(i, rows, incy)) };
        unsafe { *yi = scaled_sum(alpha, sum, beta, *yi) };
    }
}

/// The triangle `uplo` of C = α (op(A) op(B)ᵀ + op(B) op(A)ᵀ) + β C (xSYR2K), or of
/// C = α op(A) op(A)ᵀ + β C when `b` is `None` (xSYRK); op(A) is n × k, A itself when
/// `trans` is 'N', Aᵀ otherwise.
#[allow(clippy::too_many_arguments)]
unsafe fn rank_k_update<T: RealField + Copy>(
    up: bool,
    trans: bool,
    (n, k): (usize, usize),
    alpha: T,
    a: Strided<*const T>,
    b: Option<Strided<*const T>>,
    beta: T,
    c: Strided<*mut T>,
) {
    let op = |m: &Strided<*const T>, i: usize, l: usize| unsafe { if trans { m.at(l, i) } else { m.at(i, l) } };
    for j in 0..n {
        let (lo, hi) = if up { (0, j + 1) } else { (j, n) };
        for i in lo..hi {
            let mut sum = T::zero();
            for l in 0..k {
                sum += match &b {
                    Some(b) => op(&a, i, l) * op(b, j, l) + op(b, i, l) * op(&a, j, l),
                    None => op(&a, i, l) * op(&a, j, l),
                };
            }
            unsafe { c.set(i, j, scaled_sum(alpha, sum, beta, c.at(i, j))) };
        }
    }
}

/// The symmetric n × n matrix whose triangle `uplo` is stored in `a`.
unsafe fn symmetric_from<T: RealField + Copy>(up: bool, n: usize, a: &Strided<*mut T>) -> DMatrix<T> {
    DMatrix::from_fn(n, n, |i, j| {
        let (r, c) = if (i <= j) == up { (i, j) } else { (j, i) };
        unsafe { a.at(r, c) }
    })
}

/// The Cholesky factor of A in its triangle `uplo` (xPOTRF: A = Uᵀ U or L Lᵀ); `info` = j
/// when the leading minor of order j is not positive definite, the other triangle untouched.
unsafe fn potrf<T: RealField + Copy>(up: bool, n: usize, a: &Strided<*mut T>) -> c_int {
    // L is computed column by column; for 'U' it is stored as U = Lᵀ.
    let get = |i: usize, j: usize| unsafe { if up { a.at(j, i) } else { a.at(i, j) } };
    let put = |i: usize, j: usize, v: T| unsafe { if up { a.set(j, i, v) } else { a.set(i, j, v) } };
    for j in 0..n {
        let mut d = get(j, j);
        for l in 0..j {
            d -= get(j, l) * get(j, l);
        }
        if !(d > T::zero()) || !d.is_finite() {
            return j as c_int + 1;
        }
        let d = d.sqrt();
        put(j, j, d);
        for i in j + 1..n {
            let mut s = get(i, j);
            for l in 0..j {
                s -= get(i, l) * get(j, l);
            }
            put(i, j, s / d);
        }
    }
    0
}

/// Solve A X = B in place with the factor of [`potrf`] (xPOTRS).
unsafe fn potrs<T: RealField + Copy>(up: bool, n: usize, nrhs: usize, a: &Strided<*const T>, b: &Strided<*mut T>) {
    let l = |i: usize, j: usize| unsafe { if up { a.at(j, i) } else { a.at(i, j) } };
    for c in 0..nrhs {
        for i in 0..n {
            let mut s = unsafe { b.at(i, c) };
            for k in 0..i {
                s -= l(i, k) * unsafe { b.at(k, c) };
            }
            unsafe { b.set(i, c, s / l(i, i)) };
        }
        for i in (0..n).rev() {
            let mut s = unsafe { b.at(i, c) };
            for k in i + 1..n {
                s -= l(k, i) * unsafe { b.at(k, c) };
            }
            unsafe { b.set(i, c, s / l(i, i)) };
        }
    }
}

/// Solve A X = B by LU with partial pivoting (xGESV): A overwritten by L and U, the
/// pivots (1-based) in `ipiv`, B by X; `info` = i when U(i, i) is exactly zero.
unsafe fn gesv<T: RealField + Copy>(
    n: usize,
    nrhs: usize,
    a: &Strided<*mut T>,
    ipiv: *mut c_int,
    b: &Strided<*mut T>,
) -> c_int {
    let mut info = 0;
    for k in 0..n {
        let p = (k..n).fold(k, |p, i| if unsafe { a.at(i, k).abs() > a.at(p, k).abs() } { i } else { p });
        unsafe { *ipiv.add(k) = p as c_int + 1 };
        if p != k {
            for j in 0..n {
                unsafe { swap(a, (k, j), (p, j)) };
            }
            for j in 0..nrhs {
                unsafe { swap(b, (k, j), (p, j)) };
            }
        }
        let pivot = unsafe { a.at(k, k) };
        if pivot == T::zero() {
            info = if info == 0 { k as c_int + 1 } else { info };
            continue;
        }
        for i in k + 1..n {
            let f = unsafe { a.at(i, k) } / pivot;
            unsafe { a.set(i, k, f) };
            for j in k + 1..n {
                unsafe { a.set(i, j, a.at(i, j) - f * a.at(k, j)) };
            }
            for j in 0..nrhs {
                unsafe { b.set(i, j, b.at(i, j) - f * b.at(k, j)) };
            }
        }
    }
    if info != 0 {
        return info;
    }
    for j in 0..nrhs {
        for i in (0..n).rev() {
            let mut s = unsafe { b.at(i, j) };
            for k in i + 1..n {
                s -= unsafe { a.at(i, k) * b.at(k, j) };
            }
            unsafe { b.set(i, j, s / a.at(i, i)) };
        }
    }
    0
}

unsafe fn swap<T: Copy>(m: &Strided<*mut T>, p: (usize, usize), q: (usize, usize)) {
    unsafe {
        let t = m.at(p.0, p.1);
        m.set(p.0, p.1, m.at(q.0, q.1));
        m.set(q.0, q.1, t);
    }
}

/// Iterations allowed per row of a decomposition before it is declared unconverged.
const MAX_SWEEPS_PER_ROW: usize = 100;

/// The eigenvalues of the symmetric A (ascending) and, if `vectors`, its orthonormal
/// eigenvectors as the columns of `z` (xSYEVR with range 'A'; 'V' and 'I' select from
/// them); returns (info, number found).
#[allow(clippy::too_many_arguments)]
unsafe fn syevr<T: RealField + Copy>(
    vectors: bool,
    range: u8,
    up: bool,
    n: usize,
    a: &Strided<*mut T>,
    (vl, vu, il, iu): (T, T, usize, usize),
    w: *mut T,
    z: &Strided<*mut T>,
) -> (c_int, usize) {
    let m = unsafe { symmetric_from(up, n, a) };
    if m.iter().any(|v| !v.is_finite()) {
        return (1, 0);
    }
    let Some(eig) = SymmetricEigen::try_new(m, T::default_epsilon(), MAX_SWEEPS_PER_ROW * n.max(1)) else {
        return (1, 0);
    };
    let mut order: Vec<usize> = (0..n).collect();
    if eig.eigenvalues.iter().any(|v| !v.is_finite()) {
        return (1, 0);
    }
    order.sort_by(|&i, &j| eig.eigenvalues[i].partial_cmp(&eig.eigenvalues[j]).unwrap_or(Ordering::Equal));
    let keep: Vec<usize> = match range {
        b'V' | b'v' => order.into_iter().filter(|&i| eig.eigenvalues[i] > vl && eig.eigenvalues[i] <= vu).collect(),
        b'I' | b'i' => order.into_iter().skip(il.saturating_sub(1)).take((iu + 1).saturating_sub(il.max(1))).collect(),
        _ => order,
    };
    for (col, &i) in keep.iter().enumerate() {
        unsafe { *w.add(col) = eig.eigenvalues[i] };
        if vectors {
            for r in 0..n {
                unsafe { z.set(r, col, eig.eigenvectors[(r, i)]) };
            }
        }
    }
    (0, keep.len())
}

/// The thin SVD A = U Σ Vᵀ, singular values descending (xGESDD with jobz 'S' or 'N'; xGESVD
/// with jobu = jobvt = 'S' or 'N'); 'A' (full U, Vᵀ) only where it equals the thin one
/// (m = n). Returns `info`: −1 for a job this provider does not do, 1 when the
/// decomposition fails.
#[allow(clippy::too_many_arguments)]
unsafe fn gesvd<T: RealField + Copy>(
    job: u8,
    (m, n): (usize, usize),
    a: &Strided<*mut T>,
    s: *mut T,
    u: &Strided<*mut T>,
    vt: &Strided<*mut T>,
) -> c_int {
    let vectors = match job {
        b'N' | b'n' => false,
        b'S' | b's' => true,
        b'A' | b'a' if m == n => true,
        _ => return -1,
    };
    let mat = DMatrix::from_fn(m, n, |i, j| unsafe { a.at(i, j) });
    if mat.iter().any(|v| !v.is_finite()) {
        return 1;
    }
    let k = m.min(n);
    let Some(svd) = SVD::try_new_unordered(mat, vectors, vectors, T::default_epsilon(), MAX_SWEEPS_PER_ROW * k.max(1))
    else {
        return 1;
    };
    let mut order: Vec<usize> = (0..k).collect();
    if svd.singular_values.iter().any(|v| !v.is_finite()) {
        return 1;
    }
    order.sort_by(|&i, &j| svd.singular_values[j].partial_cmp(&svd.singular_values[i]).unwrap_or(Ordering::Equal));
    for (col, &i) in order.iter().enumerate() {
        unsafe { *s.add(col) = svd.singular_values[i] };
        if let (Some(uu), Some(vv)) = (&svd.u, &svd.v_t) {
            for r in 0..m {
                unsafe { u.set(r, col, uu[(r, i)]) };
            }
            for c in 0..n {
                unsafe { vt.set(col, c, vv[(i, c)]) };
            }
        }
    }
    0
}

/// The Fortran-convention entry points for one precision (`s` or `d` prefix).
macro_rules! kernels {
    ($t:ty, $gemm:ident, $gemv:ident, $symv:ident, $syrk:ident, $syr2k:ident, $potrf:ident, $potrs:ident,
     $gesv:ident, $syevr:ident, $gesdd:ident, $gesvd:ident) => {
        /// xGEMM: C = α op(A) op(B) + β C.
        ///
        /// # Safety
        /// The reference BLAS contract: valid pointers, arrays of the sizes the dimensions say.
        #[unsafe(no_mangle)]
        pub unsafe extern "C" fn $gemm(
            transa: *const c_char,
            transb: *const c_char,
            m: *const c_int,
            n: *const c_int,
            k: *const c_int,
            alpha: *const $t,
            a: *const $t,
            lda: *const c_int,
            b: *const $t,
            ldb: *const c_int,
            beta: *const $t,
            c: *mut $t,
            ldc: *const c_int,
        ) {
            unsafe {
                gemm(
                    !no_transpose(*transa),
                    !no_transpose(*transb),
                    (dim(m), dim(n), dim(k)),
                    *alpha,
                    Strided { ptr: a, ld: dim(lda) },
                    Strided { ptr: b, ld: dim(ldb) },
                    *beta,
                    Strided { ptr: c, ld: dim(ldc) },
                )
            }
        }

        /// xGEMV: y = α op(A) x + β y.
        ///
        /// # Safety
        /// The reference BLAS contract.
        #[unsafe(no_mangle)]
        pub unsafe extern "C" fn $gemv(
            trans: *const c_char,
            m: *const c_int,
            n: *const c_int,
            alpha: *const $t,
            a: *const $t,
            lda: *const c_int,
            x: *const $t,
            incx: *const c_int,
            beta: *const $t,
            y: *mut $t,
            incy: *const c_int,
        ) {
            unsafe {
                let a = Strided { ptr: a, ld: dim(lda) };
                let (m, n) = (dim(m), dim(n));
                let (incx, incy) = (*incx as isize, *incy as isize);
                if no_transpose(*trans) {
                    matvec(|i, j| a.at(i, j), (m, n), *alpha, x, incx, *beta, y, incy)
                } else {
                    matvec(|i, j| a.at(j, i), (n, m), *alpha, x, incx, *beta, y, incy)
                }
            }
        }

        /// xSYMV: y = α A x + β y, A symmetric in its triangle `uplo`.
        ///
        /// # Safety
        /// The reference BLAS contract.
        #[unsafe(no_mangle)]
        pub unsafe extern "C" fn $symv(
            uplo: *const c_char,
            n: *const c_int,
            alpha: *const $t,
            a: *const $t,
            lda: *const c_int,
            x: *const $t,
            incx: *const c_int,
            beta: *const $t,
            y: *mut $t,
            incy: *const c_int,
        ) {
            unsafe {
                let a = Strided { ptr: a, ld: dim(lda) };
                let up = upper(*uplo);
                let at = |i: usize, j: usize| if (i <= j) == up { a.at(i, j) } else { a.at(j, i) };
                matvec(at, (dim(n), dim(n)), *alpha, x, *incx as isize, *beta, y, *incy as isize)
            }
        }

        /// xSYRK: the triangle `uplo` of C = α op(A) op(A)ᵀ + β C.
        ///
        /// # Safety
        /// The reference BLAS contract.
        #[unsafe(no_mangle)]
        pub unsafe extern "C" fn $syrk(
            uplo: *const c_char,
            trans: *const c_char,
            n: *const c_int,
            k: *const c_int,
            alpha: *const $t,
            a: *const $t,
            lda: *const c_int,
            beta: *const $t,
            c: *mut $t,
            ldc: *const c_int,
        ) {
            unsafe {
                rank_k_update(
                    upper(*uplo),
                    !no_transpose(*trans),
                    (dim(n), dim(k)),
                    *alpha,
                    Strided { ptr: a, ld: dim(lda) },
                    None,
                    *beta,
                    Strided { ptr: c, ld: dim(ldc) },
                )
            }
        }

        /// xSYR2K: the triangle `uplo` of C = α (op(A) op(B)ᵀ + op(B) op(A)ᵀ) + β C.
        ///
        /// # Safety
        /// The reference BLAS contract.
        #[unsafe(no_mangle)]
        pub unsafe extern "C" fn $syr2k(
            uplo: *const c_char,
            trans: *const c_char,
            n: *const c_int,
            k: *const c_int,
            alpha: *const $t,
            a: *const $t,
            lda: *const c_int,
            b: *const $t,
            ldb: *const c_int,
            beta: *const $t,
            c: *mut $t,
            ldc: *const c_int,
        ) {
            unsafe {
                rank_k_update(
                    upper(*uplo),
                    !no_transpose(*trans),
                    (dim(n), dim(k)),
                    *alpha,
                    Strided { ptr: a, ld: dim(lda) },
                    Some(Strided { ptr: b, ld: dim(ldb) }),
                    *beta,
                    Strided { ptr: c, ld: dim(ldc) },
                )
            }
        }

        /// xPOTRF: the Cholesky factor of A in its triangle `uplo`.
        ///
        /// # Safety
        /// The reference LAPACK contract.
        #[unsafe(no_mangle)]
        pub unsafe extern "C" fn $potrf(
            uplo: *const c_char,
            n: *const c_int,
            a: *mut $t,
            lda: *const c_int,
            info: *mut c_int,
        ) {
            unsafe { *info = potrf(upper(*uplo), dim(n), &Strided { ptr: a, ld: dim(lda) }) }
        }

        /// xPOTRS: solve A X = B with xPOTRF's factor.
        ///
        /// # Safety
        /// The reference LAPACK contract.
        #[unsafe(no_mangle)]
        pub unsafe extern "C" fn $potrs(
            uplo: *const c_char,
            n: *const c_int,
            nrhs: *const c_int,
            a: *const $t,
            lda: *const c_int,
            b: *mut $t,
            ldb: *const c_int,
            info: *mut c_int,
        ) {
            unsafe {
                potrs(
                    upper(*uplo),
                    dim(n),
                    dim(nrhs),
                    &Strided { ptr: a, ld: dim(lda) },
                    &Strided { ptr: b, ld: dim(ldb) },
                );
                *info = 0;
            }
        }

        /// xGESV: solve A X = B by LU with partial pivoting.
        ///
        /// # Safety
        /// The reference LAPACK contract.
        #[unsafe(no_mangle)]
        pub unsafe extern "C" fn $gesv(
            n: *const c_int,
            nrhs: *const c_int,
            a: *mut $t,
            lda: *const c_int,
            ipiv: *mut c_int,
            b: *mut $t,
            ldb: *const c_int,
            info: *mut c_int,
        ) {
            unsafe {
                *info =
                    gesv(dim(n), dim(nrhs), &Strided { ptr: a, ld: dim(lda) }, ipiv, &Strided { ptr: b, ld: dim(ldb) })
            }
        }

        /// xSYEVR: eigenvalues (ascending) and optionally eigenvectors of a symmetric matrix.
        ///
        /// # Safety
        /// The reference LAPACK contract.
        #[unsafe(no_mangle)]
        pub unsafe extern "C" fn $syevr(
            jobz: *const c_char,
            range: *const c_char,
            uplo: *const c_char,
            n: *const c_int,
            a: *mut $t,
            lda: *const c_int,
            vl: *const $t,
            vu: *const $t,
            il: *const c_int,
            iu: *const c_int,
            _abstol: *const $t,
            m: *mut c_int,
            w: *mut $t,
            z: *mut $t,
            ldz: *const c_int,
            isuppz: *mut c_int,
            work: *mut $t,
            lwork: *const c_int,
            iwork: *mut c_int,
            liwork: *const c_int,
            info: *mut c_int,
        ) {
            unsafe {
                if *lwork == -1 || *liwork == -1 {
                    (*work, *iwork, *info) = (1.0, 1, 0);
                    return;
                }
                let n = dim(n);
                let vectors = matches!(*jobz as u8, b'V' | b'v');
                let a = Strided { ptr: a, ld: dim(lda) };
                let bounds = (*vl, *vu, dim(il), dim(iu));
                let (status, found) =
                    syevr(vectors, *range as u8, upper(*uplo), n, &a, bounds, w, &Strided { ptr: z, ld: dim(ldz) });
                *m = found as c_int;
                *info = status;
                if vectors {
                    // the support of each eigenvector: all of it (dense vectors)
                    for col in 0..found {
                        *isuppz.add(2 * col) = 1;
                        *isuppz.add(2 * col + 1) = n as c_int;
                    }
                }
            }
        }

        /// xGESDD: the singular value decomposition (thin, or none).
        ///
        /// # Safety
        /// The reference LAPACK contract.
        #[unsafe(no_mangle)]
        pub unsafe extern "C" fn $gesdd(
            jobz: *const c_char,
            m: *const c_int,
            n: *const c_int,
            a: *mut $t,
            lda: *const c_int,
            s: *mut $t,
            u: *mut $t,
            ldu: *const c_int,
            vt: *mut $t,
            ldvt: *const c_int,
            work: *mut $t,
            lwork: *const c_int,
            _iwork: *mut c_int,
            info: *mut c_int,
        ) {
            unsafe {
                if *lwork == -1 {
                    (*work, *info) = (1.0, 0);
                    return;
                }
                let (a, u, vt) = (
                    Strided { ptr: a, ld: dim(lda) },
                    Strided { ptr: u, ld: dim(ldu) },
                    Strided { ptr: vt, ld: dim(ldvt) },
                );
                *info = gesvd(*jobz as u8, (dim(m), dim(n)), &a, s, &u, &vt);
            }
        }

        /// xGESVD: the singular value decomposition; jobu and jobvt must agree.
        ///
        /// # Safety
        /// The reference LAPACK contract.
        #[unsafe(no_mangle)]
        pub unsafe extern "C" fn $gesvd(
            jobu: *const c_char,
            jobvt: *const c_char,
            m: *const c_int,
            n: *const c_int,
            a: *mut $t,
            lda: *const c_int,
            s: *mut $t,
            u: *mut $t,
            ldu: *const c_int,
            vt: *mut $t,
            ldvt: *const c_int,
            work: *mut $t,
            lwork: *const c_int,
            info: *mut c_int,
        ) {
            unsafe {
                if *lwork == -1 {
                    (*work, *info) = (1.0, 0);
                    return;
                }
                if *jobu != *jobvt {
                    *info = -2;
                    return;
                }
                let (a, u, vt) = (
                    Strided { ptr: a, ld: dim(lda) },
                    Strided { ptr: u, ld: dim(ldu) },
                    Strided { ptr: vt, ld: dim(ldvt) },
                );
                *info = gesvd(*jobu as u8, (dim(m), dim(n)), &a, s, &u, &vt);
            }
        }
    };
}

kernels!(f64, dgemm_, dgemv_, dsymv_, dsyrk_, dsyr2k_, dpotrf_, dpotrs_, dgesv_, dsyevr_, dgesdd_, dgesvd_);
kernels!(f32, sgemm_, sgemv_, ssymv_, ssyrk_, ssyr2k_, spotrf_, spotrs_, sgesv_, ssyevr_, sgesdd_, sgesvd_);

#[cfg(test)]
mod tests {
    //! Each routine against its definition on small random matrices, through the Fortran
    //! entry points clarabel calls (pointers, leading dimensions, flags).
    use super::*;

    /// A deterministic pseudo-random r × c matrix.
    fn matrix(r: usize, c: usize, seed: u64) -> DMatrix<f64> {
        let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        DMatrix::from_fn(r, c, |_, _| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        })
    }

    fn ch(c: u8) -> c_char {
        c as c_char
    }

    #[test]
    fn gemm_with_every_transpose_is_the_product() {
        let (m, n, k) = (3, 4, 5);
        for (ta, tb) in [(b'N', b'N'), (b'T', b'N'), (b'N', b'T'), (b'T', b'T')] {
            let a = if ta == b'N' { matrix(m, k, 1) } else { matrix(k, m, 1) };
            let b = if tb == b'N' { matrix(k, n, 2) } else { matrix(n, k, 2) };
            let opa = if ta == b'N' { a.clone() } else { a.transpose() };
            let opb = if tb == b'N' { b.clone() } else { b.transpose() };
            let mut c = matrix(m, n, 3);
            let expected = &opa * &opb * 2.0 + &c * 0.5;
            let (mi, ni, ki) = (m as c_int, n as c_int, k as c_int);
            let (lda, ldb, ldc) = (a.nrows() as c_int, b.nrows() as c_int, m as c_int);
            unsafe {
                dgemm_(
                    &ch(ta),
                    &ch(tb),
                    &mi,
                    &ni,
                    &ki,
                    &2.0,
                    a.as_ptr(),
                    &lda,
                    b.as_ptr(),
                    &ldb,
                    &0.5,
                    c.as_mut_ptr(),
                    &ldc,
                )
            };
            assert!((c - expected).amax() < 1e-14, "{}{}", ta as char, tb as char);
        }
    }

    #[test]
    fn syrk_and_syr2k_fill_their_triangle_only() {
        let (n, k) = (4, 3);
        let (a, b) = (matrix(n, k, 4), matrix(n, k, 5));
        for (uplo, upper_part) in [(b'U', true), (b'L', false)] {
            let mut c = DMatrix::from_element(n, n, f64::NAN);
            let (ni, ki) = (n as c_int, k as c_int);
            unsafe {
                dsyr2k_(
                    &ch(uplo),
                    &ch(b'N'),
                    &ni,
                    &ki,
                    &1.0,
                    a.as_ptr(),
                    &ni,
                    b.as_ptr(),
                    &ni,
                    &0.0,
                    c.as_mut_ptr(),
                    &ni,
                )
            };
            let expected = &a * b.transpose() + &b * a.transpose();
            let mut d = DMatrix::from_element(n, n, f64::NAN);
            unsafe {
                dsyrk_(&ch(uplo), &ch(b'T'), &ni, &ki, &1.0, a.transpose().as_ptr(), &ki, &0.0, d.as_mut_ptr(), &ni)
            };
            let expected_d = &a * a.transpose();
            for i in 0..n {
                for j in 0..n {
                    if (upper_part && i <= j) || (!upper_part && i >= j) {
                        assert!(
                            (c[(i, j)] - expected[(i, j)]).abs() < 1e-14
                                && (d[(i, j)] - expected_d[(i, j)]).abs() < 1e-14
                        );
                    } else {
                        assert!(c[(i, j)].is_nan() && d[(i, j)].is_nan(), "({i}, {j}) of the other triangle written");
                    }
                }
            }
        }
    }

    #[test]
    fn cholesky_gesv_and_matvecs_solve_and_multiply() {
        let n = 5;
        let g = matrix(n, n, 6);
        let spd = &g * g.transpose() + DMatrix::identity(n, n);
        let rhs = matrix(n, 2, 7);
        let ni = n as c_int;
        for uplo in [b'U', b'L'] {
            let (mut f, mut x, mut info) = (spd.clone(), rhs.clone(), -1);
            unsafe {
                dpotrf_(&ch(uplo), &ni, f.as_mut_ptr(), &ni, &mut info);
                assert_eq!(info, 0);
                dpotrs_(&ch(uplo), &ni, &2, f.as_ptr(), &ni, x.as_mut_ptr(), &ni, &mut info);
            }
            assert!((&spd * &x - &rhs).amax() < 1e-12, "potrf/potrs {}", uplo as char);
        }
        let mut not_pd = spd.clone();
        not_pd[(2, 2)] = -50.0;
        let mut info = 0;
        unsafe { dpotrf_(&ch(b'L'), &ni, not_pd.as_mut_ptr(), &ni, &mut info) };
        assert_eq!(info, 3, "the leading minor of order 3 is not positive definite");
        let (mut lu, mut x, mut ipiv, mut info) = (g.clone(), rhs.clone(), vec![0; n], -1);
        unsafe { dgesv_(&ni, &2, lu.as_mut_ptr(), &ni, ipiv.as_mut_ptr(), x.as_mut_ptr(), &ni, &mut info) };
        assert!(info == 0 && (&g * &x - &rhs).amax() < 1e-12);
        let (v, mut y, mut ys) = (matrix(n, 1, 8), matrix(n, 1, 9), matrix(n, 1, 9));
        let (expected, expected_s) = (g.transpose() * &v * 3.0 - &y, &spd * &v * 3.0 - &y);
        unsafe {
            dgemv_(&ch(b'T'), &ni, &ni, &3.0, g.as_ptr(), &ni, v.as_ptr(), &1, &-1.0, y.as_mut_ptr(), &1);
            dsymv_(&ch(b'L'), &ni, &3.0, spd.as_ptr(), &ni, v.as_ptr(), &1, &-1.0, ys.as_mut_ptr(), &1);
        }
        assert!((y - expected).amax() < 1e-13 && (ys - expected_s).amax() < 1e-12);
    }

    #[test]
    fn syevr_and_gesdd_decompose() {
        let n = 6;
        let g = matrix(n, n, 10);
        let sym = &g + g.transpose();
        let (mut a, mut w, mut z) = (sym.clone(), vec![0.0; n], DMatrix::zeros(n, n));
        let (ni, mut m, mut info) = (n as c_int, 0, -1);
        let (mut isuppz, mut work, mut iwork) = (vec![0; 2 * n], vec![0.0; 1], vec![0; 1]);
        unsafe {
            dsyevr_(
                &ch(b'V'),
                &ch(b'A'),
                &ch(b'U'),
                &ni,
                a.as_mut_ptr(),
                &ni,
                &0.0,
                &0.0,
                &0,
                &0,
                &-1.0,
                &mut m,
                w.as_mut_ptr(),
                z.as_mut_ptr(),
                &ni,
                isuppz.as_mut_ptr(),
                work.as_mut_ptr(),
                &1,
                iwork.as_mut_ptr(),
                &1,
                &mut info,
            )
        };
        assert_eq!((info, m), (0, n as c_int));
        assert!(w.windows(2).all(|p| p[0] <= p[1]), "ascending: {w:?}");
        let recon = &z * DMatrix::from_diagonal(&nalgebra::DVector::from_vec(w)) * z.transpose();
        assert!((recon - &sym).amax() < 1e-12 && (z.transpose() * &z - DMatrix::identity(n, n)).amax() < 1e-12);
        let (r, c) = (6, 4);
        let b = matrix(r, c, 11);
        let (mut a, mut s, mut u, mut vt) = (b.clone(), vec![0.0; c], DMatrix::zeros(r, c), DMatrix::zeros(c, c));
        let (ri, ci, mut info) = (r as c_int, c as c_int, -1);
        let mut iw = vec![0; 8 * c];
        unsafe {
            dgesdd_(
                &ch(b'S'),
                &ri,
                &ci,
                a.as_mut_ptr(),
                &ri,
                s.as_mut_ptr(),
                u.as_mut_ptr(),
                &ri,
                vt.as_mut_ptr(),
                &ci,
                work.as_mut_ptr(),
                &1,
                iw.as_mut_ptr(),
                &mut info,
            )
        };
        assert_eq!(info, 0);
        assert!(s.windows(2).all(|p| p[0] >= p[1]), "descending: {s:?}");
        let recon = &u * DMatrix::from_diagonal(&nalgebra::DVector::from_vec(s)) * &vt;
        assert!((recon - &b).amax() < 1e-12);
        let mut nan = b.clone();
        nan[(1, 1)] = f64::NAN;
        unsafe {
            dgesdd_(
                &ch(b'S'),
                &ri,
                &ci,
                nan.as_mut_ptr(),
                &ri,
                [0.0; 4].as_mut_ptr(),
                u.as_mut_ptr(),
                &ri,
                vt.as_mut_ptr(),
                &ci,
                work.as_mut_ptr(),
                &1,
                iw.as_mut_ptr(),
                &mut info,
            )
        };
        assert_eq!(info, 1, "a NaN is reported through info, not a panic");
    }
}
