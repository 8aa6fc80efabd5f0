//! The answer's diagnostics: its edges and why each stopped (pushing's log,
//! the gap to an open limit), the structure's edges, convergence and the
//! Hessian's definiteness, as `best.json` and `index.md` report them.
use super::candidate::{Candidate, Stage, Template};
use super::evaluate::CandidateEvaluation;
use super::space::SearchSpace;
use super::{limits, push, refine, stopping};
use crate::backend::{EvidenceBackend, Request, StatsBank};
use crate::config::{Diagnostics, Edge, LocalOptimum};
use std::collections::HashMap;
use std::time::Instant;

/// A change of the log evidence (nats) up to an open limit below which the evidence is flat there.
const LIMIT_FLAT: f64 = 0.01;
/// Distance (natural units) of a box's bound from an open limit within which [`limit_gaps`] looks at the limit.
const LIMIT_NEAR: f64 = 1e-3;
/// Distance (natural units) from an open limit at which [`limit_gaps`] evaluates.
const LIMIT_PROBE: f64 = 1e-9;

/// For each decay rate, correlation or pole on the edge of its box next to
/// its open limit (1 for rates, -1 or 1 for correlations): how much the log
/// evidence changes from the answer to within [`LIMIT_PROBE`] of the limit,
/// the other hyperparameters held. A change of a few thousandths says the
/// evidence is flat up to the limit: the answer is the limit itself.
/// The map holds, per parameter name, the limit and the change.
pub fn limit_gaps(
    backend: &dyn EvidenceBackend,
    bank: &StatsBank,
    templates: &[Template],
    best: &refine::Refinement,
    objective: crate::evidence::bank::Objective,
) -> HashMap<String, (f64, f64)> {
    let ti = best.candidate.template;
    let t = &templates[ti];
    let mut probes: Vec<(String, f64, Candidate)> = Vec::new();
    for (i, side) in push::edges(t, &best.candidate.x) {
        let p = &t.params[i];
        let Some(open) = limits::open_limit(p.transform, side) else { continue };
        // The probe, LIMIT_PROBE inside the limit.
        let limit = if side == push::Side::High { open - LIMIT_PROBE } else { open + LIMIT_PROBE };
        // Only a bound next to the limit (a pushed box, not a user's range inside it).
        let (lo, hi) = (p.lo.min(p.hi), p.lo.max(p.hi));
        let bound = p.transform.value(if side == push::Side::Low { lo } else { hi });
        if (bound - limit).abs() > LIMIT_NEAR {
            continue;
        }
        let mut x = best.candidate.x.clone();
        x[i] = p.transform.coord(limit);
        probes.push((p.name.clone(), open, Candidate { template: ti, x, stage: Stage::Slice }));
    }
    if probes.is_empty() || bank.get(t.layout).is_none() {
        return HashMap::new();
    }
    // One batch through the backend.
    let batch: Vec<Candidate> = probes.iter().map(|p| p.2.clone()).collect();
    let values = backend.evaluate_with(bank, templates, &batch, Request { gradients: false, objective });
    probes.into_iter().zip(values).filter_map(|((name, open, _), v)| v.ok().map(|e| (name, (open, e.score - best.score)))).collect()
}

/// With `KILC_TIMING` set, one line on stderr: the seconds since `start` at
/// the end of a phase and the evaluations made by then.
pub fn trace(start: Instant, phase: &str, evaluations: usize) {
    super::timing::line(|| format!("timing: {phase} done at {:.2} s, {evaluations} evaluations", start.elapsed().as_secs_f64()));
}

/// With `KILC_TIMING` set, one line on stderr: the evaluations after stage 1
/// by the structure's `n_ac + n_c` in hundreds ([`super::state::Search::work_by_size`]).
pub fn trace_work(work: &std::collections::BTreeMap<usize, usize>) {
    if super::timing::enabled() {
        let sizes: Vec<String> = work.iter().map(|(h, n)| format!("{}-{}: {n}", 100 * h, 100 * h + 99)).collect();
        eprintln!("timing: evaluations after stage 1 by n_ac + n_c: {}", sizes.join(", "));
    }
}

/// The stopping rule's part of the diagnostics: every kernel's optimum at the
/// answer's structure, the starts that reached the answer, the estimated
/// chance of an unseen basin, and a warning where the rule was not met.
pub fn stopping_rule(
    d: &mut Diagnostics,
    families_at_answer: Vec<LocalOptimum>,
    starts: usize,
    unseen: f64,
    since: usize,
    budget_spent: bool,
) {
    d.families_at_answer = families_at_answer;
    d.starts_reaching_answer = starts;
    d.unseen_basin_chance = unseen;
    d.starts_since_answer = since;
    let met =
        starts >= stopping::AGREEING_STARTS || unseen < stopping::UNSEEN_MASS || stopping::record_chance(since) < stopping::RECORD_CHANCE;
    if !met {
        d.warnings.push(format!(
            "the answer was reached from {starts} independent start(s), fewer than the {} the stopping rule asks for; the estimated chance that one more start finds a basin no start reached is {unseen:.2} (the rule accepts below {}); and after {since} start(s) since the answer last improved, the chance that the next ends higher is {:.2} (the rule accepts below {}): another basin may be better. {}",
            stopping::AGREEING_STARTS,
            stopping::UNSEEN_MASS,
            stopping::record_chance(since),
            stopping::RECORD_CHANCE,
            if budget_spent {
                "The evaluation budget (max_evaluations) ran out before the rule was met: raise it"
            } else {
                "The stopping rule's round cap for structures above the profile lattice's size ended it"
            }
        ));
    }
}

