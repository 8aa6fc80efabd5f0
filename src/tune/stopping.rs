//! The stopping rule: the answer is accepted once it has been reached from at
//! least [`AGREEING_STARTS`] independent starts at its structure, or once the
//! estimated chance that one more start ends in a basin no start reached
//! (the Good–Turing estimate [`unseen_mass`]: the share of starts that were
//! alone in their basin) is below [`UNSEEN_MASS`], or once so many starts
//! since the answer last improved ended no higher that, starts being
//! exchangeable, the chance that the next one ends higher (`1 / (n + 1)`,
//! [`record_chance`]) is below [`RECORD_CHANCE`]. The last bounds the rounds
//! on a rugged landscape, where every start ends in a basin of its own and
//! the first two never hold (corpus case 16: obf+tc at 2/204, starts ending
//! anywhere from 2745 to 3196 below an answer at 3199).
//!
//! Starts are the answer's own path, the stage-2 refinements of its kernel
//! and structure (each from a distinct basin of the design), the best distinct optima of its kernel
//! found anywhere in the search, and the best distinct points of fresh
//! quasi-random designs of its template (seeded by the run's seed and the
//! round). Each round refines a few starts at once; a start that ends within
//! [`HIT_NATS`] of the best agrees; one that ends higher becomes the answer
//! and the count starts again. Where the structures are small enough for the
//! profile lattice ([`super::lattice::finest`]), rounds go on until the rule
//! is met or the evaluation budget is spent (then a warning says so); above
//! it, after [`ROUNDS`] rounds. The rule spends evaluations only where the
//! answer can still change, and the result does not depend on which start
//! happened to come first, so not on the seed.
use super::candidate::Stage;
use super::design;
use super::refine::Refinement;
use super::state::{distinct, Search};

/// Starts that must reach the answer (its own path included).
pub const AGREEING_STARTS: usize = 3;
/// Distance (nats) within which a refinement has reached the answer.
pub const HIT_NATS: f64 = 0.01;
/// Rounds of new starts at most where the lattice does not run (large structures).
const ROUNDS: usize = 3;
/// Starts per round (one per core of the 2-core reference machine).
const STARTS_PER_ROUND: usize = 2;
/// Design points per round, of which the best distinct ones start.
const DESIGN_POINTS: usize = 96;
/// Ends of starts closer than this (nats) count as one basin in [`unseen_mass`].
const BASIN_NATS: f64 = 0.05;
/// The rule stops once the estimated chance that a new start ends in a basin
/// not yet seen ([`unseen_mass`]) falls below this, after [`MIN_ROUNDS`] rounds.
pub const UNSEEN_MASS: f64 = 0.25;
/// Rounds of new starts before [`UNSEEN_MASS`] may stop the rule.
const MIN_ROUNDS: usize = 2;
/// The rule stops once the chance that the next start ends above the answer
/// ([`record_chance`]) is below this.
pub const RECORD_CHANCE: f64 = 0.05;

/// The chance that the next of exchangeable starts ends above the best of
/// the `n` made since the answer last improved, none above it: the next is
/// the highest of `n + 1` with probability `1 / (n + 1)`.
pub fn record_chance(n: usize) -> f64 {
    1.0 / (n as f64 + 1.0)
}

/// The Good–Turing estimate of the probability that one more start ends in a
/// basin no start has reached yet: the share of starts whose basin (ends
/// within [`BASIN_NATS`] of each other) was reached by that start alone.
pub fn unseen_mass(ends: &[f64]) -> f64 {
    if ends.is_empty() {
        return 1.0;
    }
    let mut v = ends.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    let mut singletons = 0usize;
    let mut size = 1usize;
    for i in 1..=v.len() {
        if i < v.len() && v[i] - v[i - 1] <= BASIN_NATS {
            size += 1;
        } else {
            singletons += usize::from(size == 1);
            size = 1;
        }
    }
    singletons as f64 / v.len() as f64
}

