//! The tuner: analytic gradients against finite differences, profiling against
//! the explicit evidence, search-space validation, and recovery of known priors.
use faer::c64;
use kilc::backend::cpu::CpuBackend;
use kilc::backend::StatsBank;
use kilc::basis::{Basis, Nonlinear};
use kilc::evidence::{log_evidence, Prepared, PriorFactor, Statistics};
use kilc::kernel::{FirLayout, KernelSpec, TcParams};
use kilc::tune::candidate::{scaled_config, Candidate, Stage};
use kilc::tune::space::SearchSpace;
use kilc::tune::{design, evaluate_one, gradient, templates, Tuner};
use std::collections::HashMap;

mod common;
use common::fd;
use common::lcg::Lcg;

fn random_stats(layout: FirLayout, n: usize, seed: u64) -> Statistics {
    let basis = Basis { fir: Some(layout), nonlinear: vec![Nonlinear::Coulomb] };
    let mut g = Lcg(seed);
    let r: Vec<f64> = (0..n).map(|_| g.next()).collect();
    let cols = basis.columns(&r, 1.0);
    let y: Vec<f64> = (0..n).map(|i| 0.7 * cols[2][i] - 0.3 * cols[3][i] + 0.1 * g.next()).collect();
    Statistics::from_columns(&basis, &cols, &y).unwrap()
}

fn small_space(layout: FirLayout) -> SearchSpace {
    let text = format!(
        "families = [\"tc\", \"dc\", \"ss\", \"obf\", \"identity\"]\nn_ac = [{}]\nn_c = [{}]\npoints = 8\nrefine = 1\nunits = \"user\"\nscale = {{ min = 1e-2, max = 1e2 }}\nalpha = {{ min = 1e-2, max = 1e2 }}\n[obf]\nrandom_sets = 1\nfunctions = [2, 3]\n",
        layout.n_ac, layout.n_c
    );
    SearchSpace::from_toml_str(&text, "test space").unwrap()
}

/// The analytic gradient at `x` against central differences of the
/// profiled evidence (`fourth`: fourth order with step `h`, else second order),
/// to `tol` relative; the value against `profiled` to 1e-10.
fn check_gradient_at(prepared: &Prepared, t: &kilc::tune::candidate::Template, x: &[f64], h: f64, fourth: bool, tol: f64) {
    let (lp, g) = gradient::score_and_gradient(prepared, t, x).unwrap();
    let f = |xx: &[f64]| {
        let prior = PriorFactor::from_config(&t.ratio_config(xx)).unwrap();
        prepared.profiled(&prior.w, prior.upper_triangular).unwrap().log_evidence
    };
    assert!((lp - f(x)).abs() < 1e-10 * lp.abs().max(1.0));
    for i in 0..x.len() {
        let fd = if fourth { fd::central4(&f, x, i, h) } else { fd::central(&f, x, i, h) };
        assert!(
            (g[i] - fd).abs() <= tol * fd.abs().max(1.0),
            "{} ({}): analytic {} vs finite difference {fd}",
            t.family,
            t.params[i].name,
            g[i]
        );
    }
}

#[test]
fn gradient_matches_finite_differences_for_every_family() {
    let layout = FirLayout { n_ac: 3, n_c: 5 };
    let stats = random_stats(layout, 80, 3);
    let prepared = Prepared::new(&stats);
    let zeros = vec![c64::new(0.3, 0.0), c64::new(-2.0, 0.0), c64::new(0.4, 0.5), c64::new(0.4, -0.5)];
    let tmpl = templates(&small_space(layout), &zeros, 1.0, 1.0, 5);
    let mut families = std::collections::HashSet::new();
    for (t, fixed) in &tmpl {
        let x = design::points(t, fixed, 3, 9)[2].clone();
        check_gradient_at(&prepared, t, &x, 1e-5, false, 2e-5);
        families.insert(t.family.clone());
    }
    // The five families and, by default, the OBF+TC sum.
    assert_eq!(families.len(), 6, "every family was checked");
}

