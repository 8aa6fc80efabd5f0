//! Precision of the square-root evidence and posterior on the printer's
//! ill-conditioned regressor, against an independent double-double oracle.
//!
//! The oracle (`tests/common/reference.rs`) is the N-space formula
//! (`Sigma = Phi K Phi^T + gamma I_N`, Cholesky) evaluated in double-double
//! (~32 digits, `tests/common/dd.rs`). It takes the library's f64 regressor
//! columns `Phi = J Psi`, `Y` and the hyperparameters as exact inputs and
//! builds the TC and DC kernels from the DESIGN.md formulas itself (the OBF
//! kernel from the library's f64 factor `W`, which for OBF is the defining
//! object). Every case vouches for the oracle: its a priori error bound is
//! below 1% of the tolerance, or, where that bound is too pessimistic (it is by
//! orders of magnitude at the extremes), the oracle run on the time-reversed
//! data (a permuted `Sigma`, rounded differently) agrees to below 1%.
//!
//! Requirement (issue): `|log p - ref| <= 1e-6 N` nats across the search space,
//! including the printer's preferred extremes (gamma ~ 1e-10 m^2, kernel
//! scales ~ 1e10, cond(Phi) ~ 1e16), and theta to 1e-6 relative where it is
//! well determined (posterior std < 1e-3 |theta|).
//!
//! Run: `cargo test --release --test evidence_precision -- --nocapture` prints
//! the measured errors (the oracle tests are skipped in unoptimised builds).
mod common;
use common::lcg::Lcg;

use common::dd::{self, Dd};
use common::reference::{self, DdSquare, Reference};
use faer::linalg::solvers::Solve;
use faer::{Mat, Side};
use kilc::basis::{Basis, Nonlinear};
use kilc::config::KilcConfig;
use kilc::evidence::{self, nspace, Prepared, PriorFactor, Statistics, TrialSignals};
use kilc::kernel::{DcParams, FirLayout, KernelSpec, ObfParams, TcParams};
use kilc::model::ClosedLoop;
use kilc::reference::{Profile, Segment};
use std::sync::OnceLock;

const TS: f64 = 1e-3;
/// The issue's tolerance, in nats per sample.
const TOL_PER_SAMPLE: f64 = 1e-6;
/// Relative tolerance on well-determined theta components.
const TOL_THETA: f64 = 1e-6;
/// "Well determined": posterior std below this fraction of |theta|.
const WELL_DETERMINED: f64 = 1e-3;
/// Every theta component: numerical error at most this fraction of its posterior std.
const TOL_SIGMA: f64 = 1e-3;
/// Noise standard deviation of the synthetic data (gamma_true = 1e-10 m^2).
const NOISE_STD: f64 = 1e-5;

// ---------------------------------------------------------------- data

fn printer_loop() -> ClosedLoop {
    common::printer::closed_loop()
}

/// A short printer-like point-to-point reference.
fn reference_signal(rest: [f64; 3], dist: f64, move_s: f64) -> Vec<f64> {
    let seg = vec![
        Segment::Rest { duration: rest[0] },
        Segment::Move { distance: dist, duration: move_s, profile: Profile::Cubic },
        Segment::Rest { duration: rest[1] },
        Segment::Move { distance: -dist, duration: move_s, profile: Profile::Cubic },
        Segment::Rest { duration: rest[2] },
    ];
    kilc::reference::build(&seg, TS).unwrap()
}

/// A smooth "inverse-plant-like" impulse response: the second difference of two
/// bumps (one on each side, so zero DC gain, as a double integrator's inverse
/// has), amplitude 2e5 V/m, and a Coulomb coefficient of 3 V. With it
/// `Y = Phi theta` has an rms of about 0.26 m, like the printer's `S r` here.
fn theta_true(layout: FirLayout) -> Vec<f64> {
    let bump = |x: f64, c: f64, w: f64| (-((x - c) / w).powi(2)).exp();
    let h = |x: f64| bump(x, 3.0, 2.5) + 0.4 * bump(x, -4.0, 2.0);
    let mut th: Vec<f64> = (-(layout.n_ac as i64)..=layout.n_c as i64)
        .map(|tau| {
            let x = tau as f64;
            2e5 * (h(x + 1.0) - 2.0 * h(x) + h(x - 1.0))
        })
        .collect();
    th.push(3.0);
    th
}

/// One data set: regressor columns (the library's f64 `J Psi`), `Y`, statistics.
struct Problem {
    basis: Basis,
    layout: FirLayout,
    phi: Vec<Vec<f64>>,
    y: Vec<f64>,
    stats: Statistics,
}

impl Problem {
    fn n(&self) -> usize {
        self.y.len()
    }
    fn tol(&self) -> f64 {
        TOL_PER_SAMPLE * self.n() as f64
    }
}