/// Refine the answer's template from new independent starts until
/// [`AGREEING_STARTS`] of them agree on its best optimum, or until the chance
/// that a further start finds a basin not yet seen ([`unseen_mass`]) is below
/// [`UNSEEN_MASS`]. Returns the answer, the number of starts that
/// reached it, that chance and the starts made since the answer last
/// improved ([`record_chance`]).
///
/// `independent` are refinements from distinct basins of the design (stage
/// 2): those of the answer's kernel and structure count as starts already
/// made. When the answer is one of them it is counted once, by them; so the
/// count never exceeds the starts that reached it.
pub fn agree(search: &mut Search, mut best: Refinement, independent: &[Refinement]) -> (Refinement, usize, f64, usize) {
    let ti = best.candidate.template;
    let mut tried: Vec<Vec<f64>> = vec![best.candidate.x.clone()];
    let t = &search.templates()[ti];
    let made: Vec<&Refinement> = independent
        .iter()
        .filter(|r| {
            let u = &search.templates()[r.candidate.template];
            super::nesting::same_kernel(u, t) && u.layout == t.layout
        })
        .collect();
    let reached = made.iter().filter(|r| r.score >= best.score - HIT_NATS).count();
    let mut hits = reached.max(1);
    // Starts since the answer last improved: the stage-2 ones but the answer's own.
    let mut since = made.len().saturating_sub(1);
    // Where every start ended (the answer's own path, or the stage-2 starts that reached it).
    let mut ends: Vec<f64> = made.iter().map(|r| r.score).collect();
    if reached == 0 {
        ends.push(best.score);
    }
    tried.extend(made.iter().map(|r| r.candidate.x.clone()));
    let mut earlier = earlier_optima(search, &best);
    // Where structures are small enough for the lattice, no cap on the
    // rounds: a rule that is not met never ends the search while the
    // evaluation budget lasts. Above it, each round costs seconds to
    // minutes and the budget would take hours: [`ROUNDS`] at most.
    let capped = super::lattice::finest(search.order_limit()).is_none();
    for round in 0.. {
        let settled = unseen_mass(&ends) < UNSEEN_MASS || record_chance(since) < RECORD_CHANCE;
        if hits >= AGREEING_STARTS || search.exhausted() || (round >= MIN_ROUNDS && settled) {
            break;
        }
        if capped && round >= ROUNDS {
            break;
        }
        // Earlier optima of the kernel first, then design points.
        let mut starts: Vec<Vec<f64>> = Vec::new();
        while starts.len() < STARTS_PER_ROUND {
            let Some(x) = earlier.pop() else { break };
            if tried.iter().chain(&starts).all(|y| distinct(&x, y)) {
                starts.push(x);
            }
        }
        if starts.len() < STARTS_PER_ROUND {
            let t = &search.templates()[ti];
            let seed = super::design::design_seed(search.seed() ^ (0x9e37_79b9_7f4a_7c15u64.wrapping_mul(round as u64 + 1)), t);
            let points = design::points(t, &vec![None; t.params.len()], DESIGN_POINTS, seed);
            let jobs: Vec<(usize, Vec<f64>)> = points.iter().map(|x| (ti, x.clone())).collect();
            let values = search.values(&jobs, Stage::Answer);
            let mut scored: Vec<(f64, Vec<f64>)> =
                points.into_iter().zip(values).filter_map(|(x, v)| v.ok().map(|e| (e.score, x))).collect();
            scored.sort_by(|a, b| b.0.total_cmp(&a.0));
            for (_, x) in scored {
                if starts.len() >= STARTS_PER_ROUND {
                    break;
                }
                if tried.iter().chain(&starts).all(|y| distinct(&x, y)) {
                    starts.push(x);
                }
            }
        }
        if starts.is_empty() {
            break;
        }
        tried.extend(starts.iter().cloned());
        let jobs: Vec<(usize, Vec<f64>)> = starts.into_iter().map(|x| (ti, x)).collect();
        // One L-BFGS run per start (a restart from where it stopped adds little on a ridge).
        let iterations = search.space().iterations;
        for r in search.refine_jobs_runs(&jobs, Stage::Answer, iterations, 1) {
            ends.push(r.score);
            search.trace(&format!(
                "  stopping-rule start (round {round}): {:.5} ({} evaluations) vs best {:.5}",
                r.score, r.evaluations, best.score
            ));
            since += 1;
            if r.score > best.score + HIT_NATS {
                best = r;
                hits = 1;
                since = 0;
            } else if r.score >= best.score - HIT_NATS {
                hits += 1;
                if r.score > best.score {
                    best = r;
                }
            }
        }
    }
    (best, hits, unseen_mass(&ends), since)
}

/// Other structures whose best refined point of the answer's kernel lies within this many nats of the answer are refined again.
const STRUCTURE_NATS: f64 = 20.0;
/// Structures refined again by [`structures`] at most.
const STRUCTURE_STARTS: usize = 3;
/// Structures closer than this (in `n_ac` and in `n_c`) count as one basin of the structure search.
const STRUCTURE_APART: usize = 8;

