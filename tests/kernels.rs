//! Kernel matrices, factors and OBF functions against independent derivations.
use faer::{c64, Mat, Side};
use kilc::kernel::obf::takenaka_malmquist;
use kilc::kernel::{build, DcParams, FirLayout, IdentityParams, KernelSpec, ObfParams, SsParams, TcParams};

mod common;
use common::compare::{max_abs_mat, rel_diff_mat};
// The tests' LCG draws the random hyperparameters.
use common::lcg::Lcg;

fn wwt(w: &Mat<f64>) -> Mat<f64> {
    w * w.transpose()
}

const L: FirLayout = FirLayout { n_ac: 3, n_c: 4 };

fn taus(layout: FirLayout) -> Vec<i64> {
    (-(layout.n_ac as i64)..=layout.n_c as i64).collect()
}

/// Check `K` against `f(tau, tau')` entry by entry.
fn check_entries(k: &Mat<f64>, layout: FirLayout, f: impl Fn(i64, i64) -> f64) {
    let ts = taus(layout);
    assert_eq!(k.nrows(), ts.len());
    for (r, &t) in ts.iter().enumerate() {
        for (c, &s) in ts.iter().enumerate() {
            let want = f(t, s);
            let got = k[(r, c)];
            assert!((got - want).abs() <= 1e-13 * want.abs().max(1e-300), "entry tau={t}, tau'={s}: got {got}, want {want}");
        }
    }
}

fn tc(lc: f64, bc: f64, la: f64, ba: f64) -> KernelSpec {
    KernelSpec::Tc(TcParams { lambda_c: lc, beta_c: bc, lambda_ac: la, beta_ac: ba })
}
fn dc(lc: f64, bc: f64, rc: f64, la: f64, ba: f64, ra: f64) -> KernelSpec {
    KernelSpec::Dc(DcParams { lambda_c: lc, beta_c: bc, rho_c: rc, lambda_ac: la, beta_ac: ba, rho_ac: ra })
}
fn ss(lc: f64, bc: f64, la: f64, ba: f64) -> KernelSpec {
    KernelSpec::Ss(SsParams { lambda_c: lc, beta_c: bc, lambda_ac: la, beta_ac: ba })
}
fn obf(c: &[[f64; 2]], ac: &[[f64; 2]], lambda: f64, fc: Option<usize>, fa: Option<usize>, decay: Option<f64>) -> KernelSpec {
    KernelSpec::Obf(ObfParams { causal_poles: c.to_vec(), anticausal_poles: ac.to_vec(), lambda, functions_c: fc, functions_ac: fa, decay })
}

#[test]
fn tc_entries() {
    for &(lc, bc, la, ba) in &[(1.0, 0.5, 2.0, 0.8), (3e4, 0.95, 0.1, 0.2), (1e-3, 0.01, 7.0, 0.99)] {
        let k = build(&tc(lc, bc, la, ba), L).unwrap().matrix();
        check_entries(&k, L, |t, s| {
            if t >= 0 && s >= 0 {
                lc * bc.powi(t.max(s) as i32)
            } else if t <= -1 && s <= -1 {
                la * ba.powi(((-t).max(-s) - 1) as i32)
            } else {
                0.0
            }
        });
    }
}

#[test]
fn dc_entries() {
    for &(lc, bc, rc, la, ba, ra) in &[(1.0, 0.5, 0.3, 2.0, 0.8, -0.6), (3e4, 0.95, -0.9, 0.1, 0.2, 0.0), (0.5, 0.7, 0.99, 4.0, 0.3, 0.5)] {
        let k = build(&dc(lc, bc, rc, la, ba, ra), L).unwrap().matrix();
        check_entries(&k, L, |t, s| {
            if t >= 0 && s >= 0 {
                lc * bc.powf((t + s) as f64 / 2.0) * rc.powi((t - s).abs() as i32)
            } else if t <= -1 && s <= -1 {
                let (i, j) = (-t - 1, -s - 1);
                la * ba.powf((i + j) as f64 / 2.0) * ra.powi((i - j).abs() as i32)
            } else {
                0.0
            }
        });
    }
}

