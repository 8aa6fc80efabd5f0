//! Criteria beside the evidence, from the same square-root factor: the
//! residual, the trace of the hat matrix, GCV, SURE (Mallows' C_p) and
//! leave-one-trial-out cross-validation (issue 24; docs/criteria.md).
//!
//! Notation and units are DESIGN.md section 1's, in the user's units: `Y`
//! and `Phi = J Psi` as recorded (`Y` in metres for a position loop), `K`
//! the prior covariance of theta, `gamma` the noise variance on `Y` (units
//! of `Y^2`), `Sigma = Phi K Phi^T + gamma I_N`, `N` the samples of all
//! trials. With `K = W W^T` (W is p x m) and `A = W^T Phi^T Phi W + gamma I_m
//! = S^T S` (S upper triangular, the leading block of the factor of the
//! stacked matrix `[[Phi W, Y], [sqrt(gamma) I_m, 0]]`, whose last diagonal
//! entry squared is `t^2 = ||Y - Phi W w||^2 + gamma ||w||^2`):
//!
//! * `theta* = W w`, `w = A^-1 W^T Phi^T Y` (the posterior mean);
//! * residual `||Y - Phi theta*||^2 = t^2 - gamma ||w||^2` (units of `Y^2`);
//! * hat matrix `H = Phi K Phi^T Sigma^-1` (`Phi theta* = H Y`), with
//!   `tr H = m - gamma ||S^-1||_F^2 = m - gamma tr A^-1` (dimensionless, the
//!   effective number of parameters, between 0 and `min(N, m)`);
//! * `GCV = N ||Y - Phi theta*||^2 / (N - tr H)^2` (units of `Y^2`, no
//!   noise variance needed);
//! * `SURE = ||Y - Phi theta*||^2 + 2 sigma^2 tr H` (units of `Y^2`) with
//!   `sigma^2` a fixed noise variance in the units of `gamma`: with the plant
//!   equal to the model its expectation is that of the next trial's measured
//!   `||Y_new - Phi theta*||^2` on the same reference, new noise included;
//! * trial CV `sum_j ||Y_j - Phi_j theta*_{-j}||^2` (units of `Y^2`), where
//!   `theta*_{-j}` is the posterior mean learned from the combined statistics
//!   of every trial but `j` (k factorisations for k trials).
//!
//! The code works in the statistics' normalised units (`Y / s`, the columns
//! over their rms `D`, `gamma_s = gamma / s^2`, see `super::stats`); `H`
//! and `tr H` are the same in both, squared norms of `Y` scale by `s^2`.
//! GCV and SURE (at a fixed `sigma^2`) depend on `K` and `gamma` only through
//! `K / gamma`: scaling every prior scale and `gamma` together leaves them
//! unchanged.
//!
//! Cost: the values need the candidate's factor (as the evidence does) plus
//! one triangular inverse (`m^3 / 3`); the gradient adds `O(k m^2 + p k m)`
//! products (k = rows of the statistics, `p + 1` once N exceeds p); trial CV
//! costs one factorisation per trial plus `O(k p^3)` to combine statistics.
use super::bank::Evaluation;
use super::stats::Statistics;
use super::{matching, Prepared, PriorFactor, Solved};
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use faer::{Mat, MatRef};
use serde::Serialize;

pub use crate::config::Criterion;

/// The criteria of one configuration on one data set (see the module docs
/// for definitions and units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Criteria {
    /// `||Y - Phi theta*||^2`, units of `Y^2`.
    pub residual: f64,
    /// `tr H`, the effective number of parameters.
    pub trace_hat: f64,
    /// `N ||Y - Phi theta*||^2 / (N - tr H)^2`, units of `Y^2`.
    pub gcv: f64,
    /// `||Y - Phi theta*||^2 + 2 sigma^2 tr H`, units of `Y^2`.
    pub sure: f64,
    /// The fixed noise variance SURE uses, units of `Y^2` (as `gamma`).
    pub sigma2: f64,
    /// Leave-one-trial-out prediction error (two or more trials), units of `Y^2`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trial_cv: Option<f64>,
}

