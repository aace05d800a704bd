//! Elementary functions of the inner loop: |x|^a and (sin x, cos x).
//!
//! The closed loop of the FTISMDO spends most of its time in sig^a(x) = |x|^a sgn(x)
//! (six per evaluation on the 2-link arm) and in the plants' sin/cos. These kernels are
//! straight-line code over `mul_add` (exactly rounded fused multiply–add, so the result
//! does not depend on the instruction set), branch-free on the normal path so that
//! [`sig_lanes`] vectorises across its lanes, and inlined into the caller.
//!
//! Algorithms (fdlibm, Sun Microsystems 1993, as in musl and the `libm` crate): ln by
//! reduction to m ∈ [√½, √2) and the Lg1…Lg7 series of s = f/(2 + f) (e_log.c); exp by
//! reduction modulo ln 2 (e_exp.c) and the Taylor series to degree 13 in Estrin's scheme
//! (no division, short dependency chains); sin and cos by
//! Cody–Waite reduction modulo π/2 in three 33-bit pieces (e_rem_pio2.c, medium case) and
//! the S1…S6, C1…C6 kernels (k_sin.c, k_cos.c). Here ln x is carried in double-double and
//! a·ln x is formed exactly (FMA), so that x^a keeps its accuracy for tiny or huge x.
//!
//! Accuracy, measured against glibc on 3·10⁶ log-uniform samples (tests below): x^a
//! within 1.5 ulp for a ∈ (0, 1] over [1e−307, 1e307]; sin and cos within 1 ulp on
//! [−20, 20] and at the multiples of π/2. Outside the fast path (x not a normal positive
//! number, |a ln x| ≥ 700, |x| ≥ 1e5 for sin/cos) the standard library is called.

// The coefficients as fdlibm publishes them, with digits beyond an f64's.
#![allow(clippy::excessive_precision)]

const SHIFT: f64 = 6755399441055744.0; // 1.5·2^52: adding it rounds to an integer
const TWO_52_PLUS_BIAS: f64 = 4503599627370496.0 + 1023.0;

const LN2_HI: f64 = 6.93147180369123816490e-01;
const LN2_LO: f64 = 1.90821492927058770002e-10;
const INV_LN2: f64 = std::f64::consts::LOG2_E;
const LG1: f64 = 6.666666666666735130e-01;
const LG2: f64 = 3.999999999940941908e-01;
const LG3: f64 = 2.857142874366239149e-01;
const LG4: f64 = 2.222219843214978396e-01;
const LG5: f64 = 1.818357216161805012e-01;
const LG6: f64 = 1.531383769920937332e-01;
const LG7: f64 = 1.479819860511658591e-01;

const INV_PIO2: f64 = std::f64::consts::FRAC_2_PI;
const PIO2_1: f64 = 1.57079632673412561417e+00;
const PIO2_2: f64 = 6.07710050630396597660e-11;
const PIO2_3: f64 = 2.02226624871116645580e-21;
const PIO2_3T: f64 = 8.47842766036889956997e-32;
const S1: f64 = -1.66666666666666324348e-01;
const S2: f64 = 8.33333333332248946124e-03;
const S3: f64 = -1.98412698298579493134e-04;
const S4: f64 = 2.75573137070700676789e-06;
const S5: f64 = -2.50507602534068634195e-08;
const S6: f64 = 1.58969099521155010221e-10;
const C1: f64 = 4.16666666666666019037e-02;
const C2: f64 = -1.38888888888741095749e-03;
const C3: f64 = 2.48015872894767294178e-05;
const C4: f64 = -2.75573143513906633035e-07;
const C5: f64 = 2.08757232129817482790e-09;
const C6: f64 = -1.13596475577881948265e-11;

/// Knuth's TwoSum: a + b = s + e exactly.
#[inline(always)]
fn two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    let bb = s - a;
    (s, (a - (s - bb)) + (b - bb))
}

/// ln x in pieces for a normal x > 0: ln x = hi + (s³ P + rest), hi = k ln2_hi + f rounded
/// and the rest (the series' part, ln2_lo and the rounding error) below |hi| / 5.
///
/// The low part is left as a product and a sum so that [`pow_fast_path`] scales it by a
/// and folds it into a·hi's rounding error with two FMAs, the second the only one that
/// waits for the series P.
#[derive(Clone, Copy)]
struct LnParts {
    hi: f64,
    s3: f64,
    series: f64,
    rest: f64,
}

