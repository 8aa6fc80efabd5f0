//! `robust`: the trial-to-trial map against simulated trials, divergence, the
//! set file's errors, and the command line.
use kilc::config::KilcConfig;
use kilc::evidence::{posterior, Statistics, TrialSignals};
use kilc::experiment::Experiment;
use kilc::model::{try_simulate_trial, LoopModel, Model, TrialSettings};
use kilc::rng::Rng;
use kilc::robust::{assess_set, Member, PlantSet, RecordedTrial, Update};
use std::path::Path;

#[path = "../../tests/common/mod.rs"]
mod common;
use common::runner::command;

/// A weakly controlled first-order plant: `J` is close to `P`, so a plant gain `k`
/// against the model makes the least-squares-like update's map close to `1 - k`.
const WEAK_MODEL: &str = "sample_time = 1e-3\n[plant]\nnum = [0.5]\nden = [1.0, -0.9]\n[controller]\nnum = [0.01]\nden = [1.0]\n";

/// FIR-only, nearly unregularised: Q is close to I.
const FIR_CONFIG: &str = r#"{"n_ac": 2, "n_c": 10, "nonlinear": [],
 "kernel": {"family": "tc", "lambda_c": 1e6, "beta_c": 0.9, "lambda_ac": 1e6, "beta_ac": 0.9},
 "alpha": 1.0, "gamma": 1e-8}"#;

fn smooth_reference(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| {
            let t = i as f64 / n as f64;
            (2.0 * std::f64::consts::PI * t).sin() + 0.3 * (6.0 * std::f64::consts::PI * t).sin()
        })
        .collect()
}

/// Noise-free linear trials of `cfg` against `truth`, learning with `model` from the newest
/// trial (what the experiment runner and `learn` do). Returns (theta per update, RMSE per trial, trial 1).
fn simulate(model: &Model, truth: &Model, cfg: &KilcConfig, r: &[f64], trials: usize) -> (Vec<Vec<f64>>, Vec<f64>, RecordedTrial) {
    let ts = model.sample_time;
    let cl = model.closed_loop();
    let basis = cfg.basis();
    let mut f = vec![0.0; r.len()];
    let mut rng = Rng::new(0);
    let (mut thetas, mut rmse, mut first) = (Vec::new(), Vec::new(), None);
    for _ in 0..trials {
        let sim = try_simulate_trial(truth, r, &f, &TrialSettings::linear(), &mut rng).unwrap();
        rmse.push((sim.e.iter().map(|v| v * v).sum::<f64>() / r.len() as f64).sqrt());
        if first.is_none() {
            first = Some(RecordedTrial { r: r.to_vec(), e: sim.e.clone(), f: f.clone() });
        }
        let jf = cl.apply_sp(&f);
        let y: Vec<f64> = sim.e.iter().zip(&jf).map(|(a, b)| a + b).collect();
        let stats = Statistics::from_trials(&cl, ts, &basis, &[TrialSignals { r: r.to_vec(), y }]).unwrap();
        let post = posterior(&stats, cfg).unwrap();
        f = basis.apply(r, ts, &post.theta);
        thetas.push(post.theta);
    }
    (thetas, rmse, first.unwrap())
}

fn norm_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt()
}

/// Geometric mean of the trial-to-trial contraction of theta steps from update `k0` to `k1`.
/// Each end is the sum of four consecutive step norms, which evens out the beat of
/// complex eigenvalue pairs (the printer's map has some, with periods of about 4 trials).
fn observed_rate(thetas: &[Vec<f64>], k0: usize, k1: usize) -> f64 {
    let d = |k: usize| (k..k + 4).map(|i| norm_diff(&thetas[i + 1], &thetas[i])).sum::<f64>();
    (d(k1) / d(k0)).powf(1.0 / (k1 - k0) as f64)
}

