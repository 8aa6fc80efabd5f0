//! The SS kernel's factor at any size: the integrated-Wiener factor against
//! the defining formula, its derivatives against central differences, and
//! the SS factor at n_ac = n_c = 1000 with decay rates 1 - 1e-5 (where the
//! Cholesky's pivot fails) against the N-space evidence.
mod common;
use common::lcg::Lcg;
use faer::Mat;
use kilc::basis::Basis;
use kilc::config::KilcConfig;
use kilc::evidence::{log_evidence, nspace, Statistics};
use kilc::kernel::ss::wiener_factor;
use kilc::kernel::{build, FirLayout, KernelSpec, SsParams};

/// The SS entry by its defining formula, in the integrated-Wiener form
/// `lambda (x x' min / 2 - min^3 / 6)` with `x = beta^i` (independent of the
/// kernel module's `beta^(i + i' + m) / 2 - beta^(3m) / 6`).
fn ss_entry(lambda: f64, beta: f64, i: usize, j: usize) -> f64 {
    let (x, y) = (beta.powi(i as i32), beta.powi(j as i32));
    let m = x.min(y);
    lambda * (x * y * m / 2.0 - m * m * m / 6.0)
}

/// Spline index and side of global tap `a`.
fn tap(layout: FirLayout, a: usize) -> (bool, usize) {
    if a < layout.n_ac {
        (false, layout.n_ac - a)
    } else {
        (true, a - layout.n_ac + 1)
    }
}

fn expected(layout: FirLayout, p: [f64; 4], a: usize, b: usize) -> f64 {
    let ((ca, ia), (cb, ib)) = (tap(layout, a), tap(layout, b));
    if ca != cb {
        return 0.0;
    }
    let (lambda, beta) = if ca { (p[0], p[1]) } else { (p[2], p[3]) };
    ss_entry(lambda, beta, ia, ib)
}

/// `(W W^T)[a, b]` from rows of `w`.
fn wwt(w: &Mat<f64>, a: usize, b: usize) -> f64 {
    (0..w.ncols()).map(|k| w[(a, k)] * w[(b, k)]).sum()
}

#[test]
fn the_integrated_wiener_factor_reproduces_the_ss_matrix() {
    for (layout, p) in [
        (FirLayout { n_ac: 7, n_c: 12 }, [2.0, 0.9, 0.5, 0.7]),
        (FirLayout { n_ac: 30, n_c: 40 }, [1.0, 0.99, 3.0, 0.995]),
        (FirLayout { n_ac: 0, n_c: 25 }, [1.0, 0.8, 1.0, 0.5]),
    ] {
        let (f, _) = wiener_factor(layout, p[0], p[1], p[2], p[3]).unwrap();
        let n = layout.n_taps();
        assert_eq!((f.w.nrows(), f.w.ncols()), (n, 2 * n));
        let scale = (0..n).map(|a| expected(layout, p, a, a).abs()).fold(0.0, f64::max);
        for a in 0..n {
            for b in 0..n {
                let (got, want) = (wwt(&f.w, a, b), expected(layout, p, a, b));
                assert!((got - want).abs() < 1e-13 * scale, "{layout:?} ({a}, {b}): {got} vs {want}");
            }
        }
        // The kernel's own matrix agrees with the formula above.
        let k = build(&KernelSpec::Ss(SsParams { lambda_c: p[0], beta_c: p[1], lambda_ac: p[2], beta_ac: p[3] }), layout).unwrap().matrix();
        for a in 0..n {
            for b in 0..n {
                assert!((k[(a, b)] - expected(layout, p, a, b)).abs() < 1e-13 * scale);
            }
        }
    }
}

#[test]
fn the_integrated_wiener_derivatives_match_central_differences() {
    let layout = FirLayout { n_ac: 6, n_c: 9 };
    let (lc, bc, lac, bac) = (1.5_f64, 0.93_f64, 0.4_f64, 0.8_f64);
    // Coordinates: log lambda, logit beta.
    let x0 = [lc.ln(), (bc / (1.0 - bc)).ln(), lac.ln(), (bac / (1.0 - bac)).ln()];
    let at = |x: &[f64]| {
        let s = |z: f64| 1.0 / (1.0 + (-z).exp());
        wiener_factor(layout, x[0].exp(), s(x[1]), x[2].exp(), s(x[3])).unwrap().0.w
    };
    let (_, d) = wiener_factor(layout, lc, bc, lac, bac).unwrap();
    let h = 1e-6;
    for q in 0..4 {
        let (xp, xm) = common::fd::steps(&x0, q, h);
        let (wp, wm) = (at(&xp), at(&xm));
        for i in 0..wp.nrows() {
            for j in 0..wp.ncols() {
                let fd = (wp[(i, j)] - wm[(i, j)]) / (2.0 * h);
                assert!((d[q][(i, j)] - fd).abs() < 1e-7 * (1.0 + fd.abs()), "coordinate {q} ({i}, {j}): {} vs {fd}", d[q][(i, j)]);
            }
        }
    }
}

#[test]
fn the_ss_factor_holds_at_1000_taps_per_side_and_decay_1e5_from_one() {
    let layout = FirLayout { n_ac: 1000, n_c: 1000 };
    let beta = 1.0 - 1e-5;
    let p = [1.0, beta, 0.5, beta];
    let spec = KernelSpec::Ss(SsParams { lambda_c: p[0], beta_c: p[1], lambda_ac: p[2], beta_ac: p[3] });
    let f = build(&spec, layout).unwrap().factor().expect("the SS factor fails at this size");
    // The matrix is singular to working precision here: the Cholesky's pivot
    // fails and the integrated-Wiener factor (2n columns) is the one in use.
    assert!(!f.upper_triangular && f.w.ncols() == 2 * layout.n_taps());
    let n = layout.n_taps();
    // W W^T against the defining formula on sampled entries (every diagonal, random pairs).
    let mut g = Lcg(11);
    let scale = (0..n).map(|a| expected(layout, p, a, a)).fold(0.0, f64::max);
    let mut pairs: Vec<(usize, usize)> = (0..n).map(|a| (a, a)).collect();
    pairs.extend((0..3000).map(|_| ((g.next() * n as f64) as usize % n, (g.next() * n as f64) as usize % n)));
    for (a, b) in pairs {
        let (got, want) = (wwt(&f.w, a, b), expected(layout, p, a, b));
        assert!((got - want).abs() < 1e-12 * scale, "({a}, {b}): {got} vs {want}");
    }
    // The evidence through the factor against the N-space form, which needs
    // only K itself (Sigma = gamma I + Phi K Phi^T is positive definite).
    let basis = Basis { fir: Some(layout), nonlinear: vec![] };
    let nobs = 400;
    let cols: Vec<Vec<f64>> = (0..n).map(|_| (0..nobs).map(|_| g.normal()).collect()).collect();
    let y: Vec<f64> = (0..nobs).map(|_| g.normal()).collect();
    let stats = Statistics::from_columns(&basis, &cols, &y).unwrap();
    let gamma = 0.3;
    let cfg = KilcConfig::new(Some(layout), vec![], spec, 1.0, gamma);
    let lp = log_evidence(&stats, &cfg).unwrap();
    let k = Mat::from_fn(n, n, |a, b| expected(layout, p, a, b));
    let phi = Mat::from_fn(nobs, n, |i, j| cols[j][i]);
    let (lp_ref, _) = nspace::evidence_and_mean(&phi, &k, gamma, &y).unwrap();
    assert!((lp - lp_ref).abs() < 1e-8 * lp_ref.abs(), "{lp} vs N-space {lp_ref}");
}