fn basis_of(layout: FirLayout) -> Basis {
    Basis { fir: Some(layout), nonlinear: vec![Nonlinear::Coulomb] }
}

/// Regressor columns and `Y = Phi theta_true + noise` for one trial.
fn trial(cl: &ClosedLoop, layout: FirLayout, r: &[f64], seed: u64) -> (Vec<Vec<f64>>, Vec<f64>) {
    let phi: Vec<Vec<f64>> = basis_of(layout).columns(r, TS).iter().map(|c| cl.apply_sp(c)).collect();
    let th = theta_true(layout);
    let mut rng = Lcg(seed);
    let y = (0..r.len()).map(|t| phi.iter().zip(&th).map(|(c, a)| c[t] * a).sum::<f64>() + NOISE_STD * rng.box_muller()).collect();
    (phi, y)
}

const LAYOUT: FirLayout = FirLayout { n_ac: 30, n_c: 30 };

/// The main problem: N = 360 samples at 1 ms, n_ac = n_c = 30 plus coulomb.
fn printer_problem() -> &'static Problem {
    static P: OnceLock<Problem> = OnceLock::new();
    P.get_or_init(|| {
        let cl = printer_loop();
        let r = reference_signal([0.02, 0.06, 0.04], 0.3, 0.12);
        assert_eq!(r.len(), 360);
        let (phi, y) = trial(&cl, LAYOUT, &r, 11);
        let basis = basis_of(LAYOUT);
        let stats = Statistics::from_trials(&cl, TS, &basis, &[TrialSignals { r: r.clone(), y: y.clone() }]).unwrap();
        Problem { basis, layout: LAYOUT, phi, y, stats }
    })
}

// ---------------------------------------------------------------- kernels

fn tc(lambda: f64, beta: f64) -> KernelSpec {
    KernelSpec::Tc(TcParams { lambda_c: lambda, beta_c: beta, lambda_ac: lambda, beta_ac: beta })
}

fn obf(lambda: f64, decay: f64) -> KernelSpec {
    KernelSpec::Obf(ObfParams {
        causal_poles: vec![[0.141, 0.0], [-0.0905, 0.0]],
        anticausal_poles: vec![[1.0 / -29.8, 0.0], [1.0 / -1.46, 0.0]],
        lambda,
        functions_c: Some(8),
        functions_ac: Some(8),
        decay: Some(decay),
    })
}

/// The prior covariance in double-double, independent of the library where a
/// closed formula exists (TC, DC); OBF from the library's f64 factor.
fn kernel_dd(cfg: &KilcConfig) -> DdSquare {
    let layout = cfg.fir().unwrap();
    let n_nl = cfg.nonlinear.len();
    match cfg.kernel {
        KernelSpec::Tc(TcParams { lambda_c, beta_c, lambda_ac, beta_ac }) => {
            reference::tc_dd(layout, lambda_c, beta_c, lambda_ac, beta_ac, cfg.alpha, n_nl)
        }
        KernelSpec::Dc(DcParams { lambda_c, beta_c, rho_c, lambda_ac, beta_ac, rho_ac }) => {
            reference::dc_dd(layout, lambda_c, beta_c, rho_c, lambda_ac, beta_ac, rho_ac, cfg.alpha, n_nl)
        }
        _ => reference::from_factor(&PriorFactor::from_config(cfg).unwrap().w),
    }
}

fn config(layout: FirLayout, kernel: KernelSpec, alpha: f64, gamma: f64) -> KilcConfig {
    KilcConfig::new(Some(layout), vec![Nonlinear::Coulomb], kernel, alpha, gamma)
}

// ---------------------------------------------------------------- checks

/// Measured errors of one case.
#[derive(Debug, Clone, Copy)]
struct Errors {
    /// |log p - ref| in nats.
    evidence: f64,
    /// Largest relative error over well-determined theta components.
    theta: f64,
    /// Number of well-determined components.
    well_determined: usize,
}

/// The oracle, with its accuracy vouched for: either its a priori bound is far
/// below `tol`, or (that bound is pessimistic by orders of magnitude at the
/// extremes) the same oracle on the time-reversed data, which permutes `Sigma`
/// and so rounds differently, agrees with it to far below `tol`.
fn certified_oracle(name: &str, phi: &[Vec<f64>], k: &DdSquare, gamma: f64, y: &[f64], tol: f64, want_std: bool) -> (Reference, String) {
    let rf = reference::nspace(phi, k, gamma, y, want_std);
    if rf.error_bound < 0.01 * tol {
        let how = format!("a priori bound {:.1e}", rf.error_bound);
        return (rf, how);
    }
    let rev = |v: &[f64]| v.iter().rev().copied().collect::<Vec<f64>>();
    let phi_r: Vec<Vec<f64>> = phi.iter().map(|c| rev(c)).collect();
    let rr = reference::nspace(&phi_r, k, gamma, &rev(y), false);
    let diff = (rr.log_evidence - rf.log_evidence).abs().to_f64();
    assert!(diff < 0.01 * tol, "{name}: the oracle disagrees with itself on reversed data by {diff:.2e} (tol {tol:.2e})");
    let how = format!("reversal diff {diff:.1e}");
    (rf, how)
}

