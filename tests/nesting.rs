//! Nested families (the search's nesting phase): the values at which a
//! containing family equals a nested one, checked against the kernels'
//! defining formulas, and a tune whose answer is never below a nested
//! family's optimum at its structure; the same tune gives the same bits with
//! the machine's cores busy (budgets count evaluations, never seconds).
use kilc::basis::Basis;
use kilc::evidence::source::StatisticsSource;
use kilc::kernel::{build, DcParams, FirLayout, IdentityParams, KernelSpec, SumParams, TcParams};
use kilc::tune::space::SearchSpace;
use kilc::tune::{TuneResult, Tuner};

mod common;
use common::compare::rel_diff;
use common::prior_data::Problem;

fn matrix(spec: &KernelSpec, layout: FirLayout) -> Vec<f64> {
    let k = build(spec, layout).expect("kernel").matrix();
    let n = layout.n_taps();
    (0..n * n).map(|i| k[(i / n, i % n)]).collect()
}

#[test]
fn dc_at_the_nested_values_of_tc_is_tc() {
    let layout = FirLayout { n_ac: 7, n_c: 12 };
    let tc = KernelSpec::Tc(TcParams { lambda_c: 3.0, beta_c: 0.8, lambda_ac: 0.5, beta_ac: 0.6 });
    let dc_template = KernelSpec::Dc(DcParams { lambda_c: 1.0, beta_c: 0.5, rho_c: 0.1, lambda_ac: 1.0, beta_ac: 0.5, rho_ac: 0.1 });
    let f = dc_template.family_impl();
    let v = f.nested_values(&dc_template, &tc).expect("DC contains TC");
    let dc = f.with_values(&dc_template, &v);
    assert!(rel_diff(&matrix(&dc, layout), &matrix(&tc, layout)) < 1e-14);
}

#[test]
fn dc_near_the_limit_of_identity_is_close_to_identity() {
    let layout = FirLayout { n_ac: 10, n_c: 40 };
    let id = KernelSpec::Identity(IdentityParams { lambda: 2.5 });
    let dc_template = KernelSpec::Dc(DcParams { lambda_c: 1.0, beta_c: 0.5, rho_c: 0.1, lambda_ac: 1.0, beta_ac: 0.5, rho_ac: 0.1 });
    let f = dc_template.family_impl();
    let dc = f.with_values(&dc_template, &f.nested_values(&dc_template, &id).expect("DC contains identity as a limit"));
    // beta = 1 - 1e-6 over 41 taps: within 41e-6 of lambda I.
    assert!(rel_diff(&matrix(&dc, layout), &matrix(&id, layout)) < 1e-4);
    // TC does not contain identity.
    let tc = KernelSpec::Tc(TcParams { lambda_c: 1.0, beta_c: 0.5, lambda_ac: 1.0, beta_ac: 0.5 });
    assert!(tc.family_impl().nested_values(&tc, &id).is_none());
}

#[test]
fn a_sum_at_the_nested_values_of_a_term_is_that_term() {
    let layout = FirLayout { n_ac: 5, n_c: 15 };
    let sum = KernelSpec::Sum(SumParams {
        terms: vec![
            KernelSpec::Identity(IdentityParams { lambda: 1.0 }),
            KernelSpec::Tc(TcParams { lambda_c: 1.0, beta_c: 0.5, lambda_ac: 1.0, beta_ac: 0.5 }),
        ],
    });
    let f = sum.family_impl();
    // The TC term, and DC's nested TC through no term (DC is not a term): only the TC term holds it.
    let tc = KernelSpec::Tc(TcParams { lambda_c: 7.0, beta_c: 0.9, lambda_ac: 2.0, beta_ac: 0.3 });
    let at = f.with_values(&sum, &f.nested_values(&sum, &tc).expect("the sum holds TC"));
    assert!(rel_diff(&matrix(&at, layout), &matrix(&tc, layout)) < 1e-14);
    let id = KernelSpec::Identity(IdentityParams { lambda: 4.0 });
    let at = f.with_values(&sum, &f.nested_values(&sum, &id).expect("the sum holds identity"));
    assert!(rel_diff(&matrix(&at, layout), &matrix(&id, layout)) < 1e-14);
    let dc = KernelSpec::Dc(DcParams { lambda_c: 1.0, beta_c: 0.5, rho_c: 0.1, lambda_ac: 1.0, beta_ac: 0.5, rho_ac: 0.1 });
    assert!(f.nested_values(&sum, &dc).is_none(), "no term contains DC");
}

/// Data `y = Phi theta + noise`, theta drawn from a TC prior (FIR 4/30, the
/// Coulomb column's variance 2.25), noise of standard deviation 0.03.
fn problem(n: usize, seed: u64) -> Problem {
    let truth = KernelSpec::Tc(TcParams { lambda_c: 4.0, beta_c: 0.85, lambda_ac: 0.5, beta_ac: 0.4 });
    Problem::new(&truth, FirLayout { n_ac: 4, n_c: 30 }, n, 2.25, 9e-4, seed)
}

fn run(p: &Problem, space: &SearchSpace, seed: u64) -> TuneResult {
    let basis = Basis { fir: Some(FirLayout { n_ac: space.max_n_ac(), n_c: space.max_n_c() }), nonlinear: space.nonlinear.union() };
    let stats = p.statistics(&basis).unwrap();
    let backend = kilc::backend::cpu::CpuBackend;
    Tuner::new(&stats).source(p).space(space).backend(&backend).seed(seed).run().unwrap()
}

#[test]
fn the_answer_is_never_below_a_nested_family_at_its_structure() {
    let p = problem(600, 11);
    let space =
        SearchSpace::from_toml_str("families = [\"tc\", \"dc\", \"identity\"]\nsums = []\nn_ac = [4]\nn_c = [30]\npoints = 64\n", "test")
            .unwrap();
    let res = run(&p, &space, 0);
    let d = res.best.diagnostics.as_ref().unwrap();
    let value = |f: &str| d.families_at_answer.iter().find(|o| o.family == f).map(|o| o.score);
    let (tc, dc, id) =
        (value("tc").expect("tc compared"), value("dc").expect("dc compared"), value("identity").expect("identity compared"));
    assert!(dc >= tc - 1e-6, "DC {dc} below the TC it contains {tc}");
    assert!(dc >= id - 1e-3, "DC {dc} below the identity it contains as a limit {id}");
    let best = res.best.log_evidence.unwrap();
    assert!(best >= dc - 1e-9 && best >= tc - 1e-9 && best >= id - 1e-9);
}

#[test]
fn the_same_tune_with_the_cores_busy_gives_the_same_bits() {
    let p = problem(500, 5);
    let space = SearchSpace::from_toml_str("families = [\"tc\"]\nsums = []\npoints = 48\n", "test").unwrap();
    let idle = run(&p, &space, 3);
    // Busy the machine's cores while the same tune runs again.
    let stop = std::sync::atomic::AtomicBool::new(false);
    let busy = std::thread::scope(|s| {
        let spinners: Vec<_> = (0..std::thread::available_parallelism().map_or(2, |n| n.get()))
            .map(|_| {
                s.spawn(|| {
                    let mut x = 1u64;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                    }
                    x
                })
            })
            .collect();
        let r = run(&p, &space, 3);
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for h in spinners {
            let _ = h.join();
        }
        r
    });
    let strip = |r: &TuneResult| {
        let mut c = r.best.clone();
        c.elapsed_s = None;
        serde_json::to_string(&c).unwrap()
    };
    assert_eq!(strip(&idle), strip(&busy));
    assert_eq!(idle.evaluations, busy.evaluations);
}
