//! Prepared statistics per FIR structure, and the evaluation of ratio-form
//! configurations against them: the reference computation every evidence
//! backend is tested against.
//!
//! A ratio-form configuration has `gamma = 1` and its prior scales
//! (`lambda`, `alpha`) as ratios to the noise variance; the overall scale is
//! profiled out ([`Prepared::profiled`]).
use super::{Prepared, PriorFactor};
use crate::config::KilcConfig;
use crate::error::{KilcError, Result};
use crate::kernel::grad::contract_derivatives;
use crate::kernel::FirLayout;
use std::collections::HashMap;

/// How the noise variance `gamma` enters an evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Noise {
    /// Maximised over `gamma` in closed form (`gamma* = Y^T Sigma_1^-1 Y / N`).
    #[default]
    Profiled,
    /// A known noise variance (user units): the evidence at that `gamma`.
    Fixed(f64),
    /// The profiled `gamma*` clamped to `[min, max]` (user units); the evidence
    /// is unimodal in `gamma`, so the clamp is the constrained optimum.
    Bounded {
        /// Lower bound.
        min: f64,
        /// Upper bound.
        max: f64,
    },
}

impl Noise {
    /// `(log p, gamma)` from the ratio-form factor's residual `q` and `log det A`
    /// (normalised units, `n` samples, data scale `y_scale`).
    pub fn log_evidence(&self, q: f64, log_det: f64, n: usize, y_scale: f64) -> Result<(f64, f64)> {
        let nf = n as f64;
        let s2 = y_scale * y_scale;
        let gamma_s = match *self {
            Noise::Profiled => q / nf,
            Noise::Fixed(g) => g / s2,
            Noise::Bounded { min, max } => (q / nf).clamp(min / s2, max / s2),
        };
        if !(gamma_s > 0.0 && gamma_s.is_finite()) {
            return Err(KilcError::numerical("evidence", format!("noise variance {gamma_s} (normalised) is not positive")));
        }
        let lp = -0.5 * (q / gamma_s + nf * gamma_s.ln() + log_det + nf * (2.0 * std::f64::consts::PI).ln()) - nf * y_scale.ln();
        if !lp.is_finite() {
            return Err(KilcError::numerical("evidence", "log evidence is not finite"));
        }
        Ok((lp, gamma_s * s2))
    }
}

/// Statistics prepared for every FIR structure of a search.
#[derive(Debug, Clone, Default)]
pub struct StatsBank {
    /// Prepared statistics per FIR layout `(n_ac, n_c)`.
    pub by_layout: HashMap<(usize, usize), Prepared>,
}

pub use super::criterion::Objective;

/// What a backend is asked for, besides the configurations.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Request {
    /// Fill [`Evaluation::gradient`].
    pub gradients: bool,
    /// What to score (the profiled log evidence by default).
    pub objective: Objective,
}

impl StatsBank {
    /// Bytes the prepared statistics hold (their factors; the folds not counted).
    pub fn bytes(&self) -> usize {
        self.by_layout.values().map(Prepared::bytes).sum()
    }

    /// The statistics of a layout.
    pub fn get(&self, layout: FirLayout) -> Option<&Prepared> {
        self.by_layout.get(&(layout.n_ac, layout.n_c))
    }

    /// The statistics for a configuration's structure, or an error naming it.
    pub fn for_config(&self, cfg: &KilcConfig) -> Result<&Prepared> {
        let layout = cfg.fir().unwrap_or(FirLayout { n_ac: 0, n_c: 0 });
        self.get(layout)
            .ok_or_else(|| KilcError::numerical("evidence", format!("no statistics for n_ac {} n_c {}", layout.n_ac, layout.n_c)))
    }
}

