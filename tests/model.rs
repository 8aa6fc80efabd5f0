//! Integration tests of the model layer against independent derivations.
//!
//! The impulse-response oracle is a double-double (about 32 digits)
//! recursion of the closed-loop polynomials, expanded from the factored
//! printer data written out below (not taken from the code under test).
use faer::c64;
use kilc::model::{simulate_trial, ClosedLoop, Model, TransferFunction, TrialSettings};
use kilc::reference::{build, total_samples, Profile, Segment};
use kilc::rng::Rng;
use kilc::KilcError;
use std::path::PathBuf;

mod common;
use common::compare::{max_abs, max_abs_diff, max_abs_mat, rel_diff, rel_diff_mat};

// ---------------------------------------------------------------- double-double

#[derive(Debug, Clone, Copy, PartialEq)]
struct Dd {
    hi: f64,
    lo: f64,
}

fn two_sum(a: f64, b: f64) -> Dd {
    let s = a + b;
    let bb = s - a;
    Dd { hi: s, lo: (a - (s - bb)) + (b - bb) }
}

impl Dd {
    fn new(x: f64) -> Dd {
        Dd { hi: x, lo: 0.0 }
    }
    fn add(self, o: Dd) -> Dd {
        let s = two_sum(self.hi, o.hi);
        let t = two_sum(self.lo, o.lo);
        let u = two_sum(s.hi, s.lo + t.hi);
        two_sum(u.hi, u.lo + t.lo)
    }
    fn neg(self) -> Dd {
        Dd { hi: -self.hi, lo: -self.lo }
    }
    fn sub(self, o: Dd) -> Dd {
        self.add(o.neg())
    }
    fn mul(self, o: Dd) -> Dd {
        let p = self.hi * o.hi;
        let e = self.hi.mul_add(o.hi, -p);
        two_sum(p, e + (self.hi * o.lo + self.lo * o.hi))
    }
    fn div(self, o: Dd) -> Dd {
        let q1 = self.hi / o.hi;
        let r = self.sub(o.mul(Dd::new(q1)));
        let q2 = r.hi / o.hi;
        let r = r.sub(o.mul(Dd::new(q2)));
        two_sum(q1, q2).add(Dd::new(r.hi / o.hi))
    }
    fn to_f64(self) -> f64 {
        self.hi + self.lo
    }
}

fn dd_mul(a: &[Dd], b: &[Dd]) -> Vec<Dd> {
    let mut r = vec![Dd::new(0.0); a.len() + b.len() - 1];
    for (i, &x) in a.iter().enumerate() {
        for (j, &y) in b.iter().enumerate() {
            r[i + j] = r[i + j].add(x.mul(y));
        }
    }
    r
}

fn dd_add(a: &[Dd], b: &[Dd]) -> Vec<Dd> {
    let n = a.len().max(b.len());
    let pad = |p: &[Dd]| {
        let mut v = vec![Dd::new(0.0); n - p.len()];
        v.extend_from_slice(p);
        v
    };
    pad(a).iter().zip(pad(b)).map(|(x, y)| x.add(y)).collect()
}

fn dd_vec(x: &[f64]) -> Vec<Dd> {
    x.iter().map(|&v| Dd::new(v)).collect()
}

/// Impulse response of `num/den` (descending powers, monic den) by recursion.
fn dd_impulse(num: &[Dd], den: &[Dd], n: usize) -> Vec<f64> {
    let deg = den.len() - 1;
    let mut b = vec![Dd::new(0.0); den.len() - num.len()];
    b.extend_from_slice(num);
    let mut y: Vec<Dd> = Vec::with_capacity(n);
    for t in 0..n {
        let mut acc = if t <= deg { b[t] } else { Dd::new(0.0) };
        for k in 1..=deg.min(t) {
            acc = acc.sub(den[k].mul(y[t - k]));
        }
        y.push(acc.div(den[0]));
    }
    y.iter().map(|v| v.to_f64()).collect()
}

/// Same recursion in plain f64 (to show what the expanded polynomial loses).
fn f64_impulse(num: &[f64], den: &[f64], n: usize) -> Vec<f64> {
    let deg = den.len() - 1;
    let mut b = vec![0.0; den.len() - num.len()];
    b.extend_from_slice(num);
    let mut y: Vec<f64> = Vec::with_capacity(n);
    for t in 0..n {
        let mut acc = if t <= deg { b[t] } else { 0.0 };
        for k in 1..=deg.min(t) {
            acc -= den[k] * y[t - k];
        }
        y.push(acc / den[0]);
    }
    y
}

