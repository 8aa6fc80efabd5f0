//! The answer's structural neighbourhood refined from starts that do not
//! depend on the path: at the answer's structure and at each neighbour (one
//! tap more or less of either order, and one traded for the other), the best
//! distinct points of a quasi-random design whose seed is a function of the
//! family and the structure only, and the answer's own point, each refined
//! by L-BFGS. Where a neighbour ends higher the walk moves there and its
//! neighbourhood is refined in turn, until the walk's answer has its whole
//! neighbourhood refined (or the budget ends). After a move, probes further
//! along the same direction (2, 4, 8, ... steps, each refined from the
//! answer's point) let a long climb take few rounds; where the structures are
//! small enough for the lattice, probes 2, 3 and 8 taps away in every direction
//! step over maxima one tap wide, and where the leading walk would end,
//! every structure within a few taps of it is refined from its point
//! ([`box_jobs`]). Of structures within 0.01 nats of the best the smallest
//! is the answer ([`choose`]).
//!
//! Several walks can start from several structures ([`settle_from`]: the
//! answer and the best points of the lattice, [`super::lattice`]); they
//! share what each refined, and the answer is the best of their ends.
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
use std::collections::{BTreeMap, BTreeSet};

/// Design points drawn at each structure of the neighbourhood.
pub const POINTS: usize = 48;
/// Of which the best distinct ones start a refinement.
pub const STARTS: usize = 2;
/// Rounds of one walk at most (a safety net: a walk ends when its answer's
/// neighbourhood is refined, and the probes make a long climb short).
const ROUNDS: usize = 40;
/// Probes along the direction of the last move: this many steps at most,
/// doubling from 2.
const PROBE_STEPS: i64 = 64;

/// The seed of the design at `layout` for `family`: FNV-1a over the kernel's
/// stable identity ([`crate::kernel::KernelSpec::stable_id`]) and the two orders (not the run's seed, nor the template's origin,
/// which records the path).
pub fn seed(family: &str, layout: FirLayout) -> u64 {
    crate::text::fnv1a(format!("neighbourhood|{family}|{}|{}", layout.n_ac, layout.n_c).bytes())
}

/// Where a walk would end with the best answer so far (with
/// [`Refined::wide`]), every structure within `R` taps of it in both orders
/// is refined from its point: `R` the largest up to this whose box costs at
/// most [`BOX_COST`] ...
const BOX: i64 = 8;
/// ... (the box's `(2 R + 1)^2` structures times `p^3` at the answer's `p`).
const BOX_COST: f64 = 4.0e8;

/// The box's radius at structure size `p` ([`BOX`], [`BOX_COST`]; at least 1).
pub fn box_radius(p: usize) -> i64 {
    let p3 = (p as f64).powi(3);
    (1..=BOX).rev().find(|&r| ((2 * r + 1) as f64).powi(2) * p3 <= BOX_COST).unwrap_or(1)
}
/// Longer steps probed in every direction each round (from the answer's
/// point), where [`Refined::wide`] is set: 2 keeps both orders' parity,
/// which a correlation at `-1` makes matter (see [`super::lattice::spacing`]:
/// there a one-tap step loses hundreds of nats and a walk of one-tap steps
/// cannot move).
const WIDE_STEPS: [i64; 3] = [2, 3, 8];

/// The unit steps of the neighbourhood: either free order up or down, and one tap traded.
fn directions(free_ac: bool, free_c: bool) -> Vec<(i64, i64)> {
    let mut steps: Vec<(i64, i64)> = Vec::new();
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
}

/// Whether `(a, c)` is a structure the space allows (orders at least 1, sum within `limit`).
fn allowed(a: i64, c: i64, limit: usize) -> bool {
    a >= 1 && c >= 1 && (a + c) as usize <= limit
}