/// The value of one evaluated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// The objective's value (`Objective`): the log evidence unless a
    /// request asked for another criterion.
    pub score: f64,
    /// Noise variance in the user's units: the evidence's `gamma` (profiled,
    /// fixed or clamped); for GCV and SURE, which fix only `K / gamma`, the
    /// profiled `gamma*` at that ratio; for trial CV (which also fixes only
    /// `K / gamma`), `CV / N`, the mean squared prediction error (no extra
    /// factorisation; the tuner's answer takes `gamma*`).
    pub gamma: f64,
    /// Gradient of the score in the configuration's coordinates
    /// ([`KilcConfig::hyperparameters`]), where asked for.
    pub gradient: Option<Vec<f64>>,
    /// Arithmetic this value was computed in (`f64`, or `f32` for a GPU
    /// screening value; see [`crate::backend::gpu`]'s precision rule).
    pub precision: &'static str,
}

/// Profiled log evidence of a ratio-form configuration (the CPU reference).
pub fn evaluate(bank: &StatsBank, cfg: &KilcConfig) -> Result<Evaluation> {
    evaluate_on(bank.for_config(cfg)?, cfg)
}

/// The CPU reference for one configuration and request.
pub fn evaluate_request(bank: &StatsBank, cfg: &KilcConfig, request: Request) -> Result<Evaluation> {
    let prepared = bank.for_config(cfg)?;
    if request.gradients {
        evaluate_with_gradient_objective_on(prepared, cfg, request.objective)
    } else {
        evaluate_objective_on(prepared, cfg, request.objective)
    }
}

/// The score of `cfg` (ratio form) for an objective, on one structure's statistics.
pub fn evaluate_objective_on(prepared: &Prepared, cfg: &KilcConfig, objective: Objective) -> Result<Evaluation> {
    objective.rule().score_on(prepared, cfg, objective, false)
}

/// [`evaluate_objective_on`] with the score's gradient.
pub fn evaluate_with_gradient_objective_on(prepared: &Prepared, cfg: &KilcConfig, objective: Objective) -> Result<Evaluation> {
    objective.rule().score_on(prepared, cfg, objective, true)
}

/// [`evaluate`] on one structure's statistics (profiled noise).
pub fn evaluate_on(prepared: &Prepared, cfg: &KilcConfig) -> Result<Evaluation> {
    evaluate_noise_on(prepared, cfg, Noise::Profiled)
}

/// [`evaluate`] on one structure's statistics with a noise model.
pub fn evaluate_noise_on(prepared: &Prepared, cfg: &KilcConfig, noise: Noise) -> Result<Evaluation> {
    let fir = kernel_factor(cfg)?;
    let p = prepared.profiled_parts(fir.as_ref(), cfg.alpha, cfg.nonlinear.len())?;
    let (log_evidence, gamma) = match noise {
        Noise::Profiled => (p.log_evidence, p.gamma),
        other => other.log_evidence(p.factor.residual(), p.factor.log_det_a(), prepared.n_samples, prepared.y_scale)?,
    };
    Ok(Evaluation { score: log_evidence, gamma, gradient: None, precision: "f64" })
}

/// Profiled log evidence and its gradient in the configuration's coordinates,
/// on one structure's statistics.
///
/// `d log p / d x_i = <d log p / d W, d W / d x_i>`: the first factor from
/// [`Prepared::profiled_with_sensitivity`], the second from the kernel's exact
/// factor derivatives and the `sqrt(alpha) I` block (`d sqrt(alpha) / d log alpha = sqrt(alpha) / 2`).
/// The tuner calls [`evaluate_with_gradient_noise_on`]; this form is for the tests and benches.
#[cfg(any(test, feature = "testing"))]
pub fn evaluate_with_gradient_on(prepared: &Prepared, cfg: &KilcConfig) -> Result<Evaluation> {
    evaluate_with_gradient_noise_on(prepared, cfg, Noise::Profiled)
}

/// The kernel's own factor of `cfg`'s FIR block (none without FIR taps).
fn kernel_factor(cfg: &KilcConfig) -> Result<Option<crate::kernel::KernelFactor>> {
    match cfg.fir() {
        Some(layout) => Ok(Some(crate::kernel::build(&cfg.kernel, layout)?.factor()?)),
        None => Ok(None),
    }
}

