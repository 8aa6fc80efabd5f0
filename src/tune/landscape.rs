//! A two-parameter slice of the evidence through the optimum, for the landscape figure.
use super::candidate::{Candidate, Stage, Template, Transform};
use super::evaluate::CandidateEvaluation;
use crate::backend::{EvidenceBackend, Request, StatsBank};

/// Log evidence on an `n x n` grid over parameters `ix`, `iy` of a template,
/// the other coordinates held at `best.x`. Values `[iy][ix]`, NaN where failed.
#[derive(Debug, Clone)]
pub struct Slice {
    /// Name of the x parameter.
    pub x_name: String,
    /// Name of the y parameter.
    pub y_name: String,
    /// Axis values along x, increasing ([`axis_value`]: natural values, `1 - beta` for decay rates).
    pub xs: Vec<f64>,
    /// Axis values along y, increasing.
    pub ys: Vec<f64>,
    /// Log evidence per cell.
    pub values: Vec<Vec<f64>>,
    /// x on a log axis (scales and decay rates).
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

/// Half-width (coordinates) of the window around the optimum: 8 standard
/// deviations of the Laplace region (about 32 nats down for a quadratic
/// peak), kept within [0.25, 3].
pub fn half_width(sigma: Option<f64>) -> f64 {
    match sigma {
        Some(s) if s.is_finite() && s > 0.0 => (8.0 * s).clamp(0.25, 3.0),
        _ => DEFAULT_HALF_WIDTH,
    }
}

/// Half-width (coordinates) of an axis without a Laplace interval (a
/// parameter held on an edge, or an indefinite Hessian).
pub const DEFAULT_HALF_WIDTH: f64 = 1.5;

/// Evaluate the slice with `backend` over a window around the optimum:
/// `sigma` holds the Laplace standard deviations (coordinates) of the two
/// axes where known ([`half_width`]), clipped to the box. `gamma_unit`
/// converts scale axes to user units. (The whole box put the printer's
/// optimum in one corner cell of an otherwise uniform picture.)
#[allow(clippy::too_many_arguments)]
pub fn slice(
    bank: &StatsBank,
    templates: &[Template],
    backend: &dyn EvidenceBackend,
    best: &Candidate,
    n: usize,
    gamma_unit: f64,
    sigma: &dyn Fn(&str) -> Option<f64>,
    request: Request,
) -> Option<Slice> {
    let t = &templates[best.template];
    let (ix, iy) = axes(t)?;
    let coords = |i: usize| -> Vec<f64> {
        let (blo, bhi) = (t.params[i].lo.min(t.params[i].hi), t.params[i].lo.max(t.params[i].hi));
        let w = half_width(sigma(&t.params[i].name));
        let (lo, hi) = ((best.x[i] - w).max(blo), (best.x[i] + w).min(bhi));
        let c: Vec<f64> = (0..n).map(|k| lo + (hi - lo) * k as f64 / (n - 1) as f64).collect();
        // Decay rates are drawn as 1 - beta, which decreases with the coordinate.
        if t.params[i].transform == Transform::Logit {
            c.into_iter().rev().collect()
        } else {
            c
        }
    };
    let (cx, cy) = (coords(ix), coords(iy));
    let mut batch = Vec::with_capacity(n * n);
    for &y in &cy {
        for &x in &cx {
            let mut p = best.x.clone();
            p[ix] = x;
            p[iy] = y;
            batch.push(Candidate { template: best.template, x: p, stage: Stage::Slice });
        }
    }
    let res = backend.evaluate_with(bank, templates, &batch, request);
    let values = (0..n).map(|j| (0..n).map(|i| res[j * n + i].as_ref().map_or(f64::NAN, |e| e.score)).collect()).collect();
    let on_axis = |i: usize, c: &[f64]| -> Vec<f64> {
        let mut x = best.x.clone();
        c.iter()
            .map(|&v| {
                x[i] = v;
                axis_value(t, &x, i, gamma_unit)
            })
            .collect()
    };
    Some(Slice {
        x_name: t.params[ix].name.clone(),
        y_name: t.params[iy].name.clone(),
        xs: on_axis(ix, &cx),
        ys: on_axis(iy, &cy),
        values,
        log_x: log_axis(t, ix),
        log_y: log_axis(t, iy),
    })
}

/// Whether coordinate `i` is drawn on a log axis: scales, and decay rates
/// as `1 - beta` (a rate near 1 is read by its distance from 1).
pub fn log_axis(t: &Template, i: usize) -> bool {
    matches!(t.params[i].transform, Transform::Log | Transform::Logit)
}

/// The axis label of coordinate `i`: the name, `1 - name` for decay rates (the figures').
#[cfg(feature = "plots")]
pub fn axis_label(t: &Template, i: usize) -> String {
    match t.params[i].transform {
        Transform::Logit => format!("1 - {}", t.params[i].name),
        Transform::Log => format!("{} (user units)", t.params[i].name),
        _ => t.params[i].name.clone(),
    }
}

/// The value of coordinate `i` of `x` on its landscape axis: the natural
/// value (user units for scales), `1 - beta` for decay rates.
pub fn axis_value(t: &Template, x: &[f64], i: usize, gamma_unit: f64) -> f64 {
    match t.params[i].transform {
        // 1 - logistic(c) = logistic(-c), without the cancellation near 1.
        Transform::Logit => Transform::Logit.value(-x[i]),
        _ => natural(t, x, i, gamma_unit),
    }
}

/// Natural value (user units for scales) of coordinate `i` of `x`.
pub fn natural(t: &Template, x: &[f64], i: usize, gamma_unit: f64) -> f64 {
    let unit = if t.params[i].transform.is_scale() { gamma_unit } else { 1.0 };
    t.params[i].transform.value(x[i]) * unit
}
