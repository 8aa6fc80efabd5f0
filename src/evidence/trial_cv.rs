//! Leave-one-trial-out cross-validation as a criterion of the search
//! (issue 24; docs/criteria.md): the score `-(N/2) ln(CV / N)` with
//! `CV = sum_j ||Y_j - Phi_j theta*_{-j}||^2` (user units, `Y^2`) and `N`
//! the samples of all trials, so that maximising it minimises CV on the
//! log-likelihood scale of the other objectives ([`super::bank::Objective`]).
//!
//! For every structure the search keeps, beside its [`Prepared`]
//! statistics, one [`Fold`] per trial `j`: the prepared statistics of every
//! other trial combined (`theta*_{-j}` is learned from them) and trial `j`'s
//! own triangle (the prediction error is read from it, `s_j^2 ||R_j [D_j
//! theta / s_j; -1]||^2`). A candidate costs one factorisation per fold (`k`
//! for `k` trials) and `O(k p^2)` products.
//!
//! # The gradient
//!
//! In the normalised units of one fold (its triangle `M = R_Phi diag(D /
//! s)`, `B = M W`, `g = gamma / s^2`, `A = B^T B + g I`, `w = A^-1 B^T y`,
//! `theta = W w`) and of trial `j` (`C_j = R_j diag(D_j / s_j) W`, its data
//! column `z_j`, `r_j = z_j - C_j w`): from `A w = B^T y`,
//! `dw = A^-1 (dB^T (y - B w) - B^T dB w)`, hence
//! `d ||r_j||^2 = -2 <N_j^T r_j w^T + M^T (y - B w) v_j^T - M^T B v_j w^T, dW>`
//! with `v_j = A^-1 C_j^T r_j` and `N_j = R_j diag(D_j / s_j)`: the direct
//! form, three rank-one terms (`O(k p + p m)` per fold).
//!
//! Where `W` is square upper triangular (TC, DC, SS, the nonlinear block),
//! `E = W^-1 dW` gives `dB = B E`, `dC_j = C_j E`, and `B^T (y - B w) = g w`
//! turns this into `d(C_j w) = g C_j A^-1 (E + E^T) w`, so `d ||r_j||^2 =
//! -2 g <v_j w^T + w v_j^T, E>`: the sensitivity to `W` is pulled back
//! through the prior factor ([`super::pullback::pull_back`]) as for the
//! evidence, GCV and SURE, never meeting the ill-conditioned triangles. OBF
//! factors and sums (not square), or a factor too close to singular for
//! the pull-back, use the direct form, as the other criteria do.
use super::bank::{contract_sensitivity, prior_with_fir_size, Evaluation};
use super::criteria::leave_one_out;
use super::{Prepared, Statistics};
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::linalg::mat_vec;
use faer::Mat;

/// One fold's candidate: the factor on the other trials, its solution `w`,
/// `theta = W w` and trial `j`'s residual `r_j` (normalised units).
struct Solve {
    solved: super::Solved,
    w: Vec<f64>,
    theta: Vec<f64>,
    r: Vec<f64>,
}

/// One fold of the cross-validation: trial `j` left out.
#[derive(Debug, Clone)]
pub struct Fold {
    /// The combined statistics of every trial but `j`, prepared.
    pub others: Prepared,
    /// Trial `j`'s own statistics, prepared (the prediction error is read from them).
    pub own: Prepared,
}

/// The folds of one structure, one per trial.
#[derive(Debug, Clone)]
pub struct Folds {
    /// One fold per trial, in the trials' order.
    pub folds: Vec<Fold>,
    /// Samples `N` over all trials.
    pub n_samples: usize,
}

impl Folds {
    /// The folds of per-trial statistics of one structure (two or more trials).
    pub fn new(per_trial: &[Statistics]) -> Result<Folds> {
        let others = leave_one_out(per_trial)?;
        let folds =
            per_trial.iter().zip(&others).map(|(own, rest)| Fold { others: Prepared::new(rest), own: Prepared::new(own) }).collect();
        Ok(Folds { folds, n_samples: per_trial.iter().map(|s| s.n_samples).sum() })
    }

