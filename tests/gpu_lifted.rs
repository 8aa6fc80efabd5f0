//! GPU lifted products (`backend::gpu::lifted`) against the CPU filter.
//!
//! Needs a wgpu adapter with `SHADER_F64` (lavapipe on machines without a
//! GPU). Without an adapter the tests print `SKIPPED: no GPU adapter` and
//! pass, unless `KILC_REQUIRE_GPU=1`.
#![cfg(feature = "gpu")]

use kilc::backend::gpu::lifted::{filter_columns, MAX_STATE};
use kilc::backend::gpu::GpuOptions;
use kilc::basis::{Basis, Nonlinear};
use kilc::error::Result;
use kilc::experiment::{Experiment, PRINTER_MODEL};
use kilc::kernel::FirLayout;
use kilc::model::{Model, StateSpace};

mod common;
use common::gpu::{backend, f64_backend};
use common::lcg::Lcg;

/// Largest deviation relative to the largest |y| of the reference.
fn assert_close(got: &[Vec<f64>], want: &[Vec<f64>], tol: f64) {
    assert_eq!(got.len(), want.len(), "column count");
    for (j, (g, w)) in got.iter().zip(want).enumerate() {
        assert_eq!(g.len(), w.len(), "column {j} length");
        let scale = w.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(f64::MIN_POSITIVE);
        let err = g.iter().zip(w).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(err <= tol * scale, "column {j}: max error {err:e} against max |y| {scale:e}");
    }
}

#[test]
fn printer_columns_match_cpu() -> Result<()> {
    let Some(gpu) = f64_backend() else { return Ok(()) };
    let cl = Model::from_toml_str(PRINTER_MODEL, "p")?.closed_loop();
    let r = Experiment::printer()?.reference;
    let basis = Basis { fir: Some(FirLayout { n_ac: 20, n_c: 20 }), nonlinear: vec![Nonlinear::Coulomb] };
    let cols = basis.columns(&r, 1e-3);
    assert_eq!(cols.len(), 42);
    let got = filter_columns(&gpu, cl.sp_state_space(), &cols)?;
    let want: Vec<Vec<f64>> = cols.iter().map(|c| cl.apply_sp(c)).collect();
    assert_close(&got, &want, 1e-12);
    Ok(())
}

/// A random stable realisation (A scaled so its rows sum below 0.9 in modulus).
fn random_ss(n: usize, g: &mut Lcg) -> StateSpace {
    let mut a: Vec<f64> = (0..n * n).map(|_| g.centered()).collect();
    for i in 0..n {
        let s: f64 = a[i * n..(i + 1) * n].iter().map(|v| v.abs()).sum();
        a[i * n..(i + 1) * n].iter_mut().for_each(|v| *v *= 0.9 / s.max(1e-3));
    }
    StateSpace { n, a, b: (0..n).map(|_| g.centered()).collect(), c: (0..n).map(|_| g.centered()).collect(), d: g.centered() }
}

#[test]
fn random_models_match_cpu() -> Result<()> {
    let Some(gpu) = f64_backend() else { return Ok(()) };
    let mut g = Lcg(7);
    for n in [0, 1, 3, MAX_STATE] {
        let ss = random_ss(n, &mut g);
        // More columns than one workgroup, to cover the partial last group.
        let cols: Vec<Vec<f64>> = (0..70).map(|_| (0..200).map(|_| g.centered()).collect()).collect();
        let got = filter_columns(&gpu, &ss, &cols)?;
        let want: Vec<Vec<f64>> = cols.iter().map(|c| ss.filter(c)).collect();
        assert_close(&got, &want, 1e-12);
    }
    Ok(())
}

#[test]
fn rejects_bad_input() {
    let Some(gpu) = f64_backend() else { return };
    let mut g = Lcg(3);
    let ss = random_ss(2, &mut g);
    assert!(filter_columns(&gpu, &ss, &[]).unwrap().is_empty());
    assert_eq!(filter_columns(&gpu, &ss, &[vec![], vec![]]).unwrap(), vec![Vec::<f64>::new(); 2]);
    let err = filter_columns(&gpu, &ss, &[vec![1.0; 4], vec![1.0; 3]]).unwrap_err().to_string();
    assert!(err.contains("column 1"), "{err}");
    let big = random_ss(MAX_STATE + 1, &mut g);
    let err = filter_columns(&gpu, &big, &[vec![1.0; 4]]).unwrap_err().to_string();
    assert!(err.contains("exceeds"), "{err}");
}

#[test]
fn f32_backend_is_refused() {
    let Some(gpu) = backend(GpuOptions { adapter: std::env::var("KILC_ADAPTER").ok(), force_f32: true, ..Default::default() }) else {
        return;
    };
    let ss = StateSpace::gain(2.0);
    let err = filter_columns(&gpu, &ss, &[vec![1.0; 4]]).unwrap_err().to_string();
    assert!(err.contains("SHADER_F64"), "{err}");
}