#[test]
fn gradient_matches_finite_differences_at_a_blocked_size() {
    // n_theta = 152: the triangular products of the square-upper path (only
    // the upper triangle of d log p / dW is formed) recurse into blocks here.
    let layout = FirLayout { n_ac: 50, n_c: 100 };
    let stats = random_stats(layout, 600, 11);
    let prepared = Prepared::new(&stats);
    let space = SearchSpace::from_toml_str(
        &format!("families = [\"tc\", \"dc\"]\nn_ac = [{}]\nn_c = [{}]\nunits = \"user\"\n", layout.n_ac, layout.n_c),
        "test space",
    )
    .unwrap();
    let tmpl = templates(&space, &[], 1.0, 1.0, 1);
    assert_eq!(tmpl.len(), 2);
    for (t, fixed) in &tmpl {
        let x = design::points(t, fixed, 3, 5)[1].clone();
        check_gradient_at(&prepared, t, &x, 1e-4, true, 1e-5);
    }
}

#[test]
fn profiled_evidence_equals_explicit_evidence_at_its_gamma() {
    // The profiled optimum, written back in the user's units, must give the same
    // evidence through the plain (non-profiled) path, and any other gamma less.
    let layout = FirLayout { n_ac: 2, n_c: 4 };
    let stats = random_stats(layout, 60, 4);
    let tmpl = templates(&small_space(layout), &[], 1.0, 1.0, 1);
    let bank = StatsBank { by_layout: HashMap::from([((2, 4), Prepared::new(&stats))]) };
    let ts: Vec<_> = tmpl.iter().map(|(t, _)| t.clone()).collect();
    for (i, (t, fixed)) in tmpl.iter().enumerate() {
        let x = design::points(t, fixed, 2, 3)[1].clone();
        let e = evaluate_one(&bank, &ts, &Candidate { template: i, x: x.clone(), stage: Stage::Grid }).unwrap();
        let cfg = scaled_config(&t.ratio_config(&x), e.gamma);
        let lp = log_evidence(&stats, &cfg).unwrap();
        assert!((lp - e.score).abs() < 1e-9 * lp.abs(), "{}: {lp} vs {}", t.family, e.score);
        for f in [0.5, 2.0] {
            let other = scaled_config(&t.ratio_config(&x), e.gamma * f);
            let mut o2 = other.clone();
            // Same ratios, other overall scale: must be lower.
            o2.gamma = e.gamma * f;
            assert!(log_evidence(&stats, &o2).unwrap() < lp);
        }
    }
}

