//! Phase 4, the answer: other structures of the answer's kernel refined again,
//! every kernel compared at the answer's structure with nested families inside
//! the families that contain them ([`super::families`]), and the stopping rule
//! ([`super::stopping`]). A new winner (another kernel or structure) gets its
//! own structure search and one more round. Then the profile lattice
//! ([`super::lattice`]) and the structure walks from fixed starts
//! ([`super::neighbourhood`]), and the tie of families at 0.01 nats
//! ([`simplest_tie`]).
use super::candidate::Stage;
use super::push::PushLog;
use super::refine::Refinement;
use super::state::Search;
use super::{families, lattice, multistart, nesting, orders, stopping};
use crate::config::LocalOptimum;

/// Rounds of comparing the kernels at the answer's structure (each new winner
/// gets its own structure search before the next round).
const COMPARE_ROUNDS: usize = 2;

/// The answer and what the stopping rule says about it.
pub struct Answer {
    /// The best optimum.
    pub best: Refinement,
    /// Every kernel's optimum at the answer's structure, best first.
    pub families_at_answer: Vec<LocalOptimum>,
    /// Independent starts that reached the answer.
    pub starts_reaching_answer: usize,
    /// The stopping rule's estimate of the chance that a further start finds an unseen basin.
    pub unseen_basin_chance: f64,
    /// Starts made since the answer last improved ([`stopping::record_chance`]).
    pub starts_since_answer: usize,
}

fn trace_best(search: &Search, phase: &str, r: &Refinement) {
    let t = &search.templates()[r.candidate.template];
    search.trace(&format!("  {phase} -> {} {}/{} {:.5}", t.family, t.layout.n_ac, t.layout.n_c, r.score));
}

/// Compare the kernels at the answer's structure and apply the stopping rule.
/// `independent` are the stage-2 refinements (distinct design basins), which
/// the stopping rule counts as starts already made ([`stopping::agree`]).
pub fn settle_answer(
    search: &mut Search,
    kernels: &[usize],
    independent: &[Refinement],
    mut best: Refinement,
    log: &mut PushLog,
) -> Answer {
    let mut families_at_answer = Vec::new();
    let mut starts_reaching_answer = 0;
    let mut unseen_basin_chance = 1.0;
    let mut starts_since_answer = 0;
    let expand = search.space().expand;
    for round in 0..COMPARE_ROUNDS {
        let before = search.templates()[best.candidate.template].clone();
        // Other structures of the answer's kernel, then every kernel at the answer's structure.
        if expand {
            best = stopping::structures(search, best);
        }
        trace_best(search, "structures", &best);
        let (winner, table) = families::compare(search, kernels, best);
        families_at_answer = table;
        trace_best(search, "compare", &winner);
        let (winner, hits, unseen, since) = stopping::agree(search, winner, independent);
        (starts_reaching_answer, unseen_basin_chance, starts_since_answer) = (hits, unseen, since);
        trace_best(search, "agree", &winner);
        best = winner;
        let t = &search.templates()[best.candidate.template];
        // The structure search was made for this kernel and structure: a higher
        // value there (the stopping rule's starts) needs no second one.
        let settled = nesting::same_kernel(&before, t) && before.layout == t.layout;
        if !expand || settled || round + 1 == COMPARE_ROUNDS {
            break;
        }
        // A new answer gets its own structure search before the next round.
        let (b, moves) = orders::settle(search, best);
        log.order_moves.extend(moves);
        best = orders::basin_check(search, b);
    }
    // The lattice and the walks from fixed starts; a new structure gets the families
    // and the stopping rule again, so that the table and the statistic describe the answer.
    let before = search.templates()[best.candidate.template].clone();
    // Where the lattice is cheap, every kernel's own multistart at the answer's
    // structure first: one above the answer is the answer.
    let others = if lattice::finest(search.order_limit()).is_some() {
        let layout = search.templates()[best.candidate.template].layout;
        let found = multistart::at(search, kernels, independent, layout);
        let mut replaced = None;
        if let Some(top) = found.into_iter().next().filter(|r| r.score > best.score + stopping::HIT_NATS) {
            trace_best(search, "multistart", &top);
            replaced = Some(std::mem::replace(&mut best, top));
        }
        // The answer the multistart replaced keeps its own lattice (its
        // family can lead at its own structures: corpus case 24).
        let mut others = rivals(search, &best);
        if let Some(old) = replaced {
            let kept = |r: &Refinement| {
                nesting::same_kernel(&search.templates()[r.candidate.template], &search.templates()[old.candidate.template])
            };
            others.retain(|r| !kept(r));
            others.insert(0, old);
        }
        others
    } else {
        Vec::new()
    };
    best = lattice::settle(search, best);
    for r in others {
        if search.exhausted() {
            break;
        }
        let end = lattice::settle(search, r);
        if end.score > best.score {
            best = end;
        }
    }
    let t = &search.templates()[best.candidate.template];
    if !(nesting::same_kernel(&before, t) && before.layout == t.layout) {
        let (winner, table) = families::compare(search, kernels, best);
        families_at_answer = table;
        let (winner, hits, unseen, since) = stopping::agree(search, winner, independent);
        (starts_reaching_answer, unseen_basin_chance, starts_since_answer) = (hits, unseen, since);
        trace_best(search, "neighbourhood", &winner);
        best = winner;
    }
    project_simpler(search, kernels, &best);
    let best = simplest_tie(search, best);
    search.trace("families at the answer");
    Answer { best, families_at_answer, starts_reaching_answer, unseen_basin_chance, starts_since_answer }
}