/// Gradients of the criteria in the coordinates [`CriteriaGradient::names`]:
/// the configuration's hyperparameter coordinates
/// ([`KilcConfig::hyperparameters`]: the kernel's unconstrained coordinates,
/// then `log alpha` with nonlinear columns), then `log_gamma`; `sigma^2` is
/// held fixed.
#[derive(Debug, Clone, PartialEq)]
pub struct CriteriaGradient {
    /// Coordinate names, in order.
    pub names: Vec<String>,
    /// Gradient of [`Criteria::residual`].
    pub residual: Vec<f64>,
    /// Gradient of [`Criteria::trace_hat`].
    pub trace_hat: Vec<f64>,
    /// Gradient of [`Criteria::gcv`].
    pub gcv: Vec<f64>,
    /// Gradient of [`Criteria::sure`].
    pub sure: Vec<f64>,
}

/// A usable noise variance for SURE: finite and non-negative.
fn check_sigma2(sigma2: f64) -> Result<()> {
    if sigma2.is_finite() && sigma2 >= 0.0 {
        Ok(())
    } else {
        Err(KilcError::input("noise variance", format!("must be finite and >= 0, got {sigma2}")))
    }
}

/// GCV and SURE from the residual (user units) and `tr H`.
fn assemble(n: usize, residual: f64, trace_hat: f64, sigma2: f64) -> Result<Criteria> {
    let nf = n as f64;
    let dof = nf - trace_hat;
    if !(dof > 0.0 && dof.is_finite()) {
        return Err(KilcError::numerical("criteria", format!("N - tr H = {dof} is not positive: GCV is not defined")));
    }
    let gcv = nf * residual / (dof * dof);
    let sure = residual + 2.0 * sigma2 * trace_hat;
    if ![residual, trace_hat, gcv, sure].iter().all(|v| v.is_finite()) {
        return Err(KilcError::numerical("criteria", "a criterion is not finite"));
    }
    Ok(Criteria { residual, trace_hat, gcv, sure, sigma2, trial_cv: None })
}

/// Residual (normalised units) and `tr H` of a triangularised candidate.
fn residual_and_trace(solved: &Solved, sinv: &Mat<f64>) -> (f64, f64) {
    let g = solved.gamma_s;
    let w = solved.factor.solution();
    let ww: f64 = w.iter().map(|x| x * x).sum();
    // Rounding may leave a tiny negative difference where the fit is exact.
    let residual = (solved.factor.residual() - g * ww).max(0.0);
    let m = solved.factor.m;
    let mut ss = 0.0;
    for c in 0..m {
        for r in 0..=c {
            ss += sinv[(r, c)] * sinv[(r, c)];
        }
    }
    (residual, m as f64 - g * ss)
}

/// The criteria of a triangularised candidate (trial CV not included), with
/// the fixed noise variance `sigma2` for SURE (units of `gamma`).
pub fn from_solved(solved: &Solved, sigma2: f64) -> Result<Criteria> {
    check_sigma2(sigma2)?;
    let sinv = super::pullback::leading_inverse(&solved.factor);
    let (res_s, trace) = residual_and_trace(solved, &sinv);
    assemble(solved.n, res_s * solved.y_scale * solved.y_scale, trace, sigma2)
}

/// The criteria of `cfg` (user units) on one structure's prepared statistics,
/// with the kernel's own factor (as the search scores them); `sigma2` is SURE's.
pub fn criteria_on(prepared: &Prepared, cfg: &KilcConfig, sigma2: f64) -> Result<Criteria> {
    check_sigma2(sigma2)?;
    from_solved(&solved_on(prepared, cfg)?, sigma2)
}

/// The candidate's factor on one structure's statistics, with the kernel's own prior factor.
fn solved_on(prepared: &Prepared, cfg: &KilcConfig) -> Result<Solved> {
    let (prior, _, _) = crate::evidence::bank::prior_with_fir_size(cfg)?;
    prepared.factor(&prior.w, prior.upper_triangular, cfg.gamma)
}

/// The criteria of `cfg` on `stats` (a superset structure is fine); `sigma2`
/// defaults to the configuration's `gamma`. Trial CV needs the trials'
/// own statistics: see [`with_trials`].
pub fn criteria(stats: &Statistics, cfg: &KilcConfig, sigma2: Option<f64>) -> Result<Criteria> {
    let stats = matching(stats, cfg)?;
    let prior = PriorFactor::from_config(cfg)?;
    let solved = Prepared::new(&stats).factor(&prior.w, prior.upper_triangular, cfg.gamma)?;
    from_solved(&solved, sigma2.unwrap_or(cfg.gamma))
}

