//! Kernel family `ss` (second-order stable spline), per side with
//! `i = tau + 1` (causal) or `i = -tau` (anti-causal):
//! `lambda * (beta^(i + i' + max(i, i'))/2 - beta^(3 max(i, i'))/6)`.
//!
//! [`FirKernel::factor`] runs a reverse-order Cholesky (faer's Cholesky of
//! the reversed block, from the last tap backwards), giving an
//! upper-triangular `W` with `W W^T = K`, block-diagonal over the two sides;
//! its derivative is that of the Cholesky factor, `dU = U Phi(U^-1 dK U^-T)`
//! with `Phi` taking the upper triangle and half the diagonal.
//!
//! On long windows with slow decay (n = 1000, beta = 1 - 1e-5) the SS matrix
//! is singular to working precision and a pivot fails. The exact factor then
//! comes from the kernel's meaning ([`wiener_factor`]): the second-order
//! stable spline is the covariance of an integrated Wiener process
//! `X(s) = int_0^s (s - u) dW(u)` at the knots `s = beta^i`, so each interval
//! between consecutive knots contributes a rank-2 term in closed form, with
//! closed-form derivatives: `W` is `n x 2n`, no pivot, no cancellation.
use super::family::Family;
use super::{check_open_unit, check_scale, per_side_matrix};
use super::{FirKernel, FirLayout, KernelFactor};
use crate::error::{KilcError, Result};
use faer::linalg::cholesky::llt::factor as llt;
use faer::linalg::triangular_solve::solve_upper_triangular_in_place;
use faer::{Mat, Par};

per_side_params! {
    /// The parameters of `ss`: a scale and a decay rate per side.
    SsParams
}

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
                let p1 = (i + ip + m) as usize;
                let p3 = (3 * m) as usize;
                l * (1.0 - b) * (p1 as f64 * super::dc::ipow(b, p1) / 2.0 - p3 as f64 * super::dc::ipow(b, p3) / 6.0)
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
        match self.cholesky() {
            Some(f) => Ok(f),
            // Singular to working precision: the exact integrated-Wiener factor.
            None => wiener(self.layout, self.lambda_c, self.beta_c, self.lambda_ac, self.beta_ac, false).map(|(f, _)| f),
        }
    }
}

impl SsKernel {
    /// The reverse-order Cholesky factor (upper triangular), `None` where a
    /// pivot fails or the factor is not finite.
    fn cholesky(&self) -> Option<KernelFactor> {
        // Per side: the block from a table of beta powers (no power function
        // per entry), then a reverse-order Cholesky as faer's Cholesky of the
        // reversed block: J K J = L L^T gives U = J L J, U U^T = K.
        let (n_ac, n) = (self.layout.n_ac, self.layout.n_taps());
        let mut w = Mat::<f64>::zeros(n, n);
        for causal in [false, true] {
            let (lambda, beta, len, off) =
                if causal { (self.lambda_c, self.beta_c, self.layout.n_c + 1, n_ac) } else { (self.lambda_ac, self.beta_ac, n_ac, 0) };
            if len == 0 {
                continue;
            }
            let bp: Vec<f64> = (0..=3 * len).map(|e| super::dc::ipow(beta, e)).collect();
            // Spline index of global tap off + a: causal i = a + 1, anti-causal i = n_ac - a.
            let idx = |a: usize| if causal { a + 1 } else { n_ac - a };
            // Reversed block: entry (x, y) is K[rev x, rev y], rev x = len - 1 - x.
            let mut kr = Mat::<f64>::from_fn(len, len, |x, y| {
                let (i, ip) = (idx(len - 1 - x), idx(len - 1 - y));
                let mx = i.max(ip);
                lambda * (bp[i + ip + mx] / 2.0 - bp[3 * mx] / 6.0)
            });
            let req = llt::cholesky_in_place_scratch::<f64>(len, Par::Seq, Default::default());
            let mut buf = faer::dyn_stack::MemBuffer::new(req);
            let res = llt::cholesky_in_place(
                kr.as_mut(),
                Default::default(),
                Par::Seq,
                faer::dyn_stack::MemStack::new(&mut buf),
                Default::default(),
            );
            if let Err(llt::LltError::NonPositivePivot { .. }) = res {
                return None;
            }
            // U[a, b] = L[rev a, rev b] for a <= b (L lower: rev a >= rev b).
            for b in 0..len {
                let col = &mut w.col_as_slice_mut(off + b)[off..off + b + 1];
                for (a, x) in col.iter_mut().enumerate() {
                    *x = kr[(len - 1 - a, len - 1 - b)];
                }
            }
        }
        if w.col_iter().any(|c| c.iter().any(|x| !x.is_finite())) {
            return None;
        }
        Some(KernelFactor { w, upper_triangular: true })
    }
}

