//! Trial cross-validation as a criterion of the search (issue 24): the
//! search's score `-(N/2) ln(CV / N)` against `criteria::trial_cv` and
//! against separate posteriors learned on the other trials, for TC, DC and a
//! sum; its gradient against central differences (pulled back for TC, DC
//! and SS, the direct form for OBF + TC); a tune by trial CV on three trials
//! that wins on trial CV, and the evidence tune on the evidence; one trial,
//! and statistics without their trials, refused with the reason; and the
//! CLI's `tune --criterion trial-cv` writing CV into best.json.
use kilc::basis::{Basis, Nonlinear};
use kilc::config::KilcConfig;
use kilc::data::Trial;
use kilc::evidence::bank::{evaluate_objective_on, evaluate_on, evaluate_with_gradient_objective_on, Objective};
use kilc::evidence::criteria::{trial_cv, Criterion};
use kilc::evidence::source::Trials;
use kilc::evidence::trial_cv::Folds;
use kilc::evidence::{posterior, Prepared, Statistics, TrialSignals};
use kilc::kernel::{DcParams, FirLayout, KernelSpec, SsParams, SumParams, TcParams};
use kilc::tune::space::SearchSpace;
use kilc::tune::Tuner;
use std::sync::Arc;

#[path = "../../tests/common/mod.rs"]
mod common;
use common::fd;
use common::runner::s;
use common::small_loop::{closed_loop, trials, MODEL};

const TS: f64 = 1e-3;
const LAYOUT: FirLayout = FirLayout { n_ac: 3, n_c: 8 };

fn basis() -> Basis {
    Basis { fir: Some(LAYOUT), nonlinear: vec![Nonlinear::Coulomb] }
}

fn stats_of(basis: &Basis, data: &[TrialSignals]) -> Statistics {
    Statistics::from_trials(&closed_loop(), TS, basis, data).expect("statistics")
}

fn tc() -> KernelSpec {
    KernelSpec::Tc(TcParams { lambda_c: 60.0, beta_c: 0.7, lambda_ac: 20.0, beta_ac: 0.5 })
}

/// Ratio-form configurations (`gamma = 1`): TC, DC, SS, OBF + TC.
fn ratio_configs() -> Vec<KilcConfig> {
    [
        tc(),
        KernelSpec::Dc(DcParams { lambda_c: 50.0, beta_c: 0.75, rho_c: 0.4, lambda_ac: 30.0, beta_ac: 0.6, rho_ac: -0.2 }),
        KernelSpec::Ss(SsParams { lambda_c: 80.0, beta_c: 0.7, lambda_ac: 40.0, beta_ac: 0.6 }),
        KernelSpec::Sum(SumParams { terms: vec![common::fixtures::obf_example(), tc()] }),
    ]
    .into_iter()
    .map(|k| KilcConfig::new(Some(LAYOUT), vec![Nonlinear::Coulomb], k, 2.0, 1.0))
    .collect()
}

/// The combined statistics prepared with the folds of each trial's own.
fn prepared_with_folds(data: &[TrialSignals]) -> (Prepared, Vec<Statistics>) {
    let per: Vec<Statistics> = data.iter().map(|t| stats_of(&basis(), std::slice::from_ref(t))).collect();
    let mut prepared = Prepared::new(&stats_of(&basis(), data));
    prepared.folds = Some(Arc::new(Folds::new(&per).expect("folds")));
    (prepared, per)
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-300)
}

/// `sum_j ||Y_j - J Psi(r_j) theta_{-j}||^2` with `theta_{-j}` the posterior
/// mean learned (as `learn` does) on the other trials' signals, the
/// prediction simulated through the closed loop.
fn separate_posteriors_cv(cfg: &KilcConfig, data: &[TrialSignals]) -> f64 {
    let cl = closed_loop();
    (0..data.len())
        .map(|j| {
            let others: Vec<TrialSignals> = data.iter().enumerate().filter(|(i, _)| *i != j).map(|(_, t)| t.clone()).collect();
            let theta = posterior(&stats_of(&cfg.basis(), &others), cfg).expect("posterior").theta;
            let pred = cl.apply_sp(&cfg.basis().apply(&data[j].r, TS, &theta));
            data[j].y.iter().zip(&pred).map(|(y, p)| (y - p).powi(2)).sum::<f64>()
        })
        .sum()
}