#[test]
fn tuner_beats_the_true_hyperparameters_on_data_from_a_tc_prior() {
    // Draw theta from a known TC prior, Y = Phi theta + noise; the tuner's best
    // evidence must be at least the evidence of the true hyperparameters, and
    // the true decay rates must lie in the region the search reports as good.
    let layout = FirLayout { n_ac: 4, n_c: 60 };
    let basis = Basis { fir: Some(layout), nonlinear: vec![Nonlinear::Coulomb] };
    let n = 400;
    let mut g = Lcg(77);
    let r: Vec<f64> = (0..n).map(|_| g.next()).collect();
    let cols = basis.columns(&r, 1.0);
    let truth = KernelSpec::Tc(TcParams { lambda_c: 4.0, beta_c: 0.9, lambda_ac: 1.0, beta_ac: 0.6 });
    let (alpha, gamma) = (2.0f64, 0.01f64);
    let kf = kilc::kernel::build(&truth, layout).unwrap().factor().unwrap();
    let prior = PriorFactor::new(Some(kf), alpha, 1);
    let z: Vec<f64> = (0..prior.w.ncols()).map(|_| g.normal()).collect();
    let theta: Vec<f64> = (0..prior.w.nrows()).map(|i| (0..z.len()).map(|j| prior.w[(i, j)] * z[j]).sum()).collect();
    let y: Vec<f64> = (0..n).map(|t| (0..theta.len()).map(|j| cols[j][t] * theta[j]).sum::<f64>() + gamma.sqrt() * g.normal()).collect();
    let stats = Statistics::from_columns(&basis, &cols, &y).unwrap();
    let true_cfg = kilc::config::KilcConfig::new(Some(layout), vec![Nonlinear::Coulomb], truth, alpha, gamma);
    let lp_true = log_evidence(&stats, &true_cfg).unwrap();
    let space = SearchSpace::from_toml_str(
        "families = [\"tc\"]\nn_ac = [4]\nn_c = [60]\npoints = 256\nrefine = 2\nunits = \"user\"\nscale = { min = 1e-1, max = 1e5 }\nalpha = { min = 1e-1, max = 1e5 }\nbeta = { min = 0.3, max = 0.99 }\n",
        "tc space",
    )
    .unwrap();
    let res = Tuner::new(&stats).space(&space).seed(1).run().unwrap();
    let best = res.best.log_evidence.unwrap();
    assert!(best >= lp_true, "tuned {best} < true {lp_true}");
    // The reported region (95 % Laplace intervals) contains the true decay rates.
    for (name, truth) in [("beta_c", 0.9), ("beta_ac", 0.6)] {
        let iv = res.region.iter().find(|iv| iv.name == name).expect("interval reported");
        assert!(iv.lo <= truth && truth <= iv.hi, "true {name} {truth} outside the reported region [{}, {}]", iv.lo, iv.hi);
        if name == "beta_c" {
            // 61 causal taps determine beta_c well (4 anti-causal taps do not determine beta_ac).
            assert!(iv.hi - iv.lo < 0.1, "{name} interval [{}, {}] is uninformative", iv.lo, iv.hi);
        }
    }
    let bc = match res.best.kernel {
        KernelSpec::Tc(TcParams { beta_c, .. }) => beta_c,
        _ => unreachable!(),
    };
    assert!((bc - 0.9).abs() < 0.06, "best beta_c {bc} far from the true 0.9");
    // The landscape is a window around the optimum (1 - beta on log axes),
    // not the whole box: it spans the reported beta_c interval, lies inside
    // the box, and its largest cell is next to the refined optimum.
    let sl = res.landscape.as_ref().expect("landscape");
    assert_eq!((sl.x_name.as_str(), sl.y_name.as_str()), ("beta_c", "beta_ac"));
    assert!(sl.log_x && sl.log_y);
    assert!(sl.xs.windows(2).all(|w| w[0] < w[1]) && sl.ys.windows(2).all(|w| w[0] < w[1]), "axes increase");
    let iv = res.region.iter().find(|iv| iv.name == "beta_c").unwrap();
    let (x0, x1) = (sl.xs[0], sl.xs[sl.xs.len() - 1]);
    assert!(x0 <= 1.0 - iv.hi && 1.0 - iv.lo <= x1, "window [{x0}, {x1}] of 1 - beta_c misses the interval [{}, {}]", iv.lo, iv.hi);
    let t = &res.templates[res.ranked[0].candidate.template];
    let pc = t.params.iter().find(|p| p.name == "beta_c").unwrap();
    let rate = |c: f64| 1.0 / (1.0 + c.exp()); // 1 - beta at coordinate c
    let space_box = (rate(pc.lo.max(pc.hi)), rate(pc.lo.min(pc.hi)));
    assert!(x0 >= space_box.0 * (1.0 - 1e-9) && x1 <= space_box.1 * (1.0 + 1e-9), "window [{x0}, {x1}] outside the box");
    assert!(x1 / x0 < space_box.1 / space_box.0 / 10.0, "window [{x0}, {x1}] is (nearly) the whole box");
    let (mut bi, mut bj, mut bv) = (0, 0, f64::NEG_INFINITY);
    for (j, row) in sl.values.iter().enumerate() {
        for (i, &v) in row.iter().enumerate() {
            if v > bv {
                (bi, bj, bv) = (i, j, v);
            }
        }
    }
    let nearest = |axis: &[f64], v: f64| (0..axis.len()).min_by(|&a, &b| (axis[a] - v).abs().total_cmp(&(axis[b] - v).abs())).unwrap();
    let (bc_ac, oi) = match res.best.kernel {
        KernelSpec::Tc(TcParams { beta_ac, beta_c, .. }) => (nearest(&sl.ys, 1.0 - beta_ac), nearest(&sl.xs, 1.0 - beta_c)),
        _ => unreachable!(),
    };
    assert!(bi.abs_diff(oi) <= 1 && bj.abs_diff(bc_ac) <= 1, "largest cell ({bi}, {bj}) vs optimum cell ({oi}, {bc_ac})");
    assert!(bv <= best + 1e-6 * best.abs(), "a slice cell {bv} above the refined optimum {best}");
}

