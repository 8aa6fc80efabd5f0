//! The random plant corpus's generator (src/corpus): determinism, stability,
//! the stated ranges, the stated SNR and the controller's crossover and
//! margin, each measured independently of the generator's own formulas.
use faer::c64;
use kilc::corpus::discrete::{expm, zoh, Continuous};
use kilc::corpus::plant::Kind;
use kilc::corpus::reference::Shape;
use kilc::corpus::{case, CorpusCase};
use kilc::model::{simulate_trial, StateSpace, TransferFunction, TrialSettings};
use kilc::rng::Rng;
use std::f64::consts::PI;

/// The draws the range tests look at.
const DRAWS: u64 = 200;

fn cases(n: u64) -> Vec<CorpusCase> {
    (0..n).map(|i| case(i).unwrap_or_else(|e| panic!("case {i}: {e}"))).collect()
}

#[test]
fn a_case_is_a_pure_function_of_its_index() {
    for i in [0u64, 7, 31] {
        let (a, b) = (case(i).expect("case"), case(i).expect("case"));
        assert_eq!(a.model_toml, b.model_toml);
        assert_eq!(a.name, b.name);
        assert_eq!(a.trials.len(), b.trials.len());
        for (x, y) in a.trials.iter().zip(&b.trials) {
            for (u, v) in [(&x.r, &y.r), (&x.e, &y.e), (&x.f, &y.f)] {
                assert!(u.iter().zip(v.iter()).all(|(p, q)| p.to_bits() == q.to_bits()), "case {i}: trial signals differ");
            }
        }
    }
    assert_ne!(case(0).expect("case 0").model_toml, case(1).expect("case 1").model_toml, "cases 0 and 1 are the same");
}

#[test]
fn every_closed_loop_is_stable() {
    for c in cases(DRAWS) {
        let worst = c.model.closed_loop().poles().iter().map(|p| p.norm()).fold(0.0, f64::max);
        assert!(worst < 1.0, "case {}: closed-loop pole of modulus {worst}", c.index);
    }
}

/// `s = ln(p) / Ts` of a discrete pole.
fn continuous(p: c64, ts: f64) -> c64 {
    c64::new(p.norm().ln(), p.im.atan2(p.re)) / ts
}

#[test]
fn the_ranges_hold_and_every_kind_occurs() {
    let mut seen = std::collections::BTreeSet::new();
    for c in cases(DRAWS) {
        let (i, ts) = (c.index, c.spec.ts);
        assert!((1e-4..=2e-3).contains(&ts), "case {i}: Ts {ts}");
        assert!((500..=5000).contains(&c.n()), "case {i}: N {}", c.n());
        assert!((1..=3).contains(&c.trials.len()), "case {i}: {} trials", c.trials.len());
        assert!(c.trials.iter().all(|t| t.r.len() == c.n() && t.e.len() == c.n() && t.f.len() == c.n()));
        assert!(c.trials[0].f.iter().all(|&f| f == 0.0), "case {i}: trial 1 has feedforward");
        assert!(c.trials.iter().skip(1).all(|t| t.f.iter().any(|&f| f != 0.0)), "case {i}: a later trial has no feedforward");
        let poles = c.model.plant.poles();
        let delay = poles.iter().filter(|p| p.norm() == 0.0).count();
        assert!(delay <= 5, "case {i}: {delay} delay poles");
        assert_eq!(delay, c.spec.plant.delay, "case {i}: poles at 0");
        let integrators = poles.iter().filter(|p| p.re == 1.0 && p.im == 0.0).count();
        assert!((1..=2).contains(&integrators), "case {i}: {integrators} integrators");
        let modes: Vec<c64> = poles.iter().filter(|p| p.im > 0.0).map(|p| continuous(*p, ts)).collect();
        assert!(modes.len() <= 3, "case {i}: {} modes", modes.len());
        for s in &modes {
            let (f, zeta) = (s.norm() / (2.0 * PI), -s.re / s.norm());
            assert!((5.0 * (1.0 - 1e-9)..=1000.0 * (1.0 + 1e-9)).contains(&f), "case {i}: mode at {f} Hz");
            assert!((0.005 * (1.0 - 1e-9)..=0.1 * (1.0 + 1e-9)).contains(&zeta), "case {i}: mode damping {zeta}");
        }
        assert!(c.model.plant.poles().iter().all(|p| p.norm() <= 1.0), "case {i}: unstable open-loop pole other than integrators");
        let zeros = c.model.plant.zeros();
        let spec = &c.spec;
        assert!((20.0..=80.0).contains(&spec.trials.snr_db));
        seen.insert(format!("kind {}", spec.plant.kind.name()));
        seen.insert(format!("modes {}", modes.len()));
        seen.insert(format!("delay {delay}"));
        seen.insert(format!("integrators {integrators}"));
        seen.insert(format!("trials {}", c.trials.len()));
        seen.insert(format!("friction {}", spec.trials.coulomb > 0.0));
        seen.insert(match spec.reference.shape {
            Shape::Cubic => "cubic".into(),
            Shape::Quintic => "quintic".into(),
            Shape::JerkLimited { .. } => "jerk".into(),
        });
        // A continuous right-half-plane zero samples to a real zero beyond 1; a sampling zero lies near -1.
        if zeros.iter().any(|z| z.re > 1.0 && z.im.abs() < 1e-9 * z.norm()) {
            seen.insert("nmp".into());
        }
        if zeros.iter().any(|z| (z - c64::new(-1.0, 0.0)).norm() < 0.05) {
            seen.insert("sampling zero near -1".into());
        }
        if ts < 2e-4 {
            seen.insert("Ts < 0.2 ms".into());
        }
        if ts > 1.5e-3 {
            seen.insert("Ts > 1.5 ms".into());
        }
        if c.n() < 700 {
            seen.insert("N < 700".into());
        }
        if c.n() > 4000 {
            seen.insert("N > 4000".into());
        }
        let _ = Kind::Rigid;
    }
    let mut want: Vec<String> =
        ["kind rigid", "kind two-mass", "kind belt", "integrators 1", "integrators 2", "friction true", "friction false"]
            .iter()
            .map(|s| s.to_string())
            .collect();
    want.extend((0..=3).map(|m| format!("modes {m}")));
    want.extend((0..=5).map(|d| format!("delay {d}")));
    want.extend((1..=3).map(|t| format!("trials {t}")));
    want.extend(
        ["cubic", "quintic", "jerk", "nmp", "sampling zero near -1", "Ts < 0.2 ms", "Ts > 1.5 ms", "N < 700", "N > 4000"].map(String::from),
    );
    for w in want {
        assert!(seen.contains(&w), "no case in {DRAWS} draws has {w}");
    }
}

