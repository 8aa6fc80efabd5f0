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
    evaluate_point(prepared, t, x, noise).map(|(lp, _, g)| (lp, g))
}

/// Log evidence, noise variance (user units) and gradient with respect to `x`, from one factorisation.
pub fn evaluate_point(prepared: &Prepared, t: &Template, x: &[f64], noise: Noise) -> Result<(f64, f64, Vec<f64>)> {
    let e = evaluate_with_gradient_noise_on(prepared, &t.ratio_config(x), noise)?;
    let g = e.gradient.ok_or_else(|| KilcError::numerical("gradient", "no gradient returned"))?;
    if g.len() != t.params.len() {
        return Err(KilcError::numerical("gradient", format!("{} derivatives for {} parameters", g.len(), t.params.len())));
    }
    Ok((e.log_evidence, e.gamma, g))
}

/// Step of the central differences of the gradient, in coordinates. The
/// analytic gradient carries rounding noise of about 1e-2 at the printer's
/// conditioning (Phi's condition number near 1e16); a step of 3e-2 keeps that
/// noise in the Hessian near 0.2, below its smallest curvatures there, while
/// a step of 1e-3 made the Hessian's eigenvalues change sign from one call to
/// the next.
pub const HESSIAN_STEP: f64 = 3e-2;

/// The Hessian of the log evidence at `x` (symmetrised), from central
/// differences of the analytic gradient over the coordinates in `free`.
pub fn hessian(prepared: &Prepared, t: &Template, x: &[f64], free: &[usize], noise: Noise) -> Result<Mat<f64>> {
    use rayon::prelude::*;
    let d = free.len();
    // The 2 d gradients are independent: evaluate them in parallel.
    let columns: Vec<Vec<f64>> = free
        .par_iter()
        .map(|&i| {
            let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
            xp[i] += HESSIAN_STEP;
            xm[i] -= HESSIAN_STEP;
            let (rp, rm) = rayon::join(
                || log_evidence_and_gradient_noise(prepared, t, &xp, noise),
                || log_evidence_and_gradient_noise(prepared, t, &xm, noise),
            );
            let ((_, gp), (_, gm)) = (rp?, rm?);
            Ok(free.iter().map(|&j| (gp[j] - gm[j]) / (2.0 * HESSIAN_STEP)).collect())
        })
        .collect::<Result<_>>()?;
    let h = Mat::<f64>::from_fn(d, d, |b, a| columns[a][b]);
    let hs = Mat::from_fn(d, d, |i, j| 0.5 * (h[(i, j)] + h[(j, i)]));
    if (0..d).any(|i| (0..d).any(|j| !hs[(i, j)].is_finite())) {
        return Err(KilcError::numerical("Hessian", "not finite"));
    }
    Ok(hs)
}
