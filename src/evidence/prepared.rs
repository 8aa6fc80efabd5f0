//! Statistics prepared for fast repeated evaluation, and the evaluation of one
//! candidate on them: `B = R_Phi D W / s`, its triangularisation, the profiled
//! noise, the log evidence and its sensitivity to `W`.
use super::sqrt::{self, SqrtFactor};
use super::{stats, PriorFactor, Statistics};
use crate::error::{KilcError, Result};
use crate::kernel;
use faer::linalg::matmul::matmul;
use faer::linalg::matmul::triangular::{matmul as tri_matmul, BlockStructure};
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Accum, Mat, MatMut, MatRef, Par};

/// Statistics prepared for fast repeated evaluation (column-major `R`).
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Rows of `R`.
    pub k: usize,
    /// Regressor columns p.
    pub p: usize,
    /// `R` column-major, `k x (p+1)`, upper triangular with its zeros stored.
    pub r: Vec<f64>,
    /// Column scales over `y_scale`: row scaling of `W` into normalised units.
    pub row_scale: Vec<f64>,
    /// Scale of `Y`.
    pub y_scale: f64,
    /// Total samples.
    pub n_samples: usize,
    /// The leave-one-trial-out folds of the same structure, where the search
    /// scores trial cross-validation (`super::trial_cv`); none otherwise.
    pub folds: Option<std::sync::Arc<super::trial_cv::Folds>>,
}

impl Prepared {
    /// Prepare statistics.
    pub fn new(stats: &Statistics) -> Self {
        let (k, p) = (stats.r.nrows(), stats.n_theta());
        let mut r = vec![0.0; k * (p + 1)];
        for j in 0..=p {
            for i in 0..k.min(j + 1) {
                r[j * k + i] = stats.r[(i, j)];
            }
        }
        let row_scale = stats.col_scale.iter().map(|d| d / stats.y_scale).collect();
        Prepared { k, p, r, row_scale, y_scale: stats.y_scale, n_samples: stats.n_samples, folds: None }
    }

    /// Bytes of the factor and scales.
    pub fn bytes(&self) -> usize {
        8 * (self.r.len() + self.row_scale.len())
    }

    /// `[B, r_y]` column-major (`k x (m+1)`) with `B = R_Phi D W / s`.
    pub fn form_b(&self, w: &Mat<f64>, upper: bool) -> Vec<f64> {
        self.form_b_scaled(w, upper_prefix(w, upper), 1.0)
    }

