//! The wgpu evidence backend against the CPU reference.
//!
//! Needs a wgpu adapter with `SHADER_F64` (lavapipe on machines without a
//! GPU). Without one the tests print `SKIPPED: ...` with the reason and pass,
//! unless `KILC_REQUIRE_GPU=1`, where a missing adapter or a missing f64
//! feature fails them.
#![cfg(feature = "gpu")]

use kilc::backend::cpu::CpuBackend;
use kilc::backend::gpu::{list_adapters, precision, GpuBackend, GpuOptions};
use kilc::backend::{Evaluation, EvidenceBackend, StatsBank};
use kilc::basis::Basis;
use kilc::error::Result;
use kilc::evidence::{Prepared, Statistics};
use kilc::kernel::FirLayout;
use kilc::tune::candidate::{Candidate, Stage, Template};
use kilc::tune::space::SearchSpace;
use kilc::tune::CandidateEvaluation;
use std::collections::HashMap;

mod common;
use common::gpu::{backend, f64_backend, f64_backend_with};
use common::lcg::Lcg;

/// Random well-conditioned statistics for a layout with one nonlinear column.
fn random_prepared(layout: FirLayout, seed: u64) -> Prepared {
    let mut g = Lcg(seed);
    let p = layout.n_taps() + 1;
    let k = p + 1;
    let mut r = vec![0.0; k * (p + 1)];
    for j in 0..=p {
        for i in 0..k.min(j + 1) {
            r[j * k + i] = if i == j { 1.0 + g.unit() } else { (g.unit() - 0.5) / (p as f64).sqrt() };
        }
    }
    let row_scale = (0..p).map(|_| 0.5 + 1.5 * g.unit()).collect();
    Prepared { k, p, r, row_scale, y_scale: 0.7, n_samples: 40 * p, folds: None }
}

fn space(toml: &str) -> SearchSpace {
    toml::from_str(toml).expect("valid search space")
}

/// Templates and quasi-random candidates of a space.
fn candidates(space: &SearchSpace, scale_ref: f64, alpha_ref: f64) -> (Vec<Template>, Vec<Candidate>) {
    let zeros = [faer::c64::new(0.141, 0.0), faer::c64::new(-0.0905, 0.0), faer::c64::new(-29.8, 0.0), faer::c64::new(-1.46, 0.0)];
    let tmpl = kilc::tune::templates(space, &zeros, scale_ref, alpha_ref, 7);
    let mut batch = Vec::new();
    let mut templates = Vec::new();
    for (ti, (t, fixed)) in tmpl.into_iter().enumerate() {
        for x in kilc::tune::design::points(&t, &fixed, space.points, 11 + ti as u64) {
            batch.push(Candidate { template: ti, x, stage: Stage::Grid });
        }
        templates.push(t);
    }
    (templates, batch)
}

fn best(results: &[Result<Evaluation>]) -> Option<usize> {
    results.iter().enumerate().filter_map(|(i, r)| r.as_ref().ok().map(|e| (i, e.score))).max_by(|a, b| a.1.total_cmp(&b.1)).map(|x| x.0)
}

/// Evidence equal to `tol` relative, the same failures and the same winner.
fn assert_parity(gpu: &GpuBackend, bank: &StatsBank, templates: &[Template], batch: &[Candidate], tol: f64) {
    let cpu = CpuBackend.evaluate(bank, templates, batch);
    let dev = gpu.evaluate(bank, templates, batch);
    assert_eq!(cpu.len(), dev.len());
    let mut ok = 0;
    let mut worst = 0.0f64;
    for (i, (c, d)) in cpu.iter().zip(&dev).enumerate() {
        let fam = &templates[batch[i].template].family;
        match (c, d) {
            (Ok(c), Ok(d)) => {
                let rel = (c.score - d.score).abs() / c.score.abs().max(1.0);
                let relg = (c.gamma - d.gamma).abs() / c.gamma.abs();
                worst = worst.max(rel);
                assert!(rel <= tol, "candidate {i} ({fam}): cpu {} gpu {} (rel {rel:e})", c.score, d.score);
                assert!(relg <= 1e3 * tol, "candidate {i} ({fam}): gamma cpu {} gpu {}", c.gamma, d.gamma);
                ok += 1;
            }
            (Err(_), Err(_)) => {}
            (c, d) => panic!("candidate {i} ({fam}): cpu {c:?} but gpu {d:?}"),
        }
    }
    assert!(ok > 0, "no candidate evaluated");
    assert_eq!(best(&cpu), best(&dev), "winner differs");
    eprintln!("parity: {ok} of {} candidates, worst relative difference {worst:e}", batch.len());
}