/// `here` and its neighbours that the space lets the search try: each free
/// order one tap up or down, and one tap traded between them (orders at
/// least 1, their sum within `limit`).
pub fn neighbourhood(here: FirLayout, limit: usize, free_ac: bool, free_c: bool) -> Vec<FirLayout> {
    let (a, c) = (here.n_ac as i64, here.n_c as i64);
    std::iter::once((0, 0))
        .chain(directions(free_ac, free_c))
        .map(|(da, dc)| (a + da, c + dc))
        .filter(|&(a, c)| allowed(a, c, limit))
        .map(|(a, c)| FirLayout { n_ac: a as usize, n_c: c as usize })
        .collect()
}

/// The answer among refined structures: the smallest (`n_ac + n_c`, then
/// the smaller `n_ac`) within [`super::stopping::HIT_NATS`] of the best score.
/// On a flat ridge of the structure (corpus case 39: DC 4/187 and 4/188 at
/// 1e-4 nats apart; case 27: 223/69 and 225/67 at 1e-3) the best score
/// alone would name whichever a run's last refinement favoured.
fn choose(refined: &BTreeMap<(usize, usize), Refinement>) -> Option<&Refinement> {
    let top = refined.values().map(|r| r.score).fold(f64::NEG_INFINITY, f64::max);
    refined
        .iter()
        .filter(|(_, r)| r.score >= top - super::stopping::HIT_NATS)
        .min_by(|(a, _), (b, _)| (a.0 + a.1).cmp(&(b.0 + b.1)).then(a.cmp(b)))
        .map(|(_, r)| r)
}

/// What the walks have refined: the best refinement per structure, and the
/// structures whose fixed design starts have been refined.
#[derive(Default)]
pub struct Refined {
    /// The best refinement at each structure `(n_ac, n_c)`.
    pub best: BTreeMap<(usize, usize), Refinement>,
    /// Structures refined from their fixed design starts.
    pub designed: BTreeSet<(usize, usize)>,
    /// Whether the walks probe [`WIDE_STEPS`] away (where the structures are
    /// small enough for the lattice, [`super::lattice::COST`]).
    pub wide: bool,
    /// Answers whose box has been refined.
    pub boxed: BTreeSet<(usize, usize)>,
}

impl Refined {
    /// Record `r` at structure `k` where it is the best there.
    pub fn offer(&mut self, k: (usize, usize), r: Refinement) {
        if self.best.get(&k).is_none_or(|o| r.score > o.score) {
            self.best.insert(k, r);
        }
    }
}

fn key(search: &Search, r: &Refinement) -> (usize, usize) {
    let l = search.templates()[r.candidate.template].layout;
    (l.n_ac, l.n_c)
}

/// The starts at `layout` for a walk standing at `answer`: the best `design`
/// distinct points of the fixed design there, and (with `with_point`) the
/// answer's own point clamped into it where `layout` is another structure.
pub fn starts_at(search: &mut Search, answer: &Refinement, layout: FirLayout, design: usize, with_point: bool) -> Vec<(usize, Vec<f64>)> {
    if search.ensure_layout(layout).is_err() {
        return vec![];
    }
    let family = search.templates()[answer.candidate.template].kernel.stable_id();
    let ti = search.template_at(answer.candidate.template, layout);
    let x0 = search.templates()[ti].clamp(&answer.candidate.x);
    let here = search.templates()[answer.candidate.template].layout;
    let mut starts = if design > 0 { search.best_design_points(ti, POINTS, seed(&family, layout), design) } else { vec![] };
    if with_point && layout != here && starts.iter().all(|s| super::state::distinct(s, &x0)) {
        starts.push(x0);
    }
    starts.into_iter().map(|x| (ti, x)).collect()
}

