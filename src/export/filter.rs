//! The learned feedforward as a streaming filter: what `apply` computes,
//! written as taps, gains, a preview and an edge rule, and a sample-by-sample
//! model of the exported C filter (the same operations in the same order).
use crate::basis::Nonlinear;
use crate::error::{KilcError, Result};
use crate::posterior_file::PosteriorFile;

/// The filter `f = Psi(r) theta` of a posterior, in streaming form.
#[derive(Debug, Clone, PartialEq)]
pub struct Filter {
    /// Sample time in seconds.
    pub sample_time: f64,
    /// Look-ahead taps of the FIR part (`tau = -n_ac..-1`).
    pub n_ac: usize,
    /// Largest causal tap (`tau = 0..n_c`).
    pub n_c: usize,
    /// FIR taps in time order: `taps[i]` multiplies `r(t + n_ac - i)` (`tau = i - n_ac`);
    /// empty without a FIR part.
    pub taps: Vec<f64>,
    /// Nonlinear columns and their gains, in theta order.
    pub nonlinear: Vec<(Nonlinear, f64)>,
    /// Samples of look-ahead the filter needs: `max(n_ac, stencil)`.
    pub preview: usize,
    /// Samples of history the filter keeps: `max(n_c, stencil)`.
    pub history: usize,
    /// FNV-1a 64 digest of the posterior's JSON text, `fnv1a64:` and 16 hex digits.
    pub digest: String,
}

/// How far the finite differences of a nonlinear column reach on either side of `t`.
pub fn stencil(nl: Nonlinear) -> usize {
    match nl {
        Nonlinear::Coulomb | Nonlinear::Velocity | Nonlinear::Acceleration => 1,
        Nonlinear::Jerk => 2,
        Nonlinear::Snap => 3,
    }
}

/// The definition of a nonlinear column, in words (with the edge rule of `basis/`).
pub fn definition(nl: Nonlinear) -> &'static str {
    match nl {
        Nonlinear::Coulomb => "sign(D1 r) with sign(0) = 0",
        Nonlinear::Velocity => "D1 r",
        Nonlinear::Acceleration => "D2 r",
        Nonlinear::Jerk => "D1 (D2 r)",
        Nonlinear::Snap => "D1 (D1 (D2 r))",
    }
}

/// The finite differences and the edge rule, in words.
pub const DIFFERENCES: &str = "D1 x(t) = (x(t+1) - x(t-1)) / (2 Ts), at the first sample (x(1) - x(0)) / Ts, at the last \
(x(N-1) - x(N-2)) / Ts, 0 for N < 2; D2 r(t) = (r(t+1) - 2 r(t) + r(t-1)) / Ts^2, 0 at the first and the last sample";

/// The edge rule of the filter, in words.
pub const EDGES: &str = "r is 0 outside the record (t < 0 and t > N-1): the first n_c samples see zeros through the causal \
taps, the last n_ac samples see zeros through the look-ahead taps; the nonlinear columns use the one-sided differences \
above at the first and last samples; the streaming filter returns 0 for the first PREVIEW calls (samples before the \
record) and, once the end of the record is marked, reads 0 for every later input";

/// FNV-1a 64 of `text`, as `fnv1a64:` and 16 hex digits.
pub fn digest(text: &str) -> String {
    format!("fnv1a64:{:016x}", crate::text::fnv1a(text.bytes()))
}

impl Filter {
    /// The filter of a validated posterior; `origin` names the file in errors.
    pub fn of_posterior(post: &PosteriorFile, origin: &str) -> Result<Self> {
        let basis = post.config.basis();
        if post.theta.len() != basis.n_theta() {
            return Err(KilcError::input(
                format!("{origin}: theta"),
                format!("has {} entries, the configuration has {} parameters", post.theta.len(), basis.n_theta()),
            ));
        }
        if let Some(i) = post.theta.iter().position(|v| !v.is_finite()) {
            return Err(KilcError::input(format!("{origin}: theta[{i}]"), format!("{} is not finite", post.theta[i])));
        }
        let n_fir = basis.n_fir();
        let (n_ac, n_c) = basis.fir.map_or((0, 0), |l| (l.n_ac, l.n_c));
        let nonlinear: Vec<(Nonlinear, f64)> = basis.nonlinear.iter().copied().zip(post.theta[n_fir..].iter().copied()).collect();
        let reach = nonlinear.iter().map(|(nl, _)| stencil(*nl)).max().unwrap_or(0);
        Ok(Filter {
            sample_time: post.sample_time,
            n_ac,
            n_c,
            taps: post.theta[..n_fir].to_vec(),
            nonlinear,
            preview: n_ac.max(reach),
            history: n_c.max(reach),
            digest: digest(&post.to_json()),
        })
    }

    /// Parameter name of FIR tap `i` (`tau=-3`).
    pub fn tap_name(&self, i: usize) -> String {
        format!("tau={}", i as i64 - self.n_ac as i64)
    }

    /// Length of the ring buffer over the reference: `preview + 1 + history`.
    pub fn buffer(&self) -> usize {
        self.preview + 1 + self.history
    }
}