#[test]
fn spectral_radius_matches_the_contraction_of_a_noise_free_mismatch_run() {
    // The printer with the paper's KILC settings, against a true plant of 1.2 times the model's gain.
    let exp = Experiment::printer().unwrap();
    let cfg = exp.methods.iter().find(|m| m.name == "kilc-paper").unwrap().config.clone();
    let truth = exp.model.with_plant_gain(1.2);
    let (thetas, _, first) = simulate(&exp.model, &truth, &cfg, &exp.reference, 28);
    let update = Update::new(&exp.model.closed_loop(), exp.model.sample_time, &cfg, &[first]).unwrap();
    let member = Member::perturbed("gain 1.2", Some(1.2), 0);
    let mcl = member.closed_loop(&LoopModel::Transfer(exp.model.clone()), "model").unwrap();
    let rep = update.assess(&member, &mcl);
    let rho = rep.spectral_radius.unwrap();
    let seen = observed_rate(&thetas, 6, 22);
    assert!(rho > 0.05 && rho < 1.0, "a contraction that trials can show: {rho}");
    eprintln!("observed contraction {seen} vs spectral radius {rho}");
    assert!((seen - rho).abs() < 0.03 * rho, "observed contraction {seen} vs spectral radius {rho}");
    assert!(rep.converges);
}

#[test]
fn spectral_radius_matches_the_contraction_with_an_extra_delay() {
    // The printer, the paper's KILC settings, a lighter plant with two samples of extra delay (inside the loop).
    let exp = Experiment::printer().unwrap();
    let cfg = exp.methods.iter().find(|m| m.name == "kilc-paper").unwrap().config.clone();
    let truth = exp.model.with_plant_gain(0.8).with_plant_delay(2);
    let (thetas, _, first) = simulate(&exp.model, &truth, &cfg, &exp.reference, 28);
    let update = Update::new(&exp.model.closed_loop(), exp.model.sample_time, &cfg, &[first]).unwrap();
    let set = PlantSet::parse("[[member]]\nname = \"m\"\nplant_gain = 0.8\ndelay = 2\n", "set.toml", |_| unreachable!()).unwrap();
    let rep = assess_set(&update, &set, &LoopModel::Transfer(exp.model.clone()), "model.toml").unwrap();
    let rho = rep.members[0].spectral_radius.unwrap();
    let seen = observed_rate(&thetas, 6, 22);
    assert!(rho > 0.05 && rho < 1.0, "{rho}");
    eprintln!("observed contraction {seen} vs spectral radius {rho}");
    assert!((seen - rho).abs() < 0.03 * rho, "observed contraction {seen} vs spectral radius {rho}");
}

#[test]
fn a_member_that_diverges_in_simulation_is_reported_as_not_converging() {
    let model = Model::from_toml_str(WEAK_MODEL, "weak.toml").unwrap();
    let cfg = KilcConfig::from_json_str(FIR_CONFIG, "cfg.json").unwrap();
    let r = smooth_reference(300);
    let base = LoopModel::Transfer(model.clone());
    let set = PlantSet::parse(
        "[[member]]\nname = \"heavy\"\nplant_gain = 3.0\n[[member]]\nname = \"light\"\nplant_gain = 1.5\n",
        "set.toml",
        |_| unreachable!(),
    )
    .unwrap();
    for (k, member) in set.members.iter().enumerate() {
        let gain = member.plant_gain.unwrap();
        let (_, rmse, first) = simulate(&model, &model.with_plant_gain(gain), &cfg, &r, 8);
        let update = Update::new(&model.closed_loop(), model.sample_time, &cfg, &[first]).unwrap();
        let rep = &assess_set(&update, &set, &base, "weak.toml").unwrap().members[k];
        let diverged = rmse[7] > 10.0 * rmse[1];
        let converged = rmse[7] < 0.1 * rmse[1];
        assert!(diverged || converged, "{}: the simulation must decide: {rmse:?}", member.name);
        assert_eq!(rep.converges, converged, "{}: simulation {rmse:?}, report {rep:?}", member.name);
        assert!(rep.stable_loop);
        // The predicted error follows the simulation (both linear and noise-free here).
        for j in 0..8 {
            let (p, s) = (rep.predicted_rmse[j], rmse[j]);
            assert!((p - s).abs() <= 1e-6 * s.max(p), "{} trial {}: predicted {p} vs simulated {s}", member.name, j + 1);
        }
    }
}