    /// `[B, r_y]` with `B = R_Phi D W * mult / s` (runtime-dispatched to AVX2/FMA).
    fn form_b_scaled(&self, w: &Mat<f64>, upper: usize, mult: f64) -> Vec<f64> {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU supports the features the clone is compiled for.
                return unsafe { self.form_b_avx2(w, upper, mult) };
            }
        }
        self.form_b_impl(w, upper, mult)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn form_b_avx2(&self, w: &Mat<f64>, upper: usize, mult: f64) -> Vec<f64> {
        self.form_b_impl(w, upper, mult)
    }

    #[inline(always)]
    fn form_b_impl(&self, w: &Mat<f64>, upper: usize, mult: f64) -> Vec<f64> {
        let (k, p, m) = (self.k, self.p, w.ncols());
        assert_eq!(w.nrows(), p, "factor rows must equal the number of regressor columns");
        let mut b = vec![0.0; k * (m + 1)];
        for c in 0..m {
            let lmax = if c < upper { (c + 1).min(p) } else { p };
            let bc = &mut b[c * k..(c + 1) * k];
            for l in 0..lmax {
                let wl = w[(l, c)] * self.row_scale[l] * mult;
                if wl == 0.0 {
                    continue;
                }
                let rows = k.min(l + 1);
                let rl = &self.r[l * k..l * k + rows];
                for (x, &rv) in bc[..rows].iter_mut().zip(rl) {
                    *x += rv * wl;
                }
            }
        }
        b[m * k..(m + 1) * k].copy_from_slice(&self.r[p * k..(p + 1) * k]);
        b
    }

    /// Write `[B, r_y]`, `B = R_Phi D W * mult / s`, into the upper block of
    /// the square-root step's working matrix (`k x (m + 1)`), as
    /// `sqrt::triangularise_with` asks: the first `upper` columns of `w`
    /// are upper triangular and only their rows `0..=c` are written.
    pub fn fill_b(&self, w: &Mat<f64>, upper: usize, mult: f64, top: MatMut<'_, f64>, aux: &mut Vec<f64>) {
        self.fill_b_parts(w.as_ref(), upper, 0.0, 0, mult, top, aux)
    }

    /// [`Self::fill_b`] for `W = blockdiag(wf, sqrt(alpha) I_{n_nl})` without
    /// forming `W` (`sa = sqrt(alpha)`; `wf` has the first `p - n_nl` rows).
    ///
    /// With `k = p + 1` (every data set with more samples than parameters)
    /// this is two structured matrix products (faer): triangular times
    /// triangular for the prefix, triangular times dense for the rest, with
    /// `D mult W_fir` formed once per call in `aux`; the nonlinear columns
    /// are scaled columns of `R_Phi`. Returns nothing; the prefix length
    /// of the whole `W` is [`prefix_parts`].
    #[allow(clippy::too_many_arguments)]
    pub fn fill_b_parts(
        &self,
        wf: MatRef<'_, f64>,
        upper_f: usize,
        sa: f64,
        n_nl: usize,
        mult: f64,
        mut top: MatMut<'_, f64>,
        aux: &mut Vec<f64>,
    ) {
        let (k, p) = (self.k, self.p);
        let (pf, mf) = (wf.nrows(), wf.ncols());
        let m = mf + n_nl;
        assert_eq!(pf + n_nl, p, "factor rows must equal the number of regressor columns");
        assert_eq!((top.nrows(), top.ncols()), (k, m + 1));
        if k != p + 1 || p == 0 {
            let w = PriorFactor::assemble(wf, sa, n_nl);
            let b = self.form_b_scaled(&w, upper_f, mult);
            for c in 0..=m {
                for i in 0..k {
                    top[(i, c)] = b[c * k + i];
                }
            }
            return;
        }
        // D mult W_fir (its prefix columns only on and above the diagonal,
        // the lower part is never read); R_Phi itself is stored with zeros
        // below the diagonal.
        if aux.len() < pf * mf {
            aux.resize(pf * mf, 0.0);
        }
        let q = upper_f.min(pf).min(mf);
        for c in 0..mf {
            let rows = if c < q { c + 1 } else { pf };
            let src = wf.col(c);
            for (i, x) in aux[c * pf..c * pf + rows].iter_mut().enumerate() {
                *x = src[i] * self.row_scale[i] * mult;
            }
        }
        let dw = MatRef::from_column_major_slice(&aux[..pf * mf], pf, mf);
        let r = MatRef::from_column_major_slice_with_stride(&self.r[..], pf, pf, k);
        if q > 0 {
            tri_matmul(
                top.rb_mut().submatrix_mut(0, 0, q, q),
                BlockStructure::TriangularUpper,
                Accum::Replace,
                r.submatrix(0, 0, q, q),
                BlockStructure::TriangularUpper,
                dw.submatrix(0, 0, q, q),
                BlockStructure::TriangularUpper,
                1.0,
                Par::Seq,
            );
        }
        if mf > q {
            let dst = top.rb_mut().submatrix_mut(0, q, pf, mf - q);
            if (mf - q) * 4 < pf {
                // Few dense columns: one plain product over R's stored zeros.
                matmul(dst, Accum::Replace, r, dw.submatrix(0, q, pf, mf - q), 1.0, Par::Seq);
            } else {
                tri_matmul(
                    dst,
                    BlockStructure::Rectangular,
                    Accum::Replace,
                    r,
                    BlockStructure::TriangularUpper,
                    dw.submatrix(0, q, pf, mf - q),
                    BlockStructure::Rectangular,
                    1.0,
                    Par::Seq,
                );
            }
            for c in q..mf {
                for i in pf..k {
                    top[(i, c)] = 0.0;
                }
            }
        }
        for j in 0..n_nl {
            let (c, l) = (mf + j, pf + j);
            let sc = self.row_scale[l] * mult * sa;
            for i in 0..=l {
                top[(i, c)] = self.r[l * k + i] * sc;
            }
            for i in l + 1..k {
                top[(i, c)] = 0.0;
            }
        }
        for i in 0..k {
            top[(i, m)] = self.r[p * k + i];
        }
    }

    /// Profiled evidence (as [`Self::profiled`]) of the prior factor
    /// `blockdiag(fir.w, sqrt(alpha) I_{n_nl})`, without assembling it.
    pub fn profiled_parts(&self, fir: Option<&kernel::KernelFactor>, alpha: f64, n_nl: usize) -> Result<Profiled> {
        let empty = Mat::<f64>::zeros(0, 0);
        let (wf, upper_f) = match fir {
            Some(f) => (f.w.as_ref(), upper_prefix(&f.w, f.upper_triangular)),
            None => (empty.as_ref(), 0),
        };
        let m = wf.ncols() + n_nl;
        let q = prefix_parts(wf.nrows(), wf.ncols(), upper_f, n_nl);
        let sa = alpha.sqrt();
        let sf = sqrt::triangularise_with(self.k, m, q, 1.0, |top, aux| self.fill_b_parts(wf, upper_f, sa, n_nl, self.y_scale, top, aux));
        self.profiled_from(sf)
    }

    /// Square-root factor of one candidate, checked for numerical failure.
    pub fn factor(&self, w: &Mat<f64>, upper: bool, gamma: f64) -> Result<Solved> {
        if !(gamma.is_finite() && gamma >= 0.0) {
            return Err(KilcError::input("gamma", format!("must be finite and >= 0, got {gamma}")));
        }
        let m = w.ncols();
        let gamma_s = gamma / (self.y_scale * self.y_scale);
        let q = upper_prefix(w, upper);
        let sf = if m < self.k || gamma_s > 0.0 {
            sqrt::triangularise_with(self.k, m, q, gamma_s, |top, aux| self.fill_b(w, q, 1.0, top, aux))
        } else {
            dense_factor(&self.form_b(w, upper), self.k, m, gamma_s)
        };
        for j in 0..=m {
            let d = sf.get(j, j);
            if !d.is_finite() {
                return Err(KilcError::numerical("evidence", format!("non-finite pivot {j} in the square-root factor")));
            }
            if j < m && d == 0.0 {
                return Err(KilcError::numerical(
                    "evidence",
                    format!("zero pivot {j}: the regressor times the kernel factor is rank deficient (gamma = 0)"),
                ));
            }
        }
        Ok(Solved { factor: sf, gamma_s, n: self.n_samples, y_scale: self.y_scale })
    }

    /// Evidence with the overall scale profiled out.
    ///
    /// `w` factors `K / gamma` (a ratio-form prior). Then `Sigma = gamma Sigma_1`
    /// with `Sigma_1 = Phi (K/gamma) Phi^T + I`, and the evidence is maximised over
    /// `gamma` in closed form: `gamma* = Y^T Sigma_1^-1 Y / N`.
    pub fn profiled(&self, w: &Mat<f64>, upper: bool) -> Result<Profiled> {
        let m = w.ncols();
        let q = upper_prefix(w, upper);
        // Any width: a kernel sum's factor (a full-rank triangular term, then
        // low-rank terms) may be wider than the statistics.
        let sf = sqrt::triangularise_with(self.k, m, q, 1.0, |top, aux| self.fill_b(w, q, self.y_scale, top, aux));
        self.profiled_from(sf)
    }

    /// The profiled evidence from the square-root factor of the ratio-form
    /// stacked matrix (unit noise).
    fn profiled_from(&self, sf: SqrtFactor) -> Result<Profiled> {
        let n = self.n_samples as f64;
        let gamma_s = sf.residual() / n;
        if !(gamma_s > 0.0 && gamma_s.is_finite()) {
            return Err(KilcError::numerical("evidence", format!("profiled noise variance {gamma_s} is not positive")));
        }
        let log_det = sf.log_det_a();
        let lp = -0.5 * (n + n * gamma_s.ln() + log_det + n * (2.0 * std::f64::consts::PI).ln()) - n * self.y_scale.ln();
        if !lp.is_finite() {
            return Err(KilcError::numerical("evidence", "log evidence is not finite"));
        }
        Ok(Profiled { log_evidence: lp, gamma: gamma_s * self.y_scale * self.y_scale, factor: sf })
    }

    /// The profiled evidence and its gradient `d log p / d W` (p x m), the
    /// sensitivity to every entry of the ratio-form factor `w`, from one
    /// factorisation (the value is the one [`Self::profiled`] returns).
    ///
    /// With `B = M W`, `M = R_Phi D`, `q = min ||y - B w||^2 + ||w||^2` and
    /// `A = B^T B + I = T^T T`: `d log p = <G_B, dB>` with
    /// `G_B = (N / q) res w^T - B A^-1` (envelope theorem for `q`, and
    /// `d log det A = 2 tr(A^-1 B^T dB)`), so `d log p / dW = M^T G_B`.
    pub fn profiled_with_sensitivity(&self, w: &Mat<f64>, upper: bool) -> Result<(Profiled, Mat<f64>)> {
        SENSITIVITY.with(|cell| self.sensitivity_in(&mut cell.borrow_mut(), w, upper))
    }

    /// [`Self::profiled_with_sensitivity`] with its `k x m` working matrices
    /// reused from `sc` (every entry that is read is written first).
    ///
    /// When `W` and `B` are square upper triangular (TC, DC, SS and the
    /// nonlinear block, the default families), the derivatives of `W` are
    /// upper triangular too, so only the upper triangle of `d log p / dW` is
    /// formed (the strict lower triangle is returned as zero): `G_W[i, j]`,
    /// `i <= j`, needs `G_B[l, j]` for `l <= i` only, and the upper triangle of
    /// `X T^-T` (X = B T^-1 upper) costs a third of the whole product.
    fn sensitivity_in(&self, sc: &mut SensitivityScratch, w: &Mat<f64>, upper: bool) -> Result<(Profiled, Mat<f64>)> {
        let (k, p, m) = (self.k, self.p, w.ncols());
        let q = upper_prefix(w, upper);
        // B once (zeros below the diagonal of the prefix), copied into the step.
        let mut by = sized(&mut sc.by, k, m + 1);
        self.fill_b(w, q, self.y_scale, by.rb_mut(), &mut sc.aux);
        for c in 0..q.min(k) {
            for i in c + 1..k {
                by[(i, c)] = 0.0;
            }
        }
        let by = by.rb();
        let sf = sqrt::triangularise_with(k, m, q, 1.0, |mut top, _| top.copy_from(by));
        let prof = self.profiled_from(sf)?;
        let sf = &prof.factor;
        let b = by.subcols(0, m);
        let y = by.col(m);
        let sol_v = sf.solution();
        let sol = MatRef::from_column_major_slice(&sol_v, m, 1);
        let nq = self.n_samples as f64 / sf.residual();
        let t = MatRef::from_column_major_slice(&sf.t, m + 1, m + 1).submatrix(0, 0, m, m);
        // res = y - B w.
        let mut res = Mat::from_fn(k, 1, |i, _| y[i]);
        matmul(res.as_mut(), Accum::Add, b, sol, -1.0, Par::Seq);
        // Z^T = B A^-1 = (B T^-1) T^-T (k x m), with T^-1 formed once
        // (m^3/3) and structured products; two triangular solves with B^T as
        // right-hand side would cost 2 m^2 k.
        let mut tinv = sized(&mut sc.tinv, m, m);
        faer::linalg::triangular_inverse::invert_upper_triangular(tinv.rb_mut(), t, Par::Seq);
        let tinv = tinv.rb();
        let square_upper = q >= m && k == p + 1 && m == p;
        let b_upper = q >= m && k == p + 1 && m <= p;
        let r = MatRef::from_column_major_slice_with_stride(&self.r[..], k, p, k);
        let mut g_w = Mat::<f64>::zeros(p, m);
        // X = B T^-1: upper times upper where B is upper triangular.
        let mut x = sized(&mut sc.x, k, m);
        let (x_dst, x_rows, b_structure) = if b_upper {
            (x.rb_mut().subrows_mut(0, m), m, BlockStructure::TriangularUpper)
        } else {
            (x.rb_mut(), k, BlockStructure::Rectangular)
        };
        tri_matmul(
            x_dst,
            b_structure,
            Accum::Replace,
            b.subrows(0, x_rows),
            b_structure,
            tinv,
            BlockStructure::TriangularUpper,
            1.0,
            Par::Seq,
        );
        let x = x.rb();
        if square_upper {
            // Upper triangle of G_B = (N/q) res w^T - X T^-T.
            let mut g_b = sized(&mut sc.g_b, m, m);
            tri_matmul(
                g_b.rb_mut(),
                BlockStructure::TriangularUpper,
                Accum::Replace,
                res.as_ref().subrows(0, m),
                BlockStructure::Rectangular,
                sol.transpose(),
                BlockStructure::Rectangular,
                nq,
                Par::Seq,
            );
            tri_matmul(
                g_b.rb_mut(),
                BlockStructure::TriangularUpper,
                Accum::Add,
                x.subrows(0, m),
                BlockStructure::TriangularUpper,
                tinv.transpose(),
                BlockStructure::TriangularLower,
                -1.0,
                Par::Seq,
            );
            // Upper triangle of G_W = R_Phi^T G_B (lower times upper).
            tri_matmul(
                g_w.as_mut(),
                BlockStructure::TriangularUpper,
                Accum::Replace,
                r.subrows(0, p).transpose(),
                BlockStructure::TriangularLower,
                g_b.rb(),
                BlockStructure::TriangularUpper,
                1.0,
                Par::Seq,
            );
        } else {
            // G_B = (N/q) res w^T - Z^T (k x m).
            let mut g_b = sized(&mut sc.g_b, k, m);
            matmul(g_b.rb_mut(), Accum::Replace, res.as_ref(), sol.transpose(), nq, Par::Seq);
            tri_matmul(
                g_b.rb_mut().subrows_mut(0, x_rows),
                BlockStructure::Rectangular,
                Accum::Add,
                x.subrows(0, x_rows),
                b_structure,
                tinv.transpose(),
                BlockStructure::TriangularLower,
                -1.0,
                Par::Seq,
            );
            // G_W = M^T G_B with M = R_Phi diag(row_scale * y_scale) (k x p, upper):
            // R_Phi^T G_B (R_Phi stored with its zeros), then the row scaling.
            if k == p + 1 {
                tri_matmul(
                    g_w.as_mut(),
                    BlockStructure::Rectangular,
                    Accum::Replace,
                    r.subrows(0, p).transpose(),
                    BlockStructure::TriangularLower,
                    g_b.rb().subrows(0, p),
                    BlockStructure::Rectangular,
                    1.0,
                    Par::Seq,
                );
            } else {
                matmul(g_w.as_mut(), Accum::Replace, r.transpose(), g_b.rb(), 1.0, Par::Seq);
            }
        }
        for c in 0..m {
            for (x, &d) in g_w.col_as_slice_mut(c).iter_mut().zip(&self.row_scale) {
                *x *= d * self.y_scale;
            }
        }
        Ok((prof, g_w))
    }

    /// Log evidence `log p(Y)` in the user's units (needs `gamma > 0`).
    pub fn log_evidence(&self, w: &Mat<f64>, upper: bool, gamma: f64) -> Result<f64> {
        if gamma <= 0.0 {
            return Err(KilcError::input("gamma", "the evidence needs gamma > 0"));
        }
        self.factor(w, upper, gamma)?.log_evidence()
    }
}

