//! TC only, on a non-minimum-phase two-mass plant: the tuner's answer against
//! a dense independent scan (issue 19, "Done when": TC only on the NMP plant
//! reaches an optimum at least that of a dense independent scan).
//!
//! The NMP two-mass plant (N = 1500) is not in the repository, so the
//! test builds one: the printer's rigid body, delays, controller and its
//! (0.835 +- 0.434j) pole pair, plus a lightly damped resonance (poles at
//! radius 0.985, angle 0.3 rad/sample, non-collocated: no anti-resonance) and
//! zeros at -9.9, 1.92, 0.24 and -0.1 (two outside the unit disk). Its inverse
//! has a causal mode 0.24^k and an anti-causal mode (1/1.92)^k = 0.52^k, the
//! decay rates of the TC optimum. On these data the TC optimum itself
//! lies at beta_c 0.51, beta_ac 0.68 (over beta_c 0.05 to 0.7 the grid's best
//! values are within 6 nats of each other: the fast causal taps leave beta_c
//! weakly determined); the small-beta_c region is refined from its own grid
//! points and joins the same basin. The data are linear, one trial of the
//! printer reference (N = 1200) with zero feedforward:
//! `Y = S r - J (0.3 sign r') + w`, w white with standard deviation 1e-5 m
//! (the Coulomb term is the reference-velocity disturbance of DESIGN.md, so the
//! default `coulomb` column models it exactly).
//! (The corpus's "NMP + resonance" data set was tried first: there the TC
//! optimum is at beta_c 0.996 and every beta_c below 0.5 is more than 200 nats
//! lower, so it has no small-beta_c optimum to miss.)
//!
//! The tuner runs with `families = ["tc"]`, `n_ac = [60]`, `n_c = [60]`.
//! The scan does not use the tuner: a grid over the four TC coordinates
//! (log lambda_c, beta_c, log lambda_ac, beta_ac; scales as ratios to gamma,
//! gamma profiled in closed form, alpha at one grid value), then Nelder-Mead
//! written here in all five coordinates (alpha included) from the best grid
//! points, evaluated through the library's square-root evidence on the
//! statistics. The scan's optimum is then evaluated by the N-space form
//! (`Sigma = Phi K Phi^T + gamma I_N`, Cholesky) with the kernel built here from
//! the DESIGN.md formula, in double-double (`tests/common/reference.rs`): at
//! these scales (lambda / gamma ~ 1e16 in normalised units) the f64 N x N
//! Cholesky stops at a non-positive pivot, as DESIGN.md says it must. The two
//! agree to 1e-8 relative, so the scan's number is the likelihood's.
//!
//! Asserted: the tuner's log evidence (re-evaluated from its configuration)
//! is at least the scan's optimum minus 1e-3 nats.
//!
//! Every refinement start of the scan ends at the same optimum: one basin.
//! The tuner's gradient-based polish stopped 0.146 nats short of it (the
//! analytic gradient there is about 10 in norm at the optimum itself: at these
//! scale ratios its rounding is large); the simplex check on values
//! ([`kilc::tune::simplex`]) now reaches it to about 1e-6 nats. (Not asserted here,
//! measured: seeds 1, 2 and 3 once ended at 12006.274, 12006.082 and 12004.170,
//! 0.26, 0.46 and 2.37 nats below the scan; with the pulled-back gradient and
//! the stall rule all three end at 12006.538647, the scan's optimum.)
//!
//! Run (release only; about a minute on two cores):
//! `cargo test --release --test tc_scan -- --nocapture` prints both
//! optima and every refinement start.
mod common;

use common::reference;
use kilc::basis::Basis;
use kilc::config::KilcConfig;
use kilc::evidence::bank::{evaluate_noise_on, Noise};
use kilc::evidence::source::Trials;
use kilc::evidence::{log_evidence, Prepared, Statistics, TrialSignals};
use kilc::experiment::Experiment;
use kilc::kernel::{FirLayout, KernelSpec, TcParams};
use kilc::model::Model;
use kilc::tune::space::SearchSpace;
use kilc::tune::Tuner;
use rayon::prelude::*;
use std::time::Instant;

const LAYOUT: FirLayout = FirLayout { n_ac: 60, n_c: 60 };