#[test]
fn an_unstable_member_loop_does_not_converge() {
    let model = Model::from_toml_str(WEAK_MODEL, "weak.toml").unwrap();
    let cfg = KilcConfig::from_json_str(FIR_CONFIG, "cfg.json").unwrap();
    let r = smooth_reference(200);
    let first = RecordedTrial { r: r.clone(), e: model.closed_loop().apply_s(&r), f: vec![0.0; r.len()] };
    let update = Update::new(&model.closed_loop(), model.sample_time, &cfg, &[first]).unwrap();
    // Closed-loop pole 0.9 - 0.005 k: a plant gain of 400 puts it at -1.1.
    let set = PlantSet::parse("[[member]]\nname = \"wild\"\nplant_gain = 400\n", "s.toml", |_| unreachable!()).unwrap();
    let rep = assess_set(&update, &set, &LoopModel::Transfer(model), "weak.toml").unwrap();
    let m = &rep.members[0];
    assert!(!m.stable_loop && !m.converges && !m.monotonic && m.spectral_radius.is_none());
    assert!(!rep.all_converge);
}

fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn trial_csv(r: &[f64], e: &[f64]) -> String {
    let mut s = String::from("r,e,f\n");
    for (a, b) in r.iter().zip(e) {
        s.push_str(&format!("{a},{b},0\n"));
    }
    s
}

fn fixture() -> (tempfile::TempDir, Vec<String>) {
    let dir = tempfile::tempdir().unwrap();
    let model = Model::from_toml_str(WEAK_MODEL, "weak.toml").unwrap();
    let r = smooth_reference(300);
    let e = model.closed_loop().apply_s(&r);
    let m = write(dir.path(), "model.toml", WEAK_MODEL);
    let c = write(dir.path(), "cfg.json", FIR_CONFIG);
    let d = write(dir.path(), "trial.csv", &trial_csv(&r, &e));
    let args = vec![
        "robust".to_string(),
        "--model".into(),
        m.display().to_string(),
        "--config".into(),
        c.display().to_string(),
        "--data".into(),
        d.display().to_string(),
    ];
    (dir, args)
}

#[test]
fn cli_json_report_exits_zero_and_writes_the_figure() {
    let (dir, mut args) = fixture();
    std::fs::write(dir.path().join("other.toml"), WEAK_MODEL.replace("num = [0.5]", "num = [1.5]")).unwrap();
    let set = write(
        dir.path(),
        "set.toml",
        "[[member]]\nname = \"other model\"\nmodel = \"other.toml\"\n[grid]\nplant_gain = { min = 0.5, max = 3.0, count = 6 }\ndelay = [0, 1]\n",
    );
    let out = dir.path().join("rb");
    args.extend(["--set".into(), set.display().to_string(), "--json".into(), "--out".into(), out.display().to_string()]);
    let o = command().args(&args).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let members = v["members"].as_array().unwrap();
    assert_eq!(members.len(), 13);
    for m in members {
        for k in ["name", "spectral_radius", "sigma_max", "converges", "monotonic"] {
            assert!(m.get(k).is_some(), "{k} missing in {m}");
        }
        let rho = m["spectral_radius"].as_f64().unwrap();
        assert_eq!(m["converges"].as_bool().unwrap(), rho < 1.0);
        assert_eq!(m["monotonic"].as_bool().unwrap(), m["sigma_max"].as_f64().unwrap() < 1.0);
    }
    // The model file with three times the gain is the same loop as plant_gain = 3 (delay 0).
    let by = |n: &str| members.iter().find(|m| m["name"] == n).unwrap()["spectral_radius"].as_f64().unwrap();
    assert!((by("other model") - by("gain 3, delay 0")).abs() < 1e-9, "model file vs gain");
    assert!(by("gain 3, delay 0") > 1.0 && by("gain 1, delay 0") < 1e-3);
    assert_eq!(v["all_converge"], false);
    assert!(out.join("robust.png").is_file() && out.join("robust.json").is_file());
}

