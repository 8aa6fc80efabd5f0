//! The kernel family `sum`, added as one file: `K = K_1 + K_2` against the
//! terms' own matrices, the evidence against the N-space formula, the exact
//! gradient against central differences, validation, and a tuner run on data
//! drawn from an OBF+TC prior where the sum must beat either term alone.
use faer::Mat;
use kilc::basis::{Basis, Nonlinear};
use kilc::config::KilcConfig;
use kilc::evidence::bank::{evaluate_on, evaluate_with_gradient_on};
use kilc::evidence::{log_evidence, nspace, posterior, Prepared, PriorFactor, Statistics};
use kilc::kernel::grad::{contract_derivatives, factor_derivatives, from_unconstrained, to_unconstrained};
use kilc::kernel::{build, FirLayout, KernelSpec, ObfParams, SumParams, TcParams};
use kilc::tune::space::SearchSpace;
use kilc::tune::Tuner;

mod common;
use common::compare::{max_abs_mat, rel_diff_mat};
use common::fd;
use common::lcg::Lcg;

fn obf_term() -> KernelSpec {
    common::fixtures::obf_example()
}

fn tc_term() -> KernelSpec {
    KernelSpec::Tc(TcParams { lambda_c: 0.3, beta_c: 0.8, lambda_ac: 0.05, beta_ac: 0.6 })
}

fn sum() -> KernelSpec {
    KernelSpec::Sum(SumParams { terms: vec![obf_term(), tc_term()] })
}

#[test]
fn sum_matrix_is_the_sum_of_the_terms_and_its_factor_is_exact() {
    let layout = FirLayout { n_ac: 4, n_c: 9 };
    let k = build(&sum(), layout).unwrap();
    let expect = build(&obf_term(), layout).unwrap().matrix() + build(&tc_term(), layout).unwrap().matrix();
    assert!(rel_diff_mat(&k.matrix(), &expect) < 1e-14);
    let f = k.factor().unwrap();
    assert!(!f.upper_triangular);
    // OBF: 4 + 2 functions, TC: one column per tap.
    assert_eq!(f.w.ncols(), 6 + layout.n_taps());
    assert!(rel_diff_mat(&(&f.w * f.w.transpose()), &expect) < 1e-12);
}

/// A small problem: FIR 3/8 plus a Coulomb column, N = 60.
fn problem(seed: u64) -> (Basis, Vec<Vec<f64>>, Vec<f64>) {
    let basis = Basis { fir: Some(FirLayout { n_ac: 3, n_c: 8 }), nonlinear: vec![Nonlinear::Coulomb] };
    let mut g = Lcg(seed);
    let r: Vec<f64> = (0..60).map(|_| g.next()).collect();
    let cols = basis.columns(&r, 1.0);
    let y = (0..60).map(|i| 0.5 * cols[4][i] - 0.2 * cols[12][i] + 0.05 * g.next()).collect();
    (basis, cols, y)
}

/// N-space evidence and mean with `K = blockdiag(K_obf + K_tc, alpha)` from the terms' own matrices.
fn oracle(basis: &Basis, cols: &[Vec<f64>], y: &[f64], alpha: f64, gamma: f64, scale: f64) -> (f64, Vec<f64>) {
    let layout = basis.fir.unwrap();
    let kf = (build(&obf_term(), layout).unwrap().matrix() + build(&tc_term(), layout).unwrap().matrix()) * faer::Scale(scale);
    let p = cols.len();
    let nf = layout.n_taps();
    let k = Mat::from_fn(p, p, |i, j| {
        if i < nf && j < nf {
            kf[(i, j)]
        } else if i == j {
            alpha
        } else {
            0.0
        }
    });
    let phi = Mat::from_fn(y.len(), p, |i, j| cols[j][i]);
    nspace::evidence_and_mean(&phi, &k, gamma, y).unwrap()
}

#[test]
fn sum_evidence_and_posterior_match_the_nspace_form() {
    let (basis, cols, y) = problem(3);
    let stats = Statistics::from_columns(&basis, &cols, &y).unwrap();
    let cfg = KilcConfig::new(basis.fir, basis.nonlinear.clone(), sum(), 0.7, 0.01);
    let lp = log_evidence(&stats, &cfg).unwrap();
    let (lp_ref, theta_ref) = oracle(&basis, &cols, &y, 0.7, 0.01, 1.0);
    assert!((lp - lp_ref).abs() < 1e-9 * lp_ref.abs().max(1.0), "{lp} vs N-space {lp_ref}");
    let post = posterior(&stats, &cfg).unwrap();
    for (a, b) in post.theta.iter().zip(&theta_ref) {
        assert!((a - b).abs() < 1e-8 * (1.0 + b.abs()), "theta {a} vs {b}");
    }
    // The factor (6 OBF + 12 TC + 1 columns) is wider than the statistics (14 rows):
    // the profiled path must still be exact. Its optimum, written back in user units,
    // is the N-space evidence at gamma*.
    let prepared = Prepared::new(&stats);
    assert!(PriorFactor::from_config(&cfg).unwrap().w.ncols() >= prepared.k);
    let ratio = KilcConfig::new(basis.fir, basis.nonlinear.clone(), sum(), 0.7, 1.0);
    let e = evaluate_on(&prepared, &ratio).unwrap();
    let (lp_star, _) = oracle(&basis, &cols, &y, 0.7 * e.gamma, e.gamma, e.gamma);
    assert!((e.score - lp_star).abs() < 1e-9 * lp_star.abs().max(1.0), "{} vs {lp_star}", e.score);
    for f in [0.8, 1.25] {
        let (other, _) = oracle(&basis, &cols, &y, 0.7 * e.gamma * f, e.gamma * f, e.gamma * f);
        assert!(other < lp_star, "gamma* is not the optimum of the overall scale");
    }
}

