//! The criteria as the search scores them (issue 24): `-N/2 ln GCV` and
//! `-SURE / (2 sigma^2)` of a ratio-form configuration against the criteria
//! of the same configuration computed by `criteria` (another factor, the
//! compressed prior); their gradients against central differences; the
//! reported `gamma` against the evidence's profiled `gamma*`; and tunes by
//! GCV and by the evidence, each of which must win on its own criterion.
use kilc::config::KilcConfig;
use kilc::evidence::bank::{evaluate_objective_on, evaluate_on, evaluate_with_gradient_objective_on, Objective};
use kilc::evidence::criteria::{criteria, Criterion};
use kilc::evidence::source::StatisticsSource;
use kilc::evidence::Prepared;
use kilc::kernel::{DcParams, FirLayout, KernelSpec, SsParams, SumParams, TcParams};
use kilc::tune::space::SearchSpace;
use kilc::tune::Tuner;

mod common;
use common::fd;
use common::prior_data::Problem;

const LAYOUT: FirLayout = FirLayout { n_ac: 3, n_c: 12 };

fn problem() -> Problem {
    let truth = KernelSpec::Tc(TcParams { lambda_c: 2.0, beta_c: 0.8, lambda_ac: 0.5, beta_ac: 0.5 });
    Problem::new(&truth, LAYOUT, 240, 1.0, 1e-2, 31)
}

/// Ratio-form configurations (`gamma = 1`) of several families and a sum.
fn ratio_configs(p: &Problem) -> Vec<KilcConfig> {
    let tc = KernelSpec::Tc(TcParams { lambda_c: 200.0, beta_c: 0.75, lambda_ac: 40.0, beta_ac: 0.5 });
    [
        tc.clone(),
        KernelSpec::Dc(DcParams { lambda_c: 50.0, beta_c: 0.7, rho_c: 0.3, lambda_ac: 9.0, beta_ac: 0.6, rho_ac: -0.2 }),
        KernelSpec::Ss(SsParams { lambda_c: 80.0, beta_c: 0.7, lambda_ac: 10.0, beta_ac: 0.6 }),
        KernelSpec::Sum(SumParams { terms: vec![common::fixtures::obf_example(), tc] }),
    ]
    .into_iter()
    .map(|k| KilcConfig::new(Some(LAYOUT), p.nonlinear.clone(), k, 20.0, 1.0))
    .collect()
}

#[test]
fn search_scores_are_the_criteria_on_a_log_likelihood_scale() {
    let p = problem();
    let stats = p.statistics(&p.basis(LAYOUT)).unwrap();
    let prepared = Prepared::new(&stats);
    let n = stats.n_samples as f64;
    let sigma2 = 0.013;
    for cfg in ratio_configs(&p) {
        let name = cfg.kernel.label();
        let c = criteria(&stats, &cfg, Some(sigma2)).unwrap();
        let gcv = evaluate_objective_on(&prepared, &cfg, Objective::Gcv).unwrap();
        let sure = evaluate_objective_on(&prepared, &cfg, Objective::Sure { sigma2 }).unwrap();
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-300);
        assert!(rel(gcv.score, -0.5 * n * c.gcv.ln()) < 1e-10, "{name}: gcv score {} vs {}", gcv.score, -0.5 * n * c.gcv.ln());
        assert!(rel(sure.score, -c.sure / (2.0 * sigma2)) < 1e-10, "{name}: sure score {} vs {}", sure.score, -c.sure / (2.0 * sigma2));
        // gamma*: the evidence's profiled noise variance at the same ratios.
        let ev = evaluate_on(&prepared, &cfg).unwrap();
        assert!(
            rel(gcv.gamma, ev.gamma) < 1e-10 && rel(sure.gamma, ev.gamma) < 1e-10,
            "{name}: gamma {} {} vs {}",
            gcv.gamma,
            sure.gamma,
            ev.gamma
        );
        // With gradients the value is the same.
        let gg = evaluate_with_gradient_objective_on(&prepared, &cfg, Objective::Gcv).unwrap();
        assert!(rel(gg.score, gcv.score) < 1e-10, "{name}: {} vs {}", gg.score, gcv.score);
    }
}

