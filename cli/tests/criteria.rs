//! The criteria beside the evidence (issue 24): residual, `tr H`, GCV and
//! SURE against the N-space formulas with the hat matrix formed explicitly,
//! for every family and a sum; their gradients against central
//! differences; trial cross-validation against separate posteriors per
//! left-out trial; `kilc-tune evidence --json`'s `criteria` object against
//! the library; and SURE's unbiasedness for the next trial's squared error
//! over noise realisations (with a check that the same statistic rejects
//! the plain residual and a wrong noise variance).
use faer::linalg::solvers::DenseSolveCore;
use faer::Mat;
use kilc::basis::Nonlinear;
use kilc::config::KilcConfig;
use kilc::data::Trial;
use kilc::evidence::criteria::{criteria, trial_cv, with_gradient, with_trials};
use kilc::evidence::{posterior, Statistics, TrialSignals};
use kilc::kernel::grad::{from_unconstrained, to_unconstrained};
use kilc::kernel::{build, DcParams, FirLayout, IdentityParams, KernelSpec, SsParams, SumParams, TcParams};

#[path = "../../tests/common/mod.rs"]
mod common;
use common::lcg::Lcg;
use common::runner::s;
use common::small_loop::{closed_loop, reference, trials, MODEL};

const TS: f64 = 1e-3;

fn obf() -> KernelSpec {
    common::fixtures::obf_example()
}

fn tc() -> KernelSpec {
    KernelSpec::Tc(TcParams { lambda_c: 0.6, beta_c: 0.7, lambda_ac: 0.2, beta_ac: 0.5 })
}

/// One configuration of every family, and a sum.
fn configs() -> Vec<KilcConfig> {
    let kernels = vec![
        tc(),
        KernelSpec::Dc(DcParams { lambda_c: 0.5, beta_c: 0.75, rho_c: 0.4, lambda_ac: 0.3, beta_ac: 0.6, rho_ac: -0.2 }),
        KernelSpec::Ss(SsParams { lambda_c: 0.8, beta_c: 0.7, lambda_ac: 0.4, beta_ac: 0.6 }),
        obf(),
        KernelSpec::Identity(IdentityParams { lambda: 0.3 }),
        KernelSpec::Sum(SumParams { terms: vec![obf(), tc()] }),
    ];
    kernels
        .into_iter()
        .map(|k| KilcConfig::new(Some(FirLayout { n_ac: 3, n_c: 8 }), vec![Nonlinear::Coulomb, Nonlinear::Velocity], k, 0.02, 0.01))
        .collect()
}

/// `Phi = J Psi(r)` of stacked trials (rows: samples of all trials).
fn regressor(cfg: &KilcConfig, trials: &[TrialSignals]) -> Mat<f64> {
    let cl = closed_loop();
    let per: Vec<Vec<Vec<f64>>> = trials.iter().map(|t| cl.apply_sp_columns(&cfg.basis().columns(&t.r, TS))).collect();
    let n: usize = trials.iter().map(|t| t.y.len()).sum();
    let p = cfg.basis().n_theta();
    let mut phi = Mat::<f64>::zeros(n, p);
    let mut row = 0;
    for cols in &per {
        for i in 0..cols[0].len() {
            for (j, col) in cols.iter().enumerate() {
                phi[(row, j)] = col[i];
            }
            row += 1;
        }
    }
    phi
}

/// `K` by the kernel's defining formula (not its factor), with `alpha I` for the nonlinear block.
fn prior_matrix(cfg: &KilcConfig) -> Mat<f64> {
    let layout = cfg.fir().expect("FIR block");
    let kf = build(&cfg.kernel, layout).expect("kernel").matrix();
    let (nf, p) = (layout.n_taps(), cfg.basis().n_theta());
    Mat::from_fn(p, p, |i, j| {
        if i < nf && j < nf {
            kf[(i, j)]
        } else if i == j {
            cfg.alpha
        } else {
            0.0
        }
    })
}

fn stacked_y(trials: &[TrialSignals]) -> Vec<f64> {
    trials.iter().flat_map(|t| t.y.iter().copied()).collect()
}

/// The N-space quantities: `H = Phi K Phi^T Sigma^-1` formed explicitly.
struct Oracle {
    residual: f64,
    trace_hat: f64,
    theta: Vec<f64>,
}

