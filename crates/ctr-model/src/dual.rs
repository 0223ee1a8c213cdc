//! The scalar types the integrator runs on: `f64` for values and [`Dual`] for values with exact
//! first derivatives in `D` directions (forward-mode automatic differentiation).
//!
//! `Dual` is a plain `Copy` struct with a fixed array of derivatives. We first used
//! `num_dual::DualSVec64`, whose derivative part is an `Option` of a matrix; on this
//! integrator it cost about twice as much per derivative direction (branches on every
//! operation, no vectorisation), which put the BVP and the NMPC linearisation over their time
//! budgets. The operations here are exactly the ones the model uses, each with its textbook
//! derivative rule; the derivative tests (finite differences) cover all of them. The loops over
//! the derivative array vectorise: on x86-64 the integrator runs them with AVX2 when the CPU has
//! it (`integrator::drive`), which gives the same bits as the baseline SSE2 code.

use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// A scalar the integrator runs on.
pub(crate) trait Num:
    Copy
    + From<f64>
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign<f64>
{
    /// The value.
    fn re(self) -> f64;
    /// `(sin x, cos x)`.
    fn sin_cos(self) -> (Self, Self);
    /// Square root.
    fn sqrt(self) -> Self;
    /// True when the value and every derivative are zero.
    fn is_zero(self) -> bool;
    /// True when every derivative is zero (a constant: products with it can be taken with its
    /// value alone, the same numbers up to the sign of zero derivatives).
    fn is_const(self) -> bool;
}

/// A scalar that combines with coefficients of type `C`: `f64` (the robot's constants), or the
/// same dual type when the robot's parameters carry derivatives (calibration).
pub(crate) trait Scalar<C>:
    Num
    + From<C>
    + Add<C, Output = Self>
    + Sub<C, Output = Self>
    + Mul<C, Output = Self>
    + Div<C, Output = Self>
{
}

impl<C, T> Scalar<C> for T where
    T: Num
        + From<C>
        + Add<C, Output = T>
        + Sub<C, Output = T>
        + Mul<C, Output = T>
        + Div<C, Output = T>
{
}

impl Num for f64 {
    #[inline(always)]
    fn re(self) -> f64 {
        self
    }
    #[inline(always)]
    fn sin_cos(self) -> (f64, f64) {
        f64::sin_cos(self)
    }
    #[inline(always)]
    fn sqrt(self) -> f64 {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn is_zero(self) -> bool {
        self == 0.0
    }
    #[inline(always)]
    fn is_const(self) -> bool {
        true
    }
}

/// A value with its derivatives in `D` directions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Dual<const D: usize> {
    /// The value.
    pub re: f64,
    /// The derivatives.
    pub eps: [f64; D],
}

impl<const D: usize> Dual<D> {
    /// The independent variable number `k` with value `re` (derivative 1 in direction k).
    pub fn variable(re: f64, k: usize) -> Self {
        let mut eps = [0.0; D];
        eps[k] = 1.0;
        Dual { re, eps }
    }

    #[inline(always)]
    fn chain(self, f: f64, df: f64) -> Self {
        let mut eps = self.eps;
        for e in &mut eps {
            *e *= df;
        }
        Dual { re: f, eps }
    }
}

impl<const D: usize> From<f64> for Dual<D> {
    #[inline(always)]
    fn from(re: f64) -> Self {
        Dual { re, eps: [0.0; D] }
    }
}

impl<const D: usize> Add for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn add(mut self, o: Self) -> Self {
        self.re += o.re;
        for i in 0..D {
            self.eps[i] += o.eps[i];
        }
        self
    }
}

impl<const D: usize> Sub for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn sub(mut self, o: Self) -> Self {
        self.re -= o.re;
        for i in 0..D {
            self.eps[i] -= o.eps[i];
        }
        self
    }
}

