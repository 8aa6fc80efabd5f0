use kilc::basis::Basis;
use kilc::config::KilcConfig;
use kilc::evidence::{bank::Noise, Prepared, Statistics};
use kilc::kernel::{FirLayout, RangeKind};
use kilc::tune::candidate::{Candidate, ParamDef, Template};
use rayon::prelude::*;
fn main() {
    let exp = kilc::experiment::Experiment::printer().unwrap();
    let r = exp.reference.clone();
    let mut rng = kilc::rng::Rng::new(exp.seed);
    let sim = kilc::model::simulate_trial(&exp.model, &r, &vec![0.0; r.len()], &exp.settings, &mut rng);
    let cl = exp.model.closed_loop();
    let signals = [kilc::evidence::TrialSignals { r, y: sim.e }];
    let args: Vec<String> = std::env::args().collect();
    let cfg: KilcConfig = serde_json::from_str(&std::fs::read_to_string(&args[1]).unwrap()).unwrap();
    let ratio = cfg.scaled(1.0 / cfg.gamma);
    let nl = cfg.nonlinear.clone();
    let total: usize = args[2].parse().unwrap();
    let (a0, a1): (usize, usize) = (args[3].parse().unwrap(), args[4].parse().unwrap());
    let iters: u64 = args.get(5).map(|s| s.parse().unwrap()).unwrap_or(20);
    let big = Basis { fir: Some(FirLayout { n_ac: a1, n_c: total - a0 }), nonlinear: nl.clone() };
    let stats = Statistics::from_trials(&cl, exp.model.sample_time, &big, &signals).unwrap();
    let hy = ratio.hyperparameters();
    let x0: Vec<f64> = hy.iter().map(|h| h.transform.coord(h.value)).collect();
    let params: Vec<ParamDef> = hy
        .iter()
        .map(|h| ParamDef {
            name: h.name.clone(),
            transform: h.transform,
            lo: h.transform.coord(h.transform.value(-1e9).max(1e-300)).max(-60.0),
            hi: 60.0f64.min(h.transform.coord(1.0 - 1e-7)).max(if h.transform.is_scale() { 60.0 } else { -1e9 }),
            kind: RangeKind::Own,
        })
        .collect();
    let params: Vec<ParamDef> = params
        .into_iter()
        .zip(&hy)
        .map(|(mut p, h)| {
            if h.transform.is_scale() {
                p.lo = -60.0;
                p.hi = 60.0;
            } else {
                p.lo = h.transform.coord(h.transform.value(-30.0));
                p.hi = h.transform.coord(h.transform.value(30.0)).min(16.0);
            }
            p
        })
        .collect();
    let out: Vec<String> = (a0..=a1)
        .into_par_iter()
        .map(|nac| {
            let layout = FirLayout { n_ac: nac, n_c: total - nac };
            let sub = stats.subset(&Basis { fir: Some(layout), nonlinear: nl.clone() }).unwrap();
            let p = Prepared::new(&sub);
            let t = Template {
                family: "dc".into(),
                kernel: ratio.kernel.clone(),
                layout,
                nonlinear: nl.clone(),
                params: params.clone(),
                origin: "probe".into(),
            };
            let c = Candidate { template: 0, x: x0.clone(), stage: "p" };
            let t0 = std::time::Instant::now();
            let rf = kilc::tune::refine::refine_runs(&p, std::slice::from_ref(&t), &c, iters, 1, Noise::Profiled, "p").unwrap();
            let vals: Vec<String> =
                t.params.iter().zip(&rf.candidate.x).map(|(p, &x)| format!("{}={:.6}", p.name, p.transform.value(x))).collect();
            format!("{nac} {:.4} evals {} {:.2}s {}", rf.log_evidence, rf.evaluations, t0.elapsed().as_secs_f64(), vals.join(" "))
        })
        .collect();
    for l in out {
        println!("{l}");
    }
}
