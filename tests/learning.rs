//! The KILC update and its special cases: ILCBF as least squares, lifted ILC,
//! learning matrices against the N-space formula, and the printer comparison.
use faer::linalg::solvers::DenseSolveCore;
use faer::Mat;
use kilc::basis::{Basis, Nonlinear};
use kilc::config::KilcConfig;
use kilc::evidence::{posterior, PriorFactor, Statistics, TrialSignals};
use kilc::experiment::{run_methods, Experiment};
use kilc::kernel::{FirLayout, IdentityParams, KernelSpec, TcParams};
use kilc::learning::{convergence, dense_regressor, learning_matrices};

mod common;

/// The printer experiment and the error of a trial with zero feedforward (noise seed 3).
fn printer_trial() -> (Experiment, Vec<f64>) {
    (common::printer::experiment(), common::printer::bare_trial(3, None).e)
}

#[test]
fn ilcbf_is_plain_least_squares_on_the_printer() {
    let (exp, e) = printer_trial();
    let ts = exp.model.sample_time;
    let cl = exp.model.closed_loop();
    let cfg = KilcConfig::new(
        None,
        vec![Nonlinear::Acceleration, Nonlinear::Coulomb],
        KernelSpec::Identity(IdentityParams { lambda: 1.0 }),
        1.0,
        0.0,
    );
    let stats = Statistics::from_trials(&cl, ts, &cfg.basis(), &[TrialSignals { r: exp.reference.clone(), y: e.clone() }]).unwrap();
    let post = posterior(&stats, &cfg).unwrap();
    // Independent: normal equations of the 2-column regressor (well conditioned after column scaling).
    let phi = dense_regressor(&cl.apply_sp_columns(&cfg.basis().columns(&exp.reference, ts)));
    let d: Vec<f64> = (0..2).map(|j| (0..phi.nrows()).map(|i| phi[(i, j)].powi(2)).sum::<f64>().sqrt()).collect();
    let phis = Mat::from_fn(phi.nrows(), 2, |i, j| phi[(i, j)] / d[j]);
    let g = phis.transpose() * &phis;
    let b = phis.transpose() * Mat::from_fn(e.len(), 1, |i, _| e[i]);
    let x = g.partial_piv_lu().inverse() * b;
    for j in 0..2 {
        let want = x[(j, 0)] / d[j];
        assert!((post.theta[j] - want).abs() < 1e-9 * want.abs(), "theta[{j}] {} vs {want}", post.theta[j]);
    }
    assert!(post.log_evidence.is_none());
}

fn small_problem() -> (Mat<f64>, PriorFactor, f64) {
    let exp = Experiment::printer().unwrap();
    let cl = exp.model.closed_loop();
    let r: Vec<f64> = exp.reference.iter().step_by(20).cloned().collect();
    let basis = Basis { fir: Some(FirLayout { n_ac: 3, n_c: 5 }), nonlinear: vec![Nonlinear::Coulomb] };
    let phi = dense_regressor(&cl.apply_sp_columns(&basis.columns(&r, 0.02)));
    // Scales chosen so that the N-space reference is well conditioned (Phi entries ~ 1e-3).
    let spec = KernelSpec::Tc(TcParams { lambda_c: 1e4, beta_c: 0.8, lambda_ac: 1e3, beta_ac: 0.6 });
    let f = kilc::kernel::build(&spec, FirLayout { n_ac: 3, n_c: 5 }).unwrap().factor().unwrap();
    (phi, PriorFactor::new(Some(f), 1.0, 1), 1e-2)
}

#[test]
fn learning_matrices_match_the_nspace_formula() {
    let (phi, prior, gamma) = small_problem();
    let lm = learning_matrices(&phi, &prior, gamma).unwrap();
    let k = prior.kernel_matrix();
    let n = phi.nrows();
    let mut sigma = &phi * &k * phi.transpose();
    for i in 0..n {
        sigma[(i, i)] += gamma;
    }
    let l_ref = &k * phi.transpose() * sigma.partial_piv_lu().inverse();
    let scale = (0..l_ref.nrows()).flat_map(|i| (0..n).map(move |j| (i, j))).map(|(i, j)| l_ref[(i, j)].abs()).fold(0.0, f64::max);
    for i in 0..l_ref.nrows() {
        for j in 0..n {
            assert!((lm.l[(i, j)] - l_ref[(i, j)]).abs() < 1e-8 * scale, "L[{i},{j}] {} vs {}", lm.l[(i, j)], l_ref[(i, j)]);
        }
    }
    let q_ref = &l_ref * &phi;
    for i in 0..q_ref.nrows() {
        for j in 0..q_ref.ncols() {
            assert!((lm.q[(i, j)] - q_ref[(i, j)]).abs() < 1e-8);
        }
    }
    // Against the learning model itself the convergence matrix is exactly Q - L Phi = 0.
    let c = convergence(&lm, &phi, "self").unwrap();
    assert!(c.sigma_max < 1e-9 && c.spectral_radius < 1e-9);
    // Against a true plant with 1.2 times the gain: Q - 1.2 L Phi = -0.2 Q, so both
    // measures equal 0.2 times those of Q (an independent closed form).
    let phi_true = Mat::from_fn(phi.nrows(), phi.ncols(), |i, j| 1.2 * phi[(i, j)]);
    let c = convergence(&lm, &phi_true, "gain 1.2").unwrap();
    let sq = lm.q.singular_values().unwrap().into_iter().fold(0.0, f64::max);
    assert!((c.sigma_max - 0.2 * sq).abs() < 1e-9 * sq, "{} vs {}", c.sigma_max, 0.2 * sq);
}

#[test]
fn lifted_ilc_is_the_regularised_inverse_of_j() {
    // Psi = I: L = (J^T J + gamma I)^-1 J^T.
    let exp = Experiment::printer().unwrap();
    let j = exp.model.closed_loop().dense_sp(30);
    let j = Mat::from_fn(30, 30, |a, b| j[(a, b)] * 1e8);
    let gamma = 1e-3;
    let prior = PriorFactor::new(None, 1.0, 30);
    let lm = learning_matrices(&j, &prior, gamma).unwrap();
    let mut a = j.transpose() * &j;
    for i in 0..30 {
        a[(i, i)] += gamma;
    }
    let l_ref = a.partial_piv_lu().inverse() * j.transpose();
    for r in 0..30 {
        for c in 0..30 {
            // The normal-equations reference has condition ~1e8 here: 1e-6 is its accuracy.
            assert!(
                (lm.l[(r, c)] - l_ref[(r, c)]).abs() < 1e-6 * (1.0 + l_ref[(r, c)].abs()),
                "L[{r},{c}] {} vs {}",
                lm.l[(r, c)],
                l_ref[(r, c)]
            );
        }
    }
}

#[test]
fn kilc_with_the_paper_settings_beats_ilcbf_on_the_printer() {
    let mut exp = Experiment::printer().unwrap();
    exp.trials = 4;
    let runs = run_methods(&exp, &exp.model, &exp.methods, None).unwrap();
    let get = |n: &str| runs.iter().find(|r| r.name == n).unwrap();
    let (ilcbf, kilc) = (get("ilcbf"), get("kilc-paper"));
    assert_eq!(ilcbf.rmse[0], kilc.rmse[0], "the first trial is the same for every method");
    assert!(kilc.final_rmse < ilcbf.final_rmse, "KILC {} vs ILCBF {}", kilc.final_rmse, ilcbf.final_rmse);
    assert!(kilc.final_max_abs_error < ilcbf.final_max_abs_error);
    assert!(kilc.final_rmse < 0.05 * kilc.rmse[0], "learning reduced the error");
}