#[test]
fn adapters_are_listed_and_selected() {
    let Some(gpu) = f64_backend() else { return };
    let list = list_adapters();
    assert!(list.iter().any(|a| a == gpu.adapter()));
    let json = serde_json::to_value(kilc::backend::gpu::AdapterList { adapters: list }).expect("serialisable");
    for a in json["adapters"].as_array().expect("array") {
        for key in ["name", "backend", "device_type", "f64"] {
            assert!(a.get(key).is_some(), "missing {key}");
        }
    }
    assert!(gpu.name().contains(&gpu.adapter().name));
    let err = GpuBackend::with_options(&GpuOptions { adapter: Some("no-such-adapter-xyz".into()), ..Default::default() })
        .expect_err("no adapter has that name");
    let msg = err.to_string();
    assert!(msg.contains("no-such-adapter-xyz") && msg.contains(&gpu.adapter().name), "{msg}");
}

#[test]
fn small_random_statistics_all_families() {
    let Some(gpu) = f64_backend() else { return };
    let s = space("families = ['tc', 'dc', 'ss', 'obf', 'identity']\nn_ac = [3, 5]\nn_c = [6]\npoints = 12\nunits = 'user'\n[obf]\nfunctions = [1, 3]\n");
    let (templates, batch) = candidates(&s, 1.0, 1.0);
    let mut by_layout = HashMap::new();
    for (i, t) in templates.iter().enumerate() {
        by_layout.entry((t.layout.n_ac, t.layout.n_c)).or_insert_with(|| random_prepared(t.layout, 100 + i as u64));
    }
    let bank = StatsBank { by_layout };
    assert_parity(&gpu, &bank, &templates, &batch, 1e-9);
}

#[test]
fn many_chunks_per_batch() {
    // Small buffers (many chunks per submission) and small slices (many
    // submissions in flight, packed while the previous runs).
    let Some(gpu) = f64_backend_with(GpuOptions { max_buffer_bytes: Some(64 << 10), slice_items: Some(9), ..Default::default() }) else {
        return;
    };
    let s =
        space("families = ['tc', 'obf']\nn_ac = [4]\nn_c = [8]\npoints = 40\nunits = 'user'\n[obf]\nfunctions = [2]\nrandom_sets = 0\n");
    let (templates, batch) = candidates(&s, 1.0, 1.0);
    let layout = FirLayout { n_ac: 4, n_c: 8 };
    let bank = StatsBank { by_layout: HashMap::from([((4, 8), random_prepared(layout, 5))]) };
    assert_parity(&gpu, &bank, &templates, &batch, 1e-9);
    // The statistics stay cached across batches.
    assert_parity(&gpu, &bank, &templates, &batch[..7], 1e-9);
}

#[test]
fn kernel_sums_pack_dense_factors() {
    // Sums have no closed form: the host packs [W_1 W_2]; OBF+TC is wider than the
    // statistics and is compressed to p columns with the same K, OBF+OBF is not.
    let Some(gpu) = f64_backend() else { return };
    let s = space(
        "families = ['tc', 'obf']\nsums = [['obf', 'tc'], ['obf', 'obf']]\nn_ac = [3]\nn_c = [6]\npoints = 10\nunits = 'user'\n[obf]\nfunctions = [2]\nrandom_sets = 1\n",
    );
    let (templates, batch) = candidates(&s, 1.0, 1.0);
    for label in ["obf+tc", "obf+obf"] {
        assert!(templates.iter().any(|t| t.family == label), "no {label} template");
    }
    let layout = FirLayout { n_ac: 3, n_c: 6 };
    let bank = StatsBank { by_layout: HashMap::from([((3, 6), random_prepared(layout, 21))]) };
    assert_parity(&gpu, &bank, &templates, &batch, 1e-9);
}