#[test]
fn sum_gradient_matches_central_differences() {
    let (basis, cols, y) = problem(5);
    let stats = Statistics::from_columns(&basis, &cols, &y).unwrap();
    let prepared = Prepared::new(&stats);
    let cfg = KilcConfig::new(basis.fir, basis.nonlinear.clone(), sum(), 0.7, 1.0);
    let hypers = cfg.hyperparameters();
    let names: Vec<&str> = hypers.iter().map(|h| h.name.as_str()).collect();
    assert_eq!(names[0], "obf.lambda");
    assert!(names.contains(&"tc.beta_c") && *names.last().unwrap() == "alpha", "{names:?}");
    let x0: Vec<f64> = hypers.iter().map(|h| h.coord()).collect();
    let at = |x: &[f64]| cfg.with_values(&hypers.iter().zip(x).map(|(h, &v)| h.transform.value(v)).collect::<Vec<_>>());
    let g = evaluate_with_gradient_on(&prepared, &at(&x0)).unwrap().gradient.unwrap();
    assert_eq!(g.len(), hypers.len());
    let f = |x: &[f64]| evaluate_on(&prepared, &at(x)).unwrap().score;
    fd::assert_gradient(f, &g, &x0, 1e-5, 2e-5, |i| hypers[i].name.clone());
}

#[test]
fn sum_factor_derivatives_match_central_differences() {
    let layout = FirLayout { n_ac: 4, n_c: 7 };
    let spec = sum();
    let (f, ders) = factor_derivatives(&spec, layout).unwrap();
    let coords = to_unconstrained(&spec);
    assert_eq!(ders.len(), coords.len());
    assert_eq!(coords[0].0, "obf.log_lambda");
    assert!(coords.iter().any(|(n, _)| n == "tc.logit_beta_ac"));
    let v0: Vec<f64> = coords.iter().map(|(_, v)| *v).collect();
    let w_at = |v: &[f64]| build(&from_unconstrained(&spec, v).unwrap(), layout).unwrap().factor().unwrap().w;
    assert!(rel_diff_mat(&w_at(&v0), &f.w) < 1e-12, "round trip");
    for (i, d) in ders.iter().enumerate() {
        let h = 1e-5;
        let (vp, vm) = fd::steps(&v0, i, h);
        let fd = (w_at(&vp) - w_at(&vm)) * faer::Scale(1.0 / (2.0 * h));
        let err = max_abs_mat(&(&fd - &d.dw)) / (max_abs_mat(&d.dw) + 1e-8 * max_abs_mat(&f.w));
        assert!(err < 1e-6, "d/d{}: rel err {err}", d.name);
    }
    // The gradient's path contracts each term's derivatives with its own
    // column block: against the entry-wise sum over the matrices above.
    let g = Mat::from_fn(f.w.nrows(), f.w.ncols(), |i, j| ((i * 7 + j * 13) % 11) as f64 - 5.0);
    let got = contract_derivatives(&spec, layout, g.as_ref()).unwrap();
    assert_eq!(got.len(), ders.len());
    for (c, d) in got.iter().zip(&ders) {
        let want: f64 = (0..g.ncols()).map(|j| (0..g.nrows()).map(|i| g[(i, j)] * d.dw[(i, j)]).sum::<f64>()).sum();
        assert!((c - want).abs() <= 1e-12 * want.abs().max(1.0), "<G, d/d{}>: {c} vs {want}", d.name);
    }
}