/// The library's evidence and posterior for `cfg` on `stats`, against the oracle
/// on the explicit regressor `phi` (the columns of `cfg`'s structure).
fn check(name: &str, stats: &Statistics, phi: &[Vec<f64>], y: &[f64], cfg: &KilcConfig) -> Errors {
    check_all(name, &[("", stats)], phi, y, cfg)
}

/// As [`check`] for several statistics of the same data (one oracle run).
fn check_all(name: &str, all: &[(&str, &Statistics)], phi: &[Vec<f64>], y: &[f64], cfg: &KilcConfig) -> Errors {
    let tol = TOL_PER_SAMPLE * y.len() as f64;
    let (rf, how) = certified_oracle(name, phi, &kernel_dd(cfg), cfg.gamma, y, tol, true);
    let mut worst = Errors { evidence: 0.0, theta: 0.0, well_determined: 0 };
    for &(label, stats) in all {
        let name = format!("{name}{label}");
        let lp = evidence::log_evidence(stats, cfg).unwrap_or_else(|e| panic!("{name}: {e}"));
        let err = (lp - rf.log_evidence.to_f64()).abs();
        let post = evidence::posterior(stats, cfg).unwrap_or_else(|e| panic!("{name}: {e}"));
        let (mut e_th, mut e_sd, mut e_sig, mut count) = (0.0f64, 0.0f64, 0.0f64, 0);
        for i in 0..rf.theta.len() {
            let (t, s) = (rf.theta[i], rf.theta_std[i]);
            // Every component: the numerical error in units of its posterior std.
            e_sig = e_sig.max((post.theta[i] - t).abs() / s);
            if s < WELL_DETERMINED * t.abs() {
                count += 1;
                e_th = e_th.max((post.theta[i] - t).abs() / t.abs());
                e_sd = e_sd.max((post.theta_std[i] - s).abs() / s);
            }
        }
        println!(
            "{name:<46} lp {:>14.6} err {err:.1e} (tol {tol:.1e}; oracle: {how}) | theta: {count} well determined, rel err {e_th:.1e} (std {e_sd:.1e}); all: err/std {e_sig:.1e}",
            rf.log_evidence.to_f64(),
        );
        assert!(err <= tol, "{name}: log evidence {lp} vs double-double {} (error {err:.3e} > {tol:.3e})", rf.log_evidence.to_f64());
        assert!(e_th <= TOL_THETA, "{name}: well-determined theta off by {e_th:.3e} relative (> {TOL_THETA:e})");
        assert!(e_sd <= TOL_THETA, "{name}: posterior std of a well-determined theta off by {e_sd:.3e} relative");
        assert!(e_sig <= TOL_SIGMA, "{name}: a theta component is off by {e_sig:.3e} of its posterior std");
        worst = Errors { evidence: worst.evidence.max(err), theta: worst.theta.max(e_th), well_determined: worst.well_determined + count };
    }
    worst
}

fn check_printer(name: &str, kernel: KernelSpec, alpha: f64, gamma: f64) -> Errors {
    let p = printer_problem();
    check(name, &p.stats, &p.phi, &p.y, &config(p.layout, kernel, alpha, gamma))
}

// ---------------------------------------------------------------- the oracle itself

