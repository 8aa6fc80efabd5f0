//! Property tests (proptest) of the kernels and the evidence.
//!
//! * every kernel matrix is symmetric positive semi-definite for any valid
//!   hyperparameters (tc, dc, ss, obf with real poles and conjugate pairs, identity);
//! * the evidence does not depend on the order of the trials;
//! * `Y -> c Y`, `gamma -> c^2 gamma` and every kernel scale (the lambdas and
//!   `alpha`) `-> c^2` give `Sigma -> c^2 Sigma`, so the quadratic term is
//!   unchanged and `log det Sigma` grows by `N ln c^2`: `log p` changes by
//!   exactly `-N ln c` (the Jacobian of `Y -> c Y`);
//! * noise-free data of an exact model (`Y = Phi theta`, theta drawn from the
//!   prior, tiny gamma, well-conditioned `Phi`) give the generating theta back
//!   as posterior mean.
use faer::{Mat, Side};
use kilc::basis::{Basis, Nonlinear};
use kilc::config::KilcConfig;
use kilc::evidence::{log_evidence, posterior, PriorFactor, Statistics, TrialSignals};
use kilc::kernel::{build, DcParams, FirLayout, IdentityParams, KernelSpec, ObfParams, SsParams, SumParams, TcParams};
use kilc::model::Model;
use kilc::rng::Rng;
use proptest::prelude::*;

#[path = "../../tests/common/mod.rs"]
mod common;

fn config() -> ProptestConfig {
    // PROPTEST_CASES runs a longer campaign; the default keeps the file at a second or so.
    let cases = std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(48);
    ProptestConfig { cases, failure_persistence: None, ..ProptestConfig::default() }
}

/// A scale `10^u`, `u` uniform in `[lo, hi]`.
fn scale(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    (lo..hi).prop_map(|u| 10f64.powf(u))
}

/// A real pole or a conjugate pair, as the list entries of a configuration.
fn pole_group() -> impl Strategy<Value = Vec<[f64; 2]>> {
    prop_oneof![
        (-0.95f64..0.95).prop_map(|p| vec![[p, 0.0]]),
        (0.05f64..0.95, 0.05f64..3.09).prop_map(|(m, a)| vec![[m * a.cos(), m * a.sin()], [m * a.cos(), -m * a.sin()]]),
    ]
}

/// A side of an OBF kernel: pole list and a number of functions that never
/// ends inside a conjugate pair (`None`: one per pole).
fn obf_side() -> impl Strategy<Value = (Vec<[f64; 2]>, Option<usize>)> {
    (prop::collection::vec(pole_group(), 0..3), 0usize..7, any::<bool>()).prop_map(|(groups, g, default)| {
        let sizes: Vec<usize> = groups.iter().map(Vec::len).collect();
        let poles: Vec<[f64; 2]> = groups.into_iter().flatten().collect();
        let count = if default || sizes.is_empty() { None } else { Some((0..g + 1).map(|k| sizes[k % sizes.len()]).sum()) };
        (poles, count)
    })
}

/// Any valid kernel specification.
/// TC with log10 scales in `[-s, s]` and decay rates from `beta`.
fn tc(s: f64, beta: std::ops::Range<f64>) -> impl Strategy<Value = KernelSpec> {
    (scale(-s, s), beta.clone(), scale(-s, s), beta)
        .prop_map(|(lambda_c, beta_c, lambda_ac, beta_ac)| KernelSpec::Tc(TcParams { lambda_c, beta_c, lambda_ac, beta_ac }))
}

/// DC with log10 scales in `[-s, s]`, decay rates from `beta`, correlations from `rho`.
fn dc(s: f64, beta: std::ops::Range<f64>, rho: std::ops::Range<f64>) -> impl Strategy<Value = KernelSpec> {
    (scale(-s, s), beta.clone(), rho.clone(), scale(-s, s), beta, rho).prop_map(|(lambda_c, beta_c, rho_c, lambda_ac, beta_ac, rho_ac)| {
        KernelSpec::Dc(DcParams { lambda_c, beta_c, rho_c, lambda_ac, beta_ac, rho_ac })
    })
}

fn kernel_spec() -> impl Strategy<Value = KernelSpec> {
    let beta = || 1e-3f64..0.999;
    let rho = || -0.999f64..0.999;
    prop_oneof![
        tc(6.0, beta()),
        dc(6.0, beta(), rho()),
        (scale(-6.0, 6.0), beta(), scale(-6.0, 6.0), beta()).prop_map(|(lambda_c, beta_c, lambda_ac, beta_ac)| KernelSpec::Ss(SsParams {
            lambda_c,
            beta_c,
            lambda_ac,
            beta_ac
        })),
        (obf_side(), obf_side(), scale(-6.0, 6.0), prop::option::of(0.05f64..=1.0)).prop_map(|((c, fc), (ac, fa), lambda, decay)| {
            KernelSpec::Obf(ObfParams { causal_poles: c, anticausal_poles: ac, lambda, functions_c: fc, functions_ac: fa, decay })
        }),
        scale(-6.0, 6.0).prop_map(|lambda| KernelSpec::Identity(IdentityParams { lambda })),
    ]
}

