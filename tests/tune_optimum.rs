//! The tuner's answer is the likelihood's optimum and says so: decay rates
//! outside the old default range, an impulse response longer than the default
//! structures, an optimum on a user-given bound, known and bounded noise, and
//! two seeds on the printer data.
use kilc::basis::Basis;
use kilc::config::KilcConfig;
use kilc::evidence::bank::{evaluate_noise_on, evaluate_with_gradient_noise_on, Noise};
use kilc::evidence::source::StatisticsSource;
use kilc::evidence::{log_evidence, Prepared, Statistics};
use kilc::kernel::{DcParams, FirLayout, KernelSpec, ObfParams, SumParams, TcParams};
use kilc::tune::space::SearchSpace;
use kilc::tune::{TuneResult, Tuner};

mod common;
use common::fd;
use common::prior_data::Problem;

fn space(text: &str) -> SearchSpace {
    SearchSpace::from_toml_str(text, "test space").unwrap()
}

fn best_beta_c(res: &TuneResult) -> f64 {
    match res.best.kernel {
        KernelSpec::Tc(TcParams { beta_c, .. }) => beta_c,
        ref k => panic!("best is {k:?}"),
    }
}

fn edges(res: &TuneResult) -> Vec<String> {
    res.best.diagnostics.as_ref().expect("diagnostics").edges.iter().map(|e| format!("{} ({})", e.name, e.reason)).collect()
}

/// `n` samples drawn from `truth` on `layout` (`alpha`, `gamma`, data seed
/// `data_seed`), tuned with TC alone on that structure (`points`, two
/// refinements, tuner seed `seed`): the tuned evidence is at least the
/// truth's and `beta_c` is on no edge; the tuned `beta_c`.
#[allow(clippy::too_many_arguments)]
fn tuned_decay(truth: KernelSpec, layout: FirLayout, n: usize, alpha: f64, gamma: f64, data_seed: u64, points: usize, seed: u64) -> f64 {
    let p = Problem::new(&truth, layout, n, alpha, gamma, data_seed);
    let stats = p.statistics(&p.basis(layout)).unwrap();
    let lp_true = log_evidence(&stats, &KilcConfig::new(Some(layout), p.nonlinear.clone(), truth, alpha, gamma)).unwrap();
    let (n_ac, n_c) = (layout.n_ac, layout.n_c);
    let s = space(&format!("families = [\"tc\"]\nsums = []\nn_ac = [{n_ac}]\nn_c = [{n_c}]\npoints = {points}\nrefine = 2\n"));
    let res = Tuner::new(&stats).space(&s).seed(seed).run().unwrap();
    let best = res.best.log_evidence.unwrap();
    assert!(best >= lp_true, "tuned {best} < true {lp_true}");
    assert!(!edges(&res).iter().any(|e| e.starts_with("beta_c")), "edges: {:?}", edges(&res));
    best_beta_c(&res)
}

#[test]
fn fast_decay_below_the_old_default_range_is_found() {
    let truth = KernelSpec::Tc(TcParams { lambda_c: 4.0, beta_c: 0.2, lambda_ac: 0.5, beta_ac: 0.5 });
    let bc = tuned_decay(truth, FirLayout { n_ac: 4, n_c: 30 }, 500, 2.0, 1e-3, 21, 128, 1);
    assert!((bc - 0.2).abs() < 0.15, "beta_c {bc} far from the true 0.2");
}

#[test]
fn slow_decay_above_0999_is_found() {
    let truth = KernelSpec::Tc(TcParams { lambda_c: 1.0, beta_c: 0.9998, lambda_ac: 0.5, beta_ac: 0.5 });
    let bc = tuned_decay(truth, FirLayout { n_ac: 2, n_c: 300 }, 1500, 1.0, 1e-4, 5, 96, 3);
    // One draw's likelihood need not peak above 0.999 itself, but it must be in the slow regime.
    assert!(bc > 0.99, "beta_c {bc}: the slow decay was not found");
}