/// Each kernel of `kernels` with fewer hyperparameters than the answer's
/// whose every hyperparameter the answer's template names (a term of a sum:
/// `pole_ac0` as `obf.pole_ac0`, and `alpha`) refined at the answer's
/// structure from the answer's values of them: the sum's optimum with its
/// other terms dropped. Where those terms do nothing, the term alone
/// reaches the sum's evidence, and [`simplest_tie`] can name it whatever
/// basin the term's own search found (corpus case 17: obf and obf+tc at
/// 4908.279 at one structure, named by seed).
pub fn project_simpler(search: &mut Search, kernels: &[usize], best: &Refinement) {
    /// Projections starting further below the answer than this are not refined.
    const PROJECT_NATS: f64 = 1.0;
    if search.exhausted() {
        return;
    }
    let t = search.templates()[best.candidate.template].clone();
    let mut jobs: Vec<(usize, Vec<f64>)> = Vec::new();
    for &k in kernels {
        let u = &search.templates()[k];
        if u.params.len() >= t.params.len() || u.nonlinear != t.nonlinear || nesting::same_kernel(u, &t) {
            continue;
        }
        let family = u.kernel.family();
        let values: Option<Vec<f64>> = u
            .params
            .iter()
            .map(|p| {
                t.value(&best.candidate.x, &format!("{family}.{}", p.name))
                    .or_else(|| (p.name == "alpha").then(|| t.value(&best.candidate.x, "alpha")).flatten())
            })
            .collect();
        let Some(values) = values else { continue };
        let ti = search.template_at(k, t.layout);
        let u = &search.templates()[ti];
        let x: Vec<f64> = u.params.iter().zip(&values).map(|(p, &v)| p.transform.coord(v)).collect();
        let x = u.clamp(&x);
        if x.iter().all(|v| v.is_finite()) && !jobs.iter().any(|(j, y)| *j == ti && *y == x) {
            jobs.push((ti, x));
        }
    }
    // Only projections that start within a nat of the answer can tie with it.
    let values = search.values(&jobs, Stage::Answer);
    let jobs: Vec<(usize, Vec<f64>)> = jobs
        .into_iter()
        .zip(values)
        .filter(|(_, v)| v.as_ref().is_ok_and(|e| e.score > best.score - PROJECT_NATS))
        .map(|(j, _)| j)
        .collect();
    if !jobs.is_empty() {
        let found = search.refine_jobs_long(&jobs, Stage::Answer);
        for r in &found {
            let u = &search.templates()[r.candidate.template];
            search.trace(&format!("  projected onto {}: {:.5} (answer {:.5})", u.family, r.score, best.score));
        }
    }
}