/// The answer's kernel refined again, by full L-BFGS runs, at the best
/// distinct other structures where the search refined it (a line search's
/// short quasi-Newton steps rank nearby structures only roughly, and two
/// local maxima of the structure can lie in one bracket). Returns the best.
pub fn structures(search: &mut Search, best: Refinement) -> Refinement {
    let t = search.templates()[best.candidate.template].clone();
    let mut per_layout: Vec<(f64, usize, Vec<f64>)> = Vec::new();
    for r in search.ranked() {
        if matches!(r.candidate.stage, Stage::Grid | Stage::Hessian | Stage::Slice | Stage::Warm) {
            continue;
        }
        let u = &search.templates()[r.candidate.template];
        let Ok(e) = &r.outcome else { continue };
        if !super::nesting::same_kernel(u, &t) || u.layout == t.layout || e.score < best.score - STRUCTURE_NATS {
            continue;
        }
        match per_layout.iter_mut().find(|p| search.templates()[p.1].layout == u.layout) {
            Some(p) if e.score > p.0 => *p = (e.score, r.candidate.template, r.candidate.x.clone()),
            Some(_) => {}
            None => per_layout.push((e.score, r.candidate.template, r.candidate.x.clone())),
        }
    }
    per_layout.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut chosen: Vec<(usize, Vec<f64>)> = Vec::new();
    let apart = |a: crate::kernel::FirLayout, b: crate::kernel::FirLayout| {
        a.n_ac.abs_diff(b.n_ac) > STRUCTURE_APART || a.n_c.abs_diff(b.n_c) > STRUCTURE_APART
    };
    for (_, ti, x) in per_layout {
        let l = search.templates()[ti].layout;
        if chosen.len() < STRUCTURE_STARTS && apart(l, t.layout) && chosen.iter().all(|(j, _)| apart(search.templates()[*j].layout, l)) {
            let tj = search.template_at(best.candidate.template, l);
            chosen.push((tj, x));
        }
    }
    let mut best = best;
    let mut found = search.refine_jobs_long(&chosen, Stage::Answer);
    found.sort_by(|a, b| b.score.total_cmp(&a.score));
    for r in found {
        if r.score > best.score + HIT_NATS {
            best = r;
        } else if r.score > best.score - CLIMB_NATS && !search.exhausted() {
            // A basin of another structure close below the answer: its own
            // structure search (the orders' line searches from there) may
            // climb above the answer, since the refined evidence can peak
            // at other orders in each basin.
            let (climbed, _) = super::orders::settle(search, r);
            if climbed.score > best.score + HIT_NATS {
                best = climbed;
            }
        }
    }
    best
}

/// Other structures' refined basins within this many nats below the answer get their own structure search.
const CLIMB_NATS: f64 = 10.0;

/// The distinct refined optima of `best`'s kernel found anywhere, worst first
/// (so that `pop` gives the best), moved into `best`'s template.
fn earlier_optima(search: &Search, best: &Refinement) -> Vec<Vec<f64>> {
    let t = &search.templates()[best.candidate.template];
    let mut pool: Vec<(f64, Vec<f64>)> = search
        .ranked()
        .iter()
        .filter(|r| !matches!(r.candidate.stage, Stage::Grid | Stage::Hessian | Stage::Slice | Stage::Warm))
        .filter(|r| super::nesting::same_kernel(&search.templates()[r.candidate.template], t))
        .filter_map(|r| r.outcome.as_ref().ok().map(|e| (e.score, t.clamp(&r.candidate.x))))
        .collect();
    pool.sort_by(|a, b| a.0.total_cmp(&b.0));
    pool.into_iter().map(|(_, x)| x).collect()
}

#[cfg(test)]
mod tests {
    use super::{record_chance, unseen_mass, RECORD_CHANCE};

    #[test]
    fn the_record_chance_is_that_of_the_next_of_exchangeable_draws_being_the_highest() {
        // Brute force: of every ordering of n + 1 distinct values, the share
        // in which the last is the highest.
        fn share(m: usize) -> f64 {
            let mut perm: Vec<usize> = (0..m).collect();
            let (mut last_highest, mut all) = (0usize, 0usize);
            loop {
                all += 1;
                last_highest += usize::from(perm[m - 1] == m - 1);
                // Next permutation (lexicographic).
                let Some(i) = (0..m - 1).rev().find(|&i| perm[i] < perm[i + 1]) else { break };
                let j = (i + 1..m).rev().find(|&j| perm[j] > perm[i]).unwrap_or(i + 1);
                perm.swap(i, j);
                perm[i + 1..].reverse();
            }
            last_highest as f64 / all as f64
        }
        for n in 0..6 {
            assert!((record_chance(n) - share(n + 1)).abs() < 1e-12, "n = {n}");
        }
        // The rule needs 20 starts without a higher one.
        assert!(record_chance(20) < RECORD_CHANCE && record_chance(19) >= RECORD_CHANCE);
    }

    #[test]
    fn unseen_mass_is_the_share_of_singleton_basins() {
        // Two basins, each reached twice: no singleton.
        assert_eq!(unseen_mass(&[1.0, 1.01, 5.0, 5.02]), 0.0);
        // One singleton of five starts.
        assert!((unseen_mass(&[9.0, 1.0, 1.0, 1.001, 1.002]) - 0.2).abs() < 1e-15);
        // Every start alone: certainly more basins to find.
        assert_eq!(unseen_mass(&[1.0, 2.0, 3.0]), 1.0);
        // Nothing seen.
        assert_eq!(unseen_mass(&[]), 1.0);
        // A chain of ends each within 0.05 of the next is one basin.
        assert_eq!(unseen_mass(&[1.0, 1.04, 1.08, 1.12]), 0.0);
    }
}
