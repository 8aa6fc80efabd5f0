//! `tune --backend gpu` against `--backend cpu` on the printer demo data, and
//! `devices --json`, through the real binary. Skips visibly without an adapter
//! unless `KILC_REQUIRE_GPU=1` (CI), where a missing adapter fails.
use kilc::experiment::Experiment;
use kilc::model::simulate_trial;
use kilc::rng::Rng;
use std::process::Command;

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_kilc-tune"));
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

#[test]
fn tune_on_gpu_returns_the_cpu_configuration() {
    if !has_adapter() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let exp = Experiment::printer().unwrap();
    let mut rng = Rng::new(exp.seed);
    let sim = simulate_trial(&exp.model, &exp.reference, &vec![0.0; exp.reference.len()], &exp.settings, &mut rng);
    let mut csv = String::from("r,e,f\n");
    for (r, e) in exp.reference.iter().zip(&sim.e) {
        csv.push_str(&format!("{r:e},{e:e},0\n"));
    }
    let data = dir.path().join("trial.csv");
    std::fs::write(&data, csv).unwrap();
    let model = dir.path().join("model.toml");
    std::fs::write(&model, kilc::experiment::PRINTER_MODEL).unwrap();
    let space = dir.path().join("space.toml");
    // Small enough for lavapipe (a CPU rasteriser): both full-rank and low-rank families.
    std::fs::write(&space, "families = [\"tc\", \"dc\", \"obf\"]\nn_ac = [20]\nn_c = [20, 40]\npoints = 12\nrefine = 2\n[obf]\nrandom_sets = 1\nfunctions = [2, 4]\n").unwrap();
    let run = |backend: &str| {
        let out = dir.path().join(backend);
        let o = bin()
            .args(["tune", "--no-plots", "--backend", backend, "--model"])
            .arg(&model)
            .arg("--data")
            .arg(&data)
            .arg("--space")
            .arg(&space)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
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
        v
    };
    let cpu = run("cpu");
    let gpu = run("gpu");
    let (a, b) = (cpu["log_evidence"].as_f64().unwrap(), gpu["log_evidence"].as_f64().unwrap());
    eprintln!("optimum: cpu {a} gpu {b} (relative {:e})", (a - b).abs() / a.abs());
    // With the statistics built on the device (equal to the CPU's to rounding,
    // see tests/gpu_statistics.rs) the tuner's search path can part from the
    // CPU run's: the 1e-9 agreement of the issue holds only for evaluations on
    // the same statistics (tests/gpu.rs). Here: the same family and structure,
    // and an optimum within 1e-4.
    assert!((a - b).abs() <= 1e-4 * a.abs(), "log evidence cpu {a} vs gpu {b}");
    assert_eq!(cpu["kernel"]["family"], gpu["kernel"]["family"]);
    assert_eq!(cpu["n_ac"], gpu["n_ac"]);
    assert_eq!(cpu["n_c"], gpu["n_c"]);
    assert_eq!(gpu["precision"], "f64");
    assert!(gpu["backend"].as_str().unwrap().contains("vulkan") || gpu["backend"].as_str().unwrap() != cpu["backend"].as_str().unwrap());
}