#[test]
fn bad_set_files_are_one_line_exit_2_without_output() {
    let (dir, args) = fixture();
    std::fs::write(dir.path().join("measured.toml"), "sample_time = 1e-3\n[closed_loop]\nsp = \"h.csv\"\n").unwrap();
    std::fs::write(dir.path().join("h.csv"), "h\n0\n0.5\n0.45\n").unwrap();
    let cases: &[(&str, &str, &str)] = &[
        ("syntax", "[[member]\nname = \"a\"\n", "syntax.toml:1"),
        ("unknown key", "[[member]]\nname = \"a\"\ngain = 1.2\n", "member[0].gain"),
        ("missing name", "[[member]]\nplant_gain = 1.2\n", "member[0].name"),
        ("negative gain", "[[member]]\nname = \"a\"\nplant_gain = -1\n", "member[0].plant_gain"),
        ("string gain", "[[member]]\nname = \"a\"\nplant_gain = \"big\"\n", "member[0].plant_gain"),
        ("fractional delay", "[[member]]\nname = \"a\"\ndelay = 1.5\n", "member[0].delay"),
        ("negative delay", "[[member]]\nname = \"a\"\ndelay = -1\n", "member[0].delay"),
        ("count zero", "[grid]\nplant_gain = { min = 0.7, max = 1.3, count = 0 }\n", "grid.plant_gain.count"),
        ("min above max", "[grid]\nplant_gain = { min = 1.3, max = 0.7, count = 3 }\n", "grid.plant_gain"),
        ("no count", "[grid]\nplant_gain = { min = 0.7, max = 1.3 }\n", "grid.plant_gain.count"),
        ("empty grid", "[grid]\n", "grid"),
        ("huge grid", "[grid]\nplant_gain = { min = 0.7, max = 1.3, count = 9000 }\ndelay = { min = 0, max = 5 }\n", "grid"),
        ("duplicate", "[[member]]\nname = \"a\"\n[[member]]\nname = \"a\"\n", "member[1]"),
        ("empty", "", "no members"),
        ("top-level key", "members = 3\n", "members"),
        ("missing model", "[[member]]\nname = \"a\"\nmodel = \"nope.toml\"\n", "member[0].model"),
        ("gain on measured", "[[member]]\nname = \"a\"\nmodel = \"measured.toml\"\nplant_gain = 1.1\n", "member[0]"),
    ];
    let mut failures = Vec::new();
    for (what, text, expect) in cases {
        let name = if *what == "syntax" { "syntax.toml".to_string() } else { format!("set_{}.toml", what.replace(' ', "_")) };
        let set = write(dir.path(), &name, text);
        let out = dir.path().join(format!("out_{}", what.replace(' ', "_")));
        let mut a = args.clone();
        a.extend(["--set".into(), set.display().to_string(), "--json".into(), "--out".into(), out.display().to_string()]);
        let o = command().args(&a).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        let lines: Vec<&str> = err.lines().collect();
        let ok = o.status.code() == Some(2)
            && lines.len() == 1
            && lines[0].starts_with("error: ")
            && lines[0].contains(&name)
            && lines[0].contains(expect)
            && o.stdout.is_empty()
            && !out.join("robust.json").exists()
            && !err.contains("panicked");
        if !ok {
            failures.push(format!("{what}: exit {:?}, stderr {err:?}", o.status.code()));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