#[test]
fn printer_size_random_statistics() {
    let Some(gpu) = f64_backend() else { return };
    let s = space(
        "families = ['tc', 'dc', 'obf']\nn_ac = [100]\nn_c = [100]\npoints = 6\nunits = 'user'\n[obf]\nfunctions = [4]\nrandom_sets = 0\n",
    );
    let (templates, batch) = candidates(&s, 1.0, 1.0);
    let layout = FirLayout { n_ac: 100, n_c: 100 };
    let bank = StatsBank { by_layout: HashMap::from([((100, 100), random_prepared(layout, 9))]) };
    assert_eq!(bank.by_layout[&(100, 100)].p, 202);
    assert_parity(&gpu, &bank, &templates, &batch, 1e-9);
}

#[test]
fn printer_statistics_from_simulation() {
    let Some(gpu) = f64_backend() else { return };
    let (exp, first) = common::printer::first_trial();
    let s = space("families = ['tc', 'dc', 'obf']\nn_ac = [100]\nn_c = [100]\npoints = 6\n[obf]\nfunctions = [2, 8]\nrandom_sets = 0\n");
    let basis = Basis { fir: Some(FirLayout { n_ac: 100, n_c: 100 }), nonlinear: s.nonlinear.union() };
    let stats = Statistics::from_trials(&exp.model.closed_loop(), exp.model.sample_time, &basis, &[first]).expect("statistics");
    let nf = basis.n_fir();
    let med = |mut v: Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    let (scale_ref, alpha_ref) = (med(stats.col_scale[..nf].to_vec()), med(stats.col_scale[nf..].to_vec()));
    let (templates, batch) = candidates(&s, scale_ref, alpha_ref);
    let bank = StatsBank { by_layout: HashMap::from([((100, 100), Prepared::new(&stats))]) };
    assert_parity(&gpu, &bank, &templates, &batch, 1e-9);
}

#[test]
fn f32_path_verifies_the_winner_on_the_cpu() {
    // Well-conditioned statistics satisfy the f32 rule: f32 screening values
    // within the rule's bound, the winner re-evaluated in f64.
    let Some(gpu) = backend(GpuOptions { force_f32: true, verify_top: 4, ..Default::default() }) else { return };
    assert_eq!(gpu.precision(), "f32");
    let s =
        space("families = ['tc', 'obf']\nn_ac = [3]\nn_c = [6]\npoints = 16\nunits = 'user'\n[obf]\nfunctions = [2]\nrandom_sets = 0\n");
    let (templates, batch) = candidates(&s, 1.0, 1.0);
    let layout = FirLayout { n_ac: 3, n_c: 6 };
    let prep = random_prepared(layout, 3);
    let bound = precision::f32_error_bound(&prep);
    assert!(bound <= precision::F32_BOUND, "random statistics fail the f32 rule: bound {bound:e}");
    assert!(precision::f32_holds(&prep));
    // Numbers beyond f32's safe range fail the rule whatever the conditioning.
    let mut tiny = prep.clone();
    tiny.row_scale[0] = 1e-35;
    assert!(!precision::f32_range_holds(&tiny) && !precision::f32_holds(&tiny));
    let bank = StatsBank { by_layout: HashMap::from([((3, 6), prep)]) };
    let cpu = CpuBackend.evaluate(&bank, &templates, &batch);
    let dev = gpu.evaluate(&bank, &templates, &batch);
    let (bc, bd) = (best(&cpu).expect("a winner"), best(&dev).expect("a winner"));
    assert_eq!(bc, bd, "winner differs");
    assert_eq!(cpu[bc].as_ref().ok(), dev[bd].as_ref().ok(), "the winner is re-evaluated in f64");
    let mut screened = 0;
    for (c, d) in cpu.iter().zip(&dev) {
        if let (Ok(c), Ok(d)) = (c, d) {
            if d.precision == "f32" {
                screened += 1;
                // Pivots to F32_BOUND relative: log det A and N log q move by at most (m + N) F32_BOUND.
                let n = bank.by_layout[&(3, 6)].n_samples as f64;
                let allowed = (11.0 + n) * precision::F32_BOUND;
                assert!((c.score - d.score).abs() <= allowed, "f32 {} vs f64 {}", d.score, c.score);
            } else {
                assert_eq!(c, d, "an f64 row is the CPU's value");
            }
        }
    }
    assert!(screened > 0, "no candidate was screened in f32");
}

