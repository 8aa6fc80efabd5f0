//! Device statistics (`backend::gpu::statistics`: lifted products and the
//! blocked square-root factor on the GPU) against the CPU's
//! `Statistics::from_trials`, an independent implementation (faer's blocked
//! QR over row blocks, rayon-filtered columns).
//!
//! Needs a wgpu adapter with `SHADER_F64` (lavapipe on machines without a
//! GPU); skips visibly without one, fails under `KILC_REQUIRE_GPU=1`.
#![cfg(feature = "gpu")]

use kilc::backend::cpu::CpuBackend;
use kilc::backend::gpu::statistics::{Outcome, Unsupported};
use kilc::backend::gpu::GpuOptions;
use kilc::backend::{EvidenceBackend, Request, StatsBank};
use kilc::basis::{Basis, Nonlinear};
use kilc::config::KilcConfig;
use kilc::error::Result;
use kilc::evidence::{Prepared, Statistics, TrialSignals};
use kilc::experiment::{Experiment, PRINTER_MODEL};
use kilc::kernel::FirLayout;
use kilc::model::{simulate_trial, Model};
use kilc::rng::Rng;
use std::collections::HashMap;

mod common;
use common::gpu::{backend, f64_backend, f64_backend_with};
use common::lcg::Lcg;

/// `R^T R` of both factors equal to `tol` relative to the column norms
/// (the backward-error statement of two stable QRs of the same matrix; `R`
/// itself is unique only up to row signs, and not at all in rank-deficient
/// trailing rows), and equal scales and sample counts.
fn assert_same_statistics(dev: &Statistics, cpu: &Statistics, tol: f64) {
    assert_eq!(dev.basis, cpu.basis);
    assert_eq!(dev.n_samples, cpu.n_samples);
    assert_eq!(dev.r.nrows(), cpu.r.nrows(), "rows of R");
    assert_eq!(dev.r.ncols(), cpu.r.ncols(), "columns of R");
    for (j, (a, b)) in dev.col_scale.iter().zip(&cpu.col_scale).enumerate() {
        assert!((a - b).abs() <= 1e-12 * b.abs(), "column scale {j}: device {a} cpu {b}");
    }
    assert!((dev.y_scale - cpu.y_scale).abs() <= 1e-12 * cpu.y_scale, "y scale {} vs {}", dev.y_scale, cpu.y_scale);
    let (k, p1) = (cpu.r.nrows(), cpu.r.ncols());
    let norm = |r: &faer::Mat<f64>, j: usize| (0..k).map(|i| r[(i, j)].powi(2)).sum::<f64>().sqrt();
    let mut worst = 0.0f64;
    for i in 0..p1 {
        for j in i..p1 {
            let g = |r: &faer::Mat<f64>| (0..k).map(|l| r[(l, i)] * r[(l, j)]).sum::<f64>();
            let scale = norm(&cpu.r, i) * norm(&cpu.r, j);
            let err = (g(&dev.r) - g(&cpu.r)).abs() / scale.max(f64::MIN_POSITIVE);
            worst = worst.max(err);
            assert!(err <= tol, "Gram entry ({i}, {j}): relative error {err:e}");
        }
    }
    eprintln!("statistics parity: p + 1 = {p1}, k = {k}, worst Gram error {worst:e}");
}

/// The printer's closed loop and two simulated trials (the second on a scaled reference).
fn printer_trials() -> (kilc::model::ClosedLoop, f64, Vec<TrialSignals>) {
    let exp = Experiment::printer().expect("embedded printer experiment");
    let model = Model::from_toml_str(PRINTER_MODEL, "printer").expect("printer model");
    let mut rng = Rng::new(exp.seed);
    let mut trials = Vec::new();
    for gain in [1.0, 0.7] {
        let r: Vec<f64> = exp.reference.iter().map(|v| v * gain).collect();
        let sim = simulate_trial(&exp.model, &r, &vec![0.0; r.len()], &exp.settings, &mut rng);
        trials.push(TrialSignals { r, y: sim.e });
    }
    (model.closed_loop(), model.sample_time, trials)
}

fn expect_built(o: Outcome) -> Statistics {
    match o {
        Outcome::Built(s) => s,
        Outcome::Unsupported(why) => panic!("device statistics unsupported: {why}"),
    }
}

