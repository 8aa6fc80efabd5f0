//! Phase 5, the polish: the edges the final answer reached, open limits it
//! reached, Newton steps (every point through the backend) where the answer is
//! not yet a definite maximum, and where that polish ends short of
//! convergence (a stiff ridge whose gradients it cannot trust) a simplex run
//! on values, then the polish again from where it ends.
use super::push::{self, PushLog};
use super::refine::{self, Refinement};
use super::state::{record, Search};
use super::{gradient, limits, simplex};

/// Widen the final edges, reach open limits, polish.
pub fn polish(search: &mut Search, mut best: Refinement, log: &mut PushLog) -> Refinement {
    let (backend, objective) = (search.backend(), search.objective());
    // Edges the final answer reached (its own boxes widened where the user gave no range).
    for _ in 0..push::EDGE_ROUNDS {
        if search.exhausted() || !search.space().expand || !push::widen_edges(search, &mut best, log) {
            break;
        }
    }
    let best = limits::reach(search, best);
    // Where pushing moved the answer (its short refinements are not polished),
    // Newton steps finish it.
    // The answer's statistics stay in the bank from here on (nothing else is prepared after the polish).
    let _ = search.ensure_layout(search.templates()[best.candidate.template].layout);
    let has_stats = |search: &Search, r: &Refinement| search.bank().get(search.templates()[r.candidate.template].layout).is_some();
    let best = if has_stats(search, &best) && best.hessian_pd != Some(true) {
        // The final polish through the backend (Hessians: one batch of 2 d gradients each).
        let (bank, templates, ti) = (search.bank(), search.templates(), best.candidate.template);
        let b = refine::polish_on(templates, &best, &gradient::OnBackend { backend, bank, templates, template: ti, objective });
        search.count(b.evaluations);
        search.push_ranked(record(&b));
        b
    } else {
        best
    };
    let tol = 1e-4 * best.score.abs().max(1.0);
    let best = if has_stats(search, &best) && best.free_gradient_norm > tol && !search.exhausted() {
        let ti = best.candidate.template;
        // Evaluations and ranked entries are added once the backend's view of the search is done.
        let (refined, used, records) = {
            let on = gradient::OnBackend { backend, bank: search.bank(), templates: search.templates(), template: ti, objective };
            let s = simplex::nelder_mead(&search.templates()[ti], &best, &|x| on.value(x));
            let mut used = s.evaluations;
            let mut records = Vec::new();
            let refined = if s.score > best.score {
                let mut s = s;
                s.evaluations = 0;
                // The simplex's point has no gradient of its own: the polish starts by evaluating it.
                if let Ok((lp, gamma, g)) = on.point(&s.candidate.x) {
                    (s.score, s.gamma, s.gradient) = (lp, gamma, g);
                }
                let b = refine::polish_on(search.templates(), &s, &on);
                used += b.evaluations + 1;
                records.push(record(&b));
                if b.score >= s.score {
                    b
                } else {
                    records.push(record(&s));
                    s
                }
            } else {
                best
            };
            (refined, used, records)
        };
        search.count(used);
        for r in records {
            search.push_ranked(r);
        }
        refined
    } else {
        best
    };
    search.trace("final polish");
    best
}
