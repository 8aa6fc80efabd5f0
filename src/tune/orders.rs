//! The FIR orders of the answer: an integer line search of the refined log
//! evidence along `n_ac`, along `n_c`, and along `n_ac + n_c = limit` when the
//! answer sits on the order limit, until no neighbouring structure is better.
//!
//! Pushing ([`super::push`]) moves the orders geometrically; the answer it
//! reaches depends on the path (a factor of two, a third traded). The evidence
//! refined at each structure is a smooth function of the orders near the
//! optimum, so a bracketing search on the integers (neighbours, then doubling
//! steps, then halving the bracket) ends on the same structure from any
//! nearby start. Each structure is refined from the optimum of the nearest
//! structure already refined (and from the line's start) by quasi-Newton
//! steps whose metric starts as the Hessian at the line's start and is
//! corrected by BFGS updates, one gradient each. The two interior points of each bracket halving are refined in
//! parallel. At the end, the answer's structure is refined again from the
//! best distinct optima found anywhere ([`basin_check`]).
use super::candidate::Stage;
use super::gradient::hessian_on;
use super::refine::{abs_inverse, free_coords, quasi_newton, refine_runs_with, Refinement};
use super::state::{distinct, Search};
use crate::kernel::FirLayout;
use faer::Mat;
use std::collections::BTreeMap;
use std::time::Instant;

/// L-BFGS iterations of the refinements that start and end the settling.
pub const LINE_ITERATIONS: u64 = 20;
/// Chord steps at most per structure of a line search.
pub const STEPS_PER_STRUCTURE: usize = 10;

/// Positions of the coarse scan of a line (besides the start and its neighbours).
const SCAN_POINTS: usize = 10;

/// [`SCAN_POINTS`] positions spread evenly over `lo..=hi`, both ends included.
fn scan_positions(lo: usize, hi: usize) -> Vec<usize> {
    if hi <= lo {
        return vec![lo];
    }
    let last = (SCAN_POINTS - 1) as f64;
    let mut out: Vec<usize> = (0..SCAN_POINTS).map(|i| lo + ((hi - lo) as f64 * i as f64 / last).round() as usize).collect();
    out.dedup();
    out
}

/// Distinct optima refined again at the answer's structure ([`basin_check`]).
const BASIN_STARTS: usize = 3;
/// An improvement (nats) that moves the search.
const TOL: f64 = 1e-4;
/// A confirming neighbour within this many nats below the answer is refined
/// again where its run stopped short of convergence.
const RECHECK_NATS: f64 = 2.0;
/// The relative gradient norm (of the score) below which a run counts as converged.
const CONVERGED: f64 = 1e-6;

/// The starting metric of a line search's refinements: `|H|^-1` over the free coordinates at its start.
struct LineMetric {
    metric: Mat<f64>,
    free: Vec<usize>,
}

/// A line through the structures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Line {
    /// `n_ac` varies, `n_c` is held.
    Anticausal,
    /// `n_c` varies, `n_ac` is held.
    Causal,
    /// `n_ac` varies along `n_ac + n_c` held (one tap traded for the other).
    Trade,
}

impl Line {
    /// The structure at position `k` of the line through `here`.
    fn layout(self, here: FirLayout, k: usize, limit: usize) -> FirLayout {
        match self {
            Line::Anticausal => FirLayout { n_ac: k, n_c: here.n_c },
            Line::Causal => FirLayout { n_ac: here.n_ac, n_c: k },
            Line::Trade => FirLayout { n_ac: k, n_c: (here.n_ac + here.n_c).min(limit).saturating_sub(k) },
        }
    }

    /// The position of `l` on the line.
    fn position(self, l: FirLayout) -> usize {
        match self {
            Line::Anticausal | Line::Trade => l.n_ac,
            Line::Causal => l.n_c,
        }
    }

    /// Positions allowed on the line through `here` (each order at least 1).
    fn range(self, here: FirLayout, limit: usize) -> (usize, usize) {
        match self {
            Line::Anticausal => (1, limit.saturating_sub(here.n_c)),
            Line::Causal => (1, limit.saturating_sub(here.n_ac)),
            Line::Trade => (1, (here.n_ac + here.n_c).min(limit).saturating_sub(1)),
        }
    }

    /// The word for logs.
    pub fn word(self) -> &'static str {
        match self {
            Line::Anticausal => "n_ac",
            Line::Causal => "n_c",
            Line::Trade => "n_ac along n_ac + n_c held",
        }
    }
}

