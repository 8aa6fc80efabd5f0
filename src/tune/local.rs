//! Phase 2, local refinement: L-BFGS from the best basins of the best
//! templates (a warm start's points first), Newton steps for the optima close
//! to the best, then every nested family refined inside the families that
//! contain it at each optimum's structure ([`super::nesting`]).
use super::candidate::{Candidate, Stage};
use super::refine::{self, Refinement};
use super::state::{record, Search};
use super::{basins, batch, nesting, Progress};
use crate::config::LocalOptimum;
use crate::error::{KilcError, Result};
use rayon::prelude::*;

/// Stage-2 optima within this many nats of the best are polished by Newton steps.
const POLISH_NATS: f64 = 20.0;
/// Stage-2 optima polished at most.
const POLISHED: usize = 3;

/// What local refinement found: the best optimum, the distinct optima (for
/// the diagnostics) and the kernels nesting works with.
pub struct Local {
    /// The best optimum (the start of the structure search).
    pub best: Refinement,
    /// The distinct local optima, best first.
    pub optima: Vec<LocalOptimum>,
    /// One template per searched kernel ([`nesting::kernels`]).
    pub kernels: Vec<usize>,
    /// The L-BFGS refinements of stage 2, one per start (distinct basins of
    /// the design), before the polish: independent starts for the stopping rule.
    pub independent: Vec<Refinement>,
}

/// Refine from the design's basins (and `warm_starts`), polish, nest.
pub fn refine(search: &mut Search, warm_starts: &[Candidate], progress: Progress) -> Result<Local> {
    let space = search.space();
    let mut starts = warm_starts.to_vec();
    starts.extend(basins::starts(search.templates(), search.ranked(), space.refine));
    // In parallel on the CPU, or in lockstep batches through a device backend (batch.rs).
    let refined: Vec<Refinement> = batch::refine_all(
        search.backend(),
        search.bank(),
        search.templates(),
        search.objective(),
        &starts,
        |s| s.template,
        |s, point| refine::refine_runs_with(point, search.templates(), s, space.iterations, refine::RESTARTS, Stage::Refined),
    )
    .into_iter()
    .flatten()
    .collect();
    let total = search.evaluations();
    progress(total, total, "stage 2: refinement");
    for r in &refined {
        search.count(r.evaluations);
        search.push_ranked(record(r));
    }
    search.trace("stage 2");
    let mut refined = refined;
    refined.sort_by(|a, b| b.score.total_cmp(&a.score));
    let independent = refined.clone();
    // Newton polish for the optima within POLISH_NATS of the best (at most POLISHED).
    let top = refined.first().map_or(f64::NEG_INFINITY, |r| r.score);
    let polished: Vec<Refinement> = refined
        .par_iter()
        .enumerate()
        .map(|(i, r)| {
            let near = i < POLISHED && r.score > top - POLISH_NATS;
            match search.bank().get(search.templates()[r.candidate.template].layout) {
                Some(_) if near => {
                    let on = super::gradient::OnBackend {
                        backend: search.backend(),
                        bank: search.bank(),
                        templates: search.templates(),
                        template: r.candidate.template,
                        objective: search.objective(),
                    };
                    refine::polish_on(search.templates(), r, &on)
                }
                _ => r.clone(),
            }
        })
        .collect();
    for (a, b) in refined.iter().zip(&polished) {
        search.count(b.evaluations - a.evaluations);
    }
    // Nested families inside the families that contain them, at each optimum's structure.
    let kernels = nesting::kernels(search.templates());
    let mut polished = polished;
    let nested = nesting::nest(search, &kernels, &polished);
    polished.extend(nested);
    search.trace("nesting");
    let mut optima: Vec<&Refinement> = polished.iter().collect();
    optima.sort_by(|a, b| b.score.total_cmp(&a.score));
    for r in optima.iter().take(POLISHED) {
        search.push_ranked(record(r));
    }
    let Some(best) = optima.first().map(|r| (*r).clone()) else {
        search.sort_ranked();
        let why = search.ranked().first().and_then(|r| r.outcome.as_ref().err().cloned()).unwrap_or_default();
        return Err(KilcError::numerical("tuner", format!("every candidate failed (first reason: {why})")));
    };
    let mut distinct: Vec<LocalOptimum> = Vec::new();
    for r in &optima {
        let t = &search.templates()[r.candidate.template];
        let lo = LocalOptimum { family: t.family.clone(), structure: [t.layout.n_ac, t.layout.n_c], score: r.score };
        if !distinct.iter().any(|o| o.family == lo.family && o.structure == lo.structure && (o.score - lo.score).abs() < 1e-3) {
            distinct.push(lo);
        }
    }
    Ok(Local { best, optima: distinct, kernels, independent })
}
