//! A two-parameter slice of the evidence through the optimum, for the landscape figure.
use super::candidate::{Candidate, Template, Transform};
use super::CandidateEvaluation;
use crate::backend::{EvidenceBackend, Request, StatsBank};

/// Log evidence on an `n x n` grid over parameters `ix`, `iy` of a template,
/// the other coordinates held at `best.x`. Values `[iy][ix]`, NaN where failed.
#[derive(Debug, Clone)]
pub struct Slice {
    /// Name of the x parameter.
    pub x_name: String,
    /// Name of the y parameter.
    pub y_name: String,
    /// Natural values along x (increasing).
    pub xs: Vec<f64>,
    /// Natural values along y (increasing).
    pub ys: Vec<f64>,
    /// Log evidence per cell.
    pub values: Vec<Vec<f64>>,
    /// x on a log axis (scales).
    pub log_x: bool,
    /// y on a log axis.
    pub log_y: bool,
}

/// The two parameters shown for a template: the family's landscape axes, else the first two.
pub fn axes(t: &Template) -> Option<(usize, usize)> {
    let find = |n: &str| t.params.iter().position(|p| p.name == n);
    let (x, y) = t.kernel.family_impl().landscape_axes(&t.kernel);
    match (find(&x), find(&y)) {
        (Some(a), Some(b)) if a != b => Some((a, b)),
        _ if t.params.len() >= 2 => Some((0, 1)),
        _ => None,
    }
}

/// Evaluate the slice with `backend`; `gamma_unit` converts scale axes to user units.
pub fn slice(
    bank: &StatsBank,
    templates: &[Template],
    backend: &dyn EvidenceBackend,
    best: &Candidate,
    n: usize,
    gamma_unit: f64,
    request: Request,
) -> Option<Slice> {
    let t = &templates[best.template];
    let (ix, iy) = axes(t)?;
    let coords = |i: usize| -> Vec<f64> {
        let (lo, hi) = (t.params[i].lo.min(t.params[i].hi), t.params[i].lo.max(t.params[i].hi));
        (0..n).map(|k| lo + (hi - lo) * k as f64 / (n - 1) as f64).collect()
    };
    let (cx, cy) = (coords(ix), coords(iy));
    let mut batch = Vec::with_capacity(n * n);
    for &y in &cy {
        for &x in &cx {
            let mut p = best.x.clone();
            p[ix] = x;
            p[iy] = y;
            batch.push(Candidate { template: best.template, x: p, stage: "slice" });
        }
    }
    let res = backend.evaluate_with(bank, templates, &batch, request);
    let values = (0..n).map(|j| (0..n).map(|i| res[j * n + i].as_ref().map_or(f64::NAN, |e| e.log_evidence)).collect()).collect();
    let nat = |i: usize, c: &[f64]| -> Vec<f64> {
        let unit = if t.params[i].transform.is_scale() { gamma_unit } else { 1.0 };
        c.iter().map(|&v| t.params[i].transform.value(v) * unit).collect()
    };
    Some(Slice {
        x_name: t.params[ix].name.clone(),
        y_name: t.params[iy].name.clone(),
        xs: nat(ix, &cx),
        ys: nat(iy, &cy),
        values,
        log_x: t.params[ix].transform == Transform::Log,
        log_y: t.params[iy].transform == Transform::Log,
    })
}

/// Natural value (user units for scales) of coordinate `i` of `x`.
pub fn natural(t: &Template, x: &[f64], i: usize, gamma_unit: f64) -> f64 {
    let unit = if t.params[i].transform.is_scale() { gamma_unit } else { 1.0 };
    t.params[i].transform.value(x[i]) * unit
}