// ------------------------------------------------------------ printer data

const GAIN: f64 = 2.941176470588235e-9; // 1 / 3.40e8
const ZEROS: [f64; 4] = [-29.8, -1.46, 0.141, -0.0905];
const REAL_POLES: [f64; 5] = [0.0, 0.0, 0.0, 1.0, 1.0];
const PAIR: (f64, f64) = (0.835, 0.43448245073880715);
const C_NUM: [f64; 3] = [109.0, 4.28, -104.0];
const C_DEN: [f64; 3] = [1.0, -1.65, 0.704];

/// Closed-loop polynomials in double-double: (Np Dc, Dp Dc, Dp Dc + k Np Nc).
fn printer_polys(controller_gain: f64) -> (Vec<Dd>, Vec<Dd>, Vec<Dd>) {
    let mut np = vec![Dd::new(GAIN)];
    for z in ZEROS {
        np = dd_mul(&np, &[Dd::new(1.0), Dd::new(-z)]);
    }
    let mut dp = vec![Dd::new(1.0)];
    for p in REAL_POLES {
        dp = dd_mul(&dp, &[Dd::new(1.0), Dd::new(-p)]);
    }
    let (s, w) = (Dd::new(PAIR.0), Dd::new(PAIR.1));
    dp = dd_mul(&dp, &[Dd::new(1.0), s.mul(Dd::new(-2.0)), s.mul(s).add(w.mul(w))]);
    let nc: Vec<Dd> = C_NUM.iter().map(|&c| Dd::new(c).mul(Dd::new(controller_gain))).collect();
    let dc = dd_vec(&C_DEN);
    let num_sp = dd_mul(&np, &dc);
    let num_s = dd_mul(&dp, &dc);
    let den = dd_add(&num_s, &dd_mul(&np, &nc));
    (num_sp, num_s, den)
}

/// Schur-Cohn test: all roots strictly inside the unit disk (double-double).
fn schur_cohn_stable(p: &[Dd]) -> bool {
    let mut p = p.to_vec();
    while p.len() > 1 {
        let n = p.len() - 1;
        let (a0, an) = (p[0], p[n]);
        if an.to_f64().abs() >= a0.to_f64().abs() {
            return false;
        }
        let q: Vec<Dd> = (0..n).map(|i| a0.mul(p[i]).sub(an.mul(p[n - i]))).collect();
        let lead = q[0];
        p = q.iter().map(|c| c.div(lead)).collect();
    }
    true
}

fn printer_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("experiments/printer/model.toml")
}

fn printer() -> Model {
    match Model::load(&printer_path()) {
        Ok(m) => m,
        Err(e) => panic!("{e}"),
    }
}

// ------------------------------------------------------------------- tests

#[test]
fn printer_file_matches_the_paper_data() {
    let m = printer();
    assert_eq!(m.sample_time, 1e-3);
    assert_eq!(m.plant.relative_degree(), 3);
    // den of the plant = z^3 (z-1)^2 (z^2 - 1.67 z + 0.886), expanded here by hand:
    // (z-1)^2 = z^2 - 2z + 1; times (z^2 - 1.67z + 0.886)
    //   = z^4 - 3.67 z^3 + 5.226 z^2 - 3.442 z + 0.886, then times z^3.
    let expected = [1.0, -3.67, 5.226, -3.442, 0.886, 0.0, 0.0, 0.0];
    let den = m.plant.den();
    assert_eq!(den.len(), expected.len());
    for (a, b) in den.iter().zip(expected) {
        assert!((a - b).abs() < 1e-12, "{den:?}");
    }
    // Controller poles: roots of z^2 - 1.65 z + 0.704 (negative discriminant): 0.825 +- j sqrt(0.704 - 0.825^2).
    let im = (0.704f64 - 0.825 * 0.825).sqrt();
    let poles = m.controller.poles();
    assert_eq!(poles.len(), 2);
    for p in &poles {
        assert!((p.re - 0.825).abs() < 1e-12 && (p.im.abs() - im).abs() < 1e-12, "{poles:?}");
    }
    assert!((poles[0].im + poles[1].im).abs() < 1e-12);
    // Controller zeros: 109 z^2 + 4.28 z - 104.
    let disc = 4.28f64 * 4.28 + 4.0 * 109.0 * 104.0;
    for z in m.controller.zeros() {
        let ok = [(-4.28 - disc.sqrt()) / 218.0, (-4.28 + disc.sqrt()) / 218.0].iter().any(|r| (z.re - r).abs() < 1e-12);
        assert!(ok && z.im.abs() < 1e-12, "{z:?}");
    }
    // Plant zeros and gain round-trip.
    let mut zs: Vec<f64> = m.plant.zeros().iter().map(|z| z.re).collect();
    zs.sort_by(f64::total_cmp);
    assert_eq!(zs, vec![-29.8, -1.46, -0.0905, 0.141]);
    assert!((m.plant.num()[0] * 3.40e8 - 1.0).abs() < 1e-15);
}

