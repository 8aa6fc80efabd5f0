//! The structure map: the FIR structure is found from a map of the whole
//! `(n_ac, n_c)` plane, not walked to along lines.
//!
//! 1. **Screen.** At the hyperparameters of each basin (the answer so far
//!    and the best refined optimum of every other closed-form kernel), the
//!    exact evidence of every structure on a lattice of lines through the
//!    plane ([`crate::evidence::screen`]: each line from one factor grown a
//!    tap at a time): causal lines at the held `n_ac` of [`held_orders`],
//!    anti-causal lines at the held `n_c` of the same set, each up to the
//!    order limit, and both lines through the basin's own structure.
//! 2. **Profile.** The best screened structures within [`MARGIN`] nats of
//!    each basin's best (at most [`CANDIDATES`] per basin, spread apart) are
//!    refined by L-BFGS from the basin's optimum: the evidence maximised over
//!    the hyperparameters at each of them.
//! 3. **Continue.** The best profiled structure's neighbours (one and two
//!    taps on each side, and along the order limit) are profiled from it,
//!    and the full lines through it are screened again at its own
//!    hyperparameters; every structure there within the margin is profiled,
//!    until the best profiled structure has no unprofiled neighbour and no
//!    unprofiled structure of its lines screens within the margin.
//!
//! The answer is the best profiled structure, so it does not depend on the
//! path that led to the first basin.
use super::candidate::Stage;
use super::refine::Refinement;
use super::state::Search;
use crate::evidence::screen::{screen_line, Grow, ScreenLine, SidePrecision};
use crate::evidence::Statistics;
use crate::kernel::FirLayout;
use std::collections::BTreeMap;

/// A structure is profiled where its screened evidence (at some basin's
/// hyperparameters) is within this many nats of that basin's best screened value.
pub const MARGIN: f64 = 6.0;
/// Screened structures profiled per basin at most (the best, spread apart).
pub const CANDIDATES: usize = 8;
/// Two candidates of one basin are at least this far apart (Chebyshev distance in taps).
const SPREAD: usize = 2;
/// Basins screened: the answer's and the best optimum of each other kernel within this many nats.
const BASIN_NATS: f64 = 20.0;
/// Other distinct optima of the answer's kernel screened as basins, at most.
const SAME_BASINS: usize = 3;
/// Rounds of continuation at most.
const ROUNDS: usize = 12;
/// An improvement (nats) that moves the answer.
const TOL: f64 = 1e-4;
/// Structures refined to convergence at the end, at most.
const FINAL: usize = 4;
/// Distinct optima per kernel in the pool of starts of the final rounds.
const POOL: usize = 6;
/// Pooled rounds at most.
const POOL_ROUNDS: usize = 3;
/// Design points drawn at each of them for a fresh start.
const FINAL_POINTS: usize = 48;
/// ... and at the best of them,
const LEAD_POINTS: usize = 192;
/// The seed of those points: the same for every run's seed, so that the
/// final starts do not depend on it.
const LEAD_DESIGN_SEED: u64 = 0x6d61_7073;
/// ... whose best distinct points are its fresh starts.
const LEAD_STARTS: usize = 3;
/// ... within this many nats of the best.
const FINAL_NATS: f64 = 3.0;
/// L-BFGS iterations of a profile refinement.
const PROFILE_ITERATIONS: u64 = 30;

/// What the map saw: for the figure and `best.json`.
#[derive(Debug, Clone, Default)]
pub struct StructureMap {
    /// The best screened evidence of each screened structure over the basins.
    pub screened: BTreeMap<(usize, usize), f64>,
    /// The profiled (refined) evidence of each profiled structure, best family.
    pub profiled: BTreeMap<(usize, usize), (f64, String)>,
    /// The answer's structure.
    pub answer: Option<(usize, usize)>,
    /// Lines screened.
    pub lines: usize,
}

/// The held orders of the lattice's lines below `limit`: every order up to
/// 8, then steps of about 30 %, and the limit itself.
pub fn held_orders(limit: usize) -> Vec<usize> {
    let mut out: Vec<usize> = (1..=8.min(limit)).collect();
    let mut k = 8.0f64;
    while (k as usize) < limit {
        k *= 1.3;
        out.push((k.round() as usize).min(limit));
    }
    out.dedup();
    out
}