/// The lines open at `here`: orders the user did not list, and the trade
/// line when both are free and the answer lies within a tenth of the order
/// limit below it (where growing either order is nearly blocked, so a
/// structure a few taps along the trade is reached only by one-tap moves
/// that must each improve: corpus case 31 ended at 24/185 and 28/181, 0.23
/// nats apart, one tap below the limit 210).
fn lines(search: &Search, here: FirLayout) -> Vec<Line> {
    let free_ac = search.space().n_ac_given.is_none();
    let free_c = search.space().n_c_given.is_none();
    let limit = search.order_limit();
    let mut out = Vec::new();
    if free_ac && free_c && here.n_ac + here.n_c + (limit / 10).max(1) > limit {
        out.push(Line::Trade);
    }
    if free_ac {
        out.push(Line::Anticausal);
    }
    if free_c {
        out.push(Line::Causal);
    }
    out
}

/// Settle the orders of `best`: line searches until every open line is at a
/// local maximum of the refined evidence at the same structure, or the
/// evaluation budget. Returns the answer and one line per move made.
pub fn settle(search: &mut Search, mut best: Refinement) -> (Refinement, Vec<String>) {
    let mut log = Vec::new();
    if !search.space().expand {
        return (best, log);
    }
    // The structure map where it applies (the evidence, closed-form kernels):
    // the structure found from a map of the plane, not walked to.
    if let Some((found, map)) = super::map::map(search, &best) {
        let (a, b) = (search.templates()[best.candidate.template].layout, search.templates()[found.candidate.template].layout);
        if a != b {
            log.push(format!("structure map: ({}, {}) -> ({}, {}), {:+.3} nats", a.n_ac, a.n_c, b.n_ac, b.n_c, found.score - best.score));
        }
        if search.map().is_none_or(|m| m.profiled.values().map(|v| v.0).fold(f64::NEG_INFINITY, f64::max) <= found.score) {
            search.set_map(map);
        }
        return (found, log);
    }
    // The answer refined the way its neighbours will be, in the widest boxes.
    let here = search.templates()[best.candidate.template].layout;
    let ti = search.template_at(best.candidate.template, here);
    if let Some(r) = lbfgs_at(search, &[(ti, best.candidate.x.clone())]).pop() {
        search.count(r.evaluations);
        if r.score >= best.score {
            best = r;
        }
    }
    let mut confirmed: Vec<Line> = Vec::new();
    for _ in 0..12 {
        let here = search.templates()[best.candidate.template].layout;
        let Some(line) = lines(search, here).into_iter().find(|l| !confirmed.contains(l)) else { break };
        if search.exhausted() {
            log.push("order line search stopped by the evaluation budget (max_evaluations)".into());
            break;
        }
        let (t0, e0) = (Instant::now(), search.evaluations());
        let found = line_search(search, &best, line);
        let (t1, e1) = (Instant::now(), search.evaluations());
        // The trade line, and any line whose search moved, are checked by
        // L-BFGS; a single order that the search keeps is taken as kept.
        let kept = search.templates()[found.candidate.template].layout == here;
        let found = if line == Line::Trade || !kept { confirm(search, found, line) } else { found };
        if super::timing::enabled() {
            // Where the order search spends its time (one line per line searched).
            let l = search.templates()[found.candidate.template].layout;
            eprintln!(
                "  {:?}: search {:.2}s {} evals, confirm {:.2}s {} evals -> ({}, {}) {:.4}",
                line,
                (t1 - t0).as_secs_f64(),
                e1 - e0,
                t1.elapsed().as_secs_f64(),
                search.evaluations() - e1,
                l.n_ac,
                l.n_c,
                found.score
            );
        }
        let moved = search.templates()[found.candidate.template].layout;
        if moved != here && found.score > best.score + TOL {
            log.push(format!(
                "{}: ({}, {}) -> ({}, {}), {:+.3} nats",
                line.word(),
                here.n_ac,
                here.n_c,
                moved.n_ac,
                moved.n_c,
                found.score - best.score
            ));
            best = found;
            confirmed = vec![line];
        } else {
            if found.score > best.score {
                best = found;
            }
            confirmed.push(line);
        }
    }
    (best, log)
}