#[test]
fn ss_entries() {
    for &(lc, bc, la, ba) in &[(1.0, 0.5, 2.0, 0.8), (3e4, 0.95, 0.1, 0.2)] {
        let k = build(&ss(lc, bc, la, ba), L).unwrap().matrix();
        let f = |l: f64, b: f64, i: i64, j: i64| {
            let m = i.max(j);
            l * (b.powi((i + j + m) as i32) / 2.0 - b.powi((3 * m) as i32) / 6.0)
        };
        check_entries(&k, L, |t, s| {
            if t >= 0 && s >= 0 {
                f(lc, bc, t + 1, s + 1)
            } else if t <= -1 && s <= -1 {
                f(la, ba, -t, -s)
            } else {
                0.0
            }
        });
    }
}

#[test]
fn identity_entries_and_factor() {
    let k = build(&KernelSpec::Identity(IdentityParams { lambda: 2.5 }), L).unwrap();
    check_entries(&k.matrix(), L, |t, s| if t == s { 2.5 } else { 0.0 });
    let f = k.factor().unwrap();
    assert!(f.upper_triangular);
    assert!(rel_diff_mat(&wwt(&f.w), &k.matrix()) < 1e-14);
}

fn assert_upper(w: &Mat<f64>) {
    assert_eq!(w.nrows(), w.ncols());
    for r in 0..w.nrows() {
        for c in 0..r {
            assert_eq!(w[(r, c)], 0.0, "W[{r},{c}] below the diagonal");
        }
    }
}

#[test]
fn triangular_factors_reproduce_matrix() {
    let layouts = [L, FirLayout { n_ac: 0, n_c: 6 }, FirLayout { n_ac: 5, n_c: 0 }, FirLayout { n_ac: 20, n_c: 30 }];
    let specs = [
        tc(1.0, 0.5, 2.0, 0.8),
        tc(1e10, 0.97, 1e-3, 0.3),
        dc(1.0, 0.5, 0.3, 2.0, 0.8, -0.6),
        dc(5.0, 0.9, -0.95, 0.2, 0.6, 0.0),
        ss(1.0, 0.5, 2.0, 0.8),
        ss(1e3, 0.7, 1.0, 0.6),
        KernelSpec::Identity(IdentityParams { lambda: 3.0 }),
    ];
    for layout in layouts {
        for spec in &specs {
            if matches!(spec, KernelSpec::Ss(_)) && layout.n_taps() > 12 {
                continue; // SS matrix becomes numerically singular on long windows
            }
            let k = build(spec, layout).unwrap();
            let f = k.factor().unwrap();
            assert!(f.upper_triangular, "{spec:?}");
            assert_upper(&f.w);
            let e = rel_diff_mat(&wwt(&f.w), &k.matrix());
            assert!(e < 1e-12, "{spec:?} {layout:?}: rel err {e}");
        }
    }
}

#[test]
fn tc_is_dc_with_sqrt_beta() {
    let layout = FirLayout { n_ac: 6, n_c: 9 };
    let a = build(&tc(2.0, 0.64, 3.0, 0.25), layout).unwrap();
    let b = build(&dc(2.0, 0.64, 0.8, 3.0, 0.25, 0.5), layout).unwrap();
    assert!(rel_diff_mat(&a.matrix(), &b.matrix()) < 1e-14);
    assert!(rel_diff_mat(&a.factor().unwrap().w, &b.factor().unwrap().w) < 1e-14);
}

#[test]
fn tiny_beta_no_nan() {
    let layout = FirLayout { n_ac: 50, n_c: 80 };
    for spec in [tc(1e10, 1e-300, 1e-20, 1e-200), dc(1e10, 1e-300, 0.5, 1.0, 1e-250, -0.99)] {
        let k = build(&spec, layout).unwrap();
        let f = k.factor().unwrap();
        for j in 0..f.w.ncols() {
            for i in 0..f.w.nrows() {
                assert!(f.w[(i, j)].is_finite());
            }
        }
        assert!(rel_diff_mat(&wwt(&f.w), &k.matrix()) < 1e-12);
    }
}

#[test]
fn ss_with_underflowing_entries_still_factors_exactly() {
    // beta tiny: the causal entries underflow and the matrix is singular, so
    // the Cholesky's pivot fails; the SS kernel is positive semi-definite by
    // construction and the integrated-Wiener factor is exact here too.
    let k = build(&ss(1.0, 1e-200, 1.0, 0.5), FirLayout { n_ac: 2, n_c: 5 }).unwrap();
    let f = k.factor().expect("the SS factor of a singular matrix");
    assert!(!f.upper_triangular, "the Cholesky cannot have succeeded on a singular matrix");
    assert!(f.w.col_iter().all(|c| c.iter().all(|x| x.is_finite())));
    assert!(rel_diff_mat(&wwt(&f.w), &k.matrix()) < 1e-12);
}