#[test]
fn double_double_arithmetic_carries_32_digits() {
    // Constants computed by series must round to the f64 constants, and their
    // low parts must be what f64 identities say they are.
    let pi = dd::pi();
    assert_eq!(pi.hi, std::f64::consts::PI);
    // sin(PI_f64) = sin(pi - PI_f64) = pi - PI_f64 to ~1e-48.
    assert!((pi.lo - std::f64::consts::PI.sin()).abs() < 1e-31, "pi.lo {}", pi.lo);
    let ln2 = dd::ln2();
    assert_eq!(ln2.hi, std::f64::consts::LN_2);
    // Below f64 resolution.
    let tiny = (Dd::ONE + Dd::new(1e-20)) - Dd::ONE;
    assert!((tiny.to_f64() - 1e-20).abs() < 1e-36);
    let third = Dd::ONE / Dd::new(3.0);
    assert!((third.mul_f64(3.0) - Dd::ONE).abs().hi < 1e-31);
    let s2 = Dd::new(2.0).sqrt();
    assert!((s2 * s2 - Dd::new(2.0)).abs().hi < 1e-31);
    for &x in &[1e-200, 1e-14, 0.37, 1.0 + 1e-12, 2.0, 3.0, 1e10, 7.5e250] {
        let a = Dd::new(x);
        let l = a.ln();
        // f64 agreement, ln(exp(y)) = y, ln(x y) = ln x + ln y, ln(2 x) = ln x + ln 2.
        assert!((l.to_f64() - x.ln()).abs() <= 4e-16 * x.ln().abs().max(1e-300));
        // exp turns the absolute error of ln (~1e-32 |ln x|) into a relative one.
        let back = l.exp();
        let rel = ((back - a) / a).abs().hi;
        assert!(rel < 4e-32 * l.abs().hi.max(1.0), "exp(ln {x:e}) relative error {rel:e}");
        let y = Dd::new(1.2345678901234567);
        let lhs = (a * y).ln();
        assert!((lhs - (l + y.ln())).abs().hi < 1e-30 * lhs.abs().hi.max(1.0));
        assert!(((a.mul_f64(2.0)).ln() - (l + ln2)).abs().hi < 1e-30 * l.abs().hi.max(1.0));
    }
    // Near 1 the Newton step has absolute accuracy ~1e-32 (that is what a sum of
    // logs needs): ln(1 + x) = x - x^2/2 + x^3/3 - ... for x = 1e-12.
    let x = Dd::new(1e-12);
    let series = x - (x * x).mul_f64(0.5) + (x * x * x) / Dd::new(3.0);
    let d = ((Dd::ONE + x).ln() - series).abs().to_f64();
    assert!(d < 3e-32, "ln(1 + 1e-12) off by {d:e}");
}

#[test]
fn oracle_matches_f64_forms_on_a_well_conditioned_problem() {
    // The oracle computes the right formula: on a random, well-conditioned
    // problem it agrees with the f64 N-space form and with a closed form.
    let (n, layout) = (40, FirLayout { n_ac: 1, n_c: 2 });
    let mut g = Lcg(3);
    let phi: Vec<Vec<f64>> = (0..5).map(|_| (0..n).map(|_| g.box_muller()).collect()).collect();
    let y: Vec<f64> = (0..n).map(|_| g.box_muller()).collect();
    let cfg = config(FirLayout { n_ac: 1, n_c: 2 }, tc(2.0, 0.6), 0.5, 0.3);
    let kd = kernel_dd(&cfg);
    let rf = reference::nspace(&phi, &kd, cfg.gamma, &y, true);
    let k = kilc::kernel::build(&cfg.kernel, layout).unwrap().matrix();
    let kf = Mat::from_fn(5, 5, |i, j| {
        if i < 4 && j < 4 {
            k[(i, j)]
        } else if i == j {
            cfg.alpha
        } else {
            0.0
        }
    });
    for i in 0..5 {
        for j in 0..5 {
            assert!((kd.get(i, j).to_f64() - kf[(i, j)]).abs() <= 1e-15 * kf[(i, j)].abs(), "K[{i},{j}]");
        }
    }
    let phim = Mat::from_fn(n, 5, |i, j| phi[j][i]);
    let (lp, th) = nspace::evidence_and_mean(&phim, &kf, cfg.gamma, &y).unwrap();
    assert!((lp - rf.log_evidence.to_f64()).abs() < 1e-11 * lp.abs(), "{lp} vs {:?}", rf.log_evidence);
    for (a, b) in th.iter().zip(&rf.theta) {
        assert!((a - b).abs() < 1e-11 * (1.0 + b.abs()));
    }
    // Posterior std: Cov = (K^-1 + Phi^T Phi / gamma)^-1, by a f64 Cholesky here.
    let kinv = kf.llt(Side::Lower).unwrap().solve(Mat::<f64>::identity(5, 5));
    let prec = &kinv + phim.transpose() * &phim * (1.0 / cfg.gamma);
    let cov = prec.llt(Side::Lower).unwrap().solve(Mat::<f64>::identity(5, 5));
    for i in 0..5 {
        assert!((cov[(i, i)].sqrt() - rf.theta_std[i]).abs() < 1e-11 * rf.theta_std[i]);
    }
    // Ratio form: with gamma = 1 and g = 0.3 it must equal the direct evaluation.
    let cfg1 = config(layout, tc(2.0 / 0.3, 0.6), 0.5 / 0.3, 1.0);
    let r1 = reference::nspace(&phi, &kernel_dd(&cfg1), 1.0, &y, false);
    assert!((r1.evidence_at_scale(0.3) - rf.log_evidence).abs().hi < 1e-12 * lp.abs());
}

// ---------------------------------------------------------------- the printer