#[test]
fn printer_closed_loop_poles_and_stability() {
    let cl = printer().closed_loop();
    let poles = cl.poles();
    assert_eq!(poles.len(), 9);
    // DESIGN.md section 6 (independent implementation): 0.99869 +- 0.01299j, |p| = 0.99878.
    for target in [c64::new(0.99869, 0.01299), c64::new(0.99869, -0.01299)] {
        let best = poles.iter().map(|p| (p - target).norm()).fold(f64::INFINITY, f64::min);
        assert!(best < 1e-5, "no pole near {target:?}: {poles:?}");
    }
    let max_mod = poles.iter().map(|p| p.norm()).fold(0.0, f64::max);
    assert!((max_mod - 0.99878).abs() < 1e-5, "{max_mod}");
    // Every pole is a root of the expanded closed-loop polynomial, and their sum is -a1.
    let (_, _, den) = printer_polys(1.0);
    let a: Vec<f64> = den.iter().map(|d| d.to_f64()).collect();
    let sum: f64 = poles.iter().map(|p| p.re).sum();
    assert!((sum + a[1]).abs() < 1e-10, "sum {sum} vs {}", -a[1]);
    assert!(cl.is_stable());
    assert!(cl.ensure_stable("printer").is_ok());
    assert!(schur_cohn_stable(&den), "Schur-Cohn disagrees with the nominal loop");
}

#[test]
fn destabilised_loop_is_reported_unstable() {
    let m = printer();
    let hot = Model { controller: m.controller.scaled(100.0), ..m.clone() };
    // Independent argument: Schur-Cohn on the expanded polynomial Dp Dc + 100 Np Nc.
    let (_, _, den) = printer_polys(100.0);
    assert!(!schur_cohn_stable(&den));
    let cl = hot.closed_loop();
    assert!(!cl.is_stable());
    match cl.ensure_stable("hot.toml") {
        Err(KilcError::Unstable { origin, modulus, count, total, worst }) => {
            assert_eq!(origin, "hot.toml");
            assert!(modulus >= 1.0 && count >= 1 && total == 9, "{modulus} {count} {total}");
            assert!(worst.ends_with('j'), "{worst}");
        }
        other => panic!("expected Unstable, got {other:?}"),
    }
    // The message is one line.
    let msg = cl.ensure_stable("hot.toml").err().map(|e| e.to_string()).unwrap_or_default();
    assert!(msg.starts_with("hot.toml: closed loop is unstable") && !msg.contains('\n'), "{msg}");
}

