//! `tune --backend gpu` against `--backend cpu` on the printer demo data, and
//! `devices --json`, through the real binary. Skips visibly without an adapter
//! unless `KILC_REQUIRE_GPU=1` (CI), where a missing adapter fails.
//!
//! The backends agree (issue 19): on each space the GPU run (lavapipe, f64)
//! ends at the CPU run's family and structure with a log evidence within
//! 1e-6 relative (it was 1e-4, about 1 nat, which could not see a search that
//! stops early on one backend). Spaces: a small mixed tc/dc/obf space, and
//! TC only at 100/100, the case. `-- --nocapture` prints both optima,
//! their difference and the wall times.
//!
//! Status on main (fc92649), lavapipe (Mesa 22.3.6, f64): the mixed space
//! agreed to 8.1e-7 relative; TC 100/100 did not (5.7e-6 relative, the GPU
//! run 4.4e-2 nats above the CPU's). With both gradients pulled back through
//! the prior factor (src/evidence/pullback.rs, `evidence.wgsl`'s gradient)
//! TC 100/100 agrees to 3.1e-15 relative (7688.446944402027 on the CPU,
//! .402051 on lavapipe); with the stall rule and the stopping rule's stage-2
//! starts its GPU run takes 75 s on lavapipe (536 evaluations; it was 472 s
//! for 1,283), so it runs by default.
#![cfg(feature = "gpu")]
use std::process::Command;

#[path = "../../tests/common/mod.rs"]
mod common;
use common::runner::s;

/// The binary with a runtime folder for the Vulkan loader.
fn bin() -> Command {
    let mut c = common::runner::command();
    c.env("XDG_RUNTIME_DIR", std::env::temp_dir());
    c
}

fn has_adapter() -> bool {
    let out = bin().args(["devices", "--json"]).output().unwrap();
    assert!(out.status.success(), "devices --json failed: {}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let adapters = v["adapters"].as_array().expect("adapters array");
    for a in adapters {
        assert!(a["name"].is_string() && a["backend"].is_string() && a["device_type"].is_string() && a["f64"].is_boolean());
    }
    let found = adapters.iter().any(|a| a["f64"] == true);
    if !found {
        assert!(std::env::var("KILC_REQUIRE_GPU").as_deref() != Ok("1"), "KILC_REQUIRE_GPU=1 but no f64 GPU adapter was found");
        eprintln!("SKIPPED: no GPU adapter with f64 (install mesa-vulkan-drivers for lavapipe)");
    }
    found
}

/// `tune --backend cpu` and `--backend gpu` on the printer's first trial with
/// the search space `space_text`: both `best.json` values and the wall times.
fn tune_cpu_and_gpu(space_text: &str) -> ((serde_json::Value, f64), (serde_json::Value, f64)) {
    let dir = tempfile::tempdir().unwrap();
    let (_, first) = common::printer::first_trial();
    let mut csv = String::from("r,e,f\n");
    for (r, e) in first.r.iter().zip(&first.y) {
        csv.push_str(&format!("{r:e},{e:e},0\n"));
    }
    let data = dir.path().join("trial.csv");
    std::fs::write(&data, csv).unwrap();
    let model = dir.path().join("model.toml");
    std::fs::write(&model, common::printer::PRINTER_MODEL).unwrap();
    let space = dir.path().join("space.toml");
    std::fs::write(&space, space_text).unwrap();
    let run = |backend: &str| {
        let out = dir.path().join(backend);
        let t = std::time::Instant::now();
        let args = ["tune", "--no-plots", "--backend", backend, "--model", &s(&model), "--data", &s(&data), "--space", &s(&space)];
        let o = bin().args(args).args(["--out", &s(&out)]).output().unwrap();
        let secs = t.elapsed().as_secs_f64();
        assert!(o.status.success(), "tune --backend {backend}: {}", String::from_utf8_lossy(&o.stderr));
        // With --backend gpu the statistics are built on the device, and it says so.
        let err = String::from_utf8_lossy(&o.stderr);
        if backend == "gpu" {
            assert!(err.lines().any(|l| l.starts_with("statistics on ") && !l.contains("cpu (")), "{err}");
        } else {
            assert!(!err.contains("statistics on "), "{err}");
        }
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("best.json")).unwrap()).unwrap();
        // Every ranked row says its arithmetic (f64 here: lavapipe offers SHADER_F64).
        let csv = std::fs::read_to_string(out.join("candidates.csv")).unwrap();
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let at = header.iter().position(|c| *c == "precision").expect("precision column");
        for line in csv.lines().skip(1).filter(|l| l.ends_with(",ok")) {
            assert_eq!(line.split(',').nth(at), Some("f64"), "{line}");
        }
        (v, secs)
    };
    (run("cpu"), run("gpu"))
}

