//! Precision of the analytic gradients on the printer's ill-conditioned
//! regressor (cond(Phi) near 1e16), against fourth-order central differences
//! of the values (which come from the orthogonal factorisation and are exact
//! to ~1e-9 nats).
//!
//! At the printer's optimum the gradient is of the order 1e-2 in several
//! coordinates; a gradient formed through `M^T G_B` (the statistics' triangle
//! times the sensitivity to `B`) carried an error of that size there
//! (1.4e-2 in `log lambda_c` against a true 4.7e-3). The pulled-back form
//! (src/evidence/pullback.rs) must match the differences to 1e-4 absolute.
use kilc::config::KilcConfig;
use kilc::evidence::bank::{evaluate_objective_on, evaluate_with_gradient_objective_on, Objective};
use kilc::evidence::{Prepared, Statistics};
use kilc::kernel::{DcParams, FirLayout, KernelSpec, TcParams};

mod common;
use common::fd;

/// Ratio-form configurations (`gamma = 1`) on the printer's data: a DC
/// near the optimum the default search reaches (399/1, both decays near 1,
/// correlations near +-1) and a TC at 100/100 near its own optimum.
fn configs() -> Vec<KilcConfig> {
    let g = 1.42e-8;
    let dc = KernelSpec::Dc(DcParams {
        lambda_c: 1.36e8 / g,
        beta_c: 0.99995,
        rho_c: 0.92,
        lambda_ac: 6.9e9 / g,
        beta_ac: 0.9999,
        rho_ac: -0.97,
    });
    let tc = KernelSpec::Tc(TcParams { lambda_c: 1e9 / g, beta_c: 0.99, lambda_ac: 1e9 / g, beta_ac: 0.95 });
    let nl = vec![kilc::basis::Nonlinear::Coulomb];
    vec![
        KilcConfig::new(Some(FirLayout { n_ac: 399, n_c: 1 }), nl.clone(), dc, 0.0239 / g, 1.0),
        KilcConfig::new(Some(FirLayout { n_ac: 100, n_c: 100 }), nl, tc, 0.0239 / g, 1.0),
    ]
}

#[test]
fn evidence_and_criteria_gradients_match_central_differences_on_the_printer() {
    let (exp, first) = common::printer::first_trial();
    let cl = exp.model.closed_loop();
    for cfg in configs() {
        let stats = Statistics::from_trials(&cl, exp.model.sample_time, &cfg.basis(), std::slice::from_ref(&first)).unwrap();
        let prepared = Prepared::new(&stats);
        let hypers = cfg.hyperparameters();
        let x0: Vec<f64> = hypers.iter().map(|h| h.coord()).collect();
        let at = |x: &[f64]| cfg.with_values(&hypers.iter().zip(x).map(|(h, &v)| h.transform.value(v)).collect::<Vec<_>>());
        for objective in [Objective::EVIDENCE, Objective::Gcv, Objective::Sure { sigma2: 1.42e-8 }] {
            let g = evaluate_with_gradient_objective_on(&prepared, &at(&x0), objective).unwrap().gradient.unwrap();
            let f = |x: &[f64]| evaluate_objective_on(&prepared, &at(x), objective).unwrap().score;
            for i in 0..x0.len() {
                let d = fd::central4(f, &x0, i, 1e-3);
                assert!(
                    (g[i] - d).abs() <= 1e-4 + 1e-4 * d.abs(),
                    "{} {objective:?}: d / d {} analytic {:.6e}, central differences {d:.6e}",
                    cfg.kernel.label(),
                    hypers[i].name,
                    g[i]
                );
            }
        }
    }
}