#[test]
fn search_score_gradients_match_central_differences() {
    let p = problem();
    let prepared = Prepared::new(&p.statistics(&p.basis(LAYOUT)).unwrap());
    for cfg in ratio_configs(&p) {
        let hypers = cfg.hyperparameters();
        let x0: Vec<f64> = hypers.iter().map(|h| h.coord()).collect();
        let at = |x: &[f64]| cfg.with_values(&hypers.iter().zip(x).map(|(h, &v)| h.transform.value(v)).collect::<Vec<_>>());
        for objective in [Objective::Gcv, Objective::Sure { sigma2: 0.013 }] {
            let g = evaluate_with_gradient_objective_on(&prepared, &at(&x0), objective).unwrap().gradient.unwrap();
            assert_eq!(g.len(), x0.len(), "one entry per coordinate, none for gamma");
            let f = |x: &[f64]| evaluate_objective_on(&prepared, &at(x), objective).unwrap().score;
            fd::assert_gradient(f, &g, &x0, 1e-5, 2e-5, |i| format!("{} {objective:?} {}", cfg.kernel.label(), hypers[i].name));
        }
    }
}

/// A TC-only space on the problem's structure, by `criterion`.
fn space(criterion: &str) -> SearchSpace {
    let text = format!("families = [\"tc\"]\nsums = []\nn_ac = [3]\nn_c = [12]\npoints = 128\nrefine = 2\ncriterion = \"{criterion}\"\n");
    SearchSpace::from_toml_str(&text, "test space").unwrap()
}

#[test]
fn a_gcv_tune_wins_on_gcv_and_an_evidence_tune_on_the_evidence() {
    let p = problem();
    let stats = p.statistics(&p.basis(LAYOUT)).unwrap();
    let by_gcv = Tuner::new(&stats).space(&space("gcv")).run().unwrap().best;
    let by_evidence = Tuner::new(&stats).space(&space("evidence")).run().unwrap().best;
    assert_eq!(by_gcv.criterion, Some(Criterion::Gcv));
    assert_eq!(by_evidence.criterion, Some(Criterion::Evidence));
    // Each answer's criteria, recomputed independently of the search.
    let gcv_of = |c: &KilcConfig| criteria(&stats, c, None).unwrap().gcv;
    let ev_of = |c: &KilcConfig| kilc::evidence::log_evidence(&stats, c).unwrap();
    let (g_gcv, g_ev) = (gcv_of(&by_gcv), gcv_of(&by_evidence));
    assert!(g_gcv <= g_ev * (1.0 + 1e-9), "GCV of the GCV tune {g_gcv} > GCV of the evidence optimum {g_ev}");
    let (e_gcv, e_ev) = (ev_of(&by_gcv), ev_of(&by_evidence));
    assert!(e_ev >= e_gcv - 1e-6, "evidence of the evidence tune {e_ev} < that of the GCV optimum {e_gcv}");
    // best.json's fields are those values.
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
    assert!(rel(by_gcv.criterion_value.unwrap(), g_gcv) < 1e-8, "{:?} vs {g_gcv}", by_gcv.criterion_value);
    assert!((by_gcv.log_evidence.unwrap() - e_gcv).abs() < 1e-6, "{:?} vs {e_gcv}", by_gcv.log_evidence);
    // The two optima differ (else the test could not tell the criteria apart).
    assert!(g_ev > g_gcv * (1.0 + 1e-6) || e_ev > e_gcv + 1e-4, "the two tunes ended at the same point");
}

#[test]
fn a_sure_tune_takes_the_evidence_optimums_noise_variance() {
    let p = problem();
    let stats = p.statistics(&p.basis(LAYOUT)).unwrap();
    let by_evidence = Tuner::new(&stats).space(&space("evidence")).run().unwrap().best;
    let by_sure = Tuner::new(&stats).space(&space("sure")).run().unwrap().best;
    let sigma2 = by_sure.noise_variance.expect("SURE records its noise variance");
    assert!(
        (sigma2 - by_evidence.gamma).abs() <= 1e-9 * by_evidence.gamma,
        "sigma2 {sigma2} vs the evidence optimum's gamma {}",
        by_evidence.gamma
    );
    let sure_of = |c: &KilcConfig| criteria(&stats, c, Some(sigma2)).unwrap().sure;
    assert!(
        sure_of(&by_sure) <= sure_of(&by_evidence) * (1.0 + 1e-9),
        "SURE tune {} > evidence optimum {}",
        sure_of(&by_sure),
        sure_of(&by_evidence)
    );
    // A given noise variance is used as it is.
    let mut s = space("sure");
    s.noise_variance = Some(0.05);
    let fixed = Tuner::new(&stats).space(&s).run().unwrap().best;
    assert_eq!(fixed.noise_variance, Some(0.05));
}

