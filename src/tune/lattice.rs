//! The profile lattice: the answer's kernel refined on a coarse lattice of
//! the whole `(n_ac, n_c)` plane, so that the structure walk
//! ([`super::neighbourhood`]) starts from every region that can win, not
//! only from the one the path led to.
//!
//! The lattice holds the orders `1, 1 + s, 1 + 2 s, ...` for each order,
//! every pair within the order limit, and the points of the limit line
//! `n_ac + n_c = limit` at the same `n_ac` (answers often lie on it), with
//! the spacing `s` the limit over 16, 12 or 8 ([`DIVISIONS`]: the finest
//! lattice within the cost rule below). Each point is refined by
//! L-BFGS from the best point of a fixed design there (seeded by the family
//! and the structure, not the run), from the answer's point clamped into
//! it (continuation from the answer's hyperparameters), and from the best
//! by value of that point's edge singles and physical corners
//! ([`super::edges::best_singles`]) where it is higher. The best [`WALKS`]
//! points that lie at least one spacing apart, within [`MARGIN`] nats of the
//! best, each start a walk; the answer is the best of the walks' ends.
//!
//! Why: the refined evidence over the structure plane has local maxima a
//! few taps apart (corpus case 12: DC 40/126 has no better neighbour, 6/126
//! none within one tap or along the six directions, while 2/128 lies 1.19
//! and 0.16 nats above them), so a walk ends near where it starts, and
//! where it starts depended on the seed.
//!
//! The lattice is refined only where its cost is small: the sum over its
//! points of `(n_ac + n_c)^3` (an evaluation costs about `p^3`) at most
//! [`COST`]: 16 divisions up to order limits of about 255, 12 up to about
//! 290, 8 up to about 375 (records of about 1,120 samples per trial).
//! Above it the walk starts from the answer alone and probes neither wide
//! nor in a box. Where it runs, the walks' answer then gets edge starts
//! ([`super::edges`]) and the plane screen ([`super::plane`]), each of
//! which walks again from a higher point.
use super::candidate::Stage;
use super::edges;
use super::neighbourhood::{self, Refined};
use super::refine::Refinement;
use super::state::Search;
use crate::kernel::FirLayout;

/// The order limit over one of these is the lattice's spacing: the finest
/// whose lattice costs at most [`COST`].
pub const DIVISIONS: [usize; 3] = [16, 12, 8];
/// Walks started from the lattice at most (besides the answer's own).
pub const WALKS: usize = 3;
/// Lattice points further than this (nats) below the best start no walk.
pub const MARGIN: f64 = 3.0;
/// The lattice is refined where the sum of `(n_ac + n_c)^3` over its points is at most this.
pub const COST: f64 = 1.0e9;
/// Design starts refined at each lattice point besides the answer's point:
/// the best of its fixed design ([`neighbourhood::seed`], the same for every run).
const LATTICE_DESIGN: usize = 1;
/// L-BFGS iterations of one lattice point's refinement.
const ITERATIONS: u64 = 30;

/// The lattice's spacing for the order limit `limit` in `divisions`: odd,
/// so that the lattice's orders alternate in parity.
///
/// Why odd: where a correlation sits at `-1` (a sampling zero), the evidence
/// at fixed hyperparameters depends on the parity of the order (corpus case
/// 31, DC with `rho_ac = -1`: 605.9 at 28/181, 605.7 at 26/181 and 30/181,
/// but 205.8 at 27/181 and 208.1 at 29/181), and a lattice of odd orders
/// only (spacing 14 from 1) never sees the even ones' basin.
pub fn spacing(limit: usize, divisions: usize) -> usize {
    limit.div_ceil(divisions).max(1) | 1
}

/// The finest lattice within [`COST`] and its spacing, if any.
pub fn finest(limit: usize) -> Option<(Vec<FirLayout>, usize)> {
    DIVISIONS.iter().map(|&d| (points(limit, d), spacing(limit, d))).find(|(p, _)| cost(p) <= COST)
}