/// Every structure within [`box_radius`] taps of `answer`'s in both (free)
/// orders, from `answer`'s point: also where another start refined it,
/// since from this point it can end in another basin of the hyperparameters
/// (corpus case 8: DC 22/23 refined from 20/23's optimum ends 0.1 nats above
/// what a walk from elsewhere had found there).
fn box_jobs(search: &mut Search, answer: &Refinement, limit: usize, free_ac: bool, free_c: bool) -> Vec<(usize, Vec<f64>)> {
    let here = search.templates()[answer.candidate.template].layout;
    let r = box_radius(here.n_ac + here.n_c);
    let mut jobs = Vec::new();
    for da in -r..=r {
        for dc in -r..=r {
            let (a, c) = (here.n_ac as i64 + da, here.n_c as i64 + dc);
            let free = (da == 0 || free_ac) && (dc == 0 || free_c);
            if free && (da, dc) != (0, 0) && allowed(a, c, limit) {
                jobs.extend(starts_at(search, answer, FirLayout { n_ac: a as usize, n_c: c as usize }, 0, true));
            }
        }
    }
    jobs
}

/// One walk from `start` (see the module documentation); its answer.
fn walk(search: &mut Search, start: Refinement, refined: &mut Refined) -> Refinement {
    let free_ac = search.space().n_ac_given.is_none();
    let free_c = search.space().n_c_given.is_none();
    let limit = search.order_limit();
    let mut local: BTreeMap<(usize, usize), Refinement> = BTreeMap::new();
    let k0 = key(search, &start);
    local.insert(k0, start.clone());
    refined.offer(k0, start.clone());
    let mut probed: BTreeSet<(usize, usize)> = BTreeSet::new();
    let mut last: Option<FirLayout> = None;
    for _ in 0..ROUNDS {
        if search.exhausted() {
            break;
        }
        let Some(answer) = choose(&local).cloned() else { break };
        let here = search.templates()[answer.candidate.template].layout;
        let mut jobs: Vec<(usize, Vec<f64>)> = Vec::new();
        for layout in neighbourhood(here, limit, free_ac, free_c) {
            let k = (layout.n_ac, layout.n_c);
            if refined.designed.contains(&k) {
                // Refined by another walk or an earlier round: take its result.
                if let Some(r) = refined.best.get(&k) {
                    if local.get(&k).is_none_or(|o| r.score > o.score) {
                        local.insert(k, r.clone());
                    }
                }
                continue;
            }
            refined.designed.insert(k);
            jobs.extend(starts_at(search, &answer, layout, STARTS, true));
        }
        // Longer steps in every direction of the neighbourhood, from the
        // answer's point: a walk steps over a maximum one tap wide.
        for (da, dc) in directions(free_ac, free_c).into_iter().filter(|_| refined.wide) {
            for k in WIDE_STEPS {
                let (a, c) = (here.n_ac as i64 + k * da, here.n_c as i64 + k * dc);
                let key = (a.max(0) as usize, c.max(0) as usize);
                if allowed(a, c, limit) && !refined.best.contains_key(&key) && probed.insert(key) {
                    jobs.extend(starts_at(search, &answer, FirLayout { n_ac: key.0, n_c: key.1 }, 0, true));
                }
            }
        }
        // Probes along the last move's direction, from the answer's point.
        if let Some(prev) = last.filter(|p| *p != here) {
            let (da, dc) = (here.n_ac as i64 - prev.n_ac as i64, here.n_c as i64 - prev.n_c as i64);
            let mut k = 2;
            while k <= PROBE_STEPS {
                let (a, c) = (here.n_ac as i64 + k * da, here.n_c as i64 + k * dc);
                if !allowed(a, c, limit) {
                    break;
                }
                let key = (a as usize, c as usize);
                if !refined.best.contains_key(&key) && probed.insert(key) {
                    jobs.extend(starts_at(search, &answer, FirLayout { n_ac: key.0, n_c: key.1 }, 0, true));
                }
                k *= 2;
            }
        }
        last = Some(here);
        // Where the walk would end with the best answer so far, every
        // structure within box_radius taps (in both orders) of it, from its point:
        // the refined evidence has maxima a few taps apart off the six directions.
        // Only the best walk so far pays for it.
        let top = refined.best.values().map(|r| r.score).fold(f64::NEG_INFINITY, f64::max);
        let leads = answer.score >= top - super::stopping::HIT_NATS;
        if jobs.is_empty() && refined.wide && leads && refined.boxed.insert((here.n_ac, here.n_c)) {
            jobs = box_jobs(search, &answer, limit, free_ac, free_c);
        }
        if jobs.is_empty() {
            break;
        }
        let iterations = search.space().iterations;
        for r in search.refine_jobs_runs(&jobs, Stage::Answer, iterations, 1) {
            let k = key(search, &r);
            if local.get(&k).is_none_or(|o| r.score > o.score) {
                local.insert(k, r.clone());
            }
            refined.offer(k, r);
        }
        if let Some(now) = choose(&local) {
            let l = search.templates()[now.candidate.template].layout;
            search.trace(&format!("  neighbourhood of {}/{}: answer {}/{} {:.5}", here.n_ac, here.n_c, l.n_ac, l.n_c, now.score));
        }
    }
    choose(&local).cloned().unwrap_or(start)
}