/// [`criteria`] on the combined statistics of `per_trial` (one entry per
/// trial), with [`Criteria::trial_cv`] filled when there are two or more.
pub fn with_trials(per_trial: &[Statistics], cfg: &KilcConfig, sigma2: Option<f64>) -> Result<Criteria> {
    let parts = per_trial.iter().map(|s| matching(s, cfg)).collect::<Result<Vec<_>>>()?;
    let all = combine_all(&parts)?;
    let mut c = criteria(&all, cfg, sigma2)?;
    if parts.len() >= 2 {
        c.trial_cv = Some(trial_cv(&parts, cfg)?);
    }
    Ok(c)
}

/// The statistics of all of `parts` stacked.
fn combine_all(parts: &[Statistics]) -> Result<Statistics> {
    let (first, rest) = parts.split_first().ok_or_else(|| KilcError::input("data", "no trials given"))?;
    rest.iter().try_fold(first.clone(), |acc, s| acc.combine(s))
}

/// Leave-one-trial-out prediction error `sum_j ||Y_j - Phi_j theta*_{-j}||^2`
/// (user units) of `cfg`, from the statistics of each trial (a superset
/// structure is fine). `theta*_{-j}` is learned from the combined statistics
/// of the other trials (prefix and suffix combinations: `O(k)` combinations
/// of `O(p^3)` each, and `k` factorisations); the error on trial `j` comes
/// from its own statistics, `s_j^2 ||R_j [D_j theta / s_j; -1]||^2`.
pub fn trial_cv(per_trial: &[Statistics], cfg: &KilcConfig) -> Result<f64> {
    // Fewer than two trials: refused by `leave_one_out`.
    let parts = per_trial.iter().map(|s| matching(s, cfg)).collect::<Result<Vec<_>>>()?;
    let prior = PriorFactor::from_config(cfg)?;
    let mut total = 0.0;
    for (own, others) in parts.iter().zip(leave_one_out(&parts)?) {
        let solved = Prepared::new(&others).factor(&prior.w, prior.upper_triangular, cfg.gamma)?;
        let w = solved.factor.solution();
        total += prediction_error(own, &crate::linalg::mat_vec(&prior.w, &w));
    }
    if !total.is_finite() {
        return Err(KilcError::numerical("trial cross-validation", "the prediction error is not finite"));
    }
    Ok(total)
}

/// For each trial `j`, the combined statistics of every other trial (at
/// least two trials): prefix and suffix combinations, `O(k)` combinations of
/// `O(p^3)` each instead of `O(k^2)`.
pub fn leave_one_out(parts: &[Statistics]) -> Result<Vec<Statistics>> {
    let k = parts.len();
    if k < 2 {
        return Err(KilcError::input("data", format!("trial cross-validation needs two or more trials, got {k}")));
    }
    // prefix[j] = trials 0..=j, suffix[j] = trials j..k.
    let mut prefix: Vec<Statistics> = Vec::with_capacity(k);
    for (j, s) in parts.iter().enumerate() {
        let next = if j == 0 { s.clone() } else { prefix[j - 1].combine(s)? };
        prefix.push(next);
    }
    let mut suffix: Vec<Statistics> = parts.to_vec();
    for j in (0..k - 1).rev() {
        suffix[j] = parts[j].combine(&suffix[j + 1])?;
    }
    (0..k)
        .map(|j| match (j.checked_sub(1).map(|i| &prefix[i]), suffix.get(j + 1)) {
            (Some(a), Some(b)) => a.combine(b),
            (Some(a), None) => Ok(a.clone()),
            (None, Some(b)) => Ok(b.clone()),
            (None, None) => Err(KilcError::input("data", "trial cross-validation needs two or more trials, got 1")),
        })
        .collect()
}

