//! Kernel family `tc` (first-order stable spline), per side: causal
//! `lambda_c * beta_c^max(tau, tau')` for `tau, tau' >= 0`, anti-causal
//! `lambda_ac * beta_ac^(max(-tau, -tau') - 1)` for `tau, tau' <= -1`.
//!
//! TC is DC with `rho = sqrt(beta)`; its exact factor is
//! `W[i, j] = sqrt(lambda) beta^(e/2) s_j` with `e = i + |i - j|` and
//! `s_j = sqrt(1 - beta)` except `s_j = 1` at the end of the recursion
//! (see [`super::dc`]), upper triangular in the global tap order.
use super::dc::for_each_side_entry;
use super::{check_open_unit, check_scale, per_side_matrix};
use super::{FirKernel, FirLayout, KernelFactor};
use crate::error::Result;
use faer::Mat;

/// The TC kernel with independent causal and anti-causal blocks.
#[derive(Debug, Clone)]
pub struct TcKernel {
    layout: FirLayout,
    lambda_c: f64,
    beta_c: f64,
    lambda_ac: f64,
    beta_ac: f64,
}

impl TcKernel {
    /// Validate the hyperparameters (fields `kernel.lambda_c`, ...) and build the kernel.
    pub fn new(layout: FirLayout, lambda_c: f64, beta_c: f64, lambda_ac: f64, beta_ac: f64) -> Result<Self> {
        check_scale("kernel.lambda_c", lambda_c)?;
        check_open_unit("kernel.beta_c", beta_c)?;
        check_scale("kernel.lambda_ac", lambda_ac)?;
        check_open_unit("kernel.beta_ac", beta_ac)?;
        Ok(Self { layout, lambda_c, beta_c, lambda_ac, beta_ac })
    }
}

/// Write the exact TC factor of one side into `w`.
pub(crate) fn write_tc_side(w: &mut Mat<f64>, layout: FirLayout, causal: bool, lambda: f64, beta: f64) {
    let sl = lambda.sqrt();
    let s = (1.0 - beta).sqrt();
    for_each_side_entry(layout, causal, |r, c, i, d, end| {
        let sj = if end { 1.0 } else { s };
        w[(r, c)] = sl * beta.powf((i + d) as f64 / 2.0) * sj;
    });
}

impl FirKernel for TcKernel {
    fn layout(&self) -> FirLayout {
        self.layout
    }
    fn matrix(&self) -> Mat<f64> {
        per_side_matrix(self.layout, |causal, t, s| {
            if causal {
                self.lambda_c * self.beta_c.powf(t.max(s) as f64)
            } else {
                self.lambda_ac * self.beta_ac.powf(((-t).max(-s) - 1) as f64)
            }
        })
    }
    fn factor(&self) -> Result<KernelFactor> {
        let n = self.layout.n_taps();
        let mut w = Mat::zeros(n, n);
        write_tc_side(&mut w, self.layout, true, self.lambda_c, self.beta_c);
        write_tc_side(&mut w, self.layout, false, self.lambda_ac, self.beta_ac);
        Ok(KernelFactor { w, upper_triangular: true })
    }
}
