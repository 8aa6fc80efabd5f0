//! The analytic gradient of the profiled log evidence in a template's coordinates.
//!
//! The template's coordinates are its configuration's
//! ([`crate::config::KilcConfig::hyperparameters`]), so the gradient is the
//! evidence module's ([`crate::evidence::bank::evaluate_with_gradient_on`]) as it is.
use super::candidate::Template;
use crate::error::{KilcError, Result};
use crate::evidence::bank::evaluate_with_gradient_on;
use crate::evidence::Prepared;

/// Profiled log evidence and its gradient with respect to `x`.
pub fn log_evidence_and_gradient(prepared: &Prepared, t: &Template, x: &[f64]) -> Result<(f64, Vec<f64>)> {
    let e = evaluate_with_gradient_on(prepared, &t.ratio_config(x))?;
    let g = e.gradient.ok_or_else(|| KilcError::numerical("gradient", "no gradient returned"))?;
    if g.len() != t.params.len() {
        return Err(KilcError::numerical("gradient", format!("{} derivatives for {} parameters", g.len(), t.params.len())));
    }
    Ok((e.log_evidence, g))
}