    /// `CV = sum_j ||Y_j - Phi_j theta*_{-j}||^2` of `cfg` (user units, `Y^2`),
    /// with the kernel's own prior factor (as the search scores it).
    pub fn cv(&self, cfg: &KilcConfig) -> Result<f64> {
        Ok(self.evaluate(cfg, false)?.0)
    }

    /// The search's score `-(N/2) ln(CV / N)` of `cfg`, with its gradient in
    /// the configuration's coordinates where asked; the evaluation's `gamma`
    /// is `CV / N`, the mean squared prediction error (user units).
    pub fn score(&self, cfg: &KilcConfig, gradient: bool) -> Result<Evaluation> {
        let (cv, grad) = self.evaluate(cfg, gradient)?;
        let n = self.n_samples as f64;
        let score = -0.5 * n * (cv / n).ln();
        if !score.is_finite() {
            return Err(KilcError::numerical("trial cross-validation", format!("score {score} of CV {cv} is not finite")));
        }
        Ok(Evaluation { score, gamma: cv / n, gradient: grad, precision: "f64" })
    }

    /// CV and, where asked, the score's gradient (see the module docs).
    fn evaluate(&self, cfg: &KilcConfig, gradient: bool) -> Result<(f64, Option<Vec<f64>>)> {
        if !(cfg.gamma > 0.0 && cfg.gamma.is_finite()) {
            return Err(KilcError::input("gamma", format!("trial cross-validation needs a finite gamma > 0, got {}", cfg.gamma)));
        }
        let (prior, nf, mf) = prior_with_fir_size(cfg)?;
        let wm = &prior.w;
        let (p, m) = (wm.nrows(), wm.ncols());
        if let Some(f) = self.folds.iter().find(|f| f.others.p != p || f.own.p != p) {
            return Err(KilcError::numerical(
                "trial cross-validation",
                format!("the folds have {} and {} parameters, the configuration {p}", f.others.p, f.own.p),
            ));
        }
        let mut cv = 0.0;
        let mut parts = Vec::with_capacity(if gradient { self.folds.len() } else { 0 });
        for fold in &self.folds {
            let solved = fold.others.factor(wm, prior.upper_triangular, cfg.gamma)?;
            let w = solved.factor.solution();
            let theta = mat_vec(wm, &w);
            let r = residual(&fold.own, &theta);
            cv += fold.own.y_scale * fold.own.y_scale * r.iter().map(|x| x * x).sum::<f64>();
            if gradient {
                parts.push(Solve { solved, w, theta, r });
            }
        }
        if !(cv.is_finite() && cv > 0.0) {
            return Err(KilcError::numerical("trial cross-validation", format!("the prediction error {cv} is not positive and finite")));
        }
        if !gradient {
            return Ok((cv, None));
        }
        // d score = -(N / (2 CV)) d CV, d CV = sum_j s_j^2 d ||r_j||^2.
        let coef = -0.5 * self.n_samples as f64 / cv;
        let vs: Vec<Vec<f64>> = self
            .folds
            .iter()
            .zip(&parts)
            .map(|(fold, part)| {
                // v_j = A^-1 C_j^T r_j with A = S^T S, C_j^T r_j = W^T N_j^T r_j.
                let mut v = transposed_times(wm, &scaled_transpose(&fold.own, &part.r));
                part.solved.factor.solve_row(&mut v);
                part.solved.factor.solve_col(&mut v);
                v
            })
            .collect();
        let pulled = if prior.upper_triangular {
            let mut c = Mat::<f64>::zeros(m, m);
            for ((fold, Solve { solved, w, .. }), v) in self.folds.iter().zip(&parts).zip(&vs) {
                let a = coef * fold.own.y_scale * fold.own.y_scale * (-2.0 * solved.gamma_s);
                for jc in 0..m {
                    for i in 0..m {
                        c[(i, jc)] += a * (v[i] * w[jc] + w[i] * v[jc]);
                    }
                }
            }
            super::pullback::pull_back(wm.as_ref(), c.as_ref())
        } else {
            None
        };
        let g_w = match pulled {
            Some(g) => g,
            None => self.direct(wm, &parts, &vs, coef),
        };
        let grad = contract_sensitivity(cfg, &g_w, nf, mf)?;
        if grad.iter().any(|x| !x.is_finite()) {
            return Err(KilcError::numerical("trial cross-validation gradient", "a gradient entry is not finite"));
        }
        Ok((cv, Some(grad)))
    }