impl<const D: usize> Mul for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        let mut eps = [0.0; D];
        for i in 0..D {
            eps[i] = self.eps[i] * o.re + o.eps[i] * self.re;
        }
        Dual {
            re: self.re * o.re,
            eps,
        }
    }
}

impl<const D: usize> Div for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn div(self, o: Self) -> Self {
        let inv = 1.0 / o.re;
        let q = self.re * inv;
        let mut eps = [0.0; D];
        for i in 0..D {
            eps[i] = (self.eps[i] - q * o.eps[i]) * inv;
        }
        Dual { re: q, eps }
    }
}

impl<const D: usize> Neg for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn neg(mut self) -> Self {
        self.re = -self.re;
        for e in &mut self.eps {
            *e = -*e;
        }
        self
    }
}

impl<const D: usize> Add<f64> for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn add(mut self, o: f64) -> Self {
        self.re += o;
        self
    }
}

impl<const D: usize> Sub<f64> for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn sub(mut self, o: f64) -> Self {
        self.re -= o;
        self
    }
}

impl<const D: usize> Mul<f64> for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn mul(mut self, o: f64) -> Self {
        self.re *= o;
        for e in &mut self.eps {
            *e *= o;
        }
        self
    }
}

impl<const D: usize> Div<f64> for Dual<D> {
    type Output = Self;
    #[inline(always)]
    fn div(self, o: f64) -> Self {
        self * (1.0 / o)
    }
}

impl<const D: usize> AddAssign for Dual<D> {
    #[inline(always)]
    fn add_assign(&mut self, o: Self) {
        *self = *self + o;
    }
}

impl<const D: usize> SubAssign for Dual<D> {
    #[inline(always)]
    fn sub_assign(&mut self, o: Self) {
        *self = *self - o;
    }
}

impl<const D: usize> MulAssign<f64> for Dual<D> {
    #[inline(always)]
    fn mul_assign(&mut self, o: f64) {
        *self = *self * o;
    }
}

impl<const D: usize> Num for Dual<D> {
    #[inline(always)]
    fn re(self) -> f64 {
        self.re
    }
    #[inline(always)]
    fn sin_cos(self) -> (Self, Self) {
        let (s, c) = self.re.sin_cos();
        (self.chain(s, c), self.chain(c, -s))
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        let r = self.re.sqrt();
        self.chain(r, 0.5 / r)
    }
    #[inline(always)]
    fn is_zero(self) -> bool {
        self.re == 0.0 && self.is_const()
    }
    #[inline(always)]
    fn is_const(self) -> bool {
        self.eps.iter().all(|e| *e == 0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each rule against a central difference of the same expression.
    #[test]
    fn rules_match_finite_differences() {
        fn f<T: Num>(x: T, y: T) -> T {
            let (s, c) = (x * y).sin_cos();
            (s + c * x) / (y * y + 1.0) - (x * 3.0 + 2.0).sqrt() * 0.5 + (-x) / 4.0 - (y - 1.0)
        }
        let (x0, y0) = (0.7, -1.3);
        let d = f(Dual::<2>::variable(x0, 0), Dual::<2>::variable(y0, 1));
        assert!((d.re - f(x0, y0)).abs() < 1e-15);
        let h = 1e-6;
        let dx = (f(x0 + h, y0) - f(x0 - h, y0)) / (2.0 * h);
        let dy = (f(x0, y0 + h) - f(x0, y0 - h)) / (2.0 * h);
        assert!(
            (d.eps[0] - dx).abs() < 1e-8 && (d.eps[1] - dy).abs() < 1e-8,
            "{d:?} {dx} {dy}"
        );
        let mut a = Dual::<2>::variable(2.0, 0);
        a += Dual::variable(1.0, 1);
        a -= Dual::from(0.5);
        a *= 2.0;
        assert_eq!(
            a,
            Dual {
                re: 5.0,
                eps: [2.0, 2.0]
            }
        );
    }
}
