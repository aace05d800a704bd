//! The number type of the closed loop: `f64` for one run, [`F64x4`] for four runs of a
//! study advanced in lock-step, one per SIMD lane.
//!
//! A Monte Carlo study runs many copies of the same closed loop that differ only in
//! numbers (ε, gains, seeds). Four of them in the four lanes of an AVX2 register cost
//! about what one costs alone, since every arithmetic instruction of the loop then does
//! the work of four runs. Lanes never mix: every operation of [`Real`] acts lane by lane
//! and rounds exactly as the `f64` operation does, so a run's numbers are bit-identical
//! whether it ran alone or in a lane, and whichever runs shared its batch.

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

use nalgebra::Scalar;
use num_traits::{One, Zero};

use crate::math;

/// The widest lane type's number of lanes.
pub const MAX_LANES: usize = 4;

/// A set of lanes (bit l for lane l), e.g. those whose mass matrix is not positive
/// definite.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LaneMask(u8);

impl LaneMask {
    /// No lane.
    pub const NONE: LaneMask = LaneMask(0);
    /// Every lane (of any width).
    pub const ALL: LaneMask = LaneMask(u8::MAX);

    /// The lanes l < `lanes` for which `f(l)` holds.
    #[inline(always)]
    pub fn from_fn(lanes: usize, f: impl Fn(usize) -> bool) -> Self {
        LaneMask((0..lanes).fold(0, |m, l| m | (u8::from(f(l)) << l)))
    }

    /// Whether lane `l` is in the set.
    #[inline(always)]
    pub fn has(self, l: usize) -> bool {
        self.0 >> l & 1 == 1
    }

    /// The lanes in either set.
    #[inline(always)]
    pub fn union(self, other: LaneMask) -> LaneMask {
        LaneMask(self.0 | other.0)
    }

    /// Whether the set is not empty.
    #[inline(always)]
    pub fn any(self) -> bool {
        self.0 != 0
    }
}

/// A real number, or several in lanes: what the closed loop's arithmetic needs.
///
/// Comparisons have no place here: a branch on a value becomes a lane-wise select
/// inside one of these methods.
pub trait Real:
    Scalar
    + Copy
    + Zero
    + One
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + DivAssign
    + Send
    + Sync
{
    /// Number of lanes.
    const LANES: usize;
    /// `v` in every lane.
    fn splat(v: f64) -> Self;
    /// Lane `i`.
    fn lane(self, i: usize) -> f64;
    /// Lane i = f(i).
    fn from_lanes(f: impl FnMut(usize) -> f64) -> Self;
    /// `self` with lane `i` replaced by `v`.
    fn with_lane(self, i: usize, v: f64) -> Self;
    /// The lanes that hold a NaN or an infinity.
    fn non_finite(self) -> LaneMask;
    /// max(self, o) (for finite values).
    fn max(self, o: Self) -> Self;
    /// 1/x, or 0 where x = 0.
    fn recip_or_zero(self) -> Self;
    /// |x|.
    fn abs(self) -> Self;
    /// √x.
    fn sqrt(self) -> Self;
    /// self · a + b with one rounding.
    fn mul_add(self, a: Self, b: Self) -> Self;
    /// |self| with the sign of `sign`.
    fn copysign(self, sign: Self) -> Self;
    /// sgn(x) with sgn(0) = 0 (sgn(NaN) = ±1: a NaN argument has made the rate NaN anyway).
    fn sgn(self) -> Self;
    /// x clipped to [−limit, limit] (limit ≥ 0); a NaN stays NaN.
    fn clip(self, limit: Self) -> Self;
    /// (sin x, cos x), [`math::sin_cos`] lane by lane.
    fn sin_cos(self) -> (Self, Self);
    /// (sin x_i, cos x_i) of M values, [`math::sin_cos_lanes`] lane by lane.
    fn sin_cos_many<const M: usize>(x: [Self; M]) -> ([Self; M], [Self; M]);
    /// sig^a(x) = |x|^a sgn(x) of M values, [`math::sig_lanes`] lane by lane.
    fn sig<const M: usize>(x: [Self; M], a: [Self; M]) -> [Self; M];
    /// [`Real::sig`] of six values, the observer's three powers of two coordinates (f64
    /// pads them to eight lanes: two AVX2 registers; six lanes would be scalarised).
    fn sig6(x: [Self; 6], a: [Self; 6]) -> [Self; 6];
}

