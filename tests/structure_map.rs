//! The structure map of `tune` (`kilc::tune::map`): the answer is the best
//! structure of the plane, checked against independent refinements (a
//! Nelder-Mead written here, on fresh factorisations of each structure's own
//! statistics) at structures drawn at random over the plane and at the
//! answer's neighbours; `best.json`'s diagnostics carry the map and the runners-up.
mod common;
use common::lcg::Lcg;
use common::small_loop;
use kilc::basis::{Basis, FirLayout};
use kilc::config::KilcConfig;
use kilc::evidence::bank::evaluate_on;
use kilc::evidence::source::Trials;
use kilc::evidence::{Prepared, Statistics, TrialSignals};
use kilc::kernel::dc::DcParams;
use kilc::kernel::KernelSpec;
use kilc::tune::space::SearchSpace;
use kilc::tune::{TuneResult, Tuner};

const SPACE: &str = "families = [\"dc\"]\nstructure = \"map\"\n";

fn tune(trials: &[TrialSignals], seed: u64) -> TuneResult {
    let space = SearchSpace::from_toml_str(SPACE, "test space").expect("space");
    let cl = small_loop::closed_loop();
    let basis = Basis { fir: Some(FirLayout { n_ac: space.max_n_ac(), n_c: space.max_n_c() }), nonlinear: space.nonlinear.union() };
    let stats = Statistics::from_trials(&cl, 1e-3, &basis, trials).expect("statistics");
    let source = Trials { closed_loop: &cl, sample_time: 1e-3, trials };
    let backend = kilc::backend::cpu::CpuBackend;
    Tuner::new(&stats).source(&source).space(&space).backend(&backend).seed(seed).run().expect("tune")
}

/// DC in coordinates `[ln lambda_c, logit beta_c, atanh rho_c, ln lambda_ac, logit beta_ac, atanh rho_ac, ln alpha]` (ratio form).
fn dc_at(x: &[f64]) -> (KernelSpec, f64) {
    let logistic = |v: f64| 1.0 / (1.0 + (-v).exp());
    let k = KernelSpec::Dc(DcParams {
        lambda_c: x[0].exp(),
        beta_c: logistic(x[1]).clamp(1e-12, 1.0 - 1e-12),
        rho_c: x[2].tanh().clamp(-1.0 + 1e-12, 1.0 - 1e-12),
        lambda_ac: x[3].exp(),
        beta_ac: logistic(x[4]).clamp(1e-12, 1.0 - 1e-12),
        rho_ac: x[5].tanh().clamp(-1.0 + 1e-12, 1.0 - 1e-12),
    });
    (k, x[6].exp())
}

/// The independent profile at `layout`: Nelder-Mead (restarted) from each start.
fn profile(full: &Statistics, layout: FirLayout, starts: &[Vec<f64>]) -> f64 {
    let nonlinear = full.basis.nonlinear.clone();
    let prepared = Prepared::new(&full.subset(&Basis { fir: Some(layout), nonlinear: nonlinear.clone() }).expect("subset"));
    let f = |x: &[f64]| -> f64 {
        let (k, alpha) = dc_at(x);
        let cfg = KilcConfig::new(Some(layout), nonlinear.clone(), k, alpha, 1.0);
        evaluate_on(&prepared, &cfg).map_or(f64::NEG_INFINITY, |e| e.score)
    };
    starts
        .iter()
        .map(|x0| (0..3).fold(x0.clone(), |x, _| nelder_mead(&f, &x, 800)).to_vec())
        .map(|x| f(&x))
        .fold(f64::NEG_INFINITY, f64::max)
}

/// A plain Nelder-Mead maximisation of `f` from `x0` (unit initial simplex).
fn nelder_mead(f: &dyn Fn(&[f64]) -> f64, x0: &[f64], evals: usize) -> Vec<f64> {
    let n = x0.len();
    let mut s: Vec<(Vec<f64>, f64)> = (0..=n)
        .map(|i| {
            let mut x = x0.to_vec();
            if i > 0 {
                x[i - 1] += 0.5;
            }
            let v = f(&x);
            (x, v)
        })
        .collect();
    let mut used = n + 1;
    while used < evals {
        s.sort_by(|a, b| b.1.total_cmp(&a.1));
        let c: Vec<f64> = (0..n).map(|j| s[..n].iter().map(|p| p.0[j]).sum::<f64>() / n as f64).collect();
        let at = |t: f64| -> Vec<f64> { (0..n).map(|j| c[j] + t * (s[n].0[j] - c[j])).collect() };
        let xr = at(-1.0);
        let fr = f(&xr);
        used += 1;
        if fr > s[0].1 {
            let xe = at(-2.0);
            let fe = f(&xe);
            used += 1;
            s[n] = if fe > fr { (xe, fe) } else { (xr, fr) };
        } else if fr > s[n - 1].1 {
            s[n] = (xr, fr);
        } else {
            let xc = at(0.5);
            let fc = f(&xc);
            used += 1;
            if fc > s[n].1 {
                s[n] = (xc, fc);
            } else {
                let best = s[0].0.clone();
                for p in s.iter_mut().skip(1) {
                    p.0 = (0..n).map(|j| best[j] + 0.5 * (p.0[j] - best[j])).collect();
                    p.1 = f(&p.0);
                    used += 1;
                }
            }
        }
    }
    s.sort_by(|a, b| b.1.total_cmp(&a.1));
    s.swap_remove(0).0
}

