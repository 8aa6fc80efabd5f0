//! Double-double arithmetic: an unevaluated sum `hi + lo` of two f64 with
//! `|lo| <= ulp(hi) / 2`, about 106 significant bits (~32 decimal digits).
//!
//! Built from the error-free transformations `two_sum` (Knuth) and
//! `two_prod` (one fused multiply-add). Written for this test suite only.
use std::ops::{Add, AddAssign, Div, Mul, Neg, Sub, SubAssign};

/// Unit roundoff of double-double arithmetic, `2^-104` (conservative).
pub const EPS_DD: f64 = 4.930380657631324e-32;

/// `hi + lo`, normalised.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Dd {
    pub hi: f64,
    pub lo: f64,
}

/// `s + e = a + b` exactly.
#[inline]
fn two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    let bb = s - a;
    (s, (a - (s - bb)) + (b - bb))
}

/// `s + e = a + b` exactly, requires `|a| >= |b|` (or a = 0).
#[inline]
fn quick_two_sum(a: f64, b: f64) -> (f64, f64) {
    let s = a + b;
    (s, b - (s - a))
}

/// `p + e = a * b` exactly (barring underflow).
#[inline]
fn two_prod(a: f64, b: f64) -> (f64, f64) {
    let p = a * b;
    (p, a.mul_add(b, -p))
}

impl Dd {
    pub const ZERO: Dd = Dd { hi: 0.0, lo: 0.0 };
    pub const ONE: Dd = Dd { hi: 1.0, lo: 0.0 };

    #[inline]
    pub fn new(x: f64) -> Dd {
        Dd { hi: x, lo: 0.0 }
    }

    #[inline]
    fn norm(hi: f64, lo: f64) -> Dd {
        let (h, l) = quick_two_sum(hi, lo);
        Dd { hi: h, lo: l }
    }

    /// The nearest f64.
    #[inline]
    pub fn to_f64(self) -> f64 {
        self.hi + self.lo
    }

    #[inline]
    pub fn abs(self) -> Dd {
        if self.hi < 0.0 {
            -self
        } else {
            self
        }
    }

    /// `self * x` for an f64 `x` (cheaper than a full product).
    #[inline]
    pub fn mul_f64(self, x: f64) -> Dd {
        let (p, e) = two_prod(self.hi, x);
        Dd::norm(p, e + self.lo * x)
    }

    /// Multiply by a power of two (exact).
    #[inline]
    pub fn ldexp(self, k: i32) -> Dd {
        let f = 2f64.powi(k);
        Dd { hi: self.hi * f, lo: self.lo * f }
    }

    /// `self^k` by repeated squaring (k >= 0).
    pub fn powi(self, mut k: u32) -> Dd {
        let mut base = self;
        let mut acc = Dd::ONE;
        while k > 0 {
            if k & 1 == 1 {
                acc = acc * base;
            }
            base = base * base;
            k >>= 1;
        }
        acc
    }

    /// Square root: f64 estimate, then one Newton step in double-double.
    pub fn sqrt(self) -> Dd {
        assert!(self.hi >= 0.0, "sqrt of a negative double-double {self:?}");
        if self.hi == 0.0 {
            return Dd::ZERO;
        }
        let q = Dd::new(self.hi.sqrt());
        q + (self - q * q) / q.mul_f64(2.0)
    }

    /// `exp(x)`: x = k ln 2 + r, exp(r) = (1 + expm1(r / 2^10))^(2^10)
    /// with the Taylor series of expm1 and the squarings done on expm1
    /// (`t -> 2t + t^2`), which keeps the relative precision.
    pub fn exp(self) -> Dd {
        assert!(self.hi.abs() < 700.0, "exp argument out of range: {}", self.hi);
        let ln2 = ln2();
        let k = (self.hi / ln2.hi).round();
        let r = (self - ln2.mul_f64(k)).ldexp(-10);
        // expm1(r) for |r| < 3.4e-4: 12 terms leave < 1e-45.
        let mut term = r;
        let mut t = r;
        for n in 2..=12 {
            term = (term * r) / Dd::new(n as f64);
            t += term;
        }
        for _ in 0..10 {
            t = t.mul_f64(2.0) + t * t;
        }
        (t + Dd::ONE).ldexp(k as i32)
    }