#[test]
fn bad_search_spaces_are_rejected_naming_the_field() {
    let cases = [
        ("n_ac = []", "n_ac"),
        ("beta = { min = 0.5, max = 1.0 }", "beta"),
        ("beta = { min = 0.9, max = 0.5 }", "beta"),
        ("families = [\"tc\", \"nope\"]", "families[1]"),
        ("[obf]\ncausal_poles = [[1.2, 0.0]]", "obf.causal_poles[0]"),
        ("bogus = 1", "bogus"),
        ("scale = { min = -1.0, max = 1.0 }", "scale"),
    ];
    for (text, field) in cases {
        let err = SearchSpace::from_toml_str(text, "space.toml").unwrap_err().to_string();
        assert!(err.contains("space.toml") && err.contains(field), "'{text}': {err}");
        assert!(!err.contains('\n'));
    }
    let s = SearchSpace::from_toml_str("n_ac = [100]\nn_c = [100]", "space.toml").unwrap();
    assert!(s.check_length(200).unwrap_err().to_string().contains("n_ac"));
    assert!(s.check_length(201).is_ok());
}

/// The CPU backend with stage 2 in lockstep batches (as the GPU backend runs it).
struct Lockstep;
impl kilc::backend::EvidenceBackend for Lockstep {
    fn name(&self) -> String {
        "cpu in lockstep".into()
    }
    fn precision(&self) -> &'static str {
        "f64"
    }
    fn evaluate_configs(
        &self,
        bank: &StatsBank,
        items: &[kilc::config::KilcConfig],
        request: kilc::backend::Request,
    ) -> Vec<kilc::error::Result<kilc::backend::Evaluation>> {
        kilc::backend::EvidenceBackend::evaluate_configs(&CpuBackend, bank, items, request)
    }
    fn lockstep(&self) -> bool {
        true
    }
}

#[test]
fn stage_two_in_lockstep_batches_follows_the_same_paths() {
    // Every start's L-BFGS asks the backend for its points in rounds; each run's
    // sequence of points is the one it follows alone, so the tune is the same to
    // the last bit: the same optimum, the same evaluations, the same ranking.
    let layout = FirLayout { n_ac: 3, n_c: 8 };
    let stats = random_stats(layout, 120, 9);
    let space = SearchSpace::from_toml_str(
        "families = [\"tc\", \"dc\"]\nn_ac = [3]\nn_c = [8]\npoints = 32\nrefine = 3\nunits = \"user\"\nscale = { min = 1e-2, max = 1e2 }\nalpha = { min = 1e-2, max = 1e2 }\n",
        "space",
    )
    .unwrap();
    let a = Tuner::new(&stats).space(&space).seed(3).run().unwrap();
    let b = Tuner::new(&stats).space(&space).backend(&Lockstep).seed(3).run().unwrap();
    assert!(a.ranked.iter().filter(|r| r.candidate.stage == Stage::Refined).count() >= 3, "stage 2 ran");
    assert_eq!(a.best.log_evidence, b.best.log_evidence);
    assert_eq!(a.evaluations, b.evaluations);
    assert_eq!(a.ranked.len(), b.ranked.len());
    for (x, y) in a.ranked.iter().zip(&b.ranked) {
        assert_eq!(x.candidate, y.candidate);
    }
}