fn oracle(cfg: &KilcConfig, trials: &[TrialSignals]) -> Oracle {
    let phi = regressor(cfg, trials);
    let k = prior_matrix(cfg);
    let n = phi.nrows();
    let pkp = &phi * &k * phi.transpose();
    let mut sigma = pkp.clone();
    for i in 0..n {
        sigma[(i, i)] += cfg.gamma;
    }
    let sinv = sigma.partial_piv_lu().inverse();
    let h = &pkp * &sinv;
    let y = stacked_y(trials);
    let yv = Mat::from_fn(n, 1, |i, _| y[i]);
    let fit = &h * &yv;
    let residual = (0..n).map(|i| (y[i] - fit[(i, 0)]).powi(2)).sum();
    let trace_hat = (0..n).map(|i| h[(i, i)]).sum();
    let theta = &k * phi.transpose() * &sinv * &yv;
    Oracle { residual, trace_hat, theta: (0..theta.nrows()).map(|i| theta[(i, 0)]).collect() }
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-300)
}

fn stats_of(cfg: &KilcConfig, trials: &[TrialSignals]) -> Statistics {
    Statistics::from_trials(&closed_loop(), TS, &cfg.basis(), trials).expect("statistics")
}

#[test]
fn criteria_match_the_explicit_hat_matrix_for_every_family_and_a_sum() {
    let data = trials(3, 1, 70);
    let n = 70.0;
    for cfg in configs() {
        let name = cfg.kernel.family();
        let stats = stats_of(&cfg, &data);
        let sigma2 = 0.004;
        let c = criteria(&stats, &cfg, Some(sigma2)).expect("criteria");
        let o = oracle(&cfg, &data);
        let gcv = n * o.residual / (n - o.trace_hat).powi(2);
        let sure = o.residual + 2.0 * sigma2 * o.trace_hat;
        for (what, got, want) in
            [("residual", c.residual, o.residual), ("trace_hat", c.trace_hat, o.trace_hat), ("gcv", c.gcv, gcv), ("sure", c.sure, sure)]
        {
            assert!(rel(got, want) < 1e-10, "{name}: {what} {got} vs N-space {want} ({:.1e})", rel(got, want));
        }
        assert_eq!(c.sigma2, sigma2);
        assert!(c.trial_cv.is_none());
        // The default sigma^2 is the configuration's gamma.
        let d = criteria(&stats, &cfg, None).unwrap();
        assert_eq!(d.sigma2, cfg.gamma);
        assert!(rel(d.sure, o.residual + 2.0 * cfg.gamma * o.trace_hat) < 1e-10, "{name}: default sure");
        // The effective number of parameters lies between 0 and the rank.
        assert!(c.trace_hat > 0.0 && c.trace_hat < cfg.basis().n_theta() as f64, "{name}: tr H {}", c.trace_hat);
        // The gradient path (the kernel's own factor, not the compressed one) gives the same values.
        let (cg, _) = with_gradient(&stats, &cfg, Some(sigma2)).unwrap();
        for (a, b) in [(cg.residual, c.residual), (cg.trace_hat, c.trace_hat), (cg.gcv, c.gcv), (cg.sure, c.sure)] {
            assert!(rel(a, b) < 1e-11, "{name}: gradient path {a} vs {b}");
        }
    }
}

#[test]
fn criteria_depend_only_on_the_ratio_of_prior_and_noise() {
    let data = trials(5, 1, 60);
    for cfg in configs() {
        let ratio = cfg.scaled(1.0 / cfg.gamma);
        let a = criteria(&stats_of(&cfg, &data), &ratio.scaled(1e-6), Some(0.01)).unwrap();
        let b = criteria(&stats_of(&cfg, &data), &ratio.scaled(3.0), Some(0.01)).unwrap();
        for (what, x, y) in [("residual", a.residual, b.residual), ("trace_hat", a.trace_hat, b.trace_hat), ("gcv", a.gcv, b.gcv)] {
            assert!(rel(x, y) < 1e-9, "{}: {what} {x} vs {y}", cfg.kernel.family());
        }
    }
}

/// The configuration at coordinates `x` (kernel coordinates, log alpha, log gamma).
fn at(cfg: &KilcConfig, x: &[f64]) -> KilcConfig {
    let nk = to_unconstrained(&cfg.kernel).len();
    let mut c = cfg.clone();
    c.kernel = from_unconstrained(&cfg.kernel, &x[..nk]).expect("kernel coordinates");
    c.alpha = x[nk].exp();
    c.gamma = x[nk + 1].exp();
    c
}