/// The `diagnostics` of the answer.
#[allow(clippy::too_many_arguments)]
pub fn diagnose(
    space: &SearchSpace,
    t: &Template,
    best: &refine::Refinement,
    log: &push::PushLog,
    region_pd: Option<bool>,
    local_optima: Vec<LocalOptimum>,
    structures: &std::collections::BTreeSet<(usize, usize)>,
    limits: &HashMap<String, (f64, f64)>,
    order_limit: usize,
) -> Diagnostics {
    let mut d = Diagnostics {
        gradient_norm: best.free_gradient_norm,
        hessian_positive_definite: region_pd.or(best.hessian_pd),
        local_optima,
        structures: structures.iter().map(|&(a, c)| [a, c]).collect(),
        widened: log.widened.clone(),
        ..Default::default()
    };
    for (i, side) in push::edges(t, &best.candidate.x) {
        let p = &t.params[i];
        let key = (p.name.clone(), side);
        let stop = if !space.expand {
            push::Stop::Off
        } else if push::user_given(space, p.kind) {
            push::Stop::UserRange
        } else {
            log.stopped.get(&key).copied().unwrap_or(if log.out_of_budget { push::Stop::Budget } else { push::Stop::Late })
        };
        let (lo, hi) = (p.lo.min(p.hi), p.lo.max(p.hi));
        let unit = if p.transform.is_scale() { best.gamma } else { 1.0 };
        let bound = p.transform.value(if side == push::Side::Low { lo } else { hi }) * unit;
        let reason = match limits.get(&p.name) {
            Some(&(limit, gap)) if gap.abs() < LIMIT_FLAT => format!(
                "{}; flat up to the limit {limit}: the evidence there differs by {gap:+.1e} nats, so the optimum is the limit itself",
                stop.word()
            ),
            Some(&(limit, gap)) => format!("{}; the evidence at the limit {limit} differs by {gap:+.3} nats", stop.word()),
            None => stop.word().to_string(),
        };
        d.warnings.push(format!(
            "{} is on the {} bound {} of its range ({reason})",
            p.name,
            if side == push::Side::Low { "lower" } else { "upper" },
            crate::data::fmt(bound),
        ));
        d.edges.push(Edge { name: p.name.clone(), bound, reason });
    }
    let (ac, c) = (t.layout.n_ac, t.layout.n_c);
    for (name, causal, grow) in [("n_c grow", true, true), ("n_ac grow", false, true)] {
        let here = if causal { c } else { ac };
        let largest = structures.iter().map(|&(a, cc)| if causal { cc } else { a }).max().unwrap_or(here);
        if grow && here == largest {
            let why = if !space.expand {
                "expand = false".to_string()
            } else {
                log.structure_stops.get(name).cloned().unwrap_or_else(|| "evaluation budget (max_evaluations)".into())
            };
            // Growing that stopped for lack of gain is an answer, not an edge.
            if !why.starts_with("gain") {
                let line = format!("{} = {here} is the largest order tried ({why})", if causal { "n_c" } else { "n_ac" });
                d.warnings.push(line.clone());
                d.structure_edges.push(line);
            }
        }
    }
    if space.expand && ac + c >= order_limit && space.n_ac_given.is_none() && space.n_c_given.is_none() {
        let line = format!(
            "n_ac + n_c = {} is the order limit (a third of the shortest trial's samples): larger structures are not tried, to keep the problem well posed",
            ac + c
        );
        d.warnings.push(line.clone());
        d.structure_edges.push(line);
    }
    let tol = 1e-4 * best.score.abs().max(1.0);
    if best.free_gradient_norm > tol {
        d.warnings.push(format!("stage 2 did not converge: gradient norm {:.3e} (tolerance {:.1e})", best.free_gradient_norm, tol));
    }
    if d.hessian_positive_definite == Some(false) {
        d.warnings.push(space.rule().hessian_warning());
    }
    d
}

/// Every other family and structure whose best refined entry of the ranking
/// lies within `nats` of the answer, best first (one entry per family and structure).
pub fn runners_up(
    templates: &[super::candidate::Template],
    ranked: &[super::Ranked],
    best: &super::refine::Refinement,
    nats: f64,
) -> Vec<LocalOptimum> {
    let t = &templates[best.candidate.template];
    let own = (t.kernel.label(), t.layout.n_ac, t.layout.n_c);
    let mut top: std::collections::BTreeMap<(String, usize, usize), f64> = std::collections::BTreeMap::new();
    for r in ranked {
        let Ok(e) = &r.outcome else { continue };
        // Refined entries carry their gradient; design points do not.
        if e.gradient.is_none() || e.score < best.score - nats || !e.score.is_finite() {
            continue;
        }
        let u = &templates[r.candidate.template];
        let key = (u.kernel.label(), u.layout.n_ac, u.layout.n_c);
        if key == own {
            continue;
        }
        let v = top.entry(key).or_insert(f64::NEG_INFINITY);
        *v = v.max(e.score);
    }
    let mut out: Vec<LocalOptimum> =
        top.into_iter().map(|((family, a, c), score)| LocalOptimum { family, structure: [a, c], score }).collect();
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
    out
}
