//! The whole structure plane screened at the answer's hyperparameters and at
//! its physical corners ([`super::edges::corners`]): every structure's exact
//! evidence at fixed hyperparameters, one causal line per `n_ac` from one
//! factor grown a tap at a time ([`crate::evidence::screen`]); the best
//! screened structures of each screen ([`candidates`]: within
//! [`super::map::MARGIN`] nats, [`SPREAD`] taps apart) are profiled from that
//! screen's hyperparameters, and a profiled structure above the answer
//! starts a structure walk ([`super::neighbourhood`]). Only kernels with a
//! closed-form precision (TC, DC, the ridge) are screened.
//!
//! Why: where a correlation sits at `-1` the structure landscape has basins
//! one parity class and a few taps wide (corpus case 31: DC 28/181 at
//! 605.9 with `rho_ac = rho_c = -1`, `beta_c = 1`; 29/181 at 208 with the
//! same hyperparameters; the lattice's points around it refine to 599 or
//! 600), which neither the lattice nor a walk from elsewhere can see, and a
//! screen at those hyperparameters does, for about one evaluation per line.
use super::candidate::{Candidate, Stage};
use super::neighbourhood;
use super::refine::Refinement;
use super::state::Search;
use super::{edges, map};
use crate::evidence::screen::{Grow, ScreenLine};
use rayon::prelude::*;
use std::collections::BTreeMap;

/// Screened structures profiled per set of hyperparameters at most.
pub const CANDIDATES: usize = 8;
/// Two of them lie more than this many taps apart (Chebyshev distance): a
/// screen peaks around the structure its hyperparameters come from, and
/// candidates two taps apart all lay there (corpus case 24: eight on the
/// lines `n_ac` = 36 and 39 around 36/110).
pub const SPREAD: usize = 6;

/// The best screened structures: within [`super::map::MARGIN`] of the best,
/// more than [`SPREAD`] taps apart, at most [`CANDIDATES`], best first.
pub fn candidates(screened: &BTreeMap<(usize, usize), f64>) -> Vec<(usize, usize)> {
    map::spread_candidates(screened, CANDIDATES, SPREAD)
}

/// Screen the plane at `answer`'s hyperparameters and its corners, profile
/// the best screened structures, and walk from a higher one; the answer.
pub fn settle(search: &mut Search, answer: Refinement) -> Refinement {
    let ti = answer.candidate.template;
    if !map::screenable(search, &answer) || search.exhausted() {
        return answer;
    }
    let limit = search.order_limit();
    let Some(stats) = map::plane_statistics(search).cloned() else { return answer };
    let tc = edges::to_corners(search, ti);
    let x = search.templates()[tc].clamp(&answer.candidate.x);
    let mut basins = vec![answer.clone()];
    for y in edges::corners(&search.templates()[tc], &x) {
        basins.push(Refinement { candidate: Candidate { template: tc, x: y, stage: Stage::Answer }, ..answer.clone() });
    }
    let lines: Vec<ScreenLine> = (1..limit).map(|a| ScreenLine { grow: Grow::Causal, held: a, max: limit - a }).collect();
    let mut found: BTreeMap<(usize, usize), Refinement> = BTreeMap::new();
    for b in &basins {
        let screened: BTreeMap<(usize, usize), f64> = {
            let s: &Search = search;
            let parts: Vec<BTreeMap<(usize, usize), f64>> = lines
                .par_iter()
                .map(|&line| {
                    let mut m = BTreeMap::new();
                    map::screen(s, &stats, b, line, &mut m);
                    m
                })
                .collect();
            parts.into_iter().flatten().collect()
        };
        search.count(lines.len());
        let cands = candidates(&screened);
        let best_screened = screened.values().copied().fold(f64::NEG_INFINITY, f64::max);
        search.trace(&format!("  plane screen at {:.3}: best {:.3}, profiled {:?}", b.score, best_screened, cands));
        map::profile(search, b, &cands, &mut found);
    }
    let Some(top) = map::best_of(&found).cloned() else { return answer };
    let l = search.templates()[top.candidate.template].layout;
    search.trace(&format!("  plane: best profiled {}/{} {:.5} (answer {:.5})", l.n_ac, l.n_c, top.score, answer.score));
    if top.score <= answer.score + super::stopping::HIT_NATS {
        return answer;
    }
    neighbourhood::settle_afresh(search, top)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_are_the_best_spread_apart_within_the_margin() {
        let mut m = BTreeMap::new();
        m.insert((10, 10), 100.0);
        m.insert((12, 10), 99.9); // within SPREAD of 10/10
        m.insert((17, 10), 99.0); // 7 taps away
        m.insert((40, 40), 93.0); // beyond the margin of 6 nats
        m.insert((30, 2), 92.5);
        assert_eq!(candidates(&m), vec![(10, 10), (17, 10)]);
        // At most CANDIDATES, best first.
        let many: BTreeMap<(usize, usize), f64> = (0..20).map(|i| ((1 + 10 * i, 1), 50.0 - 0.1 * i as f64)).collect();
        let got = candidates(&many);
        assert_eq!(got.len(), CANDIDATES);
        assert_eq!(got[0], (1, 1));
    }
}