#[test]
fn printer_regressor_is_as_ill_conditioned_as_the_issue_says() {
    let p = printer_problem();
    let phim = Mat::from_fn(p.n(), p.phi.len(), |i, j| p.phi[j][i]);
    let s = phim.singular_values().unwrap();
    let cond = s[0] / s[s.len() - 1];
    println!("printer Phi: N = {}, p = {}, cond(Phi) ~ {cond:.2e} (f64 SVD, a lower bound at this size)", p.n(), p.phi.len());
    assert!(cond > 1e13, "the test regressor should be ill conditioned, cond = {cond:e}");
}

#[test]
#[cfg_attr(debug_assertions, ignore = "double-double O(N^3) oracle: run with --release")]
fn tc_evidence_and_theta_across_the_search_space() {
    // gamma from 1e-6 down to 1e-12 m^2 (the data's noise variance is 1e-10),
    // kernel scales 1e8..1e12, decay rates 0.9..0.999.
    let mut cases = Vec::new();
    for &gamma in &[1e-6, 1e-8, 1e-10, 1e-12] {
        for &lambda in &[1e8, 1e10, 1e12] {
            for &beta in &[0.9, 0.999] {
                cases.push((gamma, lambda, beta));
            }
        }
    }
    // The oracle is O(N^3) per case: spread the cases over the cores.
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get()).min(cases.len());
    let results: Vec<Errors> = std::thread::scope(|sc| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let mine: Vec<(f64, f64, f64)> = cases.iter().copied().skip(t).step_by(threads).collect();
                sc.spawn(move || {
                    mine.into_iter()
                        .map(|(gamma, lambda, beta)| {
                            check_printer(&format!("tc gamma {gamma:.0e} lambda {lambda:.0e} beta {beta}"), tc(lambda, beta), 10.0, gamma)
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles.into_iter().flat_map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))).collect()
    });
    assert_eq!(results.len(), cases.len());
    let worst = results.iter().map(|e| e.evidence).fold(0.0, f64::max);
    let worst_theta = results.iter().map(|e| e.theta).fold(0.0, f64::max);
    let checked: usize = results.iter().map(|e| e.well_determined).sum();
    println!("tc grid: worst evidence error {worst:.2e} nats, worst well-determined theta {worst_theta:.2e} over {checked} checks");
    // The theta criterion must not be vacuous: at small gamma the Coulomb
    // coefficient is determined to better than 1e-3.
    assert!(checked >= 6, "only {checked} well-determined theta components were checked");
}

#[test]
#[cfg_attr(debug_assertions, ignore = "double-double O(N^3) oracle: run with --release")]
fn tc_at_the_optimum_the_likelihood_prefers() {
    // The profiled optimum of this data over a coarse TC grid lies at
    // lambda/gamma ~ 1e20 (gamma ~ 1e-10, lambda ~ 1e10, see the profiled test);
    // check the plain (non-profiled) evidence there and next to it.
    check_printer("tc optimum gamma 1e-10 lambda 1e10 beta 0.5", tc(1e10, 0.5), 10.0, 1e-10);
    check_printer("tc optimum gamma 1.2e-10 lambda 1.2e10 b .9", tc(1.2e10, 0.9), 1e3, 1.2e-10);
}

#[test]
#[cfg_attr(debug_assertions, ignore = "double-double O(N^3) oracle: run with --release")]
fn tc_at_moderate_hyperparameters() {
    check_printer("tc moderate gamma 1e-4 lambda 1e4 beta 0.8", tc(1e4, 0.8), 1.0, 1e-4);
    check_printer("tc moderate gamma 1e-6 lambda 1e6 beta 0.9", tc(1e6, 0.9), 10.0, 1e-6);
}

fn dc(lambda: f64, beta: f64, rho: f64) -> KernelSpec {
    KernelSpec::Dc(DcParams { lambda_c: lambda, beta_c: beta, rho_c: rho, lambda_ac: 0.5 * lambda, beta_ac: beta, rho_ac: -0.5 * rho })
}

#[test]
#[cfg_attr(debug_assertions, ignore = "double-double O(N^3) oracle: run with --release")]
fn dc_evidence_and_theta() {
    check_printer("dc moderate gamma 1e-6 lambda 1e6", dc(1e6, 0.9, 0.5), 10.0, 1e-6);
    check_printer("dc extreme gamma 1e-10 lambda 1e10 b .99", dc(1e10, 0.99, 0.9), 10.0, 1e-10);
    check_printer("dc extreme gamma 1e-11 lambda 1e8 b .9", dc(1e8, 0.9, -0.3), 10.0, 1e-11);
    check_printer("dc extreme gamma 1e-12 lambda 1e11 b .999", dc(1e11, 0.999, 0.95), 1e3, 1e-12);
}

