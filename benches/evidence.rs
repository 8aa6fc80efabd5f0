//! Evidence throughput at the printer size (N = 1200, n_ac = n_c = 100, one
//! `coulomb` column: n_theta = 202), against the plain N-space formula, and a
//! whole default `tune` on one printer trial, and on random corpus cases of
//! about 1,200, 2,500 and 5,000 samples per trial.
//!
//! Run with `cargo bench --bench evidence`; docs/speed.md's table comes from it.
use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use kilc::backend::cpu::CpuBackend;
use kilc::backend::StatsBank;
use kilc::basis::{Basis, Nonlinear};
use kilc::evidence::{nspace, Prepared, PriorFactor, Statistics, TrialSignals};
use kilc::experiment::Experiment;
use kilc::kernel::{DcParams, FirLayout, KernelSpec, ObfParams, SsParams, TcParams};
use kilc::learning::dense_regressor;
use kilc::model::simulate_trial;
use kilc::rng::Rng;
use kilc::tune::candidate::{Candidate, Stage, Template};
use kilc::tune::design;
use kilc::tune::space::SearchSpace;
use kilc::tune::{CandidateEvaluation, Tuner};
use std::collections::HashMap;
use std::hint::black_box;

struct Printer {
    stats: Statistics,
    trial: TrialSignals,
    closed_loop: kilc::model::ClosedLoop,
    sample_time: f64,
    phi: faer::Mat<f64>,
    y: Vec<f64>,
    zeros: Vec<faer::c64>,
}

fn printer() -> Printer {
    let exp = Experiment::printer().expect("embedded printer experiment");
    let r = exp.reference.clone();
    let mut rng = Rng::new(exp.seed);
    let sim = simulate_trial(&exp.model, &r, &vec![0.0; r.len()], &exp.settings, &mut rng);
    let cl = exp.model.closed_loop();
    let basis = Basis { fir: Some(FirLayout { n_ac: 100, n_c: 100 }), nonlinear: vec![Nonlinear::Coulomb] };
    let ts = exp.model.sample_time;
    let stats = Statistics::from_trials(&cl, ts, &basis, &[TrialSignals { r: r.clone(), y: sim.e.clone() }]).expect("statistics");
    let phi = dense_regressor(&cl.apply_sp_columns(&basis.columns(&r, ts)));
    let trial = TrialSignals { r, y: sim.e.clone() };
    Printer { stats, trial, closed_loop: cl, sample_time: ts, phi, y: sim.e, zeros: exp.model.plant.zeros() }
}

fn configs() -> Vec<(&'static str, KernelSpec)> {
    let obf = |f: usize| {
        KernelSpec::Obf(ObfParams {
            causal_poles: vec![[0.141, 0.0], [-0.0905, 0.0]],
            anticausal_poles: vec![[-1.0 / 29.8, 0.0], [-1.0 / 1.46, 0.0]],
            lambda: 1e10,
            functions_c: Some(f),
            functions_ac: Some(f),
            decay: Some(0.8),
        })
    };
    vec![
        ("tc", KernelSpec::Tc(TcParams { lambda_c: 1e10, beta_c: 0.99, lambda_ac: 1e9, beta_ac: 0.9 })),
        ("dc", KernelSpec::Dc(DcParams { lambda_c: 1e10, beta_c: 0.99, rho_c: -0.9, lambda_ac: 1e9, beta_ac: 0.9, rho_ac: 0.5 })),
        ("ss", KernelSpec::Ss(SsParams { lambda_c: 1e10, beta_c: 0.95, lambda_ac: 1e9, beta_ac: 0.9 })),
        ("obf-4", obf(2)),
        ("obf-8", obf(4)),
        ("obf-16", obf(8)),
    ]
}

fn bench_evidence(c: &mut Criterion) {
    let p = printer();
    let prepared = Prepared::new(&p.stats);
    let layout = FirLayout { n_ac: 100, n_c: 100 };
    let mut g = c.benchmark_group("evidence_printer_n202");
    for (name, spec) in configs() {
        // Factor construction included: this is what one candidate costs.
        g.bench_function(format!("{name} (factor + square-root evidence)"), |b| {
            b.iter(|| {
                let f = kilc::kernel::build(black_box(&spec), layout).unwrap().factor().unwrap();
                black_box(prepared.profiled_parts(Some(&f), 1.0, 1).unwrap().log_evidence)
            })
        });
    }
    let tc = &configs()[0].1;
    let f = kilc::kernel::build(tc, layout).unwrap().factor().unwrap();
    let prior = PriorFactor::new(Some(f), 1.0, 1);
    let k = prior.kernel_matrix();
    g.sample_size(10);
    g.bench_function("tc (N-space formula, plain)", |b| {
        b.iter(|| black_box(nspace::evidence_and_mean(&p.phi, &k, 1e-10, &p.y).map(|r| r.0).unwrap_or(f64::NAN)))
    });
    g.finish();
}

fn bench_batch(c: &mut Criterion) {
    // Throughput of the rayon CPU backend over a stage-1 batch (all cores).
    let p = printer();
    let layout = FirLayout { n_ac: 100, n_c: 100 };
    let bank = StatsBank { by_layout: HashMap::from([((100, 100), Prepared::new(&p.stats))]) };
    let mut g = c.benchmark_group("batch_printer_n202");
    g.sample_size(10);
    for fam in ["tc", "obf"] {
        let text = format!("families = [\"{fam}\"]\nn_ac = [100]\nn_c = [100]\n[obf]\nrandom_sets = 0\nfunctions = [4]\n");
        let space = SearchSpace::from_toml_str(&text, "bench").unwrap();
        let tmpl = kilc::tune::templates(&space, &p.zeros, 1e-3, 1.0, 0);
        let (templates, fixed): (Vec<Template>, Vec<_>) = tmpl.into_iter().unzip();
        let batch: Vec<Candidate> = design::points(&templates[0], &fixed[0], 512, 1)
            .into_iter()
            .map(|x| Candidate { template: 0, x, stage: Stage::Grid })
            .collect();
        g.throughput(criterion::Throughput::Elements(batch.len() as u64));
        g.bench_function(format!("{fam}: 512 candidates, CpuBackend ({} threads)", rayon::current_num_threads()), |b| {
            b.iter(|| black_box(CpuBackend.evaluate(&bank, &templates, &batch).len()))
        });
    }
    let _ = layout;
    g.finish();
}