/// The best structure on `line` through `best`'s structure (a local maximum
/// of the refined evidence on the integers, or `best` itself).
fn line_search(search: &mut Search, best: &Refinement, line: Line) -> Refinement {
    let limit = search.order_limit();
    let here = search.templates()[best.candidate.template].layout;
    let (lo, hi) = line.range(here, limit);
    let k0 = line.position(here);
    // The starting metric of the refinements: the Hessian at `best`, reused along the line.
    if search.ensure_layout(search.templates()[best.candidate.template].layout).is_err() {
        return best.clone();
    }
    let t = &search.templates()[best.candidate.template];
    let free = free_coords(t, &best.candidate.x, &best.gradient);
    let h = hessian_on(
        search.backend(),
        search.bank(),
        search.templates(),
        best.candidate.template,
        &best.candidate.x,
        &free,
        search.objective(),
    );
    let Some(metric) = h.ok().and_then(|h| abs_inverse(&h)) else {
        return best.clone();
    };
    search.count(2 * free.len());
    let metric = LineMetric { metric, free };
    let mut f: BTreeMap<usize, Refinement> = BTreeMap::new();
    f.insert(k0, best.clone());
    let value = |f: &BTreeMap<usize, Refinement>, k: usize| f.get(&k).map_or(f64::NEG_INFINITY, |r| r.score);
    // The neighbours and a coarse scan of the whole line, at once: the
    // bracket is then around the line's best scanned structure, wherever the
    // search entered the line (a bracket grown from the start finds the
    // nearest local maximum, which depends on the path).
    let mut ks: Vec<usize> = [k0.checked_sub(1), Some(k0 + 1)].into_iter().flatten().filter(|&k| k >= lo && k <= hi).collect();
    for k in scan_positions(lo, hi) {
        if k != k0 && !ks.contains(&k) {
            ks.push(k);
        }
    }
    // One factor for the whole line (without the data to rebuild it, the
    // structures beyond the given statistics are left out by `evaluate`).
    let cover: Vec<FirLayout> = [lo, hi].iter().map(|&k| line.layout(here, k, limit)).collect();
    let _ = search.ensure_cover(&cover);
    evaluate(search, best, &metric, line, here, &ks, &mut f);
    let keys: Vec<usize> = f.keys().copied().collect();
    // The best position (ties: the one nearest the start), and its neighbours among those evaluated.
    let ib = (0..keys.len())
        .max_by(|&i, &j| value(&f, keys[i]).total_cmp(&value(&f, keys[j])).then(keys[j].abs_diff(k0).cmp(&keys[i].abs_diff(k0))))
        .unwrap_or(0);
    if keys.get(ib) == Some(&k0) && value(&f, k0) + TOL >= ks.iter().map(|&k| value(&f, k)).fold(f64::NEG_INFINITY, f64::max) {
        return f.remove(&k0).unwrap_or_else(|| best.clone());
    }
    let (mut a, mut b, mut c) = (keys[ib.saturating_sub(1)], keys[ib], keys[(ib + 1).min(keys.len() - 1)]);
    // Halve the bracket (a, b, c) with f(b) the largest, both sides at once.
    while (b - a > 1 || c - b > 1) && !search.exhausted() {
        ks.clear();
        if b - a > 1 {
            ks.push(a + (b - a) / 2);
        }
        if c - b > 1 {
            ks.push(b + (c - b).div_ceil(2));
        }
        evaluate(search, best, &metric, line, here, &ks, &mut f);
        let mut points: Vec<usize> = vec![a, b, c];
        points.extend(&ks);
        points.sort_unstable();
        points.dedup();
        let ib = (0..points.len()).max_by(|&i, &j| value(&f, points[i]).total_cmp(&value(&f, points[j])).then(j.cmp(&i))).unwrap_or(0);
        let nb = points[ib];
        let na = if ib > 0 { points[ib - 1] } else { nb };
        let nc = points.get(ib + 1).copied().unwrap_or(nb);
        if (na, nb, nc) == (a, b, c) {
            break;
        }
        (a, b, c) = (na, nb, nc);
    }
    f.remove(&b).unwrap_or_else(|| best.clone())
}

