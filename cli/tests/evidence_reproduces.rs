//! Issue 20 item 17: `kilc-tune evidence --config DIR/best.json` on the data
//! the tune ran on reproduces best.json's `log_evidence` to 1e-12 relative,
//! also when the winner is a kernel sum (the search evaluates it on a column
//! subset of a larger factor, which agreed only to ~1e-9).
use kilc::config::KilcConfig;
use kilc::model::simulate_trial;
use kilc::rng::Rng;
use std::path::Path;

#[path = "../../tests/common/mod.rs"]
mod common;
use common::runner::run_in;

/// A small search whose answer is a sum (OBF alone cannot fit the printer's
/// inverse; the sum with TC can), at four FIR structures (statistics of the
/// largest, the others as column subsets).
const SUM_SPACE: &str = r#"families = ["obf"]
sums = [["obf", "tc"]]
n_ac = [4, 40]
n_c = [8, 60]
points = 16
refine = 1
iterations = 15
expand = false
[obf]
functions = [2]
random_sets = 0
"#;

fn run(args: &[&str], dir: &Path) -> (bool, String, String) {
    let r = run_in(args, dir);
    (r.success(), r.stdout, r.stderr)
}

#[test]
fn evidence_of_best_json_reproduces_its_log_evidence_for_a_sum_kernel() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    // A simulated first printer trial (f = 0), shortened to keep the tune small.
    let exp = common::printer::experiment();
    let r: Vec<f64> = exp.reference.clone();
    let f = vec![0.0; r.len()];
    let sim = simulate_trial(&exp.model, &r, &f, &exp.settings, &mut Rng::new(5));
    let csv: String = std::iter::once("r,e,f\n".to_string()).chain(r.iter().zip(&sim.e).map(|(a, b)| format!("{a:?},{b:?},0\n"))).collect();
    if let Some(dump) = std::env::var_os("EVIDENCE_REPRODUCES_DUMP") {
        // For running another build of the command on the same data.
        std::fs::write(Path::new(&dump).join("trial.csv"), &csv).unwrap();
    }
    std::fs::write(d.join("trial.csv"), csv).unwrap();
    std::fs::write(d.join("model.toml"), common::printer::PRINTER_MODEL).unwrap();
    std::fs::write(d.join("space.toml"), SUM_SPACE).unwrap();
    let (ok, _, err) = run(
        &[
            "tune",
            "--model",
            "model.toml",
            "--data",
            "trial.csv",
            "--space",
            "space.toml",
            "--out",
            "out",
            "--seed",
            "1",
            "--quiet",
            "--backend",
            "cpu",
        ],
        d,
    );
    assert!(ok, "tune failed: {err}");
    let best_text = std::fs::read_to_string(d.join("out/best.json")).unwrap();
    let best = KilcConfig::from_json_str(&best_text, "best.json").unwrap();
    assert_eq!(best.kernel.family(), "sum", "the space is meant to make a sum win: {best_text}");
    let stored = best.log_evidence.expect("best.json has log_evidence");
    let (ok, out, err) = run(&["evidence", "--model", "model.toml", "--data", "trial.csv", "--config", "out/best.json", "--json"], d);
    assert!(ok, "evidence failed: {err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("JSON");
    let again = v["log_evidence"].as_f64().expect("log_evidence");
    let rel = (again - stored).abs() / stored.abs().max(1.0);
    println!("best.json {stored:.9}, evidence {again:.9}, relative difference {rel:.1e}");
    assert!(rel <= 1e-12, "evidence --config best.json gives {again}, best.json says {stored} ({rel:.2e} relative)");
}