#[test]
fn impulse_responses_match_double_double_oracle() {
    let cl = printer().closed_loop();
    let (num_sp, num_s, den) = printer_polys(1.0);
    for n in [1200, 3000] {
        let ref_sp = dd_impulse(&num_sp, &den, n);
        let ref_s = dd_impulse(&num_s, &den, n);
        let e_sp = rel_diff(&cl.impulse_sp(n), &ref_sp);
        let e_s = rel_diff(&cl.impulse_s(n), &ref_s);
        eprintln!("N = {n}: state space rel. error SP {e_sp:.2e}, S {e_s:.2e}");
        assert!(e_sp < 1e-11, "h_SP relative error {e_sp:e} at N = {n}");
        assert!(e_s < 1e-11, "h_S relative error {e_s:e} at N = {n}");
        // The plain f64 expanded-polynomial recursion, for comparison.
        let f = |p: &[Dd]| p.iter().map(|d| d.to_f64()).collect::<Vec<f64>>();
        let naive = rel_diff(&f64_impulse(&f(&num_sp), &f(&den), n), &ref_sp);
        eprintln!("N = {n}: f64 polynomial recursion rel. error SP {naive:.2e}");
        // The oracle resolves errors far below what the naive f64 recursion makes.
        assert!(naive > 1e-11, "{naive:e}");
    }
    // h_SP starts after the plant's three-sample delay; h_S(0) = 1/(1 + P(inf) C(inf)) = 1.
    let h = cl.impulse_sp(5);
    assert_eq!(&h[..3], &[0.0, 0.0, 0.0]);
    assert!((h[3] - GAIN).abs() < 1e-24, "{}", h[3]);
    assert_eq!(cl.impulse_s(1), vec![1.0]);
}

#[test]
fn apply_sp_equals_dense_toeplitz_product() {
    let cl = printer().closed_loop();
    let n = 300;
    let mut rng = Rng::new(7);
    let u: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
    let j = cl.dense_sp(n);
    let dense: Vec<f64> = (0..n).map(|i| (0..n).map(|k| j[(i, k)] * u[k]).sum()).collect();
    // The Toeplitz structure itself, from the impulse response.
    let h = cl.impulse_sp(n);
    assert_eq!(j[(n - 1, 0)], h[n - 1]);
    assert_eq!(j[(0, 1)], 0.0);
    assert_eq!(j[(10, 7)], h[3]);
    let by_filter = cl.apply_sp(&u);
    assert!(rel_diff(&by_filter, &dense) < 1e-12);
    // The parallel version gives the same columns.
    let cols = vec![u.clone(), h.clone(), vec![1.0; n]];
    let out = cl.apply_sp_columns(&cols);
    assert_eq!(out.len(), 3);
    for (c, o) in cols.iter().zip(&out) {
        assert_eq!(o, &cl.apply_sp(c));
    }
}

fn printer_reference() -> Vec<f64> {
    common::printer::out_and_back(0.1, 0.4, 1e-3)
}

#[test]
fn linear_simulation_matches_lifted_error_model() {
    let m = printer();
    let cl = m.closed_loop();
    let r = printer_reference();
    let n = r.len();
    let f: Vec<f64> = (0..n).map(|t| 0.5 * (t as f64 * 0.01).sin()).collect();
    let sim = simulate_trial(&m, &r, &f, &TrialSettings::linear(), &mut Rng::new(1));
    let sr = cl.apply_s(&r);
    let jf = cl.apply_sp(&f);
    let lifted: Vec<f64> = sr.iter().zip(&jf).map(|(a, b)| a - b).collect();
    let err = rel_diff(&sim.e, &lifted);
    assert!(err < 1e-10, "{err:e}");
    // y = r - e exactly in the noise-free case, and u is the plant input J-consistent: y = P u.
    for t in 0..n {
        assert!((sim.y[t] - (r[t] - sim.e[t])).abs() <= 1e-16);
    }
    let pu = m.plant.state_space().filter(&sim.u);
    assert!(rel_diff(&pu, &sim.y) < 1e-10);

    // Noise: e - e_linear = -S v with v drawn from the same seed, one normal per sample.
    let sigma = 1e-5;
    let settings = TrialSettings { noise_std: sigma, ..TrialSettings::linear() };
    let noisy = simulate_trial(&m, &r, &f, &settings, &mut Rng::new(42));
    let mut rng = Rng::new(42);
    let v: Vec<f64> = (0..n).map(|_| sigma * rng.normal()).collect();
    let sv = cl.apply_s(&v);
    let diff: Vec<f64> = noisy.e.iter().zip(&sim.e).map(|(a, b)| a - b).collect();
    let minus_sv: Vec<f64> = sv.iter().map(|x| -x).collect();
    assert!(rel_diff(&diff, &minus_sv) < 1e-8, "{:e}", rel_diff(&diff, &minus_sv));
    // Measured minus true output is the noise itself.
    for t in 0..n {
        let meas = r[t] - noisy.e[t];
        assert!((meas - noisy.y[t] - v[t]).abs() < 1e-15);
    }
}