#[test]
fn printer_statistics_match_the_cpu_over_blocks_and_trials() -> Result<()> {
    // Small blocks: each trial spans several blocks, and the filter state of
    // the anti-causal columns is carried across them.
    let Some(gpu) = f64_backend_with(GpuOptions { stats_block_rows: Some(500), ..Default::default() }) else { return Ok(()) };
    let (cl, ts, trials) = printer_trials();
    let basis = Basis { fir: Some(FirLayout { n_ac: 15, n_c: 20 }), nonlinear: vec![Nonlinear::Coulomb, Nonlinear::Acceleration] };
    let cpu = Statistics::from_trials(&cl, ts, &basis, &trials)?;
    let dev = expect_built(gpu.device_statistics(&cl, ts, &basis, &trials)?);
    assert_same_statistics(&dev, &cpu, 1e-12);

    // The evidence of kernels of every kind from either statistics (the quantity the tuner ranks).
    let bank = |s: &Statistics| StatsBank { by_layout: HashMap::from([((15, 20), Prepared::new(s))]) };
    let (bc, bd) = (bank(&cpu), bank(&dev));
    let base = |kernel: serde_json::Value| -> KilcConfig {
        serde_json::from_value(serde_json::json!({
            "n_ac": 15, "n_c": 20, "nonlinear": ["coulomb", "acceleration"], "alpha": 1e2, "gamma": 1.0, "kernel": kernel
        }))
        .expect("configuration")
    };
    let items = vec![
        base(serde_json::json!({"family": "tc", "lambda_c": 1e3, "beta_c": 0.9, "lambda_ac": 1e2, "beta_ac": 0.5})),
        base(serde_json::json!({"family": "identity", "lambda": 10.0})),
        base(
            serde_json::json!({"family": "obf", "causal_poles": [[0.141, 0.0], [-0.0905, 0.0]], "anticausal_poles": [[-0.0336, 0.0], [-0.685, 0.0]], "lambda": 1e3}),
        ),
    ];
    let ec = CpuBackend.evaluate_configs(&bc, &items, Request::default());
    let ed = CpuBackend.evaluate_configs(&bd, &items, Request::default());
    for (i, (c, d)) in ec.iter().zip(&ed).enumerate() {
        let (c, d) = (c.as_ref().expect("cpu statistics evaluate"), d.as_ref().expect("device statistics evaluate"));
        let rel = (c.score - d.score).abs() / c.score.abs();
        assert!(rel <= 1e-9, "item {i}: log evidence {} (cpu statistics) vs {} (device), rel {rel:e}", c.score, d.score);
    }
    Ok(())
}

#[test]
fn block_size_does_not_change_the_factor() -> Result<()> {
    let Some(small) = f64_backend_with(GpuOptions { stats_block_rows: Some(97), ..Default::default() }) else { return Ok(()) };
    let Some(large) = f64_backend() else { return Ok(()) };
    let (cl, ts, trials) = printer_trials();
    let basis = Basis { fir: Some(FirLayout { n_ac: 8, n_c: 8 }), nonlinear: vec![Nonlinear::Coulomb] };
    // A buffer cap of 64 KiB: the block size follows from the limit (about 400 rows here).
    let Some(capped) = f64_backend_with(GpuOptions { max_buffer_bytes: Some(64 << 10), ..Default::default() }) else { return Ok(()) };
    let c = expect_built(capped.device_statistics(&cl, ts, &basis, &trials)?);
    assert_same_statistics(&c, &Statistics::from_trials(&cl, ts, &basis, &trials)?, 1e-12);
    let a = expect_built(small.device_statistics(&cl, ts, &basis, &trials[..1])?);
    let b = expect_built(large.device_statistics(&cl, ts, &basis, &trials[..1])?);
    let cpu = Statistics::from_trials(&cl, ts, &basis, &trials[..1])?;
    assert_same_statistics(&a, &cpu, 1e-12);
    assert_same_statistics(&b, &cpu, 1e-12);
    Ok(())
}