/// The two-mass non-minimum-phase plant with the printer's controller.
fn two_mass_model() -> Model {
    let zeros = [-9.9f64, 1.92, 0.24, -0.1];
    let printer_zeros = [-29.8f64, -1.46, 0.141, -0.0905];
    let (rp, tp) = (0.985f64, 0.3f64);
    let (re, im) = (rp * tp.cos(), rp * tp.sin());
    // The printer's low-frequency gain (1 - z_i factors and the resonance's DC
    // value); negative, since (1 - 1.92) < 0 flips the sign of the zeros' product.
    let gain = 2.941176470588235e-9 * printer_zeros.iter().map(|z| 1.0 - z).product::<f64>()
        / zeros.iter().map(|z| 1.0 - z).product::<f64>()
        * (1.0 - 2.0 * re + rp * rp);
    let zs: Vec<String> = zeros.iter().map(|z| format!("[{z:?}, 0.0]")).collect();
    let text = format!(
        "sample_time = 1e-3\n[plant]\nzeros = [{}]\npoles = [[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0], \
         [0.835, 0.43448245073880715], [0.835, -0.43448245073880715], [{re:?}, {im:?}], [{re:?}, {:?}]]\ngain = {gain:?}\n\
         [controller]\nnum = [109, 4.28, -104]\nden = [1, -1.65, 0.704]\n",
        zs.join(", "),
        -im
    );
    Model::from_toml_str(&text, "two-mass NMP plant").expect("two-mass model")
}

/// The coordinates of the scan: log10 of the normalised ratios lambda_c,
/// lambda_ac, alpha (over gamma, times the median squared column scale) and
/// the decay rates.
#[derive(Debug, Clone, Copy)]
struct Point {
    log_lc: f64,
    beta_c: f64,
    log_lac: f64,
    beta_ac: f64,
    log_alpha: f64,
}

fn logit(b: f64) -> f64 {
    (b / (1.0 - b)).ln()
}
fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

impl Point {
    fn to_x(self) -> [f64; 5] {
        [self.log_lc, logit(self.beta_c), self.log_lac, logit(self.beta_ac), self.log_alpha]
    }
    fn from_x(x: &[f64; 5]) -> Self {
        Point { log_lc: x[0], beta_c: sigmoid(x[1]), log_lac: x[2], beta_ac: sigmoid(x[3]), log_alpha: x[4] }
    }
}

/// Nelder-Mead maximisation (standard coefficients), restarted from its best
/// vertex until a restart gains less than 1e-7 nats.
fn nelder_mead(f: &dyn Fn(&[f64; 5]) -> f64, x0: [f64; 5], step: f64) -> ([f64; 5], f64) {
    let mut best = (x0, f(&x0));
    for _ in 0..6 {
        let mut s: Vec<([f64; 5], f64)> = vec![best];
        for i in 0..5 {
            let mut x = best.0;
            x[i] += step;
            s.push((x, f(&x)));
        }
        for _ in 0..3000 {
            s.sort_by(|a, b| b.1.total_cmp(&a.1));
            if s[0].1 - s[5].1 < 1e-9 {
                break;
            }
            let mut c = [0.0; 5];
            for v in &s[..5] {
                for i in 0..5 {
                    c[i] += v.0[i] / 5.0;
                }
            }
            let along = |t: f64| -> [f64; 5] { std::array::from_fn(|i| c[i] + t * (s[5].0[i] - c[i])) };
            let xr = along(-1.0);
            let fr = f(&xr);
            if fr > s[0].1 {
                let xe = along(-2.0);
                let fe = f(&xe);
                s[5] = if fe > fr { (xe, fe) } else { (xr, fr) };
            } else if fr > s[4].1 {
                s[5] = (xr, fr);
            } else {
                let xc = if fr > s[5].1 { along(-0.5) } else { along(0.5) };
                let fc = f(&xc);
                if fc > s[5].1.max(fr) {
                    s[5] = (xc, fc);
                } else {
                    let b = s[0].0;
                    for v in s.iter_mut().skip(1) {
                        v.0 = std::array::from_fn(|i| b[i] + 0.5 * (v.0[i] - b[i]));
                        v.1 = f(&v.0);
                    }
                }
            }
        }
        s.sort_by(|a, b| b.1.total_cmp(&a.1));
        let gain = s[0].1 - best.1;
        if s[0].1 > best.1 {
            best = s[0];
        }
        if gain < 1e-7 {
            break;
        }
    }
    best
}