// ---------- OBF ----------

/// Impulse response of psi_k by power-series division in q = 1/z:
/// psi_k = c_k q prod_{i<k} (q - conj xi_i) / prod_{i<=k} (1 - xi_i q).
fn tm_by_division(poles: &[c64], k: usize, n: usize) -> Vec<c64> {
    let seq: Vec<c64> = (0..=k).map(|j| poles[j % poles.len()]).collect();
    let xk = seq[k];
    let mut num = vec![c64::new(0.0, 0.0), c64::new((1.0 - xk.norm_sqr()).sqrt(), 0.0)];
    let mut den = vec![c64::new(1.0, 0.0)];
    let mul = |p: &Vec<c64>, a0: c64, a1: c64| {
        let mut r = vec![c64::new(0.0, 0.0); p.len() + 1];
        for (i, &x) in p.iter().enumerate() {
            r[i] += x * a0;
            r[i + 1] += x * a1;
        }
        r
    };
    for &x in &seq[..k] {
        num = mul(&num, -x.conj(), c64::new(1.0, 0.0));
    }
    for &x in &seq {
        den = mul(&den, c64::new(1.0, 0.0), -x);
    }
    let mut h = vec![c64::new(0.0, 0.0); n + 1];
    for t in 0..=n {
        let mut v = if t < num.len() { num[t] } else { c64::new(0.0, 0.0) };
        for j in 1..den.len().min(t + 1) {
            v -= den[j] * h[t - j];
        }
        h[t] = v;
    }
    assert!(h[0].norm() == 0.0);
    h[1..].to_vec()
}

fn cx(p: [f64; 2]) -> c64 {
    c64::new(p[0], p[1])
}

#[test]
fn tm_single_and_two_poles_closed_form() {
    // one pole: phi_0(t) = c xi^(t-1)
    let xi = c64::new(0.4, 0.3);
    let c = (1.0 - xi.norm_sqr()).sqrt();
    let f = takenaka_malmquist(&[xi], 1, 30);
    for t in 1..=30 {
        let want = xi.powi(t as i32 - 1) * c;
        assert!((f[0][t - 1] - want).norm() < 1e-14);
    }
    // two poles: psi_1 = c1 (1 - conj(a) z)/((z - a)(z - b)); partial fractions in z:
    // residue at a: c1 (1 - |a|^2)/(a - b), at b: c1 (1 - conj(a) b)/(b - a); 1/(z-p) <-> p^(t-1).
    let (a, b) = (c64::new(0.5, 0.0), c64::new(-0.3, 0.6));
    let c1 = (1.0 - b.norm_sqr()).sqrt();
    let ra = (1.0 - a.norm_sqr()) * c1 / (a - b);
    let rb = (c64::new(1.0, 0.0) - a.conj() * b) * c1 / (b - a);
    let f = takenaka_malmquist(&[a, b], 2, 40);
    for t in 1..=40 {
        let want = ra * a.powi(t as i32 - 1) + rb * b.powi(t as i32 - 1);
        assert!((f[1][t - 1] - want).norm() < 1e-14, "t={t}");
    }
}

#[test]
fn tm_matches_long_division() {
    let poles = [c64::new(0.9, 0.0), c64::new(0.3, 0.6), c64::new(0.3, -0.6), c64::new(-0.5, 0.0)];
    let f = takenaka_malmquist(&poles, 9, 60);
    assert_eq!(f.len(), 9);
    for (k, fk) in f.iter().enumerate() {
        let h = tm_by_division(&poles, k, 60);
        for (t, (a, b)) in fk.iter().zip(&h).enumerate() {
            assert!((a - b).norm() < 1e-12, "k={k} t={t}: {a} vs {b}");
        }
    }
}

fn check_orthonormal(cols: &[Vec<f64>], tol: f64) {
    for (i, a) in cols.iter().enumerate() {
        for (j, b) in cols.iter().enumerate() {
            let d: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            assert!((d - want).abs() < tol, "<{i},{j}> = {d}");
        }
    }
}