#[test]
fn an_impulse_response_longer_than_the_default_structures_grows_the_fir() {
    // 201 causal taps matter (0.97^200 = 0.002 of the first tap's variance is
    // still far above the noise); the default orders stop at 100, and growing
    // doubles them (50, 100, 200, ...), so the true structure is reachable.
    let true_layout = FirLayout { n_ac: 2, n_c: 200 };
    let truth = KernelSpec::Tc(TcParams { lambda_c: 1.0, beta_c: 0.97, lambda_ac: 0.2, beta_ac: 0.5 });
    let (alpha, gamma) = (1.0, 1e-6);
    let p = Problem::new(&truth, true_layout, 1800, alpha, gamma, 8);
    let s = space("families = [\"tc\"]\nsums = []\nn_ac = [2]\npoints = 96\nrefine = 2\nmax_evaluations = 400000\n");
    let stats = p.statistics(&p.basis(FirLayout { n_ac: 2, n_c: 100 })).unwrap();
    let res = Tuner::new(&stats).source(&p).space(&s).seed(1).run().unwrap();
    let n_c = res.best.n_c.unwrap();
    assert!(n_c >= 200, "the FIR did not grow enough: n_c = {n_c}");
    let full = p.statistics(&p.basis(true_layout)).unwrap();
    let lp_true = log_evidence(&full, &KilcConfig::new(Some(true_layout), p.nonlinear.clone(), truth.clone(), alpha, gamma)).unwrap();
    let best = res.best.log_evidence.unwrap();
    assert!(best >= lp_true, "tuned {best} < true {lp_true} (n_c {n_c}): {:?}", res.best.diagnostics);
    let d = res.best.diagnostics.as_ref().unwrap();
    // n_ac = [2] is the user's list (reported as such); n_c is not on an edge.
    assert!(!d.structure_edges.iter().any(|e| e.starts_with("n_c")), "{:?}", d.structure_edges);
    assert!(d.structures.iter().any(|s| s[1] > 100), "{:?}", d.structures);
    // The answer is a stationary point: the criterion, a gradient norm
    // below 1e-4 relative to the log evidence (the Newton polish stops once a
    // step predicts less than 1e-5 nats; the rest is the gradient's rounding).
    assert!(d.gradient_norm < 1e-4 * best.abs(), "gradient norm {} at log evidence {best}", d.gradient_norm);
}

#[test]
fn an_optimum_on_a_user_given_bound_is_reported() {
    let layout = FirLayout { n_ac: 4, n_c: 40 };
    let truth = KernelSpec::Tc(TcParams { lambda_c: 4.0, beta_c: 0.95, lambda_ac: 0.5, beta_ac: 0.5 });
    let p = Problem::new(&truth, layout, 500, 2.0, 1e-3, 4);
    let stats = p.statistics(&p.basis(layout)).unwrap();
    let s = space("families = [\"tc\"]\nsums = []\nn_ac = [4]\nn_c = [40]\npoints = 64\nrefine = 1\nbeta = { min = 0.3, max = 0.8 }\n");
    let res = Tuner::new(&stats).space(&s).seed(1).run().unwrap();
    let bc = best_beta_c(&res);
    assert!((bc - 0.8).abs() < 1e-6, "beta_c {bc} should sit on the user's bound 0.8");
    let e = edges(&res);
    assert!(e.iter().any(|e| e == "beta_c (user range)"), "edges: {e:?}");
    assert!(res.best.diagnostics.as_ref().unwrap().warnings.iter().any(|w| w.contains("beta_c")));
}

#[test]
fn known_and_bounded_noise_match_the_evidence_of_the_same_configuration() {
    let layout = FirLayout { n_ac: 3, n_c: 20 };
    let truth = KernelSpec::Tc(TcParams { lambda_c: 2.0, beta_c: 0.8, lambda_ac: 0.5, beta_ac: 0.5 });
    let p = Problem::new(&truth, layout, 300, 1.0, 1e-2, 9);
    let stats = p.statistics(&p.basis(layout)).unwrap();
    let base = "families = [\"tc\"]\nsums = []\nn_ac = [3]\nn_c = [20]\npoints = 64\nrefine = 1\n";
    // Profiled, for the unconstrained gamma*.
    let free = Tuner::new(&stats).space(&space(base)).seed(1).run().unwrap();
    let g_star = free.best.gamma;
    for (extra, expect) in [
        (format!("gamma = {}", g_star * 3.0), g_star * 3.0),
        (format!("gamma = {{ min = {}, max = {} }}", g_star * 2.0, g_star * 5.0), g_star * 2.0),
    ] {
        let res = Tuner::new(&stats).space(&space(&format!("{base}{extra}\n"))).seed(1).run().unwrap();
        let b = &res.best;
        assert!((b.gamma - expect).abs() <= 1e-9 * expect, "{extra}: gamma {} vs {expect}", b.gamma);
        let lp = log_evidence(&stats, b).unwrap();
        assert!((lp - b.log_evidence.unwrap()).abs() < 1e-9 * lp.abs(), "{extra}: evidence {lp} vs tune {}", b.log_evidence.unwrap());
        assert!(lp < free.best.log_evidence.unwrap(), "{extra}: a constrained gamma cannot beat the profiled optimum");
    }
}

