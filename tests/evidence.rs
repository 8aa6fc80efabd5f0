//! Square-root evidence and posterior against the N-space formula.
use faer::linalg::solvers::DenseSolveCore;
use faer::Mat;
use kilc::basis::{Basis, Nonlinear};
use kilc::config::KilcConfig;
use kilc::evidence::{nspace, posterior, sqrt, Prepared, PriorFactor, Statistics};
use kilc::kernel::{FirLayout, IdentityParams, KernelFactor, KernelSpec};

mod common;
use common::lcg::Lcg;

/// Deterministic test data (the tests' LCG, independent of the crate's RNG).

fn random_problem(seed: u64, n: usize, p: usize) -> (Vec<Vec<f64>>, Vec<f64>) {
    let mut g = Lcg(seed);
    let cols: Vec<Vec<f64>> = (0..p).map(|j| (0..n).map(|_| g.next() * (1.0 + j as f64)).collect()).collect();
    let y = (0..n).map(|_| g.next()).collect();
    (cols, y)
}

fn to_mat(cols: &[Vec<f64>]) -> Mat<f64> {
    Mat::from_fn(cols[0].len(), cols.len(), |i, j| cols[j][i])
}

fn basis_of(p: usize) -> Basis {
    // p FIR taps (tau = 0..p-1) as bookkeeping for explicit columns.
    Basis { fir: Some(FirLayout { n_ac: 0, n_c: p - 1 }), nonlinear: vec![] }
}

fn check_against_nspace(w: Mat<f64>, upper: bool, gamma: f64, seed: u64) {
    let (n, p) = (40, w.nrows());
    let (cols, y) = random_problem(seed, n, p);
    let stats = Statistics::from_columns(&basis_of(p), &cols, &y).unwrap();
    let prepared = Prepared::new(&stats);
    let solved = prepared.factor(&w, upper, gamma).unwrap();
    let lp = solved.log_evidence().unwrap();
    let k = &w * w.transpose();
    let (lp_ref, theta_ref) = nspace::evidence_and_mean(&to_mat(&cols), &k, gamma, &y).unwrap();
    assert!((lp - lp_ref).abs() < 1e-9 * lp_ref.abs().max(1.0), "log evidence {lp} vs N-space {lp_ref}");
    let cfg = KilcConfig::new(None, vec![Nonlinear::Coulomb], KernelSpec::Identity(IdentityParams { lambda: 1.0 }), 1.0, gamma);
    let post = posterior::from_solved(&solved, &w, &cfg);
    for (a, b) in post.theta.iter().zip(&theta_ref) {
        assert!((a - b).abs() < 1e-9 * (1.0 + b.abs()), "theta {a} vs {b}");
    }
}

#[test]
fn dense_full_rank_factor_matches_nspace() {
    let mut g = Lcg(7);
    let w = Mat::from_fn(6, 6, |_, _| g.next());
    check_against_nspace(w, false, 0.3, 1);
}

#[test]
fn upper_triangular_factor_matches_nspace() {
    let mut g = Lcg(9);
    let w = Mat::from_fn(7, 7, |i, j| if i <= j { g.next() } else { 0.0 });
    check_against_nspace(w.clone(), true, 0.05, 2);
    // The structured path must agree with the dense path on the same factor.
    let (cols, y) = random_problem(2, 40, 7);
    let stats = Statistics::from_columns(&basis_of(7), &cols, &y).unwrap();
    let pr = Prepared::new(&stats);
    let a = pr.log_evidence(&w, true, 0.05).unwrap();
    let b = pr.log_evidence(&w, false, 0.05).unwrap();
    assert!((a - b).abs() < 1e-11 * a.abs());
}

#[test]
fn low_rank_factor_matches_nspace() {
    let mut g = Lcg(11);
    let w = Mat::from_fn(9, 3, |_, _| g.next());
    check_against_nspace(w, false, 1e-2, 3);
}

#[test]
fn posterior_covariance_matches_nspace() {
    let (n, p, gamma) = (30, 5, 0.2);
    let mut g = Lcg(5);
    let w = Mat::from_fn(p, p, |_, _| g.next());
    let (cols, y) = random_problem(4, n, p);
    let stats = Statistics::from_columns(&basis_of(p), &cols, &y).unwrap();
    let solved = Prepared::new(&stats).factor(&w, false, gamma).unwrap();
    let cfg = KilcConfig::new(None, vec![Nonlinear::Coulomb], KernelSpec::Identity(IdentityParams { lambda: 1.0 }), 1.0, gamma);
    let post = posterior::from_solved(&solved, &w, &cfg);
    // Cov = K - K Phi^T Sigma^-1 Phi K, by the N-space formula with explicit inverse.
    let phi = to_mat(&cols);
    let k = &w * w.transpose();
    let mut sigma = &phi * &k * phi.transpose();
    for i in 0..n {
        sigma[(i, i)] += gamma;
    }
    let sinv = sigma.partial_piv_lu().inverse();
    let cov = &k - &k * phi.transpose() * &sinv * &phi * &k;
    for i in 0..p {
        let s = cov[(i, i)].sqrt();
        assert!((post.theta_std[i] - s).abs() < 1e-9 * s, "std {} vs {s}", post.theta_std[i]);
    }
}