/// The exact `n x 2n` factor of the SS kernel from the integrated Wiener
/// process, and its derivatives along `log lambda_c`, `logit beta_c`,
/// `log lambda_ac`, `logit beta_ac`.
///
/// Per side, with knots `x_i = beta^i` (`i = 1 .. m`): the interval
/// `I_k = [beta^(k+1), beta^k]` (`k < m`; `I_m = [0, beta^m]`) of length `L_k`
/// and midpoint `c_k` adds `lambda int_{I_k} (x_i - u)(x_j - u) du` to every
/// pair of knots at or above it (`i, j <= k`), which is the rank-2 form
/// `lambda L_k [(x_i - c_k)(x_j - c_k) + L_k^2 / 12]`: columns
/// `sqrt(lambda L_k) (x_i - c_k)` and `-sqrt(lambda L_k) L_k / sqrt(12)`.
/// Summed over `k >= max(i, j)` they give
/// `lambda (x_i x_j min(x_i, x_j) / 2 - min(x_i, x_j)^3 / 6)`, the SS entry.
pub fn wiener_factor(layout: FirLayout, lambda_c: f64, beta_c: f64, lambda_ac: f64, beta_ac: f64) -> Result<(KernelFactor, Vec<Mat<f64>>)> {
    wiener(layout, lambda_c, beta_c, lambda_ac, beta_ac, true)
}