#[test]
fn gradient_at_a_fixed_noise_matches_central_differences() {
    let layout = FirLayout { n_ac: 3, n_c: 12 };
    let truth = KernelSpec::Tc(TcParams { lambda_c: 2.0, beta_c: 0.8, lambda_ac: 0.5, beta_ac: 0.5 });
    let p = Problem::new(&truth, layout, 200, 1.0, 1e-2, 12);
    let prepared = Prepared::new(&p.statistics(&p.basis(layout)).unwrap());
    let cfg = KilcConfig::new(
        Some(layout),
        p.nonlinear.clone(),
        KernelSpec::Dc(DcParams { lambda_c: 50.0, beta_c: 0.7, rho_c: 0.3, lambda_ac: 9.0, beta_ac: 0.6, rho_ac: -0.2 }),
        20.0,
        1.0,
    );
    let hypers = cfg.hyperparameters();
    let x0: Vec<f64> = hypers.iter().map(|h| h.coord()).collect();
    let at = |x: &[f64]| cfg.with_values(&hypers.iter().zip(x).map(|(h, &v)| h.transform.value(v)).collect::<Vec<_>>());
    for noise in [Noise::Fixed(0.02), Noise::Bounded { min: 1e-9, max: 1e-6 }] {
        let g = evaluate_with_gradient_noise_on(&prepared, &at(&x0), noise).unwrap().gradient.unwrap();
        let f = |x: &[f64]| evaluate_noise_on(&prepared, &at(x), noise).unwrap().score;
        fd::assert_gradient(f, &g, &x0, 1e-5, 2e-5, |i| format!("{noise:?} {}", hypers[i].name));
    }
}

#[test]
fn two_seeds_agree_on_the_printer_data() {
    let (exp, first) = common::printer::first_trial();
    let cl = exp.model.closed_loop();
    let signals = [first];
    let s = SearchSpace::default();
    let basis = Basis { fir: Some(FirLayout { n_ac: s.max_n_ac(), n_c: s.max_n_c() }), nonlinear: s.nonlinear.union() };
    let stats = Statistics::from_trials(&cl, exp.model.sample_time, &basis, &signals).unwrap();
    let source = kilc::evidence::source::Trials { closed_loop: &cl, sample_time: exp.model.sample_time, trials: &signals };
    let zeros = exp.model.plant.zeros();
    let lp: Vec<f64> = [1u64, 2]
        .iter()
        .map(|&seed| Tuner::new(&stats).source(&source).space(&s).zeros(&zeros).seed(seed).run().unwrap().best.log_evidence.unwrap())
        .collect();
    // The target: the same best log evidence within 0.01 nats.
    assert!((lp[0] - lp[1]).abs() < 0.01, "seeds disagree: {lp:?}");
    // Both are far beyond the default structures' best (7711 nats).
    assert!(lp.iter().all(|&v| v > 8600.0), "{lp:?}");
}

/// A one-function OBF kernel (rank 1 per side) with causal pole `xi`.
fn obf1(xi: f64, lambda: f64) -> KernelSpec {
    KernelSpec::Obf(ObfParams {
        causal_poles: vec![[xi, 0.0]],
        anticausal_poles: vec![[0.2, 0.0]],
        lambda,
        functions_c: Some(1),
        functions_ac: Some(1),
        decay: None,
    })
}

/// The best profiled evidence of a one-function-per-side OBF kernel with
/// poles `(causal, anti-causal)` over `lambda` on a log grid of `steps`
/// intervals from 1e-6 to 1e6, at the answer's `(gamma, alpha)` (ratios to gamma).
fn best_over_lambda(
    prepared: &Prepared,
    layout: FirLayout,
    nonlinear: &[kilc::basis::Nonlinear],
    poles: (&[[f64; 2]], &[[f64; 2]]),
    (g, a): (f64, f64),
    steps: usize,
) -> f64 {
    (0..=steps)
        .map(|j| {
            let lambda = 10f64.powf(-6.0 + 12.0 * j as f64 / steps as f64);
            let k = KernelSpec::Obf(ObfParams {
                causal_poles: poles.0.to_vec(),
                anticausal_poles: poles.1.to_vec(),
                lambda: lambda / g,
                functions_c: Some(1),
                functions_ac: Some(1),
                decay: None,
            });
            let cfg = KilcConfig::new(Some(layout), nonlinear.to_vec(), k, a / g, 1.0);
            evaluate_noise_on(prepared, &cfg, Noise::Profiled).map_or(f64::NEG_INFINITY, |e| e.score)
        })
        .fold(f64::NEG_INFINITY, f64::max)
}