/// Working matrices of [`Prepared::profiled_with_sensitivity`], reused per
/// thread (a gradient at n_theta = 402 would otherwise zero-fill 6 MB).
struct SensitivityScratch {
    /// `[B, r_y]`.
    by: Mat<f64>,
    /// `T^-1` (upper triangle).
    tinv: Mat<f64>,
    /// `B T^-1`.
    x: Mat<f64>,
    /// `d log p / dB`.
    g_b: Mat<f64>,
    /// Scratch of `fill_b`.
    aux: Vec<f64>,
}

impl Default for SensitivityScratch {
    fn default() -> Self {
        Self { by: Mat::new(), tinv: Mat::new(), x: Mat::new(), g_b: Mat::new(), aux: Vec::new() }
    }
}

thread_local! {
    static SENSITIVITY: std::cell::RefCell<SensitivityScratch> = std::cell::RefCell::new(SensitivityScratch::default());
}

/// `mat` as an `r x c` matrix: its storage is kept when the shape is the
/// same, so entries are stale and must be written before they are read.
fn sized(mat: &mut Mat<f64>, r: usize, c: usize) -> MatMut<'_, f64> {
    if mat.nrows() != r || mat.ncols() != c {
        *mat = Mat::zeros(r, c);
    }
    mat.as_mut()
}