#[test]
fn tc_only_on_the_nmp_plant_reaches_the_dense_scan_optimum() {
    let exp = Experiment::printer().expect("printer experiment");
    let model = two_mass_model();
    let cl = model.closed_loop();
    assert!(cl.is_stable(), "the printer's controller must stabilise the two-mass plant");
    let ts = model.sample_time;
    let r = exp.reference.clone();
    let n = r.len();
    // Y = S r - J (0.3 sign r') + w.
    let sign_dr: Vec<f64> = (0..n)
        .map(|t| {
            let d = r[(t + 1).min(n - 1)] - r[t.saturating_sub(1)];
            0.3 * if d > 0.0 {
                1.0
            } else if d < 0.0 {
                -1.0
            } else {
                0.0
            }
        })
        .collect();
    let (sr, friction) = (cl.apply_s(&r), cl.apply_sp(&sign_dr));
    let mut g = common::lcg::Lcg(7);
    let y: Vec<f64> = (0..n).map(|t| sr[t] - friction[t] + 1e-5 * g.normal()).collect();
    let signals = vec![TrialSignals { r: r.clone(), y: y.clone() }];

    let space = SearchSpace::from_toml_str("families = [\"tc\"]\nn_ac = [60]\nn_c = [60]\n", "tc space").unwrap();
    let basis = Basis { fir: Some(LAYOUT), nonlinear: space.nonlinear.union() };
    let stats = Statistics::from_trials(&cl, ts, &basis, &signals).unwrap();
    let source = Trials { closed_loop: &cl, sample_time: ts, trials: &signals };
    let t_tune = Instant::now();
    let res = Tuner::new(&stats).source(&source).space(&space).zeros(&model.plant.zeros()).run().unwrap();
    let t_tune = t_tune.elapsed().as_secs_f64();
    let tuned = log_evidence(&stats, &res.best).unwrap();
    let reported = res.best.log_evidence.expect("log evidence");
    assert!((tuned - reported).abs() <= 1e-9 * tuned.abs(), "the tuner reports {reported}, its configuration evaluates to {tuned}");
    eprintln!(
        "tuner ({t_tune:.1} s, {} evaluations): {tuned:.6}, {:?}, alpha {:e}, gamma {:e}",
        res.evaluations, res.best.kernel, res.best.alpha, res.best.gamma
    );
    if let Some(d) = &res.best.diagnostics {
        eprintln!(
            "tuner diagnostics: gradient norm {:e}, Hessian negative definite {:?}, warnings {:?}",
            d.gradient_norm, d.hessian_positive_definite, d.warnings
        );
    }

    // The scan, in normalised ratios: lambda / gamma times the median squared
    // FIR column scale, alpha / gamma times the Coulomb column's.
    let prepared = Prepared::new(&stats);
    let nf = LAYOUT.n_taps();
    let mut fs = prepared.row_scale[..nf].to_vec();
    fs.sort_by(f64::total_cmp);
    let (sf2, sa2) = (fs[nf / 2].powi(2), prepared.row_scale[nf].powi(2));
    let ratio_config = |p: &Point| {
        let k = KernelSpec::Tc(TcParams {
            lambda_c: 10f64.powf(p.log_lc) / sf2,
            beta_c: p.beta_c,
            lambda_ac: 10f64.powf(p.log_lac) / sf2,
            beta_ac: p.beta_ac,
        });
        KilcConfig::new(Some(LAYOUT), space.nonlinear.union(), k, 10f64.powf(p.log_alpha) / sa2, 1.0)
    };
    let value = |p: &Point| -> f64 {
        let ok = p.beta_c > 0.0 && p.beta_c < 1.0 && p.beta_ac > 0.0 && p.beta_ac < 1.0;
        if !ok {
            return f64::NEG_INFINITY;
        }
        evaluate_noise_on(&prepared, &ratio_config(p), Noise::Profiled).map_or(f64::NEG_INFINITY, |e| e.score)
    };
    let t_scan = Instant::now();
    let betas = [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.97, 0.995, 0.9995];
    let logs: Vec<f64> = (0..12).map(|i| 2.0 * i as f64).collect();
    let mut grid = Vec::new();
    for &beta_c in &betas {
        for &beta_ac in &betas {
            for &log_lc in &logs {
                for &log_lac in &logs {
                    grid.push(Point { log_lc, beta_c, log_lac, beta_ac, log_alpha: 6.0 });
                }
            }
        }
    }
    let vals: Vec<f64> = grid.par_iter().map(|p| value(p)).collect();
    let mut order: Vec<usize> = (0..grid.len()).collect();
    order.sort_by(|&a, &b| vals[b].total_cmp(&vals[a]));
    let grid_best = vals[order[0]];
    // Starts: the best grid point of each (beta_c, beta_ac) cell among the top
    // four cells, and the best grid point of beta_c at the small values
    // (0.05 to 0.3, where the optimum was) and at the slow end (0.9,
    // 0.9995, where the tune ended), so that those basins are refined too.
    let mut starts: Vec<usize> = Vec::new();
    for &i in &order {
        let cell = |j: usize| (grid[j].beta_c, grid[j].beta_ac);
        if starts.len() < 4 && !starts.iter().any(|&j| cell(j) == cell(i)) {
            starts.push(i);
        }
    }
    for &bc in &[0.05, 0.15, 0.25, 0.3, 0.9, 0.9995] {
        let i = *order.iter().find(|&&i| grid[i].beta_c == bc).unwrap();
        if !starts.contains(&i) {
            starts.push(i);
        }
    }
    let f = |x: &[f64; 5]| value(&Point::from_x(x));
    let refined: Vec<([f64; 5], f64)> = starts.par_iter().map(|&i| nelder_mead(&f, grid[i].to_x(), 0.5)).collect();
    let (x_best, scan_best) = refined.iter().copied().max_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
    let t_scan = t_scan.elapsed().as_secs_f64();
    let p_best = Point::from_x(&x_best);
    eprintln!(
        "grid: {} points, best {grid_best:.6}; refined from {} starts: {scan_best:.6} at {p_best:?} ({t_scan:.1} s)",
        grid.len(),
        starts.len()
    );
    for (&i, (x, v)) in starts.iter().zip(&refined) {
        eprintln!("  from {:?} ({:.3}) -> {v:.6} at {:?}", grid[i], vals[i], Point::from_x(x));
    }
    assert!(scan_best >= grid_best, "the refinement cannot end below its start");

    // The scan's optimum in the user's units, through the N-space form.
    let ratio = ratio_config(&p_best);
    let gamma = evaluate_noise_on(&prepared, &ratio, Noise::Profiled).unwrap().gamma;
    let KernelSpec::Tc(TcParams { lambda_c, beta_c, lambda_ac, beta_ac }) = ratio.kernel else { unreachable!() };
    let user = KilcConfig::new(
        Some(LAYOUT),
        space.nonlinear.union(),
        KernelSpec::Tc(TcParams { lambda_c: lambda_c * gamma, beta_c, lambda_ac: lambda_ac * gamma, beta_ac }),
        ratio.alpha * gamma,
        gamma,
    );
    let t_oracle = Instant::now();
    let phi: Vec<Vec<f64>> = basis.columns(&r, ts).iter().map(|c| cl.apply_sp(c)).collect();
    let k = reference::tc_dd(LAYOUT, lambda_c * gamma, beta_c, lambda_ac * gamma, beta_ac, ratio.alpha * gamma, 1);
    let rf = reference::nspace(&phi, &k, gamma, &y, false);
    let oracle = rf.log_evidence.to_f64();
    // The oracle vouches for itself: its a priori error bound is far below the tolerance.
    assert!(rf.error_bound <= 0.1 * 1e-8 * oracle.abs(), "N-space oracle's error bound {} nats", rf.error_bound);
    let direct = log_evidence(&stats, &user).unwrap();
    eprintln!(
        "scan optimum in user units: {:?}, alpha {:e}, gamma {gamma:e}; N-space {oracle:.9} (a priori error bound {:.1e}), square root {direct:.9}, scan {scan_best:.9} ({:.1} s)",
        user.kernel,
        user.alpha,
        rf.error_bound,
        t_oracle.elapsed().as_secs_f64()
    );
    assert!((oracle - scan_best).abs() <= 1e-8 * oracle.abs(), "scan {scan_best} vs N-space {oracle}");
    assert!((oracle - direct).abs() <= 1e-8 * oracle.abs(), "square root {direct} vs N-space {oracle}");

    eprintln!("tuner {tuned:.6} vs scan {oracle:.6}: {:+.6} nats", tuned - oracle);
    assert!(
        tuned >= oracle - 1e-3,
        "the tuner's optimum {tuned} ({:?}) is {} nats below the scan's {oracle} ({:?})",
        res.best.kernel,
        oracle - tuned,
        user.kernel
    );
}