#[inline(always)]
fn ln_parts(x: f64) -> LnParts {
    // x = 2^k m, m ∈ [√½, √2); k as a double without an integer conversion
    let ix = x.to_bits().wrapping_add(0x3ff0_0000_0000_0000 - 0x3fe6_a09e_0000_0000);
    let k = f64::from_bits((ix >> 52) | 0x4330_0000_0000_0000) - TWO_52_PLUS_BIAS;
    let m = f64::from_bits((ix & 0x000f_ffff_ffff_ffff).wrapping_add(0x3fe6_a09e_0000_0000));
    let f = m - 1.0;
    // m + 1 is 2 + f (f is exact, so both round the same number) without waiting for f
    let s = f / (m + 1.0);
    let z = s * s;
    let w = z * z;
    // R = z P, P = LG1 + LG2 z + … + LG7 z^6 by Estrin's scheme (short dependency chains:
    // x^a is on the closed loop's critical path)
    let low = LG4.mul_add(z, LG3).mul_add(w, LG2.mul_add(z, LG1));
    let high = LG7.mul_add(w, LG6.mul_add(z, LG5));
    let series = high.mul_add(w * w, low);
    let hfsq = 0.5 * f * f;
    // ln m = f + (s (hfsq + R) − hfsq) = f + s³ P + (s hfsq − hfsq)
    let (hi, e) = two_sum(k * LN2_HI, f);
    LnParts { hi, s3: s * z, series, rest: hfsq.mul_add(s, -hfsq) + (e + k * LN2_LO) }
}

/// e^(hi + lo) for |hi| < 700 and |lo| ≪ |hi|.
#[inline(always)]
fn exp_double_double(hi: f64, lo: f64) -> f64 {
    let shifted = hi.mul_add(INV_LN2, SHIFT);
    let k = shifted - SHIFT;
    // r = hi − k ln2 + lo, every part but lo known early
    let r = k.mul_add(-LN2_LO, k.mul_add(-LN2_HI, hi)) + lo;
    // e^r = 1 + r + r² Q(r), Q the Taylor series to r^13/13! (truncation < 5e−18 for
    // |r| ≤ ln2/2), by Estrin's scheme: no division, short dependency chains
    let r2 = r * r;
    let r4 = r2 * r2;
    let r8 = r4 * r4;
    let q0 = (1.0 / 6.0f64).mul_add(r, 0.5);
    let q1 = (1.0 / 120.0f64).mul_add(r, 1.0 / 24.0);
    let q2 = (1.0 / 5040.0f64).mul_add(r, 1.0 / 720.0);
    let q3 = (1.0 / 362880.0f64).mul_add(r, 1.0 / 40320.0);
    let q4 = (1.0 / 39916800.0f64).mul_add(r, 1.0 / 3628800.0);
    let q5 = (1.0 / 6227020800.0f64).mul_add(r, 1.0 / 479001600.0);
    let q = q5.mul_add(r2, q4).mul_add(r8, q3.mul_add(r2, q2).mul_add(r4, q1.mul_add(r2, q0)));
    // 2^k: the low bits of `shifted` hold k in two's complement
    let scale = f64::from_bits(shifted.to_bits().wrapping_add(0x3ff) << 52);
    // 2^k (1 + t) in one rounding
    scale.mul_add(r2.mul_add(q, r), scale)
}

/// x^a for a normal x > 0, and whether |a ln x| < 700 (the fast path's domain).
#[inline(always)]
fn pow_fast_path(x: f64, a: f64) -> (f64, bool) {
    let ln = ln_parts(x);
    let p = a * ln.hi;
    let p_err = a.mul_add(ln.hi, -p);
    // a·(s³ P + rest) + p_err: the series P meets a single FMA
    let lo = (a * ln.s3).mul_add(ln.series, a.mul_add(ln.rest, p_err));
    (exp_double_double(p, lo), p.abs() < 700.0)
}