fn rms2(x: &[f64]) -> f64 {
    x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64
}

#[test]
fn the_simulated_noise_meets_the_stated_snr() {
    // The stated SNR: trial 1's noise-free error (friction included) over the sensor noise's
    // part of the error, -S v. That part is measured on the loop without friction (where it is
    // exactly the difference of a noisy and a noise-free trial) with the case's noise sequence.
    let (mut worst, mut worst_friction): (f64, f64) = (0.0, 0.0);
    for c in cases(60) {
        let r = &c.trials[0].r;
        let zero = vec![0.0; r.len()];
        let clean = TrialSettings { noise_std: 0.0, ..c.settings.clone() };
        let e0 = simulate_trial(&c.model, r, &zero, &clean, &mut Rng::new(0)).e;
        let linear = TrialSettings { coulomb: 0.0, ..c.settings.clone() };
        let noisy = simulate_trial(&c.model, r, &zero, &linear, &mut Rng::new(c.spec.noise_seed)).e;
        let quiet = simulate_trial(&c.model, r, &zero, &TrialSettings::linear(), &mut Rng::new(0)).e;
        let noise: Vec<f64> = noisy.iter().zip(&quiet).map(|(a, b)| a - b).collect();
        let snr = 10.0 * (rms2(&e0) / rms2(&noise)).log10();
        let err = snr - c.spec.trials.snr_db;
        worst = worst.max(err.abs());
        assert!(err.abs() < 1.0, "case {}: measured SNR {snr:.2} dB, stated {:.2} dB", c.index, c.spec.trials.snr_db);
        // Without friction the recorded trial 1 is that noisy trial, bit for bit.
        if c.settings.coulomb == 0.0 {
            assert!(noisy.iter().zip(&c.trials[0].e).all(|(a, b)| a.to_bits() == b.to_bits()), "case {}: trial 1 differs", c.index);
        } else {
            // With friction the noise also moves the friction's switching: report how far the whole disturbance is.
            let all: Vec<f64> = c.trials[0].e.iter().zip(&e0).map(|(a, b)| a - b).collect();
            let eff = 10.0 * (rms2(&e0) / rms2(&all)).log10();
            worst_friction = worst_friction.max(c.spec.trials.snr_db - eff);
        }
    }
    eprintln!("largest SNR deviation over 60 cases: {worst:.3} dB; with friction, the effective SNR is up to {worst_friction:.1} dB lower");
}