/// A wide walk from `start` with a record of its own: a point in another
/// basin of the hyperparameters (an edge start, a screened structure)
/// refines the structures earlier walks refined from their own points.
pub fn settle_afresh(search: &mut Search, start: Refinement) -> Refinement {
    settle_from(search, start, Vec::new(), &mut Refined { wide: true, ..Refined::default() })
}

/// Walks from `best` and from each of `others` (best first), sharing
/// `refined`; the answer is [`choose`] over the walks' ends.
pub fn settle_from(search: &mut Search, best: Refinement, others: Vec<Refinement>, refined: &mut Refined) -> Refinement {
    if !search.space().expand {
        return best;
    }
    let mut ends: BTreeMap<(usize, usize), Refinement> = BTreeMap::new();
    for start in std::iter::once(best.clone()).chain(others) {
        if search.exhausted() {
            break;
        }
        let end = walk(search, start, refined);
        let k = key(search, &end);
        if ends.get(&k).is_none_or(|o| end.score > o.score) {
            ends.insert(k, end);
        }
    }
    choose(&ends).cloned().unwrap_or(best)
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

    fn refined(score: f64) -> Refinement {
        Refinement::scored(score)
    }

    #[test]
    fn the_answer_is_the_smallest_structure_within_the_tolerance_of_the_best() {
        let mut m = BTreeMap::new();
        m.insert((4, 188), refined(100.0));
        m.insert((4, 187), refined(100.0 - 1e-4));
        m.insert((3, 100), refined(99.0));
        // 4/187 is 1e-4 nats below the best and smaller: it is the answer.
        assert_eq!(choose(&m).map(|r| r.score), Some(100.0 - 1e-4));
        // Beyond the tolerance the best wins.
        m.insert((4, 187), refined(100.0 - 0.02));
        assert_eq!(choose(&m).map(|r| r.score), Some(100.0));
        // Of two equally small structures within it, the smaller n_ac, whichever is higher.
        m.insert((5, 186), refined(100.0 - 0.005));
        m.insert((6, 185), refined(100.0 - 0.001));
        assert_eq!(choose(&m).map(|r| r.score), Some(100.0 - 0.005));
    }

    #[test]
    fn the_box_shrinks_as_the_structure_grows() {
        // 17^2 * 45^3 = 2.6e7: the whole radius; 13^2 * 130^3 = 3.7e8 <= 4e8 < 15^2 * 130^3.
        assert_eq!(box_radius(45), 8);
        assert_eq!(box_radius(130), 6);
        // 7^2 * 200^3 = 3.9e8; at 300 even 3^2 * 300^3 = 2.4e8 fits, 5^2 * 300^3 does not.
        assert_eq!(box_radius(200), 3);
        assert_eq!(box_radius(300), 1);
        assert_eq!(box_radius(2000), 1);
    }

    #[test]
    fn the_design_seed_depends_on_family_and_structure_only() {
        let l = |n_ac, n_c| FirLayout { n_ac, n_c };
        assert_eq!(seed("dc", l(3, 4)), seed("dc", l(3, 4)));
        assert_ne!(seed("dc", l(3, 4)), seed("dc", l(4, 3)));
        assert_ne!(seed("dc", l(3, 4)), seed("tc", l(3, 4)));
    }
}