impl Real for f64 {
    const LANES: usize = 1;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn lane(self, _i: usize) -> f64 {
        self
    }
    #[inline(always)]
    fn from_lanes(mut f: impl FnMut(usize) -> f64) -> Self {
        f(0)
    }
    #[inline(always)]
    fn with_lane(self, _i: usize, v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn non_finite(self) -> LaneMask {
        LaneMask::from_fn(1, |_| !self.is_finite())
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        f64::max(self, o)
    }
    #[inline(always)]
    fn recip_or_zero(self) -> Self {
        if self != 0.0 { 1.0 / self } else { 0.0 }
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        f64::mul_add(self, a, b)
    }
    #[inline(always)]
    fn copysign(self, sign: Self) -> Self {
        f64::copysign(self, sign)
    }
    #[inline(always)]
    fn sgn(self) -> Self {
        // branch-free and vectorisable (a sign bit and a mask): the sign of a sliding
        // variable flips at random
        if self == 0.0 { 0.0 } else { 1.0f64.copysign(self) }
    }
    #[inline(always)]
    fn clip(self, limit: Self) -> Self {
        // `f64::clamp` without its check of the bounds: a compare and a blend
        if self < -limit {
            -limit
        } else if self > limit {
            limit
        } else {
            self
        }
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        math::sin_cos(self)
    }
    #[inline(always)]
    fn sin_cos_many<const M: usize>(x: [Self; M]) -> ([Self; M], [Self; M]) {
        math::sin_cos_lanes(x)
    }
    #[inline(always)]
    fn sig<const M: usize>(x: [Self; M], a: [Self; M]) -> [Self; M] {
        math::sig_lanes(x, a)
    }
    #[inline(always)]
    fn sig6(x: [Self; 6], a: [Self; 6]) -> [Self; 6] {
        let p = math::sig_lanes(
            [x[0], x[1], x[2], x[3], x[4], x[5], x[4], x[5]],
            [a[0], a[1], a[2], a[3], a[4], a[5], a[4], a[5]],
        );
        [p[0], p[1], p[2], p[3], p[4], p[5]]
    }
}

/// Four f64 lanes (one AVX2 register).
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(32))]
pub struct F64x4(pub [f64; 4]);

impl F64x4 {
    #[inline(always)]
    fn map(self, f: impl Fn(f64) -> f64) -> Self {
        F64x4(self.0.map(f))
    }
    #[inline(always)]
    fn zip(self, o: Self, f: impl Fn(f64, f64) -> f64) -> Self {
        F64x4(std::array::from_fn(|i| f(self.0[i], o.0[i])))
    }
}

macro_rules! lane_op {
    ($tr:ident, $f:ident, $atr:ident, $af:ident, $op:tt) => {
        impl $tr for F64x4 {
            type Output = F64x4;
            #[inline(always)]
            fn $f(self, o: F64x4) -> F64x4 {
                self.zip(o, |a, b| a $op b)
            }
        }
        impl $atr for F64x4 {
            #[inline(always)]
            fn $af(&mut self, o: F64x4) {
                *self = *self $op o;
            }
        }
    };
}
lane_op!(Add, add, AddAssign, add_assign, +);
lane_op!(Sub, sub, SubAssign, sub_assign, -);
lane_op!(Mul, mul, MulAssign, mul_assign, *);
lane_op!(Div, div, DivAssign, div_assign, /);

impl Neg for F64x4 {
    type Output = F64x4;
    #[inline(always)]
    fn neg(self) -> F64x4 {
        self.map(|a| -a)
    }
}

impl Zero for F64x4 {
    #[inline(always)]
    fn zero() -> Self {
        F64x4([0.0; 4])
    }
    fn is_zero(&self) -> bool {
        self.0 == [0.0; 4]
    }
}

impl One for F64x4 {
    #[inline(always)]
    fn one() -> Self {
        F64x4([1.0; 4])
    }
}

