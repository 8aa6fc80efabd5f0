//! The region of plausible hyperparameters around the optimum (Laplace approximation).
//!
//! The negative Hessian of the log evidence in the search coordinates, from
//! central differences of the analytic gradient, is inverted to a covariance;
//! each interval is `x_i +- z sqrt(C_ii)` (marginal, so correlated parameters
//! widen each other's intervals), mapped to natural values. Intervals are not
//! clamped to the search box (an interval that leaves it says so). When the
//! negative Hessian is not positive definite there is no Laplace region and
//! none is reported. Scales are in the user's units (times gamma).
use super::candidate::Template;
use super::gradient::HessianFn;
use crate::error::Result;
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
    /// Whether the interval reaches beyond the search box.
    pub beyond_search_box: bool,
}

/// Two-sided 95 % normal quantile.
pub const Z95: f64 = 1.959963984540054;

/// Laplace intervals at `x` (the optimum) with quantile `z`, from a Hessian
/// given by `hessian_at` (a backend's, [`super::gradient::hessian_on`]), and whether the
/// negative Hessian is positive definite (no intervals when it is not).
///
/// Hyperparameters on an edge of their box ([`super::push::edges`]) are held
/// there, as are those whose box is one point (OBF's held poles): the region
/// is that of the others, conditional on them, and they get no interval
/// (`diagnostics` lists those on an edge).
pub fn laplace_region_with(t: &Template, x: &[f64], gamma: f64, z: f64, hessian_at: HessianFn<'_>) -> Result<(Vec<Interval>, bool)> {
    let on_edge: Vec<usize> = super::push::edges(t, x).into_iter().map(|(i, _)| i).collect();
    let held = |i: usize| t.params[i].lo == t.params[i].hi;
    let free: Vec<usize> = (0..x.len()).filter(|&i| !on_edge.contains(&i) && !held(i)).collect();
    if free.is_empty() {
        return Ok((vec![], true));
    }
    let d = free.len();
    let h = hessian_at(x, &free)?;
    let c = Mat::from_fn(d, d, |i, j| -h[(i, j)]);
    let Ok(llt) = c.llt(faer::Side::Lower) else { return Ok((vec![], false)) };
    let inv = llt.inverse();
    let intervals = free
        .iter()
        .enumerate()
        .map(|(a, &i)| {
            let p = &t.params[i];
            let (lo_box, hi_box) = (p.lo.min(p.hi), p.lo.max(p.hi));
            let half = z * inv[(a, a)].max(0.0).sqrt();
            let unit = if p.transform.is_scale() { gamma } else { 1.0 };
            let nat = |v: f64| p.transform.value(v) * unit;
            let (lo, hi) = (nat(x[i] - half), nat(x[i] + half));
            Interval {
                name: p.name.clone(),
                lo: lo.min(hi),
                best: nat(x[i]),
                hi: lo.max(hi),
                beyond_search_box: x[i] - half < lo_box || x[i] + half > hi_box,
            }
        })
        .collect();
    Ok((intervals, true))
}