#[test]
fn rng_normal_statistics() {
    let mut rng = Rng::new(2024);
    let n = 200_000;
    let x: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
    let mean = x.iter().sum::<f64>() / n as f64;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    // Standard errors: mean 1/sqrt(n) = 0.0022, variance sqrt(2/n) = 0.0032.
    assert!(mean.abs() < 0.01, "{mean}");
    assert!((var - 1.0).abs() < 0.015, "{var}");
    let u: Vec<f64> = (0..n).map(|_| rng.uniform()).collect();
    assert!(u.iter().all(|&v| (0.0..1.0).contains(&v)));
    let mu = u.iter().sum::<f64>() / n as f64;
    assert!((mu - 0.5).abs() < 0.005);
    // Deterministic.
    let (mut a, mut b) = (Rng::new(5), Rng::new(5));
    assert!((0..100).all(|_| a.normal() == b.normal()));
    assert_ne!(Rng::new(5).uniform(), Rng::new(6).uniform());
}

#[test]
fn nonlinear_effects() {
    let m = printer();
    let r = printer_reference();
    let n = r.len();
    let zero = vec![0.0; n];
    // Quantisation: the measured output is a multiple of q within q/2 of the truth.
    let q = 0.0254 / 600.0;
    let s = TrialSettings { quantisation: Some(q), ..TrialSettings::linear() };
    let sim = simulate_trial(&m, &r, &zero, &s, &mut Rng::new(1));
    for t in 0..n {
        let meas = r[t] - sim.e[t];
        let counts = meas / q;
        assert!((counts - counts.round()).abs() < 1e-6, "{counts}");
        assert!((meas - sim.y[t]).abs() <= 0.5 * q * (1.0 + 1e-9));
    }
    // Saturation bounds the applied input.
    let s = TrialSettings { saturation: Some(2.5), ..TrialSettings::linear() };
    let sim = simulate_trial(&m, &r, &zero, &s, &mut Rng::new(1));
    assert!(sim.u.iter().all(|u| u.abs() <= 2.5));
    assert!(sim.u.iter().any(|u| u.abs() == 2.5), "the printer move saturates at 2.5 V");
    // Friction at rest does nothing (sign(0) = 0): nothing moves.
    let s = TrialSettings { coulomb: 0.3, ..TrialSettings::linear() };
    let sim = simulate_trial(&m, &zero, &zero, &s, &mut Rng::new(1));
    assert!(sim.e.iter().chain(&sim.y).all(|&x| x == 0.0));
    // Friction opposes motion: a positive constant force moves the axis less than without friction.
    let push = vec![0.5; n];
    let free = simulate_trial(&m, &zero, &push, &TrialSettings::linear(), &mut Rng::new(1));
    let rub = simulate_trial(&m, &zero, &push, &s, &mut Rng::new(1));
    assert!(rub.y[n - 1] < free.y[n - 1]);
}

