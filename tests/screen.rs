//! The structure screen (`kilc::evidence::screen`): the profiled log evidence
//! of every structure on a line, from one factor grown a tap at a time, equals
//! a fresh factorisation of each structure's own statistics (the square-root
//! form of `Prepared::profiled`, an independent computation) at every size.
mod common;
use common::small_loop;
use kilc::basis::{Basis, FirLayout, Nonlinear};
use kilc::config::KilcConfig;
use kilc::evidence::bank::evaluate_on;
use kilc::evidence::screen::{screen_line, Grow, ScreenLine, SidePrecision};
use kilc::evidence::Prepared;
use kilc::evidence::Statistics;
use kilc::kernel::dc::DcParams;
use kilc::kernel::identity::IdentityParams;
use kilc::kernel::tc::TcParams;
use kilc::kernel::KernelSpec;

fn stats(full: FirLayout, nonlinear: &[Nonlinear]) -> Statistics {
    let cl = small_loop::closed_loop();
    let trials = small_loop::trials(7, 2, 300);
    let basis = Basis { fir: Some(full), nonlinear: nonlinear.to_vec() };
    Statistics::from_trials(&cl, 1e-3, &basis, &trials).expect("statistics")
}

/// The fresh evidence of `kernel` (ratio form) at `layout`.
fn fresh(stats: &Statistics, kernel: &KernelSpec, alpha: f64, layout: FirLayout) -> f64 {
    let nonlinear = stats.basis.nonlinear.clone();
    let sub = stats.subset(&Basis { fir: Some(layout), nonlinear: nonlinear.clone() }).expect("subset");
    let cfg = KilcConfig::new(Some(layout), nonlinear, kernel.clone(), alpha, 1.0);
    evaluate_on(&Prepared::new(&sub), &cfg).expect("fresh evaluation").score
}

fn check(kernel: KernelSpec, alpha: f64, nonlinear: &[Nonlinear], line: ScreenLine) {
    let full = FirLayout { n_ac: 12, n_c: 20 };
    let s = stats(full, nonlinear);
    let cfg = KilcConfig::new(Some(full), nonlinear.to_vec(), kernel.clone(), alpha, 1.0);
    let screened = screen_line(&s, &cfg, line).expect("screen");
    assert_eq!(screened.len(), line.max + 1, "one value per order, 0 to max");
    for (k, lp) in screened {
        let want = fresh(&s, &kernel, alpha, line.layout(k));
        assert!((lp - want).abs() <= 1e-8 * want.abs().max(1.0), "{:?} at order {k}: screened {lp}, fresh {want}", line);
    }
}

fn dc() -> KernelSpec {
    KernelSpec::Dc(DcParams { lambda_c: 30.0, beta_c: 0.8, rho_c: -0.6, lambda_ac: 5.0, beta_ac: 0.6, rho_ac: 0.4 })
}

#[test]
fn dc_causal_line_matches_fresh_factorisations() {
    check(dc(), 2.0, &[Nonlinear::Coulomb], ScreenLine { grow: Grow::Causal, held: 5, max: 20 });
}

#[test]
fn dc_anticausal_line_matches_fresh_factorisations() {
    check(dc(), 2.0, &[Nonlinear::Coulomb], ScreenLine { grow: Grow::Anticausal, held: 7, max: 12 });
}

#[test]
fn tc_lines_match_fresh_factorisations() {
    let tc = KernelSpec::Tc(TcParams { lambda_c: 50.0, beta_c: 0.85, lambda_ac: 3.0, beta_ac: 0.5 });
    check(tc.clone(), 1.0, &[], ScreenLine { grow: Grow::Causal, held: 0, max: 20 });
    check(tc, 0.5, &[Nonlinear::Coulomb], ScreenLine { grow: Grow::Anticausal, held: 20, max: 12 });
}

#[test]
fn ridge_line_matches_fresh_factorisations() {
    let ridge = KernelSpec::Identity(IdentityParams { lambda: 4.0 });
    check(ridge, 1.0, &[Nonlinear::Coulomb], ScreenLine { grow: Grow::Causal, held: 12, max: 20 });
}

/// A correlation near its limit (the printer's DC sits at rho = -1): still the fresh values.
#[test]
fn dc_near_the_correlation_limit_matches() {
    let k = KernelSpec::Dc(DcParams { lambda_c: 1e4, beta_c: 0.97, rho_c: -0.999_999, lambda_ac: 1e3, beta_ac: 0.9, rho_ac: 0.99 });
    let full = FirLayout { n_ac: 12, n_c: 20 };
    let s = stats(full, &[Nonlinear::Coulomb]);
    let cfg = KilcConfig::new(Some(full), vec![Nonlinear::Coulomb], k.clone(), 1.0, 1.0);
    for line in [ScreenLine { grow: Grow::Causal, held: 3, max: 20 }, ScreenLine { grow: Grow::Anticausal, held: 9, max: 12 }] {
        for (order, lp) in screen_line(&s, &cfg, line).expect("screen") {
            let want = fresh(&s, &k, 1.0, line.layout(order));
            assert!((lp - want).abs() <= 1e-6 * want.abs().max(1.0), "{line:?} at {order}: {lp} vs {want}");
        }
    }
}

/// The bidiagonal precision is the inverse of the kernel's Cholesky factor:
/// `M K M^T = I` from the kernel's defining formula, entry by entry.
#[test]
fn dc_precision_whitens_the_kernel() {
    let (l, b, r, n) = (3.0, 0.7, -0.45, 15);
    let m = SidePrecision::dc(l, b, r, n);
    let k = |i: usize, j: usize| l * b.powf((i + j) as f64 / 2.0) * r.powi((i as i32 - j as i32).abs());
    let row = |i: usize, j: usize| -> f64 {
        if j == i {
            m.diag[i]
        } else if j + 1 == i {
            m.sub[i]
        } else {
            0.0
        }
    };
    for i in 0..n {
        for j in 0..n {
            let mut s = 0.0;
            for a in 0..n {
                for c in 0..n {
                    s += row(i, a) * k(a, c) * row(j, c);
                }
            }
            let want = if i == j { 1.0 } else { 0.0 };
            assert!((s - want).abs() < 1e-10, "(M K M^T)[{i},{j}] = {s}");
        }
    }
}