#[test]
fn f32_is_refused_on_printer_conditioned_statistics() {
    // The printer's regressor (condition number near 1e16) fails the f32 rule:
    // an f32 backend evaluates every candidate in f64 on the CPU and says so.
    let Some(gpu) = backend(GpuOptions { force_f32: true, verify_top: 0, ..Default::default() }) else { return };
    let (exp, first) = common::printer::first_trial();
    let s = space("families = ['tc', 'obf']\nn_ac = [20]\nn_c = [20]\npoints = 8\n[obf]\nfunctions = [2]\nrandom_sets = 0\n");
    let basis = Basis { fir: Some(FirLayout { n_ac: 20, n_c: 20 }), nonlinear: s.nonlinear.union() };
    let stats = Statistics::from_trials(&exp.model.closed_loop(), exp.model.sample_time, &basis, &[first]).expect("statistics");
    let prep = Prepared::new(&stats);
    let bound = precision::f32_error_bound(&prep);
    assert!(bound > precision::F32_BOUND, "printer statistics pass the f32 rule? bound {bound:e}");
    eprintln!("printer statistics: cond(R_Phi) {:e}, f32 bound {bound:e}", precision::condition_number(&prep));
    let nf = basis.n_fir();
    let (templates, batch) = candidates(&s, stats.col_scale[..nf].iter().sum::<f64>() / nf as f64, stats.col_scale[nf]);
    let bank = StatsBank { by_layout: HashMap::from([((20, 20), prep)]) };
    let cpu = CpuBackend.evaluate(&bank, &templates, &batch);
    let dev = gpu.evaluate(&bank, &templates, &batch);
    let mut ok = 0;
    for (c, d) in cpu.iter().zip(&dev) {
        match (c, d) {
            (Ok(c), Ok(d)) => {
                assert_eq!(d.precision, "f64");
                assert_eq!(c, d);
                ok += 1;
            }
            (Err(_), Err(_)) => {}
            (c, d) => panic!("cpu {c:?} but gpu {d:?}"),
        }
    }
    assert!(ok > 0);
}

#[test]
fn compact_candidates_match_the_cpu() {
    // OBF from poles on the device (real poles, conjugate pairs, functions
    // cycling through the list, decaying weights), identity without a matrix;
    // SS stays dense.
    let Some(gpu) = f64_backend() else { return };
    let layout = FirLayout { n_ac: 6, n_c: 9 };
    let bank = StatsBank { by_layout: HashMap::from([((6, 9), random_prepared(layout, 77))]) };
    let cfg = |kernel: serde_json::Value| -> kilc::config::KilcConfig {
        serde_json::from_value(serde_json::json!({
            "n_ac": 6, "n_c": 9, "nonlinear": ["coulomb"], "alpha": 3.0, "gamma": 1.0, "kernel": kernel
        }))
        .expect("configuration")
    };
    let items = vec![
        cfg(
            serde_json::json!({"family": "obf", "causal_poles": [[0.141, 0.0], [-0.0905, 0.0]], "anticausal_poles": [[-0.0336, 0.0], [-0.685, 0.0]], "lambda": 2.0}),
        ),
        cfg(
            serde_json::json!({"family": "obf", "causal_poles": [[0.5, 0.3], [0.5, -0.3], [0.2, 0.0]], "anticausal_poles": [[-0.4, 0.2], [-0.4, -0.2]],
            "lambda": 5.0, "decay": 0.7, "functions_c": 8, "functions_ac": 4}),
        ),
        cfg(
            serde_json::json!({"family": "obf", "causal_poles": [[0.8, 0.0]], "anticausal_poles": [], "lambda": 0.5, "functions_c": 5, "decay": 0.5}),
        ),
        cfg(serde_json::json!({"family": "identity", "lambda": 4.0})),
        cfg(serde_json::json!({"family": "tc", "lambda_c": 3.0, "beta_c": 0.8, "lambda_ac": 2.0, "beta_ac": 0.6})),
        cfg(serde_json::json!({"family": "ss", "lambda_c": 3.0, "beta_c": 0.8, "lambda_ac": 2.0, "beta_ac": 0.6})),
    ];
    let want = ["obf poles", "obf poles", "obf poles", "closed form", "closed form", "dense"];
    for (c, w) in items.iter().zip(want) {
        assert_eq!(gpu.packing(&bank, c).expect("packs"), w, "{:?}", c.kernel);
    }
    // The evidence on the device; GCV and SURE (no shader) on the CPU through the same call.
    let objectives = [
        kilc::evidence::bank::Objective::EVIDENCE,
        kilc::evidence::bank::Objective::Evidence(kilc::backend::Noise::Fixed(0.3)),
        kilc::evidence::bank::Objective::Gcv,
        kilc::evidence::bank::Objective::Sure { sigma2: 0.3 },
    ];
    for objective in objectives {
        let request = kilc::backend::Request { gradients: false, objective };
        let cpu = CpuBackend.evaluate_configs(&bank, &items, request);
        let dev = gpu.evaluate_configs(&bank, &items, request);
        for (i, (c, d)) in cpu.iter().zip(&dev).enumerate() {
            let (c, d) = (c.as_ref().expect("cpu"), d.as_ref().expect("gpu"));
            let rel = (c.score - d.score).abs() / c.score.abs().max(1.0);
            assert!(rel <= 1e-10, "item {i} ({}): cpu {} gpu {} rel {rel:e}", want[i], c.score, d.score);
            assert!((c.gamma - d.gamma).abs() <= 1e-8 * c.gamma, "item {i}: gamma");
        }
    }
}

