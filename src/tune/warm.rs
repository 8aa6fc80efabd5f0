//! Warm starts: a previous optimum (`tune --start DIR/best.json`, or the
//! configuration of the previous update when an experiment re-tunes) becomes a
//! stage-2 start, and part of the stage-1 design is centred on it.
//!
//! A template *matches* the start when it has the start's FIR structure,
//! nonlinear columns and kernel structure (family, pole and function counts,
//! every fixed coordinate equal), so that the start is a point of that
//! template. When no template has the start's FIR structure (the tuner grew
//! the orders past the space's largest structure), the templates of the same
//! kernel and nonlinear columns in every structure match (the kernel's
//! hyperparameters do not depend on the orders), and pushing at the edges can
//! grow the orders again. The start, converted to the tuner's ratio form (scales divided by
//! its `gamma`) and clamped into the template's box, is then
//!
//! * a stage-2 start (refined with the other best distinct candidates), and
//! * the centre of `points / CENTRE_SHARE` extra stage-1 points in a box of
//!   `CENTRE_WIDTH` times the template's box around it.
//!
//! With a matching start the quasi-random box design of every template has
//! `points / BOX_SHARE` points instead of `points` (the rest of the search is
//! unchanged): the warm tune is cheaper because the likelihood of more data is
//! expected near the old optimum. A start that matches no template changes
//! nothing (the tune runs cold; [`WarmPlan::matched`] is 0).
use super::candidate::{Candidate, Stage, Template};
use super::design;
use crate::config::KilcConfig;

/// Share of the box design kept when a start matches (a template's cold points / `BOX_SHARE`).
pub const BOX_SHARE: usize = 4;
/// Centred stage-1 points per matching template: `points / CENTRE_SHARE`.
pub const CENTRE_SHARE: usize = 4;
/// Half-width of the centred box as a fraction of the template's box width.
pub const CENTRE_WIDTH: f64 = 0.1;

/// Options of a tune beyond the space.
#[derive(Debug, Clone, Default)]
pub struct TuneOptions {
    /// A previous optimum to start from (user units, as in `best.json`).
    pub start: Option<KilcConfig>,
}

/// What a start adds to a search.
#[derive(Debug, Clone, Default)]
pub struct WarmPlan {
    /// Stage-2 starts: the start in every matching template.
    pub starts: Vec<Candidate>,
    /// Stage-1 points centred on the start.
    pub centred: Vec<Candidate>,
    /// Number of matching templates.
    pub matched: usize,
}

fn close(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    use serde_json::Value as V;
    match (a, b) {
        (V::Number(x), V::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap_or(f64::NAN), y.as_f64().unwrap_or(f64::NAN));
            (x - y).abs() <= 1e-9 * (1.0 + x.abs().max(y.abs()))
        }
        (V::Array(x), V::Array(y)) => x.len() == y.len() && x.iter().zip(y).all(|(p, q)| close(p, q)),
        (V::Object(x), V::Object(y)) => x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| close(v, w))),
        _ => a == b,
    }
}

/// The start's coordinates in template `t` (clamped into its box), or `None` when it does not match.
/// With `any_layout`, the FIR structure may differ (the kernel's hyperparameters do not depend on it).
pub fn matching_point(t: &Template, fixed: &[Option<f64>], start: &KilcConfig, any_layout: bool) -> Option<Vec<f64>> {
    let layout_ok = any_layout || start.fir() == Some(t.layout);
    if !layout_ok || start.fir().is_none() || start.nonlinear != t.nonlinear || start.kernel.label() != t.family || !(start.gamma > 0.0) {
        return None;
    }
    let ratio = start.scaled(1.0 / start.gamma);
    let hypers = ratio.hyperparameters();
    if hypers.len() != t.params.len() || hypers.iter().zip(&t.params).any(|(h, p)| h.name != p.name) {
        return None;
    }
    let mut x: Vec<f64> = hypers.iter().map(|h| h.coord()).collect();
    if x.iter().any(|v| !v.is_finite()) {
        return None;
    }
    for (d, f) in fixed.iter().enumerate() {
        if let Some(v) = f {
            if (x[d] - v).abs() > 1e-9 * (1.0 + v.abs()) {
                return None;
            }
            x[d] = *v;
        }
    }
    let back = t.ratio_config(&x);
    let (a, b) = (serde_json::to_value(&back.kernel).ok()?, serde_json::to_value(&ratio.kernel).ok()?);
    if !close(&a, &b) {
        return None;
    }
    Some(t.clamp(&x))
}

/// The warm plan of `start` over `templates` for a space of `points` stage-1 points per template.
pub fn plan(templates: &[Template], fixed: &[Vec<Option<f64>>], start: &KilcConfig, points: usize, seed: u64) -> WarmPlan {
    let mut out = WarmPlan::default();
    // A start whose FIR orders are not in the space (the tuner grew them past its largest
    // structure) seeds its kernel in every structure of the space instead.
    let exact = templates.iter().enumerate().any(|(ti, t)| matching_point(t, &fixed[ti], start, false).is_some());
    for (ti, t) in templates.iter().enumerate() {
        let Some(x) = matching_point(t, &fixed[ti], start, !exact) else { continue };
        out.matched += 1;
        let mut local = t.clone();
        for (d, p) in local.params.iter_mut().enumerate() {
            let (dlo, dhi) = p.design_box();
            let half = CENTRE_WIDTH * (dhi - dlo);
            let (lo, hi) = (p.lo.min(p.hi), p.lo.max(p.hi));
            p.design = Some(((x[d] - half).max(lo), (x[d] + half).min(hi)));
        }
        let n = (points / CENTRE_SHARE).max(1);
        // The first design point is the centre of the local box; skip it (the start itself is added below).
        for y in design::points(&local, &fixed[ti], n + 1, seed ^ 0x5741_524d ^ ti as u64).into_iter().skip(1) {
            out.centred.push(Candidate { template: ti, x: y, stage: Stage::Warm });
        }
        out.starts.push(Candidate { template: ti, x, stage: Stage::Start });
    }
    out
}