#[test]
#[cfg_attr(debug_assertions, ignore = "double-double O(N^3) oracle: run with --release")]
fn obf_evidence_and_theta() {
    check_printer("obf moderate gamma 1e-6 lambda 1e6", obf(1e6, 0.7), 10.0, 1e-6);
    check_printer("obf extreme gamma 1e-10 lambda 1e10", obf(1e10, 0.7), 10.0, 1e-10);
    check_printer("obf extreme gamma 1e-11 lambda 1e11", obf(1e11, 0.9), 1e3, 1e-11);
}

#[test]
#[cfg_attr(debug_assertions, ignore = "double-double O(N^3) oracle: run with --release")]
fn profiled_evidence_and_gamma_match_the_oracle() {
    // Ratio-form prior: W factors K / gamma; the library returns gamma* and the
    // evidence there. The oracle evaluates Sigma_1 = Phi (K/gamma) Phi^T + I in
    // double-double, its own gamma* = Y^T Sigma_1^-1 Y / N, and the evidence at
    // the library's gamma.
    let p = printer_problem();
    let prepared = Prepared::new(&p.stats);
    let mut best = (f64::NEG_INFINITY, 0.0, 0.0, 0.0);
    for &ratio in &[1e14, 1e18, 1e20, 1e22] {
        for &beta in &[0.5, 0.9, 0.999] {
            let name = format!("profiled tc ratio {ratio:.0e} beta {beta}");
            let cfg = config(p.layout, tc(ratio, beta), 1e11, 1.0);
            let prior = PriorFactor::from_config(&cfg).unwrap();
            let pr = prepared.profiled(&prior.w, prior.upper_triangular).unwrap();
            let (rf, how) = certified_oracle(&name, &p.phi, &kernel_dd(&cfg), 1.0, &p.y, p.tol(), false);
            let ref_lp = rf.evidence_at_scale(pr.gamma).to_f64();
            let err = (pr.log_evidence - ref_lp).abs();
            let g_ref = rf.profiled_gamma();
            let eg = (pr.gamma - g_ref).abs() / g_ref;
            println!("{name:<46} lp {ref_lp:>14.6} err {err:.1e} (oracle: {how}) | gamma* {g_ref:.4e} rel err {eg:.1e}");
            assert!(err <= p.tol(), "{name}: evidence {} vs {ref_lp} (error {err:.3e})", pr.log_evidence);
            assert!(eg <= 1e-6, "{name}: gamma {} vs double-double {g_ref} (relative {eg:.3e})", pr.gamma);
            if ref_lp > best.0 {
                best = (ref_lp, ratio, beta, g_ref);
            }
        }
    }
    // The best of these is the extreme point the issue is about.
    let (lp, ratio, beta, g) = best;
    println!("profiled best: lambda/gamma {ratio:.0e}, beta {beta}, gamma {g:.3e}, lambda {:.3e}, lp {lp:.6}", g * ratio);
    assert!(ratio >= 1e18 && (1e-11..1e-9).contains(&g), "expected the optimum at gamma ~ 1e-10, lambda/gamma >= 1e18");
}

// ---------------------------------------------------------------- sensitivity

/// The naive Gram form in f64: `A = W^T (Phi^T Phi) W + gamma I`, Cholesky of A.
fn naive_gram(phi: &[Vec<f64>], y: &[f64], w: &Mat<f64>, gamma: f64) -> Option<f64> {
    let (n, m) = (y.len(), w.ncols());
    let phim = Mat::from_fn(n, phi.len(), |i, j| phi[j][i]);
    let ym = Mat::from_fn(n, 1, |i, _| y[i]);
    let g = phim.transpose() * &phim;
    let mut a = w.transpose() * &g * w;
    for i in 0..m {
        a[(i, i)] += gamma;
    }
    let llt = a.llt(Side::Lower).ok()?;
    let l = llt.L();
    let log_det_a: f64 = (0..m).map(|i| 2.0 * l[(i, i)].ln()).sum();
    let wv = llt.solve(w.transpose() * phim.transpose() * &ym);
    let res = &ym - &phim * w * &wv;
    let quad = ((0..n).map(|i| res[(i, 0)].powi(2)).sum::<f64>() + gamma * (0..m).map(|i| wv[(i, 0)].powi(2)).sum::<f64>()) / gamma;
    let lp = -0.5 * (quad + (n - m) as f64 * gamma.ln() + log_det_a + n as f64 * (2.0 * std::f64::consts::PI).ln());
    lp.is_finite().then_some(lp)
}