#[test]
fn gradients_match_central_differences() {
    let data = trials(9, 2, 50);
    let sigma2 = 0.003;
    for cfg in configs() {
        let name = cfg.kernel.family();
        let stats = stats_of(&cfg, &data);
        let (_, grad) = with_gradient(&stats, &cfg, Some(sigma2)).expect("gradient");
        let mut x: Vec<f64> = to_unconstrained(&cfg.kernel).into_iter().map(|(_, v)| v).collect();
        x.push(cfg.alpha.ln());
        x.push(cfg.gamma.ln());
        assert_eq!(grad.names.len(), x.len(), "{name}: {:?}", grad.names);
        assert_eq!(grad.names.last().map(String::as_str), Some("log_gamma"));
        let h = 1e-5;
        let eval = |xs: &[f64]| criteria(&stats, &at(&cfg, xs), Some(sigma2)).expect("criteria");
        for which in ["residual", "trace_hat", "gcv", "sure"] {
            let g = match which {
                "residual" => &grad.residual,
                "trace_hat" => &grad.trace_hat,
                "gcv" => &grad.gcv,
                _ => &grad.sure,
            };
            let pick = |c: kilc::evidence::Criteria| match which {
                "residual" => c.residual,
                "trace_hat" => c.trace_hat,
                "gcv" => c.gcv,
                _ => c.sure,
            };
            let scale = g.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            assert!(scale > 0.0, "{name}: {which} gradient is zero");
            for i in 0..x.len() {
                let (mut xp, mut xm) = (x.clone(), x.clone());
                xp[i] += h;
                xm[i] -= h;
                let fd = (pick(eval(&xp)) - pick(eval(&xm))) / (2.0 * h);
                let err = (fd - g[i]).abs();
                assert!(
                    err < 1e-6 * scale + 1e-7 * g[i].abs().max(fd.abs()),
                    "{name}: d {which} / d {}: analytic {} vs central difference {fd} (scale {scale:.3e})",
                    grad.names[i],
                    g[i]
                );
            }
        }
    }
}

#[test]
fn trial_cv_matches_separate_posteriors_per_left_out_trial() {
    let data = trials(21, 3, 45);
    let cl = closed_loop();
    for cfg in configs() {
        let name = cfg.kernel.family();
        let per: Vec<Statistics> = data.iter().map(|t| stats_of(&cfg, std::slice::from_ref(t))).collect();
        let cv = trial_cv(&per, &cfg).expect("trial cv");
        let mut want_sqrt = 0.0;
        let mut want_nspace = 0.0;
        for j in 0..data.len() {
            let others: Vec<TrialSignals> = data.iter().enumerate().filter(|(i, _)| *i != j).map(|(_, t)| t.clone()).collect();
            // What `learn` on the other trials computes.
            let post = posterior(&stats_of(&cfg, &others), &cfg).expect("posterior");
            // The N-space posterior mean on the other trials.
            let theta_n = oracle(&cfg, &others).theta;
            let fit = |theta: &[f64]| -> f64 {
                let pred = cl.apply_sp(&cfg.basis().apply(&data[j].r, TS, theta));
                data[j].y.iter().zip(&pred).map(|(y, p)| (y - p).powi(2)).sum()
            };
            want_sqrt += fit(&post.theta);
            want_nspace += fit(&theta_n);
        }
        assert!(rel(cv, want_sqrt) < 1e-10, "{name}: trial CV {cv} vs separate posteriors {want_sqrt}");
        assert!(rel(cv, want_nspace) < 1e-9, "{name}: trial CV {cv} vs N-space posteriors {want_nspace}");
        // with_trials: the criteria of all trials together, and the CV.
        let c = with_trials(&per, &cfg, None).unwrap();
        assert_eq!(c.trial_cv, Some(cv));
        let o = oracle(&cfg, &data);
        assert!(rel(c.residual, o.residual) < 1e-10, "{name}: combined residual {} vs {}", c.residual, o.residual);
        assert!(rel(c.trace_hat, o.trace_hat) < 1e-10, "{name}: combined tr H {} vs {}", c.trace_hat, o.trace_hat);
    }
    // One trial is not enough.
    let cfg = &configs()[0];
    assert!(trial_cv(&[stats_of(cfg, &data[..1])], cfg).is_err());
}

// ---------------------------------------------------------------- the CLI

fn run(args: &[String]) -> (Option<i32>, String, String) {
    let r = common::runner::run(args);
    (r.code, r.stdout, r.stderr)
}

/// Equal up to a few units in the last place (JSON round trip).
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 4.0 * f64::EPSILON * a.abs().max(b.abs())
}