#[test]
fn stage_two_batches_with_gradients_match_the_cpu() {
    // What the tuner sends in stage 2: many configurations at once, values
    // with and without gradients, profiled and fixed noise.
    let Some(gpu) = f64_backend() else { return };
    let s = space(
        "families = ['tc', 'dc', 'obf']\nn_ac = [4]\nn_c = [7]\npoints = 10\nunits = 'user'\n[obf]\nfunctions = [2]\nrandom_sets = 0\n",
    );
    let (templates, batch) = candidates(&s, 1.0, 1.0);
    let layout = FirLayout { n_ac: 4, n_c: 7 };
    let bank = StatsBank { by_layout: HashMap::from([((4, 7), random_prepared(layout, 31))]) };
    let items: Vec<kilc::config::KilcConfig> = batch.iter().map(|c| templates[c.template].ratio_config(&c.x)).collect();
    for gradients in [false, true] {
        for noise in
            [kilc::backend::Noise::Profiled, kilc::backend::Noise::Fixed(0.5), kilc::backend::Noise::Bounded { min: 0.1, max: 0.2 }]
        {
            let request = kilc::backend::Request { gradients, objective: kilc::evidence::bank::Objective::Evidence(noise) };
            let cpu = CpuBackend.evaluate_configs(&bank, &items, request);
            let dev = gpu.evaluate_configs(&bank, &items, request);
            for (i, (c, d)) in cpu.iter().zip(&dev).enumerate() {
                match (c, d) {
                    (Ok(c), Ok(d)) => {
                        let rel = (c.score - d.score).abs() / c.score.abs().max(1.0);
                        assert!(rel <= 1e-9, "item {i}: cpu {} gpu {}", c.score, d.score);
                        assert_eq!(c.gradient.is_some(), gradients);
                        assert_eq!(d.gradient.is_some(), gradients);
                        if let (Some(gc), Some(gd)) = (&c.gradient, &d.gradient) {
                            // Relative to the gradient's norm: the device computes the
                            // gradient for TC, DC and identity itself (evidence.wgsl's
                            // g_* passes), with another rounding than the CPU's blocked
                            // products. Worst case measured (item 16, DC, beta_c = 0.073,
                            // rho_c = -0.96, d/datanh rho_c): CPU -6.4772763991, device
                            // -6.4772764203, fourth-order differences of the CPU's value
                            // -6.4772764195; every other component agrees to about 1e-13.
                            let norm = gc.iter().map(|v| v * v).sum::<f64>().sqrt().max(1.0);
                            for (a, b) in gc.iter().zip(gd) {
                                assert!((a - b).abs() <= 1e-8 * norm, "item {i}: gradient {a} vs {b}");
                            }
                        }
                    }
                    (Err(_), Err(_)) => {}
                    (c, d) => panic!("item {i}: cpu {c:?} gpu {d:?}"),
                }
            }
        }
    }
}

