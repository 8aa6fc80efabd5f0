//! Complex arithmetic over a real [`Scalar`] (f64, or dual numbers for gradients).
use std::ops::{Add, Div, Mul, Neg, Sub};

/// Real arithmetic the function recursions are written in (f64, or dual numbers for gradients).
pub(crate) trait Scalar:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> + Neg<Output = Self>
{
    /// A constant.
    fn cst(x: f64) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
}

impl Scalar for f64 {
    fn cst(x: f64) -> Self {
        x
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

/// A complex number over a [`Scalar`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Cx<T> {
    /// Real part.
    pub re: T,
    /// Imaginary part.
    pub im: T,
}

impl<T: Scalar> Cx<T> {
    pub(crate) fn add(self, o: Self) -> Self {
        Cx { re: self.re + o.re, im: self.im + o.im }
    }
    pub(crate) fn mul(self, o: Self) -> Self {
        Cx { re: self.re * o.re - self.im * o.im, im: self.re * o.im + self.im * o.re }
    }
    pub(crate) fn norm2(self) -> T {
        self.re * self.re + self.im * self.im
    }
    pub(crate) fn div(self, o: Self) -> Self {
        let d = o.norm2();
        let n = self.mul(Cx { re: o.re, im: -o.im });
        Cx { re: n.re / d, im: n.im / d }
    }
}
