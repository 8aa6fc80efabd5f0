//! Stage-2 starts: the best point of each distinct basin stage 1 found.
//!
//! Within a template, points are taken best first; a point starts a new basin
//! when it is farther than [`BASIN_DISTANCE`] (root-mean-square over the
//! coordinates, each scaled to its box) from every basin found so far. The
//! best basin of each of the `refine` best templates is refined, and the next
//! basins of those templates too, so that a second mode of the likelihood is
//! climbed even when its stage-1 points score lower; and the best point of
//! every other template within [`NEAR_NATS`] of the best.
use super::candidate::{Candidate, Template};
use super::Ranked;

/// Scaled distance that separates two basins.
pub const BASIN_DISTANCE: f64 = 0.25;
/// Other templates whose stage-1 best is within this many nats of the best are refined too.
pub const NEAR_NATS: f64 = 100.0;
/// Most stage-2 starts.
pub const MAX_STARTS: usize = 12;
/// Basins kept per template.
pub const BASINS_PER_TEMPLATE: usize = 3;

fn distance(t: &Template, a: &[f64], b: &[f64]) -> f64 {
    let mut s = 0.0;
    let mut n = 0;
    for (i, p) in t.params.iter().enumerate() {
        let (lo, hi) = p.design_box();
        let w = hi - lo;
        if w > 0.0 {
            s += ((a[i] - b[i]) / w).powi(2);
            n += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        (s / n as f64).sqrt()
    }
}

/// The stage-2 starts from a ranking (best first).
pub fn starts(templates: &[Template], ranked: &[Ranked], refine: usize) -> Vec<Candidate> {
    // (template, its basins' best points), in order of each template's best point.
    let mut basins: Vec<(usize, Vec<Candidate>)> = Vec::new();
    for r in ranked.iter().filter(|r| r.outcome.is_ok()) {
        let ti = r.candidate.template;
        let k = match basins.iter().position(|(i, _)| *i == ti) {
            Some(k) => k,
            None => {
                basins.push((ti, Vec::new()));
                basins.len() - 1
            }
        };
        let t = &templates[ti];
        let found = &mut basins[k].1;
        if found.len() < BASINS_PER_TEMPLATE && found.iter().all(|b| distance(t, &b.x, &r.candidate.x) > BASIN_DISTANCE) {
            found.push(r.candidate.clone());
        }
    }
    let mut out: Vec<Candidate> = Vec::new();
    let top = ranked.iter().find_map(|r| r.outcome.as_ref().ok().map(|e| e.score)).unwrap_or(f64::NEG_INFINITY);
    let score = |c: &Candidate| {
        ranked.iter().find(|r| r.candidate == *c).and_then(|r| r.outcome.as_ref().ok().map(|e| e.score)).unwrap_or(f64::NEG_INFINITY)
    };
    for (k, (_, b)) in basins.iter().enumerate() {
        if k < refine.max(1) {
            out.extend(b.iter().cloned());
        } else if let Some(first) = b.first() {
            // Any other template whose stage-1 best is near the top: the
            // under-sampled high-dimensional ones often overtake after refinement.
            if score(first) > top - NEAR_NATS && out.len() < MAX_STARTS {
                out.push(first.clone());
            }
        }
    }
    out
}