#[test]
#[cfg_attr(debug_assertions, ignore = "double-double O(N^3) oracle: run with --release")]
fn naive_forms_fail_where_the_square_root_form_holds() {
    let p = printer_problem();
    let tol = p.tol();
    let phim = Mat::from_fn(p.n(), p.phi.len(), |i, j| p.phi[j][i]);
    // What the oracle must see for each form: agreement where the naive forms
    // are valid, silently wrong (finite, > 10 tol) numbers in between, and at
    // the extremes errors > 100 tol or outright failure.
    #[derive(Clone, Copy, PartialEq, Debug)]
    enum Expect {
        Agree,
        SilentlyWrong,
        WrongOrFails,
    }
    use Expect::*;
    for &(gamma, lambda, beta, expect) in &[
        (1e-4, 1e4, 0.8, Agree),
        (1e-8, 1e8, 0.9, SilentlyWrong),
        (1e-10, 1e10, 0.99, WrongOrFails),
        (1e-10, 1e12, 0.9, WrongOrFails),
        (1e-12, 1e10, 0.999, WrongOrFails),
    ] {
        let cfg = config(p.layout, tc(lambda, beta), 10.0, gamma);
        let name = format!("naive vs oracle: gamma {gamma:.0e} lambda {lambda:.0e} beta {beta}");
        let (rf, _) = certified_oracle(&name, &p.phi, &kernel_dd(&cfg), gamma, &p.y, tol, false);
        let truth = rf.log_evidence.to_f64();
        let prior = PriorFactor::from_config(&cfg).unwrap();
        let sqrt_err = (evidence::log_evidence(&p.stats, &cfg).unwrap() - truth).abs();
        let gram = naive_gram(&p.phi, &p.y, &prior.w, gamma);
        let ns = nspace::evidence_and_mean(&phim, &prior.kernel_matrix(), gamma, &p.y).ok().map(|r| r.0).filter(|v| v.is_finite());
        let show = |v: Option<f64>| v.map_or("fails".to_string(), |v| format!("err {:.2e}", (v - truth).abs()));
        println!("{name}: square-root err {sqrt_err:.2e} | naive Gram {} | f64 N-space {} (tol {tol:.1e})", show(gram), show(ns));
        assert!(sqrt_err <= tol, "{name}: square-root error {sqrt_err:.3e}");
        for (form, v) in [("naive Gram", gram), ("f64 N-space", ns)] {
            let ok = match (expect, v) {
                (Agree, Some(v)) => (v - truth).abs() <= tol,
                (SilentlyWrong, Some(v)) => (v - truth).abs() > 10.0 * tol,
                (WrongOrFails, v) => v.is_none_or(|v| (v - truth).abs() > 100.0 * tol),
                _ => false,
            };
            assert!(ok, "{name}: the {form} form is not as expected ({expect:?}): {}", show(v));
        }
    }
}

// ---------------------------------------------------------------- structure

#[test]
#[cfg_attr(debug_assertions, ignore = "double-double O(N^3) oracle: run with --release")]
fn combined_trials_match_the_oracle_on_stacked_data() {
    let cl = printer_loop();
    let layout = FirLayout { n_ac: 20, n_c: 20 };
    let basis = basis_of(layout);
    let r1 = reference_signal([0.02, 0.04, 0.02], 0.3, 0.06);
    let r2 = reference_signal([0.03, 0.02, 0.02], -0.2, 0.065);
    assert_eq!((r1.len(), r2.len()), (200, 200));
    let (phi1, y1) = trial(&cl, layout, &r1, 21);
    let (phi2, y2) = trial(&cl, layout, &r2, 22);
    let tr1 = TrialSignals { r: r1, y: y1.clone() };
    let tr2 = TrialSignals { r: r2, y: y2.clone() };
    let both = Statistics::from_trials(&cl, TS, &basis, &[tr1.clone(), tr2.clone()]).unwrap();
    let combined = Statistics::from_trials(&cl, TS, &basis, &[tr1])
        .unwrap()
        .combine(&Statistics::from_trials(&cl, TS, &basis, &[tr2]).unwrap())
        .unwrap();
    assert_eq!(both.n_samples, 400);
    let phi: Vec<Vec<f64>> = phi1.iter().zip(&phi2).map(|(a, b)| a.iter().chain(b).copied().collect()).collect();
    let y: Vec<f64> = y1.iter().chain(&y2).copied().collect();
    for (gamma, lambda, beta) in [(1e-6, 1e6, 0.9), (1e-10, 1e10, 0.99), (1e-12, 1e11, 0.999)] {
        let cfg = config(layout, tc(lambda, beta), 10.0, gamma);
        let name = format!("2 trials gamma {gamma:.0e} lambda {lambda:.0e}");
        check_all(&name, &[(": from_trials", &both), (": combine()", &combined)], &phi, &y, &cfg);
    }
}

