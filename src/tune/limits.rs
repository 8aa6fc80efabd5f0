//! Open limits. A decay rate, correlation or pole angle that the answer holds
//! on the edge of its box next to its open limit (a rate at 1 or 0, a
//! correlation at -1 or 1, an angle at 0 or pi) is a limit the evidence
//! prefers: pushing in factors of ten stops wherever the gain per step drops
//! below a nat, which depends on the path. Here every such box goes to the
//! closest approach [`LIMITS`] in one step and the answer is refined there, so
//! that every path that reaches the limit ends at the same point.
use super::candidate::{Stage, Template, Transform};
use super::push::{edges, user_given, Side, LIMITS};
use super::refine::Refinement;
use super::space::SearchSpace;
use super::state::Search;
use crate::kernel::RangeKind;
use std::f64::consts::PI;

/// Open every box of `templates` next to an open limit (a rate, correlation
/// or angle whose range the user did not write) up to [`LIMITS`] from the
/// limit, keeping the space's range as the box designs draw from: the
/// refinements may then reach the limits from any path, while the designs
/// stay where the space puts them.
pub fn open(space: &SearchSpace, templates: &mut [Template]) {
    for t in templates {
        for p in &mut t.params {
            if user_given(space, p.kind) || p.kind == RangeKind::Own {
                continue;
            }
            let (lo, hi) = (p.lo.min(p.hi), p.lo.max(p.hi));
            let near = |side: Side| {
                let limit = open_limit(p.transform, side)?;
                let c = p.transform.coord(if side == Side::High { limit - LIMITS } else { limit + LIMITS });
                c.is_finite().then_some(c)
            };
            let (nlo, nhi) = (near(Side::Low).map_or(lo, |c| c.min(lo)), near(Side::High).map_or(hi, |c| c.max(hi)));
            if (nlo, nhi) != (lo, hi) {
                p.design = Some((lo, hi));
                (p.lo, p.hi) = (nlo, nhi);
            }
        }
    }
}

/// The open limit next to `side` of a box in `transform` (none for scales).
pub fn open_limit(transform: Transform, side: Side) -> Option<f64> {
    match (transform, side) {
        (Transform::Logit, Side::High) | (Transform::Atanh, Side::High) => Some(1.0),
        (Transform::Atanh, Side::Low) => Some(-1.0),
        (Transform::Logit, Side::Low) | (Transform::LogitAngle, Side::Low) => Some(0.0),
        (Transform::LogitAngle, Side::High) => Some(PI),
        (Transform::Log, _) => None,
    }
}

/// The template `t` with each box that the answer `x` holds on an edge next
/// to an open limit (and that the user did not write) widened to [`LIMITS`]
/// from the limit, and `x` moved onto the widened bounds; `None` when no box
/// widens.
fn to_limits(search: &Search, t: &Template, x: &[f64]) -> Option<(Template, Vec<f64>)> {
    let mut wider = t.clone();
    let mut at = x.to_vec();
    let mut changed = false;
    for (i, side) in edges(t, x) {
        let p = &t.params[i];
        if user_given(search.space(), p.kind) {
            continue;
        }
        let Some(limit) = open_limit(p.transform, side) else { continue };
        let inside = if side == Side::High { limit - LIMITS } else { limit + LIMITS };
        let c = p.transform.coord(inside);
        let (lo, hi) = (p.lo.min(p.hi), p.lo.max(p.hi));
        let wider_bound = if side == Side::High { c > hi } else { c < lo };
        if !c.is_finite() || !wider_bound {
            continue;
        }
        let q = &mut wider.params[i];
        if side == Side::High {
            (q.lo, q.hi) = (lo, c);
        } else {
            (q.lo, q.hi) = (c, hi);
        }
        at[i] = c;
        changed = true;
    }
    changed.then_some((wider, at))
}

/// The answer with its open-limit edges taken to the limits: refined from
/// where it is and from the limits themselves in the widened boxes, the
/// better kept when it improves on `best`.
pub fn reach(search: &mut Search, best: Refinement) -> Refinement {
    if !search.space().expand || search.exhausted() {
        return best;
    }
    let t = search.templates()[best.candidate.template].clone();
    let Some((mut wider, at)) = to_limits(search, &t, &best.candidate.x) else { return best };
    wider.origin = format!("{} (to the limits)", t.origin);
    for q in &wider.params {
        search.widen(&q.name, q.lo, q.hi);
    }
    let ti = search.push_template(wider);
    let jobs = vec![(ti, best.candidate.x.clone()), (ti, at)];
    let found = search.refine_jobs(&jobs, Stage::Pushed);
    let mut best = best;
    for r in found {
        if r.score > best.score {
            best = r;
        }
    }
    best
}
