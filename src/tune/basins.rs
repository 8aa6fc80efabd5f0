//! Stage-2 starts: the best point of each distinct basin stage 1 found.
//!
//! Within a template, points are taken best first; a point starts a new basin
//! when it is farther than [`BASIN_DISTANCE`] (root-mean-square over the
//! coordinates, each scaled to its box) from every basin found so far. The
//! best basin of each of the `refine` best templates is refined, and the next
//! basins of those templates too, so that a second mode of the likelihood is
//! climbed even when its stage-1 points score lower.
use super::candidate::{Candidate, Template};
use super::Ranked;

/// Scaled distance that separates two basins.
pub const BASIN_DISTANCE: f64 = 0.25;
/// Basins kept per template.
pub const BASINS_PER_TEMPLATE: usize = 3;

fn distance(t: &Template, a: &[f64], b: &[f64]) -> f64 {
    let mut s = 0.0;
    let mut n = 0;
    for (i, p) in t.params.iter().enumerate() {
        let w = (p.hi - p.lo).abs();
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
    basins.into_iter().take(refine.max(1)).flat_map(|(_, b)| b).collect()
}