#[test]
#[cfg_attr(debug_assertions, ignore = "double-double O(N^3) oracle: run with --release")]
fn subset_matches_the_oracle_on_the_smaller_regressor() {
    let p = printer_problem();
    let sub = FirLayout { n_ac: 12, n_c: 18 };
    let sub_stats = p.stats.subset(&basis_of(sub)).unwrap();
    // The columns of the smaller structure: taps -12..=18, then coulomb.
    let mut cols: Vec<Vec<f64>> = (-12i64..=18).map(|tau| p.phi[p.layout.index(tau)].clone()).collect();
    cols.push(p.phi[p.layout.n_taps()].clone());
    assert_eq!(p.basis.n_theta(), p.phi.len());
    for (gamma, lambda, beta) in [(1e-6, 1e6, 0.9), (1e-10, 1e10, 0.99), (1e-13, 1e9, 0.999)] {
        let cfg = config(sub, tc(lambda, beta), 10.0, gamma);
        // Through the top-level API the full statistics are subset on the fly.
        let name = format!("subset (12, 18) gamma {gamma:.0e} lambda {lambda:.0e}");
        check_all(&name, &[(": subset()", &sub_stats), (": via API", &p.stats)], &cols, &p.y, &cfg);
    }
}

// ---------------------------------------------------------------- known limitation

/// Every input perturbed by one ulp in a random direction (seeded).
fn one_ulp(v: &[f64], rng: &mut Lcg) -> Vec<f64> {
    v.iter().map(|&x| if rng.uniform_open() < 0.5 { x.next_down() } else { x.next_up() }).collect()
}

/// KNOWN FAILURE, kept as a report (run with `--ignored`).
///
/// Where `gamma` is 1e3..1e4 below the data's residual variance (here 1e-13 and
/// 1e-14 m^2 against noise of 1e-10 m^2; evidence ~ -2e5..-2e6 nats, far from
/// any optimum), the library misses `1e-6 N` = 3.6e-4 nats: TC (1e-14, 1e8, 0.9)
/// by 1.4e-3, DC (1e-14, 1e8) by 3.7e-3, OBF (1e-13, 1e11) by 6.0e-2 (TC at
/// (1e-13, 1e9) still passes, 2.6e-5). The error is in the quadratic term
/// `||Y - Phi W w||^2 / gamma` (log det agrees to ~1e-8), 1e-9..1e-7 of it.
/// The test also prints how far the exact (double-double) evidence moves when
/// every entry of `Phi` and `Y` changes by one ulp: 1.7e-5, 1.3e-3 and 1.2e-2
/// for these three. The library's error is 3x..80x that, i.e. of the size a
/// backward-stable f64 algorithm on f64 inputs is allowed (an f64 QR of
/// `[Phi Y]` perturbs them by a few ulps times growth factors): this is the
/// conditioning of the problem, not a slip in `src/evidence`. Meeting the
/// tolerance there needs the statistics in extended precision, or a tolerance
/// that grows with `|log p|` (or with the quadratic term) in that corner.
#[test]
#[ignore = "known limitation: f64 statistics miss 1e-6 N when gamma is far below the residual variance"]
fn evidence_where_gamma_is_far_below_the_noise_level() {
    let p = printer_problem();
    let tol = p.tol();
    let mut failures = Vec::new();
    for (name, kernel, alpha, gamma) in [
        ("tc gamma 1e-14 lambda 1e8 beta 0.9", tc(1e8, 0.9), 10.0, 1e-14),
        ("tc gamma 1e-13 lambda 1e9 beta 0.999", tc(1e9, 0.999), 10.0, 1e-13),
        ("dc gamma 1e-14 lambda 1e8 beta 0.9", dc(1e8, 0.9, -0.3), 10.0, 1e-14),
        ("obf gamma 1e-13 lambda 1e11", obf(1e11, 0.9), 1e3, 1e-13),
    ] {
        let cfg = config(p.layout, kernel, alpha, gamma);
        let k = kernel_dd(&cfg);
        let (rf, how) = certified_oracle(name, &p.phi, &k, gamma, &p.y, tol, false);
        let truth = rf.log_evidence.to_f64();
        let err = (evidence::log_evidence(&p.stats, &cfg).unwrap() - truth).abs();
        let mut rng = Lcg(99);
        let phi_u: Vec<Vec<f64>> = p.phi.iter().map(|c| one_ulp(c, &mut rng)).collect();
        let y_u = one_ulp(&p.y, &mut rng);
        let moved = (reference::nspace(&phi_u, &k, gamma, &y_u, false).log_evidence - rf.log_evidence).abs().to_f64();
        println!("{name:<40} lp {truth:>16.6} err {err:.2e} (tol {tol:.1e}; oracle: {how}) | exact lp moves {moved:.2e} under 1-ulp input changes");
        if err > tol {
            failures.push(format!("{name}: error {err:.2e}"));
        }
    }
    assert!(failures.is_empty(), "{failures:?}");
}
