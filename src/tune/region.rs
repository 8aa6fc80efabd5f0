//! The region of plausible hyperparameters around the optimum (Laplace approximation).
//!
//! The negative Hessian of the profiled log evidence in the search coordinates,
//! from central differences of the analytic gradient, is inverted to a
//! covariance; each interval is `x_i +- z sqrt(C_ii)` (marginal, so correlated
//! parameters widen each other's intervals), clamped to the box and mapped to
//! natural values. Scales are reported in the user's units (times gamma*).
use super::candidate::{Template, Transform};
use super::gradient::log_evidence_and_gradient;
use crate::error::{KilcError, Result};
use crate::evidence::Prepared;
use faer::linalg::solvers::DenseSolveCore;
use faer::Mat;
use serde::Serialize;

/// One hyperparameter's interval.
#[derive(Debug, Clone, Serialize)]
pub struct Interval {
    /// Parameter name.
    pub name: String,
    /// Lower end (natural units).
    pub lo: f64,
    /// Value at the optimum.
    pub best: f64,
    /// Upper end.
    pub hi: f64,
}

/// Two-sided 95 % normal quantile.
pub const Z95: f64 = 1.959963984540054;

/// Laplace intervals at `x` (the optimum) with quantile `z`.
pub fn laplace_region(prepared: &Prepared, t: &Template, x: &[f64], gamma: f64, z: f64) -> Result<Vec<Interval>> {
    let d = x.len();
    let h = 1e-4;
    let mut hess = Mat::<f64>::zeros(d, d);
    for i in 0..d {
        let (mut xp, mut xm) = (x.to_vec(), x.to_vec());
        xp[i] += h;
        xm[i] -= h;
        let (_, gp) = log_evidence_and_gradient(prepared, t, &xp)?;
        let (_, gm) = log_evidence_and_gradient(prepared, t, &xm)?;
        for j in 0..d {
            hess[(j, i)] = -(gp[j] - gm[j]) / (2.0 * h);
        }
    }
    let c = Mat::from_fn(d, d, |i, j| 0.5 * (hess[(i, j)] + hess[(j, i)]));
    let var: Vec<f64> = match c.llt(faer::Side::Lower) {
        Ok(llt) => {
            let inv = llt.inverse();
            (0..d).map(|i| inv[(i, i)]).collect()
        }
        Err(_) => (0..d).map(|i| if c[(i, i)] > 0.0 { 1.0 / c[(i, i)] } else { f64::INFINITY }).collect(),
    };
    if var.iter().any(|v| v.is_nan()) {
        return Err(KilcError::numerical("region", "Hessian of the log evidence is not finite"));
    }
    Ok(t.params
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let (lo_box, hi_box) = (p.lo.min(p.hi), p.lo.max(p.hi));
            let half = z * var[i].max(0.0).sqrt();
            let unit = if p.transform == Transform::Log { gamma } else { 1.0 };
            let nat = |v: f64| p.transform.value(v.clamp(lo_box, hi_box)) * unit;
            let (a, b) = (nat(x[i] - half), nat(x[i] + half));
            Interval { name: p.name.clone(), lo: a.min(b), best: nat(x[i]), hi: a.max(b) }
        })
        .collect())
}