/// The lattice's structures under the order limit `limit` (see the module documentation).
pub fn points(limit: usize, divisions: usize) -> Vec<FirLayout> {
    let s = spacing(limit, divisions);
    let orders: Vec<usize> = (0..).map(|i| 1 + i * s).take_while(|&v| v < limit).collect();
    let mut out: Vec<FirLayout> = Vec::new();
    for &a in &orders {
        for &c in &orders {
            if a + c <= limit {
                out.push(FirLayout { n_ac: a, n_c: c });
            }
        }
        let on_limit = FirLayout { n_ac: a, n_c: limit - a };
        if !out.contains(&on_limit) {
            out.push(on_limit);
        }
    }
    out
}

/// The lattice's cost measure: the sum over its points of `(n_ac + n_c)^3`.
pub fn cost(points: &[FirLayout]) -> f64 {
    points.iter().map(|l| ((l.n_ac + l.n_c) as f64).powi(3)).sum()
}

/// The lattice's starts for the walks: the best points at least a spacing
/// apart (Chebyshev distance in taps) within [`MARGIN`] of the best, best first.
pub fn walk_starts(mut scored: Vec<(FirLayout, Refinement)>, spacing: usize, floor: f64) -> Vec<Refinement> {
    scored.sort_by(|a, b| b.1.score.total_cmp(&a.1.score).then((a.0.n_ac, a.0.n_c).cmp(&(b.0.n_ac, b.0.n_c))));
    let top = scored.first().map_or(f64::NEG_INFINITY, |p| p.1.score).max(floor);
    let mut chosen: Vec<(FirLayout, Refinement)> = Vec::new();
    for (l, r) in scored {
        if chosen.len() >= WALKS || r.score < top - MARGIN {
            break;
        }
        let apart = |o: &FirLayout| o.n_ac.abs_diff(l.n_ac).max(o.n_c.abs_diff(l.n_c)) >= spacing;
        if chosen.iter().all(|(o, _)| apart(o)) {
            chosen.push((l, r));
        }
    }
    chosen.into_iter().map(|(_, r)| r).collect()
}