#[test]
fn transfer_function_validation() {
    use kilc::model::TransferFunction as Tf;
    assert!(Tf::from_num_den(vec![], vec![1.0]).is_err());
    assert!(Tf::from_num_den(vec![1.0], vec![0.0, 1.0]).is_err());
    assert!(Tf::from_num_den(vec![1.0, 0.0], vec![1.0]).is_err());
    assert!(Tf::from_num_den(vec![f64::NAN], vec![1.0]).is_err());
    // Leading zeros of the numerator do not count towards its degree.
    let tf = Tf::from_num_den(vec![0.0, 0.0, 2.0], vec![2.0, -1.0]);
    let tf = tf.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(tf.relative_degree(), 1);
    assert_eq!(tf.den(), vec![1.0, -0.5]);
    // 1/(z - 0.5): impulse 0, 1, 0.5, 0.25
    assert_eq!(tf.state_space().filter(&[1.0, 0.0, 0.0, 0.0]), vec![0.0, 1.0, 0.5, 0.25]);
    let c = |re, im| c64::new(re, im);
    assert!(Tf::from_zpk(vec![c(0.1, 0.2)], vec![c(0.5, 0.0), c(0.4, 0.0)], 1.0).is_err());
    assert!(Tf::from_zpk(vec![c(0.0, 0.0); 2], vec![c(0.5, 0.0)], 1.0).is_err());
    // Complex zeros on real poles and complex poles: compare impulse with the coefficient form.
    let zpk = Tf::from_zpk(vec![c(0.3, 0.4), c(0.3, -0.4), c(-0.2, 0.0)], vec![c(0.5, 0.0), c(-0.6, 0.0), c(0.2, 0.7), c(0.2, -0.7)], 2.0)
        .unwrap_or_else(|e| panic!("{e}"));
    // num = 2 (z^2 - 0.6 z + 0.25)(z + 0.2), den = (z - 0.5)(z + 0.6)(z^2 - 0.4 z + 0.53), by hand:
    let num = [2.0, -0.8, 0.26, 0.1];
    let den = [1.0, -0.3, 0.19, 0.173, -0.159];
    for (a, b) in zpk.num().iter().zip(num) {
        assert!((a - b).abs() < 1e-14);
    }
    for (a, b) in zpk.den().iter().zip(den) {
        assert!((a - b).abs() < 1e-14);
    }
    let mut u = vec![0.0; 60];
    u[0] = 1.0;
    let reference = f64_impulse(&num, &den, 60);
    assert!(rel_diff(&zpk.state_space().filter(&u), &reference) < 1e-13);
    let biproper = Tf::from_zpk(vec![c(0.3, 0.4), c(0.3, -0.4)], vec![c(0.1, 0.0), c(0.9, 0.0)], 1.5);
    let biproper = biproper.unwrap_or_else(|e| panic!("{e}"));
    let reference = f64_impulse(&[1.5, -0.9, 0.375], &[1.0, -1.0, 0.09], 60);
    assert!(rel_diff(&biproper.state_space().filter(&u), &reference) < 1e-13);
}

#[test]
fn biproper_plant_loop_and_ill_posed_loop() {
    // P = (z + 0.5)/(z - 0.2) with D = 1, C = 2 (static, D = 2): S = 1/(1 + PC).
    let p = TransferFunction::from_num_den(vec![1.0, 0.5], vec![1.0, -0.2]).unwrap_or_else(|e| panic!("{e}"));
    let c = TransferFunction::from_num_den(vec![2.0], vec![1.0]).unwrap_or_else(|e| panic!("{e}"));
    let cl = ClosedLoop::new(&p, &c).unwrap_or_else(|e| panic!("{e}"));
    // 1 + PC = (3 z + 0.8)/(z - 0.2): S = (z - 0.2)/(3 z + 0.8), SP = (z + 0.5)/(3 z + 0.8).
    let s_ref = f64_impulse(&[1.0 / 3.0, -0.2 / 3.0], &[1.0, 0.8 / 3.0], 20);
    let sp_ref = f64_impulse(&[1.0 / 3.0, 0.5 / 3.0], &[1.0, 0.8 / 3.0], 20);
    assert!(rel_diff(&cl.impulse_s(20), &s_ref) < 1e-14);
    assert!(rel_diff(&cl.impulse_sp(20), &sp_ref) < 1e-14);
    assert!((cl.poles()[0].re + 0.8 / 3.0).abs() < 1e-15);
    // 1 + Dp Dc = 0: ill-posed.
    let bad = TransferFunction::from_num_den(vec![-1.0], vec![1.0]).unwrap_or_else(|e| panic!("{e}"));
    let p1 = TransferFunction::from_num_den(vec![1.0, 0.0], vec![1.0, -0.2]).unwrap_or_else(|e| panic!("{e}"));
    assert!(ClosedLoop::new(&p1, &bad).is_err());
}

// ------------------------------------------------------------- model file

const GOOD: &str = "sample_time = 1e-3\n[plant]\nnum = [1.0]\nden = [1.0, -1.0, 0.0]\n[controller]\nnum = [2.0, -1.0]\nden = [1.0, 0.5]\n";

fn load_err(text: &str) -> String {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let path = dir.path().join("m.toml");
    std::fs::write(&path, text).unwrap_or_else(|e| panic!("{e}"));
    match Model::load(&path) {
        Ok(_) => panic!("expected an error for:\n{text}"),
        Err(e) => {
            let msg = e.to_string();
            assert!(!msg.contains('\n'), "multi-line error: {msg}");
            let prefix = format!("{}", path.display());
            assert!(msg.starts_with(&prefix), "{msg}");
            msg[prefix.len()..].to_string()
        }
    }
}