    /// Natural logarithm: f64 estimate, then two Newton steps on
    /// `f(y) = exp(y) - x` in double-double (each doubles the digits).
    pub fn ln(self) -> Dd {
        assert!(self.hi > 0.0, "ln of a non-positive double-double {self:?}");
        let mut y = Dd::new(self.hi.ln());
        for _ in 0..2 {
            y = y + self * (-y).exp() - Dd::ONE;
        }
        y
    }
}

/// `atanh(1/q)` by its series (q >= 3).
fn atanh_inv(q: f64) -> Dd {
    let z = Dd::ONE / Dd::new(q);
    let z2 = z * z;
    let mut pw = z;
    let mut s = z;
    let mut k = 1.0;
    loop {
        pw = pw * z2;
        k += 2.0;
        let t = pw / Dd::new(k);
        s += t;
        if t.hi.abs() < 1e-40 * s.hi.abs() {
            return s;
        }
    }
}

/// `atan(1/q)` by its series (q >= 5).
fn atan_inv(q: f64) -> Dd {
    let z = Dd::ONE / Dd::new(q);
    let z2 = z * z;
    let mut pw = z;
    let mut s = z;
    let mut k = 1.0;
    let mut sign = 1.0;
    loop {
        pw = pw * z2;
        k += 2.0;
        sign = -sign;
        let t = (pw / Dd::new(k)).mul_f64(sign);
        s += t;
        if t.hi.abs() < 1e-40 * s.hi.abs() {
            return s;
        }
    }
}

/// `ln 2 = 2 atanh(1/3)`, computed (not a stored constant).
pub fn ln2() -> Dd {
    atanh_inv(3.0).mul_f64(2.0)
}

/// `pi = 16 atan(1/5) - 4 atan(1/239)` (Machin), computed.
pub fn pi() -> Dd {
    atan_inv(5.0).mul_f64(16.0) - atan_inv(239.0).mul_f64(4.0)
}

impl From<f64> for Dd {
    fn from(x: f64) -> Dd {
        Dd::new(x)
    }
}

impl Neg for Dd {
    type Output = Dd;
    #[inline]
    fn neg(self) -> Dd {
        Dd { hi: -self.hi, lo: -self.lo }
    }
}

impl Add for Dd {
    type Output = Dd;
    /// The accurate ("IEEE") double-double sum.
    #[inline]
    fn add(self, b: Dd) -> Dd {
        let (s, e) = two_sum(self.hi, b.hi);
        let (t, f) = two_sum(self.lo, b.lo);
        let (s, e) = quick_two_sum(s, e + t);
        Dd::norm(s, e + f)
    }
}

impl Sub for Dd {
    type Output = Dd;
    #[inline]
    fn sub(self, b: Dd) -> Dd {
        self + (-b)
    }
}

impl Mul for Dd {
    type Output = Dd;
    #[inline]
    fn mul(self, b: Dd) -> Dd {
        let (p, e) = two_prod(self.hi, b.hi);
        Dd::norm(p, e + (self.hi * b.lo + self.lo * b.hi))
    }
}

impl Div for Dd {
    type Output = Dd;
    /// Long division: three f64 quotient digits.
    fn div(self, b: Dd) -> Dd {
        let q1 = self.hi / b.hi;
        let r = self - b.mul_f64(q1);
        let q2 = r.hi / b.hi;
        let r = r - b.mul_f64(q2);
        let q3 = r.hi / b.hi;
        Dd::norm(q1, q2) + Dd::new(q3)
    }
}

impl AddAssign for Dd {
    #[inline]
    fn add_assign(&mut self, b: Dd) {
        *self = *self + b;
    }
}

impl SubAssign for Dd {
    #[inline]
    fn sub_assign(&mut self, b: Dd) {
        *self = *self - b;
    }
}