/// `||Y - Phi theta||^2` of the data behind `stats` (user units), from its factor.
pub fn prediction_error(stats: &Statistics, theta: &[f64]) -> f64 {
    let (k, p) = (stats.r.nrows(), stats.n_theta());
    let s = stats.y_scale;
    let v: Vec<f64> = (0..p).map(|i| theta[i] * stats.col_scale[i] / s).collect();
    let mut sum = 0.0;
    for i in 0..k {
        let mut x = -stats.r[(i, p)];
        for (l, vl) in v.iter().enumerate().skip(i) {
            x += stats.r[(i, l)] * vl;
        }
        sum += x * x;
    }
    sum * s * s
}

/// The criteria of `cfg` on `stats` and their gradients (see
/// [`CriteriaGradient`]); needs `gamma > 0`.
///
/// In normalised units, with `B = M W` (`M = R_Phi diag(D / s)`), `g =
/// gamma_s`, `r = y - B w`, `v = A^-1 w`, and `rho = ||r||^2`:
/// `d rho / dB = -2 [(r - g B v) w^T + g r v^T]`,
/// `d tr H / dB = 2 g B A^-2`, `d rho / dg = 2 g w^T A^-1 w`,
/// `d tr H / dg = -tr A^-1 + g ||A^-1||_F^2`; then `d / dW = M^T d / dB`,
/// contracted with the kernel's exact factor derivatives (and
/// `d sqrt(alpha) / d log alpha = sqrt(alpha) / 2` for the nonlinear block),
/// and GCV and SURE by the chain rule. The factor is the kernel's own
/// (not the compressed one of [`PriorFactor::from_config`]).
pub fn with_gradient(stats: &Statistics, cfg: &KilcConfig, sigma2: Option<f64>) -> Result<(Criteria, CriteriaGradient)> {
    let sigma2 = sigma2.unwrap_or(cfg.gamma);
    check_sigma2(sigma2)?;
    let stats = matching(stats, cfg)?;
    let prepared = Prepared::new(&stats);
    let sens = Sensitivity::new(&prepared, cfg, sigma2)?;
    let crit = sens.criteria;
    let s2 = sens.s2;
    let residual: Vec<f64> = sens.coordinates(1.0, 0.0, sens.rho_lg)?.into_iter().map(|x| x * s2).collect();
    let trace_hat = sens.coordinates(0.0, 1.0, sens.t_lg)?;
    let nn = crit_n(&sens);
    let dof = nn - crit.trace_hat;
    let gcv =
        residual.iter().zip(&trace_hat).map(|(dr, dt)| nn * dr / (dof * dof) + 2.0 * nn * crit.residual * dt / (dof * dof * dof)).collect();
    let sure = residual.iter().zip(&trace_hat).map(|(dr, dt)| dr + 2.0 * sigma2 * dt).collect();
    let mut names: Vec<String> = cfg.hyperparameters().into_iter().map(|h| h.coordinate).collect();
    names.push("log_gamma".into());
    let grad = CriteriaGradient { names, residual, trace_hat, gcv, sure };
    for v in [&grad.residual, &grad.trace_hat, &grad.gcv, &grad.sure] {
        if v.len() != grad.names.len() || v.iter().any(|x| !x.is_finite()) {
            return Err(KilcError::numerical("criteria gradient", "a gradient entry is not finite"));
        }
    }
    Ok((crit, grad))
}

/// Samples `N` of a sensitivity's data.
fn crit_n(sens: &Sensitivity<'_>) -> f64 {
    sens.solved.n as f64
}