/// Whether the map applies: asked for (`structure = "map"`), the evidence, both orders free and growing, and
/// a kernel whose prior has a closed-form precision.
pub fn applies(search: &Search, best: &Refinement) -> bool {
    search.space().structure == super::space::StructureSearch::Map && screenable(search, best) && search.source().is_some()
}

/// Whether the structure plane can be screened from `best`: the evidence,
/// both orders free and growing, and a kernel whose prior has a closed-form
/// precision (the map's and the plane screen's condition, [`super::plane`]).
pub(crate) fn screenable(search: &Search, best: &Refinement) -> bool {
    search.space().expand
        && search.space().n_ac_given.is_none()
        && search.space().n_c_given.is_none()
        && search.objective().noise().is_some()
        && SidePrecision::supports(&search.templates()[best.candidate.template].kernel)
}

/// The statistics covering the whole plane up to the order limit (built once).
pub(crate) fn plane_statistics<'s>(search: &'s mut Search) -> Option<&'s Statistics> {
    let l = search.order_limit();
    let need = FirLayout { n_ac: l, n_c: l };
    search.ensure_cover(&[need]).ok()?;
    let covers = |s: &Statistics| s.basis.fir.is_some_and(|f| f.n_ac >= l && f.n_c >= l);
    if covers(search.stats()) {
        return Some(search.stats());
    }
    search.larger().filter(|s| covers(s))
}

/// `v` into `out` at `k` where it is larger than what is there.
fn merge_max(out: &mut BTreeMap<(usize, usize), f64>, k: (usize, usize), v: f64) {
    let e = out.entry(k).or_insert(f64::NEG_INFINITY);
    *e = e.max(v);
}

/// `r` into `found` at its structure where it is better than what is there.
fn keep_better(search: &Search, found: &mut BTreeMap<(usize, usize), Refinement>, r: &Refinement) {
    let l = search.templates()[r.candidate.template].layout;
    let key = (l.n_ac, l.n_c);
    if found.get(&key).is_none_or(|o| r.score > o.score) {
        found.insert(key, r.clone());
    }
}

/// The screen of one line at `r`'s hyperparameters into `out` (the best value per structure).
pub(crate) fn screen(search: &Search, stats: &Statistics, r: &Refinement, line: ScreenLine, out: &mut BTreeMap<(usize, usize), f64>) {
    let ratio = search.templates()[r.candidate.template].ratio_config(&r.candidate.x);
    if let Ok(values) = screen_line(stats, &ratio, line) {
        for (k, lp) in values {
            let l = line.layout(k);
            // Each order at least 1, as the order line searches keep them.
            if l.n_ac == 0 || l.n_c == 0 {
                continue;
            }
            merge_max(out, (l.n_ac, l.n_c), lp);
        }
    }
}

/// The lines of the lattice and the two through `here`, each up to the limit.
fn lattice(limit: usize, here: FirLayout) -> Vec<ScreenLine> {
    let mut held = held_orders(limit);
    let mut lines = Vec::new();
    for (grow, h0) in [(Grow::Causal, here.n_ac), (Grow::Anticausal, here.n_c)] {
        held.push(h0);
        let mut hs = held.clone();
        hs.sort_unstable();
        hs.dedup();
        for h in hs {
            if h < limit && !(grow == Grow::Anticausal && h + 1 > limit) {
                lines.push(ScreenLine { grow, held: h, max: limit - h });
            }
        }
        held.pop();
    }
    lines
}

/// The best screened structures of one basin's screen: within [`MARGIN`] of
/// its best, at most [`CANDIDATES`], at least [`SPREAD`] taps apart.
pub(crate) fn candidates(screened: &BTreeMap<(usize, usize), f64>) -> Vec<(usize, usize)> {
    spread_candidates(screened, CANDIDATES, SPREAD)
}

