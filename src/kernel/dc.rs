//! Kernel family `dc` (diagonal/correlated), per side:
//! `lambda * beta^((i + i')/2) * rho^|i - i'|` with `i = tau` (causal) and
//! `i = -tau - 1` (anti-causal).
//!
//! Factor: `rho^|i - i'|` is the covariance of a stationary AR(1) process, so a
//! backward recursion (causal side) and a forward recursion (anti-causal side)
//! give an exact triangular factor that is upper triangular in the global tap
//! order: `W[i, j] = sqrt(lambda) beta^(i/2) rho^|i-j| s_j`, with
//! `s_j = sqrt(1 - rho^2)` except `s_j = 1` at the end of the recursion.
//! Coordinates: `log_lambda_c`, `logit_beta_c`, `atanh_rho_c`, then the same
//! for the anti-causal side.
use super::coords::{Hyper, Transform};
use super::family::{grid_template, ClosedForm, DeviceForm, Family, SearchContext, SearchTemplate, NEAR_ONE};
use super::{check_correlation, check_open_unit, check_scale, per_side_matrix};
use super::{FirKernel, FirLayout, KernelFactor, KernelSpec};
use crate::error::Result;
use faer::{Mat, MatRef};
use serde::{Deserialize, Serialize};

/// The parameters of `dc`: a scale, a decay rate and a correlation per side.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DcParams {
    /// Causal scale.
    pub lambda_c: f64,
    /// Causal decay rate in (0, 1).
    pub beta_c: f64,
    /// Causal correlation in (-1, 1).
    pub rho_c: f64,
    /// Anti-causal scale.
    pub lambda_ac: f64,
    /// Anti-causal decay rate in (0, 1).
    pub beta_ac: f64,
    /// Anti-causal correlation in (-1, 1).
    pub rho_ac: f64,
}

impl DcParams {
    /// `(causal, lambda, beta, rho)` of the causal side, then of the anti-causal side.
    fn sides(&self) -> [(bool, f64, f64, f64); 2] {
        [(true, self.lambda_c, self.beta_c, self.rho_c), (false, self.lambda_ac, self.beta_ac, self.rho_ac)]
    }
}

/// The DC kernel with independent causal and anti-causal blocks.
#[derive(Debug, Clone)]
pub struct DcKernel {
    layout: FirLayout,
    lambda_c: f64,
    beta_c: f64,
    rho_c: f64,
    lambda_ac: f64,
    beta_ac: f64,
    rho_ac: f64,
}

impl DcKernel {
    /// Validate the hyperparameters (fields `kernel.lambda_c`, ...) and build the kernel.
    pub fn new(layout: FirLayout, lambda_c: f64, beta_c: f64, rho_c: f64, lambda_ac: f64, beta_ac: f64, rho_ac: f64) -> Result<Self> {
        check_scale("kernel.lambda_c", lambda_c)?;
        check_open_unit("kernel.beta_c", beta_c)?;
        check_correlation("kernel.rho_c", rho_c)?;
        check_scale("kernel.lambda_ac", lambda_ac)?;
        check_open_unit("kernel.beta_ac", beta_ac)?;
        check_correlation("kernel.rho_ac", rho_ac)?;
        Ok(Self { layout, lambda_c, beta_c, rho_c, lambda_ac, beta_ac, rho_ac })
    }
}

/// Visit the structurally non-zero entries of one side's triangular factor.
///
/// Calls `f(row, col, i, d, end)` with global row/column, the side index `i`
/// of the row, the distance `d = |i - j|` and whether column `j` is the end of
/// the AR(1) recursion (where `s_j = 1`).
pub(crate) fn for_each_side_entry(layout: FirLayout, causal: bool, mut f: impl FnMut(usize, usize, usize, usize, bool)) {
    let n_ac = layout.n_ac;
    if causal {
        let n = layout.n_c + 1;
        for i in 0..n {
            for j in i..n {
                f(n_ac + i, n_ac + j, i, j - i, j == n - 1);
            }
        }
    } else {
        for i in 0..n_ac {
            for j in 0..=i {
                f(n_ac - 1 - i, n_ac - 1 - j, i, i - j, j == 0);
            }
        }
    }
}

/// `x^d` for a non-negative integer power (`0^0 = 1`).
pub(crate) fn ipow(x: f64, d: usize) -> f64 {
    x.powi(d.min(i32::MAX as usize) as i32)
}

/// `x^(e/2)` for `e = 0..len`: integer powers by `powi` (exact to a few
/// ulps), times `sqrt(x)` for odd `e`; no `powf`.
pub(crate) fn half_powers(x: f64, len: usize) -> Vec<f64> {
    let sx = x.sqrt();
    (0..len)
        .map(|e| {
            let p = ipow(x, e / 2);
            if e % 2 == 1 {
                p * sx
            } else {
                p
            }
        })
        .collect()
}

/// `x^d` for `d = 0..len` (`powi`, `0^0 = 1`).
pub(crate) fn int_powers(x: f64, len: usize) -> Vec<f64> {
    (0..len).map(|d| ipow(x, d)).collect()
}