/// [`wiener_factor`], the derivatives only `with_derivatives` (empty
/// otherwise: four more `n x 2n` matrices that a value does not need).
fn wiener(
    layout: FirLayout,
    lambda_c: f64,
    beta_c: f64,
    lambda_ac: f64,
    beta_ac: f64,
    with_derivatives: bool,
) -> Result<(KernelFactor, Vec<Mat<f64>>)> {
    let (n_ac, n) = (layout.n_ac, layout.n_taps());
    let mut w = Mat::<f64>::zeros(n, 2 * n);
    let mut d: Vec<Mat<f64>> = if with_derivatives { (0..4).map(|_| Mat::<f64>::zeros(n, 2 * n)).collect() } else { Vec::new() };
    let inv12 = 1.0 / 12f64.sqrt();
    for causal in [true, false] {
        let (lambda, beta, len, off, dl, db) =
            if causal { (lambda_c, beta_c, layout.n_c + 1, n_ac, 0, 1) } else { (lambda_ac, beta_ac, n_ac, 0, 2, 3) };
        if len == 0 {
            continue;
        }
        // Spline index of side tap a: causal i = a + 1, anti-causal i = n_ac - a.
        let idx = |a: usize| if causal { a + 1 } else { n_ac - a };
        let m = len;
        let sl = lambda.sqrt();
        let q = 1.0 - beta;
        let pw: Vec<f64> = (0..=m + 1).map(|e| super::dc::ipow(beta, e)).collect();
        // Column pair of interval k (1-based) on this side: 2 (off + k - 1) and + 1.
        for k in 1..=m {
            let (len_k, mid, dlen_rel, dmid) = if k < m {
                // L = beta^k (1 - beta), c = beta^k (1 + beta) / 2; logit-beta derivatives
                // d beta = beta (1 - beta): dL / L = k (1 - beta) - beta, dc = beta^k (k (1 - beta) (1 + beta) + beta (1 - beta)) / 2.
                (pw[k] * q, pw[k] * (1.0 + beta) / 2.0, k as f64 * q - beta, pw[k] * q * (k as f64 * (1.0 + beta) + beta) / 2.0)
            } else {
                // L = beta^m, c = beta^m / 2: dL / L = m (1 - beta), dc = m (1 - beta) beta^m / 2.
                (pw[m], pw[m] / 2.0, m as f64 * q, m as f64 * q * pw[m] / 2.0)
            };
            let sq = len_k.sqrt();
            let c1 = 2 * (off + k - 1);
            let v2 = -sl * sq * len_k * inv12;
            for a in 0..len {
                let i = idx(a);
                if i > k {
                    continue;
                }
                let x = pw[i];
                let dx = i as f64 * q * x;
                let v1 = sl * sq * (x - mid);
                let row = off + a;
                w[(row, c1)] = v1;
                w[(row, c1 + 1)] = v2;
                if !with_derivatives {
                    continue;
                }
                d[dl][(row, c1)] = v1 / 2.0;
                d[dl][(row, c1 + 1)] = v2 / 2.0;
                d[db][(row, c1)] = sl * sq * (0.5 * dlen_rel * (x - mid) + dx - dmid);
                d[db][(row, c1 + 1)] = v2 * 1.5 * dlen_rel;
            }
        }
    }
    if w.col_iter().any(|c| c.iter().any(|x| !x.is_finite())) {
        return Err(KilcError::numerical("ss kernel factor", "non-finite integrated-Wiener factor"));
    }
    Ok((KernelFactor { w, upper_triangular: false }, d))
}

/// Derivative of the upper factor `U` (`U U^T = K`) along `dK`.
fn cholesky_derivative(u: &Mat<f64>, dk: &Mat<f64>) -> Mat<f64> {
    let n = u.nrows();
    let mut y = dk.clone();
    solve_upper_triangular_in_place(u.as_ref(), y.as_mut(), Par::Seq); // U^-1 dK
    let mut z = y.transpose().to_owned();
    solve_upper_triangular_in_place(u.as_ref(), z.as_mut(), Par::Seq); // U^-1 dK U^-T
    let phi = Mat::from_fn(n, n, |r, c| {
        let m = (z[(r, c)] + z[(c, r)]) / 2.0;
        match r.cmp(&c) {
            std::cmp::Ordering::Less => m,
            std::cmp::Ordering::Equal => m / 2.0,
            std::cmp::Ordering::Greater => 0.0,
        }
    });
    u * phi
}

/// The family `ss`.
#[derive(Debug, Clone, Copy)]
pub struct Ss;

impl Family for Ss {
    type Params = SsParams;
    fn kernel(&self, p: &SsParams, layout: FirLayout) -> Result<Box<dyn FirKernel>> {
        Ok(Box::new(SsKernel::new(layout, p.lambda_c, p.beta_c, p.lambda_ac, p.beta_ac)?))
    }
    per_side_family_methods!(SsParams);
    fn factor_derivatives(&self, p: &SsParams, layout: FirLayout) -> Result<(KernelFactor, Vec<Mat<f64>>)> {
        let SsParams { lambda_c, beta_c, lambda_ac, beta_ac } = *p;
        let ss = SsKernel::new(layout, lambda_c, beta_c, lambda_ac, beta_ac)?;
        let Some(factor) = ss.cholesky() else { return wiener_factor(layout, lambda_c, beta_c, lambda_ac, beta_ac) };
        let mut out = Vec::with_capacity(4);
        for causal in [true, false] {
            let (dl, db) = ss.matrix_derivatives(causal);
            out.push(cholesky_derivative(&factor.w, &dl));
            out.push(cholesky_derivative(&factor.w, &db));
        }
        Ok((factor, out))
    }
}