/// Refine the lattice (where it applies), then walk from the answer and from
/// the lattice's best points; the answer.
pub fn settle(search: &mut Search, best: Refinement) -> Refinement {
    let mut refined = Refined::default();
    let free = search.space().n_ac_given.is_none() && search.space().n_c_given.is_none();
    let finest = finest(search.order_limit());
    refined.wide = finest.is_some();
    let Some((lattice, spacing)) = finest.filter(|_| search.space().expand && free && !search.exhausted()) else {
        return neighbourhood::settle_from(search, best, Vec::new(), &mut refined);
    };
    let here = search.templates()[best.candidate.template].layout;
    let mut jobs: Vec<(usize, Vec<f64>)> = Vec::new();
    let mut moved: Vec<(usize, Vec<f64>)> = Vec::new();
    for &layout in lattice.iter().filter(|&&l| l != here) {
        jobs.extend(neighbourhood::starts_at(search, &best, layout, LATTICE_DESIGN, false));
        moved.extend(neighbourhood::starts_at(search, &best, layout, 0, true));
    }
    // The answer's point at each lattice point, and the best of its edge singles there.
    jobs.extend(edges::best_singles(search, &moved));
    jobs.extend(moved);
    let found = search.refine_jobs_runs(&jobs, Stage::Answer, ITERATIONS, 1);
    let mut scored: Vec<(FirLayout, Refinement)> = Vec::new();
    for r in found {
        let l = search.templates()[r.candidate.template].layout;
        refined.offer((l.n_ac, l.n_c), r.clone());
        scored.push((l, r));
    }
    let starts = walk_starts(scored, spacing, best.score);
    search.trace(&format!(
        "  lattice: {} points, walks from {}",
        lattice.len(),
        starts
            .iter()
            .map(|r| {
                let l = search.templates()[r.candidate.template].layout;
                format!("{}/{} {:.3}", l.n_ac, l.n_c, r.score)
            })
            .collect::<Vec<_>>()
            .join(", ")
    ));
    let mut answer = neighbourhood::settle_from(search, best, starts, &mut refined);
    // Edge starts at the answer; a higher basin walks again, with its own record.
    for _ in 0..edges::ROUNDS {
        let Some(e) = edges::refine_from_edges(search, &answer) else { break };
        search.trace(&format!("  edge starts: {:.5} (answer {:.5})", e.score, answer.score));
        if e.score <= answer.score + super::stopping::HIT_NATS {
            break;
        }
        answer = neighbourhood::settle_afresh(search, e);
    }
    super::plane::settle(search, answer)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lattice_covers_the_plane_within_the_limit() {
        let pts = points(100, 8);
        let s = spacing(100, 8);
        assert_eq!(s, 13);
        // An even quotient is made odd: both parities of each order appear.
        assert_eq!(spacing(210, 16), 15);
        let orders: Vec<usize> = points(210, 16).iter().map(|l| l.n_ac).collect();
        assert!(orders.contains(&16) && orders.contains(&31));
        // Every structure of the plane lies within one spacing of a lattice point.
        for a in 1..100 {
            for c in 1..=(100 - a) {
                let near = pts.iter().any(|l| l.n_ac.abs_diff(a) < s && l.n_c.abs_diff(c) < s);
                assert!(near, "{a}/{c} has no lattice point within {s}");
            }
        }
        // Within the limit, no duplicates, and the limit line is there.
        assert!(pts.iter().all(|l| l.n_ac >= 1 && l.n_c >= 1 && l.n_ac + l.n_c <= 100));
        let mut keys: Vec<(usize, usize)> = pts.iter().map(|l| (l.n_ac, l.n_c)).collect();
        keys.sort_unstable();
        keys.dedup();
        assert_eq!(keys.len(), pts.len());
        assert!(keys.contains(&(1, 99)) && keys.contains(&(92, 8)));
    }

    #[test]
    fn the_finest_lattice_within_the_cost_rule_is_taken() {
        // A small limit takes 16 divisions, a larger one fewer, the printer's 400 none.
        let (p, s) = finest(200).expect("a lattice at 200");
        assert_eq!((s, p.len()), (spacing(200, 16), points(200, 16).len()));
        let (_, s) = finest(300).expect("a lattice at 300");
        assert_eq!(s, spacing(300, 8));
        assert!(cost(&points(300, 12)) > COST && cost(&points(300, 8)) <= COST);
        assert!(finest(400).is_none());
    }

    #[test]
    fn the_cost_is_the_sum_of_cubed_sizes() {
        let l = |n_ac, n_c| FirLayout { n_ac, n_c };
        assert_eq!(cost(&[l(1, 1), l(2, 1)]), 8.0 + 27.0);
    }

    fn refined(score: f64) -> Refinement {
        Refinement::scored(score)
    }

    #[test]
    fn walks_start_from_the_best_points_apart_within_the_margin() {
        let l = |n_ac, n_c| FirLayout { n_ac, n_c };
        let scored = vec![
            (l(1, 1), refined(10.0)),
            (l(1, 11), refined(9.5)),
            (l(5, 1), refined(9.9)),  // too close to 1/1
            (l(21, 1), refined(8.0)), // apart, within 3 nats
            (l(31, 1), refined(6.5)), // beyond the margin
        ];
        let got: Vec<f64> = walk_starts(scored.clone(), 10, f64::NEG_INFINITY).iter().map(|r| r.score).collect();
        assert_eq!(got, vec![10.0, 9.5, 8.0]);
        // The answer's own score raises the floor of the margin.
        let got: Vec<f64> = walk_starts(scored, 10, 12.0).iter().map(|r| r.score).collect();
        assert_eq!(got, vec![10.0, 9.5]);
    }
}