/// The best screened structures within [`MARGIN`] of the best, at most
/// `most`, more than `spread` taps apart (Chebyshev distance), best first.
pub(crate) fn spread_candidates(screened: &BTreeMap<(usize, usize), f64>, most: usize, spread: usize) -> Vec<(usize, usize)> {
    let mut all: Vec<((usize, usize), f64)> = screened.iter().map(|(&k, &v)| (k, v)).collect();
    all.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let Some(&(_, top)) = all.first() else { return vec![] };
    let mut out: Vec<(usize, usize)> = Vec::new();
    for (s, v) in all {
        if v < top - MARGIN || out.len() >= most {
            break;
        }
        if out.iter().all(|o| o.0.abs_diff(s.0).max(o.1.abs_diff(s.1)) > spread) {
            out.push(s);
        }
    }
    out
}

/// The coarse profile of the plane: structures along the order limit at
/// `n_ac` = 1, 1/8, 1/4, 1/2, 3/4 and 7/8 of it and `limit - 1`, and the
/// centre of the triangle `(limit / 4, limit / 4)`.
pub fn coarse(limit: usize) -> Vec<(usize, usize)> {
    if limit < 4 {
        return vec![];
    }
    let mut out: Vec<(usize, usize)> = [1, limit / 8, limit / 4, limit / 2, 3 * limit / 4, 7 * limit / 8, limit - 1]
        .iter()
        .map(|&a| (a.max(1), limit - a.max(1)))
        .collect();
    out.push((limit / 4, limit / 4));
    out.sort_unstable();
    out.dedup();
    out
}

/// Profile `structures` from the basin `from` (and from the nearest profiled
/// optimum of the same kernel): the best refinement per structure.
pub(crate) fn profile(
    search: &mut Search,
    from: &Refinement,
    structures: &[(usize, usize)],
    found: &mut BTreeMap<(usize, usize), Refinement>,
) {
    let kernel = search.templates()[from.candidate.template].kernel.label();
    let mut jobs = Vec::new();
    for &(a, c) in structures {
        let layout = FirLayout { n_ac: a, n_c: c };
        if search.ensure_layout(layout).is_err() {
            continue;
        }
        let ti = search.template_at(from.candidate.template, layout);
        jobs.push((ti, from.candidate.x.clone()));
        let near = found
            .iter()
            .filter(|(_, r)| search.templates()[r.candidate.template].kernel.label() == kernel)
            .min_by_key(|(s, _)| (s.0.abs_diff(a) + s.1.abs_diff(c), **s))
            .map(|(_, r)| r.candidate.x.clone());
        if let Some(x) = near.filter(|x| super::state::distinct(x, &from.candidate.x)) {
            jobs.push((ti, x));
        }
    }
    for r in search.refine_jobs_runs(&jobs, Stage::Pushed, search.space().iterations.min(PROFILE_ITERATIONS), 1) {
        keep_better(search, found, &r);
    }
}

/// The neighbours of `s` within two taps along each order, and along the
/// order limit (each order at least 1, within the limit).
fn neighbours(s: (usize, usize), limit: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for d in [-2i64, -1, 1, 2] {
        for (a, c) in [(s.0 as i64 + d, s.1 as i64), (s.0 as i64, s.1 as i64 + d), (s.0 as i64 + d, s.1 as i64 - d)] {
            if a >= 1 && c >= 1 && (a + c) as usize <= limit {
                out.push((a as usize, c as usize));
            }
        }
    }
    out
}

/// The best profiled refinement.
pub(crate) fn best_of(found: &BTreeMap<(usize, usize), Refinement>) -> Option<&Refinement> {
    found.values().max_by(|a, b| a.score.total_cmp(&b.score))
}