impl Real for F64x4 {
    const LANES: usize = 4;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        F64x4([v; 4])
    }
    #[inline(always)]
    fn lane(self, i: usize) -> f64 {
        self.0[i]
    }
    #[inline(always)]
    fn from_lanes(f: impl FnMut(usize) -> f64) -> Self {
        F64x4(std::array::from_fn(f))
    }
    #[inline(always)]
    fn with_lane(mut self, i: usize, v: f64) -> Self {
        self.0[i] = v;
        self
    }
    #[inline(always)]
    fn non_finite(self) -> LaneMask {
        LaneMask::from_fn(4, |l| !self.0[l].is_finite())
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        self.zip(o, f64::max)
    }
    #[inline(always)]
    fn recip_or_zero(self) -> Self {
        self.map(Real::recip_or_zero)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        self.map(f64::abs)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        self.map(f64::sqrt)
    }
    #[inline(always)]
    fn mul_add(self, a: Self, b: Self) -> Self {
        F64x4(std::array::from_fn(|i| self.0[i].mul_add(a.0[i], b.0[i])))
    }
    #[inline(always)]
    fn copysign(self, sign: Self) -> Self {
        self.zip(sign, f64::copysign)
    }
    #[inline(always)]
    fn sgn(self) -> Self {
        self.map(Real::sgn)
    }
    #[inline(always)]
    fn clip(self, limit: Self) -> Self {
        self.zip(limit, Real::clip)
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        let (s, c) = math::sin_cos_lanes(self.0);
        (F64x4(s), F64x4(c))
    }
    #[inline(always)]
    fn sin_cos_many<const M: usize>(x: [Self; M]) -> ([Self; M], [Self; M]) {
        let sc: [(Self, Self); M] = x.map(Real::sin_cos);
        (sc.map(|p| p.0), sc.map(|p| p.1))
    }
    #[inline(always)]
    fn sig<const M: usize>(x: [Self; M], a: [Self; M]) -> [Self; M] {
        std::array::from_fn(|m| F64x4(math::sig_lanes(x[m].0, a[m].0)))
    }
    #[inline(always)]
    fn sig6(x: [Self; 6], a: [Self; 6]) -> [Self; 6] {
        // one call of 24 lanes: six registers' powers interleaved, not one after another
        let p = math::sig_lanes::<24>(
            std::array::from_fn(|i| x[i / 4].0[i % 4]),
            std::array::from_fn(|i| a[i / 4].0[i % 4]),
        );
        std::array::from_fn(|m| F64x4(std::array::from_fn(|l| p[4 * m + l])))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values that exercise every path: zero, signs, subnormal, huge, non-finite.
    const XS: [f64; 12] = [0.0, -0.0, 1e-310, -3e-9, 0.7, -1.3, 2.5, 1e6, -1e300, f64::INFINITY, f64::NAN, 0.785];

    fn lanes_of(i: usize) -> F64x4 {
        F64x4::from_lanes(|l| XS[(i + 5 * l) % XS.len()])
    }

    fn same(a: f64, b: f64) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    #[test]
    fn sgn_is_zero_at_zero_and_the_sign_elsewhere() {
        let sgn = <f64 as Real>::sgn;
        assert_eq!([sgn(0.0), sgn(-0.0)].map(f64::to_bits), [0.0f64.to_bits(); 2]);
        assert_eq!([sgn(3.0), sgn(-3.0), sgn(1e-310), sgn(-1e-310), sgn(f64::INFINITY)], [1.0, -1.0, 1.0, -1.0, 1.0]);
    }

    #[test]
    fn every_lane_rounds_as_the_scalar_does() {
        for i in 0..XS.len() {
            let (x, y) = (lanes_of(i), lanes_of(i + 1));
            let (s, c) = x.sin_cos();
            let p = F64x4::sig([x, y], [F64x4::splat(0.04), F64x4::splat(0.5)]);
            let p6 = F64x4::sig6([x, y, x, y, x, y], [F64x4::splat(0.3); 6]);
            let (sm, cm) = F64x4::sin_cos_many([x, y]);
            for l in 0..4 {
                let (xs, ys) = (x.lane(l), y.lane(l));
                let (ss, cs) = <f64 as Real>::sin_cos(xs);
                let ps = f64::sig([xs, ys], [0.04, 0.5]);
                let p6s = f64::sig6([xs, ys, xs, ys, xs, ys], [0.3; 6]);
                let (sms, cms) = f64::sin_cos_many([xs, ys]);
                let checks = [
                    ((x + y).lane(l), xs + ys),
                    ((x * y - x / y).lane(l), xs * ys - xs / ys),
                    (x.mul_add(y, -x).lane(l), xs.mul_add(ys, -xs)),
                    (x.sqrt().lane(l), xs.sqrt()),
                    (x.copysign(y).lane(l), xs.copysign(ys)),
                    (x.sgn().lane(l), Real::sgn(xs)),
                    (x.clip(y.abs()).lane(l), Real::clip(xs, ys.abs())),
                    (x.recip_or_zero().lane(l), Real::recip_or_zero(xs)),
                    (s.lane(l), ss),
                    (c.lane(l), cs),
                    (p[0].lane(l), ps[0]),
                    (p[1].lane(l), ps[1]),
                    (p6[5].lane(l), p6s[5]),
                    (sm[1].lane(l), sms[1]),
                    (cm[0].lane(l), cms[0]),
                    (sm[0].lane(l), ss),
                ];
                for (k, (got, want)) in checks.into_iter().enumerate() {
                    assert!(same(got, want), "check {k}, x = {xs:e}, y = {ys:e}: {got:e} vs {want:e}");
                }
            }
        }
    }
}