/// A kernel specification whose prior is comfortably conditioned (for the
/// posterior-mean test, where `K^-1` enters the bias `gamma (Phi^T Phi)^-1 K^-1 theta`).
fn tame_kernel_spec() -> impl Strategy<Value = KernelSpec> {
    let beta = || 0.5f64..0.95;
    prop_oneof![
        tc(2.0, beta()),
        dc(2.0, beta(), -0.5f64..0.5),
        (scale(-2.0, 2.0), 0.6f64..0.9, scale(-2.0, 2.0), 0.6f64..0.9)
            .prop_map(|(lambda_c, beta_c, lambda_ac, beta_ac)| KernelSpec::Ss(SsParams { lambda_c, beta_c, lambda_ac, beta_ac })),
        (obf_side(), obf_side(), scale(-2.0, 2.0), prop::option::of(0.3f64..=1.0)).prop_map(|((c, fc), (ac, fa), lambda, decay)| {
            KernelSpec::Obf(ObfParams { causal_poles: c, anticausal_poles: ac, lambda, functions_c: fc, functions_ac: fa, decay })
        }),
        scale(-2.0, 2.0).prop_map(|lambda| KernelSpec::Identity(IdentityParams { lambda })),
    ]
}

fn layout() -> impl Strategy<Value = FirLayout> {
    (0usize..9, 0usize..13).prop_map(|(n_ac, n_c)| FirLayout { n_ac, n_c })
}

fn nonlinear() -> impl Strategy<Value = Vec<Nonlinear>> {
    prop::sample::subsequence(vec![Nonlinear::Coulomb, Nonlinear::Velocity, Nonlinear::Acceleration], 0..=2)
}

/// Every kernel scale (the lambdas) multiplied by `f`.
fn scaled_kernel(spec: &KernelSpec, f: f64) -> KernelSpec {
    let mut s = spec.clone();
    match &mut s {
        KernelSpec::Tc(TcParams { lambda_c, lambda_ac, .. })
        | KernelSpec::Dc(DcParams { lambda_c, lambda_ac, .. })
        | KernelSpec::Ss(SsParams { lambda_c, lambda_ac, .. }) => {
            *lambda_c *= f;
            *lambda_ac *= f;
        }
        KernelSpec::Obf(ObfParams { lambda, .. }) | KernelSpec::Identity(IdentityParams { lambda }) => *lambda *= f,
        KernelSpec::Sum(SumParams { terms }) => terms.iter_mut().for_each(|t| *t = scaled_kernel(t, f)),
    }
    s
}

/// A random regressor (columns) and data of `n` samples.
fn random_problem(seed: u64, n: usize, p: usize) -> (Vec<Vec<f64>>, Vec<f64>) {
    let mut g = Rng::new(seed);
    let cols = (0..p).map(|_| (0..n).map(|_| g.normal()).collect()).collect();
    let y = (0..n).map(|_| g.normal()).collect();
    (cols, y)
}