/// The line search's answer checked with L-BFGS refinements (the line
/// search's few quasi-Newton steps per structure stop at 1e-3 nats
/// predicted): the answer and its two neighbours on the line are refined
/// from the answer's point, and the search walks to a better
/// neighbour until none is better. Once the walk has a direction, each round
/// refines the next two positions that way at once (one per core), so a walk
/// over several structures takes half the rounds.
fn confirm(search: &mut Search, mut best: Refinement, line: Line) -> Refinement {
    let limit = search.order_limit();
    let mut visited: Vec<usize> = Vec::new();
    let mut first = true;
    let mut direction: Option<bool> = None;
    for _ in 0..16 {
        let here = search.templates()[best.candidate.template].layout;
        let (lo, hi) = line.range(here, limit);
        let k0 = line.position(here);
        visited.push(k0);
        let ahead = |n: usize, up: bool| if up { k0.checked_add(n) } else { k0.checked_sub(n) };
        let next = match direction {
            None => [k0.checked_sub(1), Some(k0 + 1)],
            Some(up) => [ahead(1, up), ahead(2, up)],
        };
        let mut ks: Vec<usize> = next.into_iter().flatten().filter(|&k| k >= lo && k <= hi && !visited.contains(&k)).collect();
        if first {
            ks.push(k0);
            first = false;
        }
        if ks.is_empty() || search.exhausted() {
            break;
        }
        let mut jobs = Vec::new();
        for &k in &ks {
            let layout = line.layout(here, k, limit);
            if search.ensure_layout(layout).is_ok() {
                jobs.push(search.template_at(best.candidate.template, layout));
            }
        }
        let x = best.candidate.x.clone();
        let jobs: Vec<(usize, Vec<f64>)> = jobs.iter().map(|&ti| (ti, x.clone())).collect();
        let mut done = lbfgs_at(search, &jobs);
        // A structure whose run stopped short of convergence, above
        // RECHECK_NATS below the answer, runs again from where it stopped (a
        // longer refinement, restarted once):
        // a structure is neither rejected nor taken on an unfinished
        // refinement (an unfinished better one would be walked away from, and
        // its own optimum never seen again).
        let again: Vec<(usize, Vec<f64>)> = done
            .iter()
            .filter(|r| r.score > best.score - RECHECK_NATS)
            .filter(|r| r.free_gradient_norm > CONVERGED * r.score.abs().max(1.0))
            .map(|r| (r.candidate.template, r.candidate.x.clone()))
            .collect();
        for more in lbfgs_long_at(search, &again) {
            // The one not left in `done` is kept here; `done` is kept below.
            if let Some(r) = done.iter_mut().find(|r| r.candidate.template == more.candidate.template) {
                if more.score > r.score {
                    search.keep(r);
                    *r = more;
                } else {
                    search.keep(&more);
                }
            }
        }
        if super::timing::enabled() {
            for r in &done {
                let l = search.templates()[r.candidate.template].layout;
                eprintln!("    confirm ({}, {}) {:.4} evals {} from {:.4}", l.n_ac, l.n_c, r.score, r.evaluations, best.score);
            }
        }
        let before = best.score;
        for r in &done {
            visited.push(line.position(search.templates()[r.candidate.template].layout));
        }
        let mut moved = false;
        for r in done {
            search.keep(&r);
            if r.score > best.score + TOL {
                moved |= search.templates()[r.candidate.template].layout != here;
                best = r;
            }
        }
        if !moved && best.score <= before + TOL {
            break;
        }
        if moved {
            direction = Some(line.position(search.templates()[best.candidate.template].layout) > k0);
        } else {
            // The answer itself improved: its neighbours are checked again from there.
            visited.clear();
            visited.push(k0);
            direction = None;
        }
    }
    best
}

/// Refine the structures at positions `ks` of `line` (in parallel) by
/// quasi-Newton steps, each from the optimum of the nearest position refined so far and
/// from the line's start; the better goes into `f`, both into the search's ranking.
fn evaluate(
    search: &mut Search,
    best: &Refinement,
    metric: &LineMetric,
    line: Line,
    here: FirLayout,
    ks: &[usize],
    f: &mut BTreeMap<usize, Refinement>,
) {
    let limit = search.order_limit();
    let mut jobs = Vec::new();
    for &k in ks.iter().filter(|k| !f.contains_key(k)) {
        let layout = line.layout(here, k, limit);
        if search.ensure_layout(layout).is_err() {
            continue;
        }
        let ti = search.template_at(best.candidate.template, layout);
        // From the nearest structure's optimum and from the line's start: the
        // optimum can change basin between structures.
        let near = f.keys().copied().min_by_key(|&j| (j.abs_diff(k), j)).and_then(|j| f.get(&j));
        let x = near.map_or_else(|| best.candidate.x.clone(), |r| r.candidate.x.clone());
        if distinct(&x, &best.candidate.x) {
            jobs.push((k, ti, best.candidate.x.clone()));
        }
        jobs.push((k, ti, x));
    }
    let done: Vec<(usize, Option<Refinement>)> = super::batch::refine_all(
        search.backend(),
        search.bank(),
        search.templates(),
        search.objective(),
        &jobs,
        |j| j.1,
        |(_, ti, x), point| {
            let t = &search.templates()[*ti];
            let start = super::candidate::Candidate { template: *ti, x: t.clamp(x), stage: Stage::Pushed };
            quasi_newton(point, search.templates(), &start, &metric.metric, &metric.free, STEPS_PER_STRUCTURE, Stage::Pushed)
        },
    )
    .into_iter()
    .zip(&jobs)
    .map(|(r, j)| (j.0, r))
    .collect();
    for (k, r) in done {
        if let Some(r) = r {
            search.keep(&r);
            if f.get(&k).is_none_or(|o| r.score > o.score) {
                f.insert(k, r);
            }
        }
    }
}