#[test]
fn tm_complex_orthonormal() {
    let poles = [c64::new(0.9, 0.0), c64::new(0.3, 0.6), c64::new(0.3, -0.6), c64::new(-0.5, 0.0)];
    let f = takenaka_malmquist(&poles, 12, 400);
    for i in 0..12 {
        for j in 0..12 {
            let d: c64 = f[i].iter().zip(&f[j]).map(|(x, y)| x * y.conj()).sum();
            let want = if i == j { 1.0 } else { 0.0 };
            assert!((d - want).norm() < 1e-10, "<{i},{j}> = {d}");
        }
    }
}

const POLES_MIX: [[f64; 2]; 5] = [[0.9, 0.0], [0.5, 0.7], [-0.2, 0.0], [0.5, -0.7], [-0.85, 0.0]];

#[test]
fn obf_real_functions_orthonormal_causal_and_anticausal() {
    // causal side only, 400 taps, three cycles (repeated poles)
    let k = build(&obf(&POLES_MIX, &[], 1.0, Some(15), None, None), FirLayout { n_ac: 0, n_c: 400 }).unwrap();
    let w = k.factor().unwrap().w;
    assert_eq!(w.ncols(), 15);
    let cols: Vec<Vec<f64>> = (0..15).map(|j| (0..w.nrows()).map(|i| w[(i, j)]).collect()).collect();
    for c in &cols {
        assert_eq!(c[0], 0.0, "causal function at tau = 0");
    }
    check_orthonormal(&cols, 1e-10);
    // anti-causal side only
    let k = build(&obf(&[], &POLES_MIX, 1.0, None, Some(10), None), FirLayout { n_ac: 400, n_c: 0 }).unwrap();
    let w = k.factor().unwrap().w;
    assert_eq!(w.ncols(), 10);
    let cols: Vec<Vec<f64>> = (0..10).map(|j| (0..w.nrows()).map(|i| w[(i, j)]).collect()).collect();
    check_orthonormal(&cols, 1e-10);
}

/// Independent OBF kernel: TM functions by long division, pole lists already in
/// group order (pairs adjacent), weights lambda decay^k with a pair's second
/// function taking the first's weight.
fn obf_reference(layout: FirLayout, c: &[[f64; 2]], ac: &[[f64; 2]], lambda: f64, fc: usize, fa: usize, decay: f64) -> Mat<f64> {
    let n = layout.n_taps();
    let mut k = Mat::<f64>::zeros(n, n);
    for (poles, count, causal) in [(c, fc, true), (ac, fa, false)] {
        if poles.is_empty() {
            continue;
        }
        let pl: Vec<c64> = poles.iter().map(|&p| cx(p)).collect();
        let len = if causal { layout.n_c } else { layout.n_ac + 1 };
        for f in 0..count {
            let h = tm_by_division(&pl, f, len);
            let p = poles[f % poles.len()];
            let prev = if f % poles.len() > 0 { poles[f % poles.len() - 1] } else { [0.0, 0.0] };
            let second = p[1] < 0.0 && prev[0] == p[0] && prev[1] == -p[1];
            let e = if second { f - 1 } else { f };
            let w = lambda * decay.powi(e as i32);
            for (t, x) in h.iter().enumerate() {
                for (s, y) in h.iter().enumerate() {
                    // causal: tau = t + 1; anti-causal: tau = 1 - (t + 1) = -t
                    let (r, q) = if causal {
                        (layout.index(t as i64 + 1), layout.index(s as i64 + 1))
                    } else {
                        (layout.index(-(t as i64)), layout.index(-(s as i64)))
                    };
                    k[(r, q)] += w * (x * y.conj()).re;
                }
            }
        }
    }
    k
}

#[test]
fn obf_matrix_and_factor_against_reference() {
    let layout = L;
    let c = [[0.6, 0.0], [0.3, 0.5], [0.3, -0.5]];
    let ac = [[-0.4, 0.0], [1.0 / -1.46, 0.0], [0.1, 0.8], [0.1, -0.8]];
    for &(lambda, fc, fa, decay) in &[(1.0, 3, 4, 1.0), (2.5, 6, 5, 0.7), (0.1, 1, 8, 0.3)] {
        let spec = obf(&c, &ac, lambda, Some(fc), Some(fa), Some(decay));
        let k = build(&spec, layout).unwrap();
        let want = obf_reference(layout, &c, &ac, lambda, fc, fa, decay);
        let m = k.matrix();
        assert!(rel_diff_mat(&m, &want) < 1e-12, "matrix {spec:?}: {}", rel_diff_mat(&m, &want));
        let f = k.factor().unwrap();
        assert!(!f.upper_triangular);
        assert_eq!(f.w.ncols(), fc + fa);
        assert!(rel_diff_mat(&wwt(&f.w), &want) < 1e-12, "factor {spec:?}");
    }
}

