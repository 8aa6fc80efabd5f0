//! Kernel family `tc` (first-order stable spline), per side: causal
//! `lambda_c * beta_c^max(tau, tau')` for `tau, tau' >= 0`, anti-causal
//! `lambda_ac * beta_ac^(max(-tau, -tau') - 1)` for `tau, tau' <= -1`.
//!
//! TC is DC with `rho = sqrt(beta)`; its exact factor is
//! `W[i, j] = sqrt(lambda) beta^(e/2) s_j` with `e = i + |i - j|` and
//! `s_j = sqrt(1 - beta)` except `s_j = 1` at the end of the recursion
//! (see [`super::dc`]), upper triangular in the global tap order.
//! Coordinates: `log_lambda_c`, `logit_beta_c`, `log_lambda_ac`, `logit_beta_ac`.
use super::dc::{contract_side, for_each_side_entry, half_powers};
use super::family::{ClosedForm, DeviceForm, Family};
use super::{check_open_unit, check_scale, per_side_matrix, FirKernel, FirLayout, KernelFactor};
use crate::error::Result;
use faer::{Mat, MatRef};

per_side_params! {
    /// The parameters of `tc`: a scale and a decay rate per side.
    TcParams
}

impl TcParams {
    /// `(causal, lambda, beta)` of the causal side, then of the anti-causal side.
    pub(crate) fn sides(&self) -> [(bool, f64, f64); 2] {
        [(true, self.lambda_c, self.beta_c), (false, self.lambda_ac, self.beta_ac)]
    }
}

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

/// Write the exact TC factor of one side into `w` (whose entries there are zero).
///
/// `W[i, j] = sqrt(lambda) s_j beta^(e/2)`, `e = i + |i - j|`: on the causal
/// side `e = j` (each column is constant), on the anti-causal side
/// `e = 2 i - j`; from one table of `beta^(e/2)`, one multiplication per
/// entry and no power function.
pub(crate) fn write_tc_side(w: &mut Mat<f64>, layout: FirLayout, causal: bool, lambda: f64, beta: f64) {
    let sl = lambda.sqrt();
    let s = (1.0 - beta).sqrt();
    let n_ac = layout.n_ac;
    let n = if causal { layout.n_c + 1 } else { n_ac };
    let bh = half_powers(beta, 2 * n);
    for j in 0..n {
        let end = if causal { j == n - 1 } else { j == 0 };
        let cj = sl * if end { 1.0 } else { s };
        if causal {
            let v = cj * bh[j];
            w.col_as_slice_mut(n_ac + j)[n_ac..n_ac + j + 1].fill(v);
        } else {
            // Global column n_ac - 1 - j, rows r = 0..=n_ac-1-j with side index i = n_ac - 1 - r.
            let gc = n_ac - 1 - j;
            let col = &mut w.col_as_slice_mut(gc)[..gc + 1];
            for (r, x) in col.iter_mut().enumerate() {
                *x = cj * bh[2 * (n_ac - 1 - r) - j];
            }
        }
    }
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

/// The entries of `dW / dlog lambda` and `dW / dlogit beta` on one side,
/// visited as `f(row, col, [dl, db])`:
/// `W = sqrt(lambda) beta^(e/2) s`, `e = i + d`, `s = sqrt(1 - beta)` (1 at the end).
fn for_each_side_derivative(layout: FirLayout, causal: bool, lambda: f64, beta: f64, mut f: impl FnMut(usize, usize, [f64; 2])) {
    let sl = lambda.sqrt();
    let s = (1.0 - beta).sqrt();
    let bh = half_powers(beta, 2 * layout.n_taps() + 2);
    for_each_side_entry(layout, causal, |r, c, i, d, end| {
        let e = (i + d) as f64;
        let p = sl * bh[i + d];
        let sj = if end { 1.0 } else { s };
        // d/dlogit beta: beta' = beta (1 - beta); d s / dlogit beta = -beta s / 2.
        f(r, c, [p * sj / 2.0, p * (e / 2.0 * (1.0 - beta) * sj - if end { 0.0 } else { beta * s / 2.0 })]);
    });
}

/// `dW / dlog lambda` and `dW / dlogit beta` of one side as matrices.
fn side_derivatives(layout: FirLayout, causal: bool, lambda: f64, beta: f64) -> (Mat<f64>, Mat<f64>) {
    let n = layout.n_taps();
    let (mut dl, mut db) = (Mat::zeros(n, n), Mat::zeros(n, n));
    for_each_side_derivative(layout, causal, lambda, beta, |r, c, [l, b]| {
        dl[(r, c)] = l;
        db[(r, c)] = b;
    });
    (dl, db)
}

/// The family `tc`.
#[derive(Debug, Clone, Copy)]
pub struct Tc;

impl Family for Tc {
    type Params = TcParams;
    fn kernel(&self, p: &TcParams, layout: FirLayout) -> Result<Box<dyn FirKernel>> {
        Ok(Box::new(TcKernel::new(layout, p.lambda_c, p.beta_c, p.lambda_ac, p.beta_ac)?))
    }
    per_side_family_methods!(TcParams);
    fn factor_derivatives(&self, p: &TcParams, layout: FirLayout) -> Result<(KernelFactor, Vec<Mat<f64>>)> {
        let factor = self.kernel(p, layout)?.factor()?;
        let mut out = Vec::with_capacity(4);
        for (causal, lambda, beta) in p.sides() {
            let (dl, db) = side_derivatives(layout, causal, lambda, beta);
            out.push(dl);
            out.push(db);
        }
        Ok((factor, out))
    }
    fn contract_derivatives(&self, p: &TcParams, layout: FirLayout, g: MatRef<'_, f64>) -> Result<Vec<f64>> {
        self.kernel(p, layout)?;
        let mut out = Vec::with_capacity(4);
        for (causal, lambda, beta) in p.sides() {
            out.extend(contract_side(g, |f| for_each_side_derivative(layout, causal, lambda, beta, f)));
        }
        Ok(out)
    }
    fn device_form(&self, p: &TcParams) -> DeviceForm {
        let side = |l: f64, b: f64| [l.sqrt(), b.sqrt(), b.sqrt(), (1.0 - b).sqrt()];
        DeviceForm::Closed(ClosedForm { causal: side(p.lambda_c, p.beta_c), anticausal: side(p.lambda_ac, p.beta_ac) })
    }
    fn closed_form_jacobian(&self, p: &TcParams) -> Option<Vec<ClosedForm>> {
        // [sqrt(lambda), sqrt(beta), sqrt(beta), sqrt(1 - beta)] in (log lambda, logit beta).
        let side = |l: f64, b: f64| {
            let h = b.sqrt() * (1.0 - b) / 2.0;
            [[l.sqrt() / 2.0, 0.0, 0.0, 0.0], [0.0, h, h, -b * (1.0 - b).sqrt() / 2.0]]
        };
        let zero = [0.0; 4];
        let mut out: Vec<ClosedForm> = side(p.lambda_c, p.beta_c).into_iter().map(|d| ClosedForm { causal: d, anticausal: zero }).collect();
        out.extend(side(p.lambda_ac, p.beta_ac).into_iter().map(|d| ClosedForm { causal: zero, anticausal: d }));
        Some(out)
    }
    /// The default sum's smooth remainder, after OBF.
    fn default_sum_place(&self) -> Option<usize> {
        Some(1)
    }
}