#[test]
fn least_squares_with_zero_gamma_matches_normal_equations() {
    let (n, p) = (50, 3);
    let (cols, y) = random_problem(8, n, p);
    let stats = Statistics::from_columns(&basis_of(p), &cols, &y).unwrap();
    let w = Mat::<f64>::identity(p, p);
    let solved = Prepared::new(&stats).factor(&w, true, 0.0).unwrap();
    let cfg = KilcConfig::new(None, vec![Nonlinear::Coulomb], KernelSpec::Identity(IdentityParams { lambda: 1.0 }), 1.0, 0.0);
    let post = posterior::from_solved(&solved, &w, &cfg);
    // Normal equations (well conditioned here), solved by Cramer-free LU.
    let phi = to_mat(&cols);
    let g = phi.transpose() * &phi;
    let b = phi.transpose() * Mat::from_fn(n, 1, |i, _| y[i]);
    let x = g.partial_piv_lu().inverse() * b;
    for j in 0..p {
        assert!((post.theta[j] - x[(j, 0)]).abs() < 1e-10 * (1.0 + x[(j, 0)].abs()));
    }
    assert!(post.log_evidence.is_none());
}

#[test]
fn combined_statistics_equal_stacked_data() {
    let (n, p) = (40, 4);
    let (cols, y) = random_problem(12, n, p);
    let basis = basis_of(p);
    let all = Statistics::from_columns(&basis, &cols, &y).unwrap();
    let half = |lo: usize, hi: usize| {
        let c: Vec<Vec<f64>> = cols.iter().map(|c| c[lo..hi].to_vec()).collect();
        Statistics::from_columns(&basis, &c, &y[lo..hi]).unwrap()
    };
    let comb = half(0, 15).combine(&half(15, n)).unwrap();
    let mut g = Lcg(3);
    let w = Mat::from_fn(p, p, |_, _| g.next());
    let a = Prepared::new(&all).log_evidence(&w, false, 0.1).unwrap();
    let b = Prepared::new(&comb).log_evidence(&w, false, 0.1).unwrap();
    assert!((a - b).abs() < 1e-10 * a.abs(), "{a} vs {b}");
}

#[test]
fn subset_statistics_equal_direct_statistics() {
    let n = 50;
    let full = Basis { fir: Some(FirLayout { n_ac: 2, n_c: 3 }), nonlinear: vec![Nonlinear::Coulomb, Nonlinear::Velocity] };
    let (cols, y) = random_problem(21, n, full.n_theta());
    let stats = Statistics::from_columns(&full, &cols, &y).unwrap();
    let sub = Basis { fir: Some(FirLayout { n_ac: 1, n_c: 2 }), nonlinear: vec![Nonlinear::Velocity] };
    // taps -1..=2 are full indices 1..=4; velocity is index 7.
    let sel: Vec<Vec<f64>> = [1, 2, 3, 4, 7].iter().map(|&j| cols[j].clone()).collect();
    let direct = Statistics::from_columns(&sub, &sel, &y).unwrap();
    let via = stats.subset(&sub).unwrap();
    let mut g = Lcg(4);
    let w = Mat::from_fn(5, 5, |_, _| g.next());
    let a = Prepared::new(&direct).log_evidence(&w, false, 0.07).unwrap();
    let b = Prepared::new(&via).log_evidence(&w, false, 0.07).unwrap();
    assert!((a - b).abs() < 1e-10 * a.abs(), "{a} vs {b}");
}

#[test]
fn triangularise_reproduces_gram_matrix() {
    // T^T T must equal M^T M for the stacked matrix (independent dense product).
    let (k, m, gamma) = (7, 4, 0.3);
    let mut g = Lcg(17);
    let b: Vec<f64> = (0..k * (m + 1)).map(|_| g.next()).collect();
    let sf = sqrt::triangularise(&b, k, m, false, gamma);
    let stacked = Mat::from_fn(k + m, m + 1, |i, j| {
        if i < k {
            b[j * k + i]
        } else if j == i - k {
            gamma.sqrt()
        } else {
            0.0
        }
    });
    let gram = stacked.transpose() * &stacked;
    let t = Mat::from_fn(m + 1, m + 1, |i, j| sf.get(i, j));
    let tt = t.transpose() * &t;
    for i in 0..=m {
        for j in 0..=m {
            assert!((gram[(i, j)] - tt[(i, j)]).abs() < 1e-12 * (1.0 + gram[(i, j)].abs()));
        }
    }
    let _ = PriorFactor::new(Some(KernelFactor { w: Mat::identity(2, 2), upper_triangular: true }), 1.0, 1);
}