/// The profiled evidence with its analytic gradient (what every refinement
/// step costs) and the value alone, at the structure the default tune of one
/// printer trial ends on (dc, n_ac = 124, n_c = 276, one `coulomb` column:
/// n_theta = 402).
fn bench_gradient(c: &mut Criterion) {
    let exp = Experiment::printer().expect("embedded printer experiment");
    let r = exp.reference.clone();
    let mut rng = Rng::new(exp.seed);
    let sim = simulate_trial(&exp.model, &r, &vec![0.0; r.len()], &exp.settings, &mut rng);
    let cl = exp.model.closed_loop();
    let layout = FirLayout { n_ac: 124, n_c: 276 };
    let basis = Basis { fir: Some(layout), nonlinear: vec![Nonlinear::Coulomb] };
    let stats = Statistics::from_trials(&cl, exp.model.sample_time, &basis, &[TrialSignals { r, y: sim.e }]).expect("statistics");
    let prepared = Prepared::new(&stats);
    let kernel =
        KernelSpec::Dc(DcParams { lambda_c: 4.3e7, beta_c: 0.976, rho_c: -0.98, lambda_ac: 9.7e8, beta_ac: 0.99999, rho_ac: -0.76 });
    let cfg = kilc::config::KilcConfig::new(Some(layout), vec![Nonlinear::Coulomb], kernel, 0.1, 2.5e-8);
    let mut g = c.benchmark_group("gradient_printer_answer");
    g.bench_function("dc 124/276 + coulomb (n_theta 402): profiled evidence and gradient", |b| {
        b.iter(|| black_box(kilc::evidence::bank::evaluate_with_gradient_on(&prepared, &cfg).unwrap().score))
    });
    g.bench_function("dc 124/276 + coulomb (n_theta 402): profiled evidence only", |b| {
        b.iter(|| black_box(kilc::evidence::bank::evaluate_on(&prepared, &cfg).unwrap().score))
    });
    g.finish();
}

fn bench_tune(c: &mut Criterion) {
    let p = printer();
    let space = SearchSpace::default();
    let mut g = c.benchmark_group("tune_printer_default");
    g.sample_size(10);
    let tc_only = SearchSpace::from_toml_str("families = [\"tc\"]\nn_ac = [100]\nn_c = [100]\n", "bench").unwrap();
    g.bench_function("tc-only tune of the printer structure (stage 1 + 2)", |b| {
        b.iter(|| black_box(Tuner::new(&p.stats).space(&tc_only).zeros(&p.zeros).run().unwrap().best.log_evidence))
    });
    g.bench_function("default tune, one trial (stage 1 + 2)", |b| {
        b.iter_batched(
            || (),
            |_| black_box(Tuner::new(&p.stats).space(&space).zeros(&p.zeros).run().unwrap().best.log_evidence),
            BatchSize::PerIteration,
        )
    });
    // What `kilc-tune tune` runs: stage 1 and 2, pushing at the edges and the
    // FIR order line search (statistics rebuilt from the trial for larger
    // structures), the Newton polish, the Laplace region and the landscape.
    let trials = [p.trial.clone()];
    let source = kilc::evidence::source::Trials { closed_loop: &p.closed_loop, sample_time: p.sample_time, trials: &trials };
    g.bench_function("default tune with pushing, one trial (kilc-tune tune)", |b| {
        b.iter(|| black_box(Tuner::new(&p.stats).source(&source).space(&space).zeros(&p.zeros).run().unwrap().best.log_evidence))
    });
    g.finish();
}

/// The default tune of a random corpus case (issue 31's cost against N):
/// the case nearest 1,200, 2,500 and 5,000 samples per trial among cases
/// 0..40 (`cargo run --release --example corpus -- list`). README's table
/// gives the median over the corpus cases near each N from the corpus
/// runner; these rows time one case each, in the library.
fn bench_tune_corpus(c: &mut Criterion) {
    let space = SearchSpace::default();
    let mut g = c.benchmark_group("tune_corpus_default");
    g.sample_size(10);
    for (label, index) in [("N 1276 x 3 (case 21)", 21u64), ("N 2541 x 3 (case 15)", 15), ("N 4652 x 2 (case 13)", 13)] {
        let case = kilc::corpus::case(index).unwrap();
        let cl = case.model.closed_loop();
        let ts = case.model.sample_time;
        let basis = Basis { fir: Some(FirLayout { n_ac: space.max_n_ac(), n_c: space.max_n_c() }), nonlinear: space.nonlinear.union() };
        let stats = Statistics::from_trials(&cl, ts, &basis, &case.signals).unwrap();
        let source = kilc::evidence::source::Trials { closed_loop: &cl, sample_time: ts, trials: &case.signals };
        let zeros = case.model.plant.zeros();
        g.bench_function(label, |b| {
            b.iter(|| black_box(Tuner::new(&stats).source(&source).space(&space).zeros(&zeros).run().unwrap().best.log_evidence))
        });
    }
    g.finish();
}

criterion_group!(benches, bench_evidence, bench_batch, bench_gradient, bench_tune, bench_tune_corpus);
criterion_main!(benches);