/// The prior factor of `cfg` with the row and column counts of its FIR block
/// (zero without FIR taps), which a gradient needs to split `d/dW` by block.
pub fn prior_with_fir_size(cfg: &KilcConfig) -> Result<(PriorFactor, usize, usize)> {
    Ok(prior_of(kernel_factor(cfg)?, cfg))
}

/// [`prior_with_fir_size`] from an already built kernel factor.
fn prior_of(fir: Option<crate::kernel::KernelFactor>, cfg: &KilcConfig) -> (PriorFactor, usize, usize) {
    let (nf, mf) = fir.as_ref().map_or((0, 0), |f| (f.w.nrows(), f.w.ncols()));
    (PriorFactor::new(fir, cfg.alpha, cfg.nonlinear.len()), nf, mf)
}

/// The profiled log evidence and its gradient on one structure's statistics with a noise model.
///
/// At a fixed (or clamped) `gamma` the residual term of the profiled
/// sensitivity changes weight: `d log p = -1/2 (dq / gamma_s + d log det A)`
/// instead of `-1/2 (N dq / q + d log det A)`, and `dq/dW = -2 M^T res w^T`.
///
/// Where the prior factor is square upper triangular (TC, DC, SS, identity,
/// the nonlinear block) the gradient is pulled back through it
/// ([`super::pullback`]): accurate on ill-conditioned regressors, and the
/// value is [`evaluate_noise_on`]'s to the last bit. Otherwise (OBF, sums)
/// the sensitivity to `W` is formed directly.
pub fn evaluate_with_gradient_noise_on(prepared: &Prepared, cfg: &KilcConfig, noise: Noise) -> Result<Evaluation> {
    // The kernel factor once: the pull-back's value needs it alone, its solve the assembled prior.
    let fir = kernel_factor(cfg)?;
    let (prior, nf, mf) = prior_of(fir.clone(), cfg);
    if prior.upper_triangular {
        if let Some(e) = pulled_back_evidence(prepared, cfg, noise, fir.as_ref(), &prior, nf, mf)? {
            return Ok(e);
        }
    }
    direct_evidence_gradient(prepared, cfg, noise, &prior, nf, mf)
}

/// The evidence and its gradient pulled back through a square upper-triangular
/// prior factor; `None` where the factor is too close to singular for it.
fn pulled_back_evidence(
    prepared: &Prepared,
    cfg: &KilcConfig,
    noise: Noise,
    fir: Option<&crate::kernel::KernelFactor>,
    prior: &PriorFactor,
    nf: usize,
    mf: usize,
) -> Result<Option<Evaluation>> {
    let p = prepared.profiled_parts(fir, cfg.alpha, cfg.nonlinear.len())?;
    let (log_evidence, gamma, c_q) = match noise {
        Noise::Profiled => (p.log_evidence, p.gamma, prepared.n_samples as f64 / p.factor.residual()),
        other => {
            let (lp, gamma) = other.log_evidence(p.factor.residual(), p.factor.log_det_a(), prepared.n_samples, prepared.y_scale)?;
            (lp, gamma, prepared.y_scale * prepared.y_scale / gamma)
        }
    };
    let ainv = super::pullback::a_inverse(&super::pullback::leading_inverse(&p.factor));
    let c = super::pullback::evidence_sensitivity(&p.factor, &ainv, c_q);
    let Some(g_w) = super::pullback::pull_back(prior.w.as_ref(), c.as_ref()) else { return Ok(None) };
    let grad = coordinates_of(cfg, &g_w, nf, mf)?;
    Ok(Some(Evaluation { score: log_evidence, gamma, gradient: Some(grad), precision: "f64" }))
}

