//! A subset of the random plant corpus (src/corpus) tuned with seeds 0, 1 and 2:
//! the three answers must agree (same family and structure, within 0.01 nats)
//! and agree with the reference run (issue 31).
//!
//! The cases are chosen by a rule, not by outcome: the first six indices whose
//! N (samples per trial) is at most 800. In the generator of this commit they
//! are 8, 12, 16, 24, 31 and 34 (`cargo run --release --example corpus -- list`).
mod common;

use common::corpus::{answer, tune_default, tune_space, DataSet};
use kilc::tune::space::SearchSpace;

/// Agreement tolerance [nats].
const TOL: f64 = 0.01;

/// The rule: the first `count` indices whose N is at most `max_n`.
fn subset(count: usize, max_n: usize) -> Vec<u64> {
    (0u64..).filter(|&i| kilc::corpus::case(i).map(|c| c.n() <= max_n).unwrap_or(false)).take(count).collect()
}

#[test]
fn the_subset_rule_picks_six_small_cases() {
    let s = subset(6, 800);
    assert_eq!(s, vec![8, 12, 16, 24, 31, 34], "the module docs name these indices");
    for &i in &s {
        let c = kilc::corpus::case(i).expect("case");
        assert!(c.n() <= 800, "case {i}: N {}", c.n());
    }
    // Every index before the last pick that is not picked has N above 800.
    for i in 0..*s.last().expect("six") {
        if !s.contains(&i) {
            assert!(kilc::corpus::case(i).expect("case").n() > 800, "case {i} skipped");
        }
    }
}

// Issue 31's bar, not met yet: with the profile lattice and the walks (the
// default) the seeds agree with each other and the reference on cases 8, 16
// and 24 of the six and not on 12, 31 and 34
// (docs/tuner.md#the-random-corpus-where-the-answer-still-depends-on-the-seed).
// Enable it when they all do.
#[test]
#[ignore = "the seeds do not yet agree on cases 12, 31 and 34 (docs/tuner.md)"]
fn seeds_agree_with_each_other_and_the_reference_on_the_subset() {
    let mut failures = Vec::new();
    for i in subset(6, 800) {
        let c = kilc::corpus::case(i).expect("case");
        let ds = DataSet { name: "corpus case", model: c.model.clone(), signals: c.signals.clone() };
        let answers: Vec<_> = (0..3).map(|seed| answer(&tune_default(&ds, seed).expect("tune"))).collect();
        // The reference run: ten times the stage-1 design (experiments/corpus/runs.rs::reference_run), pooled with the seeds.
        let d = SearchSpace::default();
        let reference = answer(&tune_space(&ds, &SearchSpace { points: 10 * d.points, ..d }, 0).expect("reference tune"));
        let best = answers.iter().chain(std::iter::once(&reference)).map(|a| a.2).fold(f64::MIN, f64::max);
        let (lo, hi) = answers.iter().fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(x.2), b.max(x.2)));
        let same = answers.iter().all(|a| a.0 == answers[0].0 && a.1 == answers[0].1);
        if !same || hi - lo > TOL || best - lo > TOL {
            failures.push(format!("case {i}: seeds {answers:?}, reference {reference:?}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
