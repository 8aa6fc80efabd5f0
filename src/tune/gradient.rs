//! The analytic gradient of the profiled log evidence in a template's coordinates.
//!
//! `d log p / d x_i = <d log p / d W, d W / d x_i>`: the first factor from
//! [`Prepared::profiled_with_sensitivity`], the second from the kernels' exact
//! factor derivatives ([`crate::kernel::grad`]) and the `sqrt(alpha) I` block.
use super::candidate::{Template, Transform};
use crate::error::{KilcError, Result};
use crate::evidence::{Prepared, PriorFactor};
use crate::kernel::grad::factor_derivatives;

/// The kernel module's name of a template coordinate, and the chain-rule factor
/// from its coordinate (`log_*` there is natural log, here log10).
fn kernel_name(name: &str, transform: Transform) -> (String, f64) {
    let ln10 = std::f64::consts::LN_10;
    if let Some(rest) = name.strip_prefix("pole_") {
        let (side_idx, suffix) = match rest.split_once('_') {
            Some((a, "mod")) => (a.to_string(), "logit_mod"),
            Some((a, _)) => (a.to_string(), "logit_angle"),
            None => (rest.to_string(), "atanh"),
        };
        return (format!("obf_{side_idx}_{suffix}"), 1.0);
    }
    match transform {
        Transform::Log10 => (format!("log_{name}"), ln10),
        Transform::Logit => (format!("logit_{name}"), 1.0),
        Transform::Atanh => (format!("atanh_{name}"), 1.0),
        Transform::LogitAngle => (format!("logit_{name}"), 1.0),
    }
}

/// Profiled log evidence and its gradient with respect to `x`.
pub fn log_evidence_and_gradient(prepared: &Prepared, t: &Template, x: &[f64]) -> Result<(f64, Vec<f64>)> {
    let cfg = t.ratio_config(x);
    let (factor, derivs) = factor_derivatives(&cfg.kernel, t.layout)?;
    let (nf, mf) = (factor.w.nrows(), factor.w.ncols());
    let prior = PriorFactor::new(Some(factor), cfg.alpha, t.nonlinear.len());
    let (prof, g_w) = prepared.profiled_with_sensitivity(&prior.w, prior.upper_triangular)?;
    let mut grad = Vec::with_capacity(t.params.len());
    for p in &t.params {
        if p.name == "alpha" {
            let d = std::f64::consts::LN_10 / 2.0 * cfg.alpha.sqrt();
            grad.push((0..t.nonlinear.len()).map(|j| g_w[(nf + j, mf + j)] * d).sum());
            continue;
        }
        let (kname, chain) = kernel_name(&p.name, p.transform);
        let dw = derivs
            .iter()
            .find(|d| d.name == kname)
            .ok_or_else(|| KilcError::numerical("gradient", format!("kernel has no derivative '{kname}' for parameter '{}'", p.name)))?;
        let mut s = 0.0;
        for c in 0..mf {
            for l in 0..nf {
                s += g_w[(l, c)] * dw.dw[(l, c)];
            }
        }
        grad.push(s * chain);
    }
    if grad.iter().any(|g| !g.is_finite()) {
        return Err(KilcError::numerical("gradient", "non-finite gradient"));
    }
    Ok((prof.log_evidence, grad))
}
