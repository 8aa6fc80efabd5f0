//! Every kernel compared at the answer's structure: each searched kernel is
//! moved to the answer's FIR structure and refined there from its own best
//! optimum found anywhere (and from the best of a few design points there),
//! then nested kernels are refined inside the kernels that contain them
//! ([`super::nesting`]). The family ranking changes with the structure, so the
//! answer's family is decided where the answer is.
use super::candidate::Stage;
use super::nesting::{nest, same_kernel};
use super::refine::Refinement;
use super::state::Search;
use crate::config::LocalOptimum;

/// Kernels whose best start at the answer's structure lies more than this many nats below the answer are not refined there.
pub const COMPARE_NATS: f64 = 200.0;

/// Design points per kernel at the answer's structure, besides its own best
/// optimum moved there (a third of a move's [`super::state::MOVE_POINTS`]:
/// at the printer's order limit these values were 750 of the phase's 871
/// evaluations, and no kernel's design start there refined to a winner).
pub const COMPARE_POINTS: usize = 16;

/// The best refined (non-design) point of each kernel of `kernels` found anywhere in the search.
fn best_points(search: &Search, kernels: &[usize]) -> Vec<Option<Vec<f64>>> {
    kernels
        .iter()
        .map(|&k| {
            let t = &search.templates()[k];
            search
                .ranked()
                .iter()
                .filter(|r| r.candidate.stage != Stage::Grid && same_kernel(&search.templates()[r.candidate.template], t))
                .filter_map(|r| r.outcome.as_ref().ok().map(|e| (e.score, &r.candidate.x)))
                .max_by(|a, b| a.0.total_cmp(&b.0))
                .map(|(_, x)| x.clone())
        })
        .collect()
}

/// Every kernel of `kernels` refined at `best`'s structure, then nested
/// inside its containers there. Returns the best of all (never below `best`)
/// and each kernel's optimum there, best first.
pub fn compare(search: &mut Search, kernels: &[usize], best: Refinement) -> (Refinement, Vec<LocalOptimum>) {
    let layout = search.templates()[best.candidate.template].layout;
    let starts_anywhere = best_points(search, kernels);
    // Each kernel's starts there: its own best optimum moved, and the best of a few design points.
    let mut starts: Vec<(usize, Vec<f64>)> = Vec::new();
    for (&k, start) in kernels.iter().zip(starts_anywhere) {
        if same_kernel(&search.templates()[k], &search.templates()[best.candidate.template]) {
            continue;
        }
        let ti = search.template_at(k, layout);
        let from = start.unwrap_or_else(|| {
            search.templates()[ti]
                .params
                .iter()
                .map(|p| {
                    let (lo, hi) = p.design_box();
                    0.5 * (lo + hi)
                })
                .collect()
        });
        for x in search.move_starts(ti, &from, COMPARE_POINTS) {
            starts.push((ti, x));
        }
    }
    // One refinement per kernel, from its better start, where that start is
    // within COMPARE_NATS of the answer (a kernel further below cannot win by
    // a short refinement; its optimum elsewhere is in the ranking).
    let values = search.values(&starts, Stage::Answer);
    let mut chosen: Vec<(f64, usize, Vec<f64>)> = Vec::new();
    for ((ti, x), v) in starts.into_iter().zip(values) {
        let Ok(e) = v else { continue };
        match chosen.iter_mut().find(|c| c.1 == ti) {
            Some(c) if e.score > c.0 => *c = (e.score, ti, x),
            Some(_) => {}
            None => chosen.push((e.score, ti, x)),
        }
    }
    let jobs: Vec<(usize, Vec<f64>)> = chosen.into_iter().filter(|c| c.0 > best.score - COMPARE_NATS).map(|(_, ti, x)| (ti, x)).collect();
    let mut found = search.refine_jobs(&jobs, Stage::Answer);
    found.push(best.clone());
    let nested = nest(search, kernels, &found);
    found.extend(nested);
    // Each kernel's best at this structure.
    let mut per_kernel: Vec<Refinement> = Vec::new();
    for r in found {
        let t = &search.templates()[r.candidate.template];
        match per_kernel.iter_mut().find(|o| same_kernel(&search.templates()[o.candidate.template], t)) {
            Some(o) if r.score > o.score => *o = r,
            Some(_) => {}
            None => per_kernel.push(r),
        }
    }
    per_kernel.sort_by(|a, b| b.score.total_cmp(&a.score));
    let table = per_kernel
        .iter()
        .map(|r| {
            let t = &search.templates()[r.candidate.template];
            LocalOptimum { family: t.family.clone(), structure: [t.layout.n_ac, t.layout.n_c], score: r.score }
        })
        .collect();
    let winner = per_kernel.into_iter().next().filter(|r| r.score > best.score).unwrap_or(best);
    (winner, table)
}