/// The agreement (issue 19, "The backends agree"): the GPU backend
/// reaches the CPU's optimum to 1e-6 relative, with the same family and
/// structure. Returns the relative difference of the optima.
fn assert_same_optimum(name: &str, cpu: &(serde_json::Value, f64), gpu: &(serde_json::Value, f64)) -> f64 {
    let ((cpu, tc), (gpu, tg)) = (cpu, gpu);
    let (a, b) = (cpu["log_evidence"].as_f64().unwrap(), gpu["log_evidence"].as_f64().unwrap());
    let rel = (a - b).abs() / a.abs();
    eprintln!(
        "{name}: optimum cpu {a} ({tc:.1} s) gpu {b} ({tg:.1} s): {:.3e} nats, relative {rel:.3e}; kernels cpu {} gpu {}",
        (a - b).abs(),
        cpu["kernel"],
        gpu["kernel"]
    );
    assert_eq!(cpu["kernel"]["family"], gpu["kernel"]["family"], "{name}: family");
    assert_eq!(cpu["n_ac"], gpu["n_ac"], "{name}: n_ac");
    assert_eq!(cpu["n_c"], gpu["n_c"], "{name}: n_c");
    assert_eq!(gpu["precision"], "f64");
    assert!(gpu["backend"].as_str().unwrap().contains("vulkan") || gpu["backend"].as_str().unwrap() != cpu["backend"].as_str().unwrap());
    assert!(rel <= 1e-6, "{name}: log evidence cpu {a} vs gpu {b}, relative {rel:e} > 1e-6");
    rel
}

#[test]
fn tune_on_gpu_returns_the_cpu_configuration() {
    if !has_adapter() {
        return;
    }
    // Small enough for lavapipe (a CPU rasteriser): both full-rank and low-rank families.
    let space = "families = [\"tc\", \"dc\", \"obf\"]\nn_ac = [20]\nn_c = [20, 40]\npoints = 12\nrefine = 2\n[obf]\nrandom_sets = 1\nfunctions = [2, 4]\n";
    let (cpu, gpu) = tune_cpu_and_gpu(space);
    // The statistics are built on the device (equal to the CPU's to rounding,
    // see tests/gpu_statistics.rs), so the search paths may part; the optimum
    // they reach must not (1e-6 relative, the tolerance; it was 1e-4).
    assert_same_optimum("tc/dc/obf 20/[20, 40]", &cpu, &gpu);
}

#[test]
fn tc_only_100_100_on_gpu_reaches_the_cpu_optimum() {
    if !has_adapter() {
        return;
    }
    // The case: TC only at n_ac = n_c = 100 on the printer's first
    // trial (the space of the TC-only speed row), where the GPU stopped
    // 4.8e-3 nats below the CPU with lambda_c 21 % apart.
    let (cpu, gpu) = tune_cpu_and_gpu("families = [\"tc\"]\nn_ac = [100]\nn_c = [100]\n");
    assert_same_optimum("tc 100/100", &cpu, &gpu);
}