#[test]
fn obf_pair_order_in_list_does_not_matter_for_full_cycles() {
    // Conjugates listed apart and in reverse order: same span and, with decay 1, same kernel.
    let layout = FirLayout { n_ac: 4, n_c: 10 };
    let a = build(&obf(&[[0.3, -0.5], [0.6, 0.0], [0.3, 0.5]], &[], 2.0, None, None, None), layout).unwrap();
    let b = build(&obf(&[[0.6, 0.0], [0.3, 0.5], [0.3, -0.5]], &[], 2.0, None, None, None), layout).unwrap();
    assert!(rel_diff_mat(&a.matrix(), &b.matrix()) < 1e-12);
    assert!(rel_diff_mat(&wwt(&a.factor().unwrap().w), &b.matrix()) < 1e-12);
}

#[test]
fn obf_printer_poles_and_empty_sides() {
    let layout = FirLayout { n_ac: 100, n_c: 100 };
    let spec = obf(&[[0.141, 0.0], [-0.0905, 0.0]], &[[1.0 / -29.8, 0.0], [1.0 / -1.46, 0.0]], 1.0, None, None, None);
    let k = build(&spec, layout).unwrap();
    let f = k.factor().unwrap();
    assert_eq!(f.w.ncols(), 4);
    assert!(rel_diff_mat(&wwt(&f.w), &k.matrix()) < 1e-12);
    // no poles at all: rank 0, zero matrix
    let k = build(&obf(&[], &[], 1.0, Some(3), Some(0), None), L).unwrap();
    assert_eq!(k.factor().unwrap().w.ncols(), 0);
    assert_eq!(max_abs_mat(&k.matrix()), 0.0);
    // zero functions on one side
    let k = build(&obf(&[[0.5, 0.0]], &[[0.5, 0.0]], 1.0, Some(0), None, None), L).unwrap();
    assert_eq!(k.factor().unwrap().w.ncols(), 1);
}

#[test]
fn random_kernels_symmetric_psd() {
    let mut g = Lcg(12345);
    let layout = FirLayout { n_ac: 7, n_c: 9 };
    for _ in 0..40 {
        let lam = |g: &mut Lcg| 10f64.powf(g.range(-3.0, 3.0));
        let specs = vec![
            tc(lam(&mut g), g.range(0.01, 0.99), lam(&mut g), g.range(0.01, 0.99)),
            dc(lam(&mut g), g.range(0.01, 0.99), g.range(-0.99, 0.99), lam(&mut g), g.range(0.01, 0.99), g.range(-0.99, 0.99)),
            ss(lam(&mut g), g.range(0.3, 0.95), lam(&mut g), g.range(0.3, 0.95)),
            {
                let r = g.range(0.0, 0.9);
                let a = g.range(0.1, 3.0);
                obf(
                    &[[g.range(-0.9, 0.9), 0.0], [r * a.cos(), r * a.sin()], [r * a.cos(), -r * a.sin()]],
                    &[[g.range(-0.9, 0.9), 0.0]],
                    lam(&mut g),
                    Some(6),
                    Some(3),
                    Some(g.range(0.1, 1.0)),
                )
            },
            KernelSpec::Identity(IdentityParams { lambda: lam(&mut g) }),
        ];
        for spec in &specs {
            let k = build(spec, layout).unwrap();
            let m = k.matrix();
            for i in 0..m.nrows() {
                for j in 0..m.ncols() {
                    assert!((m[(i, j)] - m[(j, i)]).abs() <= 1e-14 * max_abs_mat(&m), "{spec:?} not symmetric");
                }
            }
            let ev = m.self_adjoint_eigenvalues(Side::Lower).unwrap();
            let (lo, hi) = (ev[0], ev[ev.len() - 1]);
            assert!(lo >= -1e-12 * hi, "{spec:?}: eigenvalues {lo} .. {hi}");
            let f = k.factor().unwrap();
            assert!(rel_diff_mat(&wwt(&f.w), &m) < 1e-12, "{spec:?}");
        }
    }
}