/// The refined optimum with the fewest hyperparameters at the answer's
/// structure whose score lies within [`stopping::HIT_NATS`] of the answer
/// (the answer where none has fewer): a family that contains another (a
/// sum, DC around TC) reaches the other's evidence plus a hair where its
/// extra hyperparameters do nothing, and which of the two a run names would
/// otherwise depend on which refinement ended a few 1e-4 nats higher.
pub fn simplest_tie(search: &Search, best: Refinement) -> Refinement {
    let t = &search.templates()[best.candidate.template];
    let mut chosen: Option<(usize, f64, &crate::tune::Ranked)> = None;
    for (r, e) in refined_at(search, t) {
        let u = &search.templates()[r.candidate.template];
        if u.params.len() >= t.params.len() || e.score < best.score - stopping::HIT_NATS {
            continue;
        }
        let better = chosen.as_ref().is_none_or(|&(n, s, _)| u.params.len() < n || (u.params.len() == n && e.score > s));
        if better {
            chosen = Some((u.params.len(), e.score, r));
        }
    }
    let Some((_, score, r)) = chosen else { return best };
    search.trace(&format!(
        "  simplest within {} nats -> {} {:.5} (was {} {:.5})",
        stopping::HIT_NATS,
        search.templates()[r.candidate.template].family,
        score,
        t.family,
        best.score
    ));
    as_refinement(search, r).unwrap_or(best)
}

/// The refined points of the ranking (refinements of any phase, with their
/// gradient; not design values) at `t`'s structure and nonlinear columns.
fn refined_at<'s>(
    search: &'s Search,
    t: &'s super::candidate::Template,
) -> impl Iterator<Item = (&'s crate::tune::Ranked, &'s crate::backend::Evaluation)> + 's {
    search.ranked().iter().filter_map(move |r| {
        if !matches!(r.candidate.stage, Stage::Refined | Stage::Nested | Stage::Pushed | Stage::Answer | Stage::Start) {
            return None;
        }
        let e = r.outcome.as_ref().ok()?;
        let u = &search.templates()[r.candidate.template];
        (e.gradient.is_some() && u.layout == t.layout && u.nonlinear == t.nonlinear).then_some((r, e))
    })
}

/// A refined point of the ranking as a [`Refinement`] (`None` for a failed one).
fn as_refinement(search: &Search, r: &crate::tune::Ranked) -> Option<Refinement> {
    let e = r.outcome.as_ref().ok()?;
    let gradient = e.gradient.clone().unwrap_or_default();
    let u = &search.templates()[r.candidate.template];
    let free_gradient_norm =
        super::refine::free_coords(u, &r.candidate.x, &gradient).iter().map(|&i| gradient[i] * gradient[i]).sum::<f64>().sqrt();
    Some(Refinement {
        candidate: r.candidate.clone(),
        score: e.score,
        gamma: e.gamma,
        gradient,
        free_gradient_norm,
        hessian_pd: None,
        evaluations: 0,
    })
}

/// Other kernels whose best refined point at the answer's structure lies within this many nats of the answer ...
const RIVAL_NATS: f64 = 2.0;
/// ... get their own lattice and walks ([`rivals`], where the lattice runs), at most this many.
const RIVALS: usize = 2;

/// The best refined point at the answer's structure of each other kernel
/// within [`RIVAL_NATS`] of the answer, one per family label (the nine OBF
/// kernels of the default space, by pole start and function count, would
/// otherwise take every place), best first (at most [`RIVALS`]): the
/// structure landscape differs by family, and a family a little below at
/// the answer's structure can lead at its own (corpus case 24: obf+tc 39/96
/// led DC at that structure on one seed, DC 50/112 lies 0.27 nats above it).
fn rivals(search: &Search, best: &Refinement) -> Vec<Refinement> {
    let t = &search.templates()[best.candidate.template];
    let mut per_family: Vec<(f64, &crate::tune::Ranked)> = Vec::new();
    for (r, e) in refined_at(search, t) {
        let u = &search.templates()[r.candidate.template];
        if nesting::same_kernel(u, t) || e.score < best.score - RIVAL_NATS {
            continue;
        }
        match per_family.iter_mut().find(|(_, o)| search.templates()[o.candidate.template].family == u.family) {
            Some(p) if e.score > p.0 => *p = (e.score, r),
            Some(_) => {}
            None => per_family.push((e.score, r)),
        }
    }
    per_family.sort_by(|a, b| b.0.total_cmp(&a.0));
    per_family.into_iter().take(RIVALS).filter_map(|(_, r)| as_refinement(search, r)).collect()
}
