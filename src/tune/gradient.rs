//! The analytic gradient of the log evidence in a template's coordinates, and
//! the Hessian from central differences of it.
//!
//! The template's coordinates are its configuration's
//! ([`crate::config::KilcConfig::hyperparameters`]), so the gradient is the
//! evidence module's ([`crate::evidence::bank::evaluate_with_gradient_noise_on`]) as it is.
use super::candidate::Template;
use crate::error::{KilcError, Result};
use crate::evidence::bank::{evaluate_with_gradient_noise_on, Noise};
use crate::evidence::Prepared;
use faer::Mat;

/// Profiled log evidence and its gradient with respect to `x`.
pub fn log_evidence_and_gradient(prepared: &Prepared, t: &Template, x: &[f64]) -> Result<(f64, Vec<f64>)> {
    log_evidence_and_gradient_noise(prepared, t, x, Noise::Profiled)
}

/// Log evidence (with a noise model) and its gradient with respect to `x`.
pub fn log_evidence_and_gradient_noise(prepared: &Prepared, t: &Template, x: &[f64], noise: Noise) -> Result<(f64, Vec<f64>)> {
    let e = evaluate_with_gradient_noise_on(prepared, &t.ratio_config(x), noise)?;
    let g = e.gradient.ok_or_else(|| KilcError::numerical("gradient", "no gradient returned"))?;
    if g.len() != t.params.len() {
        return Err(KilcError::numerical("gradient", format!("{} derivatives for {} parameters", g.len(), t.params.len())));
    }
    Ok((e.log_evidence, g))
}

/// Step of the central differences of the gradient, in coordinates.
pub const HESSIAN_STEP: f64 = 1e-3;

/// The Hessian of the log evidence at `x` (symmetrised), from central
/// differences of the analytic gradient over the coordinates in `free`.
pub fn hessian(prepared: &Prepared, t: &Template, x: &[f64], free: &[usize], noise: Noise) -> Result<Mat<f64>> {
    let d = free.len();
    let mut h = Mat::<f64>::zeros(d, d);
    for (a, &i) in free.iter().enumerate() {
        let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
        xp[i] += HESSIAN_STEP;
        xm[i] -= HESSIAN_STEP;
        let (_, gp) = log_evidence_and_gradient_noise(prepared, t, &xp, noise)?;
        let (_, gm) = log_evidence_and_gradient_noise(prepared, t, &xm, noise)?;
        for (b, &j) in free.iter().enumerate() {
            h[(b, a)] = (gp[j] - gm[j]) / (2.0 * HESSIAN_STEP);
        }
    }
    let hs = Mat::from_fn(d, d, |i, j| 0.5 * (h[(i, j)] + h[(j, i)]));
    if (0..d).any(|i| (0..d).any(|j| !hs[(i, j)].is_finite())) {
        return Err(KilcError::numerical("Hessian", "not finite"));
    }
    Ok(hs)
}