fn err_of(spec: KernelSpec) -> String {
    match build(&spec, L) {
        Ok(_) => panic!("{spec:?} accepted"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn validation_errors_name_the_field() {
    let cases: Vec<(KernelSpec, &str)> = vec![
        (tc(0.0, 0.5, 1.0, 0.5), "kernel.lambda_c"),
        (tc(f64::INFINITY, 0.5, 1.0, 0.5), "kernel.lambda_c"),
        (tc(1.0, 1.0, 1.0, 0.5), "kernel.beta_c"),
        (tc(1.0, 0.5, -1.0, 0.5), "kernel.lambda_ac"),
        (tc(1.0, 0.5, 1.0, 0.0), "kernel.beta_ac"),
        (tc(1.0, f64::NAN, 1.0, 0.5), "kernel.beta_c"),
        (dc(1.0, 0.5, 1.0, 1.0, 0.5, 0.0), "kernel.rho_c"),
        (dc(1.0, 0.5, 0.0, 1.0, 0.5, -1.0), "kernel.rho_ac"),
        (dc(1.0, 0.5, 0.0, 1.0, 1.5, 0.0), "kernel.beta_ac"),
        (ss(1.0, 0.0, 1.0, 0.5), "kernel.beta_c"),
        (ss(1.0, 0.5, f64::NAN, 0.5), "kernel.lambda_ac"),
        (KernelSpec::Identity(IdentityParams { lambda: -2.0 }), "kernel.lambda"),
        (obf(&[[0.5, 0.0]], &[], 0.0, None, None, None), "kernel.lambda"),
        (obf(&[[0.5, 0.0]], &[], 1.0, None, None, Some(0.0)), "kernel.decay"),
        (obf(&[[0.5, 0.0]], &[], 1.0, None, None, Some(1.5)), "kernel.decay"),
        (obf(&[[0.5, 0.0], [1.0, 0.0]], &[], 1.0, None, None, None), "kernel.causal_poles[1]"),
        (obf(&[], &[[0.8, 0.8]], 1.0, None, None, None), "kernel.anticausal_poles[0]"),
        (obf(&[[0.1, 0.3], [0.1, 0.2]], &[], 1.0, None, None, None), "kernel.causal_poles[0]"),
        (obf(&[], &[[0.0, 0.0], [0.1, -0.3]], 1.0, None, None, None), "kernel.anticausal_poles[1]"),
        (obf(&[[0.1, 0.3], [0.1, -0.3]], &[], 1.0, Some(3), None, None), "kernel.functions_c"),
        (obf(&[], &[[0.1, 0.3], [0.1, -0.3]], 1.0, None, Some(1), None), "kernel.functions_ac"),
    ];
    for (spec, field) in cases {
        let e = err_of(spec.clone());
        assert!(e.starts_with(&format!("{field}:")), "{spec:?}: {e}");
    }
}

// ---------- derivatives (phase 2) ----------

use kilc::kernel::grad::{contract_derivatives, factor_derivatives, from_unconstrained, to_unconstrained};

fn factor_at(template: &KernelSpec, values: &[f64], layout: FirLayout) -> Mat<f64> {
    let spec = from_unconstrained(template, values).unwrap();
    build(&spec, layout).unwrap().factor().unwrap().w
}

/// Analytic dW against central finite differences of `factor()` through `from_unconstrained`.
fn check_gradient(spec: &KernelSpec, layout: FirLayout, expect: &[&str]) {
    let (f, ders) = factor_derivatives(spec, layout).unwrap();
    let w = build(spec, layout).unwrap().factor().unwrap().w;
    assert_eq!(rel_diff_mat(&f.w, &w), 0.0, "factor_derivatives returns a different W");
    let coords = to_unconstrained(spec);
    let names: Vec<&str> = coords.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, expect);
    let dnames: Vec<&str> = ders.iter().map(|d| d.name.as_str()).collect();
    assert_eq!(dnames, expect);
    let v0: Vec<f64> = coords.iter().map(|(_, v)| *v).collect();
    // the round trip reproduces the same factor
    assert!(rel_diff_mat(&factor_at(spec, &v0, layout), &w) < 1e-12);
    let h = 1e-5;
    for (i, d) in ders.iter().enumerate() {
        let (vp, vm) = common::fd::steps(&v0, i, h);
        let fd = (factor_at(spec, &vp, layout) - factor_at(spec, &vm, layout)) * faer::Scale(1.0 / (2.0 * h));
        let scale = max_abs_mat(&d.dw) + 1e-8 * max_abs_mat(&w);
        let err = max_abs_mat(&(&fd - &d.dw)) / scale;
        assert!(err < 1e-6, "{spec:?}: d/d{}: rel err {err}", d.name);
        assert!(max_abs_mat(&d.dw) > 0.0, "{}: zero derivative", d.name);
    }
    check_contractions(spec, layout, &w, &ders);
}

/// `contract_derivatives` (the gradient's path, which for closed-form
/// families never forms dW) against the entry-wise sum `sum G o dW` of the
/// derivative matrices checked above, for a dense pseudo-random `G`.
fn check_contractions(spec: &KernelSpec, layout: FirLayout, w: &Mat<f64>, ders: &[kilc::kernel::grad::FactorDerivative]) {
    let mut rng = Lcg(0x9e3779b97f4a7c15);
    let g = Mat::from_fn(w.nrows(), w.ncols(), |_, _| rng.centered());
    let got = contract_derivatives(spec, layout, g.as_ref()).unwrap();
    assert_eq!(got.len(), ders.len());
    for (c, d) in got.iter().zip(ders) {
        let want: f64 = (0..w.ncols()).map(|j| (0..w.nrows()).map(|i| g[(i, j)] * d.dw[(i, j)]).sum::<f64>()).sum();
        let scale: f64 = (0..w.ncols()).map(|j| (0..w.nrows()).map(|i| (g[(i, j)] * d.dw[(i, j)]).abs()).sum::<f64>()).sum();
        assert!((c - want).abs() <= 1e-13 * scale, "{spec:?}: <G, d/d{}>: {c} vs {want}", d.name);
    }
}

#[test]
fn gradients_tc_dc_ss_identity() {
    let layout = FirLayout { n_ac: 4, n_c: 6 };
    let tc_names = ["log_lambda_c", "logit_beta_c", "log_lambda_ac", "logit_beta_ac"];
    check_gradient(&tc(2.0, 0.7, 0.5, 0.4), layout, &tc_names);
    check_gradient(&tc(1e6, 0.95, 3.0, 0.05), FirLayout { n_ac: 10, n_c: 25 }, &tc_names);
    let dc_names = ["log_lambda_c", "logit_beta_c", "atanh_rho_c", "log_lambda_ac", "logit_beta_ac", "atanh_rho_ac"];
    check_gradient(&dc(2.0, 0.7, 0.3, 0.5, 0.4, -0.6), layout, &dc_names);
    check_gradient(&dc(1.0, 0.9, 0.0, 4.0, 0.2, 0.95), FirLayout { n_ac: 8, n_c: 12 }, &dc_names);
    check_gradient(&ss(2.0, 0.7, 0.5, 0.6), FirLayout { n_ac: 3, n_c: 4 }, &tc_names);
    check_gradient(&KernelSpec::Identity(IdentityParams { lambda: 3.0 }), layout, &["log_lambda"]);
}

#[test]
fn gradients_obf() {
    let layout = FirLayout { n_ac: 12, n_c: 20 };
    let spec = obf(
        &[[0.6, 0.0], [0.3, 0.5], [0.3, -0.5]],
        &[[-0.4, 0.0], [0.1, -0.8], [-0.68, 0.0], [0.1, 0.8]],
        2.0,
        Some(7),
        Some(5),
        Some(0.8),
    );
    check_gradient(
        &spec,
        layout,
        &[
            "log_lambda",
            "logit_decay",
            "obf_c0_atanh",
            "obf_c1_logit_mod",
            "obf_c1_logit_angle",
            "obf_ac0_atanh",
            "obf_ac1_logit_mod",
            "obf_ac1_logit_angle",
            "obf_ac2_atanh",
        ],
    );
    // default decay (1) is held fixed; repeated listed poles get their own coordinates
    let spec = obf(&[[0.141, 0.0], [-0.0905, 0.0], [0.141, 0.0]], &[[1.0 / -29.8, 0.0]], 1.0, None, Some(3), None);
    check_gradient(&spec, FirLayout { n_ac: 6, n_c: 9 }, &["log_lambda", "obf_c0_atanh", "obf_c1_atanh", "obf_c2_atanh", "obf_ac0_atanh"]);
}

#[test]
fn unconstrained_round_trip_and_errors() {
    let specs = [
        tc(2.0, 0.7, 0.5, 0.4),
        dc(2.0, 0.7, -0.3, 0.5, 0.4, 0.6),
        ss(2.0, 0.7, 0.5, 0.6),
        KernelSpec::Identity(IdentityParams { lambda: 1e-9 }),
        obf(&[[0.3, -0.5], [0.6, 0.0], [0.3, 0.5]], &[[-0.2, 0.0]], 2.0, None, None, Some(0.5)),
    ];
    for spec in &specs {
        let v: Vec<f64> = to_unconstrained(spec).into_iter().map(|(_, x)| x).collect();
        let back = from_unconstrained(spec, &v).unwrap();
        let a = serde_json::to_value(spec).unwrap();
        let b = serde_json::to_value(&back).unwrap();
        let (a, b) = (a.as_object().unwrap(), b.as_object().unwrap());
        assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
        let flat = |x: &serde_json::Value| -> Vec<f64> {
            let mut out = Vec::new();
            fn walk(x: &serde_json::Value, out: &mut Vec<f64>) {
                match x {
                    serde_json::Value::Number(n) => out.push(n.as_f64().unwrap()),
                    serde_json::Value::Array(a) => a.iter().for_each(|y| walk(y, out)),
                    _ => {}
                }
            }
            walk(x, &mut out);
            out
        };
        for k in a.keys() {
            for (x, y) in flat(&a[k]).iter().zip(flat(&b[k])) {
                assert!((x - y).abs() <= 1e-12 * x.abs().max(1.0), "{spec:?} field {k}: {x} vs {y}");
            }
        }
    }
    let t = tc(2.0, 0.7, 0.5, 0.4);
    assert!(from_unconstrained(&t, &[0.0, 0.0]).is_err());
    let e = from_unconstrained(&t, &[0.0, f64::NAN, 0.0, 0.0]).unwrap_err().to_string();
    assert!(e.starts_with("kernel.logit_beta_c"), "{e}");
    // values whose image rounds onto the boundary are rejected
    let e = from_unconstrained(&t, &[0.0, 50.0, 0.0, 0.0]).unwrap_err().to_string();
    assert!(e.starts_with("kernel.beta_c"), "{e}");
    let o = obf(&[[0.5, 0.0]], &[], 1.0, None, None, Some(0.5));
    let e = from_unconstrained(&o, &[0.0, -800.0, 0.0]).unwrap_err().to_string();
    assert!(e.starts_with("kernel.decay"), "{e}");
    let e = from_unconstrained(&o, &[0.0, 0.0, 40.0]).unwrap_err().to_string();
    assert!(e.starts_with("kernel.causal_poles[0]"), "{e}");
}

/// The GPU gradient's chain rule: `closed_form_jacobian` against central
/// differences of `closed_form` through `from_unconstrained`, for every
/// family with a closed form.
#[test]
fn closed_form_jacobians_match_central_differences() {
    for spec in [tc(2.0, 0.7, 0.5, 0.4), dc(2.0, 0.7, 0.3, 0.5, 0.4, -0.6), KernelSpec::Identity(IdentityParams { lambda: 3.0 })] {
        let fam = spec.family_impl();
        let jac = fam.closed_form_jacobian(&spec).expect("a Jacobian");
        let v0: Vec<f64> = to_unconstrained(&spec).iter().map(|(_, v)| *v).collect();
        assert_eq!(jac.len(), v0.len(), "{spec:?}: one derivative per coordinate");
        let numbers = |v: &[f64]| {
            let c = fam.closed_form(&from_unconstrained(&spec, v).unwrap()).unwrap();
            [c.causal, c.anticausal].concat()
        };
        let h = 1e-6;
        for (i, d) in jac.iter().enumerate() {
            let (vp, vm) = common::fd::steps(&v0, i, h);
            let (np, nm) = (numbers(&vp), numbers(&vm));
            let analytic = [d.causal, d.anticausal].concat();
            for q in 0..8 {
                let fd = (np[q] - nm[q]) / (2.0 * h);
                assert!(
                    (fd - analytic[q]).abs() < 1e-7 * fd.abs().max(1.0),
                    "{spec:?}: coordinate {i}, number {q}: {} vs {fd}",
                    analytic[q]
                );
            }
        }
    }
}