#[test]
fn model_file_errors() {
    assert!(Model::from_toml_str(GOOD, "m.toml").is_ok());
    // Syntax error on line 4.
    let e = load_err("sample_time = 1e-3\n[plant]\nnum = [1.0]\nden = [1.0,, 2.0]\n");
    assert!(e.starts_with(":4: "), "{e}");
    let e = load_err(&format!("{GOOD}[plant]\n"));
    assert!(e.starts_with(":8: "), "duplicate table: {e}");
    let e = load_err(&GOOD.replace("den = [1.0, -1.0, 0.0]", "den = [1.0, -1.0, 0.0]\nfoo = 3"));
    assert!(e.starts_with(": plant.foo: unknown key"), "{e}");
    let e = load_err(&format!("extra = 1\n{GOOD}"));
    assert!(e.starts_with(": extra: unknown key"), "{e}");
    let e = load_err(&GOOD.replace("den = [1.0, -1.0, 0.0]", "den = [0.0, 1.0, 0.0]"));
    assert!(e.starts_with(": plant.den: ") && e.contains("zero"), "{e}");
    let e = load_err(&GOOD.replace("num = [1.0]", "num = [1.0, 0.0, 0.0, 0.0]"));
    assert!(e.starts_with(": plant: not proper"), "{e}");
    let zpk = "sample_time = 1e-3\n[plant]\nzeros = [[0.5, 0.1]]\npoles = [[0.2, 0.0], [0.3, 0.0]]\ngain = 1\n[controller]\nnum = [1]\nden = [1]\n";
    assert!(Model::from_toml_str(&zpk.replace("[[0.5, 0.1]]", "[[0.5, 0.1], [0.5, -0.1]]"), "m").is_ok());
    let e = load_err(zpk);
    assert!(e.starts_with(": plant.zeros: ") && e.contains("conjugate"), "{e}");
    let e = load_err(&zpk.replace("gain = 1", "gain = 1\nden = [1.0]"));
    assert!(e.starts_with(": plant: mixed forms"), "{e}");
    let e = load_err(&GOOD.replace("[controller]\nnum = [2.0, -1.0]\nden = [1.0, 0.5]\n", ""));
    assert!(e.starts_with(": controller: missing"), "{e}");
    let e = load_err(&GOOD.replace("den = [1.0, 0.5]", ""));
    assert!(e.starts_with(": controller.den: missing"), "{e}");
    let e = load_err(&GOOD.replace("sample_time = 1e-3", "sample_time = -1.0"));
    assert!(e.starts_with(": sample_time: "), "{e}");
    let e = load_err(&GOOD.replace("num = [2.0, -1.0]", "num = [2.0, nan]"));
    assert!(e.starts_with(": controller.num[1]: "), "{e}");
    let e = load_err(&zpk.replace("[[0.5, 0.1]]", "[[0.5]]"));
    assert!(e.starts_with(": plant.zeros[0]: "), "{e}");
    // Ill-posed loop: P(inf) C(inf) = -1.
    let e = load_err("sample_time = 1\n[plant]\nnum = [1]\nden = [1]\n[controller]\nnum = [-1]\nden = [1]\n");
    assert!(e.starts_with(": controller: ill-posed"), "{e}");
    match Model::load(std::path::Path::new("/nonexistent/model.toml")) {
        Err(KilcError::Io { path, .. }) => assert_eq!(path, "/nonexistent/model.toml"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn with_plant_gain_scales_j() {
    let m = printer();
    let p1 = m.plant.state_space().filter(&[1.0, 0.0, 0.0, 0.0, 0.0]);
    let p2 = m.with_plant_gain(1.2).plant.state_space().filter(&[1.0, 0.0, 0.0, 0.0, 0.0]);
    assert!((p2[3] - 1.2 * p1[3]).abs() < 1e-24);
    assert!((p1[3] - GAIN).abs() < 1e-24);
}

// -------------------------------------------------------------- references

#[test]
fn reference_profiles_and_sample_count() {
    let r = printer_reference();
    assert_eq!(r.len(), 1200);
    let segs = common::printer::out_and_back_segments(0.1, 0.4);
    assert_eq!(segs[1], Segment::Move { distance: 0.3, duration: 0.4, profile: Profile::Cubic });
    assert_eq!(segs[2], Segment::Rest { duration: 0.2 });
    assert_eq!(total_samples(&segs, 1e-3).ok(), Some(1200));
    // Sample t is the position at t * Ts: rest until sample 100, first move ends exactly at 500.
    assert!(r[..=100].iter().all(|&x| x == 0.0));
    assert_eq!(r[500], 0.3);
    assert!(r[500..=700].iter().all(|&x| x == 0.3));
    assert_eq!(r[1100], 0.0);
    assert!(r[1100..].iter().all(|&x| x == 0.0));
    // Monotone within the moves; the value at the middle is half way; cubic formula at k = 100.
    assert!(r[100..=500].windows(2).all(|w| w[1] > w[0]));
    assert!(r[700..=1100].windows(2).all(|w| w[1] < w[0]));
    assert!((r[300] - 0.15).abs() < 1e-15);
    let x: f64 = 0.25;
    assert!((r[200] - 0.3 * (3.0 * x * x - 2.0 * x * x * x)).abs() < 1e-16);

    let quintic = [Segment::Move { distance: 1.5, duration: 0.03, profile: Profile::Quintic }, Segment::Rest { duration: 0.01 }];
    let q = build(&quintic, 1e-3).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(q.len(), 40);
    assert_eq!(q[0], 0.0);
    assert_eq!(q[30], 1.5);
    assert!(q[..=30].windows(2).all(|w| w[1] > w[0]));
    let x: f64 = 10.0 / 30.0;
    assert!((q[10] - 1.5 * (10.0 * x.powi(3) - 15.0 * x.powi(4) + 6.0 * x.powi(5))).abs() < 1e-15);
    // Quintic starts flatter than cubic (zero acceleration at the ends).
    assert!(Profile::Quintic.eval(0.05) < Profile::Cubic.eval(0.05));

    // Errors: not a multiple of Ts, negative, non-finite, empty, ending with a move.
    let bad = |segs: &[Segment]| build(segs, 1e-3).is_err();
    assert!(bad(&[Segment::Rest { duration: 0.0105 }]));
    assert!(bad(&[Segment::Rest { duration: -0.1 }]));
    assert!(bad(&[Segment::Rest { duration: f64::NAN }]));
    assert!(bad(&[]));
    assert!(bad(&[Segment::Rest { duration: 0.0 }]));
    assert!(bad(&[Segment::Move { distance: 0.1, duration: 0.1, profile: Profile::Cubic }]));
    assert!(build(&[Segment::Rest { duration: 0.1 }], 0.0).is_err());
}

#[test]
fn segments_deserialise_from_toml() {
    #[derive(serde::Deserialize)]
    struct R {
        segments: Vec<Segment>,
    }
    let text = r#"segments = [{kind = "rest", duration = 0.1}, {kind = "move", distance = 0.3, duration = 0.4, profile = "cubic"}, {kind = "rest", duration = 0.1}]"#;
    let r: R = toml::from_str(text).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(r.segments[1], Segment::Move { distance: 0.3, duration: 0.4, profile: Profile::Cubic });
    assert_eq!(build(&r.segments, 1e-3).map(|x| x.len()).ok(), Some(600));
    let unknown = r#"segments = [{kind = "rest", duration = 0.1, speed = 2}]"#;
    assert!(toml::from_str::<R>(unknown).is_err());
    let bad_kind = r#"segments = [{kind = "jump", duration = 0.1}]"#;
    assert!(toml::from_str::<R>(bad_kind).is_err());
}

#[test]
fn the_shared_distances_of_known_numbers() {
    assert_eq!(max_abs(&[1.0, -3.0, 2.0]), 3.0);
    assert_eq!(max_abs_diff(&[1.0, 2.0], &[1.5, -1.0]), 3.0);
    assert_eq!(rel_diff(&[1.0, 2.0], &[1.0, 4.0]), 0.5);
    let a = faer::Mat::from_fn(2, 2, |i, j| (i + 2 * j) as f64);
    let b = faer::Mat::from_fn(2, 2, |i, j| if (i, j) == (1, 1) { 4.0 } else { (i + 2 * j) as f64 });
    assert_eq!(max_abs_mat(&b), 4.0);
    assert_eq!(rel_diff_mat(&a, &b), 0.25);
}
