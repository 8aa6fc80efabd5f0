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
use crate::kernel::grad::factor_derivatives;
use crate::kernel::FirLayout;
use std::collections::HashMap;

/// Statistics prepared for every FIR structure of a search.
#[derive(Debug, Clone, Default)]
pub struct StatsBank {
    /// Prepared statistics per FIR layout `(n_ac, n_c)`.
    pub by_layout: HashMap<(usize, usize), Prepared>,
}

impl StatsBank {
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
    /// Log evidence at the profiled noise level.
    pub log_evidence: f64,
    /// Profiled noise variance in the user's units.
    pub gamma: f64,
    /// Gradient of the log evidence in the configuration's coordinates
    /// ([`KilcConfig::hyperparameters`]), where asked for.
    pub gradient: Option<Vec<f64>>,
}

/// Profiled log evidence of a ratio-form configuration (the CPU reference).
pub fn evaluate(bank: &StatsBank, cfg: &KilcConfig) -> Result<Evaluation> {
    evaluate_on(bank.for_config(cfg)?, cfg)
}

/// [`evaluate`] on one structure's statistics.
pub fn evaluate_on(prepared: &Prepared, cfg: &KilcConfig) -> Result<Evaluation> {
    let fir = match cfg.fir() {
        Some(layout) => Some(crate::kernel::build(&cfg.kernel, layout)?.factor()?),
        None => None,
    };
    let p = prepared.profiled_parts(fir.as_ref(), cfg.alpha, cfg.nonlinear.len())?;
    Ok(Evaluation { log_evidence: p.log_evidence, gamma: p.gamma, gradient: None })
}

/// Profiled log evidence and its gradient in the configuration's coordinates.
///
/// `d log p / d x_i = <d log p / d W, d W / d x_i>`: the first factor from
/// [`Prepared::profiled_with_sensitivity`], the second from the kernel's exact
/// factor derivatives and the `sqrt(alpha) I` block (`d sqrt(alpha) / d log alpha = sqrt(alpha) / 2`).
pub fn evaluate_with_gradient(bank: &StatsBank, cfg: &KilcConfig) -> Result<Evaluation> {
    evaluate_with_gradient_on(bank.for_config(cfg)?, cfg)
}

/// [`evaluate_with_gradient`] on one structure's statistics.
pub fn evaluate_with_gradient_on(prepared: &Prepared, cfg: &KilcConfig) -> Result<Evaluation> {
    let n_nl = cfg.nonlinear.len();
    let (fir, derivs) = match cfg.fir() {
        Some(layout) => {
            let (f, d) = factor_derivatives(&cfg.kernel, layout)?;
            (Some(f), d)
        }
        None => (None, vec![]),
    };
    let (nf, mf) = fir.as_ref().map_or((0, 0), |f| (f.w.nrows(), f.w.ncols()));
    let prior = PriorFactor::new(fir, cfg.alpha, n_nl);
    let (prof, g_w) = prepared.profiled_with_sensitivity(&prior.w, prior.upper_triangular)?;
    let mut grad = Vec::with_capacity(derivs.len() + 1);
    for d in &derivs {
        let s: f64 = (0..mf).map(|c| super::sqrt::dot(&g_w.col_as_slice(c)[..nf], d.dw.col_as_slice(c))).sum();
        grad.push(s);
    }
    if n_nl > 0 {
        let d = cfg.alpha.sqrt() / 2.0;
        grad.push((0..n_nl).map(|j| g_w[(nf + j, mf + j)] * d).sum());
    }
    if grad.iter().any(|g| !g.is_finite()) {
        return Err(KilcError::numerical("gradient", "non-finite gradient"));
    }
    Ok(Evaluation { log_evidence: prof.log_evidence, gamma: prof.gamma, gradient: Some(grad) })
}
