//! The answer's structural neighbourhood refined from starts that do not
//! depend on the path: at the answer's structure and at each neighbour (one
//! tap more or less of either order, and one traded for the other), the best
//! distinct points of a quasi-random design whose seed is a function of the
//! family and the structure only, and the answer's own point, each refined
//! by L-BFGS. Where a neighbour ends higher the answer moves there and its
//! neighbourhood is refined in turn.
//!
//! Why: the refined evidence of neighbouring structures can lie in different
//! basins of the hyperparameters (corpus case 16: from DC 2/204's optimum,
//! 3/203 refines to 15 nats below it, while its own basin lies 1.3 nats
//! above). A line search refines each neighbour from where it stands, so
//! which basin a run sees depends on the seed; the fixed starts here see the
//! same basins from every run.
use super::candidate::Stage;
use super::refine::Refinement;
use super::state::Search;
use crate::kernel::FirLayout;
use std::collections::BTreeSet;

/// Design points drawn at each structure of the neighbourhood.
pub const POINTS: usize = 48;
/// Of which the best distinct ones start a refinement.
pub const STARTS: usize = 2;
/// Moves of the answer at most.
const ROUNDS: usize = 6;
/// An improvement (nats) that moves the answer.
const TOL: f64 = 1e-4;

/// The seed of the design at `layout` for `family`: FNV-1a over the family
/// label and the two orders (not the run's seed, nor the template's origin,
/// which records the path).
fn seed(family: &str, layout: FirLayout) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in format!("neighbourhood|{family}|{}|{}", layout.n_ac, layout.n_c).bytes() {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// `here` and its neighbours that the space lets the search try: each free
/// order one tap up or down, and one tap traded between them (orders at
/// least 1, their sum within `limit`).
pub fn neighbourhood(here: FirLayout, limit: usize, free_ac: bool, free_c: bool) -> Vec<FirLayout> {
    let (a, c) = (here.n_ac as i64, here.n_c as i64);
    let mut steps: Vec<(i64, i64)> = vec![(0, 0)];
    if free_ac {
        steps.extend([(-1, 0), (1, 0)]);
    }
    if free_c {
        steps.extend([(0, -1), (0, 1)]);
    }
    if free_ac && free_c {
        steps.extend([(1, -1), (-1, 1)]);
    }
    steps
        .into_iter()
        .map(|(da, dc)| (a + da, c + dc))
        .filter(|&(a, c)| a >= 1 && c >= 1 && (a + c) as usize <= limit)
        .map(|(a, c)| FirLayout { n_ac: a as usize, n_c: c as usize })
        .collect()
}

/// Refine the neighbourhood of `best` (see the module documentation) until
/// no structure of the answer's neighbourhood ends higher; the best found.
pub fn settle(search: &mut Search, best: Refinement) -> Refinement {
    if !search.space.expand {
        return best;
    }
    let free_ac = search.space.n_ac_given.is_none();
    let free_c = search.space.n_c_given.is_none();
    let mut best = best;
    let mut done: BTreeSet<(usize, usize)> = BTreeSet::new();
    for _ in 0..ROUNDS {
        if search.exhausted() {
            break;
        }
        let here = search.templates[best.candidate.template].layout;
        let family = search.templates[best.candidate.template].kernel.label();
        let mut jobs: Vec<(usize, Vec<f64>)> = Vec::new();
        for layout in neighbourhood(here, search.order_limit, free_ac, free_c) {
            if !done.insert((layout.n_ac, layout.n_c)) || search.ensure_layout(layout).is_err() {
                continue;
            }
            let ti = search.template_at(best.candidate.template, layout);
            let x0 = search.templates[ti].clamp(&best.candidate.x);
            let mut starts = search.best_design_points(ti, POINTS, seed(&family, layout), STARTS);
            if layout != here && starts.iter().all(|s| super::state::distinct(s, &x0)) {
                starts.push(x0);
            }
            jobs.extend(starts.into_iter().map(|x| (ti, x)));
        }
        if jobs.is_empty() {
            break;
        }
        let iterations = search.space.iterations;
        let found = search.refine_jobs_runs(&jobs, Stage::Answer, iterations, 1);
        let Some(top) = found.into_iter().max_by(|a, b| a.score.total_cmp(&b.score)) else { break };
        search.trace(&format!(
            "  neighbourhood of {}/{}: best {}/{} {:.5} (answer {:.5})",
            here.n_ac,
            here.n_c,
            search.templates[top.candidate.template].layout.n_ac,
            search.templates[top.candidate.template].layout.n_c,
            top.score,
            best.score
        ));
        if top.score <= best.score + TOL {
            break;
        }
        let moved = search.templates[top.candidate.template].layout != here;
        best = top;
        if !moved {
            break;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_neighbourhood_keeps_orders_positive_and_within_the_limit() {
        let l = |n_ac, n_c| FirLayout { n_ac, n_c };
        // In the interior: the structure, four single steps and two trades.
        assert_eq!(neighbourhood(l(5, 5), 100, true, true).len(), 7);
        // At the order limit with n_ac = 1: nothing grows, n_ac cannot shrink.
        let at = neighbourhood(l(1, 9), 10, true, true);
        let mut got: Vec<(usize, usize)> = at.iter().map(|f| (f.n_ac, f.n_c)).collect();
        got.sort_unstable();
        assert_eq!(got, vec![(1, 8), (1, 9), (2, 8)]);
        // A given n_c: only n_ac moves.
        let fixed: Vec<(usize, usize)> = neighbourhood(l(5, 5), 100, true, false).iter().map(|f| (f.n_ac, f.n_c)).collect();
        assert_eq!(fixed, vec![(5, 5), (4, 5), (6, 5)]);
    }

    #[test]
    fn the_design_seed_depends_on_family_and_structure_only() {
        let l = |n_ac, n_c| FirLayout { n_ac, n_c };
        assert_eq!(seed("dc", l(3, 4)), seed("dc", l(3, 4)));
        assert_ne!(seed("dc", l(3, 4)), seed("dc", l(4, 3)));
        assert_ne!(seed("dc", l(3, 4)), seed("tc", l(3, 4)));
    }
}