/// `C (zI - A)^-1 B + D` by Gaussian elimination with partial pivoting (complex).
fn response(ss: &StateSpace, z: c64) -> c64 {
    let n = ss.n;
    let mut m: Vec<Vec<c64>> = (0..n)
        .map(|i| {
            let mut row: Vec<c64> =
                (0..n).map(|j| c64::new(if i == j { 1.0 } else { 0.0 }, 0.0) * z - c64::new(ss.a[i * n + j], 0.0)).collect();
            row.push(c64::new(ss.b[i], 0.0));
            row
        })
        .collect();
    for k in 0..n {
        let p = (k..n).max_by(|&a, &b| m[a][k].norm().total_cmp(&m[b][k].norm())).expect("pivot");
        m.swap(k, p);
        for i in k + 1..n {
            let f = m[i][k] / m[k][k];
            let pivot = m[k].clone();
            for (mij, v) in m[i].iter_mut().zip(&pivot).skip(k) {
                *mij -= f * *v;
            }
        }
    }
    let mut x = vec![c64::new(0.0, 0.0); n];
    for k in (0..n).rev() {
        let mut s = m[k][n];
        for j in k + 1..n {
            s -= m[k][j] * x[j];
        }
        x[k] = s / m[k][k];
    }
    x.iter().zip(&ss.c).fold(c64::new(ss.d, 0.0), |acc, (xi, ci)| acc + *xi * *ci)
}

fn loop_gain(p: &TransferFunction, c: &TransferFunction, f_hz: f64, ts: f64) -> c64 {
    let th = 2.0 * PI * f_hz * ts;
    let z = c64::new(th.cos(), th.sin());
    response(&p.state_space(), z) * response(&c.state_space(), z)
}

#[test]
fn the_controller_achieves_its_stated_crossover_and_margin() {
    for c in cases(60) {
        let (p, k, ts) = (&c.model.plant, &c.model.controller, c.spec.ts);
        let mag = |f: f64| loop_gain(p, k, f, ts).norm();
        // The first frequency of a fine log grid (from 1/100 of the stated crossover) where |L| < 1, then bisection.
        let (lo, hi) = ((c.design.fc_hz / 100.0).ln(), (0.5 / ts).ln());
        let grid: Vec<f64> = (0..=20000).map(|k| (lo + (hi - lo) * k as f64 / 20000.0).exp()).collect();
        let k1 = grid.iter().position(|&f| mag(f) < 1.0).unwrap_or_else(|| panic!("case {}: |L| never below 1", c.index));
        assert!(k1 > 0, "case {}: |L| < 1 already at fc / 100", c.index);
        let (mut a, mut b) = (grid[k1 - 1], grid[k1]);
        for _ in 0..100 {
            let m = 0.5 * (a + b);
            if mag(m) >= 1.0 {
                a = m;
            } else {
                b = m;
            }
        }
        let fc = 0.5 * (a + b);
        let pm = 180.0 + loop_gain(p, k, fc, ts).arg().to_degrees();
        let pm = (pm + 180.0).rem_euclid(360.0) - 180.0;
        assert!((fc / c.design.fc_hz - 1.0).abs() < 1e-6, "case {}: crossover {fc} Hz, stated {} Hz", c.index, c.design.fc_hz);
        assert!((pm - c.design.pm_deg).abs() < 0.01, "case {}: margin {pm} deg, stated {} deg", c.index, c.design.pm_deg);
        assert!((30.0..=50.0).contains(&pm), "case {}: margin {pm}", c.index);
        // Above the crossover |L| stays below 1 (the only crossover) on the grid.
        assert!(grid[k1..].iter().all(|&f| mag(f) < 1.0), "case {}: a second crossover above {fc} Hz", c.index);
    }
}

