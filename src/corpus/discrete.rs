//! Exact zero-order-hold discretisation of a continuous state-space model and
//! the zeros of the sampled system.
//!
//! `Ad = e^(A Ts)` and `Bd = (int_0^Ts e^(A t) dt) B` come from one matrix
//! exponential of the augmented matrix `[[A, B], [0, 0]] Ts` (Van Loan), by
//! scaling and squaring with a Taylor series. The zeros of the sampled
//! system (`D = 0`, `C Bd != 0`: relative degree one, as zero-order hold gives
//! for a strictly proper plant) are the eigenvalues of its zero dynamics
//! `V^T (I - Bd C / (C Bd)) Ad V` on the kernel `V` of `C` (orthonormal basis).
use crate::error::{KilcError, Result};
use faer::{c64, Mat};

/// A continuous-time SISO state-space model `x' = A x + B u`, `y = C x` (row-major `A`).
#[derive(Debug, Clone)]
pub struct Continuous {
    /// State dimension.
    pub n: usize,
    /// Row-major `n x n`.
    pub a: Vec<f64>,
    /// Input vector.
    pub b: Vec<f64>,
    /// Output row.
    pub c: Vec<f64>,
}

/// The zero-order-hold sample of a [`Continuous`] model.
#[derive(Debug, Clone)]
pub struct Sampled {
    /// `e^(A Ts)`.
    pub ad: Mat<f64>,
    /// `int_0^Ts e^(A t) dt B`.
    pub bd: Vec<f64>,
    /// Output row (unchanged).
    pub c: Vec<f64>,
}

/// `e^M` by scaling and squaring: `M / 2^s` with norm at most 1/2, a Taylor series
/// to 24 terms (truncation below 1e-30 relative), then `s` squarings.
pub fn expm(m: &Mat<f64>) -> Mat<f64> {
    let n = m.nrows();
    let norm = (0..n).map(|i| (0..n).map(|j| m[(i, j)].abs()).sum::<f64>()).fold(0.0, f64::max);
    let s = if norm > 0.5 { (norm / 0.5).log2().ceil() as i32 } else { 0 };
    let scaled = m * faer::Scale(0.5f64.powi(s));
    let mut sum = Mat::<f64>::identity(n, n);
    let mut term = Mat::<f64>::identity(n, n);
    for k in 1..=24 {
        term = &term * &scaled * faer::Scale(1.0 / k as f64);
        sum += &term;
    }
    for _ in 0..s {
        sum = &sum * &sum;
    }
    sum
}

/// Sample `sys` with a zero-order hold at `ts` (exactly, see the module docs).
pub fn zoh(sys: &Continuous, ts: f64) -> Sampled {
    let n = sys.n;
    let aug = Mat::from_fn(n + 1, n + 1, |i, j| {
        if i == n {
            0.0
        } else if j == n {
            sys.b[i] * ts
        } else {
            sys.a[i * n + j] * ts
        }
    });
    let e = expm(&aug);
    let ad = Mat::from_fn(n, n, |i, j| e[(i, j)]);
    let bd = (0..n).map(|i| e[(i, n)]).collect();
    Sampled { ad, bd, c: sys.c.clone() }
}

impl Sampled {
    /// `C Bd`: the leading numerator coefficient (the gain of the factored form).
    pub fn gain(&self) -> f64 {
        self.c.iter().zip(&self.bd).map(|(c, b)| c * b).sum()
    }

    /// The `n - 1` zeros of the sampled system (module docs). Errors when
    /// `C Bd = 0` (relative degree above one) or when the eigensolver fails.
    pub fn zeros(&self) -> Result<Vec<c64>> {
        let n = self.c.len();
        let cb = self.gain();
        let cnorm = self.c.iter().map(|c| c * c).sum::<f64>().sqrt();
        let bnorm = self.bd.iter().map(|b| b * b).sum::<f64>().sqrt();
        if cb == 0.0 || !cb.is_finite() || cb.abs() < 1e-14 * cnorm * bnorm {
            return Err(KilcError::numerical(
                "corpus plant zeros",
                format!("C Bd = {cb:e}: the sampled plant has relative degree above one"),
            ));
        }
        if n < 2 {
            return Ok(Vec::new());
        }
        // M = (I - Bd C / (C Bd)) Ad.
        let m = Mat::from_fn(n, n, |i, j| {
            let ca_j: f64 = (0..n).map(|k| self.c[k] * self.ad[(k, j)]).sum();
            self.ad[(i, j)] - self.bd[i] * ca_j / cb
        });
        let v = kernel_basis(&self.c);
        let reduced = v.transpose() * &m * &v;
        let z = reduced.eigenvalues().map_err(|e| KilcError::numerical("corpus plant zeros", format!("eigensolver: {e:?}")))?;
        Ok(conjugate_clean(&z))
    }
}

/// An orthonormal basis (`n x (n-1)`) of the vectors orthogonal to `c` (one Householder reflection).
fn kernel_basis(c: &[f64]) -> Mat<f64> {
    let n = c.len();
    let norm = c.iter().map(|x| x * x).sum::<f64>().sqrt();
    // v = c + sign(c0) |c| e0; H = I - 2 v v^T / v^T v maps c to -sign(c0) |c| e0.
    let mut v = c.to_vec();
    v[0] += if c[0] >= 0.0 { norm } else { -norm };
    let vv: f64 = v.iter().map(|x| x * x).sum();
    Mat::from_fn(n, n - 1, |i, j| {
        let col = j + 1;
        let delta = if i == col { 1.0 } else { 0.0 };
        delta - 2.0 * v[i] * v[col] / vv
    })
}

/// Exact conjugate pairs: values with a tiny imaginary part become real, and
/// each upper value is paired with its exact conjugate.
pub fn conjugate_clean(values: &[c64]) -> Vec<c64> {
    let mut out = Vec::with_capacity(values.len());
    let mut upper = Vec::new();
    for v in values {
        if v.im.abs() <= 1e-13 * v.norm().max(1e-300) {
            out.push(c64::new(v.re, 0.0));
        } else if v.im > 0.0 {
            upper.push(*v);
        }
    }
    for u in upper {
        out.push(u);
        out.push(u.conj());
    }
    out
}
