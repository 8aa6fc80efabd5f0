//! The tuner's answer does not depend on the seed: data sets of different
//! kinds (tests/common/corpus.rs), each tuned with the default search space
//! and three seeds, end at one family and structure within 0.01 nats, and the
//! winner is never below another kernel's optimum at its structure (nested
//! families included). One data set runs by default; the whole corpus runs
//! with `cargo test --release --test seed_corpus -- --ignored` and as the
//! example `seed_corpus` (its table is in docs/tuner.md).
//!
//! The tolerance is 0.01 nats. The printer's first trial runs by default
//! (its answer lies on a ridge: DC 399/1, the Hessian there not negative
//! definite, which is where the seeds parted before the boxes of rates and
//! correlations were opened to their limits); the whole corpus, about half
//! an hour on two cores, runs under `--ignored` (its table is in docs/tuner.md).
mod common;
use common::corpus::{answer, data_sets, tune_default, DataSet};

/// Tolerance of the agreement between seeds (nats) that the issue asks for.
const SEED_NATS: f64 = 0.01;

fn check(ds: &DataSet, seeds: &[u64], tolerance: f64) {
    let mut first: Option<(String, [usize; 2], f64)> = None;
    for &seed in seeds {
        let res = tune_default(ds, seed).unwrap_or_else(|e| panic!("{}: seed {seed}: {e}", ds.name));
        let (family, structure, lp) = answer(&res);
        // The winner is at least every kernel's optimum at its structure.
        let d = res.best.diagnostics.as_ref().expect("diagnostics");
        assert!(!d.families_at_answer.is_empty(), "{}: the kernels were compared at the answer", ds.name);
        for o in &d.families_at_answer {
            assert_eq!(o.structure, structure, "{}: {} compared at another structure", ds.name, o.family);
            assert!(o.score <= lp + 1e-9, "{}: {} reaches {} above the answer {lp}", ds.name, o.family, o.score);
        }
        match &first {
            None => first = Some((family, structure, lp)),
            Some((f0, s0, l0)) => {
                assert_eq!((&family, structure), (f0, *s0), "{}: seed {seed} ends at another kernel or structure", ds.name);
                assert!((lp - l0).abs() < tolerance, "{}: seed {seed} ends at {lp}, seed {} at {l0}", ds.name, seeds[0]);
            }
        }
    }
}

#[test]
fn printer_first_trial_gives_one_structure_for_three_seeds() {
    let sets = data_sets();
    check(&sets[0], &[0, 1, 2], SEED_NATS);
}

#[test]
#[ignore = "the whole corpus takes many minutes; run with --ignored (docs/tuner.md gives its result)"]
fn whole_corpus_gives_one_answer_per_data_set() {
    for ds in &data_sets() {
        check(ds, &[0, 1, 2], SEED_NATS);
    }
}