/// The triangular-prefix length of `blockdiag(wf, sqrt(alpha) I_{n_nl})`
/// (`wf` is `pf x mf` with an upper prefix of `upper_f` columns): all
/// columns when `wf` is square upper triangular, else `upper_f`.
pub fn prefix_parts(pf: usize, mf: usize, upper_f: usize, n_nl: usize) -> usize {
    if pf == mf && upper_f >= mf {
        mf + n_nl
    } else {
        upper_f
    }
}

/// How many leading columns of `w` are upper triangular (`w[i, c] = 0` for
/// `i > c`): all when `upper` says so, else counted.
pub fn upper_prefix(w: &Mat<f64>, upper: bool) -> usize {
    if upper {
        return w.ncols();
    }
    (0..w.ncols()).take_while(|&c| (c + 1..w.nrows()).all(|i| w[(i, c)] == 0.0)).count()
}

/// Least squares (`gamma = 0`) with at least as many factor columns as rows of `R`.
fn dense_factor(b: &[f64], k: usize, m: usize, gamma_s: f64) -> SqrtFactor {
    let rows = k + m;
    let sg = gamma_s.sqrt();
    let a = Mat::from_fn(rows, m + 1, |i, j| {
        if i < k {
            b[j * k + i]
        } else if j == i - k {
            sg
        } else {
            0.0
        }
    });
    let r = stats::upper_factor(&a);
    let mut t = vec![0.0; (m + 1) * (m + 1)];
    for c in 0..=m {
        for i in 0..(c + 1).min(r.nrows()) {
            t[c * (m + 1) + i] = r[(i, c)];
        }
    }
    SqrtFactor { m, t }
}