/// The criterion scores of a ratio-form configuration (`gamma = 1`, the
/// scales as ratios to the noise variance) on one structure's statistics, on
/// a log-likelihood scale (`super::criterion::Objective`): `-N/2 ln GCV` (`sure_sigma2` `None`) or `-SURE / (2
/// sigma2)`, with the gradient in the configuration's coordinates where
/// asked. The evaluation's `gamma` is the profiled `gamma* = Y^T Sigma_1^-1 Y
/// / N` at the configuration's `K / gamma` (the criteria fix only that ratio).
///
/// The gradient is one combination of the residual's and `tr H`'s
/// sensitivities (`d score / dB = a d rho / dB + b d tr H / dB`), so it
/// costs one product with `R_Phi^T` beyond the factor.
pub fn score_on(prepared: &Prepared, cfg: &KilcConfig, sure_sigma2: Option<f64>, gradient: bool) -> Result<Evaluation> {
    let sigma2 = match sure_sigma2 {
        Some(sigma2) => {
            check_sigma2(sigma2)?;
            if sigma2 == 0.0 {
                return Err(KilcError::input("noise_variance", "SURE as a search criterion needs a noise variance > 0"));
            }
            sigma2
        }
        None => cfg.gamma,
    };
    let value_of = |c: &Criteria, n: f64| -> f64 {
        match sure_sigma2 {
            Some(sigma2) => -c.sure / (2.0 * sigma2),
            None => -0.5 * n * c.gcv.ln(),
        }
    };
    if !gradient {
        let solved = solved_on(prepared, cfg)?;
        let c = from_solved(&solved, sigma2)?;
        let score = value_of(&c, solved.n as f64);
        let gamma = profiled_gamma(&solved);
        return finite_score(score, gamma, None);
    }
    let sens = Sensitivity::new(prepared, cfg, sigma2)?;
    let c = sens.criteria;
    let n = crit_n(&sens);
    // Coefficients of d rho (normalised units) and d tr H in d score.
    let (a, b) = match sure_sigma2 {
        Some(sigma2) => (-sens.s2 / (2.0 * sigma2), -1.0),
        None => {
            let rho_s = c.residual / sens.s2;
            (-n / (2.0 * rho_s), -n / (n - c.trace_hat))
        }
    };
    let mut grad = sens.coordinates(a, b, 0.0)?;
    grad.pop(); // log gamma: a ratio-form configuration holds gamma at 1.
    finite_score(value_of(&c, n), profiled_gamma(&sens.solved), Some(grad))
}

/// `gamma* = Y^T Sigma_1^-1 Y / N` (user units) of a factor: its last pivot
/// squared is `y_n^T Sigma_1^-1 y_n` in normalised units, whatever `gamma`.
fn profiled_gamma(solved: &Solved) -> f64 {
    solved.factor.residual() * solved.y_scale * solved.y_scale / solved.n as f64
}

/// An evaluation, or an error where the score, `gamma` or a gradient entry is not finite.
fn finite_score(score: f64, gamma: f64, gradient: Option<Vec<f64>>) -> Result<Evaluation> {
    if !(score.is_finite() && gamma > 0.0 && gamma.is_finite()) {
        return Err(KilcError::numerical("criteria", format!("criterion score {score} or gamma {gamma} is not finite")));
    }
    if gradient.as_ref().is_some_and(|g| g.iter().any(|x| !x.is_finite())) {
        return Err(KilcError::numerical("criteria gradient", "a gradient entry is not finite"));
    }
    Ok(Evaluation { score, gamma, gradient, precision: "f64" })
}

/// The residual's and `tr H`'s sensitivities at one configuration, to `B`
/// through `B^T d / dB` (`m x m`, see [`super::pullback`]) and to `log
/// gamma`, with what it takes to carry them to the configuration's
/// coordinates.
///
/// With `v = A^-1 w`: `B^T r = g w` and `B^T B = A - g I` give
/// `B^T d rho / dB = -2 g^2 (v w^T + w v^T)` and
/// `B^T d tr H / dB = 2 g (A^-1 - g A^-2)`.
struct Sensitivity<'a> {
    prepared: &'a Prepared,
    cfg: &'a KilcConfig,
    prior: PriorFactor,
    solved: Solved,
    criteria: Criteria,
    /// Rows and columns of the FIR block of the prior factor.
    fir_size: (usize, usize),
    /// `s^2`, the squared scale of `Y`.
    s2: f64,
    /// `B^T d rho / dB` and `B^T d tr H / dB`.
    bt_rho: Mat<f64>,
    bt_t: Mat<f64>,
    /// `w`, `v = A^-1 w` and `A^-1` (for the direct form where the pull-back does not apply).
    w: Mat<f64>,
    v: Mat<f64>,
    ainv: Mat<f64>,
    rho_lg: f64,
    t_lg: f64,
}