/// Map the structure plane from `best` and the other basins (see the module
/// documentation); the best profiled refinement and the map. `None` where
/// the map does not apply ([`applies`]) or the plane's statistics cannot be built.
pub fn map(search: &mut Search, best: &Refinement) -> Option<(Refinement, StructureMap)> {
    if !applies(search, best) {
        return None;
    }
    let limit = search.order_limit();
    let stats = plane_statistics(search)?.clone();
    // The basins: the answer, then the best optimum of every other closed-form kernel.
    let mut basins: Vec<Refinement> = vec![best.clone()];
    let mut by_kernel: BTreeMap<String, Refinement> = BTreeMap::new();
    let mut same: Vec<Refinement> = Vec::new();
    for r in search.ranked().iter().filter(|r| r.candidate.stage != Stage::Grid) {
        let Ok(e) = &r.outcome else { continue };
        let t = &search.templates()[r.candidate.template];
        if !SidePrecision::supports(&t.kernel) || e.score < best.score - BASIN_NATS || e.gradient.is_none() {
            continue;
        }
        let label = t.kernel.label();
        let rf = || Refinement {
            candidate: r.candidate.clone(),
            score: e.score,
            gamma: e.gamma,
            gradient: e.gradient.clone().unwrap_or_default(),
            ..best.clone()
        };
        if label == search.templates()[best.candidate.template].kernel.label() {
            // The answer's kernel: its other distinct optima (other basins of the hyperparameters).
            same.push(rf());
            continue;
        }
        if by_kernel.get(&label).is_none_or(|o| e.score > o.score) {
            by_kernel.insert(label, rf());
        }
    }
    same.sort_by(|a, b| b.score.total_cmp(&a.score));
    for r in same {
        let n = basins.len();
        if n > SAME_BASINS {
            break;
        }
        if basins.iter().all(|b| super::state::distinct(&b.candidate.x, &r.candidate.x)) {
            basins.push(r);
        }
    }
    basins.extend(by_kernel.into_values());
    let mut map = StructureMap::default();
    let mut found: BTreeMap<(usize, usize), Refinement> = BTreeMap::new();
    for b in &basins {
        let here = search.templates()[b.candidate.template].layout;
        let lines = lattice(limit, here);
        map.lines += lines.len();
        let mut screened = BTreeMap::new();
        let values: Vec<BTreeMap<(usize, usize), f64>> = {
            use rayon::prelude::*;
            let s: &Search = search;
            lines
                .par_iter()
                .map(|&line| {
                    let mut m = BTreeMap::new();
                    screen(s, &stats, b, line, &mut m);
                    m
                })
                .collect()
        };
        for (k, v) in values.into_iter().flatten() {
            merge_max(&mut screened, k, v);
        }
        for (&k, &v) in &screened {
            merge_max(&mut map.screened, k, v);
        }
        let mut cands = candidates(&screened);
        // A coarse profile of the plane as well, from the first basin: the
        // screen at one basin's hyperparameters is blind to structures whose
        // optimum lies in another basin of the hyperparameters.
        if std::ptr::eq(b, &basins[0]) {
            for s in coarse(limit) {
                if !cands.contains(&s) {
                    cands.push(s);
                }
            }
        }
        let own = (here.n_ac, here.n_c);
        if !cands.contains(&own) {
            cands.push(own);
        }
        keep_better(search, &mut found, b);
        profile(search, b, &cands, &mut found);
        search.trace(&format!("structure map: basin {} screened {} structures, profiled {}", b.score, screened.len(), cands.len()));
    }
    // Continuation from the best profiled structure.
    let mut checked: Vec<(usize, usize)> = Vec::new();
    for _ in 0..ROUNDS {
        if search.exhausted() {
            break;
        }
        let top = best_of(&found)?.clone();
        let l = search.templates()[top.candidate.template].layout;
        let s = (l.n_ac, l.n_c);
        let mut todo: Vec<(usize, usize)> = neighbours(s, limit).into_iter().filter(|n| !found.contains_key(n)).collect();
        if !checked.contains(&s) {
            checked.push(s);
            // The full lines through the answer at its own hyperparameters.
            let mut screened = BTreeMap::new();
            for line in [
                ScreenLine { grow: Grow::Causal, held: s.0, max: limit - s.0 },
                ScreenLine { grow: Grow::Anticausal, held: s.1, max: limit - s.1 },
            ] {
                screen(search, &stats, &top, line, &mut screened);
                map.lines += 1;
            }
            for (&k, &v) in &screened {
                merge_max(&mut map.screened, k, v);
            }
            // The best of the lines within the margin, spread apart (a flat
            // line would otherwise send every structure on it to a profile).
            for k in candidates(&screened) {
                if !found.contains_key(&k) && !todo.contains(&k) {
                    todo.push(k);
                }
            }
        }
        if todo.is_empty() {
            break;
        }
        todo.sort_unstable();
        let before = top.score;
        profile(search, &top, &todo, &mut found);
        let after = best_of(&found).map_or(before, |r| r.score);
        if after <= before + TOL && neighbours(s, limit).iter().all(|n| found.contains_key(n)) {
            break;
        }
    }
    pooled(search, &mut found, limit);
    for (k, r) in &found {
        let fam = search.templates()[r.candidate.template].kernel.label();
        map.profiled.insert(*k, (r.score, fam));
    }
    let answer = best_of(&found)?.clone();
    let answer = if answer.score > best.score { answer } else { best.clone() };
    let l = search.templates()[answer.candidate.template].layout;
    map.answer = Some((l.n_ac, l.n_c));
    Some((answer, map))
}