/// The result of a profiled evaluation.
#[derive(Debug, Clone)]
pub struct Profiled {
    /// Log evidence at the optimal overall scale.
    pub log_evidence: f64,
    /// The optimal noise variance `gamma*` in the user's units.
    pub gamma: f64,
    /// The square-root factor (computed with unit noise in ratio form).
    pub factor: SqrtFactor,
}

/// A triangularised candidate: everything the evidence and posterior need.
#[derive(Debug, Clone)]
pub struct Solved {
    /// The square-root factor in normalised units.
    pub factor: SqrtFactor,
    /// Noise variance in normalised units, `gamma / s^2`.
    pub gamma_s: f64,
    /// Total samples N.
    pub n: usize,
    /// Scale `s` of `Y`.
    pub y_scale: f64,
}

impl Solved {
    /// `log p(Y)` including `-N/2 log(2 pi)`, in the user's units.
    pub fn log_evidence(&self) -> Result<f64> {
        self.log_evidence_with_quadratic(self.factor.residual() / self.gamma_s)
    }

    /// `log p(Y)` as [`Self::log_evidence`] with the quadratic term
    /// `Y^T Sigma^-1 Y` given (dimensionless: the same in normalised and in
    /// the user's units), e.g. refined by `refined::evaluate`.
    pub fn log_evidence_with_quadratic(&self, quad: f64) -> Result<f64> {
        let (n, m) = (self.n as f64, self.factor.m as f64);
        let g = self.gamma_s;
        let lp = -0.5 * (quad + (n - m) * g.ln() + self.factor.log_det_a() + n * (2.0 * std::f64::consts::PI).ln()) - n * self.y_scale.ln();
        if lp.is_finite() {
            Ok(lp)
        } else {
            Err(KilcError::numerical("evidence", "log evidence is not finite"))
        }
    }
}