#[test]
fn the_search_score_is_minus_half_n_log_of_the_trial_cv_over_n() {
    let data = trials(21, 3, 45);
    let (prepared, per) = prepared_with_folds(&data);
    let n = (3 * 45) as f64;
    for cfg in ratio_configs().into_iter().filter(|c| !matches!(c.kernel, KernelSpec::Ss(_))) {
        let name = cfg.kernel.label();
        let e = evaluate_objective_on(&prepared, &cfg, Objective::TrialCv).expect("score");
        let lib = trial_cv(&per, &cfg).expect("criteria::trial_cv");
        assert!(rel(e.score, -0.5 * n * (lib / n).ln()) < 1e-9, "{name}: score {} vs criteria::trial_cv {lib}", e.score);
        let cv = separate_posteriors_cv(&cfg, &data);
        assert!(rel(e.score, -0.5 * n * (cv / n).ln()) < 1e-9, "{name}: score {} vs separate posteriors' CV {cv}", e.score);
        assert!(rel(e.gamma, cv / n) < 1e-9, "{name}: gamma {} vs CV / N {}", e.gamma, cv / n);
        assert!(rel(prepared.folds.as_ref().unwrap().cv(&cfg).unwrap(), cv) < 1e-9, "{name}: Folds::cv");
        // With the gradient the value is the same.
        let g = evaluate_with_gradient_objective_on(&prepared, &cfg, Objective::TrialCv).expect("gradient");
        assert!(rel(g.score, e.score) < 1e-12, "{name}: {} vs {}", g.score, e.score);
    }
}

#[test]
fn the_trial_cv_gradient_matches_central_differences() {
    let data = trials(5, 3, 50);
    let (prepared, _) = prepared_with_folds(&data);
    for cfg in ratio_configs() {
        let hypers = cfg.hyperparameters();
        let x0: Vec<f64> = hypers.iter().map(|h| h.coord()).collect();
        let at = |x: &[f64]| cfg.with_values(&hypers.iter().zip(x).map(|(h, &v)| h.transform.value(v)).collect::<Vec<_>>());
        let g = evaluate_with_gradient_objective_on(&prepared, &at(&x0), Objective::TrialCv).unwrap().gradient.unwrap();
        assert_eq!(g.len(), x0.len(), "one entry per coordinate, none for gamma");
        assert!(g.iter().any(|v| v.abs() > 1e-3), "{}: the gradient is (near) zero: {g:?}", cfg.kernel.label());
        let f = |x: &[f64]| evaluate_objective_on(&prepared, &at(x), Objective::TrialCv).unwrap().score;
        fd::assert_gradient(f, &g, &x0, 1e-5, 2e-5, |i| format!("{} {}", cfg.kernel.label(), hypers[i].name));
    }
}

/// A TC-only space on the test structure, by `criterion`.
fn space(criterion: &str) -> SearchSpace {
    let text = format!(
        "families = [\"tc\"]\nsums = []\nn_ac = [3]\nn_c = [8]\nnonlinear = [\"coulomb\"]\npoints = 128\nrefine = 2\ncriterion = \"{criterion}\"\n"
    );
    SearchSpace::from_toml_str(&text, "test space").unwrap()
}

#[test]
fn a_trial_cv_tune_wins_on_trial_cv_and_an_evidence_tune_on_the_evidence() {
    let data = trials(8, 3, 60);
    let cl = closed_loop();
    let source = Trials { closed_loop: &cl, sample_time: TS, trials: &data };
    let stats = stats_of(&basis(), &data);
    let run = |criterion: &str| Tuner::new(&stats).source(&source).space(&space(criterion)).run().unwrap();
    let by_cv = run("trial-cv");
    let by_evidence = run("evidence");
    assert_eq!(by_cv.best.criterion, Some(Criterion::TrialCv));
    assert_eq!(by_cv.objective, Objective::TrialCv);
    // Each answer's trial CV and evidence, recomputed on statistics of its own structure.
    let cv_of = |c: &KilcConfig| {
        let per: Vec<Statistics> = data.iter().map(|t| stats_of(&c.basis(), std::slice::from_ref(t))).collect();
        trial_cv(&per, c).unwrap()
    };
    let ev_of = |c: &KilcConfig| kilc::evidence::log_evidence(&stats_of(&c.basis(), &data), c).unwrap();
    let (cv_cv, cv_ev) = (cv_of(&by_cv.best), cv_of(&by_evidence.best));
    assert!(cv_cv <= cv_ev * (1.0 + 1e-9), "trial CV of the trial-CV tune {cv_cv} > that of the evidence optimum {cv_ev}");
    let (ev_cv, ev_ev) = (ev_of(&by_cv.best), ev_of(&by_evidence.best));
    assert!(ev_ev >= ev_cv - 1e-6, "evidence of the evidence tune {ev_ev} < that of the trial-CV optimum {ev_cv}");
    assert!(cv_ev > cv_cv * (1.0 + 1e-6) || ev_ev > ev_cv + 1e-4, "the two tunes ended at the same point");
    // best.json's fields: CV in Y^2, the evidence beside it, and gamma* at the answer's ratios.
    assert!(rel(by_cv.best.criterion_value.unwrap(), cv_cv) < 1e-8, "{:?} vs {cv_cv}", by_cv.best.criterion_value);
    assert!((by_cv.best.log_evidence.unwrap() - ev_cv).abs() < 1e-6, "{:?} vs {ev_cv}", by_cv.best.log_evidence);
    let ratio = by_cv.best.scaled(1.0 / by_cv.best.gamma);
    let gamma_star = evaluate_on(&Prepared::new(&stats_of(&ratio.basis(), &data)), &ratio).unwrap().gamma;
    assert!(rel(by_cv.best.gamma, gamma_star) < 1e-8, "gamma {} vs gamma* {gamma_star}", by_cv.best.gamma);
    // No Laplace region or landscape by a criterion.
    assert!(by_cv.region.is_empty() && by_cv.landscape.is_none());
}