/// One L-BFGS run of [`LINE_ITERATIONS`] iterations per job `(template, x)`
/// (`x` clamped into the template's box), all at once through the search's
/// backend ([`super::batch::refine_all`]); the runs that gave a result.
fn lbfgs_at(search: &mut Search, jobs: &[(usize, Vec<f64>)]) -> Vec<Refinement> {
    lbfgs_runs_at(search, jobs, search.space().iterations.min(LINE_ITERATIONS), 1)
}

/// The space's iterations and two runs (the second from where the first
/// stopped): the re-run of an unfinished refinement.
fn lbfgs_long_at(search: &mut Search, jobs: &[(usize, Vec<f64>)]) -> Vec<Refinement> {
    lbfgs_runs_at(search, jobs, search.space().iterations, 2)
}

/// At most `runs` L-BFGS runs of `iterations` iterations per job, as [`lbfgs_at`].
fn lbfgs_runs_at(search: &mut Search, jobs: &[(usize, Vec<f64>)], iterations: u64, runs: usize) -> Vec<Refinement> {
    search.ready_jobs(jobs);
    let search: &Search = search;
    super::batch::refine_all(
        search.backend(),
        search.bank(),
        search.templates(),
        search.objective(),
        jobs,
        |j| j.0,
        |(ti, x), point| {
            let start = super::candidate::Candidate { template: *ti, x: search.templates()[*ti].clamp(x), stage: Stage::Pushed };
            refine_runs_with(point, search.templates(), &start, iterations, runs, Stage::Pushed)
        },
    )
    .into_iter()
    .flatten()
    .collect()
}

/// The answer refined at its structure from the best distinct optima of its
/// kernel found anywhere in the search (other structures, other starts): the
/// best of the basins, whatever path led here.
pub fn basin_check(search: &mut Search, best: Refinement) -> Refinement {
    let t = search.templates()[best.candidate.template].clone();
    let names: Vec<&str> = t.params.iter().map(|p| p.name.as_str()).collect();
    let mut seen: Vec<Vec<f64>> = vec![best.candidate.x.clone()];
    let mut starts = Vec::new();
    let mut pool: Vec<&super::evaluate::Ranked> = search
        .ranked()
        .iter()
        .filter(|r| r.candidate.stage != Stage::Grid && r.outcome.is_ok())
        .filter(|r| {
            let u = &search.templates()[r.candidate.template];
            u.kernel.label() == t.kernel.label() && u.params.iter().map(|p| p.name.as_str()).eq(names.iter().copied())
        })
        .collect();
    pool.sort_by(|a, b| {
        let v = |r: &super::evaluate::Ranked| r.outcome.as_ref().map_or(f64::NEG_INFINITY, |e| e.score);
        v(b).total_cmp(&v(a))
    });
    for r in pool {
        if starts.len() >= BASIN_STARTS {
            break;
        }
        if seen.iter().all(|s| distinct(s, &r.candidate.x)) {
            seen.push(r.candidate.x.clone());
            starts.push(t.clamp(&r.candidate.x));
        }
    }
    let ti = best.candidate.template;
    let jobs: Vec<(usize, Vec<f64>)> = starts.into_iter().map(|x| (ti, x)).collect();
    let found = lbfgs_at(search, &jobs);
    let mut best = best;
    for r in found {
        search.keep(&r);
        if r.score > best.score + TOL {
            best = r;
        }
    }
    best
}