#[test]
fn a_space_refuses_gamma_with_another_criterion_and_takes_trial_cv() {
    let bad = |text: &str| SearchSpace::from_toml_str(text, "test space").unwrap_err().to_string();
    assert!(bad("criterion = \"gcv\"\ngamma = 1e-10\n").contains("gamma"));
    assert!(bad("criterion = \"trial-cv\"\ngamma = 1e-10\n").contains("gamma"));
    assert!(bad("noise_variance = 1e-10\n").contains("noise_variance"));
    let cv = SearchSpace::from_toml_str("criterion = \"trial-cv\"\n", "test space").expect("trial-cv is a criterion of the search");
    assert_eq!(cv.objective(None).unwrap(), Objective::TrialCv);
    let unknown = bad("criterion = \"aic\"\n");
    assert!(unknown.contains("aic") && unknown.contains("gcv"), "{unknown}");
}

/// A TC-only space on the problem's structure with the nonlinear key given.
fn space_with_sets(nonlinear: &str, criterion: &str) -> SearchSpace {
    let text = format!(
        "families = [\"tc\"]\nsums = []\nn_ac = [3]\nn_c = [12]\npoints = 128\nrefine = 2\ncriterion = \"{criterion}\"\nnonlinear = {nonlinear}\n"
    );
    SearchSpace::from_toml_str(&text, "test space").unwrap()
}

#[test]
fn nonlinear_sets_are_searched_and_the_best_set_wins() {
    use kilc::basis::{Basis, Nonlinear};
    let p = problem();
    for criterion in ["evidence", "gcv"] {
        let both = space_with_sets("[[\"coulomb\"], [\"coulomb\", \"velocity\"], []]", criterion);
        assert_eq!(both.nonlinear.union(), vec![Nonlinear::Coulomb, Nonlinear::Velocity]);
        let stats = p.statistics(&Basis { fir: Some(LAYOUT), nonlinear: both.nonlinear.union() }).unwrap();
        let res = Tuner::new(&stats).space(&both).run().unwrap();
        // Each set tuned on its own, on statistics built for it alone.
        let single = |set: &str| {
            let s = space_with_sets(set, criterion);
            let st = p.statistics(&Basis { fir: Some(LAYOUT), nonlinear: s.nonlinear.union() }).unwrap();
            Tuner::new(&st).space(&s).run().unwrap()
        };
        let singles = [single("[\"coulomb\"]"), single("[\"coulomb\", \"velocity\"]"), single("[]")];
        let best_single = singles.iter().map(|r| r.score).fold(f64::NEG_INFINITY, f64::max);
        assert!((res.score - best_single).abs() < 1e-6 * best_single.abs().max(1.0), "{criterion}: {} vs {best_single}", res.score);
        let d = res.best.diagnostics.as_ref().unwrap();
        assert_eq!(d.nonlinear_sets.len(), 3, "{criterion}: {:?}", d.nonlinear_sets);
        for r in &singles {
            let row = d.nonlinear_sets.iter().find(|o| o.nonlinear == r.best.nonlinear).expect("every set listed");
            assert!(
                (row.score - r.score).abs() < 1e-6 * r.score.abs().max(1.0),
                "{criterion} {:?}: {} vs {}",
                r.best.nonlinear,
                row.score,
                r.score
            );
        }
        let winner = singles.iter().max_by(|a, b| a.score.total_cmp(&b.score)).unwrap();
        assert_eq!(res.best.nonlinear, winner.best.nonlinear, "{criterion}");
        // The evaluations of every set are counted (each set's statistics are a
        // re-triangularised subset, so its path may differ by rounding from a
        // search on statistics built for it alone: no exact count).
        let most = singles.iter().map(|r| r.evaluations).max().unwrap();
        assert!(res.evaluations > 2 * most, "{criterion}: {} evaluations for three searches of up to {most}", res.evaluations);
    }
}

#[test]
fn a_space_refuses_bad_nonlinear_sets() {
    let bad = |text: &str| SearchSpace::from_toml_str(text, "test space").unwrap_err().to_string();
    assert!(bad("nonlinear = [\"coulomb\", [\"velocity\"]]\n").contains("mixes"));
    assert!(bad("nonlinear = [[\"coulomb\", \"coulomb\"]]\n").contains("twice"));
    assert!(bad("nonlinear = [[\"coulomb\"], [\"coulomb\"]]\n").contains("repeats"));
    let unknown = bad("nonlinear = [[\"coulomb\"], [\"viscous\"]]\n");
    assert!(unknown.contains("viscous") && unknown.contains("velocity"), "{unknown}");
}
