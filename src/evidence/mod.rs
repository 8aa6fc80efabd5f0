//! Log marginal likelihood (evidence) and posterior of theta, in square-root form.
//!
//! With statistics `R` of the scaled `[Phi Y]` (see [`stats`]) and a prior
//! factor `K = W W^T`, one candidate costs `O(p^2 m + m^3)` independent of N:
//! `B = R_Phi D W / s`, then the stacked `[[B, r_y], [sqrt(gamma_s) I, 0]]` is
//! triangularised ([`sqrt`]). DESIGN.md section 1 gives the formulas.

pub mod bank;
pub mod measured;
pub mod nspace;
pub mod posterior;
pub mod source;
pub mod sqrt;
pub mod stats;

pub use bank::{Evaluation, StatsBank};
pub use posterior::{posterior, Posterior};
pub use stats::{Statistics, TrialSignals};

use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::kernel;
use faer::linalg::triangular_solve::{solve_lower_triangular_in_place, solve_upper_triangular_in_place};
use faer::{Mat, Par};
use sqrt::SqrtFactor;

/// The full prior factor `W = blockdiag(W_fir, sqrt(alpha) I_nl)` (p x m).
#[derive(Debug, Clone)]
pub struct PriorFactor {
    /// The factor.
    pub w: Mat<f64>,
    /// True when `w` is square upper triangular.
    pub upper_triangular: bool,
}

impl PriorFactor {
    /// Build from a FIR factor (if any) and the nonlinear block `alpha I_{n_nl}`.
    pub fn new(fir: Option<kernel::KernelFactor>, alpha: f64, n_nl: usize) -> Self {
        let (pf, mf, upper) = fir.as_ref().map_or((0, 0, true), |f| (f.w.nrows(), f.w.ncols(), f.upper_triangular));
        let sa = alpha.sqrt();
        let w = Mat::from_fn(pf + n_nl, mf + n_nl, |i, j| {
            if i < pf && j < mf {
                fir.as_ref().map_or(0.0, |f| f.w[(i, j)])
            } else if i >= pf && j >= mf && i - pf == j - mf {
                sa
            } else {
                0.0
            }
        });
        PriorFactor { w, upper_triangular: upper && pf == mf }
    }

    /// The prior factor a configuration describes.
    pub fn from_config(cfg: &KilcConfig) -> Result<Self> {
        let fir = match cfg.fir() {
            Some(layout) => Some(kernel::build(&cfg.kernel, layout)?.factor()?),
            None => None,
        };
        Ok(Self::new(fir, cfg.alpha, cfg.nonlinear.len()))
    }

    /// The prior covariance `K = W W^T`.
    pub fn kernel_matrix(&self) -> Mat<f64> {
        &self.w * self.w.transpose()
    }
}

/// Statistics prepared for fast repeated evaluation (column-major `R`).
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Rows of `R`.
    pub k: usize,
    /// Regressor columns p.
    pub p: usize,
    /// `R` column-major, `k x (p+1)`.
    pub r: Vec<f64>,
    /// Column scales over `y_scale`: row scaling of `W` into normalised units.
    pub row_scale: Vec<f64>,
    /// Scale of `Y`.
    pub y_scale: f64,
    /// Total samples.
    pub n_samples: usize,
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
        Prepared { k, p, r, row_scale, y_scale: stats.y_scale, n_samples: stats.n_samples }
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

    /// Square-root factor of one candidate, checked for numerical failure.
    pub fn factor(&self, w: &Mat<f64>, upper: bool, gamma: f64) -> Result<Solved> {
        if !(gamma.is_finite() && gamma >= 0.0) {
            return Err(KilcError::input("gamma", format!("must be finite and >= 0, got {gamma}")));
        }
        let m = w.ncols();
        let gamma_s = gamma / (self.y_scale * self.y_scale);
        let q = upper_prefix(w, upper);
        let sf = if m < self.k || gamma_s > 0.0 {
            sqrt::triangularise_prefix(&self.form_b_scaled(w, q, 1.0), self.k, m, q, gamma_s)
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
        let b = self.form_b_scaled(w, q, self.y_scale);
        // Any width: a kernel sum's factor (a full-rank triangular term, then
        // low-rank terms) may be wider than the statistics.
        let sf = sqrt::triangularise_prefix(&b, self.k, m, q, 1.0);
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
    /// sensitivity to every entry of the ratio-form factor `w`.
    ///
    /// With `B = M W`, `M = R_Phi D`, `q = min ||y - B w||^2 + ||w||^2` and
    /// `A = B^T B + I = T^T T`: `d log p = <G_B, dB>` with
    /// `G_B = (N / q) res w^T - B A^-1` (envelope theorem for `q`, and
    /// `d log det A = 2 tr(A^-1 B^T dB)`), so `d log p / dW = M^T G_B`.
    pub fn profiled_with_sensitivity(&self, w: &Mat<f64>, upper: bool) -> Result<(Profiled, Mat<f64>)> {
        let prof = self.profiled(w, upper)?;
        let (k, p, m) = (self.k, self.p, w.ncols());
        let b = self.form_b_scaled(w, upper_prefix(w, upper), self.y_scale);
        let sf = &prof.factor;
        let sol = sf.solution();
        let q = sf.residual();
        let nq = self.n_samples as f64 / q;
        let t = Mat::from_fn(m, m, |r, c| if r <= c { sf.get(r, c) } else { 0.0 });
        // Z = A^-1 B^T = T^-1 T^-T B^T (m x k), by two triangular solves.
        let mut z = Mat::from_fn(m, k, |c, i| b[c * k + i]);
        solve_lower_triangular_in_place(t.transpose(), z.as_mut(), Par::Seq);
        solve_upper_triangular_in_place(t.as_ref(), z.as_mut(), Par::Seq);
        // G_B^T = (N/q) w res^T - Z, res = y - B w.
        let res: Vec<f64> = (0..k).map(|i| b[m * k + i] - (0..m).map(|c| b[c * k + i] * sol[c]).sum::<f64>()).collect();
        let g_bt = Mat::from_fn(m, k, |c, i| nq * sol[c] * res[i] - z[(c, i)]);
        // G_W^T = G_B^T M with M = R_Phi diag(row_scale * y_scale) (k x p).
        let mmat = Mat::from_fn(k, p, |i, l| if i <= l { self.r[l * k + i] * self.row_scale[l] * self.y_scale } else { 0.0 });
        let g_w = (&g_bt * &mmat).transpose().to_owned();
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
        let (n, m) = (self.n as f64, self.factor.m as f64);
        let g = self.gamma_s;
        let quad = self.factor.residual() / g;
        let lp = -0.5 * (quad + (n - m) * g.ln() + self.factor.log_det_a() + n * (2.0 * std::f64::consts::PI).ln()) - n * self.y_scale.ln();
        if lp.is_finite() {
            Ok(lp)
        } else {
            Err(KilcError::numerical("evidence", "log evidence is not finite"))
        }
    }
}

/// Log evidence of a configuration on statistics whose basis contains its structure.
pub fn log_evidence(stats: &Statistics, cfg: &KilcConfig) -> Result<f64> {
    let stats = matching(stats, cfg)?;
    let prior = PriorFactor::from_config(cfg)?;
    Prepared::new(&stats).log_evidence(&prior.w, prior.upper_triangular, cfg.gamma)
}

/// The statistics for exactly the configuration's structure (a subset when needed).
pub fn matching(stats: &Statistics, cfg: &KilcConfig) -> Result<Statistics> {
    let basis = cfg.basis();
    if stats.basis == basis {
        Ok(stats.clone())
    } else {
        stats.subset(&basis)
    }
}