/// The coordinates of the tune's answer in [`dc_at`]'s order.
fn answer_coords(b: &KilcConfig) -> Vec<f64> {
    let KernelSpec::Dc(d) = &b.kernel else { panic!("answer is not dc: {}", b.kernel.label()) };
    let g = b.gamma;
    let logit = |p: f64| (p / (1.0 - p)).ln();
    vec![
        (d.lambda_c / g).ln(),
        logit(d.beta_c),
        d.rho_c.atanh(),
        (d.lambda_ac / g).ln(),
        logit(d.beta_ac),
        d.rho_ac.atanh(),
        (b.alpha / g).ln(),
    ]
}

#[test]
fn the_answer_is_the_best_structure_of_the_plane() {
    let trials = small_loop::trials(11, 1, 600);
    let res = tune(&trials, 0);
    let best = &res.best;
    let (a, c, lp) = (best.n_ac.expect("n_ac"), best.n_c.expect("n_c"), best.log_evidence.expect("log evidence"));
    let d = best.diagnostics.as_ref().expect("diagnostics");
    let m = d.structure_map.as_ref().expect("the structure map applies to a DC space with free orders");
    assert!(m.screened > 100 && m.profiled >= 3, "map too small: {m:?}");
    // The answer is at least every structure the map refined.
    let map = res.structure_map.as_ref().expect("the map");
    // The answer is the smallest structure within 0.01 nats of the best
    // (tune::neighbourhood), so nothing refined lies further above it.
    let tie = kilc::tune::stopping::HIT_NATS;
    for (s, (v, fam)) in &map.profiled {
        assert!(*v <= lp + tie, "the map refined {fam} {s:?} to {v}, above the answer ({a}, {c}) {lp}");
    }
    for r in &d.runners_up {
        assert!(r.score <= lp + tie && r.score >= lp - 2.0, "runner-up outside 2 nats: {r:?} vs {lp}");
    }
    // Independent profiles: at random structures and at the answer's neighbours.
    let limit = 600 / 3;
    let cl = small_loop::closed_loop();
    let full = Statistics::from_trials(
        &cl,
        1e-3,
        &Basis { fir: Some(FirLayout { n_ac: limit, n_c: limit }), nonlinear: best.nonlinear.clone() },
        &trials,
    )
    .expect("statistics");
    let x0 = answer_coords(best);
    let mut g = Lcg(5);
    let mut starts = vec![x0.clone()];
    for _ in 0..1 {
        starts.push(vec![3.0 * g.next(), 2.0 * g.next(), g.next(), 3.0 * g.next(), 2.0 * g.next(), g.next(), 3.0 * g.next()]);
    }
    let own = profile(&full, FirLayout { n_ac: a, n_c: c }, &starts);
    assert!((own - lp).abs() < 0.05, "the answer's independent profile {own} differs from the tune's {lp}");
    let mut structures: Vec<(usize, usize)> = [(a + 1, c), (a.saturating_sub(1), c), (a, c + 1), (a, c.saturating_sub(1))].to_vec();
    while structures.len() < 12 {
        let na = 1 + ((g.next().abs() * limit as f64) as usize).min(limit - 2);
        let nc = 1 + ((g.next().abs() * (limit - na) as f64) as usize).min(limit - na - 1);
        structures.push((na, nc));
    }
    for (na, nc) in structures.into_iter().filter(|&(na, nc)| na >= 1 && nc >= 1 && na + nc <= limit) {
        let v = profile(&full, FirLayout { n_ac: na, n_c: nc }, &starts);
        assert!(v <= lp + 0.01, "structure ({na}, {nc}) profiles at {v}, above the answer ({a}, {c}) {lp}");
    }
}

/// Known limit (issue 31 stays open): on these data seed 1 ends at dc 9/11
/// (2492.0938) and seeds 0 and 2 at dc 52/6 (2491.5472), 0.55 nats lower;
/// no basin of seeds 0 and 2 screens 9/11 within the margin. Run with
/// `--ignored` to check a change of the map.
#[test]
#[ignore = "known limit of the structure map: seed 1 ends 0.55 nats above seeds 0 and 2 (docs/tuner.md)"]
fn the_answer_does_not_depend_on_the_seed() {
    let trials = small_loop::trials(23, 2, 600);
    let answers: Vec<(String, [usize; 2], f64)> = (0..3u64)
        .map(|seed| {
            let b = tune(&trials, seed).best;
            (b.kernel.label(), [b.n_ac.unwrap_or(0), b.n_c.unwrap_or(0)], b.log_evidence.unwrap_or(f64::NAN))
        })
        .collect();
    for a in &answers[1..] {
        assert_eq!((&a.0, a.1), (&answers[0].0, answers[0].1), "answers {answers:?}");
        assert!((a.2 - answers[0].2).abs() < 0.01, "answers {answers:?}");
    }
}
