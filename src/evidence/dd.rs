//! Double-double arithmetic for the refined quadratic term ([`super::refined`]).
//!
//! A value is the unevaluated sum `hi + lo` of two f64 with
//! `|lo| <= ulp(hi) / 2`: about 106 significant bits. Built from the
//! error-free transformations `two_sum` (Knuth) and `two_prod` (one fused
//! multiply-add). Only what the refinement needs: sums, products and
//! products with an f64.
use std::ops::{Add, AddAssign, Mul, Neg, Sub};

/// `hi + lo`, normalised.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Dd {
    /// Leading part.
    pub hi: f64,
    /// Trailing part, at most half an ulp of `hi`.
    pub lo: f64,
}

/// `s + e = a + b` exactly.
#[inline(always)]
fn two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    let bb = s - a;
    (s, (a - (s - bb)) + (b - bb))
}

/// `s + e = a + b` exactly, for `|a| >= |b|`.
#[inline(always)]
fn quick_two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    (s, b - (s - a))
}

/// `p + e = a b` exactly (one fused multiply-add).
#[inline(always)]
fn two_prod(a: f64, b: f64) -> (f64, f64) {
    let p = a * b;
    (p, a.mul_add(b, -p))
}

impl Dd {
    /// Zero.
    pub const ZERO: Dd = Dd { hi: 0.0, lo: 0.0 };

    /// An f64, exactly.
    #[inline(always)]
    pub fn new(x: f64) -> Dd {
        Dd { hi: x, lo: 0.0 }
    }

    /// The nearest f64.
    #[inline(always)]
    pub fn to_f64(self) -> f64 {
        self.hi + self.lo
    }

    /// `self * x` for an f64 `x`.
    #[inline(always)]
    pub fn mul_f64(self, x: f64) -> Dd {
        let (p, e) = two_prod(self.hi, x);
        let (hi, lo) = quick_two_sum(p, e + self.lo * x);
        Dd { hi, lo }
    }

    /// The product of two f64, exactly.
    #[inline(always)]
    pub fn prod(a: f64, b: f64) -> Dd {
        let (hi, lo) = two_prod(a, b);
        Dd { hi, lo }
    }

    /// `self^2`.
    #[inline(always)]
    pub fn square(self) -> Dd {
        self * self
    }
}

impl Add for Dd {
    type Output = Dd;
    /// The accurate ("IEEE") double-double sum.
    #[inline(always)]
    fn add(self, b: Dd) -> Dd {
        let (s, e) = two_sum(self.hi, b.hi);
        let (t, f) = two_sum(self.lo, b.lo);
        let (s, e) = quick_two_sum(s, e + t);
        let (hi, lo) = quick_two_sum(s, e + f);
        Dd { hi, lo }
    }
}

impl AddAssign for Dd {
    #[inline(always)]
    fn add_assign(&mut self, b: Dd) {
        *self = *self + b;
    }
}

impl Neg for Dd {
    type Output = Dd;
    #[inline(always)]
    fn neg(self) -> Dd {
        Dd { hi: -self.hi, lo: -self.lo }
    }
}

impl Sub for Dd {
    type Output = Dd;
    #[inline(always)]
    fn sub(self, b: Dd) -> Dd {
        self + (-b)
    }
}

impl Mul for Dd {
    type Output = Dd;
    #[inline(always)]
    fn mul(self, b: Dd) -> Dd {
        let (p, e) = two_prod(self.hi, b.hi);
        let (hi, lo) = quick_two_sum(p, e + (self.hi * b.lo + self.lo * b.hi));
        Dd { hi, lo }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sums and products keep the bits that f64 loses.
    #[test]
    fn carries_the_low_order_bits() {
        let one = Dd::new(1.0);
        let tiny = 2f64.powi(-80);
        let s = (one + Dd::new(tiny)) - one;
        assert_eq!(s.to_f64(), tiny);
        // (1 + 2^-30)^2 = 1 + 2^-29 + 2^-60 exactly.
        let x = Dd::new(1.0 + 2f64.powi(-30));
        let sq = x.square() - Dd::new(1.0 + 2f64.powi(-29));
        assert_eq!(sq.to_f64(), 2f64.powi(-60));
        let p = Dd::prod(1.0 + 2f64.powi(-30), 1.0 - 2f64.powi(-30)) - one;
        assert_eq!(p.to_f64(), -(2f64.powi(-60)));
        // 3 fl(1/3) = 1 - 2^-54, which f64 rounds to 1.
        assert_eq!((Dd::new(3.0).mul_f64(1.0 / 3.0) - one).to_f64(), -(2f64.powi(-54)));
    }
}
