//! The figures each command writes: present, valid PNGs of the intended size,
//! listed in index.md; `--no-plots` writes none and changes no number.
#![cfg(feature = "plots")]
use std::path::Path;

#[path = "../../tests/common/mod.rs"]
mod common;
use common::runner::{run, s};

/// Width and height of the PNG at `path` ([`common::png::header`]), which must not be blank-small.
fn png_size(path: &Path) -> (u32, u32) {
    let (b, size) = common::png::read(path);
    assert!(b.len() > 10_000, "{} is suspiciously small ({} bytes): blank?", path.display(), b.len());
    size
}

fn experiment(dir: &Path) -> std::path::PathBuf {
    std::fs::write(dir.join("model.toml"), common::printer::PRINTER_MODEL).unwrap();
    let small = "space = { families = [\"tc\"], n_ac = [20], n_c = [20], points = 16, refine = 1 }";
    let text = kilc::experiment::PRINTER_EXPERIMENT
        .replace("trials = 10", "trials = 3")
        .replace("[[tuned]]\nname = \"kilc-tuned\"", &format!("[[tuned]]\nname = \"kilc-tuned\"\n{small}"))
        .replace("[[tuned]]\nname = \"kilc-retuned\"", &format!("[[tuned]]\nname = \"kilc-retuned\"\n{small}"));
    assert_eq!(text.matches("points = 16").count(), 2, "the embedded experiment changed shape; update this test");
    let p = dir.join("experiment.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn simulate_writes_every_figure_and_an_index() {
    let dir = tempfile::tempdir().unwrap();
    let exp = experiment(dir.path());
    let out = dir.path().join("out");
    let o = run(&["simulate", "--experiment", &s(&exp), "--out", &s(&out)]);
    assert!(o.success(), "{}", o.stderr);
    let index = std::fs::read_to_string(out.join("index.md")).unwrap();
    for f in [
        "time_domain.png",
        "convergence.png",
        "spectra.png",
        "impulse_response.png",
        "evidence_landscape.png",
        "family_ranking.png",
        "robust.png",
    ] {
        assert_eq!(png_size(&out.join(f)), (1200, 800), "{f}");
        assert!(index.contains(f), "index.md does not list {f}");
    }
    assert!(index.contains("kilc-tuned final RMSE") && index.contains("kilc-retuned final RMSE"));
    // --no-plots: no figure, same numbers.
    let out2 = dir.path().join("out2");
    let o = run(&["simulate", "--no-plots", "--experiment", &s(&exp), "--out", &s(&out2)]);
    assert!(o.success(), "{}", o.stderr);
    assert!(!out2.join("index.md").exists() && !out2.join("time_domain.png").exists());
    assert_eq!(std::fs::read(out.join("summary.json")).unwrap(), std::fs::read(out2.join("summary.json")).unwrap());
}

#[test]
fn learn_and_tune_write_their_figures() {
    let dir = tempfile::tempdir().unwrap();
    let exp = experiment(dir.path());
    let sim = dir.path().join("sim");
    let o = run(&["simulate", "--no-plots", "--experiment", &s(&exp), "--out", &s(&sim)]);
    assert!(o.success(), "{}", o.stderr);
    let data = sim.join("nominal/kilc-paper/trial_02.csv");
    let model = dir.path().join("model.toml");
    let cfg = dir.path().join("cfg.json");
    std::fs::write(&cfg, r#"{"n_ac": 10, "n_c": 20, "nonlinear": ["coulomb"], "kernel": {"family": "tc", "lambda_c": 1e8, "beta_c": 0.9, "lambda_ac": 1e8, "beta_ac": 0.8}, "alpha": 1, "gamma": 1e-9}"#).unwrap();
    let f = dir.path().join("next.csv");
    let o = run(&["learn", "--model", &s(&model), "--data", &s(&data), "--config", &s(&cfg), "--out", &s(&f)]);
    assert!(o.success(), "{}", o.stderr);
    for name in ["next_impulse_response.png", "next_prediction_check.png", "next_spectra.png"] {
        assert_eq!(png_size(&dir.path().join(name)), (1200, 800), "{name}");
    }
    assert!(std::fs::read_to_string(dir.path().join("next_index.md")).unwrap().contains("next_prediction_check.png"));
    let space = dir.path().join("space.toml");
    std::fs::write(&space, "families = [\"tc\", \"obf\"]\nn_ac = [10]\nn_c = [20]\npoints = 16\nrefine = 1\n").unwrap();
    let out = dir.path().join("tune");
    let o = run(&["tune", "--quiet", "--model", &s(&model), "--data", &s(&data), "--space", &s(&space), "--out", &s(&out)]);
    assert!(o.success(), "{}", o.stderr);
    for name in ["impulse_response.png", "prediction_check.png", "evidence_landscape.png", "family_ranking.png"] {
        assert_eq!(png_size(&out.join(name)), (1200, 800), "{name}");
    }
    let index = std::fs::read_to_string(out.join("index.md")).unwrap();
    assert!(index.contains("best family") && index.contains("log evidence"));
}