fn basis_of(cfg: &KilcConfig) -> Basis {
    cfg.basis()
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs()).max(1.0)
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn kernel_matrices_are_symmetric_psd(spec in kernel_spec(), layout in layout()) {
        let k = build(&spec, layout).map_err(|e| TestCaseError::fail(format!("{spec:?}: {e}")))?;
        let m = k.matrix();
        let n = layout.n_taps();
        prop_assert_eq!((m.nrows(), m.ncols()), (n, n));
        let max = (0..n).flat_map(|i| (0..n).map(move |j| (i, j))).map(|(i, j)| m[(i, j)].abs()).fold(0.0, f64::max);
        prop_assert!(max.is_finite(), "{:?}: non-finite entry", spec);
        for i in 0..n {
            for j in 0..i {
                prop_assert!((m[(i, j)] - m[(j, i)]).abs() <= 1e-12 * max, "{:?}: K[{},{}] != K[{},{}]", spec, i, j, j, i);
            }
        }
        let ev = m.self_adjoint_eigenvalues(Side::Lower).map_err(|e| TestCaseError::fail(format!("{e:?}")))?;
        let lo = ev.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = ev.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        prop_assert!(lo >= -1e-10 * hi.max(0.0), "{:?} on {:?}: eigenvalues {} .. {}", spec, layout, lo, hi);
    }

    #[test]
    fn evidence_is_invariant_to_trial_order(
        seed in any::<u64>(),
        lengths in prop::collection::vec(60usize..160, 2..5),
        perm_seed in any::<u64>(),
        lambda in scale(-1.0, 2.0),
        beta in 0.5f64..0.95,
        noise in scale(-4.0, -1.0),
    ) {
        let model = Model::from_toml_str(kilc::experiment::PRINTER_MODEL, "p").map_err(|e| TestCaseError::fail(e.to_string()))?;
        let cl = model.closed_loop();
        let ts = model.sample_time;
        let layout = FirLayout { n_ac: 4, n_c: 5 };
        let basis = Basis { fir: Some(layout), nonlinear: vec![Nonlinear::Coulomb, Nonlinear::Velocity] };
        let mut g = Rng::new(seed);
        let theta: Vec<f64> = (0..basis.n_theta()).map(|_| g.normal()).collect();
        let trials: Vec<TrialSignals> = lengths
            .iter()
            .map(|&n| {
                // A random walk: excites every tap and has a velocity of both signs.
                let mut x = 0.0;
                let r: Vec<f64> = (0..n).map(|_| { x += 1e-3 * g.normal(); x }).collect();
                let clean = cl.apply_sp(&basis.apply(&r, ts, &theta));
                let s = (clean.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt().max(1e-300);
                let y = clean.iter().map(|v| v + noise * s * g.normal()).collect();
                TrialSignals { r, y }
            })
            .collect();
        // A deterministic permutation that is not the identity.
        let mut order: Vec<usize> = (0..trials.len()).collect();
        let mut h = Rng::new(perm_seed);
        for i in (1..order.len()).rev() {
            order.swap(i, (h.next_u64() % (i as u64 + 1)) as usize);
        }
        if order.iter().enumerate().all(|(i, &o)| i == o) {
            order.reverse();
        }
        let shuffled: Vec<TrialSignals> = order.iter().map(|&i| trials[i].clone()).collect();
        let a = Statistics::from_trials(&cl, ts, &basis, &trials).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let b = Statistics::from_trials(&cl, ts, &basis, &shuffled).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(a.n_samples, b.n_samples);
        let y2: f64 = trials.iter().flat_map(|t| t.y.iter()).map(|v| v * v).sum();
        let gamma = (noise * noise).max(1e-6) * y2 / a.n_samples as f64;
        let spec = KernelSpec::Tc(TcParams { lambda_c: lambda, beta_c: beta, lambda_ac: lambda, beta_ac: beta });
        let cfg = KilcConfig::new(Some(layout), basis.nonlinear.clone(), spec, 1.0, gamma);
        let la = log_evidence(&a, &cfg).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let lb = log_evidence(&b, &cfg).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert!(close(la, lb, 1e-10), "order {:?}: {} vs {}", order, la, lb);
    }

    #[test]
    fn evidence_scaling_is_the_jacobian(
        seed in any::<u64>(),
        spec in kernel_spec(),
        layout in (0usize..5, 0usize..6).prop_map(|(n_ac, n_c)| FirLayout { n_ac, n_c }),
        nl in nonlinear(),
        alpha in scale(-3.0, 3.0),
        gamma in scale(-3.0, 1.0),
        c in scale(-3.0, 3.0),
    ) {
        let cfg = KilcConfig::new(Some(layout), nl, spec.clone(), alpha, gamma);
        let basis = basis_of(&cfg);
        let n = 3 * basis.n_theta() + 20;
        let (cols, y) = random_problem(seed, n, basis.n_theta());
        let yc: Vec<f64> = y.iter().map(|v| c * v).collect();
        let stats = Statistics::from_columns(&basis, &cols, &y).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let stats_c = Statistics::from_columns(&basis, &cols, &yc).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let c2 = c * c;
        let cfg_c = KilcConfig::new(Some(layout), cfg.nonlinear.clone(), scaled_kernel(&spec, c2), alpha * c2, gamma * c2);
        let lp = match log_evidence(&stats, &cfg) {
            Ok(v) => v,
            // A kernel whose closed-form factor fails (an ss kernel at an extreme beta)
            // is a reported failure, not a number; the scaled one must fail too.
            Err(e) => {
                prop_assert!(log_evidence(&stats_c, &cfg_c).is_err(), "{:?}: only the unscaled case failed: {}", spec, e);
                return Ok(());
            }
        };
        let lp_c = log_evidence(&stats_c, &cfg_c).map_err(|e| TestCaseError::fail(format!("{spec:?}: {e}")))?;
        let expect = lp - n as f64 * c.ln();
        prop_assert!(close(lp_c, expect, 1e-9), "{:?}, c = {}: {} vs {} (lp = {})", spec, c, lp_c, expect, lp);
    }

    #[test]
    fn noise_free_exact_model_gives_theta_back(
        seed in any::<u64>(),
        spec in tame_kernel_spec(),
        layout in (0usize..5, 0usize..7).prop_map(|(n_ac, n_c)| FirLayout { n_ac, n_c }),
        nl in nonlinear(),
        alpha in scale(-1.0, 1.0),
    ) {
        let cfg0 = KilcConfig::new(Some(layout), nl, spec.clone(), alpha, 1.0);
        let basis = basis_of(&cfg0);
        let p = basis.n_theta();
        let n = 4 * p + 20;
        let (cols, _) = random_problem(seed, n, p);
        let prior = PriorFactor::from_config(&cfg0).map_err(|e| TestCaseError::fail(format!("{spec:?}: {e}")))?;
        let mut g = Rng::new(seed ^ 0x9e37_79b9_7f4a_7c15);
        let z: Vec<f64> = (0..prior.w.ncols()).map(|_| g.normal()).collect();
        let theta: Vec<f64> = (0..p).map(|i| (0..z.len()).map(|j| prior.w[(i, j)] * z[j]).sum()).collect();
        let norm = theta.iter().map(|v| v * v).sum::<f64>().sqrt();
        prop_assume!(norm > 0.0);
        let phi = Mat::from_fn(n, p, |i, j| cols[j][i]);
        let y: Vec<f64> = (0..n).map(|i| (0..p).map(|j| phi[(i, j)] * theta[j]).sum()).collect();
        let y_ms = y.iter().map(|v| v * v).sum::<f64>() / n as f64;
        let cfg = KilcConfig { gamma: 1e-16 * y_ms, ..cfg0 };
        let stats = Statistics::from_columns(&basis, &cols, &y).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let post = posterior(&stats, &cfg).map_err(|e| TestCaseError::fail(format!("{spec:?}: {e}")))?;
        let err = post.theta.iter().zip(&theta).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
        prop_assert!(err <= 1e-6 * norm, "{:?}: |theta* - theta| = {} for |theta| = {}", spec, err, norm);
    }
}