/// The pooled rounds that end the map: the best [`FINAL`] structures within
/// [`FINAL_NATS`] of the best are refined to convergence (the space's
/// iterations, restarted once) from every distinct optimum of their kernel
/// found anywhere in the map (the pool of basins), from their own, and from
/// the best of [`FINAL_POINTS`] fresh design points there; where the best
/// structure changed or improved, its neighbours are profiled from it and
/// the round repeats (at most [`POOL_ROUNDS`]). A short profile can stop in
/// a lower basin of the hyperparameters, and the basin a seed's design found
/// first would otherwise decide which.
fn pooled(search: &mut Search, found: &mut BTreeMap<(usize, usize), Refinement>, limit: usize) {
    for _ in 0..POOL_ROUNDS {
        let Some(lead) = best_of(found).cloned() else { return };
        if search.exhausted() {
            return;
        }
        let mut ranked: Vec<&Refinement> = found.values().collect();
        ranked.sort_by(|a, b| b.score.total_cmp(&a.score));
        // The pool: distinct optima per kernel, best first.
        let mut pool: Vec<(String, Vec<f64>)> = Vec::new();
        for r in &ranked {
            let k = search.templates()[r.candidate.template].kernel.label();
            if pool.iter().filter(|(pk, _)| *pk == k).count() < POOL
                && pool.iter().all(|(pk, x)| *pk != k || super::state::distinct(x, &r.candidate.x))
            {
                pool.push((k, r.candidate.x.clone()));
            }
        }
        let top: Vec<Refinement> = ranked.iter().take(FINAL).filter(|r| r.score >= lead.score - FINAL_NATS).map(|r| (*r).clone()).collect();
        let mut jobs = Vec::new();
        for (i, r) in top.iter().enumerate() {
            let ti = r.candidate.template;
            let k = search.templates()[ti].kernel.label();
            // More fresh points at the best structure than at the others.
            if i == 0 {
                jobs.push((ti, r.candidate.x.clone()));
                let seed = super::design::design_seed(LEAD_DESIGN_SEED, &search.templates()[ti]);
                for x in search.best_design_points(ti, LEAD_POINTS, seed, LEAD_STARTS) {
                    jobs.push((ti, x));
                }
            } else {
                for x in search.move_starts(ti, &r.candidate.x, FINAL_POINTS) {
                    jobs.push((ti, x));
                }
            }
            for (_, x) in pool.iter().filter(|(pk, x)| *pk == k && super::state::distinct(x, &r.candidate.x)) {
                jobs.push((ti, x.clone()));
            }
        }
        for r in search.refine_jobs_long(&jobs, Stage::Pushed) {
            keep_better(search, found, &r);
        }
        let Some(now) = best_of(found).cloned() else { return };
        let moved = search.templates()[now.candidate.template].layout != search.templates()[lead.candidate.template].layout;
        if !moved && now.score <= lead.score + TOL {
            return;
        }
        // The new best's neighbours, profiled from it.
        let l = search.templates()[now.candidate.template].layout;
        let todo: Vec<(usize, usize)> = neighbours((l.n_ac, l.n_c), limit).into_iter().filter(|n| !found.contains_key(n)).collect();
        profile(search, &now, &todo, found);
    }
}