/// Arithmetic of the modelled C filter (`double` or `float`).
pub trait Real: Copy + PartialOrd + std::ops::Add<Output = Self> + std::ops::Sub<Output = Self> {
    /// The value nearest to `x` (a C conversion from `double`).
    fn of(x: f64) -> Self;
    /// As `f64` (exact).
    fn get(self) -> f64;
    /// Product.
    fn mul(self, o: Self) -> Self;
    /// Quotient.
    fn div(self, o: Self) -> Self;
}

impl Real for f64 {
    fn of(x: f64) -> Self {
        x
    }
    fn get(self) -> f64 {
        self
    }
    fn mul(self, o: Self) -> Self {
        self * o
    }
    fn div(self, o: Self) -> Self {
        self / o
    }
}

impl Real for f32 {
    fn of(x: f64) -> Self {
        x as f32
    }
    fn get(self) -> f64 {
        f64::from(self)
    }
    fn mul(self, o: Self) -> Self {
        self * o
    }
    fn div(self, o: Self) -> Self {
        self / o
    }
}

/// The coefficients one precision of the exported filter multiplies with:
/// `f = scale * (sum taps r + sum gains columns)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Coefficients {
    /// FIR taps (integers for a fixed-point export).
    pub taps: Vec<f64>,
    /// Nonlinear gains (integers for a fixed-point export).
    pub gains: Vec<f64>,
    /// The final factor (1, or the fixed-point LSB, a power of two).
    pub scale: Option<f64>,
}

/// The record's reference as the streaming filter sees it: `r(i)`, 0 outside `0..n`.
struct Record<'a, T: Real> {
    r: &'a [T],
    ts: T,
}

impl<T: Real> Record<'_, T> {
    fn at(&self, i: i64) -> T {
        if i < 0 || i as usize >= self.r.len() {
            T::of(0.0)
        } else {
            self.r[i as usize]
        }
    }
    fn n(&self) -> i64 {
        self.r.len() as i64
    }
    /// `D2 r(i)`, zero at the first and last samples.
    fn d2(&self, i: i64) -> T {
        if i <= 0 || i >= self.n() - 1 {
            return T::of(0.0);
        }
        (self.at(i + 1) - T::of(2.0).mul(self.at(i)) + self.at(i - 1)).div(self.ts.mul(self.ts))
    }
    /// Sequence `k` at `i`: 0 = r, 1 = D2 r, 2 = D1 D2 r.
    fn seq(&self, k: u8, i: i64) -> T {
        match k {
            0 => self.at(i),
            1 => self.d2(i),
            _ => self.d1(1, i),
        }
    }
    /// `D1` of sequence `k` at `i`, with the one-sided ends.
    fn d1(&self, k: u8, i: i64) -> T {
        let n = self.n();
        if n < 2 {
            return T::of(0.0);
        }
        if i == 0 {
            return (self.seq(k, 1) - self.seq(k, 0)).div(self.ts);
        }
        if i == n - 1 {
            return (self.seq(k, n - 1) - self.seq(k, n - 2)).div(self.ts);
        }
        (self.seq(k, i + 1) - self.seq(k, i - 1)).div(T::of(2.0).mul(self.ts))
    }
    fn column(&self, nl: Nonlinear, t: i64) -> T {
        match nl {
            Nonlinear::Coulomb => {
                let v = self.d1(0, t);
                T::of(if v > T::of(0.0) {
                    1.0
                } else if v < T::of(0.0) {
                    -1.0
                } else {
                    0.0
                })
            }
            Nonlinear::Velocity => self.d1(0, t),
            Nonlinear::Acceleration => self.d2(t),
            Nonlinear::Jerk => self.d1(1, t),
            Nonlinear::Snap => self.d1(2, t),
        }
    }
}

/// The output of the exported C filter on the whole record `r`, fed as the
/// header's comment says (`r`, then the end marked, then `preview` more
/// calls), in precision `T`: the same operations in the same order as
/// `kilc_ff_step`, so the C filter reproduces it to the last bit when
/// compiled without floating-point contraction.
pub fn stream<T: Real>(filter: &Filter, coef: &Coefficients, r: &[f64]) -> Vec<f64> {
    let rr: Vec<T> = r.iter().map(|&v| T::of(v)).collect();
    let rec = Record { r: &rr, ts: T::of(filter.sample_time) };
    let taps: Vec<T> = coef.taps.iter().map(|&v| T::of(v)).collect();
    let gains: Vec<T> = coef.gains.iter().map(|&v| T::of(v)).collect();
    let scale = coef.scale.map(T::of);
    (0..r.len() as i64)
        .map(|t| {
            let mut acc = T::of(0.0);
            for (i, &h) in taps.iter().enumerate() {
                acc = acc + h.mul(rec.at(t + filter.n_ac as i64 - i as i64));
            }
            for (&(nl, _), &g) in filter.nonlinear.iter().zip(&gains) {
                acc = acc + g.mul(rec.column(nl, t));
            }
            match scale {
                Some(s) => acc.mul(s).get(),
                None => acc.get(),
            }
        })
        .collect()
}