/// Write the exact DC factor of one side into `w` (whose entries there are zero).
///
/// Column by column from tables of `beta^(i/2)` and `rho^d`: two
/// multiplications per entry, no power function.
pub(crate) fn write_dc_side(w: &mut Mat<f64>, layout: FirLayout, causal: bool, lambda: f64, beta: f64, rho: f64) {
    let sl = lambda.sqrt();
    let s = (1.0 - rho * rho).sqrt();
    let n_ac = layout.n_ac;
    let n = if causal { layout.n_c + 1 } else { n_ac };
    let bh = half_powers(beta, n);
    let rp = int_powers(rho, n);
    for j in 0..n {
        let end = if causal { j == n - 1 } else { j == 0 };
        let cj = sl * if end { 1.0 } else { s };
        if causal {
            // Rows i = 0..=j (global n_ac + i), d = j - i.
            let col = &mut w.col_as_slice_mut(n_ac + j)[n_ac..n_ac + j + 1];
            for (i, x) in col.iter_mut().enumerate() {
                *x = cj * bh[i] * rp[j - i];
            }
        } else {
            // Rows i = j..n_ac (global n_ac - 1 - i), d = i - j.
            let gc = n_ac - 1 - j;
            let col = &mut w.col_as_slice_mut(gc)[..gc + 1];
            for (r, x) in col.iter_mut().enumerate() {
                let i = n_ac - 1 - r;
                *x = cj * bh[i] * rp[i - j];
            }
        }
    }
}

impl FirKernel for DcKernel {
    fn layout(&self) -> FirLayout {
        self.layout
    }
    fn matrix(&self) -> Mat<f64> {
        per_side_matrix(self.layout, |causal, t, s| {
            let (i, ip, lambda, beta, rho) = if causal {
                (t, s, self.lambda_c, self.beta_c, self.rho_c)
            } else {
                (-t - 1, -s - 1, self.lambda_ac, self.beta_ac, self.rho_ac)
            };
            lambda * beta.powf((i + ip) as f64 / 2.0) * ipow(rho, (i - ip).unsigned_abs() as usize)
        })
    }
    fn factor(&self) -> Result<KernelFactor> {
        let n = self.layout.n_taps();
        let mut w = Mat::zeros(n, n);
        write_dc_side(&mut w, self.layout, true, self.lambda_c, self.beta_c, self.rho_c);
        write_dc_side(&mut w, self.layout, false, self.lambda_ac, self.beta_ac, self.rho_ac);
        Ok(KernelFactor { w, upper_triangular: true })
    }
}

/// The entries of `dW / d(log lambda, logit beta, atanh rho)` on one side,
/// visited as `f(row, col, [dl, db, dr])`:
/// `W = sqrt(lambda) beta^(i/2) rho^d s`, `s = sqrt(1 - rho^2)` (1 at the end).
fn for_each_side_derivative(layout: FirLayout, causal: bool, lambda: f64, beta: f64, rho: f64, mut f: impl FnMut(usize, usize, [f64; 3])) {
    let sl = lambda.sqrt();
    let s = (1.0 - rho * rho).sqrt();
    let n = layout.n_taps() + 2;
    let (bh, rp) = (half_powers(beta, n), int_powers(rho, n));
    for_each_side_entry(layout, causal, |r, c, i, d, end| {
        let p = sl * bh[i];
        let sj = if end { 1.0 } else { s };
        let w = p * rp[d] * sj;
        // rho' = 1 - rho^2 in atanh coordinates; d s / datanh rho = -rho s.
        let from_power = if d > 0 { d as f64 * rp[d - 1] * (1.0 - rho * rho) * sj } else { 0.0 };
        let from_s = if end { 0.0 } else { rp[d + 1] * s };
        f(r, c, [w / 2.0, w * (i as f64 / 2.0) * (1.0 - beta), p * (from_power - from_s)]);
    });
}

/// `dW / d(log lambda, logit beta, atanh rho)` of one side as matrices.
fn side_derivatives(layout: FirLayout, causal: bool, lambda: f64, beta: f64, rho: f64) -> [Mat<f64>; 3] {
    let n = layout.n_taps();
    let mut out = [Mat::zeros(n, n), Mat::zeros(n, n), Mat::zeros(n, n)];
    for_each_side_derivative(layout, causal, lambda, beta, rho, |r, c, d| {
        for (m, v) in out.iter_mut().zip(d) {
            m[(r, c)] = v;
        }
    });
    out
}

/// `<G, dW / dx>` for the three coordinates of one side, from the entries.
pub(crate) fn contract_side<const K: usize>(g: MatRef<'_, f64>, visit: impl FnOnce(&mut dyn FnMut(usize, usize, [f64; K]))) -> [f64; K] {
    let mut acc = [0.0; K];
    visit(&mut |r, c, d| {
        let x = g[(r, c)];
        for (a, v) in acc.iter_mut().zip(d) {
            *a += x * v;
        }
    });
    acc
}