    /// The score's sensitivity to `W` in the direct form: `coef sum_j s_j^2
    /// (-2) [(N_j^T r_j - M^T B v_j) w^T + M^T (y - B w) v_j^T]` (module docs).
    fn direct(&self, wm: &Mat<f64>, parts: &[Solve], vs: &[Vec<f64>], coef: f64) -> Mat<f64> {
        let (p, m) = (wm.nrows(), wm.ncols());
        let mut g = Mat::<f64>::zeros(p, m);
        for ((fold, Solve { w, theta, r, .. }), v) in self.folds.iter().zip(parts).zip(vs) {
            let a = scaled_transpose(&fold.own, r);
            let bv = apply(&fold.others, &mat_vec(wm, v));
            let c = scaled_transpose(&fold.others, &bv);
            let b = scaled_transpose(&fold.others, &residual(&fold.others, theta));
            let f = coef * fold.own.y_scale * fold.own.y_scale * -2.0;
            for jc in 0..m {
                for l in 0..p {
                    g[(l, jc)] += f * ((a[l] - c[l]) * w[jc] + b[l] * v[jc]);
                }
            }
        }
        g
    }
}

/// The search's trial-CV score of `cfg` on a structure's prepared statistics
/// (their [`Prepared::folds`]), with its gradient where asked ([`Folds::score`]).
pub fn score_on(prepared: &Prepared, cfg: &KilcConfig, gradient: bool) -> Result<Evaluation> {
    prepared
        .folds
        .as_deref()
        .ok_or_else(|| {
            KilcError::numerical(
                "trial cross-validation",
                "no leave-one-trial-out folds for this structure (they are prepared only where the search's criterion is trial-cv)",
            )
        })?
        .score(cfg, gradient)
}

/// `W^T x`.
fn transposed_times(wm: &Mat<f64>, x: &[f64]) -> Vec<f64> {
    (0..wm.ncols()).map(|c| wm.col_as_slice(c).iter().zip(x).map(|(a, b)| a * b).sum()).collect()
}

/// `R_Phi diag(D / s) theta` of prepared statistics (`k` rows).
fn apply(prep: &Prepared, theta: &[f64]) -> Vec<f64> {
    let k = prep.k;
    let mut out = vec![0.0; k];
    for (l, &t) in theta.iter().enumerate().take(prep.p) {
        let v = t * prep.row_scale[l];
        if v == 0.0 {
            continue;
        }
        for (x, &rv) in out.iter_mut().zip(&prep.r[l * k..l * k + k.min(l + 1)]) {
            *x += rv * v;
        }
    }
    out
}

/// `y - R_Phi diag(D / s) theta` (normalised units, `k` rows): the residual
/// whose squared norm times `s^2` is `||Y - Phi theta||^2` of the data.
fn residual(prep: &Prepared, theta: &[f64]) -> Vec<f64> {
    let k = prep.k;
    apply(prep, theta).iter().zip(&prep.r[prep.p * k..(prep.p + 1) * k]).map(|(b, y)| y - b).collect()
}

/// `diag(D / s) R_Phi^T x` (`p` entries).
fn scaled_transpose(prep: &Prepared, x: &[f64]) -> Vec<f64> {
    let k = prep.k;
    (0..prep.p).map(|l| prep.r[l * k..l * k + k.min(l + 1)].iter().zip(x).map(|(a, b)| a * b).sum::<f64>() * prep.row_scale[l]).collect()
}
