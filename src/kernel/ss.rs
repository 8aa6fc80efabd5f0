//! Kernel family `ss` (second-order stable spline), per side with
//! `i = tau + 1` (causal) or `i = -tau` (anti-causal):
//! `lambda * (beta^(i + i' + max(i, i'))/2 - beta^(3 max(i, i'))/6)`.
//!
//! No closed-form factor: [`FirKernel::factor`] runs a reverse-order Cholesky
//! (from the last tap backwards), giving an upper-triangular `W` with
//! `W W^T = K`, block-diagonal over the two sides.
use super::{check_open_unit, check_scale, per_side_matrix};
use super::{FirKernel, FirLayout, KernelFactor};
use crate::error::{KilcError, Result};
use faer::Mat;

/// The SS kernel with independent causal and anti-causal blocks.
#[derive(Debug, Clone)]
pub struct SsKernel {
    layout: FirLayout,
    lambda_c: f64,
    beta_c: f64,
    lambda_ac: f64,
    beta_ac: f64,
}

impl SsKernel {
    /// Validate the hyperparameters (fields `kernel.lambda_c`, ...) and build the kernel.
    pub fn new(layout: FirLayout, lambda_c: f64, beta_c: f64, lambda_ac: f64, beta_ac: f64) -> Result<Self> {
        check_scale("kernel.lambda_c", lambda_c)?;
        check_open_unit("kernel.beta_c", beta_c)?;
        check_scale("kernel.lambda_ac", lambda_ac)?;
        check_open_unit("kernel.beta_ac", beta_ac)?;
        Ok(Self { layout, lambda_c, beta_c, lambda_ac, beta_ac })
    }

    /// Side parameters and spline index of a pair of taps of the same side.
    fn side(&self, causal: bool, t: i64, s: i64) -> (f64, f64, i64, i64) {
        if causal {
            (self.lambda_c, self.beta_c, t + 1, s + 1)
        } else {
            (self.lambda_ac, self.beta_ac, -t, -s)
        }
    }

    /// Derivatives of the matrix with respect to `log lambda` and `logit beta` of one side.
    pub(crate) fn matrix_derivatives(&self, causal: bool) -> (Mat<f64>, Mat<f64>) {
        let dl = per_side_matrix(self.layout, |c, t, s| {
            if c == causal {
                let (l, b, i, ip) = self.side(c, t, s);
                ss_entry(l, b, i, ip)
            } else {
                0.0
            }
        });
        let db = per_side_matrix(self.layout, |c, t, s| {
            if c == causal {
                let (l, b, i, ip) = self.side(c, t, s);
                let m = i.max(ip);
                let p1 = (i + ip + m) as f64;
                let p3 = (3 * m) as f64;
                l * (1.0 - b) * (p1 * b.powf(p1) / 2.0 - p3 * b.powf(p3) / 6.0)
            } else {
                0.0
            }
        });
        (dl, db)
    }
}

/// One SS entry `lambda (beta^(i+i'+m)/2 - beta^(3m)/6)`, `m = max(i, i')`.
fn ss_entry(lambda: f64, beta: f64, i: i64, ip: i64) -> f64 {
    let m = i.max(ip);
    lambda * (beta.powf((i + ip + m) as f64) / 2.0 - beta.powf((3 * m) as f64) / 6.0)
}

/// Reverse-order Cholesky: upper-triangular `U` with `U U^T = K`.
///
/// `n_ac` is only used to name the tap of a failing pivot.
pub(crate) fn reverse_cholesky(k: &Mat<f64>, n_ac: usize, what: &str) -> Result<Mat<f64>> {
    let n = k.nrows();
    let mut u = Mat::<f64>::zeros(n, n);
    for c in (0..n).rev() {
        let mut d = k[(c, c)];
        for j in c + 1..n {
            d -= u[(c, j)] * u[(c, j)];
        }
        if !(d > 0.0 && d.is_finite()) {
            return Err(KilcError::numerical(what, format!("non-positive pivot at tap tau = {} ({d:e})", c as i64 - n_ac as i64)));
        }
        let p = d.sqrt();
        u[(c, c)] = p;
        for r in 0..c {
            let mut v = k[(r, c)];
            for j in c + 1..n {
                v -= u[(r, j)] * u[(c, j)];
            }
            u[(r, c)] = v / p;
        }
    }
    Ok(u)
}

impl FirKernel for SsKernel {
    fn layout(&self) -> FirLayout {
        self.layout
    }
    fn matrix(&self) -> Mat<f64> {
        per_side_matrix(self.layout, |causal, t, s| {
            let (l, b, i, ip) = self.side(causal, t, s);
            ss_entry(l, b, i, ip)
        })
    }
    fn factor(&self) -> Result<KernelFactor> {
        let w = reverse_cholesky(&self.matrix(), self.layout.n_ac, "ss kernel factor")?;
        Ok(KernelFactor { w, upper_triangular: true })
    }
}