#[test]
fn bad_sums_are_refused_naming_the_field() {
    let layout = FirLayout { n_ac: 2, n_c: 3 };
    let err = |spec: KernelSpec| build(&spec, layout).err().expect("refused").to_string();
    assert!(err(KernelSpec::Sum(SumParams { terms: vec![tc_term()] })).starts_with("kernel.terms:"));
    assert!(err(KernelSpec::Sum(SumParams { terms: vec![tc_term(), sum()] })).starts_with("kernel.terms[1]:"));
    let bad = KernelSpec::Tc(TcParams { lambda_c: 1.0, beta_c: 1.5, lambda_ac: 1.0, beta_ac: 0.5 });
    assert!(err(KernelSpec::Sum(SumParams { terms: vec![obf_term(), bad] })).starts_with("kernel.terms[1].beta_c:"));
    // JSON: a sum configuration parses, validates and round-trips.
    let text = r#"{"n_ac": 2, "n_c": 3, "kernel": {"family": "sum", "terms": [
        {"family": "tc", "lambda_c": 1.0, "beta_c": 0.9, "lambda_ac": 1.0, "beta_ac": 0.5},
        {"family": "identity", "lambda": 0.1}]}, "gamma": 0.1}"#;
    let cfg = KilcConfig::from_json_str(text, "sum.json").unwrap();
    assert_eq!(KilcConfig::from_json_str(&cfg.to_json(), "again.json").unwrap(), cfg);
    let e = KilcConfig::from_json_str(&text.replace("0.9", "-0.9"), "sum.json").unwrap_err().to_string();
    assert!(e.starts_with("sum.json: kernel.terms[0].beta_c"), "{e}");
    // Search spaces: sums of known families with at least two terms.
    for (space, field) in
        [("sums = [[\"obf\"]]", "sums[0]"), ("sums = [[\"obf\", \"nope\"]]", "sums[0][1]"), ("families = [\"sum\"]", "families[0]")]
    {
        let e = SearchSpace::from_toml_str(space, "space.toml").unwrap_err().to_string();
        assert!(e.contains(field), "{space}: {e}");
    }
}

#[test]
fn tuner_prefers_the_sum_on_data_from_an_obf_plus_tc_prior() {
    // theta ~ N(0, K_obf + K_tc): a few structured OBF modes plus a smooth TC remainder.
    let layout = FirLayout { n_ac: 5, n_c: 40 };
    let basis = Basis { fir: Some(layout), nonlinear: vec![Nonlinear::Coulomb] };
    let n = 800;
    let mut g = Lcg(11);
    let r: Vec<f64> = (0..n).map(|_| g.next()).collect();
    let cols = basis.columns(&r, 1.0);
    let truth = KernelSpec::Sum(SumParams {
        terms: vec![
            KernelSpec::Obf(ObfParams {
                causal_poles: vec![[0.85, 0.0], [0.5, 0.6], [0.5, -0.6]],
                anticausal_poles: vec![[-0.5, 0.0]],
                lambda: 4.0,
                functions_c: Some(3),
                functions_ac: Some(3),
                decay: Some(0.7),
            }),
            KernelSpec::Tc(TcParams { lambda_c: 0.05, beta_c: 0.9, lambda_ac: 0.01, beta_ac: 0.5 }),
        ],
    });
    let (alpha, gamma) = (1.0f64, 1e-3f64);
    let prior = PriorFactor::new(Some(build(&truth, layout).unwrap().factor().unwrap()), alpha, 1);
    let z: Vec<f64> = (0..prior.w.ncols()).map(|_| g.normal()).collect();
    let theta: Vec<f64> = (0..prior.w.nrows()).map(|i| (0..z.len()).map(|j| prior.w[(i, j)] * z[j]).sum()).collect();
    let y: Vec<f64> = (0..n).map(|t| (0..theta.len()).map(|j| cols[j][t] * theta[j]).sum::<f64>() + gamma.sqrt() * g.normal()).collect();
    let stats = Statistics::from_columns(&basis, &cols, &y).unwrap();
    let space = SearchSpace::from_toml_str(
        "families = [\"obf\", \"tc\"]\nn_ac = [5]\nn_c = [40]\npoints = 96\nrefine = 3\nunits = \"user\"\n\
         scale = { min = 1e-4, max = 1e4 }\nalpha = { min = 1e-3, max = 1e5 }\nbeta = { min = 0.3, max = 0.99 }\n\
         [obf]\nmodel_zeros = false\nrandom_sets = 0\ncausal_poles = [[0.85, 0.0], [0.5, 0.6], [0.5, -0.6]]\nanticausal_poles = [[-0.5, 0.0]]\nfunctions = [3]\n",
        "sum space",
    )
    .unwrap();
    let res = Tuner::new(&stats).space(&space).seed(2).run().unwrap();
    let best_of = |label: &str| {
        res.ranked
            .iter()
            .filter(|r| res.templates[r.candidate.template].family == label)
            .filter_map(|r| r.outcome.as_ref().ok().map(|e| e.score))
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let (s, o, t) = (best_of("obf+tc"), best_of("obf"), best_of("tc"));
    eprintln!("best log evidence: sum {s:.2}, obf {o:.2}, tc {t:.2}");
    assert!(matches!(res.best.kernel, KernelSpec::Sum(_)), "best is {:?}", res.best.kernel);
    assert!(s > o + 5.0 && s > t + 5.0, "sum {s}, obf {o}, tc {t}");
    // The truth lies inside the sum's template: the tuned optimum is at least as good.
    let true_cfg = KilcConfig::new(Some(layout), vec![Nonlinear::Coulomb], truth, alpha, gamma);
    let lp_true = log_evidence(&stats, &true_cfg).unwrap();
    assert!(s >= lp_true - 1e-6, "tuned sum {s} < true {lp_true}");
}