#[test]
fn a_likelihood_with_two_basins_gives_the_better_one() {
    // The causal response holds two modes, 0.6^k and (-0.7)^k: a one-function
    // OBF kernel (one real pole) explains one of them, so its likelihood over
    // the pole has two basins, one near each mode.
    let layout = FirLayout { n_ac: 2, n_c: 40 };
    let truth = KernelSpec::Sum(SumParams { terms: vec![obf1(0.6, 1.0), obf1(-0.7, 0.6)] });
    let (alpha, gamma) = (1.0, 1e-3);
    let p = Problem::new(&truth, layout, 600, alpha, gamma, 9);
    let stats = p.statistics(&p.basis(layout)).unwrap();
    let s = space(
        "families = [\"obf\"]\nsums = []\nn_ac = [2]\nn_c = [40]\n[obf]\nmodel_zeros = false\nrandom_sets = 4\nrandom_poles = 1\nfunctions = [1]\n",
    );
    let res = Tuner::new(&stats).space(&s).seed(2).run().unwrap();
    let best = res.best.log_evidence.unwrap();
    let KernelSpec::Obf(ObfParams { ref anticausal_poles, .. }) = res.best.kernel else { panic!("best is {:?}", res.best.kernel) };
    let (g, a, pac) = (res.best.gamma, res.best.alpha, anticausal_poles.clone());
    // Brute force over (causal pole, lambda), the anti-causal pole and alpha at
    // the answer's values and gamma profiled: the profile over the pole.
    let prepared = Prepared::new(&stats);
    let profile: Vec<(f64, f64)> = (0..199)
        .map(|i| {
            let xi = -0.99 + 1.98 * i as f64 / 198.0;
            (xi, best_over_lambda(&prepared, layout, &p.nonlinear, (&[[xi, 0.0]], &pac), (g, a), 240))
        })
        .collect();
    // Two separated local maxima of the profile, far apart in nats: the test is about two basins.
    let peaks: Vec<(f64, f64)> = (1..profile.len() - 1)
        .filter(|&i| profile[i].1 > profile[i - 1].1 && profile[i].1 > profile[i + 1].1)
        .map(|i| profile[i])
        .collect();
    eprintln!("peaks {peaks:?}; tuned {best}: {:?}", res.best.kernel);
    assert!(peaks.iter().any(|p| p.0 > 0.3) && peaks.iter().any(|p| p.0 < -0.3), "not two basins: {peaks:?}");
    let grid_best = profile.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    assert!(best >= grid_best - 1e-6, "tuned {best} < brute force {grid_best}; peaks {peaks:?}");
    assert!(edges(&res).is_empty(), "edges: {:?}", edges(&res));
}

#[test]
fn held_poles_stay_at_their_seeds_and_the_weight_is_the_best_there() {
    // The two-mode data above; the space's poles, 0.3 causal and -0.2
    // anti-causal, lie at neither mode. Held, the answer keeps them exactly
    // and its lambda is the brute-force best at them; tuned, the poles move
    // to a mode and the evidence is higher.
    let layout = FirLayout { n_ac: 2, n_c: 40 };
    let truth = KernelSpec::Sum(SumParams { terms: vec![obf1(0.6, 1.0), obf1(-0.7, 0.6)] });
    let p = Problem::new(&truth, layout, 600, 1.0, 1e-3, 9);
    let stats = p.statistics(&p.basis(layout)).unwrap();
    let text = |hold: bool| {
        format!(
            "families = [\"obf\"]\nsums = []\nn_ac = [2]\nn_c = [40]\n[obf]\nmodel_zeros = false\nrandom_sets = 0\n\
             causal_poles = [[0.3, 0.0]]\nanticausal_poles = [[-0.2, 0.0]]\nfunctions = [1]\nhold_poles = {hold}\n"
        )
    };
    let poles = |res: &TuneResult| match res.best.kernel {
        KernelSpec::Obf(ObfParams { ref causal_poles, ref anticausal_poles, .. }) => (causal_poles[0][0], anticausal_poles[0][0]),
        ref k => panic!("best is {k:?}"),
    };
    let held = Tuner::new(&stats).space(&space(&text(true))).seed(1).run().unwrap();
    let (pc, pa) = poles(&held);
    assert!((pc - 0.3).abs() < 1e-12 && (pa + 0.2).abs() < 1e-12, "held poles moved to {pc}, {pa}");
    let (g, a, lp) = (held.best.gamma, held.best.alpha, held.best.log_evidence.unwrap());
    let prepared = Prepared::new(&stats);
    let grid_best = best_over_lambda(&prepared, layout, &p.nonlinear, (&[[0.3, 0.0]], &[[-0.2, 0.0]]), (g, a), 480);
    assert!(lp >= grid_best - 1e-6, "held answer {lp} < brute force over lambda {grid_best}");
    let tuned = Tuner::new(&stats).space(&space(&text(false))).seed(1).run().unwrap();
    let (tc, _) = poles(&tuned);
    assert!((tc - 0.3).abs() > 0.05, "tuned causal pole stayed at {tc}");
    assert!(
        tuned.best.log_evidence.unwrap() > lp + 1.0,
        "tuning the poles gained nothing: {} against {lp}",
        tuned.best.log_evidence.unwrap()
    );
}