/// A data set without excitation (a constant reference) is refused with one
/// clear error line by `evidence`, `learn` and `tune`, not answered with a
/// meaningless optimum.
#[test]
fn constant_reference_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let model = dir.path().join("model.toml");
    std::fs::write(&model, kilc::experiment::PRINTER_MODEL).expect("write model");
    let data = dir.path().join("still.csv");
    let mut g = Rng::new(3);
    let mut csv = String::from("r,e,f\n");
    for _ in 0..300 {
        csv.push_str(&format!("0.1,{:e},0\n", 1e-6 * g.normal()));
    }
    std::fs::write(&data, csv).expect("write data");
    let config = dir.path().join("config.json");
    std::fs::write(
        &config,
        r#"{"n_ac": 5, "n_c": 5, "nonlinear": ["coulomb"], "kernel": {"family": "identity", "lambda": 1.0}, "gamma": 1e-10}"#,
    )
    .expect("write config");
    let space = dir.path().join("space.toml");
    std::fs::write(&space, "families = [\"tc\"]\nn_ac = [5]\nn_c = [5]\npoints = 8\nrefine = 0\n").expect("write space");
    let (m, d, c, s) = (model.display().to_string(), data.display().to_string(), config.display().to_string(), space.display().to_string());
    let out = dir.path().join("out");
    let o = out.display().to_string();
    let ff = dir.path().join("ff.csv").display().to_string();
    let runs: Vec<Vec<&str>> = vec![
        vec!["evidence", "--model", &m, "--data", &d, "--config", &c],
        vec!["learn", "--model", &m, "--data", &d, "--config", &c, "--out", &ff, "--no-plots"],
        vec!["tune", "--model", &m, "--data", &d, "--space", &s, "--out", &o, "--backend", "cpu", "--quiet", "--no-plots"],
    ];
    for args in runs {
        let r = common::runner::command().args(&args).output().expect("spawn kilc-tune");
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {err}");
        let lines: Vec<&str> = err.lines().filter(|l| !l.starts_with("warning:")).collect();
        assert_eq!(lines.len(), 1, "{args:?}: {err}");
        assert!(lines[0].starts_with("error: ") && lines[0].contains("still.csv") && lines[0].contains("no excitation"), "{args:?}: {err}");
    }
    assert!(!out.exists() || std::fs::read_dir(&out).map(|mut d| d.next().is_none()).unwrap_or(true), "tune left output behind");
    assert!(!dir.path().join("ff.csv").exists(), "learn left output behind");
}