#[test]
fn evidence_json_prints_the_librarys_criteria() {
    let dir = tempfile::tempdir().expect("tempdir");
    let model = dir.path().join("model.toml");
    std::fs::write(&model, MODEL).unwrap();
    let cfg = configs().remove(0);
    let config = dir.path().join("config.json");
    std::fs::write(&config, cfg.to_json()).unwrap();
    let cl = closed_loop();
    let data = trials(33, 2, 80);
    let mut files = Vec::new();
    let mut signals = Vec::new();
    for (i, t) in data.iter().enumerate() {
        // A logged feedforward, so that Y = e + J f is formed by the command.
        let f: Vec<f64> = t.r.iter().map(|x| 0.1 * x).collect();
        let jf = cl.apply_sp(&f);
        let e: Vec<f64> = t.y.iter().zip(&jf).map(|(y, g)| y - g).collect();
        let trial =
            Trial { origin: format!("t{i}"), r: t.r.clone(), e: e.clone(), f: f.clone(), t: None, y: None, u: None, warnings: vec![] };
        let path = dir.path().join(format!("trial{i}.csv"));
        std::fs::write(&path, trial.to_csv()).unwrap();
        files.push(path);
        signals.push(kilc::pipeline::trial_signals(&cl, &t.r, &e, &f));
    }
    let args = |n: usize, extra: &[&str]| -> Vec<String> {
        let mut a = vec!["evidence".to_string(), "--model".into(), s(&model), "--config".into(), s(&config), "--json".into()];
        for f in &files[..n] {
            a.push("--data".into());
            a.push(s(f));
        }
        a.extend(extra.iter().map(|x| x.to_string()));
        a
    };
    // One trial, default sigma^2: no trial_cv.
    let (code, out, err) = run(&args(1, &[]));
    assert_eq!(code, Some(0), "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect("JSON");
    assert!(v["log_evidence"].is_f64() && v["n_samples"].as_u64() == Some(80) && v["n_theta"].is_u64(), "{out}");
    let c = &v["criteria"];
    let lib = criteria(&Statistics::from_trials(&cl, TS, &cfg.basis(), &signals[..1]).unwrap(), &cfg, None).unwrap();
    for (key, want) in
        [("gcv", lib.gcv), ("sure", lib.sure), ("sigma2", lib.sigma2), ("trace_hat", lib.trace_hat), ("residual", lib.residual)]
    {
        let got = c[key].as_f64().unwrap_or_else(|| panic!("criteria.{key} missing: {out}"));
        assert!(close(got, want), "criteria.{key}: CLI {got} vs library {want}");
    }
    assert!(c.get("trial_cv").is_none(), "{out}");
    assert_eq!(lib.sigma2, cfg.gamma);
    // Two trials and --noise-variance: trial_cv present, SURE at the given sigma^2.
    let (code, out, err) = run(&args(2, &["--noise-variance", "0.002"]));
    assert_eq!(code, Some(0), "{err}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect("JSON");
    let c = &v["criteria"];
    let stats = Statistics::from_trials(&cl, TS, &cfg.basis(), &signals).unwrap();
    let lib = criteria(&stats, &cfg, Some(0.002)).unwrap();
    let per: Vec<Statistics> =
        signals.iter().map(|t| Statistics::from_trials(&cl, TS, &cfg.basis(), std::slice::from_ref(t)).unwrap()).collect();
    let cv = trial_cv(&per, &cfg).unwrap();
    for (key, want) in [
        ("gcv", lib.gcv),
        ("sure", lib.sure),
        ("sigma2", 0.002),
        ("trace_hat", lib.trace_hat),
        ("residual", lib.residual),
        ("trial_cv", cv),
    ] {
        let got = c[key].as_f64().unwrap_or_else(|| panic!("criteria.{key} missing: {out}"));
        assert!(close(got, want), "criteria.{key}: CLI {got} vs library {want}");
    }
    assert!(rel(lib.sure, lib.residual + 2.0 * 0.002 * lib.trace_hat) < 1e-14);
    // A bad noise variance is one error line naming the flag.
    let (code, out, err) = run(&args(1, &["--noise-variance=-1"]));
    assert_eq!(code, Some(2), "{err}");
    assert!(out.is_empty() && err.starts_with("error:") && err.contains("--noise-variance") && err.trim().lines().count() == 1, "{err}");
}

// ------------------------------------------------------ SURE's unbiasedness

/// The paired differences `a_i - b_i`: their mean and its standard error.
fn paired_mean_and_se(a: &[f64], b: &[f64]) -> (f64, f64) {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let n = d.len() as f64;
    let mean = d.iter().sum::<f64>() / n;
    let var = d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

#[test]
fn sure_is_unbiased_for_the_next_trials_squared_error() {
    // A known FIR (no nonlinear columns) behind the closed loop, known white
    // noise, and hyperparameters held fixed over the realisations: Mallows'
    // C_p, ||Y - H Y||^2 + 2 sigma^2 tr H with the true sigma^2, has the
    // expectation of ||Phi theta0 + e_new - Phi theta*||^2 for any fixed
    // linear smoother H (here the posterior mean's, at a gamma that is not
    // the true noise variance).
    let n = 80;
    let sigma = 0.05;
    let sigma2 = sigma * sigma;
    let cfg = KilcConfig::new(Some(FirLayout { n_ac: 3, n_c: 8 }), vec![], tc(), 1.0, 4.0 * sigma2);
    let p = cfg.basis().n_theta();
    let mut g = Lcg(2024);
    let r = reference(&mut g, n);
    let probe = [TrialSignals { r: r.clone(), y: vec![0.0; n] }];
    let phi = regressor(&cfg, &probe);
    // theta0: a decaying, oscillating response with a small anti-causal part.
    let theta0: Vec<f64> = (0..p).map(|i| 0.9f64.powi(i as i32) * (0.7 * i as f64).cos()).collect();
    let clean: Vec<f64> = (0..n).map(|t| (0..p).map(|j| phi[(t, j)] * theta0[j]).sum()).collect();
    let realisations = 200;
    let (mut sure, mut sure_4x, mut residual, mut next_error) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut trace = Vec::new();
    for _ in 0..realisations {
        let y: Vec<f64> = clean.iter().map(|c| c + sigma * g.box_muller()).collect();
        let data = [TrialSignals { r: r.clone(), y }];
        let stats = stats_of(&cfg, &data);
        let c = criteria(&stats, &cfg, Some(sigma2)).expect("criteria");
        let c4 = criteria(&stats, &cfg, Some(4.0 * sigma2)).expect("criteria at 4 sigma^2");
        let theta = posterior(&stats, &cfg).expect("posterior").theta;
        let fit: Vec<f64> = (0..n).map(|t| (0..p).map(|j| phi[(t, j)] * theta[j]).sum()).collect();
        // The next trial on the same reference: new noise, the same theta*.
        let err: f64 = (0..n).map(|t| (clean[t] + sigma * g.box_muller() - fit[t]).powi(2)).sum();
        sure.push(c.sure);
        sure_4x.push(c4.sure);
        residual.push(c.residual);
        next_error.push(err);
        trace.push(c.trace_hat);
    }
    // H does not depend on the data: tr H is the same in every realisation,
    // and strictly between 0 and p (a smoother, not a projection).
    let tr = trace[0];
    assert!(trace.iter().all(|t| rel(*t, tr) < 1e-9), "tr H varies: {trace:?}");
    assert!(tr > 1.0 && tr < p as f64 - 0.5, "tr H = {tr} of p = {p}");
    let mean_error = next_error.iter().sum::<f64>() / realisations as f64;
    let (d, se) = paired_mean_and_se(&sure, &next_error);
    assert!(se > 0.0 && se < 0.1 * mean_error, "standard error {se} against the mean error {mean_error}");
    assert!(d.abs() < 3.0 * se, "mean SURE - next-trial error = {d:.4e}, standard error {se:.4e} (mean error {mean_error:.4e})");
    // The statistic can fail: the residual alone (bias -2 sigma^2 tr H) and
    // SURE at four times the noise variance (bias +6 sigma^2 tr H) are rejected.
    let (d_res, se_res) = paired_mean_and_se(&residual, &next_error);
    assert!(d_res.abs() > 3.0 * se_res, "the residual was not rejected: mean difference {d_res:.4e}, standard error {se_res:.4e}");
    assert!(rel(d_res, -2.0 * sigma2 * tr) < 0.5, "residual's bias {d_res:.4e} against -2 sigma^2 tr H = {:.4e}", -2.0 * sigma2 * tr);
    let (d_4x, se_4x) = paired_mean_and_se(&sure_4x, &next_error);
    assert!(d_4x.abs() > 3.0 * se_4x, "SURE at 4 sigma^2 was not rejected: mean difference {d_4x:.4e}, standard error {se_4x:.4e}");
}