/// `d log p / d x` from the sensitivity `g_w` to the prior factor: the
/// kernel's exact factor derivatives on the FIR block, then `d sqrt(alpha) /
/// d log alpha = sqrt(alpha) / 2` on the nonlinear block.
fn coordinates_of(cfg: &KilcConfig, g_w: &faer::Mat<f64>, nf: usize, mf: usize) -> Result<Vec<f64>> {
    let grad = contract_sensitivity(cfg, g_w, nf, mf)?;
    if grad.iter().any(|g| !g.is_finite()) {
        return Err(KilcError::numerical("gradient", "non-finite gradient"));
    }
    Ok(grad)
}

/// The contraction of a sensitivity `g_w` to the prior factor (FIR block
/// `nf x mf`, then the nonlinear diagonal) with the factor's derivatives in
/// `cfg`'s coordinates ([`KilcConfig::hyperparameters`]), unchecked.
pub(crate) fn contract_sensitivity(cfg: &KilcConfig, g_w: &faer::Mat<f64>, nf: usize, mf: usize) -> Result<Vec<f64>> {
    let n_nl = cfg.nonlinear.len();
    let mut grad = match cfg.fir() {
        Some(layout) => contract_derivatives(&cfg.kernel, layout, g_w.as_ref().submatrix(0, 0, nf, mf))?,
        None => vec![],
    };
    if n_nl > 0 {
        let d = cfg.alpha.sqrt() / 2.0;
        grad.push((0..n_nl).map(|j| g_w[(nf + j, mf + j)] * d).sum());
    }
    Ok(grad)
}

/// The evidence gradient with the sensitivity to `W` formed directly.
fn direct_evidence_gradient(
    prepared: &Prepared,
    cfg: &KilcConfig,
    noise: Noise,
    prior: &PriorFactor,
    nf: usize,
    mf: usize,
) -> Result<Evaluation> {
    let (prof, mut g_w) = prepared.profiled_with_sensitivity(&prior.w, prior.upper_triangular)?;
    let (log_evidence, gamma) = match noise {
        Noise::Profiled => (prof.log_evidence, prof.gamma),
        other => {
            let q = prof.factor.residual();
            let (lp, gamma) = other.log_evidence(q, prof.factor.log_det_a(), prepared.n_samples, prepared.y_scale)?;
            let gamma_s = gamma / (prepared.y_scale * prepared.y_scale);
            let c = 1.0 / gamma_s - prepared.n_samples as f64 / q;
            if c != 0.0 {
                add_residual_term(prepared, &prior.w, prior.upper_triangular, &prof.factor, c, &mut g_w);
            }
            (lp, gamma)
        }
    };
    let grad = coordinates_of(cfg, &g_w, nf, mf)?;
    Ok(Evaluation { score: log_evidence, gamma, gradient: Some(grad), precision: "f64" })
}

/// `g_w += c M^T res w^T` with `res = y - B w` of the ratio-form factor.
fn add_residual_term(prepared: &Prepared, w: &faer::Mat<f64>, upper: bool, sf: &super::sqrt::SqrtFactor, c: f64, g_w: &mut faer::Mat<f64>) {
    let (k, p, m) = (prepared.k, prepared.p, w.ncols());
    let s = prepared.y_scale;
    let b = prepared.form_b(w, upper);
    let sol = sf.solution();
    // B in the profiled scaling is y_scale times form_b's; the r_y column is the same in both.
    let res: Vec<f64> = (0..k).map(|i| b[m * k + i] - (0..m).map(|j| s * b[j * k + i] * sol[j]).sum::<f64>()).collect();
    for l in 0..p {
        // (M^T res)_l with M = R_Phi diag(row_scale * y_scale).
        let mt: f64 = (0..k.min(l + 1)).map(|i| prepared.r[l * k + i] * res[i]).sum::<f64>() * prepared.row_scale[l] * s;
        for j in 0..m {
            g_w[(l, j)] += c * mt * sol[j];
        }
    }
}