/// sig^a(x) by the fast path, and whether x is in its domain (zero, or |x| normal and
/// |a ln |x|| < 700).
#[inline(always)]
fn sig_fast_path(x: f64, a: f64) -> (f64, bool) {
    let ax = x.abs();
    // a zero, subnormal or non-finite |x| makes a meaningless v here: zero is masked
    // below, the others are off the fast path
    let (v, in_range) = pow_fast_path(ax, a);
    let normal = ax >= f64::MIN_POSITIVE;
    let finite = ax < f64::INFINITY;
    (if x == 0.0 { 0.0 } else { v.copysign(x) }, (x == 0.0) | (in_range & normal & finite))
}

/// sig^a(x) = |x|^a sgn(x) lane by lane, sgn(0) = 0 (paper's notation, eq. 36 ff.).
///
/// Each lane's result depends on that lane alone (a lane off the fast path does not send
/// the others to the slow one), so that a value is the same whatever it is batched with.
#[inline(always)]
pub fn sig_lanes<const M: usize>(x: [f64; M], a: [f64; M]) -> [f64; M] {
    let mut out = [0.0; M];
    let mut fast = true;
    for i in 0..M {
        let (v, on_fast_path) = sig_fast_path(x[i], a[i]);
        // `&`, not `&&`, keeps the loop free of branches (and vectorised)
        fast &= on_fast_path;
        out[i] = v;
    }
    if !fast {
        for i in 0..M {
            if !sig_fast_path(x[i], a[i]).1 {
                out[i] = x[i].abs().powf(a[i]).copysign(x[i]);
            }
        }
    }
    out
}

/// sig^a(x) = |x|^a sgn(x), sgn(0) = 0.
#[inline(always)]
pub fn sig(x: f64, a: f64) -> f64 {
    sig_lanes([x], [a])[0]
}

/// sin(y + yl) for |y| ≤ π/4, |yl| ≤ ulp(y)/2 (fdlibm k_sin.c).
#[inline(always)]
fn sin_kernel(y: f64, yl: f64) -> f64 {
    let z = y * y;
    let w = z * z;
    let v = z * y;
    let r = S3.mul_add(z, S2) + z * w * S6.mul_add(z, S5) + S4 * w;
    y - ((z * (0.5 * yl - v * r) - yl) - v * S1)
}

/// cos(y + yl) for |y| ≤ π/4, |yl| ≤ ulp(y)/2 (fdlibm k_cos.c).
#[inline(always)]
fn cos_kernel(y: f64, yl: f64) -> f64 {
    let z = y * y;
    let w = z * z;
    let r = z * C3.mul_add(z, C2).mul_add(z, C1) + w * w * C6.mul_add(z, C5).mul_add(z, C4);
    let hz = 0.5 * z;
    let wc = 1.0 - hz;
    wc + (((1.0 - wc) - hz) + z.mul_add(r, -y * yl))
}

/// (sin x, cos x).
#[inline(always)]
pub fn sin_cos(x: f64) -> (f64, f64) {
    if x.abs() <= std::f64::consts::FRAC_PI_4 {
        return (sin_kernel(x, 0.0), cos_kernel(x, 0.0));
    }
    let ([s], [c]) = sin_cos_lanes([x]);
    (s, c)
}