#[test]
fn device_gradients_at_a_size_past_one_workgroup() {
    // m = 92 > 64 invocations: every pass of the device gradient loops over
    // columns and entries; TC, DC and identity, profiled noise.
    let Some(gpu) = f64_backend() else { return };
    let layout = FirLayout { n_ac: 30, n_c: 60 };
    // Scales within four decades: the default box reaches prior scales of 1e13
    // on these unit-size statistics, where the gradient itself is
    // ill-conditioned (there the CPU, the device and fourth-order differences
    // differ in the fifth digit).
    let s = space("families = ['tc', 'dc', 'identity']\nn_ac = [30]\nn_c = [60]\npoints = 6\nunits = 'user'\nscale = { min = 1e-2, max = 1e2 }\nalpha = { min = 1e-2, max = 1e2 }\n");
    let (templates, batch) = candidates(&s, 1.0, 1.0);
    let bank = StatsBank { by_layout: HashMap::from([((30, 60), random_prepared(layout, 5))]) };
    let items: Vec<kilc::config::KilcConfig> = batch.iter().map(|c| templates[c.template].ratio_config(&c.x)).collect();
    let request = kilc::backend::Request { gradients: true, objective: kilc::evidence::bank::Objective::EVIDENCE };
    let cpu = CpuBackend.evaluate_configs(&bank, &items, request);
    let dev = gpu.evaluate_configs(&bank, &items, request);
    let mut families = std::collections::BTreeSet::new();
    for (i, (c, d)) in cpu.iter().zip(&dev).enumerate() {
        let (c, d) = (c.as_ref().expect("cpu"), d.as_ref().expect("gpu"));
        assert!((c.score - d.score).abs() <= 1e-10 * c.score.abs().max(1.0), "item {i}: value");
        let (gc, gd) = (c.gradient.as_ref().unwrap(), d.gradient.as_ref().unwrap());
        assert_eq!(gc.len(), gd.len());
        let norm = gc.iter().map(|v| v * v).sum::<f64>().sqrt().max(1.0);
        for (a, b) in gc.iter().zip(gd) {
            assert!((a - b).abs() <= 1e-8 * norm, "item {i} ({:?}): gradient {a} vs {b}", items[i].kernel);
        }
        families.insert(items[i].kernel.family());
    }
    assert_eq!(families.len(), 3, "tc, dc and identity were all checked");
}