/// The family `dc`.
#[derive(Debug, Clone, Copy)]
pub struct Dc;

impl Family for Dc {
    type Params = DcParams;
    fn kernel(&self, p: &DcParams, layout: FirLayout) -> Result<Box<dyn FirKernel>> {
        Ok(Box::new(DcKernel::new(layout, p.lambda_c, p.beta_c, p.rho_c, p.lambda_ac, p.beta_ac, p.rho_ac)?))
    }
    fn hyperparameters(&self, p: &DcParams) -> Vec<Hyper> {
        vec![
            Hyper::standard("lambda_c", Transform::Log, p.lambda_c),
            Hyper::standard("beta_c", Transform::Logit, p.beta_c),
            Hyper::standard("rho_c", Transform::Atanh, p.rho_c),
            Hyper::standard("lambda_ac", Transform::Log, p.lambda_ac),
            Hyper::standard("beta_ac", Transform::Logit, p.beta_ac),
            Hyper::standard("rho_ac", Transform::Atanh, p.rho_ac),
        ]
    }
    fn with_values(&self, _template: &DcParams, v: &[f64]) -> DcParams {
        DcParams { lambda_c: v[0], beta_c: v[1], rho_c: v[2], lambda_ac: v[3], beta_ac: v[4], rho_ac: v[5] }
    }
    fn factor_derivatives(&self, p: &DcParams, layout: FirLayout) -> Result<(KernelFactor, Vec<Mat<f64>>)> {
        let factor = self.kernel(p, layout)?.factor()?;
        let mut out = Vec::with_capacity(6);
        for (causal, l, b, r) in p.sides() {
            out.extend(side_derivatives(layout, causal, l, b, r));
        }
        Ok((factor, out))
    }
    fn contract_derivatives(&self, p: &DcParams, layout: FirLayout, g: MatRef<'_, f64>) -> Result<Vec<f64>> {
        self.kernel(p, layout)?;
        let mut out = Vec::with_capacity(6);
        for (causal, l, b, r) in p.sides() {
            out.extend(contract_side(g, |f| for_each_side_derivative(layout, causal, l, b, r, f)));
        }
        Ok(out)
    }
    /// TC exactly (`rho = sqrt(beta)`: `beta^((i + i')/2) rho^|i - i'| = beta^max(i, i')`),
    /// identity as the limit `beta -> 1`, `rho = 0`.
    fn nested_values(&self, _container: &DcParams, inner: &KernelSpec) -> Option<Vec<f64>> {
        match inner {
            KernelSpec::Tc(t) => Some(vec![t.lambda_c, t.beta_c, t.beta_c.sqrt(), t.lambda_ac, t.beta_ac, t.beta_ac.sqrt()]),
            KernelSpec::Identity(i) => Some(vec![i.lambda, NEAR_ONE, 0.0, i.lambda, NEAR_ONE, 0.0]),
            _ => None,
        }
    }
    fn device_form(&self, p: &DcParams) -> DeviceForm {
        let side = |l: f64, b: f64, r: f64| [l.sqrt(), b.sqrt(), r, (1.0 - r * r).sqrt()];
        DeviceForm::Closed(ClosedForm { causal: side(p.lambda_c, p.beta_c, p.rho_c), anticausal: side(p.lambda_ac, p.beta_ac, p.rho_ac) })
    }
    fn closed_form_jacobian(&self, p: &DcParams) -> Option<Vec<ClosedForm>> {
        // [sqrt(lambda), sqrt(beta), rho, sqrt(1 - rho^2)] in (log lambda, logit beta, atanh rho).
        let side = |l: f64, b: f64, r: f64| {
            [
                [l.sqrt() / 2.0, 0.0, 0.0, 0.0],
                [0.0, b.sqrt() * (1.0 - b) / 2.0, 0.0, 0.0],
                [0.0, 0.0, 1.0 - r * r, -r * (1.0 - r * r).sqrt()],
            ]
        };
        let zero = [0.0; 4];
        let mut out: Vec<ClosedForm> =
            side(p.lambda_c, p.beta_c, p.rho_c).into_iter().map(|d| ClosedForm { causal: d, anticausal: zero }).collect();
        out.extend(side(p.lambda_ac, p.beta_ac, p.rho_ac).into_iter().map(|d| ClosedForm { causal: zero, anticausal: d }));
        Some(out)
    }
    fn columns(&self) -> &'static [&'static str] {
        &["lambda_c", "beta_c", "rho_c", "lambda_ac", "beta_ac", "rho_ac"]
    }
    fn landscape_axes(&self, _p: &DcParams) -> (String, String) {
        ("beta_c".into(), "beta_ac".into())
    }
    fn search_templates(&self, ctx: &SearchContext) -> Vec<SearchTemplate> {
        let start = DcParams { lambda_c: 1.0, beta_c: 0.9, rho_c: 0.0, lambda_ac: 1.0, beta_ac: 0.9, rho_ac: 0.0 };
        grid_template(self, start, ctx)
    }
}