/// (sin x_i, cos x_i) lane by lane, branch-free for |x_i| < 1e5.
#[inline(always)]
pub fn sin_cos_lanes<const M: usize>(x: [f64; M]) -> ([f64; M], [f64; M]) {
    let (mut sin, mut cos) = ([0.0; M], [0.0; M]);
    let mut fast = true;
    for i in 0..M {
        fast &= x[i].abs() < 1e5;
        // |x| ≤ π/4 is not reduced (n = 0), as in [`sin_cos`]: the same bits either way
        let small = x[i].abs() <= std::f64::consts::FRAC_PI_4;
        let shifted = if small { SHIFT } else { x[i].mul_add(INV_PIO2, SHIFT) };
        let n = shifted - SHIFT;
        // y + yl = x − n π/2, π/2 = P1 + P2 + P3 + P3T with n·Pi exact for |n| < 2^20
        let r1 = n.mul_add(-PIO2_1, x[i]);
        let (r2, e2) = two_sum(r1, -n * PIO2_2);
        let (r3, e3) = two_sum(r2, -n * PIO2_3);
        let tail = n.mul_add(-PIO2_3T, e2 + e3);
        let y = r3 + tail;
        let yl = (r3 - y) + tail;
        let (s, c) = (sin_kernel(y, yl), cos_kernel(y, yl));
        // quadrant n mod 4 from the low bits of `shifted`
        let quadrant = shifted.to_bits() & 3;
        let (s, c) = if quadrant & 1 == 1 { (c, s) } else { (s, c) };
        // sin(±0) = ±0 (r3 + tail turns −0 into +0)
        sin[i] = if x[i] == 0.0 {
            x[i]
        } else if quadrant >= 2 {
            -s
        } else {
            s
        };
        cos[i] = if quadrant == 1 || quadrant == 2 { -c } else { c };
    }
    if !fast {
        for i in 0..M {
            if !(x[i].abs() < 1e5) {
                (sin[i], cos[i]) = x[i].sin_cos();
            }
        }
    }
    (sin, cos)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Relative difference in units of f64::EPSILON.
    fn ulps(got: f64, want: f64) -> f64 {
        if got == want { 0.0 } else { (got - want).abs() / (want.abs() * f64::EPSILON) }
    }

    /// Log-uniform samples on [10^lo, 10^hi] from a fixed LCG.
    fn log_uniform(n: usize, lo: f64, hi: f64) -> impl Iterator<Item = f64> {
        let mut s: u64 = 0x2545_f491_4f6c_dd1d;
        (0..n).map(move |_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            10f64.powf(lo + (hi - lo) * (s >> 11) as f64 / (1u64 << 53) as f64)
        })
    }

    #[test]
    fn sig_matches_the_standard_library_within_one_and_a_half_ulp() {
        for a in [0.001, 0.04, 0.5, 2.0 / 3.0, 0.8, 0.96, 1.0] {
            let worst = log_uniform(300_000, -307.0, 307.0)
                .map(|x| ulps(sig(-x, a), -x.powf(a)).max(ulps(sig(x, a), x.powf(a))))
                .fold(0.0, f64::max);
            assert!(worst <= 1.5, "a = {a}: {worst} ulp");
        }
    }

    #[test]
    fn sig_handles_zero_and_values_off_the_fast_path() {
        assert_eq!(sig(0.0, 0.04), 0.0);
        assert_eq!(sig(-0.0, 0.5), 0.0);
        let tiny = 1e-310; // subnormal
        assert_eq!(sig(tiny, 0.5), tiny.powf(0.5));
        assert_eq!(sig(-tiny, 0.5), -tiny.powf(0.5));
        assert_eq!(sig(f64::INFINITY, 0.5), f64::INFINITY);
        assert!(sig(f64::NAN, 0.5).is_nan());
        // a lane off the fast path takes the standard library; the others keep theirs
        let out = sig_lanes([1e-310, 0.3, -2.0, 0.0], [0.5, 0.04, 0.7, 0.3]);
        assert_eq!(out, [1e-310f64.powf(0.5), sig(0.3, 0.04), sig(-2.0, 0.7), 0.0]);
    }

    #[test]
    fn sin_cos_matches_the_standard_library_within_one_ulp() {
        let mut worst: f64 = 0.0;
        for x in log_uniform(300_000, -8.0, 4.9) {
            for x in [x, -x] {
                let ((s, c), (gs, gc)) = (sin_cos(x), x.sin_cos());
                worst = worst.max(ulps(s, gs)).max(ulps(c, gc));
            }
        }
        assert!(worst <= 1.0, "{worst} ulp");
    }

    #[test]
    fn sin_cos_keeps_full_accuracy_next_to_multiples_of_half_pi() {
        // worst cancellation of the argument reduction: x within an ulp of k π/2
        let mut worst: f64 = 0.0;
        for k in 1..60_000 {
            let x0 = k as f64 * std::f64::consts::FRAC_PI_2;
            for x in [x0.next_down(), x0, x0.next_up()] {
                let ((s, c), (gs, gc)) = (sin_cos(x), x.sin_cos());
                worst = worst.max(ulps(s, gs)).max(ulps(c, gc));
            }
        }
        assert!(worst <= 1.0, "{worst} ulp");
        assert_eq!(sin_cos(1e6), 1e6f64.sin_cos());
        assert!(sin_cos(f64::NAN).0.is_nan());
    }
}