#[test]
fn device_gradients_match_the_cpu_on_the_printers_ill_conditioned_regressor() {
    // The device's gradient (TC, DC: evidence.wgsl's g_* passes) against the
    // CPU's pulled-back one (src/evidence/pullback.rs) at the printer's
    // optimum, where the gradient itself is of the order 1e-2. A gradient
    // formed directly through the statistics' triangle (`G_W = D R_Phi^T G_B`,
    // what the device computed before it pulled back through `W` too) is off
    // by at least 1e-2 there, the size of the gradient (the old device passes
    // gave 0.65 for the TC's d/dlog lambda_c against 0.074, and 59 for
    // d/dlogit beta_c against 1.50): this test fails for any device gradient
    // that meets `R_Phi`. It also fails where one invocation runs a whole
    // triangular solve for m > 256 (the DC has m = 402; the old T^-1 pass
    // gave wrong columns on lavapipe there). Measured with the pull-back: DC
    // 3.5e-7 at most (3.9e-7 relative, in the anti-causal correlation's
    // coordinate), TC 2.7e-9; both start from factors whose rounding differs,
    // amplified by the regressor's conditioning.
    let Some(gpu) = f64_backend() else { return };
    let (exp, first) = common::printer::first_trial();
    let cl = exp.model.closed_loop();
    let request = kilc::backend::Request { gradients: true, objective: kilc::evidence::bank::Objective::EVIDENCE };
    let mut failures = Vec::new();
    for cfg in common::printer::optimum_configs() {
        let stats = Statistics::from_trials(&cl, exp.model.sample_time, &cfg.basis(), std::slice::from_ref(&first)).expect("statistics");
        let layout = cfg.fir().expect("fir");
        let bank = StatsBank { by_layout: HashMap::from([((layout.n_ac, layout.n_c), Prepared::new(&stats))]) };
        let items = vec![cfg.clone()];
        let c = CpuBackend.evaluate_configs(&bank, &items, request).remove(0).expect("cpu");
        let d = gpu.evaluate_configs(&bank, &items, request).remove(0).expect("gpu");
        assert!(
            (c.score - d.score).abs() <= 1e-10 * c.score.abs().max(1.0),
            "{}: value cpu {} gpu {}",
            cfg.kernel.label(),
            c.score,
            d.score
        );
        let (gc, gd) = (c.gradient.expect("cpu gradient"), d.gradient.expect("gpu gradient"));
        assert_eq!(gc.len(), gd.len());
        let worst = gc.iter().zip(&gd).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        eprintln!("{}: cpu {gc:?}\n  gpu {gd:?}\n  max |cpu - gpu| {worst:e}", cfg.kernel.label());
        for (i, (a, b)) in gc.iter().zip(&gd).enumerate() {
            // Written so that a NaN fails too.
            let close = (a - b).abs() <= 1e-6 * a.abs() + 1e-6;
            if !close {
                failures.push(format!("{} d/dx_{i}: cpu {a:e} gpu {b:e}", cfg.kernel.label()));
            }
        }
    }
    assert!(failures.is_empty(), "device gradients off the CPU's:\n{}", failures.join("\n"));
}

#[test]
fn device_gradients_leave_near_singular_factors_to_the_cpu() {
    // TC with beta_c = 0.3 over 160 causal taps: W's pivots span 0.3^80, about
    // 1e-42, past pullback::MIN_PIVOT_RATIO, so the CPU forms that gradient
    // directly; the device must leave the item to the CPU (the very same
    // numbers), while beta_c = 0.6 (pivots within 1e-18) is pulled back on
    // the device and agrees to rounding.
    use kilc::kernel::{KernelSpec, TcParams};
    let Some(gpu) = f64_backend() else { return };
    let layout = FirLayout { n_ac: 2, n_c: 160 };
    let bank = StatsBank { by_layout: HashMap::from([((2, 160), random_prepared(layout, 17))]) };
    let nl = vec![kilc::basis::Nonlinear::Coulomb];
    let tc = |beta_c: f64| KernelSpec::Tc(TcParams { lambda_c: 2.0, beta_c, lambda_ac: 0.5, beta_ac: 0.7 });
    let items: Vec<kilc::config::KilcConfig> =
        [0.3, 0.6].into_iter().map(|b| kilc::config::KilcConfig::new(Some(layout), nl.clone(), tc(b), 1.5, 1.0)).collect();
    let request = kilc::backend::Request { gradients: true, objective: kilc::evidence::bank::Objective::EVIDENCE };
    let cpu = CpuBackend.evaluate_configs(&bank, &items, request);
    let dev = gpu.evaluate_configs(&bank, &items, request);
    let (c, d) = (cpu[0].as_ref().expect("cpu"), dev[0].as_ref().expect("gpu"));
    assert_eq!(c.score, d.score, "beta_c = 0.3: value not the CPU's");
    assert_eq!(c.gradient, d.gradient, "beta_c = 0.3: gradient not the CPU's");
    let (c, d) = (cpu[1].as_ref().expect("cpu"), dev[1].as_ref().expect("gpu"));
    assert!((c.score - d.score).abs() <= 1e-10 * c.score.abs().max(1.0), "beta_c = 0.6: value");
    let (gc, gd) = (c.gradient.as_ref().unwrap(), d.gradient.as_ref().unwrap());
    let norm = gc.iter().map(|v| v * v).sum::<f64>().sqrt().max(1.0);
    for (a, b) in gc.iter().zip(gd) {
        assert!((a - b).abs() <= 1e-8 * norm, "beta_c = 0.6: gradient {a} vs {b}");
    }
}