#[test]
fn zero_order_hold_matches_closed_forms() {
    let (m, ts) = (2.5, 1e-3);
    // 1/(m s^2): Ts^2/(2m) (z + 1)/(z - 1)^2.
    let mass = Continuous { n: 2, a: vec![0.0, 1.0, 0.0, 0.0], b: vec![0.0, 1.0 / m], c: vec![1.0, 0.0] };
    let s = zoh(&mass, ts);
    assert!((s.gain() / (ts * ts / (2.0 * m)) - 1.0).abs() < 1e-12);
    let z = s.zeros().expect("zeros");
    assert_eq!(z.len(), 1);
    assert!((z[0] - c64::new(-1.0, 0.0)).norm() < 1e-9, "{z:?}");
    // 1/s^3: Ts^3/6 (z^2 + 4z + 1)/(z - 1)^3, zeros -2 +- sqrt(3).
    let cube = Continuous { n: 3, a: vec![0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], b: vec![0.0, 0.0, 1.0], c: vec![1.0, 0.0, 0.0] };
    let s = zoh(&cube, ts);
    assert!((s.gain() / (ts.powi(3) / 6.0) - 1.0).abs() < 1e-12);
    let mut z: Vec<f64> = s.zeros().expect("zeros").iter().map(|z| z.re).collect();
    z.sort_by(f64::total_cmp);
    assert!((z[0] + 2.0 + 3f64.sqrt()).abs() < 1e-7 && (z[1] + 2.0 - 3f64.sqrt()).abs() < 1e-7, "{z:?}");
    // a/(s + a): Bd = 1 - e^(-a Ts).
    let a = 300.0;
    let lag = zoh(&Continuous { n: 1, a: vec![-a], b: vec![a], c: vec![1.0] }, ts);
    assert!((lag.bd[0] - (1.0 - (-a * ts).exp())).abs() < 1e-15);
    // A rotation: e^([[0, w], [-w, 0]] t) = [[cos, sin], [-sin, cos]].
    let (w, t) = (2.0 * PI * 700.0, 0.37);
    let e = expm(&faer::Mat::from_fn(2, 2, |i, j| [[0.0, w * t], [-w * t, 0.0]][i][j]));
    let (sn, cs) = (w * t).sin_cos();
    for (got, want) in [(e[(0, 0)], cs), (e[(0, 1)], sn), (e[(1, 0)], -sn), (e[(1, 1)], cs)] {
        assert!((got - want).abs() < 1e-9, "{got} vs {want}");
    }
}

#[test]
fn the_jerk_limited_profile_is_symmetric_and_smooth() {
    let shape = Shape::JerkLimited { accel: 0.3, ramp: 0.25 };
    assert_eq!(shape.eval(0.0), 0.0);
    assert_eq!(shape.eval(1.0), 1.0);
    let n = 4000;
    let p: Vec<f64> = (0..=n).map(|k| shape.eval(k as f64 / n as f64)).collect();
    assert!(p.windows(2).all(|w| w[1] >= w[0]), "not monotone");
    for k in 0..=n {
        assert!((p[k] + p[n - k] - 1.0).abs() < 1e-12, "not point-symmetric at {k}");
    }
    // Velocity zero at both ends; the largest third difference (the jerk) is bounded: no acceleration step.
    let h = 1.0 / n as f64;
    assert!((p[1] - p[0]) / h < 1e-6 && (p[n] - p[n - 1]) / h < 1e-6);
    let jerk = (0..n - 2).map(|k| ((p[k + 3] - 3.0 * p[k + 2] + 3.0 * p[k + 1] - p[k]) / h.powi(3)).abs()).fold(0.0, f64::max);
    let acc = (1..n).map(|k| ((p[k + 1] - 2.0 * p[k] + p[k - 1]) / (h * h)).abs()).fold(0.0, f64::max);
    assert!(jerk < 20.0 * acc, "jerk {jerk} against acceleration {acc}: an acceleration step");
}

#[test]
fn a_written_case_reads_back_to_the_same_bits() {
    let c = case(3).expect("case 3");
    let dir = tempfile::tempdir().expect("tempdir");
    kilc::corpus::files::write_case(&c, dir.path()).expect("write");
    let m = kilc::model::Model::load(&dir.path().join("model.toml")).expect("model");
    assert_eq!(m.sample_time.to_bits(), c.model.sample_time.to_bits());
    for (a, b) in [(&m.plant, &c.model.plant), (&m.controller, &c.model.controller)] {
        assert!(a.num().iter().zip(b.num()).all(|(x, y)| x.to_bits() == y.to_bits()));
        assert!(a.den().iter().zip(b.den()).all(|(x, y)| x.to_bits() == y.to_bits()));
    }
    for (j, t) in c.trials.iter().enumerate() {
        let path = dir.path().join(format!("trial_{}.csv", j + 1));
        let text = std::fs::read_to_string(&path).expect("csv");
        let table = kilc::data::csv::read_table(&text, "trial").expect("table");
        for (name, v) in [("r", &t.r), ("e", &t.e), ("f", &t.f)] {
            let col = table.column(name).expect("column");
            assert!(col.iter().zip(v.iter()).all(|(x, y)| x.to_bits() == y.to_bits()), "trial {} column {name}", j + 1);
        }
    }
}