#[test]
fn trial_cv_needs_two_trials_and_their_own_statistics() {
    let data = trials(8, 3, 60);
    let cl = closed_loop();
    let stats1 = stats_of(&basis(), &data[..1]);
    let one = Trials { closed_loop: &cl, sample_time: TS, trials: &data[..1] };
    let err = Tuner::new(&stats1).source(&one).space(&space("trial-cv")).run().unwrap_err().to_string();
    assert!(err.contains("trial-cv") && err.contains("two or more trials") && err.contains("got 1"), "{err}");
    // Statistics alone (no trials to split them by).
    let stats = stats_of(&basis(), &data);
    let err = Tuner::new(&stats).space(&space("trial-cv")).run().unwrap_err().to_string();
    assert!(err.contains("trial-cv") && err.contains("each trial"), "{err}");
    // Folds of one trial.
    let err = Folds::new(&[stats1]).unwrap_err().to_string();
    assert!(err.contains("two or more trials, got 1"), "{err}");
}

#[test]
fn the_cli_tunes_by_trial_cv_on_several_data_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let model = dir.path().join("model.toml");
    std::fs::write(&model, MODEL).unwrap();
    let space_file = dir.path().join("space.toml");
    std::fs::write(
        &space_file,
        "families = [\"tc\"]\nsums = []\nn_ac = [3]\nn_c = [8]\nnonlinear = [\"coulomb\"]\npoints = 64\nrefine = 1\n",
    )
    .unwrap();
    let cl = closed_loop();
    let data = trials(13, 3, 60);
    let mut files = Vec::new();
    let mut signals = Vec::new();
    for (i, t) in data.iter().enumerate() {
        let f = vec![0.0; t.r.len()];
        let trial =
            Trial { origin: format!("t{i}"), r: t.r.clone(), e: t.y.clone(), f: f.clone(), t: None, y: None, u: None, warnings: vec![] };
        let path = dir.path().join(format!("trial{i}.csv"));
        std::fs::write(&path, trial.to_csv()).unwrap();
        files.push(path);
        signals.push(kilc::pipeline::trial_signals(&cl, &t.r, &t.y, &f));
    }
    let args = |n: usize, out: &str| -> Vec<String> {
        let mut a = vec!["tune".to_string(), "--model".into(), s(&model), "--space".into(), s(&space_file)];
        for f in &files[..n] {
            a.push("--data".into());
            a.push(s(f));
        }
        a.extend(["--criterion", "trial-cv", "--no-plots", "--quiet", "--out"].map(String::from));
        a.push(s(&dir.path().join(out)));
        a
    };
    let r = common::runner::run(&args(3, "three"));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    let best = KilcConfig::load(&dir.path().join("three").join("best.json")).expect("best.json");
    assert_eq!(best.criterion, Some(Criterion::TrialCv));
    let per: Vec<Statistics> = signals.iter().map(|t| stats_of(&best.basis(), std::slice::from_ref(t))).collect();
    let cv = trial_cv(&per, &best).unwrap();
    assert!(rel(best.criterion_value.unwrap(), cv) < 1e-8, "criterion_value {:?} vs trial CV {cv}", best.criterion_value);
    assert!(best.log_evidence.is_some_and(f64::is_finite));
    // One data file: one error line naming the reason.
    let r = common::runner::run(&args(1, "one"));
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("two or more trials") && r.stderr.contains("got 1"), "{}", r.stderr);
}