#[test]
fn short_blocks_and_structures_without_fir() -> Result<()> {
    // Blocks shorter than the factor is wide, a basis of nonlinear columns
    // only, and (built on the CPU, saying so) fewer samples than columns.
    let Some(gpu) = f64_backend_with(GpuOptions { stats_block_rows: Some(16), ..Default::default() }) else { return Ok(()) };
    let cl = Model::from_toml_str(PRINTER_MODEL, "printer")?.closed_loop();
    let mut g = Lcg(11);
    let r: Vec<f64> = (0..90).map(|_| g.centered()).collect();
    let y: Vec<f64> = (0..90).map(|_| 1e-6 * g.centered()).collect();
    let trials = [TrialSignals { r, y }];
    for basis in [
        Basis { fir: Some(FirLayout { n_ac: 20, n_c: 19 }), nonlinear: vec![Nonlinear::Coulomb] },
        Basis { fir: None, nonlinear: vec![Nonlinear::Velocity, Nonlinear::Acceleration] },
    ] {
        let cpu = Statistics::from_trials(&cl, 1e-3, &basis, &trials)?;
        let dev = expect_built(gpu.device_statistics(&cl, 1e-3, &basis, &trials)?);
        assert_same_statistics(&dev, &cpu, 1e-12);
    }
    let short = [TrialSignals { r: trials[0].r[..40].to_vec(), y: trials[0].y[..40].to_vec() }];
    let basis = Basis { fir: Some(FirLayout { n_ac: 20, n_c: 19 }), nonlinear: vec![Nonlinear::Coulomb] };
    match gpu.device_statistics(&cl, 1e-3, &basis, &short)? {
        Outcome::Unsupported(Unsupported::ShortRecord { samples: 40, columns: 42 }) => {}
        other => panic!("40 samples for 42 columns: {other:?}"),
    }
    let built = gpu.statistics(&cl, 1e-3, &basis, &short)?;
    assert!(built.device.starts_with("cpu (40 samples"), "{}", built.device);
    assert_eq!(built.statistics.r.nrows(), 40);
    Ok(())
}

#[test]
fn bad_input_and_unsupported_cases() -> Result<()> {
    let Some(gpu) = f64_backend() else { return Ok(()) };
    let cl = Model::from_toml_str(PRINTER_MODEL, "printer")?.closed_loop();
    let basis = Basis { fir: Some(FirLayout { n_ac: 3, n_c: 3 }), nonlinear: vec![] };
    let err = gpu.device_statistics(&cl, 1e-3, &basis, &[]).unwrap_err().to_string();
    assert!(err.contains("no trials"), "{err}");
    let ragged = [TrialSignals { r: vec![1.0; 10], y: vec![0.0; 9] }];
    let err = gpu.device_statistics(&cl, 1e-3, &basis, &ragged).unwrap_err().to_string();
    assert!(err.contains("samples"), "{err}");
    let nan = [TrialSignals { r: vec![1.0; 10], y: vec![f64::NAN; 10] }];
    let err = gpu.device_statistics(&cl, 1e-3, &basis, &nan).unwrap_err().to_string();
    assert!(err.contains("NaN"), "{err}");
    let short = [TrialSignals { r: vec![1.0; 6], y: vec![0.0; 6] }];
    let err = gpu.device_statistics(&cl, 1e-3, &basis, &short).unwrap_err().to_string();
    assert!(err.contains("n_ac + n_c"), "{err}");
    // An f32 backend refuses (and the trait method falls back to the CPU, saying so).
    if let Some(f32) = backend(GpuOptions { force_f32: true, ..Default::default() }) {
        let trials = [TrialSignals { r: (0..50).map(|i| (i as f64 * 0.1).sin()).collect(), y: vec![1e-6; 50] }];
        match f32.device_statistics(&cl, 1e-3, &basis, &trials)? {
            Outcome::Unsupported(Unsupported::NoF64(_)) => {}
            other => panic!("f32 backend built statistics: {other:?}"),
        }
        let built = f32.statistics(&cl, 1e-3, &basis, &trials)?;
        assert!(built.device.starts_with("cpu (") && built.device.contains("SHADER_F64"), "{}", built.device);
        let cpu = Statistics::from_trials(&cl, 1e-3, &basis, &trials)?;
        assert_eq!(built.statistics.r, cpu.r);
    }
    Ok(())
}