impl<'a> Sensitivity<'a> {
    /// Factor `cfg` on `prepared` and form both sensitivities (see [`with_gradient`]).
    fn new(prepared: &'a Prepared, cfg: &'a KilcConfig, sigma2: f64) -> Result<Self> {
        if !(cfg.gamma > 0.0 && cfg.gamma.is_finite()) {
            return Err(KilcError::input("gamma", format!("the criteria's gradient needs a finite gamma > 0, got {}", cfg.gamma)));
        }
        let (prior, nf, mf) = crate::evidence::bank::prior_with_fir_size(cfg)?;
        let solved = prepared.factor(&prior.w, prior.upper_triangular, cfg.gamma)?;
        let sinv = super::pullback::leading_inverse(&solved.factor);
        let (rho, trace) = residual_and_trace(&solved, &sinv);
        let s2 = solved.y_scale * solved.y_scale;
        let criteria = assemble(solved.n, rho * s2, trace, sigma2)?;

        let m = prior.w.ncols();
        let g = solved.gamma_s;
        let w = Mat::from_fn(m, 1, {
            let sol = solved.factor.solution();
            move |i, _| sol[i]
        });
        let ainv = super::pullback::a_inverse(&sinv);
        let v = &ainv * &w;
        let ainv2 = super::pullback::symmetric_square(&ainv);
        let bt_rho = (&v * w.transpose() + &w * v.transpose()) * (-2.0 * g * g);
        let bt_t = (&ainv - &ainv2 * g) * (2.0 * g);
        let tr_ainv: f64 = (0..m).map(|i| ainv[(i, i)]).sum();
        // ||A^-1||_F^2 = tr A^-2 (A^-1 is symmetric).
        let ainv_sq: f64 = (0..m).map(|i| ainv2[(i, i)]).sum();
        let wv: f64 = (0..m).map(|i| w[(i, 0)] * v[(i, 0)]).sum();
        // d / d log gamma = g d / dg (gamma_s = gamma / s^2).
        let rho_lg = g * 2.0 * g * wv;
        let t_lg = g * (-tr_ainv + g * ainv_sq);
        Ok(Sensitivity { prepared, cfg, prior, solved, criteria, fir_size: (nf, mf), s2, bt_rho, bt_t, w, v, ainv, rho_lg, t_lg })
    }

    /// The sensitivity `a d rho + b d tr H` carried to the configuration's
    /// coordinates, then `d_log_gamma` appended: pulled back through a square
    /// upper-triangular prior factor, else formed as `M^T d / dB`; then
    /// contracted with the kernel's factor derivatives and the nonlinear
    /// block's `sqrt(alpha)`.
    fn coordinates(&self, a: f64, b: f64, d_log_gamma: f64) -> Result<Vec<f64>> {
        let combo = &self.bt_rho * a + &self.bt_t * b;
        let pulled = if self.prior.upper_triangular { super::pullback::pull_back(self.prior.w.as_ref(), combo.as_ref()) } else { None };
        let gw = match pulled {
            Some(gw) => gw,
            None => self.direct(a, b),
        };
        let (nf, mf) = self.fir_size;
        let mut out = crate::evidence::bank::contract_sensitivity(self.cfg, &gw, nf, mf)?;
        out.push(d_log_gamma);
        Ok(out)
    }

    /// `M^T (a d rho / dB + b d tr H / dB)` formed directly (`k x m` products):
    /// `d rho / dB = -2 [(r - g B v) w^T + g r v^T]`, `d tr H / dB = 2 g B A^-2`.
    fn direct(&self, a: f64, b: f64) -> Mat<f64> {
        let prepared = self.prepared;
        let (k, p, m) = (prepared.k, prepared.p, self.prior.w.ncols());
        let g = self.solved.gamma_s;
        let by = prepared.form_b(&self.prior.w, self.prior.upper_triangular);
        let bm = MatRef::from_column_major_slice(&by[..k * m], k, m);
        let y = MatRef::from_column_major_slice(&by[k * m..], k, 1);
        let r = y - bm * &self.w;
        let bv = bm * &self.v;
        let g_rho_b = ((&r - &bv * g) * self.w.transpose() + (&r * self.v.transpose()) * g) * (-2.0);
        let g_t_b = (bm * &self.ainv * &self.ainv) * (2.0 * g);
        let gb = g_rho_b * a + g_t_b * b;
        let r_phi = MatRef::from_column_major_slice_with_stride(&prepared.r[..], k, p, k);
        let mut gw = r_phi.transpose() * gb;
        for c in 0..m {
            for l in 0..p {
                gw[(l, c)] *= prepared.row_scale[l];
            }
        }
        gw
    }
}
